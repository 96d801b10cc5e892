"""The rows that can be a station of a minimal program (lrplan.solve.coverrows) against
brute force over every set of m rows (with the N_s rule: every rule-abiding set), and
the N_s-rule tour bound on them against the shortest minimal program found by trying
every set and order."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from _brute import (
    feasible_set,
    feasible_sets,
    members,
    min_cycle,
    minimal_instance,
    random_instance,
)
from lrplan.model.kinematics import Motion
from lrplan.solve.bits import pack_rows
from lrplan.solve.chainfloor import chain_floor
from lrplan.solve.coverrows import chain_rows, cover_lp, cover_within, fewest_spheres, minimal_cover_rows
from lrplan.solve.flow import solve


def _in_some_cover(cov: np.ndarray, m: int) -> np.ndarray:
    """(n,) bool: row c belongs to some set of exactly m rows covering every column."""
    n = cov.shape[0]
    out = np.zeros(n, dtype=bool)
    for sub in itertools.combinations(range(n), m):
        if cov[list(sub)].any(axis=0).all():
            out[list(sub)] = True
    return out


def _cover_number(cov: np.ndarray) -> int:
    n = cov.shape[0]
    for k in range(n + 1):
        if any(cov[list(s)].any(axis=0).all() for s in itertools.combinations(range(n), k)):
            return k
    raise AssertionError("uncoverable")


@pytest.mark.parametrize("seed", range(6))
def test_rows_kept_are_exactly_those_in_some_minimal_cover(seed: int) -> None:
    """With tests enough, the rows kept are exactly those brute force puts in some cover of
    m rows (m the cover number, and one more); with no tests, every such row is still
    kept (a row is only left out on a proof)."""
    rng = np.random.default_rng(seed)
    checked = dropped = 0
    for _ in range(12):
        n, f = int(rng.integers(5, 11)), int(rng.integers(3, 9))
        cov = rng.random((n, f)) < rng.uniform(0.15, 0.45)
        cov[rng.integers(0, n, 2)] = False                  # rows that see nothing
        cov = cov[:, cov.any(axis=0)]
        if cov.shape[1] == 0:
            continue
        k = _cover_number(cov)
        known: list[np.ndarray] = []                         # no certificate: all by tests
        for m in (k, k + 1):
            if m > n:
                continue
            brute = _in_some_cover(cov, m)
            got = minimal_cover_rows(cov, m, known, max_tests=10_000)
            assert np.array_equal(got.keep, brute), (cov.astype(int), m)
            none = minimal_cover_rows(cov, m, known, max_tests=0)
            assert (none.keep | ~brute).all()
            dropped += int((~brute).sum())
            checked += 1
    assert checked >= 10 and dropped > 0


def test_a_known_cover_certifies_its_replacements_without_a_test() -> None:
    """Rows holding the private features of a station of a known m-cover are kept without
    a test; the two others (one feature, none) need one test each and go."""
    cov = np.array([[1, 1, 0, 0], [0, 0, 1, 1], [1, 1, 1, 0], [1, 0, 0, 0], [0, 0, 0, 0]], dtype=bool)
    got = minimal_cover_rows(cov, 2, [np.array([0, 1])], max_tests=10)
    assert got.keep.tolist() == [True, True, True, False, False] and got.tests == 2
    assert _in_some_cover(cov, 2).tolist() == got.keep.tolist()
    assert minimal_cover_rows(np.zeros((3, 0), dtype=bool), 2, []).keep.all()   # nothing to cover


def test_cover_within_against_brute_force() -> None:
    rng = np.random.default_rng(3)
    for _ in range(30):
        cov = rng.random((int(rng.integers(3, 10)), int(rng.integers(2, 8)))) < 0.35
        cov = cov[:, cov.any(axis=0)]
        if cov.shape[1] == 0:
            continue
        k = _cover_number(cov)
        assert cover_lp(cov) <= k + 1e-9                  # a relaxation: never above a cover
        for size in (k - 1, k):
            for lp_first in (False, True):                 # the LP's proof of none, or the MIP
                found, rows = cover_within(cov, size, lp_first)
                assert found is (size >= k)
                if found:
                    assert rows is not None and rows.size <= size and cov[rows].any(axis=0).all()


def _lp_tight_instances(rng: np.random.Generator, count: int, rows: tuple[int, int],
                        cols: tuple[int, int]) -> list[tuple[np.ndarray, int]]:
    """Random coverages (n, f) with every column seen and m the ceiling of their set
    cover's LP (the whole LP leaves under a row of room: the row tests' hard case)."""
    out = []
    for _ in range(count):
        n, f = int(rng.integers(*rows)), int(rng.integers(*cols))
        cov = rng.random((n, f)) < rng.uniform(0.1, 0.3)
        cov = cov[:, cov.any(axis=0)]
        if cov.shape[1]:
            out.append((cov, int(np.ceil(cover_lp(cov) - 1e-6))))
    return out


def test_cover_duals_bound_every_subsets_cover_from_below() -> None:
    """cover_duals' y is dual-feasible (y ≥ 0, every row's load ≤ 1), sums to the LP's
    value, and Σ y over any subset of the columns is never above that subset's cover
    number (brute force)."""
    from lrplan.solve.coverrows import cover_duals

    rng = np.random.default_rng(8)
    checked = 0
    for _ in range(25):
        cov = rng.random((int(rng.integers(4, 10)), int(rng.integers(3, 8)))) < 0.35
        cov = cov[:, cov.any(axis=0)]
        if cov.shape[1] == 0:
            continue
        value, y = cover_duals(cov)
        assert y is not None and value == cover_lp(cov)
        assert (y >= 0).all() and (cov.astype(float) @ y).max() <= 1.0
        assert y.sum() == pytest.approx(value, abs=1e-6)
        for _ in range(4):
            keep = rng.random(cov.shape[1]) < 0.6
            if keep.any():
                assert y[keep].sum() <= _cover_number(cov[:, keep]) + 1e-9
                checked += 1
    assert checked > 40


@pytest.mark.parametrize("seed", range(3))
def test_the_duals_decide_tests_without_changing_the_rows_kept(seed: int,
                                                               monkeypatch: pytest.MonkeyPatch) -> None:
    """minimal_cover_rows with the whole LP's duals deciding some tests keeps exactly the
    rows it keeps without them (every test an LP or MIP), with as many tests, on random
    instances where the LP leaves under a row of room (the duals' case) and a small test
    limit (the order matters)."""
    from lrplan.solve import coverrows

    real = coverrows.cover_duals
    decided = 0
    for cov, m in _lp_tight_instances(np.random.default_rng(seed), 30, (12, 40), (8, 20)):
        for limit in (3, 50):
            with_duals = minimal_cover_rows(cov, m, [], max_tests=limit)
            with monkeypatch.context() as patch:
                patch.setattr(coverrows, "cover_duals", lambda c: (real(c)[0], None))   # no duals
                without = minimal_cover_rows(cov, m, [], max_tests=limit)
            assert np.array_equal(with_duals.keep, without.keep) and with_duals.tests == without.tests
            assert without.by_duals == 0
            decided += with_duals.by_duals
    assert decided > 0

def test_tests_that_cannot_bring_the_rows_under_the_useful_count_stop() -> None:
    """useful_rows: with a count every instance is under, the same rows and tests as
    without; with one none can reach (0 rows), the tests stop once a quarter of them are
    done, on some instances, and the rows kept are those the first tests keep: all the full
    tests keep and more (the same order: a prefix of the tests), so still valid."""
    checked = stopped = 0
    for cov, m in _lp_tight_instances(np.random.default_rng(4), 30, (20, 40), (10, 20)):
        plain = minimal_cover_rows(cov, m, [], max_tests=12)
        same = minimal_cover_rows(cov, m, [], max_tests=12, useful_rows=cov.shape[0])
        assert np.array_equal(same.keep, plain.keep) and same.tests == plain.tests
        early = minimal_cover_rows(cov, m, [], max_tests=12, useful_rows=0)
        assert (early.keep | ~plain.keep).all() and early.tests <= plain.tests
        assert early.tests >= min(3, plain.tests)
        stopped += early.tests < plain.tests
        checked += 1
    assert checked >= 25 and stopped > 0

def test_tour_bound_on_kept_rows_never_above_a_minimal_program() -> None:
    """The N_s-rule tour bound on the rows kept never exceeds the shortest tour of any
    minimal program (every covering, rule-abiding set of m stations, every order)."""
    rng = np.random.default_rng(11)
    checked = raised = 0
    for _ in range(60):
        cov, sph, n_s, motion = random_instance(rng, n_max=8)
        found = minimal_instance(cov, sph, n_s)
        if found is None:
            continue
        cov, m = found
        plain = Motion(motion.z_mm, motion.theta_deg, speed_mm_s=motion.speed_mm_s,
                       speed_deg_s=motion.speed_deg_s)          # travel only
        exact = min_cycle(cov, sph, n_s, np.ones(cov.shape[1], dtype=bool), m, plain)
        rows = np.flatnonzero(minimal_cover_rows(cov, m, [], max_tests=10_000).keep)
        t = plain.travel(rows)
        masks = pack_rows(sph[rows])[:, 0].astype(np.int64)
        got = chain_floor(cov[rows], masks, t[1:, 1:], t[0, 1:], n_s, np.inf, lambda: None)
        assert got.travel_s <= exact + 1e-9
        t_all = plain.travel(np.arange(cov.shape[0]))
        full = chain_floor(cov, pack_rows(sph)[:, 0].astype(np.int64), t_all[1:, 1:], t_all[0, 1:],
                           n_s, np.inf, lambda: None)
        raised += int(got.travel_s > full.travel_s + 1e-9)
        checked += 1
    assert checked >= 20 and raised >= 1


def test_a_shortcut_no_minimal_program_can_take_is_left_out() -> None:
    """One far row sees both features (m = 1); two near rows see one each, and 20 rows
    see nothing (> 16 candidates: no enumeration). The tour bound through the near rows
    would be 2.2 s; on the rows a one-station program can have it is the 20 s round trip,
    which proves the program."""
    n = 23
    cov = np.zeros((n, 2), dtype=bool)
    cov[0] = True
    cov[1, 0] = cov[2, 1] = True
    sph = np.ones((n, 5), dtype=bool)
    z = np.concatenate([[1000.0, 100.0, 100.0], np.full(n - 3, 3000.0)])
    theta = np.concatenate([[0.0, 0.0, 1.0], np.linspace(-170.0, 170.0, n - 3)])
    motion = Motion(z, theta, speed_mm_s=100.0, speed_deg_s=10.0, time_per_point_s=0.5)
    sol = solve(cov, sph, 3, motion, time_limit_s=60.0)
    assert sol.n_stations == 1 and sol.stations_proven
    assert sol.travel_time_s == pytest.approx(20.0)
    cyc = sol.stats["cycle"]
    assert cyc["candidate_configurations"] > 16
    assert cyc["travel_floor_s"] == pytest.approx(2.1) and cyc["chain_floor_rows"] == 1
    assert sol.cycle_time_proven and sol.cycle_lower_bound_s == pytest.approx(sol.cycle_time_s)


def _fewest_brute(cov: np.ndarray, ns: np.ndarray, m: int) -> np.ndarray:
    """(n,): the fewest spheres of a covering set of m rows holding each row (∞: none)."""
    n = cov.shape[0]
    out = np.full(n, np.inf)
    for sub in itertools.combinations(range(n), m):
        if cov[list(sub)].any(axis=0).all():
            out[list(sub)] = np.minimum(out[list(sub)], ns[list(sub)].sum())
    return out


@pytest.mark.parametrize("seed", range(4))
def test_fewest_spheres_never_above_brute_force(seed: int) -> None:
    """Per row, the bound on the spheres of covering m-sets that hold it never exceeds
    the fewest brute force finds (∞ exactly for the rows no such set holds)."""
    rng = np.random.default_rng(40 + seed)
    checked = exact = 0
    for _ in range(12):
        n, f = int(rng.integers(5, 10)), int(rng.integers(3, 8))
        cov = rng.random((n, f)) < rng.uniform(0.2, 0.5)
        cov = cov[:, cov.any(axis=0)]
        if cov.shape[1] == 0:
            continue
        ns = rng.integers(3, 6, n)
        k = _cover_number(cov)
        for m in (k, k + 1):
            if m > n:
                continue
            keep = minimal_cover_rows(cov, m, [], max_tests=10_000).keep
            got, _ = fewest_spheres(cov, ns, keep, m)
            brute = _fewest_brute(cov, ns, m)
            assert np.array_equal(np.isinf(got), np.isinf(brute))
            assert (got <= brute + 1e-9).all()
            exact += int(np.allclose(got[keep], brute[keep]))
            checked += 1
    assert checked >= 10 and exact >= 3


def _floor(cov: np.ndarray, sph: np.ndarray, n_s: int, mo: Motion, sel: np.ndarray) -> float:
    """The N_s-rule tour bound on the rows ``sel`` (∞ on none)."""
    rows = np.flatnonzero(sel)
    if rows.size == 0:
        return np.inf
    t = mo.travel(rows)
    return chain_floor(cov[rows], pack_rows(sph[rows])[:, 0].astype(np.int64), t[1:, 1:], t[0, 1:],
                       n_s, np.inf, lambda: None).travel_s


def test_level_bound_never_above_the_shortest_minimal_cycle() -> None:
    """The bound split by calibration (exactly the fewest spheres, or one more), computed
    as the cycle phase does, never exceeds brute force's shortest travel + calibration of a
    minimal program, and rises above the plain sum of the two bounds on some instances."""
    rng = np.random.default_rng(17)
    checked = raised = 0
    for _ in range(80):
        cov, sph, n_s, motion = random_instance(rng, n_max=8)
        found = minimal_instance(cov, sph, n_s)
        if found is None:
            continue
        cov, m = found
        per = 2.0
        mo = Motion(motion.z_mm, motion.theta_deg, speed_mm_s=motion.speed_mm_s,
                    speed_deg_s=motion.speed_deg_s, time_per_sphere_s=per)
        exact = min_cycle(cov, sph, n_s, np.ones(cov.shape[1], dtype=bool), m, mo)
        # the fewest spheres of a minimal program (what the calibration model proves)
        k = min(int(sph[list(s)].sum()) for s in itertools.combinations(range(cov.shape[0]), m)
                if cov[list(s)].any(axis=0).all() and feasible_set(sph, s, n_s))
        keep = minimal_cover_rows(cov, m, [], max_tests=10_000).keep

        travel = _floor(cov, sph, n_s, mo, keep)
        fewest, _ = fewest_spheres(cov, sph.sum(axis=1), keep, m)
        level = max(_floor(cov, sph, n_s, mo, fewest <= k), travel)
        bound = min(k * per + level, (k + 1) * per + travel)
        assert bound <= exact + 1e-9
        raised += int(bound > k * per + travel + 1e-9)
        checked += 1
    assert checked >= 20 and raised >= 1


def _in_some_program(cov: np.ndarray, sph: np.ndarray, n_s: int, m: int) -> np.ndarray:
    """(n,) bool: row c belongs to some rule-abiding set of ≤ m rows covering every column."""
    n = cov.shape[0]
    out = np.zeros(n, dtype=bool)
    for mask in feasible_sets(sph, n_s):
        idx = members(mask, n)
        if 0 < len(idx) <= m and cov[idx].any(axis=0).all():
            out[idx] = True
    return out


def _sphere_instance(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, int]:
    """≤ 6 spheres (every chain cut up front), rows that see nothing to cover among them."""
    n, s, f = int(rng.integers(5, 10)), int(rng.integers(4, 7)), int(rng.integers(3, 9))
    sph = rng.random((n, s)) < rng.uniform(0.4, 0.8)
    cov = rng.random((n, f)) < rng.uniform(0.15, 0.45)
    cov[rng.integers(0, n, 2)] = False
    return cov, sph, int(rng.integers(2, 4))


def _minimal_sphere_instances(rng: np.random.Generator, count: int
                              ) -> list[tuple[np.ndarray, np.ndarray, int, int]]:
    """Of ``count`` :func:`_sphere_instance` draws, those with a feasible program:
    (coverable columns, spheres, N_s, the fewest stations)."""
    out = []
    for _ in range(count):
        cov, sph, n_s = _sphere_instance(rng)
        found = minimal_instance(cov, sph, n_s)
        if found is not None:
            out.append((found[0], sph, n_s, found[1]))
    return out


@pytest.mark.parametrize("seed", range(6))
def test_chain_rows_are_exactly_those_in_some_rule_abiding_program(seed: int) -> None:
    """With tests enough, the rows the sphere-rule test keeps are exactly those brute force
    puts in some N_s-feasible covering set of ≤ m rows (m the fewest, and one more),
    certificates or none; with no tests every such row stays; and the test leaves out rows
    the plain set-cover test keeps."""
    checked = beyond = 0
    for cov, sph, n_s, k in _minimal_sphere_instances(np.random.default_rng(60 + seed), 25):
        for m in (k, k + 1):
            brute = _in_some_program(cov, sph, n_s, m)
            plain = minimal_cover_rows(cov, m, [], max_tests=10_000).keep
            assert (plain | ~brute).all()
            got = chain_rows(cov, sph, n_s, m, plain, [], max_tests=10_000)
            assert np.array_equal(got.keep, brute), (cov.astype(int), sph.astype(int), n_s, m)
            known = [np.array(members(x, cov.shape[0])) for x in sorted(feasible_sets(sph, n_s))
                     if 0 < bin(x).count("1") <= m and cov[members(x, cov.shape[0])].any(axis=0).all()]
            with_known = chain_rows(cov, sph, n_s, m, plain, known[:1], max_tests=10_000)
            assert np.array_equal(with_known.keep, brute)
            assert (chain_rows(cov, sph, n_s, m, plain, [], max_tests=0).keep == plain).all()
            beyond += int((plain & ~brute).any())
            checked += 1
    assert checked >= 20 and beyond >= 3


def test_chain_row_tests_that_cannot_bring_the_rows_under_the_useful_count_stop() -> None:
    """chain_rows with useful_rows: a count every instance is under changes nothing; with
    0 rows the tests stop once a quarter are done on some instances, keeping every row
    the full tests keep (a prefix of the same tests) and at least the plain test's rows
    kept by brute force (still valid)."""
    checked = stopped = 0
    for cov, sph, n_s, m in _minimal_sphere_instances(np.random.default_rng(90), 40):
        plain = minimal_cover_rows(cov, m, [], max_tests=10_000).keep
        full = chain_rows(cov, sph, n_s, m, plain, [], max_tests=8)
        same = chain_rows(cov, sph, n_s, m, plain, [], max_tests=8, useful_rows=cov.shape[0])
        assert np.array_equal(same.keep, full.keep) and same.tests == full.tests
        early = chain_rows(cov, sph, n_s, m, plain, [], max_tests=8, useful_rows=0)
        assert (early.keep | ~full.keep).all() and early.tests <= full.tests
        assert (early.keep | ~_in_some_program(cov, sph, n_s, m)).all()
        stopped += early.tests < full.tests
        checked += 1
    assert checked >= 20 and stopped > 0

def test_a_known_program_certifies_without_a_test() -> None:
    """Three features, spheres 0–3 (N_s 3): rows 0 → 1 → 2 are a program (row 1 shares
    spheres 1–3 with row 0, row 2 shares 0, 2, 3); row 3 holds row 2's private feature
    and its spheres (in, no test); row 4 sees feature 0 but only spheres 0, 1, 4 — no
    program of ≤ 3 rows can reach it (out, one test), though the plain cover test keeps it."""
    cov = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, 1], [1, 0, 0]], dtype=bool)
    sph = np.array([[1, 1, 1, 1, 0], [0, 1, 1, 1, 0], [1, 0, 1, 1, 0], [1, 0, 1, 1, 1],
                    [1, 1, 0, 0, 1]], dtype=bool)
    plain = minimal_cover_rows(cov, 3, [np.array([0, 1, 2])]).keep
    assert plain.all()
    got = chain_rows(cov, sph, 3, 3, plain, [np.array([0, 1, 2])])
    assert got.keep.tolist() == [True, True, True, True, False] and got.tests == 1
    assert _in_some_program(cov, sph, 3, 3).tolist() == got.keep.tolist()


def test_tour_bound_on_chain_rows_never_above_a_minimal_program() -> None:
    """The N_s-rule tour bound on the rows the sphere-rule test keeps never exceeds the
    shortest tour of any minimal program (all sets, all orders)."""
    rng = np.random.default_rng(23)
    checked = 0
    for _ in range(80):
        cov, sph, n_s = _sphere_instance(rng)
        n = cov.shape[0]
        found = minimal_instance(cov, sph, n_s)
        if found is None:
            continue
        cov, m = found
        mo = Motion(rng.uniform(0, 1000, n), rng.uniform(-180, 180, n), home_z_mm=0.0,
                    home_theta_deg=0.0, speed_mm_s=100.0, speed_deg_s=10.0)
        exact = min_cycle(cov, sph, n_s, np.ones(cov.shape[1], dtype=bool), m, mo)
        plain = minimal_cover_rows(cov, m, [], max_tests=10_000).keep
        keep = chain_rows(cov, sph, n_s, m, plain, [], max_tests=10_000).keep
        got = _floor(cov, sph, n_s, mo, keep)
        assert got <= exact + 1e-9
        checked += 1
    assert checked >= 20


def test_greedy_words_is_greedy_cover_on_packed_rows() -> None:
    """The row filter's quick certificate over bit-packed rows: the very cover greedy_cover
    gives on the same rows and features (its picks, ties and redundant-row removal), on 300
    random instances, rows wider than one word included."""
    from lrplan.solve.bits import pack_rows
    from lrplan.solve.bounds import greedy_cover
    from lrplan.solve.coverrows import greedy_words

    rng = np.random.default_rng(7)
    for _ in range(300):
        n, f = int(rng.integers(1, 60)), int(rng.integers(1, 200))
        cov = rng.random((n, f)) < rng.uniform(0.02, 0.4)
        rest = rng.random(f) < 0.7
        every = pack_rows(np.ones((1, f), dtype=bool))[0]
        got = greedy_words(pack_rows(cov), every & pack_rows(rest[None])[0])
        assert np.array_equal(got, greedy_cover(cov[:, rest]))
