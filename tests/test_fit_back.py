"""A program measures what it names: for every feature of the three NIST parts, the demo
cell and a generated cell, a least-squares fit of the declared type through the hits the
QIF, DMIS and program-XML outputs give recovers the nominal (0.01 mm, 0.1°), with the hit
counts the strategy asks for (tests/fitback.py says how each file is read)."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import lrplan
import numpy as np
import pytest
from conftest import shared_path
from fitback import Declared, from_dmis, from_qif, from_xml, problems
from lrplan.exporters import dmis, qif, xml
from lrplan.model.cell import (
    CircleNominal,
    CylinderNominal,
    LineNominal,
    PlaneNominal,
    SlotNominal,
    SphereNominal,
)
from lrplan.model.strategy import DerivationOptions, candidates, hits, measured_as

CELL = Path(__file__).parent / "data" / "step" / "cell.yaml"
NIST = {
    "ctc01": ("nist_ctc_01_asme1_ap242-e1.stp", "nist_ctc_01_asme1_ap242.qif"),
    "ctc05": ("nist_ctc_05_asme1_ap242-e1.stp", "nist_ctc_05_asme1_ap242.qif"),
    "ftc06": ("nist_ftc_06_asme1_ap242-e2.stp", "nist_ftc_06_asme1_ap242.qif"),
}


def _cell(which: str) -> lrplan.Cell:
    if which in NIST:
        from lrplan.importers.step import step_cell

        step, features = NIST[which]
        return step_cell(
            shared_path("data", "cad", step),
            shared_path("data", "cad", features),
            CELL,
            translate_mm=(0, 0, 100),
        )
    from example_cells import generate_cell  # examples/, on the path through conftest
    from lrplan.app.example import example_cell

    return example_cell() if which == "demo" else generate_cell(3, "small")


@pytest.fixture(scope="module", params=[*NIST, "demo", "generated"])
def outputs(request: pytest.FixtureRequest) -> tuple[lrplan.Cell, lrplan.Program, dict[str, list[Declared]]]:
    cell = _cell(request.param)
    program = lrplan.plan(cell, time_limit_s=30)
    return (
        cell,
        program,
        {
            "qif": from_qif(qif.dumps(program)),
            "xml": from_xml(xml.dumps(program)),
            "dmis": from_dmis(dmis.dumps(program)),
        },
    )


@pytest.mark.parametrize("fmt", ["qif", "xml", "dmis"])
def test_every_declared_feature_fits_back(outputs: tuple, fmt: str) -> None:  # type: ignore[type-arg]
    cell, program, declared = outputs
    feats = declared[fmt]
    bad = [p for f in feats for p in problems(f)]
    assert not bad, "\n".join(bad[:20])
    n_points = sum(1 if f.nominal is not None else len(f.points_mm) for f in cell.features)
    if fmt == "dmis":  # only the measured features have MEAS blocks
        measured = {fm.feature for st in program.stations for fm in st.features}
        n_points = sum(
            1 if f.nominal is not None else len(f.points_mm) for f in cell.features if f.name in measured
        )
    assert len(feats) == n_points


def test_the_nist_parts_declare_what_they_measure(outputs: tuple) -> None:  # type: ignore[type-arg]
    cell, _, declared = outputs
    if not any(f.nominal is not None for f in cell.features):
        pytest.skip("points-only features: each hit is its own point")
    kinds = Counter(f.kind for f in declared["qif"])
    # every cylinder/circle/sphere is declared with enough hits: no coplanar cylinder, no 1-point sphere
    assert kinds["cylinder"] + kinds["edge circle"] + kinds["circle"] + kinds["wall circle"] > 0
    for f in declared["qif"]:
        if f.kind == "cylinder":
            levels = np.unique(
                np.round(
                    (f.hits - f.hits[0]) @ (f.nominal["direction"] / np.linalg.norm(f.nominal["direction"])),
                    3,
                )
            )
            assert len(levels) >= 2, f.name


#: what the NIST parts' QIF files hold that is neither a full cylinder nor a plain feature:
#: cylindrical segments, lines and datum targets (point, line, area), by part
SPECIAL = {"ctc01": (0, 2, 0), "ctc05": (3, 6, 2), "ftc06": (18, 4, 4)}


def test_segments_lines_and_targets_are_declared_as_what_they_are(outputs: tuple) -> None:  # type: ignore[type-arg]
    """Every cylindrical segment is declared a segment (its hits inside its arc), every line a
    line, every datum target a target, in each format (the fit-back test checks their hits)."""
    cell, _, declared = outputs
    name = cell.source.rsplit("/", 1)[-1]
    part = next((k for k, (step, _) in NIST.items() if step == name), None)
    if part is None:
        pytest.skip("no QIF source")
    segments, lines, targets = SPECIAL[part]
    got = [f for f in cell.features if isinstance(f.nominal, CylinderNominal) and f.nominal.arc_deg]
    assert len(got) == segments
    assert sum(isinstance(f.nominal, LineNominal) and f.kind == "line" for f in cell.features) == lines
    assert sum(f.kind == "datum_target" for f in cell.features) == targets
    from lrplan.visibility.onpart import probe_points, surface_of

    new = [f for f in cell.features if f in got or f.kind in ("line", "datum_target")]
    on = probe_points(surface_of(cell.meshes), np.concatenate([f.points_mm for f in new]),
                      np.concatenate([f.normals for f in new]))
    assert on.ok.all(), f"{int((~on.ok).sum())} targets of lines, segments or datum targets off the part"
    for fmt in ("qif", "xml", "dmis"):
        kinds = Counter(f.kind for f in declared[fmt])
        measured = {f.name for f in declared[fmt]}
        want_seg = segments if fmt != "dmis" else sum(1 for f in got if _label(f.name) in measured)
        assert kinds["cylinder segment"] == want_seg, fmt
        if fmt != "dmis":
            assert kinds["line"] >= lines, fmt  # lines, and line datum targets


def _label(name: str) -> str:
    from lrplan.exporters.dmis import LabelAllocator

    return LabelAllocator.sanitize(name, "F")


NOMINALS = {
    "hole circle": CircleNominal(np.array([10.0, 5.0, 3.0]), np.array([0.0, 0.0, 1.0]), 20.0),
    "boss circle": CircleNominal(np.array([10.0, 5.0, 3.0]), np.array([0.0, 0.6, 0.8]), 12.0, internal=False),
    "bore": CylinderNominal(np.array([0.0, 0.0, 50.0]), np.array([0.0, 0.0, -1.0]), 20.0, 40.0),
    "deep narrow bore": CylinderNominal(np.array([0.0, 0.0, 50.0]), np.array([0.0, 0.0, -1.0]), 4.0, 40.0),
    "pin": CylinderNominal(np.array([0.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]), 8.0, 30.0, internal=False),
    "plane": PlaneNominal(
        np.array([0.0, 0.0, 0.0]),
        np.array([0.0, 0.0, 1.0]),
        np.array([[0, 0, 0], [100, 0, 0], [100, 50, 0], [0, 50, 0]], dtype=float),
    ),
    "sphere": SphereNominal(np.array([5.0, 5.0, 5.0]), 25.4),
    "fillet segment": CylinderNominal(np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]), 10.0, 20.0, False,
                                      np.array([1.0, 0.0, 0.0]), 90.0),
    "bore segment": CylinderNominal(np.array([5.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]), 30.0, 8.0, True,
                                    np.array([0.0, 0.0, -1.0]), 141.0),
    "segment of unknown length": CylinderNominal(np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]), 10.0,
                                                 0.0, False, np.array([1.0, 0.0, 0.0]), 120.0),
    "edge line": LineNominal(np.array([1.0, 2.0, 3.0]), np.array([0.0, 0.0, -1.0]), 31.75,
                             np.array([1.0, 0, 0])),
    "slot": SlotNominal(
        np.array([0.0, 0.0, 0.0]),
        np.array([0.0, 0.0, 1.0]),
        np.array([1.0, 1.0, 0.0]) / np.sqrt(2),
        10.0,
        40.0,
    ),
}


def _declared(name: str, kind: str, nominal: object, pts: np.ndarray) -> Declared:
    n = nominal
    if isinstance(n, CylinderNominal) and measured_as(kind, n) == "edge circle":
        return Declared(
            name,
            "edge circle",
            {
                "centre": n.axis_point_mm,
                "axis": n.direction,
                "diameter": n.diameter_mm,
                "length": n.length_mm,
            },
            pts,
        )
    if isinstance(n, CylinderNominal) and n.arc_start is not None:
        what = "arc" if measured_as(kind, n) == "arc" else "cylinder segment"
        return Declared(name, what, {"point": n.axis_point_mm, "direction": n.direction,
                                     "diameter": n.diameter_mm, "arc_start": n.arc_start,
                                     "arc_deg": float(n.arc_deg or 0)}, pts)
    if isinstance(n, CylinderNominal):
        return Declared(
            name,
            "cylinder",
            {"point": n.axis_point_mm, "direction": n.direction, "diameter": n.diameter_mm},
            pts,
        )
    if isinstance(n, LineNominal):
        return Declared(name, "line", {"start": n.start_mm, "direction": n.direction, "length": n.length_mm},
                        pts)
    if isinstance(n, CircleNominal):
        return Declared(
            name,
            "wall circle" if kind == "cylinder" else "circle",
            {"centre": n.centre_mm, "axis": n.axis, "diameter": n.diameter_mm},
            pts,
        )
    if isinstance(n, PlaneNominal):
        return Declared(name, "plane", {"point": n.point_mm, "normal": n.normal}, pts)
    if isinstance(n, SphereNominal):
        return Declared(name, "sphere", {"centre": n.centre_mm, "diameter": n.diameter_mm}, pts)
    assert isinstance(n, SlotNominal)
    return Declared(
        name,
        "slot",
        {
            "centre": n.centre_mm,
            "axis": n.axis,
            "length_direction": n.length_direction,
            "width": n.width_mm,
            "length": n.length_mm,
        },
        pts,
    )


@pytest.mark.parametrize("name", sorted(NOMINALS))
def test_every_candidate_pattern_of_every_kind_fits_back(name: str) -> None:
    """Every hit pattern the strategy may choose (not only the first) determines its feature."""
    nominal = NOMINALS[name]
    cands = candidates(nominal, DerivationOptions())
    assert cands
    for c in cands:
        assert not problems(_declared(name, c.kind, nominal, hits(c.kind, nominal, c.points)))


def test_a_hit_outside_a_segments_arc_or_a_lines_ends_fails_the_fit_back() -> None:
    """The check itself: a segment's hit moved outside its arc, a line's hits bunched or past
    its end, are caught (so a full-cylinder pattern on a segment could not pass)."""
    seg = NOMINALS["fillet segment"]
    c = candidates(seg, DerivationOptions())[0]
    assert not problems(_declared("s", c.kind, seg, c.points))
    whole = CylinderNominal(seg.axis_point_mm, seg.direction, 10.0, 20.0, False)
    full = candidates(whole, DerivationOptions())
    assert any(problems(_declared("s", d.kind, seg, d.points)) for d in full if d.kind == "cylinder")
    line = NOMINALS["edge line"]
    c = candidates(line, DerivationOptions())[0]
    h = hits(c.kind, line, c.points)
    assert np.allclose(np.ptp((h - line.start_mm) @ line.direction), 0.8 * line.length_mm)
    assert not problems(_declared("l", c.kind, line, h))
    assert problems(_declared("l", c.kind, line, h + 2.0 * line.length_mm * line.direction))
    bunched = h[:1].repeat(3, axis=0) + [[0, 0, 0.1], [0, 0, 0], [0, 0, 0.2]]
    assert problems(_declared("l", c.kind, line, bunched))


def test_a_wide_segment_is_measured_over_windows_a_beam_within_delta_reaches() -> None:
    """A 141° segment at Δ 45°: windows of ±35° inside its arc, the middle first; each pattern
    determines the segment and lies inside the arc; a 60° segment is one window, all of it."""
    from lrplan.model.strategy import segment_windows

    seg = NOMINALS["bore segment"]
    o = DerivationOptions()
    wins = segment_windows(np.radians(141.0), o)
    assert len(wins) >= 3 and all(np.isclose(hi - lo, np.radians(70.0)) for lo, hi in wins)
    assert abs((wins[0][0] + wins[0][1]) / 2 - np.radians(70.5)) < 1e-9  # the middle first
    assert min(lo for lo, _ in wins) >= 0.05 * np.radians(141.0) - 1e-12
    assert max(hi for _, hi in wins) <= 0.95 * np.radians(141.0) + 1e-12
    for c in candidates(seg, o):
        assert not problems(_declared("s", c.kind, seg, c.points))
    whole = [(0.05 * np.radians(60.0), 0.95 * np.radians(60.0))]
    assert np.allclose(segment_windows(np.radians(60.0), o), whole)


def test_a_segment_of_unknown_length_is_measured_as_its_arc_and_says_so() -> None:
    from lrplan.model.strategy import strategy_comments

    seg = NOMINALS["segment of unknown length"]
    c = candidates(seg, DerivationOptions())[0]
    assert c.measured_as == "arc" and measured_as(c.kind, seg) == "arc"
    assert any("MEASURED AS ITS ARC" in line for line in strategy_comments(c.kind, seg))


def test_a_bore_too_deep_for_delta_is_measured_as_its_edge_circle_and_says_so() -> None:
    assert candidates(NOMINALS["bore"], DerivationOptions())[0].kind == "cylinder"  # ±36° of its far wall
    first = candidates(NOMINALS["deep narrow bore"], DerivationOptions())[0]  # Ø4: reached 1 mm deep
    assert first.kind == "hole" and first.measured_as == "edge circle" and "reachable to" in first.why
    # asking for 90° of arc (a tighter diameter): at Δ 45° a bore's wall gives too little
    strict = candidates(NOMINALS["bore"], DerivationOptions(min_wall_arc_deg=90.0))[0]
    assert strict.measured_as == "edge circle" and "90° of arc" in strict.why


def test_the_counts_are_options_never_below_the_minimum() -> None:
    many = candidates(NOMINALS["sphere"], DerivationOptions(sphere_points=9))[0]
    few = candidates(NOMINALS["sphere"], DerivationOptions(sphere_points=2))[0]
    assert len(many.points) == 9 and len(few.points) == 5
    wall = candidates(
        NOMINALS["pin"], DerivationOptions(cylinder_levels=3, level_points=4, max_incidence_deg=60.0)
    )[0]
    assert len(wall.points) == 12
