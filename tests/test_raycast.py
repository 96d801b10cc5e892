"""Ray casters: exact edge/vertex hits, the (t_min, max) interval, Embree ≡ numpy."""

from __future__ import annotations

import numpy as np
import pytest
from lrplan.errors import LrplanError
from lrplan.visibility.raycast import (
    EmbreeCaster,
    NumpyCaster,
    dilated_triangles,
    embree_available,
    make_caster,
)

ENGINES = ["numpy", pytest.param("embree", marks=pytest.mark.skipif(
    not embree_available(), reason="embreex is not installed"))]


def grid_plate(x: float, half: float, n: int, offset: tuple[float, float] = (0.0, 0.0)
               ) -> tuple[np.ndarray, np.ndarray]:
    """Plate x = const, |y|,|z| ≤ half, as n×n quads split along alternating diagonals."""
    s = np.linspace(-half, half, n + 1)
    y, z = np.meshgrid(s + offset[0], s + offset[1], indexing="ij")
    v = np.stack([np.full(y.size, x), y.ravel(), z.ravel()], axis=1)
    idx = np.arange(len(v)).reshape(n + 1, n + 1)
    faces = []
    for i in range(n):
        for j in range(n):
            a, b, c, d = idx[i, j], idx[i + 1, j], idx[i + 1, j + 1], idx[i, j + 1]
            faces += [[a, b, c], [a, c, d]] if (i + j) % 2 else [[a, b, d], [b, c, d]]
    return v, np.array(faces)


def fan(center: np.ndarray, normal_axis: int, radius: float, k: int) -> tuple[np.ndarray, np.ndarray]:
    """k triangles around a shared vertex at ``center`` in the plane ⟂ coordinate axis."""
    ang = 2 * np.pi * np.arange(k) / k
    ring = np.zeros((k, 3))
    other = [a for a in range(3) if a != normal_axis]
    ring[:, other[0]] = radius * np.cos(ang)
    ring[:, other[1]] = radius * np.sin(ang)
    v = np.concatenate([center[None], center + ring])
    f = np.array([[0, 1 + i, 1 + (i + 1) % k] for i in range(k)])
    return v, f


def rays_to(sources: np.ndarray, targets: np.ndarray, beyond: float | np.ndarray) -> tuple[np.ndarray, ...]:
    d = targets - sources
    length = np.linalg.norm(d, axis=1)
    return sources, d / length[:, None], length + beyond


@pytest.mark.parametrize("engine", ENGINES)
def test_ray_through_shared_edge_and_vertex_is_blocked(engine: str) -> None:
    rng = np.random.default_rng(3)
    v, f = grid_plate(700.0, 100.0, 10, offset=(13.0, -7.0))
    caster = make_caster(v, f, engine)
    inner = v[(np.abs(v[:, 1] - 13.0) < 99) & (np.abs(v[:, 2] + 7.0) < 99)]  # shared vertices
    mids = 0.5 * (v[f[:, 0]] + v[f[:, 1]])  # edge midpoints: inner ones are shared
    mids = mids[(np.abs(mids[:, 1] - 13.0) < 99) & (np.abs(mids[:, 2] + 7.0) < 99)]
    targets = np.concatenate([inner, mids])
    n = len(targets)
    sources = np.stack([rng.uniform(1500, 4000, n), rng.uniform(-2500, 2500, n),
                        rng.uniform(-2500, 2500, n)], axis=1)
    assert caster.occluded(*rays_to(sources, targets, 5.0)).all()
    # A fan: the one shared vertex, hit exactly, from many directions.
    vf, ff = fan(np.array([250.0, -40.0, 1200.0]), 2, 50.0, 7)
    fan_caster = make_caster(vf, ff, engine)
    src = np.stack([rng.uniform(-3000, 3000, 500), rng.uniform(-3000, 3000, 500),
                    np.full(500, 3500.0)], axis=1)
    assert fan_caster.occluded(*rays_to(src, np.repeat(vf[:1], 500, axis=0), 5.0)).all()


def test_without_dilation_exact_hits_can_be_missed() -> None:
    """The guard is needed: the plain float64 Möller–Trumbore test misses exact vertex hits."""
    vf, ff = fan(np.array([250.0, -40.0, 1200.0]), 2, 50.0, 7)
    rng = np.random.default_rng(5)
    src = np.stack([rng.uniform(-3000, 3000, 500), rng.uniform(-3000, 3000, 500),
                    np.full(500, 3500.0)], axis=1)
    rays = rays_to(src, np.repeat(vf[:1], 500, axis=0), 5.0)
    assert not NumpyCaster(vf, ff, edge_margin_mm=0.0).occluded(*rays).all()
    assert NumpyCaster(vf, ff).occluded(*rays).all()


@pytest.mark.parametrize("engine", ENGINES)
def test_interval_and_margin(engine: str) -> None:
    v, f = grid_plate(1000.0, 50.0, 2)
    c = make_caster(v, f, engine)
    o = np.array([[0.0, 0.0, 0.0]] * 6)
    d = np.array([[1.0, 0, 0], [1.0, 0, 0], [-1.0, 0, 0], [1.0, 0, 0], [1.0, 0, 0], [1.0, 0, 0]])
    # Ray 4 passes 0.05 mm outside the plate's edge (the dilation margin is smaller).
    o[4] = [0.0, 50.05, 0.0]
    o[5] = [0.0, 49.95, 0.0]
    t = np.array([1000.5, 999.5, 2000.0, 2000.0, 2000.0, 2000.0])
    assert c.edge_margin_mm < 0.05
    assert c.occluded(o, d, t).tolist() == [True, False, False, True, False, True]
    # t_min: a hit closer than t_min is ignored.
    assert not c.occluded(o[:1], d[:1], t[:1], t_min_mm=1000.5)[0]
    assert c.occluded(o[:1], d[:1], t[:1], t_min_mm=999.5)[0]
    # Empty intervals and empty batches.
    assert not c.occluded(o[:1], d[:1], np.array([0.0]))[0]
    assert c.occluded(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)).shape == (0,)


def test_dilation_covers_every_original_point_with_margin() -> None:
    rng = np.random.default_rng(0)
    v = rng.uniform(-100, 100, (60, 3))
    f = rng.integers(0, 60, (80, 3))
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    margin = 0.01
    tri, orig = dilated_triangles(v, f, margin), v[f]
    assert tri.shape == orig.shape
    # Not slivers: the dilation is not capped, every edge moves out by ≥ margin.
    area2 = np.linalg.norm(np.cross(orig[:, 1] - orig[:, 0], orig[:, 2] - orig[:, 0]), axis=1)
    longest = np.linalg.norm(orig - np.roll(orig, 1, axis=1), axis=2).max(axis=1)
    reach = np.linalg.norm(orig - orig.mean(axis=1, keepdims=True), axis=2).max(axis=1)
    fat = area2 / (3 * longest) >= reach / 20
    assert fat.sum() > 20
    for big, small in zip(tri[fat], orig[fat], strict=True):
        n = np.cross(big[1] - big[0], big[2] - big[0])
        for k in range(3):
            e0, e1 = big[k], big[(k + 1) % 3]
            inward = np.cross(n, e1 - e0)
            inward /= np.linalg.norm(inward)
            assert np.all((small - e0) @ inward >= margin * (1 - 1e-6))
    # Slivers still contain their original triangle.
    for big, small in zip(tri[~fat], orig[~fat], strict=True):
        n = np.cross(big[1] - big[0], big[2] - big[0])
        for k in range(3):
            inward = np.cross(n, big[(k + 1) % 3] - big[k])
            assert np.all((small - big[k]) @ inward >= 0)


@pytest.mark.skipif(not embree_available(), reason="embreex is not installed")
def test_embree_and_numpy_agree_on_random_scenes() -> None:
    rng = np.random.default_rng(11)
    for _ in range(3):
        v = rng.uniform(-300, 300, (400, 3))
        f = rng.integers(0, 400, (300, 3))
        f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
        n = 4000
        o = rng.uniform(-2000, 2000, (n, 3))
        tgt = rng.uniform(-300, 300, (n, 3))
        rays = rays_to(o, tgt, rng.uniform(-500, 500, n))
        a = EmbreeCaster(v, f).occluded(*rays)
        b = NumpyCaster(v, f).occluded(*rays)
        assert 0.2 < a.mean() < 0.95
        np.testing.assert_array_equal(a, b)


def test_bad_engine_is_a_user_error() -> None:
    v, f = grid_plate(0.0, 1.0, 1)
    with pytest.raises(LrplanError, match="unknown ray engine"):
        make_caster(v, f, "optix")


@pytest.mark.skipif(not embree_available(), reason="embreex is not installed")
@pytest.mark.parametrize("margin", [None, 0.0])
def test_zero_copy_scene_equals_embreex_copied_scene(monkeypatch: pytest.MonkeyPatch,
                                                     margin: float | None) -> None:
    """The shared-buffer (ctypes) build gives the very answers of embreex's own copying build."""
    import lrplan.visibility.raycast

    rng = np.random.default_rng(21)
    v = rng.uniform(-300, 300, (400, 3))
    f = rng.integers(0, 400, (300, 3))
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    rays = rays_to(rng.uniform(-2000, 2000, (5000, 3)), rng.uniform(-300, 300, (5000, 3)),
                   rng.uniform(-500, 500, 5000))
    shared = EmbreeCaster(v, f, edge_margin_mm=margin)
    assert shared.zero_copy
    monkeypatch.setattr(lrplan.visibility.raycast, "_embree_c", lambda: None)
    copied = EmbreeCaster(v, f, edge_margin_mm=margin)
    assert not copied.zero_copy and copied.n_triangles == shared.n_triangles
    a, b = shared.occluded(*rays), copied.occluded(*rays)
    assert 0.2 < a.mean() < 0.95
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("engine", ENGINES)
def test_zero_max_distance_is_never_blocked(engine: str) -> None:
    """Visibility marks rays to skip with max = 0 (instead of copying the batch without them)."""
    v, f = grid_plate(1000.0, 50.0, 2)
    c = make_caster(v, f, engine)
    o = (np.array([[0.0, 0.0, 0.0], [999.99, 0.0, 0.0], [0.0, 10.0, 0.0]]) - c.centre).astype(np.float32)
    d = np.array([[1.0, 0, 0]] * 3, dtype=np.float32)
    assert c.occluded_raw(o, d, np.array([0.0, 0.0, 2000.0], np.float32)).tolist() == [False, False, True]


def test_dilated_triangles_into_a_buffer() -> None:
    rng = np.random.default_rng(2)
    v = rng.uniform(-100, 100, (50, 3))
    f = np.concatenate([rng.integers(0, 50, (40, 3)), [[3, 3, 4], [5, 6, 5]]])  # two degenerate
    f = f[(f[:, 0] != f[:, 1]) | (f[:, 1] != f[:, 2])]
    for dtype in (np.float32, np.float64):
        plain = dilated_triangles(v, f, 0.01, dtype)
        buf = np.full(9 * len(f) + 4, -7.0, dtype=dtype)
        into = dilated_triangles(v, f, 0.01, dtype, out=buf)
        assert into.base is buf and into.dtype == dtype
        np.testing.assert_array_equal(into, plain)
        assert len(plain) <= len(f) - 2  # degenerate triangles dropped
        assert np.all(buf[9 * len(plain):] == -7.0)  # nothing written past the triangles


@pytest.mark.skipif(not embree_available(), reason="embreex is not installed")
@pytest.mark.parametrize("zero_copy", [True, False])
def test_casters_of_several_poses_are_the_separate_casters(monkeypatch: pytest.MonkeyPatch,
                                                           zero_copy: bool) -> None:
    """One mesh in several poses (a static scene per θ): dilated in one pass on one shared
    device, each pose's caster holds the very triangles and gives the very answers of a
    caster built alone (degenerate faces dropped per pose)."""
    import lrplan.visibility.raycast

    if not zero_copy:
        monkeypatch.setattr(lrplan.visibility.raycast, "_embree_c", lambda: None)
    rng = np.random.default_rng(5)
    f = np.concatenate([rng.integers(0, 30, (40, 3)), [[3, 3, 4]]])
    poses = rng.uniform(-200, 200, (6, 30, 3))
    poses[2, 7] = poses[2, 8]  # a face degenerate in one pose only
    f = np.concatenate([f, [[7, 8, 9]]])
    centre = np.array([10.0, -5.0, 3.0])
    together = EmbreeCaster.poses(poses, f, edge_margin_mm=0.01, centre=centre)
    rays = rays_to(rng.uniform(-600, 600, (4000, 3)), rng.uniform(-200, 200, (4000, 3)),
                   rng.uniform(-100, 100, 4000))
    counts = []
    for k, caster in enumerate(together):
        alone = EmbreeCaster(poses[k], f, edge_margin_mm=0.01, centre=centre)
        n = alone.n_triangles
        counts.append(n)
        assert caster.n_triangles == n and caster.zero_copy == zero_copy
        np.testing.assert_array_equal(caster._mesh_data[0][:9 * n], alone._mesh_data[0][:9 * n])
        a, b = caster.occluded(*rays), alone.occluded(*rays)
        assert 0.05 < a.mean() < 0.95
        np.testing.assert_array_equal(a, b)
    assert counts[2] < counts[0] == counts[1]  # the pose with more degenerate faces
