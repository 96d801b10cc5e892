"""The candidate set chosen along a tour skeleton (lrplan.solve.guided) against brute force:
the least-weight rule-abiding cover of m stations, its dominance filter, its insertion costs;
and the cycle search, which keeps it only where it shortens the cycle."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from _brute import (
    coverable_instances,
    feasible_sets,
    members,
    min_cycle,
    min_stations,
    order_ok,
)
from lrplan.model.kinematics import Motion
from lrplan.solve.flow import solve
from lrplan.solve.guided import guided_set, insertion_costs, undominated


def _no_check() -> None:
    return None


def test_the_set_is_the_least_weight_rule_abiding_cover_of_m_stations() -> None:
    rng = np.random.default_rng(11)
    checked = 0
    for cov, sph, n_s, _motion in coverable_instances(rng, 60, n_max=9):
        m = min_stations(cov, sph, n_s, np.ones(cov.shape[1], dtype=bool))
        if m is None:
            continue
        weight = np.round(rng.uniform(0.0, 10.0, cov.shape[0]), 1)
        weight[rng.random(cov.shape[0]) < 0.3] = 0.0          # ties, as on the way of a skeleton
        n = cov.shape[0]
        best = min((float(weight[members(mask, n)].sum()) for mask in feasible_sets(sph, n_s)
                    if len(members(mask, n)) == m and cov[members(mask, n)].any(axis=0).all()),
                   default=None)
        got = guided_set(cov, sph, n_s, m, weight, 60.0, _no_check)
        assert best is not None
        assert got is not None
        chosen = got.tolist()
        assert len(chosen) == m and len(set(chosen)) == m
        assert cov[chosen].any(axis=0).all()
        mask = sum(1 << c for c in chosen)
        assert mask in feasible_sets(sph, n_s)                 # some order obeys the N_s rule
        assert float(weight[chosen].sum()) == pytest.approx(best, abs=1e-9)
        checked += 1
    assert checked >= 20


def test_undominated_rows_by_brute_force() -> None:
    rng = np.random.default_rng(3)
    for _ in range(30):
        n = int(rng.integers(2, 40))
        cov = rng.random((n, int(rng.integers(1, 70)))) < 0.6   # past one 64-bit word too
        sph = rng.random((n, 3)) < 0.7
        weight = rng.integers(0, 4, n).astype(float)
        got = undominated(cov, sph, weight)
        for i in range(n):
            dominated = any(
                j != i and (sph[j] == sph[i]).all() and (cov[j] >= cov[i]).all() and
                (weight[j], j) < (weight[i], i) for j in range(n))
            assert got[i] == (not dominated)


def test_insertion_costs_are_the_cheapest_detour_over_every_leg() -> None:
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 10, (8, 2))
    d = np.abs(pts[:, None, :] - pts[None, :, :]).max(axis=2)      # a metric (Chebyshev)
    home, skeleton, rows = 0, [3, 5, 1], np.arange(8)
    nodes = [home, *skeleton, home]
    to_rows = d[nodes][:, rows]
    legs = np.array([d[a, b] for a, b in itertools.pairwise(nodes)])
    got = insertion_costs(to_rows, legs)
    for c in rows:
        want = min(d[a, c] + d[c, b] - d[a, b] for a, b in itertools.pairwise(nodes))
        assert got[c] == pytest.approx(want)
    assert got[skeleton] == pytest.approx(0.0)                  # on the skeleton: no detour
    assert (got >= -1e-12).all()                                # the triangle inequality


def _instance(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, int, Motion]:
    """More rows than the exact enumeration takes (cycle.MAX_ENUM_ROWS), few stations."""
    n, s, f = int(rng.integers(18, 24)), 5, int(rng.integers(4, 9))
    sph = rng.random((n, s)) < 0.7
    cov = rng.random((n, f)) < 0.3
    motion = Motion(rng.uniform(0, 1000, n), rng.uniform(-180, 180, n), speed_mm_s=100.0,
                    speed_deg_s=10.0, time_per_sphere_s=2.0, time_per_point_s=0.5)
    return cov, sph, 3, motion


def test_the_cycle_search_keeps_a_guided_set_only_when_shorter(monkeypatch: pytest.MonkeyPatch) -> None:
    """Solves with and without the guided sets: both programs valid and minimal, the
    guided one never longer, never below the brute-force shortest cycle, and the bound
    never above it."""
    import lrplan.solve.cycle as cycle_mod

    rng = np.random.default_rng(7)
    guided_ran = 0
    for _ in range(12):
        cov, sph, n_s, motion = _instance(rng)
        with_guided = solve(cov, sph, n_s, motion, time_limit_s=60.0)
        m, target = with_guided.n_stations, with_guided.covered   # the count: proven (test_solve)
        if not with_guided.stations_proven or not 0 < m <= 4:
            continue
        with monkeypatch.context() as mp:
            mp.setattr(cycle_mod, "_guided", lambda *a, **k: None)
            without = solve(cov, sph, n_s, motion, time_limit_s=60.0)
        best = min_cycle(cov, sph, n_s, target, m, motion) + 0.5 * target.sum()
        for sol in (with_guided, without):
            order = tuple(sol.stations.tolist())
            assert len(order) == m and order_ok(sph, order, n_s)
            assert cov[list(order)].any(axis=0)[target].all()
            assert sol.cycle_lower_bound_s <= best + 1e-6 <= sol.cycle_time_s + 2e-6
        assert with_guided.cycle_time_s <= without.cycle_time_s + 1e-9
        guided_ran += "guided_cycles_s" in with_guided.stats["cycle"]
    assert guided_ran >= 3


def test_the_guided_sets_beyond_held_karps_range_run_only_where_the_gap_is_over_one_percent() -> None:
    """cycle._guided_worth_it: within Held-Karp's range always; beyond it while the proven gap
    (cycle − bound) / cycle is over GUIDED_LARGE_GAP, up to GUIDED_LARGE_MAX_STATIONS."""
    import numpy as np
    from lrplan.solve import cycle

    def state(cycle_s: float, bound_s: float) -> cycle.CycleResult:
        best = cycle.Priced(np.arange(3), cycle_s - 20.0, 0.0, False, 10.0, 10.0)
        return cycle.CycleResult(best, bound_s, False)

    wide, narrow = state(1000.0, 980.0), state(1000.0, 995.0)      # gaps 2 % and 0.5 %
    assert cycle._guided_worth_it(narrow, cycle.GUIDED_MAX_STATIONS)
    assert not cycle._guided_worth_it(narrow, cycle.GUIDED_MAX_STATIONS + 1)
    assert cycle._guided_worth_it(wide, cycle.GUIDED_MAX_STATIONS + 1)
    assert cycle._guided_worth_it(wide, cycle.GUIDED_LARGE_MAX_STATIONS)
    assert not cycle._guided_worth_it(wide, cycle.GUIDED_LARGE_MAX_STATIONS + 1)
