"""The settings table (lrplan.model.settings) against every place a setting lives.

The schema files are what the table generates; every settings field of the dataclasses
has a row; and, key by key, the YAML and USD writers write each setting under the row's
key (scaled by the row's unit) and the readers read it back.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from cells import simple_cell
from lrplan.exporters.usdcell import write_cell as write_usd
from lrplan.importers.usd import read_cell as read_usd
from lrplan.importers.yaml_cell import read_cell as read_yaml
from lrplan.importers.yaml_cell import write_cell as write_yaml
from lrplan.model.cell import Cell
from lrplan.model.settings import GROUPS, SETTINGS, UNITS, Setting, expected_files, main, schema_folder

#: fields of the settings dataclasses that are not settings of the cell file's table
NOT_SETTINGS = {
    "": {"name", "turntable", "track", "sensor", "features", "spheres", "meshes", "sampling", "visibility",
         "instrument", "budget", "source", "inputs", "characteristics", "datums", "datum_frames",
         # the registration settings (their own rows); what the inputs hold that lrplan
         # leaves out, and the QIF sources
         "registration", "left_out", "qif_sources"},
    "budget": {"feature_max_uncertainty_mm"},   # per feature: the features' own budgets
    "registration": {"sphere_calibration_by_name_um"},   # per sphere: YAML accuracy.registration.spheres
}


def test_committed_schema_files_equal_the_generated_ones() -> None:
    stale = [str(p) for p, text in expected_files(schema_folder()) if p.read_text(encoding="utf-8") != text]
    assert not stale, f"run `python -m lrplan.model.settings --write-schemas`: {stale} differ"


def test_the_check_command_sees_a_changed_file(tmp_path: Path) -> None:
    import shutil

    skip = shutil.ignore_patterns("*.py", "__pycache__")
    shutil.copytree(schema_folder(), tmp_path / "schemas", ignore=skip)
    assert main(["--check", "--folder", str(tmp_path / "schemas")]) == 0
    usda = tmp_path / "schemas" / "usd" / "schema.usda"
    text = usda.read_text(encoding="utf-8")
    usda.write_text(text.replace("Lowest table angle", "Low angle"), encoding="utf-8")
    assert main(["--check", "--folder", str(tmp_path / "schemas")]) == 1
    assert main(["--write-schemas", "--folder", str(tmp_path / "schemas")]) == 0
    assert "Lowest table angle" in usda.read_text(encoding="utf-8")


def test_every_settings_field_has_one_row() -> None:
    rows = {(s.group, s.field) for s in SETTINGS}
    assert len(rows) == len(SETTINGS)
    assert len({s.yaml for s in SETTINGS}) == len({s.usd for s in SETTINGS}) == len(SETTINGS)
    for group, cls in GROUPS.items():
        for f in dataclasses.fields(cls):
            if f.name not in NOT_SETTINGS.get(group, set()):
                assert (group, f.name) in rows, f"{cls.__name__}.{f.name} has no row in lrplan.model.settings"
    for s in SETTINGS:
        assert s.unit in UNITS and s.usd.startswith("inspection:") and s.doc and not s.doc.endswith(".")


def test_the_usd_schema_declares_each_setting_with_its_type_and_fallback() -> None:
    from pxr import Sdf

    layer = Sdf.Layer.FindOrOpen(str(schema_folder() / "usd" / "generatedSchema.usda"))
    api = layer.GetPrimAtPath("/LrInspectionCellAPI")
    for s in SETTINGS:
        prop = api.properties.get(s.usd)
        assert prop is not None, s.usd
        assert str(prop.typeName) == UNITS[s.unit].usd_type, s.usd
        fallback = prop.default
        if s.default is None or UNITS[s.unit].scaled:
            assert fallback is None, f"{s.usd}: a length has no fallback (stage units vary)"
        elif isinstance(s.default, str):
            assert fallback == s.default, s.usd
        else:
            assert np.allclose(np.asarray(fallback, dtype=float), np.asarray(s.default, dtype=float)), s.usd


def _json_at(schema: dict[str, Any], path: tuple[str, ...]) -> dict[str, Any]:
    node = schema
    for key in path:
        node = node["properties"][key]
    return node


def test_the_json_schema_has_each_key_with_its_type() -> None:
    schema = json.loads((schema_folder() / "cell.schema.json").read_text(encoding="utf-8"))
    for s in SETTINGS:
        prop = _json_at(schema, s.yaml_path)
        if s.pair_index is not None:
            assert prop["$ref"] == "#/$defs/range", s.yaml
        else:
            for k, v in {**UNITS[s.unit].json, **s.limits}.items():
                assert prop[k] == v, (s.yaml, k)


# ------------------------------------------------------------------- key by key

_VALUES: dict[tuple[str, str], Any] = {        # a valid value other than the default
    ("turntable", "axis_point_mm"): np.array([10.0, -20.0, 5.0]),
    ("turntable", "axis_direction"): np.array([0.0, 0.6, 0.8]),
    ("turntable", "theta_min_deg"): -170.0, ("turntable", "theta_max_deg"): 150.0,
    ("track", "origin_mm"): np.array([2900.0, 10.0, -5.0]), ("track", "direction"): np.array([0.6, 0.0, 0.8]),
    ("track", "z_min_mm"): -50.0, ("track", "z_max_mm"): 900.0,
    ("sensor", "offset_mm"): np.array([1.0, 2.0, 3.0]),
    ("sensor", "range_min_mm"): 150.0, ("sensor", "range_max_mm"): 9000.0,
    ("sensor", "azimuth_min_deg"): -170.0, ("sensor", "azimuth_max_deg"): 170.0,
    ("sensor", "elevation_min_deg"): -70.0, ("sensor", "elevation_max_deg"): 70.0,
    ("sensor", "frame"): np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
    ("", "n_s"): 2, ("", "home_z_mm"): 120.0, ("", "home_theta_deg"): 30.0,
    ("sampling", "n_z"): 5, ("sampling", "n_theta"): 7,
    ("budget", "max_uncertainty_mm"): 0.05, ("budget", "samples"): 3000, ("budget", "seed"): 7,
    ("instrument", "points_per_sphere"): 30, ("instrument", "sphere_cap_deg"): 40.0,
    ("instrument", "mpe_rule"): "normal_k2", ("instrument", "sphere_pattern"): "random",
    ("instrument", "range_um"): 4.0, ("instrument", "range_um_per_m"): 1.5,
    ("instrument", "transverse_um"): 6.0,
    ("instrument", "azimuth_urad"): 2.0, ("instrument", "elevation_urad"): 2.5,
    ("registration", "strategy"): "network", ("registration", "sphere_calibration_um"): 4.0,
    ("budget", "budget_margin"): 0.05, ("budget", "completion_stations"): 12,
}


def _other_value(s: Setting, cell: Cell) -> Any:
    if (s.group, s.field) in _VALUES:
        return _VALUES[(s.group, s.field)]
    now = s.value(cell)
    if isinstance(now, bool):  # not the default (the test cell may already differ from it)
        return not s.default
    if isinstance(now, int):
        return now + 1
    assert isinstance(now, float), f"give {s.group}.{s.field} a test value in _VALUES"
    return now * 1.25 + 0.5


def _equal(a: Any, b: Any) -> bool:
    if a is None or b is None:
        return a is b
    if isinstance(a, str) or isinstance(b, str):
        return a == b
    return bool(np.allclose(np.asarray(a, dtype=float), np.asarray(b, dtype=float), rtol=1e-12, atol=1e-9))


def _changed(s: Setting) -> tuple[Cell, Any]:
    cell = simple_cell()
    value = _other_value(s, cell)
    setattr(getattr(cell, s.group) if s.group else cell, s.field, value)
    assert not _equal(value, s.default) or s.default is None
    return cell, value


def _yaml_value(doc: dict[str, Any], s: Setting) -> Any:
    node: Any = doc
    for key in s.yaml_path:
        node = node[key]
    return node if s.pair_index is None else node[s.pair_index]


@pytest.mark.parametrize("s", SETTINGS, ids=lambda s: s.yaml)
def test_yaml_writes_and_reads_each_setting_under_its_key(s: Setting, tmp_path: Path) -> None:
    cell, value = _changed(s)
    path = write_yaml(cell, tmp_path)
    doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    assert _equal(_yaml_value(doc, s), value), f"the YAML writer does not write {s.yaml}"
    assert _equal(s.value(read_yaml(path)), value), f"the YAML reader does not read {s.yaml}"
    # and in other length units: a length is scaled by the file's units
    text = path.read_text(encoding="utf-8").replace("units: mm", "units: m")
    doc_m = yaml.safe_load(text)
    if UNITS[s.unit].scaled:
        assert "units" in doc_m and _equal(_yaml_value(doc_m, s), value)


@pytest.mark.parametrize("s", SETTINGS, ids=lambda s: s.usd)
@pytest.mark.parametrize("meters_per_unit", [0.001, 1.0])
def test_usd_writes_and_reads_each_setting_under_its_attribute(s: Setting, meters_per_unit: float,
                                                                tmp_path: Path) -> None:
    from pxr import Usd

    cell, value = _changed(s)
    path = write_usd(cell, tmp_path / "cell.usda", meters_per_unit=meters_per_unit)
    stage = Usd.Stage.Open(str(path))
    attr = stage.GetDefaultPrim().GetAttribute(s.usd)
    assert attr and attr.HasAuthoredValue(), f"the USD writer does not author {s.usd}"
    scale = 0.001 / meters_per_unit if UNITS[s.unit].scaled else 1.0
    got = attr.Get()
    assert _equal(got if isinstance(got, str) else np.asarray(got, dtype=float) / scale, value), \
        f"{s.usd}: value or unit"
    assert _equal(s.value(read_usd(str(path))), value), f"the USD reader does not read {s.usd}"


@pytest.mark.parametrize("s", [s for s in SETTINGS if s.group in ("instrument", "budget") and s.limits],
                         ids=lambda s: s.yaml)
def test_the_accuracy_checks_enforce_the_table_limits(s: Setting) -> None:
    """Each bound of the table (the YAML file's JSON Schema) is the one the checks every reader
    runs (lrplan.model.instrument) apply: accepted just inside, refused just outside. The
    instrument rows take their limits from INSTRUMENT_LIMITS, so this tests how the checks
    read those keywords (minimum, exclusiveMinimum, exclusiveMaximum, enum); the budget's
    checks spell theirs out, so for them it also holds the two equal."""
    from lrplan.errors import CellError
    from lrplan.model.instrument import check_budget_value, check_instrument_value

    check = check_instrument_value if s.group == "instrument" else check_budget_value
    integer = UNITS[s.unit].usd_type == "int"

    def ok(value: float) -> bool:
        try:
            check(s.field, int(value) if integer else float(value), "test")
        except CellError:
            return False
        return True

    step = 1 if integer else 1e-6
    for kind, bound in s.limits.items():
        if kind == "enum":  # a text setting: every choice accepted, anything else refused
            assert all(check(s.field, v, "test") == v for v in bound)
            with pytest.raises(CellError):
                check(s.field, "none of them", "test")
            continue
        inside = {"minimum": bound, "exclusiveMinimum": bound + step, "maximum": bound,
                  "exclusiveMaximum": bound - step}[kind]
        outside = {"minimum": bound - step, "exclusiveMinimum": bound, "maximum": bound + step,
                   "exclusiveMaximum": bound}[kind]
        assert ok(inside) and not ok(outside), (s.field, kind, bound)
