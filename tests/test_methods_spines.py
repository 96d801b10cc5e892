"""The spine decomposition of the N_s rule (methods/spines.py) against brute force."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
from _brute import coverable_target, feasible_set, min_stations, random_instance
from lrplan.solve import methods
from lrplan.solve.feasibility import is_feasible, reachable_configurations
from lrplan.solve.methods import spines


def test_spines_characterise_feasibility() -> None:
    """A set of sphere sets is feasible exactly when it holds a minimal spine whose union
    holds every set: checked against Algorithm 2 on every subset of random types."""
    rng = np.random.default_rng(5)
    checked = 0
    for _ in range(8):
        n_sph = int(rng.integers(4, 8))
        types = np.unique(rng.random((10, n_sph)) < 0.6, axis=0)
        n_s = int(rng.integers(2, 4))
        sp = spines.spines(types, n_s)
        assert sp is not None
        masks = spines.type_masks(types)
        # every spine is a valid chain, minimal among the spines of its union
        for s in sp:
            assert is_feasible(types[list(s.types)], n_s)
            assert int(np.bitwise_or.reduce(masks[list(s.types)])) == s.union
            for t in sp:
                assert not (t.union == s.union and set(t.types) < set(s.types))
        u = len(types)
        for q in range(1, 1 << u):
            members = [k for k in range(u) if q >> k & 1]
            union = int(np.bitwise_or.reduce(masks[members]))
            usable = bool((types[members].sum(axis=1) >= n_s).all())
            held = usable and any(s.union == union and set(s.types) <= set(members) for s in sp)
            assert held == is_feasible(types[members], n_s), (members, types, n_s)
            checked += 1
    assert checked > 1000


def test_enumeration_is_bounded_by_its_work_limit() -> None:
    types = np.unique(np.random.default_rng(1).random((40, 8)) < 0.7, axis=0)
    assert spines.spines(types, 3, max_states=10) is None
    assert spines.spines(types, 3) is not None


def _instances(seed: int, tries: int) -> Iterator[tuple[np.ndarray, np.ndarray, int, int]]:
    rng = np.random.default_rng(seed)
    for _ in range(tries):
        cov, sph, n_s, _ = random_instance(rng, n_max=12)
        target = coverable_target(cov, sph, n_s)
        reach = reachable_configurations(sph, n_s)
        c, s = cov[reach][:, target], sph[reach]
        m = min_stations(cov, sph, n_s, target)
        if m is not None and c.shape[1] > 0:
            yield c, s, n_s, m


@pytest.fixture
def mip_path(monkeypatch: pytest.MonkeyPatch) -> None:
    """chains without its enumeration (so the spine path runs on small instances) and a
    frozen clock (the status follows from the search, not from the machine's speed)."""
    from types import SimpleNamespace

    import lrplan.solve.methods.chains as chains_mod

    monkeypatch.setattr(chains_mod, "MAX_ENUM_FREE", -1)
    monkeypatch.setattr(spines, "MAX_SPINES", 10_000)   # every small instance by spines
    monkeypatch.setattr(methods, "time", SimpleNamespace(perf_counter=lambda: 0.0))


@pytest.mark.parametrize("seed", range(3))
def test_spine_path_matches_brute_force(seed: int, mip_path: None,
                                        monkeypatch: pytest.MonkeyPatch) -> None:
    done = 0
    for c, s, n_s, m in _instances(6000 + seed, 15):
        r = methods.get("chains")(c, s, n_s, time_limit_s=30.0)
        assert r.stats["proof"] == "set cover per minimal sphere chain", r.stats
        assert r.proven and r.status == "optimal" and r.value == m == len(r.chosen) == r.bound
        assert c[r.chosen].any(axis=0).all()
        assert feasible_set(s, tuple(r.chosen.tolist()), n_s)
        done += 1
    assert done >= 4
    # the chain-cut MIP (the path beyond MAX_SPINES) on the same instances agrees
    monkeypatch.setattr(spines, "MAX_SPINES", -1)
    for c, s, n_s, m in _instances(6000 + seed, 15):
        r = methods.get("chains")(c, s, n_s, time_limit_s=30.0)
        assert r.proven and r.value == m and "spine_mips" not in r.stats


def test_spine_path_with_an_incumbent_and_no_time(mip_path: None) -> None:
    """Stopped at once: the incumbent (a greedy program) stays, the bound never exceeds
    the brute-force optimum; a spine closed by the incumbent's cutoff proves it."""
    done = 0
    for c, s, n_s, m in _instances(6100, 15):
        inc = methods.greedy_program(c, s, n_s)
        assert inc is not None
        found = spines.covering_spines(c, s, n_s)
        assert found is not None and found[0]
        quick = spines.solve_spines(c, s, n_s, found, time_limit_s=0.0, incumbent=inc)
        assert quick.chosen is not None and quick.bound <= m <= len(quick.chosen)
        full = spines.solve_spines(c, s, n_s, found, time_limit_s=30.0, incumbent=inc)
        assert full.proven and full.bound == m and full.chosen is not None
        assert len(full.chosen) == m and is_feasible(s[full.chosen], n_s)
        assert c[full.chosen].any(axis=0).all()
        done += 1
    assert done >= 4


def test_no_covering_spine_is_infeasible(mip_path: None) -> None:
    """Two sphere-disjoint halves, each needed for a feature: no chain joins them."""
    sph = np.array([[1, 1, 1, 0, 0, 0], [0, 0, 0, 1, 1, 1]], dtype=bool)
    cov = np.array([[1, 0], [0, 1]], dtype=bool)
    found = spines.covering_spines(cov, sph, 3)
    assert found is not None and found[0] == []
    r = methods.get("chains")(cov, sph, 3, time_limit_s=10.0)
    assert r.status == "infeasible" and r.value == -1
