"""Planning with network registration: the cached per-configuration network against the full
solve, the network bound against every program of a small cell, and the Monte Carlo bundle
adjustment against an independent least-squares solver."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from _brute import order_ok, rule_programs
from cells import small_case
from lrplan.accuracy.budget import _NoiseCache, _Problem, floor_u95
from lrplan.accuracy.network import bundle_fit, station_centroids
from lrplan.accuracy.network_budget import network_bounds, network_floor
from lrplan.accuracy.registration import registrations
from lrplan.model.instrument import Instrument, Registration

INST = Instrument(points_per_sphere=6)


@pytest.fixture(scope="module")
def small() -> tuple:
    return small_case(n_z=2)


def _problem(cell, conf, vis, calibration_um: float | None):  # type: ignore[no-untyped-def]
    cell = copy.deepcopy(cell)
    cell.registration = Registration("network", calibration_um)
    n_f = len(cell.features)
    floor = floor_u95(cell, INST, conf, vis.coverage, vis.spheres, cell.registration)
    prob = _Problem(cell, INST, conf, vis, np.full(n_f, np.inf), floor, np.zeros(n_f, dtype=bool),
                    _NoiseCache(cell, INST, conf))
    return cell, floor, prob


@pytest.mark.parametrize("calibration_um", [None, 4.0])
def test_cached_network_is_the_full_solve(small: tuple, calibration_um: float | None) -> None:
    """Random station sets: the registrations from the per-configuration cache (what planning
    evaluates) against the full solve of each program on its own (its own sphere padding, as
    the final assessment does), within 1e-12 relative."""
    cell, conf, vis = small
    cell, _, prob = _problem(cell, conf, vis, calibration_um)
    cal = cell.registration.calibration_mm(cell.sphere_names)
    rng = np.random.default_rng(3)
    for m in (1, 3, 6, 12):
        orders = np.array([rng.choice(len(conf), m, replace=False) for _ in range(5)])
        cached = prob.registrations(orders)
        for b, order in enumerate(orders):
            sp = [np.flatnonzero(vis.spheres[c]) for c in order]
            width = max(len(s) for s in sp)
            idx = np.full((1, m, width), -1)
            cov = np.zeros((1, m, width, 3, 3))
            for t, s in enumerate(sp):
                idx[0, t, :len(s)] = s
                cov[0, t, :len(s)] = prob.sphere_readings(int(order[t]))[1]
            full = registrations(prob.centres, idx, cov, "network", cal)
            scale = np.abs(full.cov6[0]).max()
            assert np.abs(cached.cov6[b] - full.cov6[0]).max() <= 1e-12 * scale
            assert np.array_equal(cached.broken[b], full.broken[0])
            assert np.allclose(cached.centroid[b], full.centroid[0], rtol=0, atol=1e-9)


@pytest.mark.parametrize("calibration_um", [None, 4.0])
def test_network_bound_is_a_lower_bound_in_every_program(small: tuple, calibration_um: float | None) -> None:
    """Every N_s-feasible ordered program of up to three stations (and random larger ones): no
    feature at any station is under the network bound; the bound is above the floor somewhere
    (it tightens it), and for the program of every configuration it is reached."""
    cell, conf, vis = small
    cell, floor, prob = _problem(cell, conf, vis, calibration_um)
    bound = network_floor(cell, INST, conf, vis.spheres, vis.coverage, floor, np.full(floor.shape[1], np.inf))
    assert np.all(bound >= floor) and np.any(bound > floor * (1 + 1e-4))
    rng = np.random.default_rng(5)
    big = np.array([rng.permutation(len(conf))[:8] for _ in range(200)])
    big = big[[order_ok(vis.spheres, tuple(int(c) for c in o), cell.n_s) for o in big]]
    checked = 0
    for orders in [rule_programs(vis.spheres, cell.n_s, m) for m in (1, 2, 3)] + [big]:
        u95 = prob.u95(orders, vis.coverage)                                   # (B, m, F)
        at = bound[orders]                                                     # (B, m, F)
        fin = np.isfinite(u95)
        assert np.all(u95[fin] >= at[fin] * (1 - 1e-9))
        checked += int(fin.sum())
    assert checked > 1000
    every = np.flatnonzero(vis.spheres.sum(axis=1) >= cell.n_s)
    u_all = prob.u95(every[None], vis.coverage)[0]
    sets = vis.spheres[every]
    full = sets.any(axis=0)
    reach = (sets.sum(axis=1) == full.sum())[:, None] & np.isfinite(u_all)
    # a configuration seeing every sphere: its only sphere set is all of them, the bound is that network
    assert reach.any()
    assert np.allclose(u_all[reach], bound[every][reach], rtol=2e-4)


def test_bundle_fit_is_the_least_squares_solution() -> None:
    """Calibrated spheres (no datum defect): the bundle adjustment of sampled readings equals
    scipy's least-squares solution of the same weighted problem (rotations as vectors)."""
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(11)
    n_s, m, n = 5, 4, 4
    centres = rng.normal(size=(n_s, 3)) * 300
    js = np.array([rng.permutation(n_s)[:n] for _ in range(m)])
    valid = np.ones((m, n), dtype=bool)
    a = rng.normal(size=(m, n, 3, 3)) * 4e-3
    cov = a @ np.swapaxes(a, -1, -2) + np.eye(3) * 1e-5
    w = np.linalg.inv(cov)
    c = station_centroids(centres, js[None], valid[None])[0]
    sigma = 0.003
    cal_w = np.full(n_s, 1 / sigma**2)
    n_smp = 3
    calib = centres[None] + rng.normal(size=(n_smp, n_s, 3)) * sigma
    rot_true = Rotation.from_rotvec(rng.normal(size=(m, 3)) * 1e-4).as_matrix()
    # readings in each station's frame mapped back: y = R_tᵀ (s − c − τ) + c, plus noise
    tau_true = rng.normal(size=(m, 3)) * 0.01
    y0 = np.einsum("mji,mnj->mni", rot_true, centres[js] - c[:, None] - tau_true[:, None]) + c[:, None]
    noise = np.einsum("mnij,zmnj->zmni", np.linalg.cholesky(cov), rng.normal(size=(n_smp, m, n, 3)))
    readings = y0[None] + noise
    rot, tau = bundle_fit(readings, valid, js, centres, w, c, calib, cal_w)
    lw = np.linalg.cholesky(w)                                                 # W = L Lᵀ
    for z in range(n_smp):
        def resid(x: np.ndarray, z: int = z) -> np.ndarray:
            r = Rotation.from_rotvec(x[:3 * m].reshape(m, 3)).as_matrix()
            t = x[3 * m:6 * m].reshape(m, 3)
            s = x[6 * m:].reshape(n_s, 3)
            res = np.einsum("mij,mnj->mni", r, readings[z] - c[:, None]) + (c + t)[:, None] - s[js]
            return np.concatenate([np.einsum("mnji,mnj->mni", lw, res).ravel(),
                                   ((s - calib[z]) / sigma).ravel()])

        x0 = np.concatenate([np.zeros(6 * m), calib[z].ravel()])
        sol = least_squares(resid, x0, xtol=1e-15, ftol=1e-15, gtol=1e-15, method="lm")
        r_ref = Rotation.from_rotvec(sol.x[:3 * m].reshape(m, 3)).as_matrix()
        assert np.abs(rot[z] - r_ref).max() < 1e-10
        assert np.abs(tau[z] - sol.x[3 * m:6 * m].reshape(m, 3)).max() < 1e-8


def test_network_bounds_cover_every_sphere_set(small: tuple) -> None:
    """Each configuration is bounded over every union of sphere sets containing its own."""
    cell, conf, vis = small
    regs, ok = network_bounds(cell, INST, conf, vis.spheres, vis.coverage)
    assert ok.any() and regs
    keys = {tuple(r) for r in vis.spheres}
    unions = set(keys)
    while True:
        more = unions | {tuple(np.logical_or(a, b)) for a in unions for b in unions}
        if more == unions:
            break
        unions = more
    for c in np.flatnonzero(ok)[:5]:
        want = sum(1 for u in unions if np.all(np.array(u) >= vis.spheres[c]))
        got = sum(1 for cov6, _ in regs if np.isfinite(cov6[c]).all())
        assert got == want


def test_completion_screens_exactly_and_meets_what_the_network_can(small: tuple) -> None:
    """From a one-station program with a target between the network bound and that program's
    figures: the screened figure of every candidate equals the full solve of the program with
    it (to rounding), and the completion appends stations until every feature the network can
    meet (by its bound) is within the target."""
    from lrplan.accuracy.network_budget import _Reduced, _Screen, _with_candidates, network_complete

    cell, conf, vis = small
    cell, floor, prob = _problem(cell, conf, vis, None)
    bound = network_floor(cell, INST, conf, vis.spheres, vis.coverage, floor, np.full(floor.shape[1], np.inf))
    start = np.array([int(np.argmax(vis.spheres.sum(axis=1)))])
    now = prob.u95(start[None], vis.coverage)[0].min(axis=0, initial=np.inf)
    best = bound.min(axis=0, initial=np.inf)
    seen = np.isfinite(now)
    assert seen.any()
    target = np.where(seen, 0.5 * (now + best), 1e9)                         # between: met only with more
    prob.budget = target
    fail = prob.failing(now)
    assert fail.any()
    cands = np.setdiff1d(np.flatnonzero(vis.spheres.sum(axis=1) >= cell.n_s), start)
    screen = _Screen(prob)
    got = _with_candidates(prob, screen, start, cands, fail, vis.coverage)
    full = prob.u95(np.stack([np.broadcast_to(start, (len(cands), 1))[:, 0], cands], axis=1),
                    vis.coverage).min(axis=1)
    fin = np.isfinite(got)                                                  # (candidates, failing)
    assert fin.any()
    assert np.allclose(got[fin], full[:, fail][fin], rtol=1e-9)
    # on the datum's complement (the completion's way; a candidate adding a sphere as above)
    red = _Reduced(screen, start)
    assert red.v.shape[1] < red.v.shape[0]                                  # a datum: free spheres
    keeps = ~(vis.spheres[cands] & ~vis.spheres[start].any(axis=0)[None]).any(axis=1)
    assert keeps.any()                                                      # adding no sphere
    short = _with_candidates(prob, screen, start, cands, fail, vis.coverage, reduced=red)
    assert np.array_equal(np.isfinite(short), np.isfinite(got))
    assert np.allclose(short[fin], got[fin], rtol=1e-12)
    prob.work_limit = 10**9
    order = network_complete(prob, start, vis.coverage)
    after = prob.u95(order[None], vis.coverage)[0].min(axis=0, initial=np.inf)
    assert len(order) > 1 and not prob.failing(after).any()


def test_completion_appends_at_most_its_limit_and_only_stations_that_meet_a_feature(small: tuple) -> None:
    """With ``max_added`` the completion stops there; the last station it keeps met at least
    one more feature (those appended after it only for a smaller excess are dropped again);
    and the budget's limit grows with the program (a quarter of its stations, at least two)."""
    from lrplan.accuracy.network_budget import network_complete

    cell, conf, vis = small
    cell, floor, prob = _problem(cell, conf, vis, None)
    bound = network_floor(cell, INST, conf, vis.spheres, vis.coverage, floor, np.full(floor.shape[1], np.inf))
    start = np.array([int(np.argmax(vis.spheres.sum(axis=1)))])
    now = prob.u95(start[None], vis.coverage)[0].min(axis=0, initial=np.inf)
    seen = np.isfinite(now)
    prob.budget = np.where(seen, 0.5 * (now + bound.min(axis=0, initial=np.inf)), 1e9)
    prob.work_limit = 10**9
    full = network_complete(prob, start, vis.coverage)
    assert len(full) > 2
    capped = network_complete(prob, start, vis.coverage, max_added=1)
    assert len(capped) <= 2 and np.array_equal(capped, full[:len(capped)])
    failing = [int(prob.failing(prob.u95(full[None, :k], vis.coverage)[0].min(axis=0, initial=np.inf)).sum())
               for k in range(1, len(full) + 1)]
    assert failing[-1] < failing[-2] and all(b <= a for a, b in zip(failing[:-1], failing[1:], strict=True))
