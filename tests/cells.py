"""Small hand-built cells for tests (mm, degrees)."""

from __future__ import annotations

import numpy as np
import trimesh
from lrplan.model.cell import (
    Cell,
    Feature,
    MeshPart,
    Sampling,
    Sensor,
    ToolingSphere,
    Track,
    Turntable,
    VisibilityOptions,
)


def box_part(
    extents: tuple[float, float, float],
    center: tuple[float, float, float],
    name: str = "box",
    rotating: bool = True,
) -> MeshPart:
    m = trimesh.creation.box(extents=extents)
    m.apply_translation(center)
    return MeshPart(
        name, np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64), rotating
    )


def simple_cell(**overrides: object) -> Cell:
    """A 400 mm cube on the table, radar 3 m away on +x, four spheres, four features."""
    features = [
        Feature(
            f"P{i}",
            "surface_point",
            np.array([[200.0 * np.cos(a), 200.0 * np.sin(a), 300.0]]),
            np.array([[np.cos(a), np.sin(a), 0.0]]),
            45.0,
        )
        for i, a in enumerate(np.radians([0.0, 90.0, 180.0, 270.0]))
    ]
    spheres = [
        ToolingSphere(f"TS{j}", np.array([400.0 * np.cos(a), 400.0 * np.sin(a), 50.0]), 19.05)
        for j, a in enumerate(np.radians([45.0, 135.0, 225.0, 315.0]))
    ]
    cell = Cell(
        name="simple",
        turntable=Turntable(speed_deg_s=10.0),
        track=Track(origin_mm=np.array([3000.0, 0.0, 0.0]), z_min_mm=0.0, z_max_mm=1000.0, speed_mm_s=100.0),
        sensor=Sensor(range_min_mm=100.0, range_max_mm=10000.0, elevation_min_deg=-80, elevation_max_deg=80),
        features=features,
        spheres=spheres,
        meshes=[box_part((400.0, 400.0, 400.0), (0.0, 0.0, 300.0))],
        sampling=Sampling(z_step_mm=250.0, theta_step_deg=30.0),
        visibility=VisibilityOptions(points_on_part=False),  # synthetic points beside the box
    )
    for k, v in overrides.items():
        setattr(cell, k, v)
    return cell


def small_case(n_z: int = 1, n_theta: int = 8) -> tuple[Cell, object, object]:
    """(cell, configurations, visibility) of :func:`simple_cell` on an n_z × n_theta grid:
    the small case the accuracy tests check against brute force."""
    from lrplan.model.cell import validate_cell
    from lrplan.model.kinematics import grid
    from lrplan.visibility.engine import compute_visibility

    cell = validate_cell(simple_cell())
    conf = grid(cell, n_z=n_z, n_theta=n_theta)
    return cell, conf, compute_visibility(cell, conf)


def budget_problem(cell: Cell, conf: object, vis: object, inst: object, strategy: str,
                   calibration_um: float | None = None) -> tuple[Cell, object, object]:
    """(a copy of ``cell`` registered by ``strategy``, its u95 floor, the budget planner's
    ``_Problem`` with no target held): what the budget tests evaluate programs with."""
    import copy

    from lrplan.accuracy.budget import _NoiseCache, _Problem, floor_u95
    from lrplan.model.instrument import Registration

    cell = copy.deepcopy(cell)
    cell.registration = Registration(strategy, calibration_um)
    n_f = len(cell.features)
    floor = floor_u95(cell, inst, conf, vis.coverage, vis.spheres, cell.registration)  # type: ignore[attr-defined]
    prob = _Problem(cell, inst, conf, vis, np.full(n_f, np.inf), floor, np.zeros(n_f, dtype=bool),
                    _NoiseCache(cell, inst, conf))
    return cell, floor, prob
