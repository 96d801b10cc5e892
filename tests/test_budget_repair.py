"""The batched registration chains behind the budget repair.

:func:`lrplan.accuracy.uncertainty.registrations` propagates B programs at once as a
linear-Gaussian state of the sphere estimates. Checked against the textbook form (every
estimate a dense Jacobian on all the program's readings, one program at a time, written
out here), over every N_s-feasible ordered program of 3 stations of a small cell; and the
repair's prefix copy against a full recomputation.
"""

from __future__ import annotations

import numpy as np
import pytest
from _brute import rule_programs
from cells import small_case
from lrplan.accuracy.budget import _NoiseCache, _Problem, instrument_u95
from lrplan.accuracy.uncertainty import ILL_CONDITIONED, _skew, build_chain, registrations
from lrplan.model.instrument import Instrument


def _reference(centres: np.ndarray, spheres: list[np.ndarray], covs: list[np.ndarray]) -> list[np.ndarray]:
    """cov6 per station by dense Jacobians on the V = 3R readings, loops everywhere."""
    offsets = np.cumsum([0] + [len(js) for js in spheres])
    v = 3 * int(offsets[-1])
    d = np.zeros((v, v))
    for t, c in enumerate(covs):
        for q in range(len(c)):
            i = 3 * (offsets[t] + q)
            d[i:i + 3, i:i + 3] = c[q]
    contrib: dict[int, list[tuple[np.ndarray, float]]] = {}
    best: dict[int, np.ndarray] = {}
    out = []
    for t, js in enumerate(spheres):
        n = len(js)
        e = np.zeros((n, 3, v))
        for q in range(n):
            e[q, :, 3 * (offsets[t] + q):3 * (offsets[t] + q) + 3] = np.eye(3)
        reg = list(range(n)) if t == 0 else [q for q, j in enumerate(js) if int(j) in best]
        ref = [best[int(js[q])] if t else np.zeros((3, v)) for q in reg]
        w = np.array([1.0 / (np.trace(covs[t][q]) / 3 + np.trace(r @ d @ r.T) / 3)
                      for q, r in zip(reg, ref, strict=True)])
        s = centres[js[reg]]
        c = (w[:, None] * s).sum(0) / w.sum()
        r = s - c
        h = sum(wi * (ri @ ri * np.eye(3) - np.outer(ri, ri)) for wi, ri in zip(w, r, strict=True))
        g = [e[q] - rf for q, rf in zip(reg, ref, strict=True)]
        omega = -np.linalg.pinv(h) @ sum(wi * _skew(ri) @ gi for wi, ri, gi in zip(w, r, g, strict=True))
        tau = -sum(wi * gi for wi, gi in zip(w, g, strict=True)) / w.sum()
        jac = np.vstack([omega, tau])
        out.append(jac @ d @ jac.T)
        for q, j in enumerate(js):
            est = e[q] - _skew(centres[j] - c) @ omega + tau
            contrib.setdefault(int(j), []).append((est, 1.0 / (np.trace(est @ d @ est.T) / 3)))
        for j in js:
            items = contrib[int(j)]
            best[int(j)] = sum(wi * ji for ji, wi in items) / sum(wi for _, wi in items)
    return out


@pytest.fixture(scope="module")
def small() -> tuple:
    return small_case(n_z=1)


def test_batched_registrations_equal_the_dense_jacobian_form(small: tuple) -> None:
    cell, conf, vis = small
    inst = Instrument(points_per_sphere=6, azimuth_urad=8.0)
    orders = rule_programs(vis.spheres, cell.n_s, 3)
    assert len(orders) >= 20
    centres = np.array([s.center_mm for s in cell.spheres])
    fs0 = np.full(len(cell.features), -1, dtype=np.int64)
    chains = [build_chain(cell, inst, conf.z_mm[o], conf.theta_deg[o],
                          [np.flatnonzero(vis.spheres[c]) for c in o], fs0) for o in orders]
    n = max(len(js) for ch in chains for js in ch.spheres)
    idx = np.full((len(orders), 3, n), -1, dtype=np.int64)
    cov = np.zeros((len(orders), 3, n, 3, 3))
    for b, ch in enumerate(chains):
        for t, (js, c) in enumerate(zip(ch.spheres, ch.sphere_cov, strict=True)):
            idx[b, t, :len(js)], cov[b, t, :len(js)] = js, c
    got = registrations(centres, idx, cov)
    for b, ch in enumerate(chains):
        ref = _reference(centres, ch.spheres, ch.sphere_cov)
        for t in range(3):
            if got.condition[b, t] > ILL_CONDITIONED:
                assert got.broken[b, t]
                continue
            assert np.allclose(got.cov6[b, t], ref[t], rtol=1e-9, atol=1e-12 * np.abs(ref[t]).max()), (b, t)
        # one program alone gives what it gives in the batch (no cross-talk between programs)
        alone = registrations(centres, idx[b:b + 1], cov[b:b + 1])
        assert np.allclose(alone.cov6[0], got.cov6[b], rtol=1e-12, atol=0)
    assert (~got.broken[:, 2]).sum() >= 10  # the chains' third stations were checked, not skipped


def test_the_repairs_prefix_copy_equals_a_full_evaluation(small: tuple) -> None:
    cell, conf, vis = small
    inst = Instrument()
    lower = instrument_u95(cell, inst, conf, vis.coverage)
    budget = np.full(len(cell.features), float(np.min(lower)) * 1.1)
    prob = _Problem(cell, inst, conf, vis, budget, lower, np.zeros(len(budget), dtype=bool),
                    _NoiseCache(cell, inst, conf))
    order = rule_programs(vis.spheres, cell.n_s, 2)[0]
    base = prob.evaluate(order, vis.coverage)[2]
    others = [c for c in range(len(conf)) if c not in order]
    trials = np.array([np.insert(order, p, c) for c in others for p in range(3)], dtype=np.int64)
    at = np.tile(np.arange(3), len(others))
    fast = prob.u95(trials, vis.coverage, base=base, first=at)
    full = prob.u95(trials, vis.coverage)
    assert np.array_equal(np.isinf(fast), np.isinf(full))
    assert np.allclose(fast[np.isfinite(full)], full[np.isfinite(full)], rtol=1e-12)
    # propagated from the state the shared prefix leaves: the same figures
    states, kept = prob.prefix_states(order), []
    cont = prob.u95(trials, vis.coverage, base=base, first=at, states=states, after=kept)
    assert np.array_equal(np.isinf(cont), np.isinf(full))
    assert np.allclose(cont[np.isfinite(full)], full[np.isfinite(full)], rtol=1e-10)
    # and the states it kept are each program's own prefix states
    from lrplan.accuracy.registration import kept_prefix_states
    for b in range(0, len(trials), 4):
        own, got = prob.prefix_states(trials[b]), kept_prefix_states(states, kept, b)
        assert len(own) == len(got) == 4
        for x, y in zip(own, got, strict=True):
            assert np.allclose(x.p, y.p, rtol=1e-10, atol=1e-300) and np.array_equal(x.known, y.known)
            assert np.allclose(x.sum_w, y.sum_w, rtol=1e-10) and np.array_equal(x.bad, y.bad)
    for b in range(0, len(trials), 5):  # and each equals the program evaluated alone
        assert np.allclose(prob.evaluate(trials[b], vis.coverage)[2], full[b], rtol=1e-12, equal_nan=True)


def test_a_feature_over_budget_by_monte_carlo_only_does_not_repeat_the_round(small: tuple) -> None:
    """Budget between a feature's linearised and Monte Carlo U95: the linearised check
    passes, Monte Carlo fails, and no linearised pair is over budget to drop. Its station
    pair is dropped instead, so the next round differs (it used to repeat to max_rounds)."""
    from lrplan.accuracy.budget import plan_with_budget
    from lrplan.model.kinematics import motion_of
    from lrplan.solve.flow import solve

    cell, conf, vis = small
    inst = Instrument()
    motion = motion_of(cell, conf)

    def solver(cov: np.ndarray):  # type: ignore[no-untyped-def]
        return solve(cov, vis.spheres, cell.n_s, motion, time_limit_s=20)

    free = plan_with_budget(cell, inst, conf, vis, np.full(len(cell.features), np.inf), solver, samples=1000)
    lin, mc = free.linearised.feature_u95_mm, free.monte_carlo.feature_u95_mm
    k = int(np.argmax(mc / lin))
    assert mc[k] > lin[k] * 1.001  # the case exists on this cell
    budget = np.full(len(lin), 10.0)
    budget[k] = 0.5 * (lin[k] + mc[k])
    res = plan_with_budget(cell, inst, conf, vis, budget, solver, samples=1000, max_rounds=5, margin=0.0)
    assert res.rounds == 2
    assert list(res.over_budget) == [k] and res.over_budget[k].startswith("not met")
    others = [j for j in range(len(lin)) if j != k]
    assert np.all(res.monte_carlo.feature_u95_mm[others] <= budget[others])


def test_the_screened_insertion_is_the_inserted_stations_exact_registration(small: tuple) -> None:
    """The repair's screening registers an inserted station on the state its prefix leaves
    (one batch for every candidate and position): exactly what the whole program gives that
    station (the stations after it are what screening leaves out)."""
    from lrplan.accuracy.budget import _insertions
    from lrplan.accuracy.uncertainty import chain_inserted

    cell, conf, vis = small
    inst = Instrument()
    n_f = len(cell.features)
    prob = _Problem(cell, inst, conf, vis, np.full(n_f, 1.0), np.zeros((len(conf), n_f)),
                    np.zeros(n_f, dtype=bool), _NoiseCache(cell, inst, conf))
    order = rule_programs(vis.spheres, cell.n_s, 2)[0]
    cands = np.array([c for c in range(len(conf)) if c not in order], dtype=np.int64)
    trials, cand, at = _insertions(prob, order, cands)
    assert len(trials) >= 6 and set(at.tolist()) == {0, 1, 2}
    assert all(trials[b, at[b]] == cand[b] and list(np.delete(trials[b], at[b])) == list(order)
               for b in range(len(trials)))
    js, cov = prob.padded(cand)
    cov6, centroid, broken = chain_inserted(prob.centres, prob.prefix_states(order), at, js, cov)
    full = prob.registrations(trials)
    rows = np.arange(len(trials))
    assert np.array_equal(broken, full.broken[rows, at])
    ok = ~broken
    assert np.allclose(cov6[ok], full.cov6[rows, at][ok], rtol=1e-10, atol=0)
    assert np.allclose(centroid, full.centroid[rows, at], rtol=1e-12)


def test_the_cached_sphere_readings_are_the_chains(small: tuple) -> None:
    """The repair's sphere readings, computed for many configurations at once, are the
    covariances a program's chain gives the same spheres."""
    cell, conf, vis = small
    inst = Instrument(azimuth_urad=8.0)
    n_f = len(cell.features)
    prob = _Problem(cell, inst, conf, vis, np.full(n_f, 1.0), np.zeros((len(conf), n_f)),
                    np.zeros(n_f, dtype=bool), _NoiseCache(cell, inst, conf))
    confs = np.arange(len(conf))
    js, cov = prob.padded(confs)
    for c in confs:
        seen = np.flatnonzero(vis.spheres[c])
        ch = build_chain(cell, inst, conf.z_mm[[c]], conf.theta_deg[[c]], [seen], np.full(n_f, -1))
        assert list(js[c, :len(seen)]) == list(seen) and np.all(js[c, len(seen):] == -1)
        assert np.allclose(cov[c, :len(seen)], ch.sphere_cov[0], rtol=1e-12, atol=0)
