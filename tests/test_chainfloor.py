"""The N_s-rule tour bound (lrplan.solve.chainfloor) against brute force over every station
sequence: never above the shortest covering, rule-abiding tour of any size, and equal to
it when its own path covers every feature."""

from __future__ import annotations

import itertools

import lrplan.solve.chainfloor as chainfloor_mod
import numpy as np
import pytest
from _brute import coverable_instances, coverable_target, order_ok, random_instance
from lrplan.model.kinematics import Motion
from lrplan.solve.bits import pack_rows
from lrplan.solve.chainfloor import chain_floor


def _graph(motion: Motion, n: int) -> tuple[np.ndarray, np.ndarray]:
    t = motion.travel(np.arange(n))
    return t[1:, 1:], t[0, 1:]


def brute_travel(cov: np.ndarray, sph: np.ndarray, n_s: int, d: np.ndarray,
                 home: np.ndarray) -> float:
    """Shortest home → stations → home covering every column, over all sequences."""
    n = cov.shape[0]
    best = np.inf
    for k in range(1, n + 1):
        for sub in itertools.combinations(range(n), k):
            if not cov[list(sub)].any(axis=0).all():
                continue
            for order in itertools.permutations(sub):
                if order_ok(sph, order, n_s):
                    legs = home[order[0]] + home[order[-1]] + \
                        sum(d[a, b] for a, b in zip(order[:-1], order[1:], strict=True))
                    best = min(best, float(legs))
    return best


def _no_check() -> None:
    return None


@pytest.mark.parametrize("max_features, candidates", [(1, 1), (3, 1), (10, 1), (10, 3)])
def test_never_above_the_shortest_covering_tour(max_features: int, candidates: int,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(chainfloor_mod, "MAX_FEATURES", max_features)
    monkeypatch.setattr(chainfloor_mod, "CANDIDATES", candidates)
    rng = np.random.default_rng(5 + max_features)
    checked = covered = 0
    for cov, sph, n_s, motion in coverable_instances(rng, 40, n_max=7):
        d, home = _graph(motion, cov.shape[0])
        exact = brute_travel(cov, sph, n_s, d, home)
        if not np.isfinite(exact):
            continue
        masks = pack_rows(sph)[:, 0].astype(np.int64)
        for upper in (np.inf, exact, 2.0 * exact):
            got = chain_floor(cov, masks, d, home, n_s, upper, _no_check)
            assert got.travel_s <= exact + 1e-9
            if got.stopped == "covered":     # its own path is a real covering tour
                assert got.travel_s == pytest.approx(exact, abs=1e-9)
                covered += 1
            if upper == exact:
                assert got.stopped in ("met", "covered", "features")
        checked += 1
    assert checked >= 15
    if max_features == 10:
        assert covered >= 10


def test_the_rule_raises_the_bound_above_the_plain_tour() -> None:
    """Near (z 100) and far (z 1000) stations share one sphere of N_s = 3: the tour must
    also visit the bridge at θ 90° that sees all five, 28 s instead of the plain 20 s."""
    cov = np.array([[1, 0], [0, 1], [0, 0]], dtype=bool)
    sph = np.array([[1, 1, 1, 0, 0], [0, 0, 1, 1, 1], [1, 1, 1, 1, 1]], dtype=bool)
    motion = Motion(np.array([100.0, 1000.0, 100.0]), np.array([0.0, 0.0, 90.0]),
                    speed_mm_s=100.0, speed_deg_s=10.0)
    d, home = _graph(motion, 3)
    masks = pack_rows(sph)[:, 0].astype(np.int64)
    got = chain_floor(cov, masks, d, home, 3, np.inf, _no_check)
    assert got.stopped == "covered"
    assert got.travel_s == pytest.approx(brute_travel(cov, sph, 3, d, home)) == pytest.approx(28.0)
    plain = chain_floor(cov, masks, d, home, 0, np.inf, _no_check)     # no rule: 20 s
    assert plain.travel_s == pytest.approx(20.0)


def test_travel_by_blocks_gives_the_same_bound(monkeypatch: pytest.MonkeyPatch) -> None:
    """Travel computed a block at a time (fine grids, no n × n matrix) gives the bound the
    matrix gives, never above brute force; with one tracked feature and with ten."""
    rng = np.random.default_rng(11)
    checked = 0
    for max_features in (1, 10):
        monkeypatch.setattr(chainfloor_mod, "MAX_FEATURES", max_features)
        for _ in range(30):
            inst = _instance(rng, 1)
            if inst is None or not np.isfinite(inst[-1]):
                continue
            cov, sph, n_s, d, home, exact = inst
            masks = pack_rows(sph)[:, 0].astype(np.int64)
            calls: list[int] = []

            def block(a: np.ndarray, b: np.ndarray, d: np.ndarray = d,
                      calls: list[int] = calls) -> np.ndarray:
                calls.append(a.size * b.size)
                return d[np.ix_(a, b)]

            dense = chain_floor(cov, masks, d, home, n_s, np.inf, _no_check)
            blocks = chain_floor(cov, masks, block, home, n_s, np.inf, _no_check)
            assert calls and max(calls) <= cov.shape[0] ** 2
            assert (blocks.travel_s, blocks.features, blocks.stopped) == \
                (dense.travel_s, dense.features, dense.stopped)
            assert blocks.travel_s <= exact + 1e-9
            checked += 1
    assert checked >= 20


def test_too_many_configurations_or_spheres_are_skipped(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(chainfloor_mod, "MAX_NODES", 2)
    cov = np.ones((3, 1), dtype=bool)
    got = chain_floor(cov, np.full(3, 7, dtype=np.int64), np.zeros((3, 3)), np.ones(3), 3,
                      np.inf, _no_check)
    assert (got.travel_s, got.stopped) == (0.0, "size")


def _instance(rng: np.random.Generator, min_features: int
              ) -> tuple[np.ndarray, np.ndarray, int, np.ndarray, np.ndarray, float] | None:
    """A random instance with at least ``min_features`` coverable features (else None):
    coverage, spheres, N_s, travel graph, home legs and its brute-force shortest tour."""
    cov, sph, n_s, motion = random_instance(rng, n_max=7)
    target = coverable_target(cov, sph, n_s)
    if target.sum() < min_features:
        return None
    cov = cov[:, target]
    d, home = _graph(motion, cov.shape[0])
    return cov, sph, n_s, d, home, brute_travel(cov, sph, n_s, d, home)


def test_a_state_cap_keeps_the_last_complete_bound(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        inst = _instance(rng, 2)
        if inst is None:
            continue
        cov, sph, n_s, d, home, exact = inst
        masks = pack_rows(sph)[:, 0].astype(np.int64)
        monkeypatch.setattr(chainfloor_mod, "MAX_CELLS", 0)
        got = chain_floor(cov, masks, d, home, n_s, np.inf, _no_check)
        assert (got.stopped, got.travel_s) == ("states", 0.0)
        monkeypatch.setattr(chainfloor_mod, "MAX_CELLS", 4_000_000)
        assert chain_floor(cov, masks, d, home, n_s, np.inf, _no_check).travel_s <= exact + 1e-9


class StopAfter:
    """A check that raises ``error`` from its (calls + 1)-th call on."""

    def __init__(self, calls: int, error: type[Exception]):
        self.left, self.error = calls, error

    def __call__(self) -> None:
        self.left -= 1
        if self.left < 0:
            raise self.error


def test_a_stop_keeps_every_bound_already_proven() -> None:
    """A check that stops the search (time limit, Ctrl-C) after a few programmes: the
    bounds handed out so far are valid, rising, and the stop propagates."""
    class Stop(Exception):
        pass

    rng = np.random.default_rng(11)
    done = 0
    while done < 5:
        inst = _instance(rng, 3)
        if inst is None:
            continue
        cov, sph, n_s, d, home, exact = inst
        seen: list[float] = []
        check = StopAfter(2, Stop)

        masks = pack_rows(sph)[:, 0].astype(np.int64)
        try:
            chain_floor(cov, masks, d, home, n_s, np.inf, check, seen.append)
        except Stop:
            pass
        assert seen and all(b <= exact + 1e-9 for b in seen) and seen == sorted(seen)
        done += 1


def test_not_started_where_one_expansion_can_pass_the_work_limit() -> None:
    """With fewer transitions allowed than n² (one state's expansion), the bound is not run
    (``work``, 0 s: a valid bound, the weakest); with n² allowed it runs as before."""
    rng = np.random.default_rng(23)
    ran = 0
    for cov, sph, n_s, motion in coverable_instances(rng, 40, n_max=7):
        d, home = _graph(motion, cov.shape[0])
        masks = pack_rows(sph)[:, 0].astype(np.int64)
        n = cov.shape[0]
        out = chain_floor(cov, masks, d, home, n_s, np.inf, _no_check, max_work=n * n - 1)
        assert (out.travel_s, out.features, out.stopped) == (0.0, 0, "work")
        full = chain_floor(cov, masks, d, home, n_s, np.inf, _no_check)
        same = chain_floor(cov, masks, d, home, n_s, np.inf, _no_check, max_work=max(n * n, 5000 * n))
        assert same.travel_s == full.travel_s and same.stopped == full.stopped
        ran += full.travel_s > 0
    assert ran >= 10
