"""The default exact method "chains": exact enumeration when small, else set cover plus
lazy sphere-chain cuts.

Enumeration (:func:`enumerate_exact`, the usual case after pruning): a feature that one
configuration alone covers forces it; every subset of the remaining useful configurations
is then checked at once with numpy (covering by bit words; feasibility by a table over
the sets of distinct sphere sets, since feasibility depends only on those: 2^u entries for
u distinct sets). Bounded by MAX_ENUM_FREE / MAX_ENUM_TYPES (a few ms at most), no MIP.
Unpruned input is pruned first (dominance keeps the optimum). Otherwise, when at most
spines.MAX_SPINES minimal sphere chains ("spines") can cover every feature, one set cover
per spine with the spine's types forced (spines.py: exact, and a far tighter LP than the
cuts below; the harder benchmark family has one spine). Otherwise the MIP below.

No slots. Variables x_i (station), y_i (first station), and one z_W ∈ [0, 1] per cut.
For a sphere set W let In(W) = {i : S(i) ⊆ W} and B(W) = {i : S(i) ⊄ W, |S(i) ∩ W| ≥ N_s}.
If the first station lies in In(W) and some station lies outside it, the chain must
leave W through a station of B(W) (the first station outside In(W) shares ≥ N_s
spheres with the union so far, which is inside W):

    z_W ≥ x_k  ∀k ∉ In(W),     Σ_{i∈B(W)} x_i ≥ z_W + Σ_{i∈In(W)} y_i − 1.

These cuts over all W are exact (a set satisfying them is feasible: take W = the union
of Algorithm 2's closure from the first station). They are added lazily: solve, run
Algorithm 2 on the solution, add the cut of each closure's union, resolve. Each round
adds a new W, so there are at most 2^|S| rounds (|S| ≈ 6: few). Optimality is proven
at once when a greedy incumbent or the set cover meets the set-cover bound. With few
spheres (≤ 64 candidate sets W, e.g. |S| = 6) all cuts go in at once: one MIP round.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ...arrays import FloatArray
from ..bits import bit_count, pack_rows, subset_or
from ..bounds import set_cover
from ..feasibility import closure_unions, first_station, is_feasible
from ..mip import INF, Mip
from . import BoolArray, Deadline, IntArray, MethodResult, register

log = logging.getLogger(__name__)


class ChainModel:
    """The set-cover + start + lazy chain-cut MIP (columns: x 0..N−1, y N..2N−1, z 2N…)."""

    def __init__(self, cov: BoolArray, sph: BoolArray, n_s: int, *,
                 station_cost: FloatArray | None = None, n_stations: int | None = None):
        self.cov, self.sph, self.n_s = cov, sph, n_s
        n = cov.shape[0]
        self.n = n
        self.cuts: list[BoolArray] = []
        self._cut_keys: set[bytes] = set()
        cost = np.ones(n) if station_cost is None else np.asarray(station_cost, dtype=np.float64)
        can_start = sph.sum(axis=1) >= n_s
        upper = np.concatenate([np.where(can_start, 1.0, 0.0), np.where(can_start, 1.0, 0.0)])
        self.mip = Mip(np.concatenate([cost, np.zeros(n)]), np.zeros(2 * n), upper,
                       np.ones(2 * n, dtype=bool))
        self.mip.add_bool_rows(np.ascontiguousarray(cov.T), 1.0, INF)
        r = np.arange(n)
        self.mip.add_triplets(np.zeros(n, dtype=np.int64), n + r, np.ones(n), 1, 1.0, 1.0)
        self.mip.add_triplets(np.concatenate([r, r]), np.concatenate([n + r, r]),
                     np.concatenate([np.ones(n), -np.ones(n)]), n, -INF, 0.0)  # y ≤ x
        if n_stations is not None:
            self.mip.add_triplets(np.zeros(n, dtype=np.int64), r, np.ones(n), 1,
                         float(n_stations), float(n_stations))

    def add_cut(self, w: BoolArray) -> bool:
        """Add the chain cut of sphere set ``w`` (S,) bool; False if it is there already."""
        key = np.packbits(w).tobytes()
        if key in self._cut_keys:
            return False
        self._cut_keys.add(key)
        self.cuts.append(w.copy())
        sph, n, n_s = self.sph, self.n, self.n_s
        zc = self.mip.add_columns(np.zeros(1), np.zeros(1), np.ones(1))   # z_W continuous
        inside = ~(sph & ~w).any(axis=1)
        shared = (sph & w).sum(axis=1)
        bridge = ~inside & (shared >= n_s)
        out = np.flatnonzero(~inside)
        m = out.size
        if m:  # x_k − z_W ≤ 0
            rr = np.arange(m)
            self.mip.add_triplets(np.concatenate([rr, rr]),
                         np.concatenate([out, np.full(m, zc)]),
                         np.concatenate([np.ones(m), -np.ones(m)]), m, -INF, 0.0)
        b = np.flatnonzero(bridge)
        iy = n + np.flatnonzero(inside)
        cols = np.concatenate([b, [zc], iy])
        vals = np.concatenate([np.ones(b.size), [-1.0], -np.ones(iy.size)])
        self.mip.add_triplets(np.zeros(cols.size, dtype=np.int64), cols, vals, 1, -1.0, INF)
        return True

    def start_vector(self, program: IntArray) -> FloatArray | None:
        """A feasible program as a start: x, y (its best first station) and z of each cut."""
        prog = np.asarray(program, dtype=np.int64)
        first = first_station(self.sph[prog], self.n_s)
        if first is None:
            return None
        x = np.zeros(self.n)
        x[prog] = 1.0
        y = np.zeros(self.n)
        y[prog[first]] = 1.0
        z = [float((self.sph[prog] & ~w).any()) for w in self.cuts]
        return np.concatenate([x, y, np.array(z)])


MAX_UPFRONT_CUTS = 64


def all_sphere_sets(sph: BoolArray, n_s: int, *, max_sets: int) -> BoolArray | None:
    """Every proper subset W (≥ n_s spheres) of the spheres some configuration sees, as
    (K, S) bool, or None when there are more than ``max_sets``."""
    seen = np.flatnonzero(sph.any(axis=0))
    k = seen.size
    if k >= 20:
        return None
    codes = np.arange(2**k, dtype=np.int64)
    bits = ((codes[:, None] >> np.arange(k)) & 1).astype(bool)        # (2^k, k)
    size = bits.sum(axis=1)
    keep = (size >= n_s) & (size < k)
    if int(keep.sum()) > max_sets:
        return None
    out = np.zeros((int(keep.sum()), sph.shape[1]), dtype=bool)
    out[:, seen] = bits[keep]
    return out


def solve_chains(cov: BoolArray, sph: BoolArray, n_s: int, *, time_limit_s: float,
                 model: ChainModel | None = None, incumbent: IntArray | None = None,
                 initial_cuts: list[BoolArray] | None = None, max_rounds: int = 10_000
                 ) -> tuple[str, IntArray | None, float, dict[str, Any]]:
    """Run the lazy-cut loop on a model: (status, feasible solution or None, bound, stats)."""
    deadline = Deadline(time_limit_s)
    m = model or ChainModel(cov, sph, n_s)
    for w in initial_cuts or []:
        m.add_cut(w)
    stats: dict[str, Any] = {"rounds": 0, "cuts": 0, "mip_nodes": 0}
    bound = -INF
    for _ in range(max_rounds):
        if incumbent is not None:
            x0 = m.start_vector(incumbent)
            if x0 is not None:
                m.mip.set_start(x0)
        res = m.mip.solve(deadline.left())
        stats["rounds"] += 1
        stats["mip_nodes"] += res.nodes
        if res.status == "infeasible":
            stats["cuts"] = len(m.cuts)
            return "infeasible", None, INF, stats
        bound = max(bound, res.bound) if np.isfinite(res.bound) else bound
        if res.x is None:
            stats["cuts"] = len(m.cuts)
            return res.status if res.status != "optimal" else "time_limit", None, bound, stats
        cand = np.flatnonzero(res.x[:m.n] > 0.5).astype(np.int64)
        if is_feasible(sph[cand], n_s):
            stats["cuts"] = len(m.cuts)
            status = res.status if res.status in ("optimal", "interrupted") else "time_limit"
            return status, cand, bound, stats
        added = sum(m.add_cut(w) for w in closure_unions(sph[cand], n_s))
        if not added:  # cannot happen for an exact MIP solution (each round has a new W)
            log.warning("chain cut loop made no progress; stopping")
            return "time_limit", None, bound, stats
        if res.status != "optimal" or deadline.passed():
            stats["cuts"] = len(m.cuts)
            return ("interrupted" if res.status == "interrupted" else "time_limit"), None, \
                bound, stats
    stats["cuts"] = len(m.cuts)
    return "time_limit", None, bound, stats


# ----------------------------------------------------------------- exact enumeration

MAX_ENUM_FREE = 20      # free configurations after forcing: 2^20 subsets at most
MAX_ENUM_TYPES = 16     # distinct sphere sets: a 2^16 feasibility table at most


def type_set_feasibility(type_bits: NDArray[np.uint64], n_s: int) -> BoolArray:
    """(2^u,) bool: can stations with exactly the sphere sets of mask q be ordered under
    the N_s rule? ``type_bits`` (u,) are the sphere sets as bit masks. A set is feasible
    when some member can be added last to a feasible rest (docs/model.md's rule: ≥ n_s
    spheres shared with the union so far; the first station sees ≥ n_s)."""
    type_bits = np.asarray(type_bits).astype(np.uint64)
    u = type_bits.size
    union = subset_or(type_bits[:, None])[:, 0]
    union[0] = ~np.uint64(0)          # the empty union: a first station needs |S| ≥ n_s
    feas = np.zeros(1 << u, dtype=bool)
    feas[0] = True
    # Sweeps over the bits until nothing changes: each sweep adds members in bit order, so
    # a set whose feasible order needs p additions is found within p sweeps.
    for _ in range(u + 1):
        before = int(feas.sum())
        for b in range(u):
            f = feas.reshape(-1, 2, 1 << b)
            un = union.reshape(-1, 2, 1 << b)[:, 0]
            ok = bit_count(un & type_bits[b]) >= n_s
            f[:, 1] |= f[:, 0] & ok
        if int(feas.sum()) == before:
            break
    return feas


def enumerate_exact(cov: BoolArray, sph: BoolArray, n_s: int) -> tuple[IntArray, dict[str, Any]] | None:
    """The exact optimum by enumeration when the problem is small after forcing, else None.

    Stations that alone cover some feature are forced; every subset of the other useful
    configurations (those covering a feature the forced ones miss, and one bridge per
    new sphere set) is checked at once with numpy: covering, and feasible by a table over
    sets of distinct sphere sets (feasibility depends only on those). Returns the rows of
    an optimal program and stats, or None (too large, or no feasible program: the MIP
    path reports those).
    """
    n, f = cov.shape
    if sph.shape[1] > 64 or n == 0:
        return None
    usable = sph.sum(axis=1) >= n_s
    c_u = cov & usable[:, None]
    counts = c_u.sum(axis=0)
    if (counts == 0).any():
        return None
    forced = np.zeros(n, dtype=bool)
    forced[np.argmax(c_u[:, counts == 1], axis=0)] = True
    residual = ~cov[forced].any(axis=0)
    tb_all = pack_rows(sph)[:, 0]
    types, type_of = np.unique(tb_all, return_inverse=True)
    type_of = type_of.reshape(-1)
    forced_types = np.zeros(types.size, dtype=bool)
    forced_types[type_of[forced]] = True
    coverers = np.flatnonzero(usable & ~forced & c_u[:, residual].any(axis=1))
    bridge = usable & ~forced & ~np.isin(np.arange(n), coverers) & ~forced_types[type_of]
    _, first = np.unique(type_of[bridge], return_index=True)
    bridges = np.flatnonzero(bridge)[first]
    free = np.concatenate([coverers, bridges])
    # only the sphere sets that can occur enter the feasibility table
    used_types = np.unique(type_of[np.concatenate([np.flatnonzero(forced), free])])
    if free.size > MAX_ENUM_FREE or used_types.size > MAX_ENUM_TYPES:
        return None
    local = np.full(types.size, -1, dtype=np.int64)
    local[used_types] = np.arange(used_types.size)
    feas = type_set_feasibility(types[used_types], n_s)
    one = np.uint64(1)
    forced_mask = np.bitwise_or.reduce(one << local[type_of[forced]].astype(np.uint64)) \
        if forced.any() else np.uint64(0)
    free_types = (one << local[type_of[free]].astype(np.uint64))[:, None]
    cover_words = pack_rows(cov[free][:, residual])
    full = pack_rows(np.ones((1, int(residual.sum())), dtype=bool))[0]
    covered = (subset_or(cover_words) == full[None]).all(axis=1)
    tmask = (subset_or(free_types)[:, 0] | forced_mask).astype(np.int64)
    size = bit_count(np.arange(1 << free.size, dtype=np.uint64)).astype(np.int64)
    valid = covered & feas[tmask]
    if not valid.any():
        return None
    best = int(np.argmin(np.where(valid, size, n + 1)))
    m = int(size[best])
    chosen = np.sort(np.concatenate([np.flatnonzero(forced),
                                     free[(best >> np.arange(free.size)) & 1 == 1]]))
    # covers smaller than the optimum that the N_s rule excludes (the chain cuts' work)
    cut = int((covered & (size < m)).sum())
    return chosen.astype(np.int64), {"forced": int(forced.sum()), "free": int(free.size),
                                     "types": int(used_types.size), "cuts": cut, "rounds": 0}


@register("chains")
def chains(coverage: BoolArray, spheres: BoolArray, n_s: int, *,
           time_limit_s: float = 300.0, cover: Any = None,
           incumbent: IntArray | None = None,
           progress: Callable[[int, int], None] | None = None) -> MethodResult:
    """Minimal station count: cheap proofs from a given cover/incumbent, else enumeration
    when small, else set cover + sphere-chain cuts (see the module text)."""
    cov = np.asarray(coverage, dtype=bool)
    sph = np.asarray(spheres, dtype=bool)
    deadline = Deadline(time_limit_s)
    n, f = cov.shape
    if f == 0:
        return MethodResult(np.zeros(0, dtype=np.int64), 0, 0, True, "optimal")
    best = None if incumbent is None else np.sort(np.asarray(incumbent, dtype=np.int64))
    stats: dict[str, Any] = {"rounds": 0, "cuts": 0}
    # cheap proofs from what the caller already has (an incumbent is checked against the
    # set-cover bound, as the flow computes that bound anyway)
    if best is not None and cover is None:
        cover = set_cover(cov, time_limit_s=deadline.left())
    if cover is not None:
        stats["set_cover_bound"] = cover.bound_int
        if best is not None and len(best) <= cover.bound_int:
            stats["proof"] = "incumbent meets the set-cover bound"
            return MethodResult(best, len(best), cover.bound_int, True, "optimal", stats)
        if cover.proven and len(cover.chosen) and is_feasible(sph[cover.chosen], n_s):
            stats["proof"] = "the set cover is feasible under the N_s rule"
            return MethodResult(np.sort(cover.chosen), len(cover.chosen), len(cover.chosen),
                                True, "optimal", stats)
    # small after forcing (the usual pruned case): exact enumeration, no MIP at all
    exact = enumerate_exact(cov, sph, n_s)
    if exact is None and n > MAX_ENUM_FREE:
        # unpruned input: dominance pruning keeps the optimum (docs/model.md step 2)
        from ..reduce import reduce

        prob = reduce(cov, sph)
        if prob.n_conf < n and not len(prob.uncoverable):
            exact = enumerate_exact(prob.coverage, prob.spheres, n_s)
            if exact is not None:
                exact = (np.sort(prob.conf_index[exact[0]]).astype(np.int64),
                         {**exact[1], "pruned_to": prob.n_conf})
    if exact is not None:
        chosen, st = exact
        stats.update(st)
        stats["proof"] = "enumeration of every covering subset"
        return MethodResult(chosen, len(chosen), len(chosen), True, "optimal", stats)
    if best is None:
        # a first program at once (the MIP below starts from it and only improves it)
        from . import greedy_program

        best = greedy_program(cov, sph, n_s)
        if best is not None:
            stats["greedy_stations"] = int(len(best))
    init: list[BoolArray] = []
    lb = 0
    if cover is not None:      # the caller's bound (else the chain MIP below holds the set cover)
        lb = cover.bound_int
        stats["set_cover_bound"] = lb
        if cover.proven and len(cover.chosen) and is_feasible(sph[cover.chosen], n_s):
            stats["proof"] = "the set cover is feasible under the N_s rule"
            return MethodResult(np.sort(cover.chosen), len(cover.chosen), len(cover.chosen), True,
                                "optimal", stats)
        if best is not None and len(best) <= lb:
            stats["proof"] = "incumbent meets the set-cover bound"
            return MethodResult(best, len(best), lb, True, "optimal", stats)
        init = list(closure_unions(sph[cover.chosen], n_s)) if len(cover.chosen) else []
    spun = _by_spines(cov, sph, n_s, deadline, best, lb, stats)
    if spun is not None:
        return spun
    every = all_sphere_sets(sph, n_s, max_sets=MAX_UPFRONT_CUTS)
    if every is not None:  # few spheres: all cuts at once, one MIP round
        init = list(every)
    stats["upfront_cuts"] = every is not None
    status, sol, bound, st = solve_chains(cov, sph, n_s, time_limit_s=deadline.left(),
                                          incumbent=best, initial_cuts=init)
    stats.update(st)
    if sol is not None and (best is None or len(sol) <= len(best)):
        best = np.sort(sol)
    lower = max(lb, int(np.ceil(bound - 1e-6)) if np.isfinite(bound) else lb)
    if status == "infeasible":
        return MethodResult(np.zeros(0, dtype=np.int64), -1, lower, False, "infeasible", stats)
    if best is None:
        return MethodResult(np.zeros(0, dtype=np.int64), -1, lower, False, status, stats)
    proven = status == "optimal" or lower >= len(best)
    stats["proof"] = "MIP optimal with chain cuts" if proven else "none"
    return MethodResult(best, len(best), len(best) if proven else min(lower, len(best)), proven,
                        "optimal" if proven else status, stats)


def _by_spines(cov: BoolArray, sph: BoolArray, n_s: int, deadline: Deadline,
               best: IntArray | None, lb: int, stats: dict[str, Any]) -> MethodResult | None:
    """The spine decomposition (methods/spines.py) when there are few covering spines,
    else None (the chain-cut MIP then)."""
    from . import spines

    found = spines.covering_spines(cov, sph, n_s)
    if found is None or len(found[0]) > spines.MAX_SPINES:
        stats["spines"] = None if found is None else len(found[0])
        return None
    res = spines.solve_spines(cov, sph, n_s, found, time_limit_s=deadline.left(), incumbent=best)
    stats.update(res.stats)
    if res.chosen is None:
        if not found[0]:
            return MethodResult(np.zeros(0, dtype=np.int64), -1, lb, False, "infeasible", stats)
        return MethodResult(np.zeros(0, dtype=np.int64), -1, max(lb, res.bound), False,
                            res.status, stats)
    chosen = res.chosen
    lower = max(lb, res.bound)
    proven = lower >= len(chosen)
    stats["proof"] = "set cover per minimal sphere chain" if proven else "none"
    return MethodResult(chosen, len(chosen), len(chosen) if proven else min(lower, len(chosen)),
                        proven, "optimal" if proven else res.status, stats)
