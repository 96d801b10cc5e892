"""Re-rooting a budgeted chain program (:mod:`lrplan.accuracy.chain_head`), against brute force on a
small cell: the head's state figures are the whole program's, the first-station figures are the
one-station programs', pruning keeps every feature met and stops only where no station can go,
and the re-rooted repair meets what the best of every ordered N_s-feasible program of a few
stations meets.
"""

from __future__ import annotations

import numpy as np
import pytest
from _brute import order_ok, rule_programs
from cells import small_case
from lrplan.accuracy import chain_head
from lrplan.accuracy.budget import _NoiseCache, _Problem, floor_u95
from lrplan.accuracy.budget_repair import _greedy, _repair
from lrplan.accuracy.registration import _initial_state
from lrplan.model.instrument import Instrument


@pytest.fixture(scope="module")
def small() -> tuple:
    return small_case(n_z=2, n_theta=8)


def _problem(small: tuple, budget: np.ndarray | None = None) -> tuple[_Problem, np.ndarray]:
    cell, conf, vis = small
    inst = Instrument(azimuth_urad=8.0)
    lower = floor_u95(cell, inst, conf, vis.coverage, vis.spheres, cell.registration)
    n_f = len(cell.features)
    budget = np.full(n_f, 1.0) if budget is None else budget
    prob = _Problem(cell, inst, conf, vis, budget, lower, np.zeros(n_f, dtype=bool),
                    _NoiseCache(cell, inst, conf))
    return prob, vis.coverage.copy()


def _witness_budget(small: tuple) -> np.ndarray:
    """Each feature's target just over its best first-station figure: met only near its witnesses."""
    prob, allowed = _problem(small)
    feats = np.arange(allowed.shape[1])
    best = chain_head.first_figures(prob, allowed, feats).min(axis=0)
    assert np.isfinite(best).all()
    return best * 1.0005


def test_the_heads_state_figures_are_the_whole_programs(small: tuple) -> None:
    """A station registered on the state the head leaves (:func:`chain_head._after`, then
    :func:`chain_head._figures`) gets what the whole program gives it, for every 7th ordered
    N_s-feasible program of 3 stations."""
    prob, allowed = _problem(small)
    cell = prob.cell
    feats = np.arange(allowed.shape[1])
    orders = rule_programs(prob.vis.spheres, cell.n_s, 3)[::7]  # every 7th: ~380 programs
    assert len(orders) >= 300
    init = _initial_state(1, len(prob.centres), cell.registration.calibration_mm(cell.sphere_names))
    full = prob.u95(orders, allowed)
    for b, o in enumerate(orders):
        st = chain_head._after(prob, init, o[:1], 0)
        st = chain_head._after(prob, st, o[1:2], 1)
        got = chain_head._figures(prob, st, o[2:], feats, allowed)[0]
        assert np.array_equal(np.isinf(got), np.isinf(full[b, 2]))
        assert np.allclose(got[np.isfinite(got)], full[b, 2][np.isfinite(got)], rtol=1e-10)


def test_first_figures_are_the_one_station_programs(small: tuple) -> None:
    prob, allowed = _problem(small)
    feats = np.arange(allowed.shape[1])
    first = chain_head.first_figures(prob, allowed, feats)
    ones = prob.u95(np.arange(len(allowed), dtype=np.int64)[:, None], allowed)[:, 0]
    held = allowed & (prob.lower <= prob.budget[None])
    assert held.any()
    assert np.array_equal(np.isfinite(first), held & np.isfinite(ones))
    fin = np.isfinite(first)
    assert np.allclose(first[fin], ones[fin], rtol=2e-4)  # the tabulated radius against the exact one


def _failing(prob: _Problem, order: np.ndarray, allowed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    best = prob.evaluate(np.asarray(order, dtype=np.int64), allowed)[1]
    return prob.failing(best), np.isfinite(best)


def test_prune_keeps_every_feature_and_stops_where_no_station_can_go(small: tuple) -> None:
    budget = _witness_budget(small) * 1.01
    prob, allowed = _problem(small, budget)
    spheres, n_s = prob.vis.spheres, prob.cell.n_s
    order = [int(c) for c in rule_programs(spheres, n_s, 2)[0]]
    for c in range(len(spheres)):  # then every configuration that keeps the rule, up to 6 stations
        if len(order) < 6 and c not in order and order_ok(spheres, (*order, c), n_s):
            order.append(c)
    order = np.array(order, dtype=np.int64)
    assert len(order) == 6
    fail0, seen0 = _failing(prob, order, allowed)
    got = chain_head.prune(prob, order, allowed, work_end=10**12)
    assert len(got) < len(order) and order_ok(spheres, tuple(int(c) for c in got), n_s)
    assert [c for c in order if c in got] == list(got)  # the stations kept, in their order
    fail, seen = _failing(prob, got, allowed)
    assert not (fail & ~fail0).any() and not (seen0 & ~seen).any()
    for t in range(len(got)):  # brute force: no further removal keeps the rule and every feature
        less = np.delete(got, t)
        if not order_ok(spheres, tuple(int(c) for c in less), n_s):
            continue
        f, s = _failing(prob, less, allowed)
        assert (f & ~fail0).any() or (seen0 & ~s).any()


def test_the_rerooted_repair_meets_what_brute_force_meets(small: tuple) -> None:
    """Targets just over each feature's best first-station figure: the greedy repair leaves
    features failing, the re-rooted one meets every feature some ordered N_s-feasible program
    of up to 3 stations meets, never loses one the greedy met, and is deterministic."""
    budget = _witness_budget(small)
    prob, allowed = _problem(small, budget)
    spheres, n_s = prob.vis.spheres, prob.cell.n_s
    start = rule_programs(spheres, n_s, 2)[0]
    greedy = _greedy(prob, start, allowed)
    fail_g, _ = _failing(prob, greedy, allowed)
    assert fail_g.any()  # the case exists: the greedy alone leaves features failing
    prob.work = 0
    got = _repair(prob, start, allowed)
    fail, _ = _failing(prob, got, allowed)
    assert order_ok(spheres, tuple(int(c) for c in got), n_s)
    assert not (fail & ~fail_g).any() and fail.sum() < fail_g.sum()
    brute = np.zeros(allowed.shape[1], dtype=bool)
    for m in (1, 2, 3):
        orders = rule_programs(spheres, n_s, m)
        u = prob.u95(orders, allowed).min(axis=1)
        brute |= (~prob.failing(u)).any(axis=0)
    assert not (brute & fail).any(), np.flatnonzero(brute & fail)
    prob2, _ = _problem(small, budget)
    assert np.array_equal(_repair(prob2, start, allowed), got)
