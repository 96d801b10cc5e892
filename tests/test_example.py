"""The example cell generator and the shipped demo cell (plugin/example.py)."""

from __future__ import annotations

import copy
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from lrplan.cell import Cell, feature_points, validate_cell
from lrplan.errors import CellError
from lrplan.example import (
    RayScene,
    chain_reachable,
    example_cell,
    example_cell_path,
    generate_cell,
    point_visibility,
    sphere_visibility,
)
from lrplan.kinematics import grid

ROOT = Path(__file__).resolve().parents[1]
HAS_YAML = importlib.util.find_spec("lrplan.importers.yaml_cell") is not None


@pytest.fixture(scope="module")
def small() -> Cell:
    return generate_cell(0, "small")


@pytest.fixture(scope="module")
def small_visibility(small: Cell) -> tuple[np.ndarray, np.ndarray]:
    """(coverage, spheres) on the small cell's own grid: the engine's if present, else ours."""
    conf = grid(small)
    from lrplan import visibility

    if hasattr(visibility, "compute_visibility"):
        vis = visibility.compute_visibility(small, conf)
        return vis.coverage, vis.spheres
    scene = RayScene(small)
    pts, nrm, owner, delta = feature_points(small)
    seen = point_visibility(small, conf.z_mm, conf.theta_deg, pts, nrm, delta, scene)
    starts = np.r_[0, np.flatnonzero(np.diff(owner)) + 1]
    return (np.logical_and.reduceat(seen, starts, axis=1),
            sphere_visibility(small, conf.z_mm, conf.theta_deg, scene))


def _arrays(cell: Cell) -> list[np.ndarray]:
    out: list[np.ndarray] = []
    for m in cell.meshes:
        out += [m.vertices_mm, m.faces]
    for f in cell.features:
        out += [f.points_mm, f.normals, np.array([f.max_incidence_deg])]
    out += [s.center_mm for s in cell.spheres]
    return out


def _solids(cell: Cell) -> list[trimesh.Trimesh]:
    return [trimesh.Trimesh(m.vertices_mm, m.faces, process=False) for m in cell.meshes if m.rotating]


def test_deterministic_for_a_seed(small: Cell) -> None:
    again = generate_cell(0, "small")
    a, b = _arrays(small), _arrays(again)
    assert len(a) == len(b)
    assert all(x.shape == y.shape and np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert small.feature_names == again.feature_names
    assert [f.kind for f in small.features] == [f.kind for f in again.features]


def test_seeds_differ(small: Cell) -> None:
    other = generate_cell(1, "custom", triangles=20_000, features=300)
    p0, p1 = feature_points(small)[0], feature_points(other)[0]
    assert p0.shape != p1.shape or not np.allclose(p0, p1)
    s0 = np.array([s.center_mm for s in small.spheres])
    s1 = np.array([s.center_mm for s in other.spheres])
    assert np.abs(s0 - s1).max() > 1.0
    skin0 = next(m for m in small.meshes if m.name == "skin_panel")
    skin1 = next(m for m in other.meshes if m.name == "skin_panel")
    assert skin0.vertices_mm.shape != skin1.vertices_mm.shape or not np.allclose(
        skin0.vertices_mm, skin1.vertices_mm)


def test_small_cell_contents(small: Cell) -> None:
    assert small.n_triangles <= 50_000
    assert len(small.features) == 300
    assert (small.sampling.z_step_mm, small.sampling.theta_step_deg) == (100.0, 10.0)
    kinds = small.summary()["feature_kinds"]
    assert isinstance(kinds, dict) and set(kinds) == {"surface_point", "hole", "plane"}
    assert kinds["hole"] >= 50 and kinds["plane"] >= 10
    for f in small.features:
        assert 30.0 <= f.max_incidence_deg <= 45.0
        n = len(f.points_mm)
        assert {"surface_point": (1, 1), "hole": (4, 6), "plane": (3, 4)}[f.kind][0] <= n
        assert n <= {"surface_point": 1, "hole": 6, "plane": 4}[f.kind]
    assert len(small.spheres) == 6 and all(abs(s.radius_mm - 19.05) < 1e-9 for s in small.spheres)
    heights = sorted(s.center_mm[2] for s in small.spheres)
    assert heights[-1] - heights[0] > 300.0           # posts of different heights
    static = [m for m in small.meshes if not m.rotating]
    assert [m.name for m in static] == ["track_column"]
    # the panel stands ~2.5 m tall on the plate
    skin = next(m for m in small.meshes if m.name == "skin_panel")
    assert 2400.0 <= np.ptp(skin.vertices_mm[:, 2]) <= 2600.0
    validate_cell(copy.deepcopy(small))


def test_medium_and_scaling_knob() -> None:
    medium = generate_cell(3, "medium")
    assert 150_000 <= medium.n_triangles <= 250_000 and len(medium.features) == 500
    assert (medium.sampling.z_step_mm, medium.sampling.theta_step_deg) == (10.0, 10.0)
    custom = generate_cell(4, "custom", triangles=15_000, features=80, z_step_mm=50.0)
    assert 0.85 * 15_000 <= custom.n_triangles <= 1.15 * 15_000
    assert len(custom.features) == 80 and custom.sampling.z_step_mm == 50.0


def test_industrial_meets_the_paper_size() -> None:
    cell = generate_cell(0, "industrial")  # about 7 s
    assert cell.n_triangles >= 700_000
    assert len(cell.features) >= 776
    assert (cell.sampling.z_step_mm, cell.sampling.theta_step_deg) == (10.0, 10.0)


@pytest.mark.parametrize("kwargs", [{"size": "huge"}, {"size": "custom", "features": 0},
                                    {"size": "small", "triangles": 10}])
def test_bad_requests_are_cell_errors(kwargs: dict[str, object]) -> None:
    with pytest.raises(CellError, match="generate_cell"):
        generate_cell(0, **kwargs)


def test_features_on_the_surface_with_outward_normals(small: Cell) -> None:
    pts, nrm, _, _ = feature_points(small)
    rng = np.random.default_rng(1)
    pick = rng.choice(len(pts), 250, replace=False)
    v = np.concatenate([m.vertices_mm for m in small.meshes if m.rotating])
    offs = np.cumsum([0] + [len(m.vertices_mm) for m in small.meshes if m.rotating][:-1])
    f = np.concatenate([m.faces + o for m, o in zip([m for m in small.meshes if m.rotating], offs,
                                                     strict=True)])
    mesh = trimesh.Trimesh(v, f, process=False)
    _, dist, tri = trimesh.proximity.closest_point(mesh, pts[pick])
    assert dist.max() < 0.05
    assert np.einsum("ij,ij->i", mesh.face_normals[tri], nrm[pick]).min() > 0.999
    # outward: just outside along the normal is free space, just inside is in a solid
    solids = _solids(small)
    assert all(s.is_watertight and s.is_winding_consistent and s.volume > 0 for s in solids)
    out = np.zeros(len(pick), dtype=bool)
    inside = np.zeros(len(pick), dtype=bool)
    for s in solids:
        out |= s.contains(pts[pick] + 0.5 * nrm[pick])
        inside |= s.contains(pts[pick] - 0.5 * nrm[pick])
    assert not out.any()
    assert inside.all()


def test_spheres_are_outside_geometry(small: Cell) -> None:
    centers = np.array([s.center_mm for s in small.spheres])
    for s in _solids(small):
        _, dist, _ = trimesh.proximity.closest_point(s, centers)
        assert dist.min() > 19.05
        assert not s.contains(centers).any()


def test_everything_is_reachable_and_needs_several_stations(
        small: Cell, small_visibility: tuple[np.ndarray, np.ndarray]) -> None:
    coverage, spheres = small_visibility
    n_conf = len(coverage)
    assert spheres.sum(0).min() >= 0.3 * n_conf          # every sphere seen from many stations
    usable = chain_reachable(spheres, small.n_s)
    assert coverage[usable].any(0).all()                 # every feature coverable in one chain
    lower = _set_cover_optimum(coverage)
    upper = _greedy_chain(coverage, spheres, small.n_s)
    assert 4 <= lower <= upper <= 12, (lower, upper)


def test_own_sphere_check_agrees_with_the_engine(
        small: Cell, small_visibility: tuple[np.ndarray, np.ndarray]) -> None:
    conf = grid(small)
    mine = sphere_visibility(small, conf.z_mm, conf.theta_deg)
    assert (mine == small_visibility[1]).mean() > 0.99


def test_own_point_check_finds_an_occluder() -> None:
    # The panel hides a point behind it; with the table turned 180° the point is in front.
    cell = generate_cell(0, "custom", triangles=6_000, features=10)
    scene = RayScene(cell)
    src = np.array([[3380.0, 0.0, 1680.0]])
    skin_front = np.array([[1500.0, 0.0, 1680.0]])      # in free air in front of the panel
    behind = np.array([[-400.0, 0.0, 1680.0]])          # behind the panel
    assert not scene.blocked(src, skin_front, np.zeros(1))[0]
    assert scene.blocked(src, behind, np.zeros(1))[0]
    # the table turned by 180°: "behind" is now in front of the panel
    assert not scene.blocked(src, behind, np.full(1, 180.0))[0]


def test_chain_reachable_small_cases() -> None:
    s = np.array([[1, 1, 1, 0, 0], [0, 1, 1, 1, 0], [0, 0, 1, 1, 1], [1, 1, 0, 0, 0]], dtype=bool)
    assert chain_reachable(s, 2).tolist() == [True, True, True, True]
    alone = chain_reachable(s, 3)              # three starts, none links to another
    assert alone.sum() == 1 and not alone[3]
    s[1, 0] = True                             # 1 now shares 3 spheres with 0; 2 only 2
    assert chain_reachable(s, 3).tolist() == [True, True, False, False]
    assert not chain_reachable(s[3:], 3).any()


def test_shipped_cell_is_the_seed0_small_cell(small: Cell) -> None:
    path = example_cell_path()
    if not HAS_YAML or not path.exists():
        pytest.skip("shipped example cell or YAML reader not present")
    files = [p for p in path.parent.iterdir() if p.is_file()]
    assert sum(p.stat().st_size for p in files) <= 3 * 1024 * 1024
    shipped = example_cell()
    assert shipped.feature_names == small.feature_names
    assert [m.name for m in shipped.meshes] == [m.name for m in small.meshes]
    assert [m.rotating for m in shipped.meshes] == [m.rotating for m in small.meshes]
    for a, b in zip(_arrays(shipped), _arrays(small), strict=True):
        assert a.shape == b.shape
        assert np.allclose(a, b, atol=1e-6)
    assert shipped.sampling.z_step_mm == 100.0
    assert shipped.sensor.range_max_mm == small.sensor.range_max_mm


@pytest.mark.skipif(not HAS_YAML, reason="YAML cell writer not present")
def test_cli_writes_a_readable_cell(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sys.path.insert(0, str(ROOT / "examples"))
    try:
        import make_example_cell
    finally:
        sys.path.pop(0)
    rc = make_example_cell.main(["--seed", "2", "--size", "custom", "--triangles", "8000",
                                 "--features", "40", "-o", str(tmp_path / "out")])
    assert rc == 0 and "wrote" in capsys.readouterr().out
    from lrplan.importers.yaml_cell import read_cell

    cell = read_cell(tmp_path / "out" / "cell.yaml")
    assert len(cell.features) == 40 and len(cell.spheres) == 6
    assert make_example_cell.main(["--size", "custom", "--features", "0", "-o", str(tmp_path)]) == 1
    assert "generate_cell" in capsys.readouterr().err


# ----------------------------------------------------------------------------- helpers


def _set_cover_optimum(coverage: np.ndarray) -> int:
    """min Σ x s.t. every feature covered, solved by HiGHS (binary x)."""
    import highspy

    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    n, f = coverage.shape
    lp = highspy.HighsLp()
    lp.num_col_, lp.num_row_ = n, f
    lp.col_cost_ = np.ones(n)
    lp.col_lower_, lp.col_upper_ = np.zeros(n), np.ones(n)
    lp.row_lower_, lp.row_upper_ = np.ones(f), np.full(f, highspy.kHighsInf)
    csc = coverage.astype(bool)
    rows, cols = np.nonzero(csc.T)           # column-major: entries of configuration i
    order = np.lexsort((rows, cols))
    lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
    lp.a_matrix_.start_ = np.r_[0, np.cumsum(np.bincount(cols, minlength=n))].astype(np.int32)
    lp.a_matrix_.index_ = rows[order].astype(np.int32)
    lp.a_matrix_.value_ = np.ones(len(rows))
    lp.integrality_ = [highspy.HighsVarType.kInteger] * n
    h.passModel(lp)
    h.run()
    assert h.getModelStatus() == highspy.HighsModelStatus.kOptimal
    return int(round(h.getInfo().objective_function_value))


def _greedy_chain(coverage: np.ndarray, spheres: np.ndarray, n_s: int) -> int:
    """A feasible program (N_s rule, union of spheres so far): its station count."""
    covered = np.zeros(coverage.shape[1], dtype=bool)
    union = np.zeros(spheres.shape[1], dtype=bool)
    count = 0
    while not covered.all():
        ok = (spheres & union).sum(1) >= n_s if count else spheres.sum(1) >= n_s
        gain = np.where(ok, (coverage & ~covered).sum(1), -1)
        i = int(np.argmax(gain))
        assert gain[i] > 0, "greedy chain stuck"
        covered |= coverage[i]
        union |= spheres[i]
        count += 1
    return count
