"""The calibration floor of the cycle-time search against brute force on small cells.

The floor must never exceed the least calibration of a covering N_s-feasible set of m
stations (else the cycle bound it feeds would be false), and the spine method computes
exactly the least over sets of at most m stations.
"""

from __future__ import annotations

import itertools

import lrplan.solve.cycle as cycle
import numpy as np
import pytest
from lrplan.solve.cycle import calibration_floor

PER = 7.5


def _feasible(sph: np.ndarray, n_s: int) -> bool:
    """The N_s rule by a plain closure from every start (independent of the planner's)."""
    for start in range(sph.shape[0]):
        if sph[start].sum() < n_s:
            continue
        union, left = sph[start].copy(), set(range(sph.shape[0])) - {start}
        grew = True
        while left and grew:
            grew = False
            for i in sorted(left):
                if (sph[i] & union).sum() >= n_s:
                    union |= sph[i]
                    left.discard(i)
                    grew = True
        if not left:
            return True
    return False


def _least(cov: np.ndarray, sph: np.ndarray, n_s: int, sizes: range) -> float:
    """Least number of spheres over covering feasible sets with a size in ``sizes``."""
    best = np.inf
    for k in sizes:
        for rows in itertools.combinations(range(cov.shape[0]), k):
            r = list(rows)
            if cov[r].any(axis=0).all() and _feasible(sph[r], n_s):
                best = min(best, int(sph[r].sum()))
    return best


def _instance(seed: int) -> tuple[np.ndarray, np.ndarray, int]:
    rng = np.random.default_rng(seed)
    n, f, s = 10, 7, 5
    n_s = int(rng.integers(2, 4))
    sph = rng.random((n, s)) < rng.uniform(0.4, 0.8)
    sph[rng.integers(0, n), :n_s] = True         # some row can start
    cov = rng.random((n, f)) < 0.3
    cov[rng.integers(0, n, f), np.arange(f)] = True
    return cov, sph, n_s


def _smallest_m(cov: np.ndarray, sph: np.ndarray, n_s: int) -> int | None:
    for k in range(1, cov.shape[0] + 1):
        if np.isfinite(_least(cov, sph, n_s, range(k, k + 1))):
            return k
    return None


@pytest.mark.parametrize("seed", range(24))
def test_floor_against_brute_force(seed: int) -> None:
    cov, sph, n_s = _instance(seed)
    m0 = _smallest_m(cov, sph, n_s)
    if m0 is None:
        pytest.skip("no feasible program on this random instance")
    for m in (m0, min(m0 + 1, cov.shape[0])):
        exact_m = _least(cov, sph, n_s, range(m, m + 1))
        at_most = _least(cov, sph, n_s, range(1, m + 1))
        floor, chosen, stats = calibration_floor(cov, sph, n_s, m, PER, 60.0)
        assert stats["calibration_model"] == "optimal"
        assert floor <= exact_m * PER + 1e-9                  # valid for every m-station set
        if "spines" in stats:
            assert floor == pytest.approx(at_most * PER)     # exact over ≤ m stations
        if m == m0:
            assert floor == pytest.approx(exact_m * PER)     # m least: the two agree
        if chosen is not None:
            assert len(chosen) == m and cov[chosen].any(axis=0).all()
            assert _feasible(sph[chosen], n_s)
            assert sph[chosen].sum() * PER == pytest.approx(floor)
        assert calibration_floor(cov, sph, n_s, m, PER, 60.0)[0] == floor   # same inputs


@pytest.mark.parametrize("seed", range(8))
def test_node_limited_and_chain_cut_floors_stay_valid(seed: int, monkeypatch: pytest.MonkeyPatch) -> None:
    cov, sph, n_s = _instance(seed)
    m0 = _smallest_m(cov, sph, n_s)
    if m0 is None:
        pytest.skip("no feasible program on this random instance")
    exact = _least(cov, sph, n_s, range(m0, m0 + 1)) * PER
    full = calibration_floor(cov, sph, n_s, m0, PER, 60.0)[0]
    monkeypatch.setattr(cycle, "CALIBRATION_MIN_NODES", 0)
    monkeypatch.setattr(cycle, "CALIBRATION_NODES_PER_ROW", 0)
    limited, _, st = calibration_floor(cov, sph, n_s, m0, PER, 60.0)
    assert limited <= full + 1e-9 and st["calibration_model"] in ("optimal", "node_limit")
    monkeypatch.setattr(cycle, "CALIBRATION_MAX_SPINES", 0)            # the chain-cut MIP
    chained, _, st = calibration_floor(cov, sph, n_s, m0, PER, 60.0)
    assert "spines" not in st and chained == pytest.approx(exact)


def test_floor_needs_more_spheres_than_the_plain_cover() -> None:
    """Two features seen only by stations on different sphere triples: a plain cover takes
    two 3-sphere stations (6 spheres), the N_s rule needs a bridge or 4-sphere stations."""
    sph = np.array([[1, 1, 1, 0, 0], [0, 0, 1, 1, 1], [1, 1, 1, 1, 0], [0, 1, 1, 1, 1],
                    [1, 1, 1, 1, 1]], dtype=bool)
    cov = np.array([[1, 0], [0, 1], [1, 0], [0, 1], [0, 0]], dtype=bool)
    floor, chosen, _ = calibration_floor(cov, sph, 3, 2, 1.0, 60.0)
    assert floor == _least(cov, sph, 3, range(2, 3)) == 8.0       # rows 2 and 3 (4 + 4)
    assert chosen is not None and sorted(chosen.tolist()) == [2, 3]
