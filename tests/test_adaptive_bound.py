"""The lower bound of adaptive sampling over the whole finest lattice (lrplan.sampling.adaptive,
lrplan.visibility.windows): hulls contain every exact sighting, witnesses are never seen together,
the bound never exceeds a fine grid's proven optimum, and the rounds stop on it."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
from pathlib import Path

import numpy as np
import pytest
from cells import box_part, simple_cell
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from lrplan.app.cli import main
from lrplan.app.pipeline import run
from lrplan.importers import yaml_cell
from lrplan.model.cell import Cell, Feature, Sampling, ToolingSphere, validate_cell
from lrplan.model.kinematics import Configurations, grid
from lrplan.sampling.adaptive import AdaptiveOptions, refine
from lrplan.sampling.lattice import Counterexamples, Lattice, certify, finest_lattice, meeting_points
from lrplan.visibility import windows
from lrplan.visibility.engine import Visibility, compute_visibility
from lrplan.visibility.windows import (
    WindowHull,
    group_hull_runs,
    independent_features,
    overlap_graph,
    window_thetas,
)
from test_adaptive import _point, _spheres, frozen, narrow_cell


def _columns(lat: Lattice, theta_deg: np.ndarray) -> np.ndarray:
    """The hull column of each θ (a full circle: θ_max is θ_min's column)."""
    th = lat.hull.theta_deg
    col = np.round((np.asarray(theta_deg) - th[0]) / lat.finest_theta_deg).astype(np.int64) % len(th)
    assert np.allclose(np.mod(th[col] - theta_deg, 360.0) % 360.0, 0.0, atol=1e-9)
    return col


def _check_certificate(lat: Lattice, vis: Visibility, witnesses: np.ndarray) -> None:
    """Every exact sighting lies in its feature's hull; no configuration sees two witnesses."""
    conf = vis.configurations
    col = _columns(lat, conf.theta_deg)
    c, f = np.nonzero(vis.coverage)
    lo, hi = lat.hull.z_lo_mm[f, col[c]], lat.hull.z_hi_mm[f, col[c]]
    assert np.all((conf.z_mm[c] >= lo) & (conf.z_mm[c] <= hi))
    assert vis.coverage[:, witnesses].sum(axis=1).max(initial=0) <= 1


def four_sides_cell() -> Cell:
    """Four points facing four ways (Δ = 30°, normals 90° apart): no configuration sees two,
    so four stations are needed anywhere on the lattice, and the coarse grid has them."""
    feats = [_point(a, 300.0, 30.0, f"D{i}") for i, a in enumerate((0.0, 90.0, 180.0, 270.0))]
    return validate_cell(simple_cell(features=feats, spheres=_spheres((45.0, 135.0, 225.0, 315.0))))


def test_the_rounds_stop_at_once_when_the_count_meets_the_lattice_bound(tmp_path: Path) -> None:
    cell = four_sides_cell()
    res = refine(cell, grid(cell), clock=frozen)
    assert len(res.rounds) == 1 and len(res.configurations) == len(grid(cell))  # no round was run
    assert res.stop_reason == ("proven minimal over the finest lattice (1 mm × 0.5°): 4 features with "
                               "pairwise-disjoint visibility windows")
    stats = res.stats()
    assert stats["adaptive_lattice_lower_bound"] == 4 and stats["adaptive_proven_over_lattice"] is True
    assert stats["adaptive_lattice_witnesses"] == ["D0", "D1", "D2", "D3"]
    # the certificate, on the exact visibility of a dense part of the lattice (25 mm × 0.5°)
    dense = grid(cell, z_step_mm=25.0, theta_step_deg=0.5)
    _check_certificate(res.lattice, compute_visibility(cell, dense), np.arange(4))
    # the bound reaches `plan --json` and the JSON program's stats
    path = yaml_cell.write_cell(cell, tmp_path / "c")
    out = tmp_path / "p.json"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["plan", str(path), "--adaptive", "--json", "-q", "-o", str(out)]) == 0
    summary = json.loads(buf.getvalue())
    assert summary["adaptive_proven_over_lattice"] is True and summary["adaptive_lattice_lower_bound"] == 4
    assert summary["adaptive_lattice_gap"] == 0 and summary["adaptive_stop"].startswith("proven minimal")
    doc = json.loads(out.read_text())
    assert doc["stats"]["adaptive_proven_over_lattice"] is True
    assert doc["stats"]["adaptive_lattice_lower_bound"] == 4


def test_narrow_window_cell_bound_and_gap() -> None:
    """The coarse grid's 2 stations against a lattice bound of 1 (the two windows meet):
    reported with the gap, not proven; adaptive's 1 station is proven minimal."""
    cell = narrow_cell()
    coarse = refine(cell, grid(cell), options=AdaptiveOptions(max_rounds=0), clock=frozen)
    stats = coarse.stats()
    assert coarse.rounds[-1].stations == 2
    assert (stats["adaptive_lattice_lower_bound"], stats["adaptive_lattice_gap"]) == (1, 1)
    assert stats["adaptive_proven_over_lattice"] is False
    planned = run(cell, time_limit_s=20, adaptive=True, clock=frozen)
    assert planned.program.n_stations == 1
    assert planned.solution.stats["adaptive_proven_over_lattice"] is True


@settings(max_examples=5, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(angles=st.lists(st.floats(-180, 180), min_size=3, max_size=6),
       heights=st.lists(st.floats(150, 480), min_size=6, max_size=6),
       deltas=st.lists(st.floats(10, 45), min_size=6, max_size=6))
def test_bound_never_exceeds_the_optimum_of_a_fine_grid(angles: list[float], heights: list[float],
                                                        deltas: list[float]) -> None:
    """Random point features around the box (which occludes): every exact sighting on a
    20 mm × 2° grid lies in the hulls, witnesses are never seen together, and the bound
    is at most the grid's proven optimum (the lattice's optimum is at most that)."""
    feats = [_point(a, heights[i], deltas[i], f"F{i}") for i, a in enumerate(angles)]
    cell = validate_cell(simple_cell(features=feats, spheres=_spheres((0.0, 90.0, 180.0, 270.0)),
                                     sampling=Sampling(z_step_mm=20.0, theta_step_deg=2.0)))
    planned = run(cell, time_limit_s=20, clock=frozen)
    _, lat = finest_lattice(cell, 1.0, 0.5)
    unreached = np.array(sorted(planned.solution.unreachable), dtype=np.int64)
    bound = lat.bound(unreached)
    _check_certificate(lat, planned.visibility, bound.witnesses)
    assert planned.program.stations_proven
    assert bound.stations <= planned.program.n_stations
    assert set(bound.unseen) <= set(unreached.tolist())  # no window: no grid reaches it either


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), n_f=st.integers(1, 9), n_t=st.integers(1, 12))
def test_overlap_graph_and_group_hulls_match_brute_force(seed: int, n_f: int, n_t: int) -> None:
    rng = np.random.default_rng(seed)
    lo = rng.uniform(0, 100, (n_f, n_t))
    hi = lo + rng.uniform(-20, 40, (n_f, n_t))  # negative: empty
    lo[hi < lo], hi[hi < lo] = np.inf, -np.inf
    hull = WindowHull(np.arange(n_t, dtype=np.float64), lo, hi)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(windows, "_PAIRS", 7)  # several θ chunks
        mp.setattr(windows, "_ROWS", 2 * n_t)  # several group chunks
        adj = overlap_graph(hull)
        groups = rng.random((5, n_f)) < 0.4
        runs = group_hull_runs(hull, groups)
    for i in range(n_f):
        for j in range(n_f):
            assert adj[i, j] == bool(np.any(np.maximum(lo[i], lo[j]) <= np.minimum(hi[i], hi[j])))
    got = {(int(g), float(t), float(a), float(b)) for g, t, a, b in
           zip(runs.group, runs.theta_deg, runs.z_lo_mm, runs.z_hi_mm, strict=True)}
    want = set()
    for g in range(5):
        members = np.flatnonzero(groups[g])
        if len(members) == 0:
            continue
        a, b = lo[members].max(axis=0), hi[members].min(axis=0)
        want |= {(g, float(t), float(a[t]), float(b[t])) for t in range(n_t) if a[t] <= b[t]}
    assert got == want
    # the independent set: eligible, pairwise non-adjacent, maximal, deterministic
    eligible = rng.random(n_f) < 0.8
    chosen = independent_features(adj, eligible)
    assert np.all(eligible[chosen]) and np.all(np.diag(adj)[chosen])
    assert not (adj[np.ix_(chosen, chosen)] & ~np.eye(len(chosen), dtype=bool)).any()
    others = np.flatnonzero(eligible & np.diag(adj) & ~np.isin(np.arange(n_f), chosen))
    assert all(adj[o, chosen].any() for o in others)
    assert np.array_equal(chosen, independent_features(adj, eligible))


def test_window_thetas_end_at_a_limited_tables_off_lattice_end() -> None:
    cell = simple_cell()
    cell.turntable.theta_min_deg, cell.turntable.theta_max_deg = -150.0, 170.25
    t = window_thetas(cell, 0.5)
    assert t[0] == -150.0 and t[-1] == 170.25 and np.isclose(t[-2], 170.0)
    cell.turntable.theta_min_deg, cell.turntable.theta_max_deg = -180.0, 180.0
    assert len(window_thetas(cell, 0.5)) == 720  # the full circle once


def test_bound_on_a_generated_cell_with_holes_and_occlusion() -> None:
    """The example generator's small cell (300 features, multi-point holes, an occluding
    part): every exact sighting of the 10 mm × 5° grid lies in the hulls, the witnesses are
    never seen together there, and the bound is at most that grid's proven optimum."""
    from example_cells import generate_cell

    cell = generate_cell(seed=0, size="small")
    planned = run(cell, time_limit_s=60, z_step_mm=10.0, theta_step_deg=5.0, clock=frozen)
    _, lat = finest_lattice(cell, 1.0, 0.5)
    bound = lat.bound(np.array(sorted(planned.solution.unreachable), dtype=np.int64))
    _check_certificate(lat, planned.visibility, bound.witnesses)
    assert planned.program.stations_proven
    assert 2 <= bound.stations <= planned.program.n_stations
    # the exact certificate casts a cell of the witnesses alone: their visibility is the same
    rows = np.arange(0, len(planned.configurations), 7)
    witnesses_only = dataclasses.replace(cell, features=[cell.features[k] for k in bound.witnesses])
    alone = compute_visibility(witnesses_only, planned.configurations.subset(rows))
    assert np.array_equal(alone.coverage, planned.visibility.coverage[rows][:, bound.witnesses])
    assert np.array_equal(alone.spheres, planned.visibility.spheres[rows])
    # and with one sphere (its first pass) at least as much: fewer occluders
    one = dataclasses.replace(witnesses_only, spheres=cell.spheres[:1], n_s=1)
    quick = compute_visibility(one, planned.configurations.subset(rows))
    assert not (alone.coverage & ~quick.coverage).any()


def channels_cell() -> Cell:
    """A (+x face) and B (+y face) each at the bottom of a channel of fins: seen only from
    within ~35° of their normals, so never together; their analytic windows (Δ = 60°, no
    occlusion) meet around 45°, so the window bound is 1 against a count of 2."""
    def face(name: str, normal: tuple[float, float, float]) -> Feature:
        n = np.array([normal])
        return Feature(name, "surface_point", 200.0 * n + np.array([[0.0, 0.0, 300.0]]), n, 60.0)

    feats = [face("A", (1.0, 0.0, 0.0)), face("B", (0.0, 1.0, 0.0))]
    fins = [box_part((300.0, 10.0, 400.0), (350.0, s * 205.0, 300.0), f"fx{k}")
            for k, s in enumerate((1, -1))]
    fins += [box_part((10.0, 300.0, 400.0), (s * 205.0, 350.0, 300.0), f"fy{k}")
             for k, s in enumerate((1, -1))]
    spheres = [ToolingSphere(f"TS{j}", np.array([700 * np.cos(a), 700 * np.sin(a), 50.0]), 19.05)
               for j, a in enumerate(np.radians(np.arange(0.0, 360.0, 45.0)))]
    cell = simple_cell(features=feats, spheres=spheres,
                       sampling=Sampling(z_step_mm=250.0, theta_step_deg=30.0))
    cell.meshes = [*cell.meshes, *fins]
    return validate_cell(cell)


def test_exact_certificate_proves_what_the_windows_cannot() -> None:
    cell = channels_cell()
    coarse = AdaptiveOptions(finest_z_mm=2.0, finest_theta_deg=1.0)
    plain = refine(cell, grid(cell), options=coarse, clock=frozen)
    assert plain.rounds[-1].stations == 2 and plain.stats()["adaptive_lattice_lower_bound"] == 1
    assert "not proven minimal" in plain.stop_reason
    proved = refine(cell, grid(cell), options=dataclasses.replace(coarse, certify=True), clock=frozen)
    assert len(proved.rounds) == 1  # stopped at once, after the coarse solve
    assert proved.stop_reason.startswith("proven minimal over the finest lattice (2 mm × 1°): 2 features")
    stats = proved.stats()
    assert stats["adaptive_proven_over_lattice"] is True and stats["adaptive_lattice_lower_bound"] == 2
    assert stats["adaptive_lattice_exact_configurations"] > 1000
    # brute force over the whole lattice (2 mm × 1°): no configuration seeing N_s spheres sees both
    lattice = grid(cell, z_step_mm=2.0, theta_step_deg=1.0)
    vis = compute_visibility(cell, lattice)
    usable = vis.spheres.sum(axis=1) >= cell.n_s
    assert not (vis.coverage.all(axis=1) & usable).any()
    assert vis.coverage[usable].any(axis=0).all()  # each is seen (by usable configurations) alone
    # the points cast are exactly the lattice points inside both hulls
    _, lat = finest_lattice(cell, 2.0, 1.0)
    z, t = meeting_points(cell, lat, np.array([0, 1]))
    col = _columns(lat, lattice.theta_deg)
    inside = np.ones(len(lattice), dtype=bool)
    for f in (0, 1):
        inside &= (lattice.z_mm >= lat.hull.z_lo_mm[f, col]) & (lattice.z_mm <= lat.hull.z_hi_mm[f, col])
    assert {(float(a), float(b)) for a, b in zip(z, t, strict=True)} == {
        (float(a), float(b)) for a, b in zip(lattice.z_mm[inside], lattice.theta_deg[inside], strict=True)}


def test_certificate_finds_a_pair_seen_together_off_the_samples() -> None:
    """The narrow-window cell's two points are never seen together on the coarse grid, but
    are on the lattice (θ ≈ −10°): the certificate says so instead of proving 2 stations."""
    cell = narrow_cell()
    _, lat = finest_lattice(cell, 1.0, 0.5)
    found = certify(cell, lat, np.array([0, 1]))
    assert isinstance(found, Counterexamples) and found.pairs == [(0, 1)]
    # the configuration it found does see both, with N_s spheres: a one-station program
    vis = compute_visibility(cell, Configurations(found.z_mm, found.theta_deg, 0, 0))
    assert vis.coverage.all() and vis.spheres.sum() >= cell.n_s
    assert -16.0 <= found.theta_deg[0] <= -4.0


def test_plan_certify_lattice_flag(tmp_path: Path) -> None:
    cell = channels_cell()
    cell.sampling.finest_z_mm, cell.sampling.finest_theta_deg = 2.0, 1.0
    path = yaml_cell.write_cell(cell, tmp_path / "c")
    for flags, proven in (([], False), (["--certify-lattice"], True)):
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            assert main(["plan", str(path), "--adaptive", *flags, "--json", "-q"]) == 0
        summary = json.loads(buf.getvalue())
        assert summary["stations"] == 2 and summary["adaptive_proven_over_lattice"] is proven
        assert summary["adaptive_lattice_lower_bound"] == (2 if proven else 1)
