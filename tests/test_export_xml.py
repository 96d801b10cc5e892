"""Program XML exporter: XSD-valid files, lossless read-back, key/keyref, safe parsing."""

from __future__ import annotations

import dataclasses
import json
import math
from importlib import resources
from pathlib import Path
from typing import Any

import lrplan.exporters as exporters
import pytest
from factories import VARIANTS, renamed, sample_program
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as hs
from lrplan.assembly.program import Program, for_output
from lrplan.errors import FormatError
from lrplan.exporters import xml as pxml
from lrplan.exporters.json import programs_equal
from lxml import etree

NS = {"p": "urn:lrplan:program:1"}


@pytest.fixture(scope="module")
def xsd() -> etree.XMLSchema:
    path = resources.files("lrplan.schemas").joinpath("program.xsd")
    return etree.XMLSchema(etree.parse(str(path)))


def _write_valid(program: Program, path: Path, xsd: etree.XMLSchema) -> etree._ElementTree:
    exporters.write(program, path)
    tree = etree.parse(str(path))
    assert xsd.validate(tree), str(xsd.error_log)
    return tree


@pytest.mark.parametrize("variant", sorted(VARIANTS))
@pytest.mark.parametrize("suffix", [".lrp.xml", ".xml"])
def test_round_trip_is_exact_and_valid(tmp_path: Path, variant: str, suffix: str,
                                       xsd: etree.XMLSchema) -> None:
    p = sample_program(**VARIANTS[variant])
    path = tmp_path / f"the program {variant}{suffix}"
    _write_valid(p, path, xsd)
    q = exporters.read(path)
    assert q == for_output(p)  # exactly what was written (rounded, the source's file name)
    assert programs_equal(p, q)


def test_document_content(tmp_path: Path, xsd: etree.XMLSchema) -> None:
    p = sample_program(4, 7, partial=True)
    tree = _write_valid(p, tmp_path / "p.lrp.xml", xsd)
    root = tree.getroot()
    assert root.find("p:Units", NS).attrib == {"length": "mm", "angle": "degree", "time": "s"}
    stations = root.findall("p:Stations/p:Station", NS)
    assert [int(s.get("index")) for s in stations] == [1, 2, 3, 4]
    for st, el in zip(p.stations, stations, strict=True):
        move = el.find("p:Move", NS)
        assert float(move.get("z")) == round(st.z_mm, 3)
        assert float(move.get("theta")) == round(st.theta_deg, 3)
        assert float(move.get("travelTime")) == round(st.travel_s, 2)
        marked = el.findall("p:Registration/p:SphereMeasurement[@common='true']", NS)
        common = [s.get("sphere") for s in marked]
        assert tuple(common) == st.common_spheres
        if st.index > 1:
            assert len(common) >= p.cell.n_s
        beams = el.findall("p:Measurements/p:FeatureMeasurement/p:Beam", NS)
        assert len(beams) == sum(len(fm.beams) for fm in st.features)
        for sm in el.findall("p:Registration/p:SphereMeasurement/p:Beam", NS):
            assert float(sm.get("incidence")) == 0.0  # a sphere is met at normal incidence
    totals = root.find("p:Totals", NS)
    assert float(totals.get("cycle")) == round(p.cycle_s, 2)
    parts = sum(float(totals.get(k)) for k in ("travel", "calibration", "measuring"))
    assert math.isclose(float(totals.get("cycle")), parts)
    proof = root.find("p:Proof", NS)
    assert proof.get("status") == "time_limit" and proof.get("stationsProven") == "false"
    assert float(proof.get("stationGap")) == round(p.station_gap, 9) > 0
    stats = {s.get("name"): s for s in proof.findall("p:Stat", NS)}
    assert list(stats) == [k for k, _ in p.stats]
    assert stats["mip_gap"].attrib == {"name": "mip_gap", "type": "number", "value": "0.0"}
    assert stats["solver"].attrib == {"name": "solver", "type": "string", "value": "HiGHS"}
    cycle = {c.get("name"): (c.get("type"), c.get("value")) for c in stats["cycle"]}
    assert stats["cycle"].get("type") == "object"
    assert cycle == {"alternatives": ("number", "2"), "cycle_time_proven": ("boolean", "true")}
    unreached = root.find("p:Unreached", NS)
    assert unreached.get("partial") == "true"
    assert [(etree.QName(u).localname, u.get("name")) for u in unreached] == [
        (u.what.capitalize(), u.name) for u in p.unreached]


def test_special_characters_are_escaped(tmp_path: Path, xsd: etree.XMLSchema) -> None:
    p = sample_program(special_chars=True)
    path = tmp_path / "s.xml"
    tree = _write_valid(p, path, xsd)
    names = [f.get("name") for f in tree.getroot().findall("p:Features/p:Feature", NS)]
    assert names == [f.name for f in p.features]
    assert any(c in n for n in names for c in "&<>\"'")
    raw = path.read_bytes()
    assert b"A&B" not in raw and b"A&amp;B" in raw


def test_keyref_catches_undefined_references(tmp_path: Path, xsd: etree.XMLSchema) -> None:
    path = tmp_path / "k.xml"
    tree = _write_valid(sample_program(), path, xsd)
    fm = tree.getroot().find("p:Stations/p:Station/p:Measurements/p:FeatureMeasurement", NS)
    fm.set("feature", "UNDEFINED")
    assert not xsd.validate(tree)
    path.write_bytes(etree.tostring(tree))
    with pytest.raises(FormatError, match="does not match the program schema"):
        pxml.read(path)
    tree = _write_valid(sample_program(partial=True), path, xsd)
    tree.getroot().find("p:Unreached/p:Sphere", NS).set("name", "NOPE")
    assert not xsd.validate(tree)
    tree = _write_valid(sample_program(), path, xsd)
    dup = tree.getroot().find("p:Features/p:Feature", NS)
    dup.getparent().append(etree.fromstring(etree.tostring(dup)))  # a duplicate feature name
    assert not xsd.validate(tree)


def test_entity_expansion_is_refused(tmp_path: Path) -> None:
    bomb = (b'<?xml version="1.0"?>\n<!DOCTYPE Program [\n <!ENTITY a "aaaaaaaaaa">\n'
            b' <!ENTITY b "&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;">\n'
            b' <!ENTITY c "&b;&b;&b;&b;&b;&b;&b;&b;&b;&b;">\n]>\n'
            b'<Program xmlns="urn:lrplan:program:1" version="1"><Units length="&c;"/></Program>\n')
    path = tmp_path / "bomb.xml"
    path.write_bytes(bomb)
    with pytest.raises(FormatError, match="DOCTYPE"):
        pxml.read(path)
    secret = tmp_path / "secret.txt"
    secret.write_text("TOP SECRET", encoding="utf-8")
    xxe = (f'<?xml version="1.0"?><!DOCTYPE Program [<!ENTITY x SYSTEM "file://{secret}">]>'
           '<Program xmlns="urn:lrplan:program:1" version="1">&x;</Program>').encode()
    path.write_bytes(xxe)
    with pytest.raises(FormatError) as exc:
        pxml.read(path)
    assert "TOP SECRET" not in str(exc.value)


def test_bad_documents_give_clear_errors(tmp_path: Path) -> None:
    path = tmp_path / "bad.xml"
    path.write_bytes(b"<Program")
    with pytest.raises(FormatError, match="not well-formed"):
        pxml.read(path)
    path.write_bytes(b"<Other/>")
    with pytest.raises(FormatError, match="not an lrplan program XML"):
        pxml.read(path)
    good = pxml.dumps(sample_program())
    path.write_bytes(good.replace(b'z="', b'z="high', 1))
    with pytest.raises(FormatError, match=r"line \d+"):
        pxml.read(path)


def test_control_characters_give_a_clear_error(tmp_path: Path) -> None:
    p = sample_program()
    bad = dataclasses.replace(p.features[0], name="bad\x01name")
    p = dataclasses.replace(p, features=(bad, *p.features[1:]))
    with pytest.raises(FormatError, match="control characters"):
        pxml.dumps(p)


def test_format_registry() -> None:
    assert exporters.format_for("x.lrp.xml").name == "xml"
    assert exporters.format_for("x.XML").name == "xml"


def test_serializer_failure_keeps_the_target(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "out.lrp.xml"
    path.write_bytes(b"previous")

    def boom(*args: Any, **kwargs: Any) -> Any:
        raise RuntimeError("serializer broke")

    monkeypatch.setattr(pxml.etree, "tostring", boom)
    with pytest.raises(RuntimeError):
        pxml.write(sample_program(), path)
    assert path.read_bytes() == b"previous"
    assert [p.name for p in tmp_path.iterdir()] == ["out.lrp.xml"]


def test_invalid_programs_are_refused_before_writing(tmp_path: Path) -> None:
    p = dataclasses.replace(sample_program(), status="splendid")
    with pytest.raises(FormatError, match="status"):
        pxml.write(p, tmp_path / "x.xml")
    assert not list(tmp_path.iterdir())


xml_text = hs.text(alphabet=hs.one_of(hs.characters(blacklist_categories=("Cs", "Cc", "Cn")),
                                      hs.sampled_from("\t\n\r")), min_size=1, max_size=12)
reals = hs.floats(allow_nan=True, allow_infinity=True)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(feature_names=hs.lists(xml_text, min_size=6, max_size=6, unique=True),
       sphere_names=hs.lists(xml_text, min_size=5, max_size=5, unique=True),
       values=hs.tuples(reals, reals, reals), stat=xml_text)
def test_round_trip_property(tmp_path: Path, feature_names: list[str], sphere_names: list[str],
                             values: tuple[float, float, float], stat: str) -> None:
    p = renamed(sample_program(3, 6, partial=True), feature_names, sphere_names)
    p = dataclasses.replace(p, travel_s=values[0], quality=values[1], travel_lower_bound_s=values[2],
                            stats=(("note", json.dumps(stat)),))
    path = tmp_path / "prop.lrp.xml"
    pxml.write(p, path)
    q = pxml.read(path)
    assert programs_equal(p, q)
    assert [f.name for f in q.features] == feature_names


def test_nominals_sources_and_characteristics_round_trip(tmp_path: Path, xsd: etree.XMLSchema) -> None:
    from factories import with_nominals

    p = with_nominals(sample_program(3, 14))
    tree = _write_valid(p, tmp_path / "shapes.lrp.xml", xsd)
    circle = tree.getroot().findall("p:Features/p:Feature", NS)[1]
    nominal = circle.find("p:Nominal", NS)
    assert nominal.get("shape") == "circle" and nominal.get("centreTable") and nominal.get("axisTable")
    assert circle.find("p:Source", NS).attrib == {"file": "part.qif", "id": "9001", "format": "qif"}
    assert pxml.read(tmp_path / "shapes.lrp.xml") == for_output(p)


@pytest.mark.parametrize("name", ["tab\there", "new\nline", "cr\rhere", "  spaced  ", "]]> &amp; &#10;",
                                  "Prüf ✓ 検査 \U0001f600", "q\"uo'te<>&"])
def test_names_are_written_as_lxml_writes_them_and_read_back(tmp_path: Path, name: str) -> None:
    """The features and stations are written as text and parsed: every name (whitespace
    escapes included) comes back exactly, written as lxml writes that attribute."""
    p = renamed(sample_program(), [name, f"{name}2"], [f"{name}S"])
    file = "tab\tand &<>\" ✓.csv"  # a file name has no line break (the schema)
    f0 = dataclasses.replace(p.features[0], source=dataclasses.replace(p.features[0].source, file=file))
    p = dataclasses.replace(p, features=(f0, *p.features[1:]))
    data = pxml.dumps(p)

    def written(value: str) -> str:
        return etree.tostring(etree.Element("x", v=value), encoding="unicode")[len("<x v="):-len("/>")]
    attr = written(name)
    assert f"<Feature name={attr}".encode() in data and f"<Source file={written(file)}".encode() in data
    assert f"<FeatureMeasurement feature={attr}".encode() in data
    assert f"<SphereMeasurement sphere={attr[:-1]}S\"".encode() in data
    path = tmp_path / "p.lrp.xml"
    path.write_bytes(data)
    q = pxml.read(path)
    assert q.features[0].name == name and q.features[0].source.file == file
    assert programs_equal(q, for_output(p))
