"""A candidate set for the cycle search chosen along a tour skeleton: the set cover of m
stations whose calibration plus detour from the skeleton is least.

The N_s-rule tour bound (:mod:`lrplan.solve.chainfloor`) ends with the shortest
rule-abiding path through its tracked features, the hardest ones to reach: a skeleton
of a short tour, often far from the program the local search started from (on the
many-station family's fine door it sweeps the table the other way). Each station that
can be in a minimal program gets the weight

    w(c) = calibration(c) + the cheapest insertion of c into the skeleton (home … home),

d(a, c) + d(c, b) − d(a, b) over its legs (0 for a configuration on the way; many are,
so a tie-break adds ``NEAR_WEIGHTS`` × its travel to the skeleton's nearest station, one
set per tie-break). A HiGHS MIP picks at most m stations covering every feature, the
N_s rule kept by a spine (:mod:`lrplan.solve.methods.spines`: the stations' sphere
types hold one minimal spine, every other station has ≥ N_s spheres inside its union;
every such set has an order under the rule), at least total weight: one MIP per spine
union. Rows dominated by one with the same spheres, every feature it sees and no more
weight are left out first (a set holding one holds its dominator instead, at no more
weight; with m the least station count no set needs both, so at most m is exactly m).
The set is then ordered and improved by the cycle search like any other candidate.

A heuristic for the upper side only: it changes the best program, never the bound.
Its effort is counted: ≤ ``MAX_SPINES`` spines (more: no set), each MIP ≤
``NODES_PER_ROW`` branch-and-bound nodes per undominated row (at least ``MIN_NODES``);
one stopped on its node limit gives its best set so far.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..arrays import BoolArray, FloatArray, IntArray
from .bits import pack_rows

MAX_SPINES = 64
#: Tie-breaks, one set each: weight per second of travel from a row to the skeleton's
#: nearest station, added to its detour (many rows lie on the way, at detour 0: 0 leaves
#: HiGHS's choice among them, 0.02 prefers those near a station of the path).
NEAR_WEIGHTS = (0.0, 0.02)
NODES_PER_ROW = 10
MIN_NODES = 200
_BLOCK = 512            # rows per block of the dominance test


def insertion_costs(to_rows: FloatArray, legs: FloatArray) -> FloatArray:
    """(n,): per row, the least d(a, c) + d(c, b) − d(a, b) over the skeleton's legs.

    ``to_rows`` (L + 2, n): travel from home, each skeleton station in order, and home
    again to every row; ``legs`` (L + 1,): the skeleton's legs (home first)."""
    return np.asarray((to_rows[:-1] + to_rows[1:] - legs[:, None]).min(axis=0), dtype=np.float64)


def undominated(cov: BoolArray, sph: BoolArray, weight: FloatArray) -> BoolArray:
    """(n,) bool: rows no other row dominates — the same sphere set, every feature and no
    more weight (ties: the one first in order of (weight, row) stays)."""
    words = pack_rows(cov)
    _, sphere_set = np.unique(pack_rows(sph), axis=0, return_inverse=True)
    sphere_set = sphere_set.reshape(-1)
    n = cov.shape[0]
    order = np.lexsort((np.arange(n), weight))
    rank = np.empty(n, dtype=np.int64)
    rank[order] = np.arange(n)
    keep = np.ones(n, dtype=bool)
    by_set = np.argsort(sphere_set, kind="stable")
    starts = np.flatnonzero(np.r_[True, np.diff(sphere_set[by_set]) != 0])
    for g0, g1 in zip(starts.tolist(), np.r_[starts[1:], n].tolist(), strict=True):
        group = by_set[g0:g1]              # one sphere set: only these can dominate each other
        for a in range(0, group.size, _BLOCK):     # (block, group) at once: no n × n array
            i = group[a:a + _BLOCK]
            dom = rank[group][None, :] < rank[i][:, None]
            for w in range(words.shape[1]):
                dom &= (words[i, w][:, None] & ~words[group, w][None, :]) == 0
            keep[i] = ~dom.any(axis=1)
    return keep


def guided_set(cov: BoolArray, sph: BoolArray, n_s: int, m: int, weight: FloatArray,
               time_limit_s: float, check: Callable[[], None]) -> IntArray | None:
    """Exactly m rows covering every column of ``cov`` (n, F), N_s-feasible by a spine, of
    least total ``weight`` (n,) found within the node limits: sorted rows, or None."""
    from .methods import spines

    keep = undominated(cov, sph, weight)
    found = spines.covering_spines(cov, sph, n_s)
    if found is None or len(found[0]) > MAX_SPINES:
        return None
    sp, type_of, masks = found
    usable = keep & (sph.sum(axis=1) >= n_s)
    groups: dict[int, list[tuple[int, ...]]] = {}
    for p in sp:
        groups.setdefault(p.union, []).append(p.types)
    best: tuple[float, IntArray] | None = None
    for union in sorted(groups):
        check()
        allowed = np.flatnonzero(usable & ((masks[type_of] & ~np.int64(union)) == 0))
        got = _spine_cover(cov, weight, type_of, allowed, groups[union], m, time_limit_s)
        if got is not None and (best is None or got[0] < best[0] - 1e-9):
            best = got
    return None if best is None else np.sort(best[1])


def _spine_cover(cov: BoolArray, weight: FloatArray, type_of: IntArray, allowed: IntArray,
                 spine_types: list[tuple[int, ...]], m: int, time_limit_s: float
                 ) -> tuple[float, IntArray] | None:
    """min Σ weight x over the ``allowed`` rows: every feature covered, Σ x ≤ m, one spine
    of the union chosen (u_P, Σ u = 1) and ≥ 1 row of each of its types: (value, rows),
    None unless the set found has m rows."""
    from .mip import INF, Mip, csr

    n, q = allowed.size, len(spine_types)
    if n < m or not cov[allowed].any(axis=0).all():
        return None
    mip = Mip(np.concatenate([weight[allowed], np.zeros(q)]), np.zeros(n + q), np.ones(n + q),
              np.ones(n + q, dtype=bool))
    mip.add_bool_rows(np.ascontiguousarray(cov[allowed].T), 1.0, INF)
    types = np.array(sorted({t for p in spine_types for t in p}), dtype=np.int64)
    has = type_of[allowed][None, :] == types[:, None]                         # (T, n)
    holds = np.array([[t in p for p in spine_types] for t in types.tolist()])  # (T, q), few
    pr, pc = np.nonzero(has)                 # Σ_{rows of τ} x − Σ_{spines holding τ} u ≥ 0
    mr, mc = np.nonzero(holds)
    mip.add_rows(np.zeros(types.size), np.full(types.size, INF),
                 *csr(np.concatenate([pr, mr]), np.concatenate([pc, mc + n]),
                      np.concatenate([np.ones(pr.size), -np.ones(mr.size)]), types.size))
    mip.add_triplets(np.zeros(q, dtype=np.int64), n + np.arange(q), np.ones(q), 1, 1.0, 1.0)
    mip.add_triplets(np.zeros(n, dtype=np.int64), np.arange(n), np.ones(n), 1, -INF, float(m))
    mip.h.setOptionValue("mip_max_nodes", max(MIN_NODES, NODES_PER_ROW * n))
    res = mip.solve(time_limit_s)
    if res.status == "interrupted":
        raise KeyboardInterrupt
    if res.x is None:
        return None
    chosen = allowed[res.x[:n] > 0.5]
    if chosen.size != m:
        return None
    return float(weight[chosen].sum()), chosen.astype(np.int64)
