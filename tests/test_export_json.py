"""JSON program exporter: lossless round trip, JSON Schema on every file, safe writes."""

from __future__ import annotations

import dataclasses
import json
import math
from importlib import resources
from pathlib import Path
from typing import Any

import jsonschema
import lrplan.exporters as exporters
import pytest
from factories import VARIANTS, renamed, sample_program
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from lrplan.assembly.program import Program, for_output
from lrplan.errors import FormatError, LrplanError
from lrplan.exporters import json as pjson

Validator = jsonschema.Draft202012Validator


@pytest.fixture(scope="module")
def validator() -> jsonschema.Draft202012Validator:
    text = resources.files("lrplan.schemas").joinpath("program.schema.json").read_text(encoding="utf-8")
    schema = json.loads(text)
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


def _write_checked(program: Program, path: Path, validator: Validator) -> dict[str, Any]:
    exporters.write(program, path)
    d: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    errors = list(validator.iter_errors(d))
    assert not errors, errors[0].message
    return d


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_round_trip_is_exact(tmp_path: Path, variant: str, validator: Validator) -> None:
    p = sample_program(**VARIANTS[variant])
    path = tmp_path / f"my program {variant}.json"  # spaces in the file name
    d = _write_checked(p, path, validator)
    assert d["format"] == "lrplan-program" and d["version"] == 1
    assert d["units"] == {"length": "mm", "angle": "deg", "time": "s"}
    q = exporters.read(path)
    assert q == for_output(p)  # exactly what was written, NaN via the math.nan singleton
    assert pjson.programs_equal(p, q)
    assert for_output(q) == q  # rounding is idempotent
    assert q.partial == p.partial and q.n_stations == p.n_stations
    assert len(d["stations"]) == p.n_stations
    assert [u["name"] for u in d["unreached"]] == [u.name for u in p.unreached]


def test_numbers_are_rounded_to_the_stated_precision(tmp_path: Path) -> None:
    p = sample_program()
    p = dataclasses.replace(p, travel_s=0.1 + 0.2 + 0.004, quality=1e-310, cycle_s=82.24999999999999,
                            measuring_s=-0.0)
    path = tmp_path / "t.json"
    pjson.write(p, path)
    text = path.read_text(encoding="utf-8")
    assert '"travel_s": 0.3,' in text and '"cycle_s": 82.25,' in text and '"measuring_s": 0.0,' in text
    q = pjson.read(path)
    assert (q.travel_s, q.quality, q.cycle_s, q.measuring_s) == (0.3, 0.0, 82.25, 0.0)
    d = json.loads(text)
    for station in d["stations"]:  # mm to 0.001, degrees to 0.001
        assert all(round(x, 3) == x for x in station["source_cell_mm"])
        assert round(station["theta_deg"], 3) == station["theta_deg"]
    assert d["cell"]["source"] == "factory_cell.usda"  # the file name, not its absolute path


def _with_nan_sphere_incidence(p):  # type: ignore[no-untyped-def]
    """Sphere beams with incidence NaN (lrplan writes 0; another producer may write NaN)."""
    stations = tuple(
        dataclasses.replace(st, spheres=tuple(
            dataclasses.replace(sm, beam=dataclasses.replace(sm.beam, incidence_deg=math.nan))
            for sm in st.spheres))
        for st in p.stations)
    return dataclasses.replace(p, stations=stations)


def test_sphere_incidence_nan_is_null_and_back(tmp_path: Path) -> None:
    p = _with_nan_sphere_incidence(sample_program())
    path = tmp_path / "nan.json"
    pjson.write(p, path)
    d = json.loads(path.read_text(encoding="utf-8"))
    assert d["stations"][0]["spheres"][0]["beam"]["incidence_deg"] is None
    assert "NaN" not in path.read_text(encoding="utf-8")  # strict JSON
    q = pjson.read(path)
    assert all(math.isnan(sm.beam.incidence_deg) for st in q.stations for sm in st.spheres)
    # a NaN that is not the math.nan object breaks dataclass ==, programs_equal still holds
    st0 = p.stations[0]
    sm0 = dataclasses.replace(st0.spheres[0], beam=dataclasses.replace(st0.spheres[0].beam,
                                                                      incidence_deg=float("nan")))
    p2 = dataclasses.replace(p, stations=(dataclasses.replace(st0, spheres=(sm0, *st0.spheres[1:])),
                                          *p.stations[1:]))
    assert p2 != p
    assert pjson.programs_equal(p2, p)


def test_infinities_round_trip(tmp_path: Path, validator: jsonschema.Draft202012Validator) -> None:
    p = dataclasses.replace(sample_program(), travel_lower_bound_s=math.inf, quality=-math.inf)
    d = _write_checked(p, tmp_path / "inf.json", validator)
    assert d["travel_lower_bound_s"] == "Infinity" and d["quality"] == "-Infinity"
    assert pjson.read(tmp_path / "inf.json") == for_output(p)


def test_numpy_scalars_are_written_as_plain_numbers(tmp_path: Path) -> None:
    import numpy as np

    p = sample_program()
    p = dataclasses.replace(p, station_lower_bound=np.int64(3), travel_s=np.float64(p.travel_s))  # type: ignore[arg-type]
    pjson.write(p, tmp_path / "np.json")
    q = pjson.read(tmp_path / "np.json")
    assert type(q.station_lower_bound) is int and q.station_lower_bound == 3
    assert q.travel_s == round(float(p.travel_s), 2)


def test_unicode_and_special_names_written_verbatim(tmp_path: Path) -> None:
    p = sample_program(unicode_names=True)
    path = tmp_path / "ü n i.json"
    pjson.write(p, path)
    text = path.read_text(encoding="utf-8")
    assert p.features[1].name in text  # not \u-escaped
    p2 = sample_program(special_chars=True)
    pjson.write(p2, path)
    assert [f.name for f in pjson.read(path).features] == [f.name for f in p2.features]


def test_format_registry() -> None:
    fmt = exporters.format_for("a b.json")
    assert fmt.name == "json" and fmt.read is pjson.read
    assert exporters.FORMATS["json"].write is pjson.write


def test_schema_rejects_what_the_reader_must_not_accept(validator: jsonschema.Draft202012Validator) -> None:
    d = pjson.to_dict(sample_program())
    assert not list(validator.iter_errors(d))
    bad = json.loads(json.dumps(d))
    bad["stations"][0]["index"] = "one"
    assert list(validator.iter_errors(bad))
    bad = json.loads(json.dumps(d))
    bad["cell"]["track_origin_cell_mm"] = [1.0, 2.0]
    assert list(validator.iter_errors(bad))
    bad = json.loads(json.dumps(d))
    bad["extra"] = 1
    assert list(validator.iter_errors(bad))
    bad = json.loads(json.dumps(d))
    bad["status"] = "great"
    assert list(validator.iter_errors(bad))


def test_bad_files_give_clear_errors(tmp_path: Path) -> None:
    path = tmp_path / "bad.json"
    path.write_text("{not json", encoding="utf-8")
    with pytest.raises(FormatError, match="invalid JSON at line 1"):
        pjson.read(path)
    path.write_text(json.dumps({"format": "something else"}), encoding="utf-8")
    with pytest.raises(FormatError, match="not an lrplan program"):
        pjson.read(path)
    d = pjson.to_dict(sample_program())
    d["stations"][0]["z_mm"] = "high"
    path.write_text(json.dumps(d), encoding="utf-8")
    with pytest.raises(FormatError, match="stations/0/z_mm") as exc:
        pjson.read(path)
    assert str(path) in str(exc.value)
    d = pjson.to_dict(sample_program())
    d["stations"][0]["features"][0]["feature"] = "NOPE"
    path.write_text(json.dumps(d), encoding="utf-8")
    with pytest.raises(FormatError, match="undefined feature 'NOPE'"):
        pjson.read(path)
    d = pjson.to_dict(sample_program())
    d["version"] = 99
    path.write_text(json.dumps(d), encoding="utf-8")
    with pytest.raises(FormatError, match="version"):
        pjson.read(path)
    with pytest.raises(LrplanError, match="not found"):
        exporters.read(tmp_path / "missing.json")


def test_serializer_failure_leaves_no_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def boom(*args: Any, **kwargs: Any) -> str:
        raise RuntimeError("serializer broke")

    monkeypatch.setattr(pjson._json, "dumps", boom)
    with pytest.raises(RuntimeError):
        pjson.write(sample_program(), tmp_path / "never.json")
    assert not list(tmp_path.iterdir())


def test_refuses_to_overwrite_the_input(tmp_path: Path) -> None:
    src = tmp_path / "cell input.json"
    src.write_text("the cell", encoding="utf-8")
    p = sample_program(source=str(src))
    with pytest.raises(FormatError, match="refusing to overwrite an input"):
        exporters.write(p, src)
    assert src.read_text(encoding="utf-8") == "the cell"
    with pytest.raises(FormatError, match="output folder does not exist"):
        pjson.write(p, tmp_path / "no such dir" / "x.json")


names = st.lists(st.text(alphabet=st.characters(blacklist_categories=("Cs",)), min_size=1, max_size=12),
                 min_size=6, max_size=6, unique=True)
reals = st.floats(allow_nan=True, allow_infinity=True)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(feature_names=names, values=st.tuples(reals, reals, reals))
def test_round_trip_property(tmp_path: Path, feature_names: list[str],
                             values: tuple[float, float, float]) -> None:
    p = renamed(sample_program(3, 6, partial=True), feature_names)
    p = dataclasses.replace(p, travel_s=values[0], quality=values[1], travel_lower_bound_s=values[2])
    path = tmp_path / "prop.json"
    pjson.write(p, path)
    q = pjson.read(path)
    assert pjson.programs_equal(p, q)
    assert [f.name for f in q.features] == feature_names


def test_invalid_unicode_is_a_clear_error(tmp_path: Path) -> None:
    p = renamed(sample_program(), ["bad\ud800"])
    with pytest.raises(FormatError, match="not valid Unicode"):
        pjson.write(p, tmp_path / "u.json")
    assert not list(tmp_path.iterdir())


def test_nominals_sources_and_characteristics_round_trip(tmp_path: Path, validator: Validator) -> None:
    from factories import with_nominals

    p = with_nominals(sample_program(3, 14))
    d = _write_checked(p, tmp_path / "shapes.json", validator)
    f = d["features"][1]
    assert f["nominal"]["shape"] == "circle"
    assert "centre_table_mm" in f["nominal"] and "axis_table" in f["nominal"]
    assert f["source"] == {"file": "part.qif", "id": "9001", "format": "qif"}
    assert d["characteristics"][0]["tolerance"]["upper"] == 0.1
    assert isinstance(d["stats"]["cycle"], dict) and d["stats"]["cycle"]["cycle_time_proven"] is True
    assert pjson.read(tmp_path / "shapes.json") == for_output(p)


class _Float(float):
    pass


class _Int(int):
    pass


@pytest.mark.parametrize("value", [
    {}, [], {"a": []}, {"a": {}}, [[]], 1.0, -0.0, 1e300, 5e-324, 5, True, None, "é\"\\\n\u2028\x7f",
    {"x": [1, 2.5, True, None, "s"]}, (1.0, 2.0), {"k": [{"a": [{"b": [1e-7, -3]}]}]}, [_Float(1.5)],
    [_Int(3)], {"a": {1: 2}}, {"a": {1.5: 2, None: 1}}, [math.nan], [1.0, math.inf], {"n": -math.inf},
])
@pytest.mark.parametrize("indent", [0, 1, 3, None])
def test_indented_text_is_json_dumps_text(value: Any, indent: int | None) -> None:
    """The writer's own indented encoder gives exactly json.dumps's text, or its error."""
    def std() -> str:
        return json.dumps(value, indent=indent, ensure_ascii=False, allow_nan=False)

    try:
        expected = std()
    except ValueError:
        with pytest.raises(ValueError):
            pjson.dumps_indented(value, indent)
        return
    assert pjson.dumps_indented(value, indent) == expected


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_program_text_is_json_dumps_text(variant: str) -> None:
    body = pjson.to_dict(sample_program(**VARIANTS[variant]))
    for indent in (None, 0, 1, 2):
        assert pjson.dumps_indented(body, indent) == json.dumps(body, indent=indent, ensure_ascii=False,
                                                                allow_nan=False)


def test_run_identity_is_computed_once_for_both_programs(monkeypatch: pytest.MonkeyPatch) -> None:
    """The writers of one run are given the program or its rounding: one hash for both."""
    program = sample_program()
    first = pjson.run_identity(program)
    calls: list[int] = []
    monkeypatch.setattr(pjson, "to_dict", lambda p, **k: calls.append(1) or {})
    assert pjson.run_identity(for_output(program)) == first
    assert pjson.run_identity(program) == first
    assert not calls


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_the_json_text_is_the_same_after_another_format(tmp_path: Path, variant: str) -> None:
    """The JSON writer reads the body the run identity hashed when another format was
    written first (``plan -o a.lrp.xml -o b.json``): the same text as on its own, every time."""
    from lrplan.assembly import program as assembly

    p = sample_program(**VARIANTS[variant])
    alone = pjson.dumps(p)
    assembly._OUTPUT_CACHE.clear()
    pjson._IDENTITIES.clear()
    pjson._LAST_BODY.clear()
    exporters.write(p, tmp_path / "first.lrp.xml")
    assert pjson._LAST_BODY and pjson._LAST_BODY[0][0] is for_output(p)
    assert pjson.dumps(p) == alone == pjson.dumps(p)
    exporters.write(p, tmp_path / "second.json")
    assert (tmp_path / "second.json").read_text(encoding="utf-8") == alone
