"""The budget's floor and its chain witness against brute force on a small cell.

Every N_s-feasible ordered program of up to four stations of an 8-configuration cell is
enumerated and evaluated (linearised, every station, every feature, batched):

* the floor (:func:`lrplan.accuracy.budget.floor_u95`) is a lower bound on every feature's
  u95 at every station of every program, for ``chain`` and ``network``;
* under ``chain`` the first-station figure (:func:`first_station_registration`) is exactly
  what a program starting there gives (the witness is real), and not a bound (a later
  station can be a fraction of a per cent below it);
* met where achievable: with a budget that the enumeration shows one program meets for
  every feature it can be met for, the planner meets every one of them.
"""

from __future__ import annotations

import numpy as np
import pytest
from _brute import rule_programs
from cells import budget_problem, small_case
from lrplan.accuracy.budget import (
    _pair_figures,
    first_station_registration,
    plan_with_budget,
)
from lrplan.model.instrument import Instrument
from lrplan.model.kinematics import motion_of
from lrplan.solve.flow import solve

INST = Instrument(points_per_sphere=6)


@pytest.fixture(scope="module")
def small() -> tuple:
    return small_case(n_z=1)


def _every_program(cell, conf, vis, strategy: str):  # type: ignore[no-untyped-def]
    """(prob, floor, per m: programs (B, m) and their (B, m, F) u95)."""
    cell, floor, prob = budget_problem(cell, conf, vis, INST, strategy)
    out = []
    for m in (1, 2, 3, 4):
        orders = rule_programs(vis.spheres, cell.n_s, m)
        out.append((orders, prob.u95(orders, vis.coverage)))
    return cell, prob, floor, out


@pytest.mark.parametrize("strategy", ["chain", "network"])
def test_the_floor_is_a_lower_bound_in_every_program(small: tuple, strategy: str) -> None:
    cell, conf, vis = small
    _, _, floor, runs = _every_program(cell, conf, vis, strategy)
    checked = 0
    for orders, u95 in runs:
        at = floor[orders]                                      # (B, m, F) the floor of each station's pairs
        fin = np.isfinite(u95)
        assert np.all(np.isfinite(at[fin]))                     # covered wherever a figure exists
        assert np.all(u95[fin] >= at[fin]), strategy
        checked += int(fin.sum())
    assert checked > 500
    # and it is tight somewhere: within 5 % of a program's figure for some pair
    best = min(float(np.min(u95[np.isfinite(u95)] / floor[orders][np.isfinite(u95)])) for orders, u95 in runs)
    assert best < 1.05


def test_the_chain_first_station_figure_is_what_a_program_starting_there_gives(small: tuple) -> None:
    cell, conf, vis = small
    cell, _, _, runs = _every_program(cell, conf, vis, "chain")
    first = _pair_figures(cell, INST, conf, vis.coverage, [first_station_registration(
        cell, INST, conf, vis.spheres, cell.registration)])[0]
    for orders, u95 in runs:
        got = u95[:, 0]                                         # the first station of every program
        fin = np.isfinite(got)
        assert np.allclose(got[fin], first[orders[:, 0]][fin], rtol=1e-12)
    # not a bound: a later station's fit weights its spheres by their estimates' variance too,
    # which can lower its figure a little below the first station's (by < 1 % here; the
    # floor stays the bound), so the first-station figure serves as a witness only
    for orders, u95 in runs[1:]:
        later = u95[:, 1:]
        fin = np.isfinite(later)
        ratio = later[fin] / first[orders[:, 1:]][fin]
        assert ratio.min() > 0.99
    assert ratio.min() < 1.0


@pytest.mark.parametrize("strategy", ["chain", "network"])
def test_met_where_achievable_against_brute_force(small: tuple, strategy: str) -> None:
    cell, conf, vis = small
    cell, _, floor, runs = _every_program(cell, conf, vis, strategy)
    best_floor = floor.min(axis=0)
    margin = 0.03
    # per-feature budgets: half of the features 2 % above their floor, half 2 % below it
    target = best_floor * np.where(np.arange(len(best_floor)) % 2 == 0, 1.02, 0.98)
    budget = target / (1 - margin)
    achievable = best_floor <= target
    assert 0 < achievable.sum() < len(best_floor)
    # brute force: the programs meeting every achievable feature at once (each at its best station)
    seen = vis.coverage.any(axis=0)
    meets_all = [orders[b] for orders, u95 in runs for b in range(len(orders))
                 if np.all((u95[b].min(axis=0) <= target)[achievable])
                 and np.all(np.isfinite(u95[b].min(axis=0))[seen])]
    assert meets_all, "the case needs a program measuring every feature, each achievable one within target"
    motion = motion_of(cell, conf)

    def solver(cov: np.ndarray):  # type: ignore[no-untyped-def]
        return solve(cov, vis.spheres, cell.n_s, motion, time_limit_s=20)

    res = plan_with_budget(cell, INST, conf, vis, budget, solver, samples=1000, margin=margin)
    lin = res.linearised.feature_u95_mm
    assert np.all(lin[achievable] <= target[achievable]), (strategy, lin, target)
    assert set(res.over_budget) == set(np.flatnonzero(~achievable))
    fewest = min(len(p) for p in meets_all)
    assert res.relaxation_bound <= fewest <= len(res.solution.stations)  # the bound is a bound
    # proven exactly when the count reaches the relaxation's (proven) bound; else the gap is given
    assert res.proven == (len(res.solution.stations) == res.relaxation_bound)
    assert res.solution.station_lower_bound == res.relaxation_bound
    if res.proven:
        assert len(res.solution.stations) == fewest


def test_the_registration_terms_are_the_displacement_operators_products() -> None:
    """A Σ Aᵀ entry by entry (:func:`registration_terms`, in blocks) is the matrix product of
    the displacement operator A(x − c) with Σ, across block boundaries and for points sharing Σ."""
    from lrplan.accuracy.budget_floor import TERMS_BLOCK, registration_terms
    from lrplan.accuracy.linearised import _displacement_operator

    rng = np.random.default_rng(7)
    n, k = 2 * TERMS_BLOCK + 17, 5
    x, c = rng.normal(size=(n, 3)) * 800.0, rng.normal(size=(k, 3)) * 50.0
    root = rng.normal(size=(k, 6, 6)) * np.array([1e-5] * 3 + [1e-3] * 3)[:, None]
    cov6 = root @ np.swapaxes(root, 1, 2)
    which = rng.integers(0, k, n)
    a = _displacement_operator(x, c[which])
    expected = a @ cov6[which] @ np.swapaxes(a, 1, 2)
    got = registration_terms(x - c[which], cov6, which)
    assert np.allclose(got, expected, rtol=1e-12, atol=1e-15 * np.abs(expected).max())
    assert np.array_equal(got, np.swapaxes(got, 1, 2))  # symmetric exactly
