"""Visiting order of the chosen stations: the paper's modified Held-Karp (Algorithm 1)
and a constrained local search beyond ~20 stations.

The order must obey the N_s-sphere rule (docs/model.md): the first station sees ≥ N_s
spheres, every later one shares ≥ N_s spheres with the union of all spheres seen
before it. Travel times are in seconds; node 0 of ``travel`` is home.

Sphere sets are bitmasks (:mod:`lrplan.solve.bits`): (n, W) uint64 words (W = ⌈S/64⌉), so
unions are ORs and intersection sizes popcounts, vectorized over subsets, orders and moves.
"""

from __future__ import annotations

import functools
import logging
import math
import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..arrays import BoolArray, FloatArray, IntArray
from ..errors import SolverError
from .bits import pack_rows, popcount, subset_or
from .feasibility import is_feasible

log = logging.getLogger(__name__)

MaskArray = NDArray[np.uint64]

HELD_KARP = "held_karp"
LOCAL_SEARCH = "local_search"
TRIVIAL = "trivial"

_CHUNK_ROWS = 4096  # subsets per Held-Karp step: temporaries stay cache-sized
_EPS = 1e-9

# Effort limits, counted in work (never read from a clock: the same input gets the same
# order on any machine; a caller's time limit is only a safety stop on top):
HELD_KARP_STATES = 20 << 20   # exact order while n · 2^n (subsets × last station) ≤ this (n ≤ 20)
SEARCH_ORDERS_PER_N3 = 200    # local search: orders evaluated ≤ this · n³ (n = 25: 3.1M)


def search_budget(n: int) -> int:
    """Orders the constrained local search may evaluate for n stations: a neighbourhood
    has ~7 n² orders, a descent a few n steps, so SEARCH_ORDERS_PER_N3 · n³ allows a few
    dozen descents (kicks and restarts) whatever the machine."""
    return SEARCH_ORDERS_PER_N3 * max(1, n) ** 3


def held_karp_states(n: int) -> int:
    """DP states (subset, last station) of an exact order of n stations: n · 2^n."""
    return n << n


@dataclass
class Tour:
    """A visiting order of the stations.

    order:         (n,) int64 positions 0..n-1 (rows of ``spheres``) in visiting order
    travel_s:      travel time home → … → home (s)
    lower_bound_s: proven lower bound on the shortest feasible travel (s)
    proven:        the order is proven shortest (bound meets travel)
    method:        "held_karp", "local_search" or "trivial"
    """

    order: IntArray
    travel_s: float
    lower_bound_s: float
    proven: bool
    method: str


# --------------------------------------------------------------------------- orders

def orders_feasible(orders: IntArray, masks: MaskArray, n_s: int) -> BoolArray:
    """For each row of ``orders`` (C, m): does that order obey the N_s rule? (C,) bool."""
    m = masks[orders]                                     # (C, m, W)
    if orders.shape[1] == 0:
        return np.ones(orders.shape[0], dtype=bool)
    ok = popcount(m[:, 0]) >= n_s
    if orders.shape[1] > 1:
        seen = np.bitwise_or.accumulate(m, axis=1)
        common = popcount(m[:, 1:] & seen[:, :-1])       # (C, m-1)
        ok &= (common >= n_s).all(axis=1)
    return ok


def insertions_feasible(rest: MaskArray, new: MaskArray, n_s: int) -> BoolArray:
    """(k + 1, C) bool: does the order ``rest`` (k, W sphere words) with ``new[c]`` (C, W)
    inserted at position p obey the N_s rule? The same answer as :func:`orders_feasible` on
    each of those (k + 1)·C orders, without building them: the stations before p keep their
    own test, the new one shares ≥ N_s with the union before it, and each station after it
    with its union before plus the new one's spheres (only those that fail without the new
    one, and the first, can change)."""
    rest = np.asarray(rest, dtype=np.uint64).reshape(-1, np.asarray(new).shape[-1])
    new = np.asarray(new, dtype=np.uint64)
    k, w = rest.shape
    before = np.zeros((k + 1, w), dtype=np.uint64)              # before[j]: union of rest[:j]
    if k:
        before[1:] = np.bitwise_or.accumulate(rest, axis=0)
    own = popcount(rest & before[:k]) >= n_s                    # rest[j] after rest[:j] alone
    if k:
        own[0] = popcount(rest[0]) >= n_s                       # the first one: N_s spheres
    prefix = np.concatenate([[True], np.logical_and.accumulate(own)])       # (k + 1,)
    new_ok = popcount(new[None, :, :] & before[:, None, :]) >= n_s          # (k + 1, C)
    new_ok[0] = popcount(new) >= n_s
    after = np.ones((k + 1, new.shape[0]), dtype=bool)         # row k: nothing after
    fragile = np.flatnonzero(~own | (np.arange(k) == 0))
    if fragile.size:
        union = before[fragile, None, :] | new[None, :, :]            # (fragile, C, W)
        after[fragile] = popcount(rest[fragile, None, :] & union) >= n_s
    suffix = np.logical_and.accumulate(after[::-1], axis=0)[::-1]        # all of rest[p:] hold
    return np.asarray(prefix[:, None] & new_ok & suffix, dtype=bool)


def tour_costs(orders: IntArray, travel: FloatArray) -> FloatArray:
    """Travel (s) home → orders[c] → home for each row (C, m) of station positions."""
    o = np.asarray(orders, dtype=np.int64)
    d = np.asarray(travel, dtype=np.float64)
    if o.shape[1] == 0:
        return np.full(o.shape[0], d[0, 0])
    n1 = d.shape[0]
    flat = d.reshape(-1)        # flat indices: no (C, m + 2) path array (the local search's hot spot)
    inner = o[:, :-1] * n1 + o[:, 1:] + (n1 + 1)
    return np.asarray(flat[o[:, 0] + 1] + flat.take(inner).sum(axis=1) + flat[(o[:, -1] + 1) * n1],
                      dtype=np.float64)


# --------------------------------------------------------------------------- Held-Karp

def held_karp_bytes(n: int, n_words: int = 1) -> int:
    """Estimated peak memory (bytes) of :func:`held_karp` for n stations."""
    states = 1 << n
    tables = states * n * 8                            # φ, float64 (every subset reached at worst)
    subsets = states * (8 + 4 + 1)                     # frontiers, rows in a layer, reached
    pushes = 24 * n * math.comb(n, n // 2)             # a layer's pushes kept: (subset, i, φ)
    work = _CHUNK_ROWS * n * (8 * 6 + 8 * n_words)     # per-chunk temporaries
    return tables + subsets + pushes + work


def is_metric(travel: FloatArray) -> bool:
    """d(i, k) ≤ d(i, j) + d(j, k) for all nodes (to 1e-9 relative): the travel of a
    machine's axes (max of per-axis times) is one; a matrix read from a file may not be."""
    d = np.asarray(travel, dtype=np.float64)
    tol = _EPS * max(1.0, float(np.max(d, initial=0.0)))
    return bool((d[:, None, :] <= d[:, :, None] + d[None, :, :] + tol).all())


def _subset_max_halves(v: FloatArray, a: int) -> tuple[FloatArray, FloatArray]:
    """For v (n, n): lo[S, i] = max over r ∈ S of v[i, r], S a subset of stations 0..a−1 (its
    mask), and hi[S, i] the same over stations a..n−1 (mask bits a.. shifted down); −∞ for the
    empty set. The max over any subset B is max(lo[B & (2^a − 1)], hi[B >> a]): two tables of
    2^a and 2^(n−a) rows (n = 19: 1,024 + 512) instead of one of 2^n."""
    n = v.shape[0]
    tables = []
    for start, stop in ((0, a), (a, n)):
        t = np.full((1 << (stop - start), n), -np.inf)
        for j in range(stop - start):
            np.maximum(t[:1 << j], v[:, start + j][None, :], out=t[1 << j: 2 << j])
        tables.append(t)
    return tables[0], tables[1]


def held_karp(masks: MaskArray, travel: FloatArray, n_s: int,
              deadline: float | None = None, upper_s: float = np.inf,
              stats: dict[str, int] | None = None) -> tuple[IntArray, float] | None:
    """Algorithm 1: the shortest order under the N_s rule, exactly.

    Returns (order, travel_s), or None when no order is feasible. Raises TimeoutError
    when ``deadline`` (a time.perf_counter() value) passes.

    Each subset layer (popcount L) is pushed forward to L+1:
    φ(B ∪ {i}, i) = min_k φ(B, k) + d(k, i) + p(B, i), with p(B, i) = ∞ when
    |S(i) ∩ ∪_{k∈B} S(k)| < N_s. The order is recovered from φ itself (the argmin
    is recomputed along the optimal path), so no parent table is stored.

    ``upper_s``: the travel of a known feasible order. On a metric travel matrix the rest of
    a tour from a state (B, k) — through every station r ∉ B, then home — is at least
    max over r ∉ B of d(k, r) + d(r, home) (the triangle inequality on the legs from k to r
    and from r home), and at least d(k, home); a state whose φ plus that bound is above
    ``upper_s`` (plus a 1e-7 relative slack) lies on no shortest order, nor does any state it
    leads to, and is dropped. Every state on a shortest order, and every predecessor an
    argmin can pick there (it lies on a shortest order too), keeps its value, so the order
    and travel returned are the same as without the bound, with fewer states pushed.

    Only the subsets some push reached are pushed on (a frontier per layer, ascending), and
    φ is kept for those only (one (frontier, n) table per layer, no 2^n × n table); the
    tables of subsets (sphere unions, the bound's maxima) are kept per half of the stations.
    ``stats`` (optional): gets "rows" (frontier subsets pushed) and "states" (states kept).
    """
    dp = _HeldKarp(masks, travel, n_s, upper_s)
    for layer in range(1, dp.n):
        if deadline is not None and time.perf_counter() > deadline:
            raise TimeoutError
        dp.push(layer)
    if stats is not None:
        stats.update({"rows": dp.pushed, "states": dp.kept})
    return dp.order()


class _HeldKarp:
    """:func:`held_karp`'s programme: the layers pushed so far, φ per layer's frontier."""

    def __init__(self, masks: MaskArray, travel: FloatArray, n_s: int, upper_s: float):
        n = self.n = masks.shape[0]
        self.masks, self.n_s = masks, n_s
        self.full = (1 << n) - 1
        d = self.d = np.asarray(travel, dtype=np.float64)
        self.d_out = np.ascontiguousarray(d[1:, 1:])       # d_out[k, i] = d(k, i)
        self.back = np.ascontiguousarray(d[1:, 0])         # back[k] = d(k, home)
        self.limit = upper_s + 1e-7 * max(1.0, abs(upper_s)) \
            if np.isfinite(upper_s) and is_metric(d) else np.inf
        self.bounded = bool(np.isfinite(self.limit))
        a = self.a = (n + 1) // 2                          # subset masks split: bits < a, bits ≥ a
        self.low = (1 << a) - 1
        # sphere union of a subset: the union of its two halves' unions
        self.union_lo, self.union_hi = subset_or(masks[:a]), subset_or(masks[a:])
        if self.bounded:
            v = self.d_out + self.back[None, :]            # v[i, r] = d(i, r) + d(r, home)
            np.fill_diagonal(v, self.back)                 # r = i: the rest from i ends at home
            self.rest_lo, self.rest_hi = _subset_max_halves(v, a)
        singles = np.flatnonzero(popcount(masks) >= n_s)
        frontier = np.left_shift(np.int64(1), singles)     # ascending, as every layer
        table = np.full((singles.size, n), np.inf)
        table[np.arange(singles.size), singles] = d[0, singles + 1]
        self.layers = [(frontier, table)]   # layers[L - 1]: the subsets of L stations reached, φ
        self.bits = np.left_shift(np.int64(1), np.arange(n, dtype=np.int64))
        self.best = np.empty((_CHUNK_ROWS, n))
        self.step = np.empty((_CHUNK_ROWS, n))
        self.reached = np.zeros(self.full + 1, dtype=bool)
        self.where = np.empty(self.full + 1, dtype=np.int32)   # a reached subset's row in its layer
        self.pushed, self.kept = 0, int(singles.size)

    def rest_of(self, prev: IntArray) -> FloatArray:
        """(m, n): the bound on the travel still to come after the state (prev ∪ {i}, i),
        a max over the stations not in prev (i among them: v[i, i] = d(i, home))."""
        left = self.full ^ prev
        out: FloatArray = np.maximum(self.rest_lo[left & self.low], self.rest_hi[left >> self.a])
        return out

    def push(self, layer: int) -> None:
        """Push the last layer (subsets of ``layer`` stations) to the next."""
        frontier, table = self.layers[-1]
        back, limit, bounded, bits = self.back, self.limit, self.bounded, self.bits
        subs: list[IntArray] = []
        cols: list[IntArray] = []
        vals: list[FloatArray] = []
        for c0 in range(0, frontier.size, _CHUNK_ROWS):
            prev = frontier[c0: c0 + _CHUNK_ROWS]
            rows = table[c0: c0 + _CHUNK_ROWS]
            rest = self.rest_of(prev) if bounded else back[None, :]
            if layer == 1:
                # the single stations were set unchecked: those that break the rule or cannot
                # beat upper_s go (a state a push wrote passed that test with a bound over a
                # superset of what is left: the stations not in B, i among them)
                alive = (rows + np.maximum(rest, back[None, :]) <= limit).any(axis=1) if bounded else \
                    np.isfinite(rows).any(axis=1)
                prev, rows = prev[alive], rows[alive]
                rest = rest[alive] if bounded else rest
            m = prev.size
            if m == 0:
                continue
            self.pushed += m
            # min-plus product rows ⊗ d, one k at a time (cache-sized, no (m, n, n) tensor),
            # over the k some row of the chunk holds (an all-∞ column changes no minimum)
            out, tmp = self.best[:m], self.step[:m]
            out.fill(np.inf)
            for k in np.flatnonzero(np.isfinite(rows).any(axis=0)):
                np.add(rows[:, k: k + 1], self.d_out[k][None, :], out=tmp)
                np.minimum(out, tmp, out=out)
            ok = (prev[:, None] & bits[None, :]) == 0           # i not yet in B
            if self.n_s > 0:
                union = self.union_lo[prev & self.low] | self.union_hi[prev >> self.a]
                ok &= popcount(union[:, None, :] & self.masks[None, :, :]) >= self.n_s
            ok &= (out + rest <= limit) if bounded else (out < np.inf)
            r, c = np.nonzero(ok)
            sub = np.bitwise_or(prev[r], bits[c], dtype=np.int64)
            subs.append(sub)
            cols.append(c)
            vals.append(out[r, c])
            self.reached[sub] = True
        frontier = np.flatnonzero(self.reached)
        self.reached[frontier] = False
        table = np.full((frontier.size, self.n), np.inf)
        if subs:
            sub = np.concatenate(subs)
            self.kept += sub.size
            self.where[frontier] = np.arange(frontier.size, dtype=np.int32)
            table[self.where[sub], np.concatenate(cols)] = np.concatenate(vals)
        self.layers.append((frontier, table))

    def phi(self, mask: int) -> FloatArray:
        """φ(mask, ·): its layer's row, ∞ where no push reached it."""
        fr, tb = self.layers[mask.bit_count() - 1]
        p = int(np.searchsorted(fr, mask))
        return tb[p] if p < fr.size and int(fr[p]) == mask else np.full(self.n, np.inf)

    def order(self) -> tuple[IntArray, float] | None:
        """The shortest order and its travel from the full layer, or None."""
        n = self.n
        total = self.phi(self.full) + self.back
        last = int(np.argmin(total))
        if not np.isfinite(total[last]):
            return None
        order = np.empty(n, dtype=np.int64)
        mask, i = self.full, last
        for t in range(n - 1, 0, -1):
            order[t] = i
            mask ^= 1 << i
            # same float sums as in the DP, so the argmin is a predecessor on an optimal path
            i = int(np.argmin(self.phi(mask) + self.d_out[:, i]))
        order[0] = i
        return order, float(total[last])


# --------------------------------------------------------------------------- bounds

def assignment_bound(travel: FloatArray) -> float:
    """Assignment-problem lower bound (s) on any home-to-home tour through all nodes.

    No node is assigned to itself (the diagonal is no edge): the least-cost derangement,
    by :func:`min_cost_assignment` with the diagonal priced above any derangement.
    (scipy's ``min_weight_full_bipartite_matching``, used here before, loops forever on
    some feasible 22 × 22 instances, not even stopped by Ctrl-C: scipy issue 17269's
    kind, seen here on 2026-12-22 with scipy 1.17.1.)
    """
    d = np.array(travel, dtype=np.float64)
    n = d.shape[0]
    if n < 2:
        return 0.0
    w = d.copy()
    np.fill_diagonal(w, (float(np.abs(d).max()) + 1.0) * (n + 1))   # above any derangement
    cols = min_cost_assignment(w)
    return float(d[np.arange(n), cols].sum())


def min_cost_assignment(cost: FloatArray) -> IntArray:
    """The column assigned to each row (n,) by a least-cost perfect assignment of the square
    matrix ``cost`` (finite): the Hungarian method with shortest augmenting paths (Kuhn,
    Munkres; Jonker and Volgenant's form), O(n³), each augmentation's scan one numpy step
    over the columns. Terminates on every input: each step of an augmentation marks one
    more column, at most n of them."""
    a = np.asarray(cost, dtype=np.float64)
    n = a.shape[0]
    u, v = np.zeros(n + 1), np.zeros(n + 1)
    p = np.zeros(n + 1, dtype=np.int64)          # p[j]: the row (1-based) on column j; 0 free
    way = np.zeros(n + 1, dtype=np.int64)
    for i in range(1, n + 1):
        p[0], j0 = i, 0
        minv = np.full(n + 1, np.inf)
        used = np.zeros(n + 1, dtype=bool)
        while True:
            used[j0] = True
            i0 = p[j0]
            free = ~used
            free[0] = False
            cur = a[i0 - 1] - u[i0] - v[1:]
            better = free[1:] & (cur < minv[1:])
            minv[1:][better] = cur[better]
            way[1:][better] = j0
            j1 = int(np.argmin(np.where(free, minv, np.inf)))
            delta = minv[j1]
            u[p[used]] += delta
            v[used] -= delta
            minv[free] -= delta
            j0 = j1
            if p[j0] == 0:
                break
        while j0:
            j1 = way[j0]
            p[j0] = p[j1]
            j0 = j1
    out = np.empty(n, dtype=np.int64)
    out[p[1:] - 1] = np.arange(n)
    return out


def _one_tree(cost: FloatArray) -> tuple[float, IntArray]:
    """Minimum 1-tree (node 0 special): its weight and node degrees.

    A minimum spanning tree of nodes 1..m−1 (scipy's csgraph) plus node 0's two cheapest
    edges. csgraph reads zero entries as missing edges, so every tree edge is shifted by
    one constant (all spanning trees have the same number of edges: same argmin).
    """
    from scipy.sparse.csgraph import minimum_spanning_tree

    m = cost.shape[0]
    degree = np.zeros(m, dtype=np.int64)
    weight = 0.0
    if m > 2:
        sub = np.array(cost[1:, 1:], dtype=np.float64)
        np.fill_diagonal(sub, np.inf)
        shift = 1.0 - float(np.min(sub))
        shifted = np.where(np.isfinite(sub), sub + shift, 0.0)
        tree = minimum_spanning_tree(shifted).tocoo()
        weight = float(sub[tree.row, tree.col].sum())
        np.add.at(degree, tree.row + 1, 1)
        np.add.at(degree, tree.col + 1, 1)
    two = np.argsort(cost[0, 1:], kind="stable")[:2] + 1
    weight += float(cost[0, two].sum())
    degree[0] += 2
    degree[two] += 1
    return weight, degree


def one_tree_bound(travel: FloatArray, upper_s: float, iterations: int = 150,
                   deadline: float | None = None) -> float:
    """Held-Karp 1-tree bound with subgradient optimization (symmetric travel only), s.

    ``upper_s`` (a known tour's travel) sets the Polyak step length; stops early at
    ``deadline`` (a time.perf_counter() value).
    """
    d = np.asarray(travel, dtype=np.float64)
    m = d.shape[0]
    if m < 3:
        return 0.0
    pi = np.zeros(m)
    best = -np.inf
    d0 = d.copy()
    np.fill_diagonal(d0, np.inf)
    scale = 2.0
    upper = float(upper_s)
    for it in range(iterations):
        if deadline is not None and it > 0 and time.perf_counter() > deadline:
            break
        w, deg = _one_tree(d0 + pi[:, None] + pi[None, :])
        value = w - 2.0 * float(pi.sum())
        best = max(best, value)
        g = (deg - 2).astype(np.float64)
        norm = float(g @ g)
        if norm == 0.0:
            break
        pi += scale * max(upper - value, 1e-9 * upper) / norm * g
        scale *= 0.97
    return float(best)


def travel_lower_bound(travel: FloatArray, upper_s: float, deadline: float | None = None) -> float:
    """Best of the assignment and (if symmetric) 1-tree bounds (s); ignores the sphere rule.

    ``upper_s`` is the travel of a known tour (guides the 1-tree subgradient steps).
    """
    d = np.asarray(travel, dtype=np.float64)
    bound = assignment_bound(d)
    if bound < upper_s and np.allclose(d, d.T):
        bound = max(bound, one_tree_bound(d, upper_s, deadline=deadline))
    return bound


# --------------------------------------------------------------------------- local search

@functools.lru_cache(maxsize=4)
def _moves(n: int, max_entries: int = 3_000_000) -> IntArray:
    """Position permutations (C, n) of the neighbourhood: 2-opt reversals, swaps and
    or-opt (segments of 1–3 moved forward or reversed, including relocate).

    Applying a move to an order is ``order[perm]``; identity rows are left out. The
    neighbourhood has ~7 n² moves of n entries each; beyond ``max_entries`` only moves
    within a window of nearby positions are kept.
    """
    pos = np.arange(n)
    window = n if 7 * n**3 <= max_entries else max(8, max_entries // (7 * n * n))
    i, j = np.triu_indices(n, k=1)
    near = j - i <= window
    i, j = i[near], j[near]
    # 2-opt: reverse positions i..j
    inside = (pos[None, :] >= i[:, None]) & (pos[None, :] <= j[:, None])
    two_opt = np.where(inside, (i + j)[:, None] - pos[None, :], pos[None, :])
    swap = np.broadcast_to(pos, (i.size, n)).copy()
    swap[np.arange(i.size), i] = j
    swap[np.arange(i.size), j] = i
    parts = [two_opt, swap]
    for seg in (1, 2, 3):
        if seg >= n:
            break
        grid_s, grid_t = np.meshgrid(np.arange(n - seg + 1), np.arange(n - seg + 1), indexing="ij")
        keep = (np.abs(grid_s - grid_t) <= window) & (grid_s != grid_t)
        s, t = grid_s[keep], grid_t[keep]
        p = pos[None, :]
        q = np.where(p < t[:, None], p, p - seg)                  # index into the rest
        rest = np.where(q < s[:, None], q, q + seg)
        for reverse in (False, True):
            if reverse and seg == 1:
                continue
            off = p - t[:, None]
            seg_pos = s[:, None] + (seg - 1 - off if reverse else off)
            in_seg = (p >= t[:, None]) & (p < (t + seg)[:, None])
            parts.append(np.where(in_seg, seg_pos, rest))
    perms = np.concatenate(parts).astype(np.int64)
    perms = perms[(perms != pos[None, :]).any(axis=1)]
    # drop duplicate moves (an adjacent swap is also a 2-opt and a relocate) by a row hash;
    # a rare hash collision only drops a move
    key = perms @ np.random.default_rng(12345).random(n)
    _, first = np.unique(key, return_index=True)
    out = perms[np.sort(first)]
    out.flags.writeable = False       # cached per n (the cycle search polishes many sets)
    return out


@functools.lru_cache(maxsize=4)
def _move_edges(n: int) -> tuple[IntArray, IntArray, IntArray]:
    """The legs each move of :func:`_moves` changes, for a symmetric travel matrix: the new
    legs that are no leg of the order before (either way round), as slots of the path
    home → order → home (0 and n + 1: home), and the old legs it drops (leg e: slots e,
    e + 1), padded to the most any move changes (2-opt: 2 each, swaps ≤ 4, or-opt 3) with
    slot n + 2 and leg n + 1 (no travel). (new_a, new_b, dropped), each (width, C): a
    move's travel is the order's plus its new legs' minus its dropped legs'."""
    perms = _moves(n)
    c = perms.shape[0]
    path = np.concatenate([np.zeros((c, 1), np.int64), perms + 1, np.full((c, 1), n + 1)], axis=1)
    a, b = path[:, :-1], path[:, 1:]                            # (C, n + 1) legs, slots
    kept = np.abs(b - a) == 1                                   # an old leg, maybe reversed
    old = np.zeros((c, n + 1), dtype=bool)
    rows = np.broadcast_to(np.arange(c)[:, None], a.shape)
    old[rows[kept], np.minimum(a, b)[kept]] = True
    changed = (~kept).sum(axis=1)
    width = max(1, int(changed.max(initial=0)))
    pad = np.arange(width)[None, :] >= changed[:, None]
    first = np.argsort(kept, axis=1, kind="stable")[:, :width]     # the new legs first
    new_a = np.where(pad, n + 2, np.take_along_axis(a, first, 1))
    new_b = np.where(pad, n + 2, np.take_along_axis(b, first, 1))
    dropped = np.where(pad, n + 1, np.argsort(old, axis=1, kind="stable")[:, :width])
    out = tuple(np.ascontiguousarray(x.T) for x in (new_a, new_b, dropped))
    for arr in out:
        arr.flags.writeable = False
    return out[0], out[1], out[2]


class _LocalSearch:
    """Iterated local search on orders that obey the N_s rule (best-improvement descent,
    double-bridge kicks)."""

    def __init__(self, masks: MaskArray, travel: FloatArray, n_s: int, rng: np.random.Generator,
                 max_orders: int, deadline: float = np.inf):
        self.masks, self.travel, self.n_s, self.rng = masks, travel, n_s, rng
        self.n = masks.shape[0]
        self.perms = _moves(self.n)
        self.chunk = max(1, 4_000_000 // max(1, self.n * masks.shape[1]))
        self.max_orders, self.evaluated = int(max_orders), 0
        self.deadline = deadline          # the caller's safety stop only
        # on a symmetric matrix a move's travel is first estimated from the legs it changes
        # (_move_edges); only the moves whose estimate is within `slack` of improving get
        # their travel summed in full (the same sums as without the estimate, so the same
        # descent); the estimate's rounding is ~1e-15 of the tour, far below the slack
        self.edges = _move_edges(self.n) if self.n >= 8 and np.array_equal(travel, travel.T) else None
        self.flat = np.append(travel.reshape(-1), 0.0)
        self.slack = 1e-9 * (self.n + 2) * max(1.0, float(np.abs(travel).max(initial=0.0)) * (self.n + 2))

    def spent(self) -> bool:
        """The effort is used up (or the caller's time limit passed)."""
        return self.evaluated >= self.max_orders or \
            (self.deadline < np.inf and time.perf_counter() > self.deadline)

    def cost(self, order: IntArray) -> float:
        return float(tour_costs(order[None], self.travel)[0])

    def greedy(self, start: int, choices: int = 1) -> IntArray | None:
        """Feasible nearest neighbour from ``start``: each step goes to one of the
        ``choices`` nearest stations that share ≥ N_s spheres with those seen so far
        (at random when choices > 1). None if the sphere chain gets stuck."""
        n, masks, d = self.n, self.masks, self.travel
        order = [int(start)]
        used = np.zeros(n, dtype=bool)
        used[start] = True
        union = masks[start].copy()
        for _ in range(n - 1):
            cand = np.flatnonzero(~used & (popcount(union[None, :] & masks) >= self.n_s))
            if cand.size == 0:
                return None
            near = cand[np.argsort(d[order[-1] + 1, cand + 1], kind="stable")[:choices]]
            k = int(near[self.rng.integers(near.size)]) if choices > 1 else int(near[0])
            order.append(k)
            used[k] = True
            union |= masks[k]
        return np.asarray(order, dtype=np.int64)

    def valid_starts(self) -> IntArray:
        """Stations that see ≥ N_s spheres, nearest to home first."""
        valid = np.flatnonzero(popcount(self.masks) >= self.n_s)
        return valid[np.argsort(self.travel[0, valid + 1], kind="stable")]

    def construct(self, max_starts: int = 8) -> IntArray | None:
        """Best feasible nearest-neighbour order over the nearest few valid starts."""
        best: IntArray | None = None
        best_cost = np.inf
        tried = 0
        for start in self.valid_starts():
            order = self.greedy(int(start))
            if order is None:
                continue  # this start's sphere chain cannot reach every station
            tried += 1
            c = self.cost(order)
            if c < best_cost:
                best, best_cost = order, c
            if tried >= max_starts:
                break
        return best

    def restart(self, tries: int = 8) -> IntArray | None:
        """A randomized feasible greedy order from a random valid start."""
        starts = self.valid_starts()
        for _ in range(tries):
            order = self.greedy(int(starts[self.rng.integers(starts.size)]), choices=3)
            if order is not None:
                return order
        return None

    def descend(self, order: IntArray, cost: float) -> tuple[IntArray, float]:
        """Best-improvement descent over the whole neighbourhood until a local optimum
        (or the effort is spent: each neighbourhood counts its orders)."""
        while not self.spent():
            best_cost, best_order = cost, None
            self.evaluated += self.perms.shape[0]
            for c0 in range(0, self.perms.shape[0], self.chunk):
                perms = self.perms[c0: c0 + self.chunk]
                if self.edges is not None:   # only the moves that may improve: the rest cannot
                    near = self.estimate(order, cost, c0, perms.shape[0]) < \
                        best_cost - _EPS * max(1.0, abs(best_cost)) + self.slack
                    if not near.any():
                        continue
                    perms = perms[near]
                cand = order[perms]
                costs = tour_costs(cand, self.travel)
                better = costs < best_cost - _EPS * max(1.0, abs(best_cost))
                if not better.any():
                    continue
                idx = np.flatnonzero(better)
                idx = idx[orders_feasible(cand[idx], self.masks, self.n_s)]
                if idx.size:
                    k = idx[np.argmin(costs[idx])]
                    best_cost, best_order = float(costs[k]), cand[k].copy()
            if best_order is None:
                break
            order, cost = best_order, best_cost
        return order, cost

    def estimate(self, order: IntArray, cost: float, c0: int, size: int) -> FloatArray:
        """The travel of moves c0 … c0 + size − 1 applied to ``order`` (travel ``cost``), from
        the legs they change (:func:`_move_edges`; a symmetric matrix)."""
        assert self.edges is not None
        new_a, new_b, dropped = (e[:, c0: c0 + size] for e in self.edges)
        n1 = self.travel.shape[0]
        node = np.concatenate([[0], np.asarray(order, dtype=np.int64) + 1, [0]])
        legs = np.append(self.travel[node[:-1], node[1:]], 0.0)          # leg n + 1: none
        row = np.append(node * n1, n1 * n1)                # slot n + 2: the appended 0 s
        col = np.append(node, 0)
        added = self.flat.take(row[new_a] + col[new_b]).sum(axis=0)
        out: FloatArray = cost + (added - legs.take(dropped).sum(axis=0))
        return out

    def kick(self, order: IntArray, tries: int = 64) -> IntArray | None:
        """A random feasible double bridge (A B C D → A C B D), or None."""
        n = self.n
        if n < 4:
            return None
        cuts = np.sort(self.rng.random((tries, n - 1)).argsort(axis=1)[:, :3] + 1, axis=1)
        pos = np.arange(n)[None, :]
        a, b, c = cuts[:, :1], cuts[:, 1:2], cuts[:, 2:3]
        len_c = c - b
        perm = np.where(pos < a, pos,
                        np.where(pos < a + len_c, b + pos - a,
                                 np.where(pos < c, pos - len_c, pos)))
        cand = order[perm]
        ok = np.flatnonzero(orders_feasible(cand, self.masks, self.n_s))
        return cand[ok[0]] if ok.size else None

    def run(self, target: float, max_stall: int, start: IntArray | None = None
            ) -> tuple[IntArray, float] | None:
        if start is None or not orders_feasible(start[None], self.masks, self.n_s)[0]:
            start = self.construct()
        if start is None:
            return None
        best, best_cost = self.descend(start, self.cost(start))
        stall = 0
        kicks = 0
        while not self.spent() and stall < max_stall and best_cost > target + _EPS:
            kicks += 1
            # mostly perturb the best order; every third time restart elsewhere, since the
            # sphere rule can cut the neighbourhood into pieces
            nxt = self.restart() if kicks % 3 == 0 else self.kick(best)
            if nxt is None:
                nxt = self.restart() if kicks % 3 else self.kick(best)
            if nxt is None:
                break
            order, cost = self.descend(nxt, self.cost(nxt))
            if cost < best_cost - _EPS * max(1.0, abs(best_cost)):
                best, best_cost, stall = order, cost, 0
            else:
                stall += 1
        return best, best_cost


def local_search(spheres: BoolArray, travel: FloatArray, n_s: int, *, time_limit_s: float = np.inf,
                 max_stall: int | None = None, seed: int = 0,
                 lower_bound_s: float | None = None, max_orders: int | None = None,
                 start: IntArray | None = None, kicks: bool = True) -> tuple[IntArray, float] | None:
    """A good feasible order by constrained iterated local search, or None if none exists.

    Stops once it has evaluated ``max_orders`` orders (default :func:`search_budget`),
    after ``max_stall`` kicks without improvement (default 30 + n), or when the tour meets
    ``lower_bound_s``: the same input gives the same order. ``time_limit_s`` is a safety
    stop only (a caller's time limit; the result then depends on when it passed).
    ``start``: a feasible order to begin from (else the best nearest-neighbour order);
    ``kicks=False``: one descent from it (a polish, as the cycle search uses).
    """
    sp = np.asarray(spheres, dtype=bool)
    if not is_feasible(sp, n_s):
        return None
    found, _ = search(sp, travel, n_s, time_limit_s=time_limit_s, max_stall=max_stall, seed=seed,
                      lower_bound_s=lower_bound_s, max_orders=max_orders, start=start, kicks=kicks)
    return found


def search(spheres: BoolArray, travel: FloatArray, n_s: int, *, time_limit_s: float = np.inf,
           max_stall: int | None = None, seed: int = 0, lower_bound_s: float | None = None,
           max_orders: int | None = None, start: IntArray | None = None, kicks: bool = True
           ) -> tuple[tuple[IntArray, float] | None, int]:
    """:func:`local_search` on a feasible station set, and the orders it evaluated."""
    sp = np.asarray(spheres, dtype=bool)
    n = sp.shape[0]
    deadline = time.perf_counter() + time_limit_s if np.isfinite(time_limit_s) else np.inf
    ls = _LocalSearch(pack_rows(sp), np.asarray(travel, dtype=np.float64), n_s, np.random.default_rng(seed),
                      search_budget(n) if max_orders is None else max_orders, deadline)
    target = -np.inf if lower_bound_s is None else lower_bound_s
    stall = 0 if not kicks else (30 + n if max_stall is None else max_stall)
    found = ls.run(target, stall, None if start is None else np.asarray(start, dtype=np.int64))
    return found, ls.evaluated


# --------------------------------------------------------------------------- entry point

def _check(spheres: BoolArray, travel: FloatArray, n_s: int) -> tuple[BoolArray, FloatArray]:
    sp = np.asarray(spheres)
    d = np.asarray(travel, dtype=np.float64)
    if sp.ndim != 2:
        raise SolverError(f"spheres must be a 2-D (stations × spheres) matrix, got shape {sp.shape}",
                          where="order_stations", hint="pass one row per chosen station")
    n = sp.shape[0]
    if d.shape != (n + 1, n + 1):
        raise SolverError(f"travel must be ({n + 1}, {n + 1}) for {n} stations plus home, got {d.shape}",
                          where="order_stations", hint="prepend home as node 0 (Motion.travel)")
    off = ~np.eye(n + 1, dtype=bool)
    if not np.isfinite(d[off]).all() or (d[off] < 0).any():
        raise SolverError("travel times must be finite and ≥ 0 s", where="order_stations",
                          hint="check the cell's axis speeds and configuration values")
    if n_s < 0:
        raise SolverError(f"N_s must be ≥ 0, got {n_s}", where="order_stations")
    d = d.copy()
    np.fill_diagonal(d, 0.0)  # never travelled (TSPLIB files put 9999 there)
    return sp.astype(bool), d


def order_stations(spheres: BoolArray, travel: FloatArray, n_s: int, *,
                   time_limit_s: float = np.inf, max_exact: int = 20,
                   memory_limit_bytes: int = 4 * 2**30, max_states: int = HELD_KARP_STATES,
                   max_orders: int | None = None, start: IntArray | None = None,
                   upper_s: float = np.inf) -> Tour | None:
    """Order the chosen stations: shortest travel (s) under the N_s-sphere rule.

    spheres: bool (n, S), the spheres each chosen station measures.
    travel:  (n+1, n+1) travel times (s), node 0 = home, node k+1 = station k.
    n_s:     spheres to share with those measured before (0: plain TSP).
    Exact Held-Karp while it is cheap: up to ``max_exact`` stations, n · 2^n ≤
    ``max_states`` DP states (:data:`HELD_KARP_STATES`) and within ``memory_limit_bytes``;
    otherwise constrained local search (at most ``max_orders`` orders evaluated, default
    :func:`search_budget`; from ``start``, a feasible order, when given) with a lower
    bound. Effort is counted, not timed: the same input gives the same tour.
    ``time_limit_s`` is only a safety stop (a caller's time limit): when it passes inside
    Held-Karp, local search takes over. Returns None when no order obeys the N_s rule.
    ``upper_s``: the travel of a known feasible order, if any: it bounds Held-Karp's
    states (:func:`held_karp`: the same tour, found with less work).
    """
    sp, d = _check(spheres, travel, n_s)
    n = sp.shape[0]
    masks = pack_rows(sp)
    t0 = time.perf_counter()
    if n == 0:
        return Tour(np.zeros(0, dtype=np.int64), 0.0, 0.0, True, TRIVIAL)
    if n == 1:
        if popcount(masks[0]) < n_s:
            return None
        cost = float(d[0, 1] + d[1, 0])
        return Tour(np.zeros(1, dtype=np.int64), cost, cost, True, TRIVIAL)

    need = held_karp_bytes(n, masks.shape[1])
    exact = n <= min(max_exact, 60) and held_karp_states(n) <= max_states
    if exact and need <= memory_limit_bytes:
        deadline = t0 + time_limit_s if np.isfinite(time_limit_s) else None
        try:
            found = held_karp(masks, d, n_s, deadline=deadline, upper_s=upper_s)
            if found is None and np.isfinite(upper_s):     # a wrong hint never loses the order
                found = held_karp(masks, d, n_s, deadline=deadline)
        except TimeoutError:
            log.warning("Held-Karp on %d stations passed the %.1f s limit; using local search",
                        n, time_limit_s)
        else:
            if found is None:
                return None
            order, cost = found
            log.debug("Held-Karp: %d stations, %.3f s travel, %.2f s", n, cost, time.perf_counter() - t0)
            return Tour(order, cost, cost, True, HELD_KARP)
    elif exact:
        log.info("Held-Karp on %d stations needs %.1f GB > limit %.1f GB; using local search",
                 n, need / 2**30, memory_limit_bytes / 2**30)

    if not is_feasible(sp, n_s):
        return None
    quick_bound = assignment_bound(d)
    remaining = max(0.5, time_limit_s - (time.perf_counter() - t0))
    found = local_search(sp, d, n_s, time_limit_s=remaining, lower_bound_s=quick_bound,
                         max_orders=max_orders, start=start)
    if found is None:
        return None
    order, cost = found
    bound = travel_lower_bound(d, cost, deadline=t0 + max(time_limit_s, 0.5) if np.isfinite(time_limit_s)
                               else None)
    proven = cost <= bound + _EPS * max(1.0, abs(cost))
    return Tour(order, cost, min(bound, cost), proven, LOCAL_SEARCH)
