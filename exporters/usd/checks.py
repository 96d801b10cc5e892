"""Checking an annotated stage against its program (:func:`check_prims`): the summary, the
stations (attributes and places), the cell frame and every feature's annotated prim.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from lrplan.assembly.program import Program, for_output

from .authoring import _feature_assignments, summary
from .frame import _Frame, cell_root_prim, plan_scope_path, station_prim_name

ATTR_TOLERANCE = 1e-9  # relative, for geometry stored in stage units


def _same(a: Any, b: Any) -> bool:
    """Equal values; a value of another type (an edited attribute) is simply not equal."""
    if isinstance(a, bool) != isinstance(b, bool):
        return False
    if isinstance(b, float) or isinstance(a, float):
        if not (isinstance(a, int | float) and isinstance(b, int | float)):
            return False
        fa, fb = float(a), float(b)
        return (math.isnan(fa) and math.isnan(fb)) or fa == fb
    try:
        return bool(a == b)
    except (TypeError, ValueError):
        return False


def check_prims(stage: Any, program: Program) -> list[str]:
    """Differences between the plan prims of ``stage`` and ``program`` (empty: they agree).

    The prims hold the program as written (:func:`lrplan.assembly.program.for_output`, rounded).
    """
    program = for_output(program)
    from pxr import Usd, UsdGeom

    problems: list[str] = []
    plan_path = plan_scope_path(stage)
    scope = stage.GetPrimAtPath(plan_path)
    if not scope:
        return [f"{plan_path} is missing"]

    def expect(prim: Any, name: str, want: Any) -> None:
        attr = prim.GetAttribute(name)
        got = attr.Get() if attr else None
        if got is None:
            problems.append(f"{prim.GetPath()}.{name} is missing")
            return
        if isinstance(want, list | tuple):
            if isinstance(got, str | bytes) or not hasattr(got, "__len__"):
                problems.append(f"{prim.GetPath()}.{name} is {got!r}, the program says {list(want)}")
                return
            got_l = list(got)
            if len(got_l) != len(want) or not all(_same(g, w) for g, w in zip(got_l, want, strict=False)):
                problems.append(f"{prim.GetPath()}.{name} is {got_l}, the program says {list(want)}")
        elif not _same(got, want):
            problems.append(f"{prim.GetPath()}.{name} is {got!r}, the program says {want!r}")

    def expect_added(prim: Any, name: str, want: Any, default: Any) -> None:
        # an attribute added after the first release: a plan written before it has neither
        # the attribute nor the field (the stored program reads with the default)
        if prim.GetAttribute(name) or not _same(want, default):
            expect(prim, name, want)

    s = summary(program)
    expect(scope, "inspection:plan:stationCount", s["stations"])
    expect(scope, "inspection:plan:lowerBound", s["lowerBound"])
    expect(scope, "inspection:plan:cycleSeconds", s["cycleSeconds"])
    expect(scope, "inspection:plan:status", s["status"])
    expect(scope, "inspection:plan:method", s["method"])
    expect_added(scope, "inspection:plan:minRegistrationAreaMm2", s["minRegistrationAreaMm2"], 0.0)
    # all prims: in a plan layer opened alone the parent is an over, not a definition
    stations = [c for c in scope.GetFilteredChildren(Usd.PrimAllPrimsPredicate)
                if c.GetName().startswith("Station_")]
    if [c.GetName() for c in stations] != [station_prim_name(st.index) for st in program.stations]:
        problems.append(f"{plan_path} has stations {[c.GetName() for c in stations]}, "
                        f"the program has {program.n_stations}")
    stored_attr = scope.GetAttribute("inspection:plan:cellToStage")
    stored = stored_attr.Get() if stored_attr else None
    if stored is None:
        return [*problems, f"{plan_path}.inspection:plan:cellToStage is missing"]
    try:
        matrix = np.array(stored, dtype=np.float64)
    except (TypeError, ValueError):
        matrix = np.zeros(0)
    if matrix.shape != (4, 4) or not np.all(np.isfinite(matrix)) or abs(np.linalg.det(matrix[:3, :3])) == 0:
        return [*problems, f"{plan_path}.inspection:plan:cellToStage is not a finite invertible matrix4d"]
    frame = _Frame(matrix)  # the plan layer alone lacks the cell prim
    root = cell_root_prim(stage)
    if root is not None and root.IsDefined():
        now = _Frame.of_stage(stage).matrix
        if not np.allclose(now, frame.matrix, rtol=1e-9, atol=1e-9 * max(1.0, float(np.abs(now).max()))):
            problems.append(f"{root.GetPath()} (the cell frame) moved or changed units since the plan "
                            "was written")
    xcache = UsdGeom.XformCache(Usd.TimeCode.Default())
    # stations are placed in the scope's space (cellToScope); a plan written before that
    # placed them in world space with !resetXformStack!
    scoped = scope.GetAttribute("inspection:plan:cellToScope")
    scoped_m = scoped.Get() if scoped else None
    placed = frame if scoped_m is None else _Frame(np.array(scoped_m, dtype=np.float64))
    for st in program.stations:
        prim = stage.GetPrimAtPath(plan_path.AppendChild(station_prim_name(st.index)))
        if not prim:
            continue
        expect(prim, "inspection:station:index", st.index)
        expect(prim, "inspection:station:zMm", st.z_mm)
        expect(prim, "inspection:station:thetaDeg", st.theta_deg)
        expect(prim, "inspection:station:travelSeconds", st.travel_s)
        expect(prim, "inspection:station:spheresMeasured", [m.sphere for m in st.spheres])
        expect(prim, "inspection:station:commonSpheres", list(st.common_spheres))
        expect(prim, "inspection:station:features", [f.feature for f in st.features])
        expect_added(prim, "inspection:station:registrationAreaMm2", st.registration_area_mm2, 0.0)
        expect_added(prim, "inspection:station:registrationDepth", st.registration_depth, 0)
        pos = np.array((xcache.GetLocalToWorldTransform(prim) if scoped_m is None
                        else UsdGeom.Xformable(prim).GetLocalTransformation()).ExtractTranslation())
        want = placed.points(np.array(st.source_mm))[0]
        if not np.allclose(pos, want, rtol=ATTR_TOLERANCE, atol=ATTR_TOLERANCE * frame.length_scale):
            problems.append(f"{prim.GetPath()} is at {pos.tolist()}, the station's source is at "
                            f"{want.tolist()} (stage units)")
    missing = _feature_problems(stage, program, expect)  # expect appends to problems
    return problems + missing


def _feature_problems(stage: Any, program: Program, expect: Callable[[Any, str, Any], None]) -> list[str]:
    """Each feature's annotated prim exists and agrees (``expect`` records disagreements)."""
    from pxr import Usd

    by_name: dict[str, Any] = {}
    for prim in Usd.PrimRange(stage.GetPseudoRoot(), Usd.PrimAllPrimsPredicate):
        attr = prim.GetAttribute("inspection:plan:featureName")
        value = attr.Get() if attr and attr.HasAuthoredValue() else None
        if isinstance(value, str):
            by_name.setdefault(value, prim)
    missing = []
    assigned = _feature_assignments(program)
    for f in program.features:
        prim = by_name.get(f.name)
        if prim is None:
            missing.append(f"feature {f.name!r} has no annotated prim")
            continue
        entries = assigned.get(f.name, [])
        expect(prim, "inspection:plan:station", entries[0][0] if entries else 0)
        expect(prim, "inspection:plan:incidenceDeg", entries[0][1].incidence_deg if entries else math.nan)
    return missing
