"""A travel lower bound that obeys the N_s rule: the shortest chain-valid tour through k
features (docs/model.md, "shortest cycle time").

Any program's tour home → X → home, reduced to its stations that *change something*
(cover a tracked feature not covered before, or add spheres to the union seen so far),
is a path whose every station shares ≥ N_s spheres with the union before it (stations
dropped add no sphere, so the union at each kept station is the tour's own), and it is
no longer than the tour (travel is a metric: max of per-axis times). So the shortest
such path that covers k tracked features bounds the travel of every covering program.

The path is found exactly by a dynamic programme over states (tracked features covered,
sphere union) × the last station, in increasing order of (features, union) as bit masks
(every move increases one of them). Features are added one at a time: the tracked
feature that the current shortest path misses by the longest detour, until the path
covers every feature, the bound reaches the best cycle known (then that cycle is
proven), or ``MAX_FEATURES`` / ``MAX_CELLS`` / the work limit are reached (the bound of
the last complete programme is kept). Size limits, not time: the same input gives the
same bound. Up to ``MAX_NODES`` configurations the travel is an n × n matrix; up to
``MAX_BLOCK_NODES`` (fine grids) it is computed a block at a time (the DP's rows ×
successors, a feature's travel still needed).
"""

from __future__ import annotations

import heapq
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ..arrays import BoolArray, FloatArray, IntArray
from .bits import bit_count

MAX_NODES = 2000       # candidate configurations with an n × n travel matrix
MAX_BLOCK_NODES = 20_000   # with travel computed a block at a time (see chain_floor)
# tracked features: the (state, configuration) cap (MAX_CELLS) and the work limit bind first
# on the 624-configuration family (11–14 features); 10, the cap until 2026-12-22, stopped
# every coarse cell of seeds 0–3 first, with bounds up to 12 s lower (docs/performance.md)
MAX_FEATURES = 16
MAX_CELLS = 4_000_000  # (features, union) states × configurations of one programme (~64 MB)
MAX_SPHERES = 48       # the union and the feature subset share one int64 key
WORK_PER_NODE = 5_000  # DP transitions per candidate configuration (see work_limit)
CANDIDATES = 1         # features tried for each addition (the longest detours)


def work_limit(n: int) -> int:
    """DP transitions (state rows × successor configurations, summed over the programmes)
    the bound may do on n candidate configurations: WORK_PER_NODE · n, so its effort grows
    linearly with the candidates (each transition is a few float operations: ~5·10^6 on
    1,000 candidates, ~0.1 s) and the same input gets the same bound on any machine."""
    return WORK_PER_NODE * max(1, n)


@dataclass
class ChainFloor:
    """The bound (s), the features it tracked and why it stopped."""

    travel_s: float
    features: int
    states: int
    stopped: str       # "covered", "met", "features", "states", "work", "size", "none"
    path: IntArray | None = None   # the last programme's shortest path (rows), when it has one


Blocks = Callable[[IntArray, IntArray], FloatArray]   # (a, b) → (|a|, |b|) travel (s)
_TO_GO_CELLS = 1 << 23      # distances computed at once for a feature's travel still needed


@dataclass
class _Graph:
    block: Blocks        # travel (s) between candidate configurations, a block at a time
    home: FloatArray     # (n,) travel (s) from (and to) home
    spheres: IntArray    # (n,) sphere sets as bit masks
    n_s: int
    work: list[int] = field(default_factory=lambda: [0])   # DP transitions done (all programmes)

    @property
    def n(self) -> int:
        return int(self.home.size)

    def legs(self, path: IntArray) -> FloatArray:
        """Travel (s) of each leg between consecutive configurations of ``path``."""
        if path.size < 2:
            return np.zeros(0)
        return np.asarray(np.diag(self.block(path[:-1], path[1:])), dtype=np.float64)

    @property
    def union_bits(self) -> int:
        """Bits of a state key the sphere union takes (the feature subset sits above)."""
        return max(1, int(np.max(self.spheres)).bit_length())


def chain_floor(cov: BoolArray, sphere_masks: IntArray, d: FloatArray | Blocks, home: FloatArray,
                n_s: int, upper_s: float, check: Callable[[], None],
                on_bound: Callable[[float], None] | None = None,
                max_work: int | None = None) -> ChainFloor:
    """A lower bound (s) on the travel of every covering program under the N_s rule.

    cov (n, F): what each candidate configuration sees (every column seen by some row);
    sphere_masks (n,): its spheres as bits; d (n, n) / home (n,): travel times (s), a
    metric — or ``d(a, b)``, a function giving the (|a|, |b|) block (beyond
    ``MAX_NODES`` configurations, up to ``MAX_BLOCK_NODES``: no n × n matrix is held).
    ``upper_s``: a travel that, once reached, proves the best program known (the search
    prunes above it; the bound returned never exceeds it). ``check`` may
    raise (time limit, Ctrl-C) between programmes; ``on_bound`` gets every bound (s) as
    it is proven, so a caller stopped that way keeps the last one.

    ``max_work``: DP transitions (state rows × successor configurations) over all
    programmes (default :func:`work_limit`): the effort, counted, never timed.
    """
    n, n_feat = cov.shape
    if n == 0 or n_feat == 0:
        return ChainFloor(0.0, 0, 0, "none")
    dense = not callable(d)
    if n > (MAX_NODES if dense else MAX_BLOCK_NODES) or int(np.max(sphere_masks)) >= 1 << MAX_SPHERES:
        return ChainFloor(0.0, 0, 0, "size")
    block: Blocks = (lambda a, b: np.asarray(d, dtype=np.float64)[np.ix_(a, b)]) if dense else d  # type: ignore[assignment]
    g = _Graph(block, np.asarray(home, dtype=np.float64), np.asarray(sphere_masks, dtype=np.int64), n_s)
    g.work[0] = 0
    limit = work_limit(n) if max_work is None else int(max_work)
    if n * n > limit:
        # one expansion of a state can take n² transitions: beyond the work limit, the first
        # programme would stop on it before proving anything (the industrial example's 7,062
        # kept rows and its adaptive set's 10,403 did, after ~0.5 s and ~1.5 s), so it is not run
        return ChainFloor(0.0, 0, 0, "work")
    max_feat = min(MAX_FEATURES, 62 - g.union_bits)
    # first the feature whose nearest configuration is farthest from home
    chosen = [int(np.argmax(np.where(cov, home[:, None], np.inf).min(axis=0)))]
    to_go = {chosen[0]: _to_go(g, cov[:, chosen[0]])}
    found = _programme(g, cov, chosen, to_go, upper_s, None, limit)
    if found is None:
        return ChainFloor(0.0, 1, MAX_CELLS // n, "states")
    (bound, path, states), stopped = found, "features"
    last = path
    report = on_bound or (lambda _: None)
    report(min(bound, upper_s))
    while path is not None:
        missed = np.asarray(~cov[path].any(axis=0), dtype=bool)
        if not missed.any():
            stopped = "covered"
            break
        if len(chosen) >= max_feat:
            break
        if g.work[0] >= limit:
            stopped = "work"
            break
        # the next feature: of the few the path misses by the longest detours, the one
        # that raises the bound most (each tried with the path plus its insertion)
        tries = []
        for f in _farthest_missed(g, cov, path, missed, CANDIDATES):
            check()
            to_go.setdefault(f, _to_go(g, cov[:, f]))
            got = _programme(g, cov, chosen + [f], to_go, upper_s, _insert(g, path, cov[:, f]), limit)
            if got is not None:
                tries.append((got[0], f, got))
        if not tries:
            stopped = "states"
            break
        value, f, (_, path, states) = max(tries, key=lambda t: t[0])
        last = path if path is not None else last
        chosen.append(f)
        bound = max(bound, value)
        report(min(bound, upper_s))
    if path is None:                   # nothing below upper_s: the best known is proven
        bound, stopped = upper_s, "met"
    return ChainFloor(min(bound, upper_s), len(chosen), states, stopped, last)


def _programme(g: _Graph, cov: BoolArray, chosen: list[int], to_go: dict[int, FloatArray],
               upper_s: float, start: tuple[float, IntArray] | None, limit: int
               ) -> tuple[float, IntArray | None, int] | None:
    """The shortest rule-abiding path through the ``chosen`` features (see _shortest_path)."""
    fm = (cov[:, chosen].astype(np.int64) << np.arange(len(chosen))).sum(axis=1)
    return _shortest_path(g, fm, np.array([to_go[f] for f in chosen]), upper_s, start, limit)


def _to_go(g: _Graph, sees: BoolArray) -> FloatArray:
    """(n,): from each configuration, the least travel (s) to one that sees the feature
    and on to home (every path still to cover it is at least that long: a metric)."""
    cand = np.flatnonzero(sees)
    out = np.empty(g.n)
    step = max(1, _TO_GO_CELLS // max(1, cand.size))
    for a in range(0, g.n, step):         # rows in chunks: no n × n matrix
        rows = np.arange(a, min(g.n, a + step))
        out[rows] = (g.block(rows, cand) + g.home[cand][None, :]).min(axis=1)
    return out


def _insert(g: _Graph, path: IntArray, sees: BoolArray) -> tuple[float, IntArray] | None:
    """The cheapest rule-abiding insertion of a configuration that sees the feature into
    the path: (travel s, new path), or None when there is none."""
    cand = np.flatnonzero(sees)
    if np.isin(cand, path).any():
        return _travel(g, path), path
    before = np.concatenate([[0], np.bitwise_or.accumulate(g.spheres[path])])   # (L+1,)
    ok = _pop(g.spheres[cand][None, :] & before[:, None]) >= g.n_s              # (L+1, C)
    ok[0] = (_pop(g.spheres[cand]) >= g.n_s) & \
        (_pop(g.spheres[cand] & g.spheres[path[0]]) >= g.n_s)    # the old first one follows it
    nodes_d = np.concatenate([g.home[None, cand], g.block(path, cand), g.home[None, cand]])
    legs = np.concatenate([[g.home[path[0]]], g.legs(path), [g.home[path[-1]]]])
    cost = np.where(ok, nodes_d[:-1] + nodes_d[1:] - legs[:, None], np.inf)
    if not np.isfinite(cost).any():
        return None
    p, c = np.unravel_index(int(np.argmin(cost)), cost.shape)
    new = np.concatenate([path[:p], [cand[c]], path[p:]]).astype(np.int64)
    return _travel(g, new), new


def _pop(masks: IntArray) -> NDArray[np.uint8]:
    """Spheres in each bit mask."""
    return bit_count(np.asarray(masks, dtype=np.int64).astype(np.uint64))


def _travel(g: _Graph, path: IntArray) -> float:
    return float(g.home[path[0]] + g.legs(path).sum() + g.home[path[-1]])


def _farthest_missed(g: _Graph, cov: BoolArray, path: IntArray, missed: BoolArray,
                     count: int) -> list[int]:
    """The ``count`` missed features whose cheapest insertion into the path (home … home)
    is longest, longest first (ties: lowest index)."""
    to_rows = np.concatenate([g.home[None, :], g.block(path, np.arange(g.n))])   # (L+1, n)
    legs = np.concatenate([[g.home[path[0]]], g.legs(path), [g.home[path[-1]]]])
    nodes = np.concatenate([to_rows, g.home[None, :]])                    # home, path, home
    insert = (nodes[:-1] + nodes[1:] - legs[:, None]).min(axis=0)          # (n,)
    cost = np.where(cov[:, missed], insert[:, None], np.inf).min(axis=0)
    order = np.argsort(-cost, kind="stable")[:count]
    return [int(f) for f in np.flatnonzero(missed)[order]]


class _States:
    """The programme's table: per (features, union) key, the best arrival (s) at each
    configuration and where it came from (state, configuration), for the path."""

    def __init__(self, n: int):
        self.n = n
        self.index: dict[int, int] = {}
        self.cost: list[FloatArray] = []
        self.prev_state: list[NDArray[np.int32]] = []
        self.prev_node: list[NDArray[np.int32]] = []
        self.heap: list[int] = []

    def at(self, key: int) -> int:
        s = self.index.get(key)
        if s is None:
            s = self.index[key] = len(self.cost)
            self.cost.append(np.full(self.n, np.inf))
            self.prev_state.append(np.full(self.n, -1, dtype=np.int32))
            self.prev_node.append(np.full(self.n, -1, dtype=np.int32))
            heapq.heappush(self.heap, key)
        return s

    def improve(self, key: int, to: IntArray, arrive: FloatArray, src_state: int,
                src: IntArray) -> None:
        s = self.at(key)
        better = arrive < self.cost[s][to]
        j = to[better]
        self.cost[s][j] = arrive[better]
        self.prev_state[s][j] = src_state
        self.prev_node[s][j] = src[better]

    def path(self, s: int, k: int) -> IntArray:
        out = [k]
        while self.prev_state[s][k] >= 0:
            s, k = int(self.prev_state[s][k]), int(self.prev_node[s][k])
            out.append(k)
        return np.asarray(out[::-1], dtype=np.int64)


def _shortest_path(g: _Graph, fm: IntArray, to_go: FloatArray, upper_s: float,
                   start: tuple[float, IntArray] | None, limit: int
                   ) -> tuple[float, IntArray | None, int] | None:
    """The shortest rule-abiding path home → … → home covering every tracked feature
    (fm: each configuration's tracked features as bits; to_go (k, n): per tracked feature
    the travel still needed from each configuration): (travel s, its configurations —
    None when none is shorter than upper_s —, states), or None past MAX_CELLS states or
    ``limit`` DP transitions (counted in ``g.work`` over all programmes).
    ``start``: a known such path (travel, configurations) to prune with."""
    n = g.n
    full = (1 << to_go.shape[0]) - 1
    table = _States(n)
    ub = g.union_bits
    keys = (fm << ub) | g.spheres
    first = np.flatnonzero(bit_count(g.spheres.astype(np.uint64)) >= g.n_s)
    for key in np.unique(keys[first]).tolist():
        at = first[keys[first] == key]
        table.improve(int(key), at, g.home[at], -1, np.full(at.size, -1, dtype=np.int64))
    best, best_at = upper_s, None
    if start is not None and start[0] < best:
        best = start[0]
    bits = np.arange(to_go.shape[0], dtype=np.int64)
    # per feature subset / sphere union, what every state of it recomputed (at most one
    # array per state of the table: bounded by MAX_CELLS as the table is)
    rest_of: dict[int, FloatArray] = {}                    # travel still needed, by subset
    adds_of: dict[int, BoolArray] = {}                     # rows adding a tracked feature
    moves_of: dict[int, tuple[BoolArray, BoolArray]] = {}  # (shares ≥ N_s, adds a sphere)
    while table.heap:
        if len(table.cost) * n > MAX_CELLS or g.work[0] > limit:
            return None
        key = heapq.heappop(table.heap)
        s = table.index[key]
        row = table.cost[s]
        mask, union = key >> ub, key & ((1 << ub) - 1)
        rest = rest_of.get(mask)
        if rest is None:
            need = to_go[((mask >> bits) & 1) == 0]
            rest = rest_of[mask] = need.max(axis=0) if need.size else g.home
        alive = np.flatnonzero(row + rest < best)           # can still end below the best
        if alive.size == 0:
            continue
        if mask == full:                                     # moving on only adds travel
            k = int(alive[np.argmin(row[alive] + g.home[alive])])
            best, best_at = float(row[k] + g.home[k]), (s, k)
            continue
        u = np.int64(union)
        moves = moves_of.get(union)
        if moves is None:
            moves = moves_of[union] = (bit_count((g.spheres & u).astype(np.uint64)) >= g.n_s,
                                       (g.spheres | u) != u)
        adds = adds_of.get(mask)
        if adds is None:
            adds = adds_of[mask] = (fm | mask) != mask
        to = np.flatnonzero(moves[0] & (adds | moves[1]))
        if to.size == 0:
            continue
        g.work[0] += alive.size * to.size
        if g.work[0] > limit and table.heap:
            return None       # the next pop would stop on the limit: no need to do this step
        if alive.size == 1:
            arg = np.zeros(to.size, dtype=np.int64)
            arrive = row[alive[0]] + g.block(alive[:1], to)[0]
        else:     # (targets, sources): the argmin runs along contiguous rows (d is symmetric)
            step = g.block(to, alive)
            step += row[alive][None, :]
            arg = np.argmin(step, axis=1)
            arrive = step[np.arange(to.size), arg]
        nm = fm[to] | mask
        unc = ((nm[None, :] >> bits[:, None]) & 1) == 0                 # (k, T) still to cover
        after = np.where(unc, to_go[:, to], g.home[to][None, :]).max(axis=0)
        keep = arrive + after < best
        to, arrive, src, nm = to[keep], arrive[keep], alive[arg[keep]], nm[keep]
        if to.size == 0:
            continue
        new = (nm << ub) | (g.spheres[to] | u)
        by = np.argsort(new, kind="stable")               # per new key, its targets in order
        new, to, arrive, src = new[by], to[by], arrive[by], src[by]
        cut = np.flatnonzero(new[1:] != new[:-1]) + 1
        for a, b in zip(np.r_[0, cut].tolist(), np.r_[cut, new.size].tolist(), strict=True):
            table.improve(int(new[a]), to[a:b], arrive[a:b], s, src[a:b])
    if best_at is not None:
        return best, table.path(*best_at), len(table.cost)
    if start is not None and start[0] < upper_s:
        return start[0], start[1], len(table.cost)
    return best, None, len(table.cost)
