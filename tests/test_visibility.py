"""Visibility on hand-built cells with known answers, and a brute-force cross-check."""

from __future__ import annotations

import numpy as np
import pytest
from lrplan.errors import LrplanError
from lrplan.model.cell import (
    Cell,
    Feature,
    MeshPart,
    Sensor,
    ToolingSphere,
    Track,
    Turntable,
    VisibilityOptions,
    feature_points,
)
from lrplan.model.kinematics import (
    Configurations,
    beam_angles,
    beam_sources,
    grid,
    rotation_matrices,
    table_to_cell,
)
from lrplan.visibility.engine import ANGLE, HEAD_LIMIT, OCCLUDED, RANGE, VISIBLE, compute_visibility
from lrplan.visibility.raycast import NumpyCaster, embree_available

ENGINES = ["numpy", pytest.param("embree", marks=pytest.mark.skipif(
    not embree_available(), reason="embreex is not installed"))]

X = np.array([1.0, 0.0, 0.0])


def plate(x: float, y: tuple[float, float] = (-100, 100), z: tuple[float, float] = (-100, 100),
          name: str = "wall", rotating: bool = True) -> MeshPart:
    """A rectangle in the plane x = const (two triangles sharing the diagonal)."""
    v = np.array([[x, y[0], z[0]], [x, y[1], z[0]], [x, y[1], z[1]], [x, y[0], z[1]]], dtype=float)
    return MeshPart(name, v, np.array([[0, 1, 2], [0, 2, 3]]), rotating)


def far_away() -> MeshPart:
    """Geometry that blocks nothing (a cell needs some)."""
    return plate(-9000.0, name="far")


def point(name: str, p: object, n: object = X, delta: float = 45.0) -> Feature:
    return Feature(name, "surface_point", np.array([p], dtype=float), np.array([n], dtype=float), delta)


def make_cell(features: list[Feature], meshes: list[MeshPart], spheres: list[ToolingSphere] | None = None,
              *, track_origin: object = (3000.0, 0.0, 0.0), sensor: Sensor | None = None,
              options: VisibilityOptions | None = None) -> Cell:
    spheres = spheres if spheres is not None else [ToolingSphere("parked", np.array([-5000.0, 0.0, 0.0]))]
    return Cell("test", Turntable(), Track(origin_mm=np.array(track_origin, dtype=float)),
                sensor or Sensor(range_min_mm=100.0, elevation_min_deg=-89.0, elevation_max_deg=89.0),
                features, spheres, meshes, n_s=1, visibility=options or VisibilityOptions())


def confs(z: list[float], theta: list[float]) -> Configurations:
    return Configurations(np.array(z, dtype=float), np.array(theta, dtype=float), 0, 0)


@pytest.mark.parametrize("engine", ENGINES)
def test_wall_hides_a_point_but_its_own_surface_does_not(engine: str) -> None:
    own = plate(0.0, name="skin")  # the feature lies on it
    feats = [point("hidden", (0, 0, 0)), point("beside", (0, 400, 0))]
    c = make_cell(feats, [own, plate(1500.0)])
    vis = compute_visibility(c, confs([0.0], [0.0]), engine=engine)
    assert vis.feature_status.tolist() == [[OCCLUDED, VISIBLE]]
    assert vis.coverage.tolist() == [[False, True]]
    vis = compute_visibility(make_cell(feats, [own]), confs([0.0], [0.0]), engine=engine)
    assert vis.coverage.tolist() == [[True, True]]
    assert vis.stats["rays"] > 0 and vis.stats["engine"] == engine


def test_incidence_44_is_seen_46_is_not() -> None:
    def tilted(deg: float) -> np.ndarray:
        a = np.radians(deg)
        return np.array([np.cos(a), np.sin(a), 0.0])

    c = make_cell([point("a44", (0, 0, 0), tilted(44.0)), point("a46", (0, 0, 0), tilted(46.0)),
                   point("away", (0, 0, 0), -X)], [far_away()])
    vis = compute_visibility(c, confs([0.0], [0.0]))
    assert vis.feature_status.tolist() == [[VISIBLE, ANGLE, ANGLE]]
    np.testing.assert_allclose(vis.incidence_deg[0, :2], [44.0, 46.0], atol=1e-4)
    assert np.isnan(vis.incidence_deg[0, 2])


@pytest.mark.parametrize("engine", ENGINES)
def test_sphere_hidden_by_post_and_half_hidden(engine: str) -> None:
    spheres = [ToolingSphere("behind_post", np.array([0.0, 0.0, 0.0]), 20.0),
               ToolingSphere("half_hidden", np.array([0.0, 500.0, 0.0]), 20.0),
               ToolingSphere("free", np.array([0.0, -500.0, 0.0]), 20.0)]
    post = plate(1000.0, y=(-30, 30), z=(-30, 30), name="post")
    # Blocks only the first hemisphere ray of the middle sphere (the one towards +z): that
    # ray passes x = 100 at z ≈ 13.7 mm, the nominal ray at z = 0, the others at z ≤ 7 mm.
    src = np.array([3000.0, 0.0, 0.0])
    first = np.array([0.0, 500.0, 0.0]) + 20.0 * (np.cos(np.pi / 4) * (src - [0, 500, 0]) / np.linalg.norm(
        src - [0, 500, 0]) + np.sin(np.pi / 4) * np.array([0, 0, 1.0]))
    t = (100.0 - first[0]) / (src[0] - first[0])
    y_at = first[1] + t * (src[1] - first[1])
    ledge = plate(100.0, y=(y_at - 3, y_at + 3), z=(10, 30), name="ledge")
    feats = [point("f", (0, -900, 0))]
    c = make_cell(feats, [post, ledge], spheres)
    vis = compute_visibility(c, confs([0.0], [0.0]), engine=engine)
    assert vis.sphere_status.tolist() == [[OCCLUDED, OCCLUDED, VISIBLE]]
    c.visibility.sphere_rays = 0  # nominal ray only: the half-hidden sphere is seen
    vis = compute_visibility(c, confs([0.0], [0.0]), engine=engine)
    assert vis.spheres.tolist() == [[False, True, True]]


@pytest.mark.parametrize("engine", ENGINES)
def test_spheres_block_other_targets(engine: str) -> None:
    spheres = [ToolingSphere("s", np.array([1500.0, 0.0, 0.0]), 20.0),
               ToolingSphere("behind", np.array([0.0, 0.0, 0.0]), 10.0)]
    c = make_cell([point("f", (0, 0, 30)), point("g", (0, 0, 60))], [far_away()], spheres)
    vis = compute_visibility(c, confs([0.0], [0.0]), engine=engine)
    # f's beam passes 15 mm from the sphere centre (blocked), g's 30 mm (free).
    assert vis.feature_status.tolist() == [[OCCLUDED, VISIBLE]]
    assert vis.sphere_status.tolist() == [[VISIBLE, OCCLUDED]]


def frame_with_hole(x: float, hole: float, outer: float = 50.0) -> MeshPart:
    """A square plate at x with a square hole of half-width ``hole`` centred on the x axis."""
    o, h = outer, hole
    ring = [(-o, -o), (o, -o), (o, o), (-o, o)]
    inner = [(-h, -h), (h, -h), (h, h), (-h, h)]
    v = np.array([[x, a, b] for a, b in ring + inner])
    f = []
    for k in range(4):
        a, b = k, (k + 1) % 4
        f += [[a, b, 4 + b], [a, 4 + b, 4 + a]]
    return MeshPart("sieve", v, np.array(f))


@pytest.mark.parametrize("engine", ENGINES)
def test_small_hole_passes_nominal_ray_only(engine: str) -> None:
    c = make_cell([point("f", (0, 0, 0))], [frame_with_hole(50.0, 0.4)],
                  options=VisibilityOptions(robust=False, robust_rays=4, robust_radius_mm=1.0))
    conf = confs([0.0], [0.0])
    assert compute_visibility(c, conf, engine=engine).coverage.tolist() == [[True]]
    c.visibility.robust = True
    vis = compute_visibility(c, conf, engine=engine)
    assert vis.feature_status.tolist() == [[OCCLUDED]]
    # A wide hole passes the jittered rays too.
    c.meshes = [frame_with_hole(50.0, 3.0)]
    assert compute_visibility(c, conf, engine=engine).coverage.tolist() == [[True]]


def test_rotation_convention() -> None:
    # A feature facing +x at θ = 0, the radar on the +y side: seen at θ = +90°, not at −90°.
    c = make_cell([point("f", (100, 0, 0))], [far_away()], track_origin=(0.0, 3000.0, 0.0))
    vis = compute_visibility(c, confs([0.0, 0.0, 0.0], [90.0, -90.0, 0.0]))
    assert vis.feature_status[:, 0].tolist() == [VISIBLE, ANGLE, ANGLE]
    assert vis.incidence_deg[0, 0] == pytest.approx(0.0, abs=1e-3)
    assert np.isnan(vis.incidence_deg[1, 0])  # faces away
    assert np.isnan(vis.incidence_deg[2, 0])  # the beam arrives 1.9° behind the surface


@pytest.mark.parametrize("engine", ENGINES)
def test_beam_through_shared_edge_and_vertex_is_blocked(engine: str) -> None:
    # The occluder's two triangles share the diagonal through (1500, 0, 0): the beam to the
    # origin crosses exactly there. The fan shares the vertex (1500, 0, 200).
    quad = plate(1500.0)
    k = 6
    ang = 2 * np.pi * np.arange(k) / k
    fan_v = np.concatenate([[[1500.0, 0.0, 200.0]],
                            np.stack([np.full(k, 1500.0), 40 * np.cos(ang), 200 + 40 * np.sin(ang)], 1)])
    fan = MeshPart("fan", fan_v, np.array([[0, 1 + i, 1 + (i + 1) % k] for i in range(k)]))
    # Targets behind both, beams exactly through the edge midpoint and the vertex.
    feats = [point("edge", (0, 0, 0)), point("vertex", (0.0, 0.0, 400.0), (1, 0, 0))]
    vis = compute_visibility(make_cell(feats, [quad, fan]), confs([0.0], [0.0]), engine=engine)
    assert vis.feature_status.tolist() == [[OCCLUDED, OCCLUDED]]


def test_range_and_head_limits_in_order() -> None:
    sensor = Sensor(range_min_mm=1000.0, range_max_mm=4000.0, elevation_min_deg=-30.0, elevation_max_deg=30.0)
    feats = [point("near", (2500, 0, 0)), point("too_far", (-1500, 0, 0)),
             point("steep", (1000, 0, 1500)), point("ok", (0, 0, 0)),
             point("near_and_away", (2500, 0, 0), -X), point("steep_and_away", (1000, 0, 1500), -X)]
    c = make_cell(feats, [far_away()], sensor=sensor)
    vis = compute_visibility(c, confs([0.0], [0.0]))
    assert vis.feature_status.tolist() == [[RANGE, RANGE, HEAD_LIMIT, VISIBLE, RANGE, HEAD_LIMIT]]
    # Azimuth limits: the beam from (3000, 0, 0) to the origin points along −x (azimuth 180°).
    c.sensor.azimuth_min_deg, c.sensor.azimuth_max_deg = -90.0, 90.0
    assert compute_visibility(c, confs([0.0], [0.0])).feature_status[0, 3] == HEAD_LIMIT
    c.sensor.azimuth_min_deg, c.sensor.azimuth_max_deg = 170.0, 190.0
    assert compute_visibility(c, confs([0.0], [0.0])).feature_status[0, 3] == VISIBLE
    # Sphere limits are measured to the centre.
    c.spheres = [ToolingSphere("s", np.array([2500.0, 0.0, 300.0])),
                 ToolingSphere("t", np.array([0.0, 0, 0]))]
    assert compute_visibility(c, confs([0.0], [0.0])).sphere_status.tolist() == [[RANGE, VISIBLE]]


@pytest.mark.parametrize("engine", ENGINES)
def test_multi_point_feature_needs_all_points(engine: str) -> None:
    hole = Feature("hole", "hole", np.array([[0, 0, 0], [0, 300, 0.0]]), np.array([X, X]), 45.0)
    edge = Feature("mixed", "plane", np.array([[2950, 0, 0], [0, 300, 0], [0, 0, 0]]),
                   np.array([X, -X, X]), 45.0)
    free = Feature("free", "hole", np.array([[0, 300, 0], [0, 310, 0.0]]), np.array([X, X]), 45.0)
    c = make_cell([hole, edge, free], [plate(1500.0, y=(-50, 50), z=(-50, 50))])
    vis = compute_visibility(c, confs([0.0], [0.0]), engine=engine)
    # hole: one point occluded; mixed: range (first test) beats angle and occlusion.
    assert vis.feature_status.tolist() == [[OCCLUDED, RANGE, VISIBLE]]
    assert vis.coverage.tolist() == [[False, False, True]]
    assert np.isnan(vis.incidence_deg[0, 1])  # one point faces away


@pytest.mark.parametrize("engine", ENGINES)
def test_static_geometry_does_not_rotate(engine: str) -> None:
    feat = [point("f", (500, 0, 0), delta=80.0)]
    wall = plate(1500.0, y=(-50, 50), z=(-50, 50), rotating=False)
    conf = confs([0.0, 0.0, 0.0], [0.0, 30.0, -30.0])
    vis = compute_visibility(make_cell(feat, [wall]), conf, engine=engine)
    assert vis.feature_status[:, 0].tolist() == [OCCLUDED, VISIBLE, VISIBLE]
    # A wall on the table that, at θ = 30°, stands at x = 1500 across the beam to the point
    # (the beam from R(30°)p = (433, 250) to (3000, 0) crosses x = 1500 at y ≈ 146).
    r = rotation_matrices(np.array([-30.0]), np.array([0, 0, 1.0]))[0]
    across = plate(1500.0, y=(96, 196), z=(-50, 50))
    moved = MeshPart("on_table", across.vertices_mm @ r.T, across.faces, rotating=True)
    vis = compute_visibility(make_cell(feat, [moved]), conf, engine=engine)
    assert vis.feature_status[:, 0].tolist() == [VISIBLE, OCCLUDED, VISIBLE]


def random_cell(seed: int) -> Cell:
    rng = np.random.default_rng(seed)
    meshes = []
    for k in range(4):  # random triangle soups on the table and static
        # 40 triangles of ~100 mm scattered in the work volume, plus a shared-edge strip
        v = (rng.uniform(-400, 400, (40, 1, 3)) + rng.normal(0, 60, (40, 3, 3))).reshape(-1, 3)
        v += [0, 0, 400]
        f = np.arange(120).reshape(40, 3)
        meshes.append(MeshPart(f"m{k}", v, f, rotating=k != 3))
    meshes[3].vertices_mm = meshes[3].vertices_mm * 0.3 + [1800, 0, 0]  # a static column
    feats = []
    for k in range(25):
        n = rng.normal(size=(2 if k % 5 == 0 else 1, 3))
        p = rng.uniform(-500, 500, (len(n), 3)) + [0, 0, 400]
        feats.append(Feature(f"f{k}", "hole" if len(n) > 1 else "surface_point", p, n, 60.0))
    spheres = [ToolingSphere(f"s{j}", rng.uniform(-450, 450, 3) + [0, 0, 300], 25.0) for j in range(4)]
    sensor = Sensor(range_min_mm=500, range_max_mm=3400, elevation_min_deg=-40, elevation_max_deg=40,
                    azimuth_min_deg=100, azimuth_max_deg=186)
    cell = Cell("random", Turntable(), Track(origin_mm=np.array([2500.0, 0, 0]), z_max_mm=800.0),
                sensor, feats, spheres, meshes, n_s=1)
    cell.sampling.z_step_mm, cell.sampling.theta_step_deg = 200.0, 30.0
    cell.visibility.points_on_part = False  # random points, off the meshes
    return cell


@pytest.mark.skipif(not embree_available(), reason="embreex is not installed")
def test_embree_and_numpy_give_identical_matrices() -> None:
    for seed in range(3):
        cell = random_cell(seed)
        conf = grid(cell)
        a = compute_visibility(cell, conf, engine="embree")
        b = compute_visibility(cell, conf, engine="numpy")
        assert 0.02 < a.coverage.mean() < 0.9 and a.spheres.any()
        np.testing.assert_array_equal(a.feature_status, b.feature_status)
        np.testing.assert_array_equal(a.sphere_status, b.sphere_status)
        np.testing.assert_array_equal(a.incidence_deg, b.incidence_deg)
        cell.visibility.robust = True
        r = compute_visibility(cell, conf, engine="embree")
        rn = compute_visibility(cell, conf, engine="numpy")
        np.testing.assert_array_equal(r.feature_status, rn.feature_status)
        assert not (r.coverage & ~a.coverage).any()  # robust sees no more than nominal


def brute_force_feature_status(cell: Cell, conf: Configurations) -> np.ndarray:
    """Per configuration: rotate the table geometry into the cell frame, test every pair directly."""
    pts, nrm, owner, delta = feature_points(cell)
    se, tol = cell.sensor, cell.visibility.target_tolerance_mm
    rot = [m for m in cell.meshes if m.rotating]
    static = [m for m in cell.meshes if not m.rotating]
    sph_c = np.array([s.center_mm for s in cell.spheres])
    sph_r = np.array([s.radius_mm for s in cell.spheres])
    expected = np.zeros((len(conf), len(pts)), dtype=np.uint8)
    for i, (z, th) in enumerate(zip(conf.z_mm, conf.theta_deg, strict=True)):
        lam = beam_sources(cell, np.array([z]))[0]
        verts = [table_to_cell(m.vertices_mm, np.array([th]), cell.turntable)[0] for m in rot]
        v = np.concatenate(verts + [m.vertices_mm for m in static])
        offs = np.cumsum([0] + [len(x) for x in verts + [m.vertices_mm for m in static]])[:-1]
        f = np.concatenate([m.faces + o for m, o in zip(rot + static, offs, strict=True)])
        scene = NumpyCaster(v, f)
        p = table_to_cell(pts, np.array([th]), cell.turntable)[0]
        n = table_to_cell(nrm, np.array([th]), cell.turntable)[0] - table_to_cell(
            np.zeros((1, 3)), np.array([th]), cell.turntable)[0]
        c = table_to_cell(sph_c, np.array([th]), cell.turntable)[0]
        az, el, rng = beam_angles(cell, lam[None], p)
        d = p - lam
        cos = -np.einsum("ij,ij->i", n, d) / rng
        code = np.where(cos >= np.cos(np.radians(delta)), VISIBLE, ANGLE)
        az = np.where(az < se.azimuth_min_deg, az + 360.0, az)  # limits [100°, 186°] wrap
        code = np.where((el >= se.elevation_min_deg) & (el <= se.elevation_max_deg)
                        & (az >= se.azimuth_min_deg) & (az <= se.azimuth_max_deg), code, HEAD_LIMIT)
        code = np.where((rng >= se.range_min_mm) & (rng <= se.range_max_mm), code, RANGE)
        u = d / rng[:, None]
        blocked = scene.occluded(np.repeat(lam[None], len(p), 0), u, rng - tol)
        for cj, rj in zip(c, sph_r, strict=True):  # solid spheres, plain quadratic
            m = lam - cj
            b = u @ m
            disc = b * b - (m @ m - rj * rj)
            t0 = -b - np.sqrt(np.maximum(disc, 0))
            blocked |= (disc >= 0) & (t0 > 0) & (t0 < rng - tol)
        code = np.where((code == VISIBLE) & blocked, OCCLUDED, code)
        expected[i] = code
    # Feature level: the lowest non-zero code of its points (OCCLUDED only if all pass the rest).
    feat = np.zeros((len(conf), len(cell.features)), dtype=np.uint8)
    for k in range(len(cell.features)):
        cols = expected[:, owner == k]
        nz = np.where(cols == 0, 255, cols).min(axis=1)
        feat[:, k] = np.where(nz == 255, 0, nz)
    return feat


def test_brute_force_cross_check() -> None:
    """Per configuration: rotate the table geometry into the cell frame, test every pair directly."""
    cell = random_cell(7)
    conf = grid(cell)
    vis = compute_visibility(cell, conf, engine="numpy")
    feat = brute_force_feature_status(cell, conf)
    cheap_fail = np.isin(feat, [RANGE, HEAD_LIMIT, ANGLE])
    np.testing.assert_array_equal(vis.feature_status[cheap_fail], feat[cheap_fail])
    np.testing.assert_array_equal(vis.coverage, feat == VISIBLE)
    assert 0.05 < vis.coverage.mean() < 0.9


@pytest.mark.parametrize("seed", [2, 7])
def test_rows_decided_from_the_z_range_agree_with_brute_force(seed: int) -> None:
    """Elevation limits only: whole rows (a point at one θ, all z) that face away and meet range
    and head limits everywhere are decided without per-pair arithmetic; the rest per pair."""
    cell = random_cell(seed)
    cell.sensor.azimuth_min_deg, cell.sensor.azimuth_max_deg = -180.0, 180.0
    cell.sensor.range_max_mm = 3100.0  # the far corner of the work volume is out of range
    cell.sensor.elevation_min_deg, cell.sensor.elevation_max_deg = -12.0, 15.0
    for k, f in enumerate(cell.features):  # and some features face one way only
        if k % 3 == 0:
            f.normals = np.repeat(np.array([[1.0, 0.2, 0.1]]) / np.linalg.norm([1.0, 0.2, 0.1]),
                                  len(f.points_mm), axis=0)
    conf = grid(cell)
    vis = compute_visibility(cell, conf)
    feat = brute_force_feature_status(cell, conf)
    assert {RANGE, HEAD_LIMIT, ANGLE, VISIBLE} <= set(np.unique(feat).tolist())
    cheap_fail = np.isin(feat, [RANGE, HEAD_LIMIT, ANGLE])
    np.testing.assert_array_equal(vis.feature_status[cheap_fail], feat[cheap_fail])
    np.testing.assert_array_equal(vis.coverage, feat == VISIBLE)


def test_progress_and_empty_inputs() -> None:
    calls: list[tuple[int, int]] = []
    c = make_cell([point("f", (0, 0, 0))], [far_away()])
    conf = confs([0.0, 100.0, 0.0], [0.0, 0.0, 10.0])
    vis = compute_visibility(c, conf, progress=lambda d, t: calls.append((d, t)))
    assert calls[-1] == (3, 3) and vis.coverage.shape == (3, 1)
    empty = compute_visibility(c, confs([], []))
    assert empty.coverage.shape == (0, 1) and empty.spheres.shape == (0, 1)
    with pytest.raises(LrplanError, match="unknown ray engine"):
        compute_visibility(c, conf, engine="optix")


@pytest.mark.parametrize("engine", ENGINES)
def test_beams_exactly_through_mesh_vertices_and_edges_are_blocked(engine: str) -> None:
    """An open icosphere cap; from each of 16 sources, beams exactly through its vertices and
    edge midpoints (with undilated triangles, Embree and Möller–Trumbore miss dozens)."""
    import trimesh

    rng = np.random.default_rng(0)
    ico = trimesh.creation.icosphere(subdivisions=3, radius=150.0)
    rot = trimesh.transformations.random_rotation_matrix(rng.random(3))[:3, :3]
    centre = np.array([300.0, 40.0, 1500.0])
    v = ico.vertices @ rot.T + centre
    track = (2600.0, 900.0, 0.0)
    zs = np.linspace(0.0, 3000.0, 16 if engine == "embree" else 4)  # numpy: slower
    sources = beam_sources(make_cell([point("x", (0, 0, 0))], [far_away()], track_origin=track), zs)
    look = sources.mean(axis=0) - centre
    keep = (v[ico.faces].mean(axis=1) - centre) @ look / np.linalg.norm(look) > 60.0
    cap = MeshPart("cap", v, ico.faces[keep])
    # Vertices with all their faces in the cap, and the midpoints of edges between them.
    n_all, n_cap = np.bincount(ico.faces.ravel(), minlength=len(v)), np.bincount(cap.faces.ravel(),
                                                                                 minlength=len(v))
    inner = (n_all == n_cap) & (n_cap > 0)
    edges = np.concatenate([cap.faces[:, [0, 1]], cap.faces[:, [1, 2]], cap.faces[:, [2, 0]]])
    edges = edges[inner[edges].all(axis=1)]
    through = np.concatenate([v[inner], 0.5 * (v[edges[:, 0]] + v[edges[:, 1]])])
    feats: list[Feature] = []
    expect: list[int] = []
    for k, src in enumerate(sources):
        d = (through - src) / np.linalg.norm(through - src, axis=1)[:, None]
        # Not grazing (there either answer is right): the beam crosses the cap at > 11°.
        crossing = -np.einsum("ij,ij->i", d, (through - centre) / 150.0) > 0.2
        targets = src + 1.3 * (through[crossing] - src)
        for p in targets:
            feats.append(point(f"t{len(feats)}", p, (src - p) / np.linalg.norm(src - p)))
            expect.append(k)
    assert len(feats) > 2_500
    cell = make_cell(feats, [cap], track_origin=track)
    vis = compute_visibility(cell, confs(list(zs), [0.0] * len(zs)), engine=engine)
    status = vis.feature_status[np.array(expect), np.arange(len(feats))]
    assert (status == OCCLUDED).all(), np.bincount(status)


def test_static_scene_per_theta_and_in_cell_frame_agree(monkeypatch: pytest.MonkeyPatch) -> None:
    from lrplan.visibility.batches import _StaticPerTheta

    for seed in (1, 4):
        cell = random_cell(seed)
        conf = grid(cell)
        per_theta = compute_visibility(cell, conf)
        monkeypatch.setattr(_StaticPerTheta, "MAX_TRIANGLES", 0)
        cell_frame = compute_visibility(cell, conf)
        monkeypatch.undo()
        assert per_theta.stats["rays_static"] > 0 and cell_frame.stats["rays_static"] > 0
        np.testing.assert_array_equal(per_theta.feature_status, cell_frame.feature_status)
        np.testing.assert_array_equal(per_theta.sphere_status, cell_frame.sphere_status)


def test_scene_cache_reuses_and_keys_by_content() -> None:
    from lrplan.visibility.engine import clear_scene_cache

    clear_scene_cache()
    c = make_cell([point("hidden", (0, 0, 0))], [plate(1500.0)])
    conf = confs([0.0], [0.0])
    first = compute_visibility(c, conf)
    again = compute_visibility(c, conf)
    assert first.stats["scene_from_cache"] == 0 and again.stats["scene_from_cache"] == 1
    assert again.feature_status.tolist() == [[OCCLUDED]]
    c.meshes[0].vertices_mm = c.meshes[0].vertices_mm + [0.0, 500.0, 0.0]  # moved: new scene
    moved = compute_visibility(c, conf)
    assert moved.stats["scene_from_cache"] == 0 and moved.feature_status.tolist() == [[VISIBLE]]
    clear_scene_cache()


@pytest.mark.parametrize("engine", ENGINES)
def test_static_column_behind_the_sensor_casts_no_rays(engine: str) -> None:
    """A static column right behind the sensor fills the ray bundle's box, but no beam comes near
    its triangles: no ray is cast against it, and the answers are those without it."""
    cell = random_cell(3)
    cell.meshes = [m for m in cell.meshes if m.rotating]
    conf = grid(cell)
    without = compute_visibility(cell, conf, engine=engine)
    x = cell.track.origin_mm[0]
    column = plate(x + 150.0, y=(-300, 300), z=(-100, 1500), name="column", rotating=False)
    foot = MeshPart("foot", np.array([[x - 100, -300, -300], [x + 300, -300, -300], [x + 300, 300, -300],
                                      [x - 100, 300, -300.0]]), np.array([[0, 1, 2], [0, 2, 3]]), False)
    cell.meshes = [*cell.meshes, column, foot]
    with_column = compute_visibility(cell, conf, engine=engine)
    assert with_column.stats["rays_static"] == 0 and with_column.stats["rays"] > 0
    np.testing.assert_array_equal(with_column.feature_status, without.feature_status)
    np.testing.assert_array_equal(with_column.sphere_status, without.sphere_status)
    # A small static post in front of the sensor is cast against, and blocks beams.
    post = plate(x - 1200.0, y=(-40, 40), z=(0, 900), name="post", rotating=False)
    cell.meshes = [*cell.meshes, post]
    with_post = compute_visibility(cell, conf, engine=engine)
    assert with_post.stats["rays_static"] > 0
    assert ((with_post.feature_status == OCCLUDED) & (without.feature_status == VISIBLE)).any()


def test_static_boxes_hold_every_triangle() -> None:
    from lrplan.visibility.batches import _triangle_boxes

    rng = np.random.default_rng(8)
    v = rng.uniform(-1000, 1000, (300, 3))
    f = rng.integers(0, 300, (500, 3))
    for max_single, block in ((1000, 64), (100, 16)):  # one box a triangle; boxes of blocks
        lo, hi = _triangle_boxes(v, f, max_single, block)
        assert len(lo) == (500 if max_single > 500 else -(-500 // block))
        tri = v[f]  # every triangle inside one of the boxes
        inside = (np.all(tri.min(axis=1)[:, None, :] >= lo[None] - 1e-9, axis=2)
                  & np.all(tri.max(axis=1)[:, None, :] <= hi[None] + 1e-9, axis=2))
        assert inside.any(axis=1).all()


@pytest.mark.parametrize("engine", ENGINES)
def test_sphere_behind_another_sphere_is_occluded(engine: str) -> None:
    # Source at (3000, 0, 0); "front" on the beam line to "back". "beside" is 30 mm (at y) off
    # the line to "back2": free; at 24 mm (more than its radius, 19.05 mm) it blocks one of
    # back2's hemisphere rays: a cull by the blocker's radius alone would miss that.
    spheres = [ToolingSphere("front", np.array([1500.0, 0.0, 0.0])),
               ToolingSphere("back", np.array([0.0, 0.0, 0.0])),
               ToolingSphere("beside", np.array([1500.0, 300.0 + 30.0, 0.0])),
               ToolingSphere("back2", np.array([0.0, 600.0, 0.0]))]
    c = make_cell([point("f", (0, -900, 0))], [far_away()], spheres)
    vis = compute_visibility(c, confs([0.0], [0.0]), engine=engine)
    assert vis.sphere_status.tolist() == [[VISIBLE, OCCLUDED, VISIBLE, VISIBLE]]
    c.spheres[2] = ToolingSphere("beside", np.array([1500.0, 300.0 + 24.0, 0.0]))  # now in the way
    vis = compute_visibility(c, confs([0.0], [0.0]), engine=engine)
    assert vis.sphere_status[0, 3] == OCCLUDED


def test_rays_against_all_balls_match_the_single_ball_test() -> None:
    from lrplan.visibility.spheres import _ray_sphere_block, _rays_vs_balls

    rng = np.random.default_rng(4)
    o = rng.uniform(-3000, 3000, (5000, 3))
    tgt = rng.uniform(-200, 200, (5000, 3))
    d = (tgt - o) / np.linalg.norm(tgt - o, axis=1)[:, None]
    length = np.linalg.norm(tgt - o, axis=1) * rng.uniform(0.5, 1.2, 5000)
    centres, radii = rng.uniform(-150, 150, (7, 3)), rng.uniform(20, 100, 7)
    both = _rays_vs_balls(o, d, length, centres, radii)
    for j in range(7):
        np.testing.assert_array_equal(both[:, j], _ray_sphere_block(o, d, length, centres[j], radii[j]))
    assert 200 < both.sum() < 0.5 * both.size


# -- the three parts of a run, each alone ------------------------------------------------

def test_cheap_test_kernel_alone_matches_brute_force() -> None:
    """feature_tests (no rays): range, head and angle codes of whole θ groups."""
    from lrplan.visibility.engine import Targets, feature_tests, source_line

    cell = random_cell(2)
    cell.sensor.azimuth_min_deg, cell.sensor.azimuth_max_deg = -180.0, 180.0
    cell.sensor.range_max_mm = 3100.0
    cell.sensor.elevation_min_deg, cell.sensor.elevation_max_deg = -12.0, 15.0
    conf = grid(cell)
    expected = brute_force_feature_status(cell, conf)
    expected[expected == OCCLUDED] = VISIBLE  # occlusion is not the kernel's business
    t = Targets.of(cell)
    seen = set()
    for theta in np.unique(conf.theta_deg):
        idx = np.flatnonzero(conf.theta_deg == theta)
        _rot, e, w, head = source_line(cell, t, float(theta))
        tests = feature_tests(t, conf.z_mm[idx], e, w, head)
        np.testing.assert_array_equal(tests.status, expected[idx])
        seen |= set(np.unique(tests.status).tolist())
        # the ray pairs are exactly the points of the features that passed, at those z
        passed = tests.status[tests.ray_z, t.owner[tests.ray_point]]
        assert (passed == VISIBLE).all()
        assert len(tests.ray_z) == sum(int(t.n_pts_f[k]) for _, k in zip(*np.nonzero(tests.status == VISIBLE),
                                                                          strict=True))
    assert {RANGE, HEAD_LIMIT, ANGLE, VISIBLE} <= seen


def test_sphere_tests_alone_aim_at_the_sphere_and_respect_other_spheres() -> None:
    """sphere_tests (no mesh): rays end on the target sphere; a sphere in between blocks them."""
    from lrplan.visibility.engine import Targets, source_line, sphere_tests

    spheres = [ToolingSphere("A", np.array([0.0, 0.0, 0.0]), 20.0),
               ToolingSphere("B", np.array([1500.0, 0.0, 0.0]), 30.0),  # on the beam to A at θ = 0
               ToolingSphere("far", np.array([0.0, 0.0, 2500.0]), 20.0)]
    cell = make_cell([point("p", (0.0, 100.0, 0.0))], [far_away()], spheres,
                     sensor=Sensor(range_min_mm=100.0, range_max_mm=3500.0,
                                   elevation_min_deg=-89.0, elevation_max_deg=89.0))
    t = Targets.of(cell)
    _rot, e, w, head = source_line(cell, t, 0.0)
    lam_t = e[None, :] + np.array([0.0])[:, None] * w[None, :]
    centre = np.zeros(3)
    code, rays = sphere_tests(t, lam_t, head, centre)
    assert code.tolist() == [[VISIBLE, VISIBLE, RANGE]]
    per_sphere = 1 + cell.visibility.sphere_rays
    assert len(rays.o) == 2 * per_sphere and set(rays.target.tolist()) == {0, 1}
    ends = rays.o.astype(float) + rays.d * (rays.length + cell.visibility.target_tolerance_mm)[:, None]
    gap = np.linalg.norm(ends - t.sph_c[rays.target], axis=1) - t.sph_r[rays.target]
    np.testing.assert_allclose(gap, 0.0, atol=1e-3)  # every ray ends on its sphere
    to_a = rays.target == 0
    assert rays.blocked[to_a].all()  # B stands between the source and A
    assert not rays.blocked[~to_a][0]  # B's own nominal ray is free


def test_ray_batches_alone_cast_in_several_batches(monkeypatch: pytest.MonkeyPatch) -> None:
    """_RayBatches: queued rays are cast in the background, in batches, blocked pairs marked."""
    import lrplan.visibility.batches as vis

    monkeypatch.setattr(vis, "RAY_CHUNK", 3)
    monkeypatch.setattr(vis, "MAX_QUEUED", 1)
    cell = make_cell([point("p", (0.0, 0.0, 0.0))], [plate(0.0)])
    batches = vis._RayBatches(vis._Scenes(cell, "numpy"), (4, 2, 1), None)
    c = batches.scenes.rot_centre
    try:
        for g in range(2):  # rays along −x at heights 0 (through the plate) and 500 (above it)
            o = np.array([[1000.0, 0.0, 0.0], [1000.0, 0.0, 500.0], [1000.0, 0.0, 0.0]]) - c
            o = o.astype(np.float32)
            d = np.tile(np.array([-1.0, 0.0, 0.0], np.float32), (3, 1))
            length = np.array([2000.0, 2000.0, 500.0], np.float32)  # the third stops short
            rays = vis.Rays(o, d, length, np.array([0, 1, 1]), np.array([0, 1, 0]),
                            np.array([False, False, g == 1]))
            batches.queue(np.array([2 * g, 2 * g + 1])[rays.conf], rays, 0, None)
        batches.finish()
    finally:
        batches.close()
    assert batches.feat_blocked.tolist() == [[True, False], [False, False], [True, False], [True, False]]
    assert batches.counts["rays_sphere_blocked"] == 1 and batches.counts["rays"] == 5


def test_visibility_of_an_arbitrary_configuration_list() -> None:
    """Any (z, θ) list, unsorted, off the grid, repeated: each row as if computed alone."""
    cell = random_cell(7)
    rng = np.random.default_rng(3)
    z = rng.uniform(cell.track.z_min_mm, cell.track.z_max_mm, 12)
    theta = rng.choice([-170.0, -33.3, 0.0, 12.5, 90.0], 12)
    z[5], theta[5] = z[2], theta[2]
    conf = Configurations(z, theta, 0, 0)
    together = compute_visibility(cell, conf)
    for i in (0, 2, 5, 11):
        alone = compute_visibility(cell, Configurations(z[i:i + 1], theta[i:i + 1], 0, 0))
        np.testing.assert_array_equal(together.feature_status[i], alone.feature_status[0])
        np.testing.assert_array_equal(together.sphere_status[i], alone.sphere_status[0])
        np.testing.assert_array_equal(together.incidence_deg[i], alone.incidence_deg[0])
    full = grid(cell)
    pick = rng.permutation(len(full))[:20]
    sub = compute_visibility(cell, full.subset(pick))
    np.testing.assert_array_equal(sub.feature_status, compute_visibility(cell, full).feature_status[pick])


# -- stacks of θ groups and one engine for many calls ------------------------------------

def test_theta_stacks_hold_each_configuration_once_in_groups_of_one_theta(monkeypatch: pytest.MonkeyPatch
                                                                           ) -> None:
    import lrplan.visibility.engine as vis

    monkeypatch.setattr(vis, "PAIR_CHUNK", 400)  # 40 configurations of cost 10 a stack
    rng = np.random.default_rng(5)
    theta = rng.choice(np.arange(60) * 0.5, 500)
    theta[:120] = 7.25  # a group cut into three pieces
    stacks = vis.theta_stacks(theta, 10)
    idx = np.concatenate([i[i >= 0] for _, i in stacks])
    assert sorted(idx.tolist()) == list(range(500))
    assert max(len(th) for th, _ in stacks) > 1 and len(stacks) < len(np.unique(theta))
    for th, i in stacks:
        real = i >= 0
        assert i.size * 10 <= 400 or len(th) == 1
        assert (real[:, :-1] >= real[:, 1:]).all() and real[:, 0].all()  # padding at the ends
        assert (3 * real.sum(axis=1) >= 2 * i.shape[1]).all()  # at most a third of a row
        for row, t0 in zip(i, th, strict=True):
            assert (theta[row[row >= 0]] == t0).all()
    assert vis.theta_stacks(np.zeros(0), 10) == []


@pytest.mark.parametrize("robust", [False, True])
def test_stacked_groups_give_what_each_group_gives_alone(monkeypatch: pytest.MonkeyPatch,
                                                         robust: bool) -> None:
    """Many θ with a few z each (as adaptive rounds propose them) go through the tests in
    stacks; every matrix and ray count equals the one-θ-at-a-time computation (multi-point
    features, azimuth and elevation limits, static and rotating meshes, spheres)."""
    import lrplan.visibility.engine as vis

    cell = random_cell(5)
    cell.visibility.robust = robust
    for s in cell.spheres:  # big enough to hide features too
        s.radius_mm = 90.0
    rng = np.random.default_rng(11)
    theta = rng.choice(np.arange(-180.0, 180.0, 7.5), 300)
    z = rng.uniform(cell.track.z_min_mm, cell.track.z_max_mm, 300)
    conf = Configurations(z, theta, 0, 0)
    stacked = compute_visibility(cell, conf)
    original = vis.theta_stacks
    assert len(original(theta, 10)) < len(np.unique(theta))  # groups do share stacks

    def one_by_one(theta_deg: np.ndarray, cost: int) -> list[tuple[np.ndarray, np.ndarray]]:
        return [(th[k:k + 1], i[k:k + 1, :int((i[k] >= 0).sum())])
                for th, i in original(theta_deg, cost) for k in range(len(th))]

    monkeypatch.setattr(vis, "theta_stacks", one_by_one)
    alone = compute_visibility(cell, conf)
    for name in ("feature_status", "sphere_status", "incidence_deg"):
        np.testing.assert_array_equal(getattr(stacked, name), getattr(alone, name))
    assert (stacked.feature_status == VISIBLE).any() and (stacked.feature_status == OCCLUDED).any()
    for key in ("rays", "rays_static", "rays_rotating", "rays_sphere_blocked"):
        assert stacked.stats[key] == alone.stats[key], key


def test_one_engine_serves_many_calls_as_fresh_ones() -> None:
    from lrplan.visibility.engine import VisibilityEngine

    cell = random_cell(6)
    full = grid(cell)
    eng = VisibilityEngine(cell, "numpy")
    for k, start in enumerate(range(3)):
        part = full.subset(np.arange(start, len(full), 3))
        got, fresh = eng.compute(part), compute_visibility(cell, part, engine="numpy")
        for name in ("feature_status", "sphere_status", "incidence_deg"):
            np.testing.assert_array_equal(getattr(got, name), getattr(fresh, name))
        if k:  # the scenes were built by the first call
            assert got.stats["scene_from_cache"] == 1 and got.stats["seconds_build"] == 0.0
    assert VisibilityEngine.of(cell, eng) is eng and VisibilityEngine.of(cell, "numpy").engine == "numpy"
    with pytest.raises(ValueError, match="cell it was made for"):
        VisibilityEngine.of(random_cell(6), eng)
