"""Registration quality per station: triangle area of the registration spheres and chain depth."""

from __future__ import annotations

import dataclasses
import io
import itertools
import json
import math
from pathlib import Path

import lrplan
import numpy as np
import pytest
from cells import simple_cell
from factories import sample_program
from lrplan import exporters
from lrplan.assembly.program import Program, check_program, for_output, registration_geometry
from lrplan.errors import FormatError
from lrplan.exporters import json as pjson
from lrplan.exporters import xml as pxml
from lrplan.model.cell import ToolingSphere


def _frozen() -> float:
    """A clock that never reaches a time limit: a plan's status follows from its work."""
    return 0.0


def reference(centres: list[tuple[float, float, float]],
              measured: list[list[int]]) -> tuple[list[float], list[int]]:
    """Plain-Python registration area and depth, straight from the definition."""
    areas: list[float] = []
    depths: list[int] = []
    first: dict[int, int] = {}
    for t, idx in enumerate(measured):
        reg = sorted(set(idx)) if t == 0 else sorted(set(idx) & set(first))
        best = 0.0
        for i, j, k in itertools.combinations(reg, 3):
            a, b, c = (np.array(centres[q], dtype=float) for q in (i, j, k))
            best = max(best, 0.5 * float(np.linalg.norm(np.cross(b - a, c - a))))
        areas.append(best)
        depths.append(0 if t == 0 or not reg else 1 + min(depths[first[j]] for j in reg))
        for j in idx:
            first.setdefault(j, t)
    return areas, depths


def test_hand_computed_areas() -> None:
    right = [(0.0, 0.0, 0.0), (100.0, 0.0, 0.0), (0.0, 100.0, 0.0)]
    assert registration_geometry(right, [[0, 1, 2]]) == ([5000.0], [0])
    # the same triangle standing up in a vertical plane, moved: the area does not change
    upright = [(10.0, 20.0, 30.0), (10.0, 120.0, 30.0), (10.0, 20.0, 130.0)]
    assert registration_geometry(upright, [[2, 0, 1]])[0] == [5000.0]
    collinear = [(0.0, 0.0, 0.0), (100.0, 0.0, 0.0), (250.0, 0.0, 0.0)]
    assert registration_geometry(collinear, [[0, 1, 2]])[0] == [0.0]
    nearly = [(0.0, 0.0, 0.0), (1000.0, 0.0, 0.0), (500.0, 1.0, 0.0)]
    assert registration_geometry(nearly, [[0, 1, 2]])[0] == [500.0]
    # four spheres: the best triple counts (the collinear three alone would give 0)
    four = [*collinear, (0.0, 40.0, 0.0)]
    assert registration_geometry(four, [[0, 1, 2, 3]])[0] == [0.5 * 250.0 * 40.0]
    # fewer than three registration spheres: no triangle
    assert registration_geometry(right, [[0, 1]]) == ([0.0], [0])
    assert registration_geometry(right, []) == ([], [])


def test_later_stations_use_only_the_common_spheres() -> None:
    centres = [(0.0, 0.0, 0.0), (100.0, 0.0, 0.0), (200.0, 0.0, 0.0), (0.0, 300.0, 0.0)]
    # station 2 sees sphere 3 for the first time: it is not a registration sphere there
    areas, depths = registration_geometry(centres, [[0, 1, 2], [0, 1, 2, 3], [0, 2, 3]])
    assert areas == [0.0, 0.0, 0.5 * 200.0 * 300.0]
    assert depths == [0, 1, 1]


def test_depth_on_a_hand_built_chain() -> None:
    centres = [(100.0 * i, 37.0 * i * i, 5.0 * i) for i in range(7)]
    measured = [
        [0, 1, 2],           # station 1 sets the frame                       depth 0
        [0, 1, 2, 3, 4, 5],  # registers on 0, 1, 2 (from station 1)          depth 1
        [3, 4, 5, 6],        # registers on 3, 4, 5 (first seen at station 2) depth 2
        [4, 5, 6],           # 4, 5 from station 2 (depth 1), 6 from 3 (depth 2) → 1 + 1
        [2, 6, 5],           # 2 goes back to station 1's frame directly       depth 1
        [6, 0, 3],           # 0 from station 1                                depth 1
    ]
    areas, depths = registration_geometry(centres, measured)
    assert depths == [0, 1, 2, 2, 1, 1]
    assert (areas, depths) == reference(centres, measured)
    # a later station with no common sphere cannot be registered: it starts its own frame
    assert registration_geometry(centres, [[0, 1, 2], [3, 4, 5]])[1] == [0, 0]


def test_matches_the_definition_on_random_chains() -> None:
    rng = np.random.default_rng(7)
    for _ in range(60):
        n_spheres = int(rng.integers(0, 9))
        centres = [tuple(float(x) for x in row) for row in rng.normal(0.0, 300.0, (n_spheres, 3))]
        if n_spheres and rng.random() < 0.3:  # some collinear and repeated centres too
            centres[-1] = centres[0]
        measured = [sorted(rng.choice(n_spheres, int(rng.integers(0, n_spheres + 1)), replace=False).tolist())
                    for _ in range(int(rng.integers(0, 7)))] if n_spheres else [[] for _ in range(2)]
        areas, depths = registration_geometry(centres, measured)
        ref_areas, ref_depths = reference(centres, measured)
        assert depths == ref_depths
        np.testing.assert_allclose(areas, ref_areas, rtol=1e-12, atol=1e-9)


def test_real_plan_on_the_simple_cell() -> None:
    r = lrplan.run(simple_cell(), time_limit_s=60, clock=_frozen)  # the status from the work, not the speed
    p = r.program
    assert p.stations_proven and p.n_stations >= 2 and not check_program(p)
    # the four spheres sit on the corners of a square of side 400·√2 mm: every triple is
    # half the square, 160000 mm²
    for st in p.stations:
        assert math.isclose(st.registration_area_mm2, 160000.0, rel_tol=1e-12)
    assert [st.registration_depth for st in p.stations] == [0] + [1] * (p.n_stations - 1)
    assert math.isclose(p.min_registration_area_mm2, 160000.0, rel_tol=1e-12)
    index = {s.name: j for j, s in enumerate(p.spheres)}
    measured = [[index[m.sphere] for m in st.spheres] for st in p.stations]
    ref_areas, ref_depths = reference([s.center_mm for s in p.spheres], measured)
    assert [st.registration_depth for st in p.stations] == ref_depths
    np.testing.assert_allclose([st.registration_area_mm2 for st in p.stations], ref_areas, rtol=1e-12)


def test_real_plan_with_collinear_spheres_reports_zero_area() -> None:
    line = [ToolingSphere(f"L{j}", np.array([x, 450.0, 50.0]), 19.05)
            for j, x in enumerate([-300.0, -100.0, 100.0, 300.0])]
    p = lrplan.plan(simple_cell(spheres=line), time_limit_s=60, clock=_frozen)
    assert p.n_stations >= 2 and not check_program(p)
    assert all(st.registration_area_mm2 < 1e-6 for st in p.stations)
    assert p.min_registration_area_mm2 < 1e-6


def test_program_property_and_check() -> None:
    p = sample_program()
    assert p.min_registration_area_mm2 == min(st.registration_area_mm2 for st in p.stations) > 0.0
    assert sample_program(empty=True).min_registration_area_mm2 == 0.0
    assert not check_program(p)
    stale = dataclasses.replace(p, stations=(dataclasses.replace(p.stations[0], registration_area_mm2=1.0),
                                             *p.stations[1:]))
    assert any("registration" in problem for problem in check_program(stale))


def _chain_program() -> Program:
    """A sample program with a depth-2 station and a collinear (zero-area) one."""
    p = sample_program(4, 8)
    stations = list(p.stations)
    stations[2] = dataclasses.replace(stations[2], registration_depth=2)
    stations[3] = dataclasses.replace(stations[3], registration_area_mm2=0.0, registration_depth=3)
    return dataclasses.replace(p, stations=tuple(stations))


@pytest.mark.parametrize("ext", [".json", ".lrp.xml", "_plan.usda"])
def test_round_trips_keep_the_fields(tmp_path: Path, ext: str) -> None:
    p = _chain_program()
    out = tmp_path / f"program{ext}"
    exporters.write(p, out)
    with pytest.raises(FormatError, match="registration area/depth"):
        exporters.read(out)  # the made-up depths do not follow from the spheres: refused on reading
    q = exporters.read(out, check=False)
    written = for_output(p)  # the program as written: rounded
    assert q == written
    assert [st.registration_depth for st in q.stations] == [0, 1, 2, 3]
    assert [st.registration_area_mm2 for st in q.stations] == [
        st.registration_area_mm2 for st in written.stations]


def test_files_without_the_fields_read_with_the_defaults(tmp_path: Path) -> None:
    p = sample_program()
    d = pjson.to_dict(p)
    for st in d["stations"]:
        del st["registration_area_mm2"], st["registration_depth"]
    old = tmp_path / "old.json"
    old.write_text(json.dumps(d), encoding="utf-8")
    q = pjson.read(old)
    assert all(st.registration_area_mm2 == 0.0 and st.registration_depth == 0 for st in q.stations)
    assert q == for_output(dataclasses.replace(p, stations=tuple(
        dataclasses.replace(st, registration_area_mm2=0.0, registration_depth=0) for st in p.stations)))
    root = pxml.to_element(p)
    for reg in root.iter(f"{{{pxml.NS}}}Registration"):
        del reg.attrib["triangleArea"], reg.attrib["depth"]
    from lxml import etree

    r = pxml.loads(etree.tostring(root), "old.lrp.xml")
    assert r == q


def test_schemas_refuse_bad_values() -> None:
    p = sample_program()
    d = pjson.to_dict(p)
    d["stations"][1]["registration_depth"] = -1
    with pytest.raises(FormatError, match="registration_depth"):
        pjson.validate(d)
    text = pxml.dumps(p).replace(b'depth="1"', b'depth="one"', 1)
    with pytest.raises(FormatError, match="depth"):
        pxml.loads(text)


def test_usd_prims_carry_the_fields(tmp_path: Path) -> None:
    from lrplan.exporters import usd as pusd
    from pxr import Usd

    p = _chain_program()
    out = tmp_path / "c_plan.usda"
    pusd.write(p, out)
    stage = Usd.Stage.Open(str(out))
    for st in for_output(p).stations:  # the prims hold the program as written (rounded)
        prim = stage.GetPrimAtPath(f"/Cell/InspectionPlan/Station_{st.index:03d}")
        assert prim.GetAttribute("inspection:station:registrationAreaMm2").Get() == st.registration_area_mm2
        assert prim.GetAttribute("inspection:station:registrationDepth").Get() == st.registration_depth
    scope = stage.GetPrimAtPath("/Cell/InspectionPlan")
    assert scope.GetAttribute("inspection:plan:minRegistrationAreaMm2").Get() == 0.0
    assert pusd.check_prims(stage, p) == []
    # an edited depth is caught
    layer = stage.GetRootLayer()
    depth = "/Cell/InspectionPlan/Station_002.inspection:station:registrationDepth"
    layer.GetAttributeAtPath(depth).default = 5
    assert any("registrationDepth" in problem for problem in pusd.check_prims(stage, p))


def test_dmis_and_qif_mention_the_registration(tmp_path: Path) -> None:
    p = sample_program()
    exporters.write(p, tmp_path / "p.dmi")
    text = (tmp_path / "p.dmi").read_text(encoding="ascii")
    assert text.count("$$ registration triangle area") == p.n_stations
    assert "chain depth 1" in text
    exporters.write(p, tmp_path / "p.qif")
    qif = (tmp_path / "p.qif").read_text(encoding="utf-8")
    assert qif.count('name="registrationAreaMm2"') == p.n_stations
    assert f'value="{round(p.stations[2].registration_area_mm2, 3)!r}"' in qif  # 0.001 mm² (for_output)


def test_figure_table_and_cli_summary(monkeypatch: pytest.MonkeyPatch) -> None:
    from lrplan.app import cli
    from lrplan.exporters import figures

    p = sample_program(45, 60)
    rows = figures.station_rows(p)
    assert all(len(r) == len(figures.TABLE_HEADER) == len(figures.COLUMN_WIDTHS) for r in rows)
    assert math.isclose(sum(figures.COLUMN_WIDTHS), 1.0)
    assert rows[0][-2:] == [f"{p.stations[0].registration_area_mm2 / 100:.0f}", "0"]
    assert figures.area_cm2(0.0) == "0.0" and figures.area_cm2(1234.0) == "12.3"
    summary = cli._summary(p, {})
    assert summary["min_registration_area_mm2"] == round(p.min_registration_area_mm2, 6)
    # the terminal table fits 80 columns even when the console is wider
    monkeypatch.setenv("COLUMNS", "200")
    buf = io.StringIO()
    monkeypatch.setattr("sys.stdout", buf)
    cli._print_table(p, {"total_s": 1.0}, cli._cycle_proof(_NoCycle()))
    table = [line for line in buf.getvalue().splitlines() if line[:1] in "┏┃┡│└"]
    assert table and max(len(line) for line in table) <= 80
    assert "reg cm²" in table[1]
    assert any(f" {p.stations[2].registration_area_mm2 / 100:.0f}│" in line for line in table)


class _NoCycle:
    stats: dict[str, object] = {}
    sequence_proven = True
