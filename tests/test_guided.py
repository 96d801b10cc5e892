"""The candidate set chosen along a tour skeleton (lrplan.solve.guided) against brute force:
the least-weight rule-abiding cover of m stations, its dominance filter, its insertion costs;
and the cycle search, which keeps it only where it shortens the cycle."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from _brute import coverable_target, feasible_sets, members, min_stations, random_instance
from lrplan.solve.guided import guided_set, insertion_costs, undominated


def _no_check() -> None:
    return None


def test_the_set_is_the_least_weight_rule_abiding_cover_of_m_stations() -> None:
    rng = np.random.default_rng(11)
    checked = 0
    for _ in range(60):
        cov, sph, n_s, _motion = random_instance(rng, n_max=9)
        target = coverable_target(cov, sph, n_s)
        if not target.any():
            continue
        cov = cov[:, target]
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
