"""Every exact method against brute force over all subsets and orders."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
from _brute import coverable_target, feasible_set, min_stations, random_instance
from lrplan.errors import SolverError
from lrplan.solve import methods
from lrplan.solve.bounds import set_cover
from lrplan.solve.feasibility import is_feasible, reachable_configurations
from lrplan.solve.methods.active_after import build_active_after, start_active_after
from lrplan.solve.methods.active_once import build_active_once, start_active_once

ALL = ["chains", "active_after", "active_once"]


def _reachable_part(cov: np.ndarray, sph: np.ndarray, n_s: int
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    target = coverable_target(cov, sph, n_s)
    reach = reachable_configurations(sph, n_s)
    return cov[reach][:, target], sph[reach], target


def _one_chain_instances(rng: np.random.Generator, tries: int
                         ) -> Iterator[tuple[np.ndarray, np.ndarray, int, int]]:
    """Of ``tries`` random instances, those one sphere chain can cover (the others, several
    separate chains, are covered by test_solve): (coverage, spheres) of their reachable
    part, n_s and the brute-force minimum station count."""
    for _ in range(tries):
        cov, sph, n_s, _ = random_instance(rng, n_max=12)
        c, s, target = _reachable_part(cov, sph, n_s)
        m = min_stations(cov, sph, n_s, target)
        if m is not None and c.shape[1] > 0:
            yield c, s, n_s, m


def test_registry() -> None:
    assert set(ALL) <= set(methods.names())
    assert methods.DEFAULT == "chains"
    with pytest.raises(SolverError, match="choose one of"):
        methods.get("simplex_magic")


@pytest.fixture
def frozen_deadlines(monkeypatch: pytest.MonkeyPatch) -> None:
    """The methods' Deadline reads a frozen clock: the status follows from the search, not
    from the machine's speed (HiGHS keeps its own limit, far above these instances' need)."""
    from types import SimpleNamespace

    monkeypatch.setattr(methods, "time", SimpleNamespace(perf_counter=lambda: 0.0))


@pytest.mark.parametrize("seed", range(4))
def test_methods_match_brute_force(seed: int, frozen_deadlines: None) -> None:
    rng = np.random.default_rng(2000 + seed)
    done = 0
    for c, s, n_s, m in _one_chain_instances(rng, 12):
        for name in ALL:
            r = methods.get(name)(c, s, n_s, time_limit_s=30.0)
            assert r.proven and r.status == "optimal", (name, r)
            assert r.value == m == len(r.chosen) == r.bound, (name, m, r)
            assert c[r.chosen].any(axis=0).all()
            assert feasible_set(s, tuple(r.chosen.tolist()), n_s)
        done += 1
    assert done >= 4


def _bridge_instance() -> tuple[np.ndarray, np.ndarray]:
    """Set cover {a, c} is not N_s-feasible: a bridge (covering nothing) is needed."""
    sph = np.array([[1, 1, 1, 1, 0, 0, 0],    # a: covers f0
                    [0, 0, 0, 1, 1, 1, 1],    # c: covers f1; shares 1 sphere with a
                    [0, 1, 1, 1, 1, 1, 0],    # b: the bridge a → c, covers nothing
                    [1, 1, 1, 1, 1, 1, 1]],   # d: covers f0, sees all spheres
                   dtype=bool)
    cov = np.array([[1, 0], [0, 1], [0, 0], [1, 0]], dtype=bool)
    return cov, sph


def test_chain_cuts_needed() -> None:
    cov, sph = _bridge_instance()
    cover = set_cover(cov, time_limit_s=5.0)
    assert cover.value == 2 and not is_feasible(sph[cover.chosen], 3)
    for name in ALL:
        r = methods.get(name)(cov, sph, 3, time_limit_s=10.0, cover=cover)
        assert r.proven and r.value == 2 and set(r.chosen.tolist()) == {1, 3}, (name, r)
    # without d the bridge is needed: 3 stations
    r = methods.get("chains")(cov[:3], sph[:3], 3, time_limit_s=10.0)
    assert r.value == 3 and r.proven and r.stats["cuts"] >= 1


def test_paper_slot_count_is_not_sufficient() -> None:
    # |S| = N_s: the paper's |S|+1−N_s = 1 slot holds one station, two are needed
    sph = np.ones((3, 3), dtype=bool)
    cov = np.array([[1, 0], [0, 1], [0, 0]], dtype=bool)
    for name in ("active_after", "active_once"):
        r = methods.get(name)(cov, sph, 3, time_limit_s=10.0)
        assert r.value == 2 and r.proven
        assert r.stats["slots_tried"][0] == 1 and r.stats["slots"] == 2


def test_incumbent_meeting_the_bound_is_proven_at_once() -> None:
    cov, sph = _bridge_instance()
    r = methods.get("chains")(cov, sph, 3, time_limit_s=10.0, incumbent=np.array([1, 3]))
    assert r.proven and r.stats["proof"] == "incumbent meets the set-cover bound"


def test_greedy_program_is_feasible_and_covers() -> None:
    rng = np.random.default_rng(9)
    for _ in range(30):
        cov, sph, n_s, _ = random_instance(rng, n_max=12)
        c, s, target = _reachable_part(cov, sph, n_s)
        prog = methods.greedy_program(c, s, n_s)
        if min_stations(cov, sph, n_s, target) is None:
            continue
        assert prog is not None
        assert c[prog].any(axis=0).all() and is_feasible(s[prog], n_s)


@pytest.mark.parametrize("build,start", [(build_active_after, start_active_after),
                                         (build_active_once, start_active_once)])
def test_start_vectors_are_feasible_points(build, start) -> None:  # type: ignore[no-untyped-def]
    # a known program mapped to the slot model must satisfy every row of the model
    cov, sph = _bridge_instance()
    n = cov.shape[0]
    mip = build(cov[:3], sph[:3], 3, 4)
    x = start(np.array([0, 1, 2]), sph[:3], 3, 3, 4)
    assert x is not None
    lp = mip.h.getLp()
    a = np.zeros((lp.num_row_, lp.num_col_))
    mat = lp.a_matrix_
    rowwise = str(mat.format_).endswith("kRowwise")
    for k in range(lp.num_row_ if rowwise else lp.num_col_):
        for p in range(mat.start_[k], mat.start_[k + 1]):
            if rowwise:
                a[k, mat.index_[p]] = mat.value_[p]
            else:
                a[mat.index_[p], k] = mat.value_[p]
    ax = a @ x
    assert (ax >= np.array(lp.row_lower_) - 1e-9).all() and (ax <= np.array(lp.row_upper_) + 1e-9).all()
    assert n == 4


@pytest.mark.parametrize("name", ALL)
def test_time_limit_keeps_incumbent(name: str) -> None:
    rng = np.random.default_rng(5)
    cov = rng.random((150, 120)) < 0.05
    cov[rng.integers(0, 150, 120), np.arange(120)] = True
    sph = rng.random((150, 6)) < 0.7
    reach = reachable_configurations(sph, 3)
    c = cov[reach][:, cov[reach].any(axis=0)]
    s = sph[reach]
    inc = methods.greedy_program(c, s, 3)
    assert inc is not None
    r = methods.get(name)(c, s, 3, time_limit_s=0.05, incumbent=inc)
    assert r.value > 0 and c[r.chosen].any(axis=0).all() and is_feasible(s[r.chosen], 3)
    assert r.bound <= r.value
    assert r.proven or r.status in ("time_limit", "interrupted")


def _bench_module():  # type: ignore[no-untyped-def]
    import importlib.util
    import sys
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "solver.py"
    if str(path.parent) not in sys.path:
        sys.path.append(str(path.parent))  # its `from baseline import …`; appended: see test_fuzz_harness
    spec = importlib.util.spec_from_file_location("bench_solver", path)
    assert spec and spec.loader
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("seed", [388_000, 388_002])
def test_same_optimum_with_a_start_solution(seed: int, frozen_deadlines: None) -> None:
    """Regression: HiGHS 1.16 returned the MIP start instead of the optimum it reported.

    The methods' deadline is frozen and HiGHS's own limit is far above these solves' need (about
    3 s each on a quiet core), so a loaded machine cannot turn "proven" into "time limit"."""
    bench = _bench_module()
    cov, sph = bench.hard_instance(seed, 776)
    c, s, _ = bench.prepare(cov, sph, 3, False)
    cover = set_cover(c, time_limit_s=600.0)
    inc = methods.initial_program(c, s, 3, cover)
    assert inc is not None and len(inc) > cover.value     # the start is not optimal
    r = methods.get("chains")(c, s, 3, time_limit_s=600.0, cover=cover, incumbent=inc)
    a = methods.get("active_after")(c, s, 3, time_limit_s=600.0, cover=cover, incumbent=inc)
    ref = methods.get("active_after")(c, s, 3, time_limit_s=600.0, cover=cover)  # no start
    assert r.proven and a.proven and ref.proven
    assert r.value == a.value == ref.value == len(r.chosen)
    assert c[r.chosen].any(axis=0).all() and is_feasible(s[r.chosen], 3)


@pytest.mark.parametrize("seed", range(2))
def test_lazy_chain_cuts_match_brute_force(seed: int, monkeypatch: pytest.MonkeyPatch,
                                           frozen_deadlines: None) -> None:
    """The lazy cut loop (used with many spheres) alone, without the up-front cuts."""
    import lrplan.solve.methods.chains as chains_mod
    import lrplan.solve.methods.spines as spines_mod

    monkeypatch.setattr(chains_mod, "MAX_UPFRONT_CUTS", 0)
    monkeypatch.setattr(chains_mod, "MAX_ENUM_FREE", -1)   # the MIP path, not enumeration
    monkeypatch.setattr(spines_mod, "MAX_SPINES", -1)      # the chain cuts, not the spines
    rng = np.random.default_rng(4000 + seed)
    rounds = 0
    for c, s, n_s, m in _one_chain_instances(rng, 15):
        r = methods.get("chains")(c, s, n_s, time_limit_s=30.0)
        assert r.proven and r.value == m and not r.stats.get("upfront_cuts", False)
        rounds += r.stats["rounds"]
    assert rounds >= 1
    # no initial cuts at all: the loop must find the cut itself (set cover → cut → resolve)
    cov, sph = _bridge_instance()
    status, sol, bound, st = chains_mod.solve_chains(cov[:3], sph[:3], 3, time_limit_s=10.0)
    assert status == "optimal" and sol is not None and sorted(sol.tolist()) == [0, 1, 2]
    assert st["rounds"] == 2 and st["cuts"] >= 1 and bound == pytest.approx(3.0)


def test_type_set_feasibility_matches_algorithm_2() -> None:
    """The enumeration's table over sets of sphere sets against Algorithm 2, every subset."""
    import lrplan.solve.methods.chains as chains_mod

    rng = np.random.default_rng(77)
    for _ in range(6):
        n_sph = int(rng.integers(4, 8))
        types = np.unique(rng.random((9, n_sph)) < 0.6, axis=0)
        n_s = int(rng.integers(2, 4))
        bits = (types.astype(np.int64) << np.arange(n_sph)).sum(axis=1)
        table = chains_mod.type_set_feasibility(bits, n_s)
        u = len(types)
        for q in range(1 << u):
            members = [k for k in range(u) if q >> k & 1]
            assert table[q] == is_feasible(types[members], n_s), (q, types, n_s)


@pytest.mark.parametrize("seed", [901, 903, 904])
def test_enumeration_agrees_with_the_mip_path_and_active_after(
        seed: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """Pruned instances where the N_s rule binds: enumeration = chain-cut MIP = ActiveAfter."""
    import lrplan.solve.methods.chains as chains_mod
    from lrplan.solve.reduce import reduce

    bench = _bench_module()
    cov, sph = bench.hard_instance(seed, 160)
    c, s, _ = bench.prepare(cov, sph, 3, False)
    p = reduce(c, s)
    c, s = p.coverage, p.spheres
    enum = methods.get("chains")(c, s, 3, time_limit_s=30.0)
    assert enum.stats["proof"] == "enumeration of every covering subset"
    assert enum.stats["free"] >= 1
    ref = methods.get("active_after")(c, s, 3, time_limit_s=60.0)
    monkeypatch.setattr(chains_mod, "MAX_ENUM_FREE", -1)
    mip = methods.get("chains")(c, s, 3, time_limit_s=30.0)
    assert enum.proven and mip.proven and ref.proven
    assert enum.value == mip.value == ref.value == len(enum.chosen) == enum.bound
    assert c[enum.chosen].any(axis=0).all() and is_feasible(s[enum.chosen], 3)


def test_chains_prunes_unpruned_input_before_enumerating() -> None:
    bench = _bench_module()
    cov, sph, n_s = bench.make_instance("shielded", 233_000, 621)   # the study's first cell
    c, s, _ = bench.prepare(cov, sph, n_s, False)
    assert c.shape[0] > 100
    r = methods.get("chains")(c, s, 3, time_limit_s=30.0)
    assert r.proven and r.stats["proof"] == "enumeration of every covering subset"
    assert r.stats["pruned_to"] < c.shape[0]
    assert c[r.chosen].any(axis=0).all() and is_feasible(s[r.chosen], 3)
    ref = methods.get("active_after")(*bench.prepare(cov, sph, 3, True)[:2], 3,
                                      time_limit_s=60.0)
    assert ref.proven and ref.value == r.value


def test_chains_from_the_matrices_alone_has_a_program_at_once(monkeypatch: pytest.MonkeyPatch) -> None:
    """Given no cover and no incumbent, where enumeration is out of reach: the greedy
    program comes first, so even a time limit that stops the MIP at once leaves a valid
    program with its bound (it found none before: it spent the limit on a set cover)."""
    import lrplan.solve.methods.chains as chains_mod

    monkeypatch.setattr(chains_mod, "MAX_ENUM_FREE", -1)   # the MIP path, not enumeration
    rng = np.random.default_rng(4100)
    done = 0
    for c, s, n_s, m in _one_chain_instances(rng, 15):
        r = methods.get("chains")(c, s, n_s, time_limit_s=1e-9)
        assert r.value >= m and r.stats["greedy_stations"] >= r.value and r.bound <= m
        assert c[r.chosen].any(axis=0).all() and is_feasible(s[r.chosen], n_s)
        done += 1
    assert done >= 5
