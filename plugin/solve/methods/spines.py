"""The N_s rule as a few set covers: one per minimal sphere chain ("spine").

Feasibility depends only on the distinct sphere sets ("types") of the stations. Run
Algorithm 2 on a feasible program from its first station and keep the stations that add
a sphere to the union: that is a *spine* P, types t_1 … t_p with |t_k| ≥ N_s, each sharing
≥ N_s spheres with t_1 ∪ … ∪ t_{k−1} and adding at least one; its union U(P) is the
program's. Conversely a station set that holds a station of every type of a spine P and
otherwise only stations with ≥ N_s spheres inside U(P) is feasible: after the spine's
stations every other one shares all its spheres with the union. Hence

    optimum = min over spines P of   min Σ_i x_i
              s.t. Σ_{i∈C_F(k)} x_i ≥ 1 ∀k,   Σ_{i of type τ} x_i ≥ 1 ∀τ ∈ P,
                   x_i = 0 unless S(i) ⊆ U(P) and |S(i)| ≥ N_s,

and only spines minimal by inclusion among those of the same union are needed (a larger
one only adds rows). A spine adds a sphere at each step, so it has at most
|S| − N_s + 1 types. Each such problem is a set cover with |P| extra rows: its LP
relaxation is the set cover's with the spine forced, tighter than the chain cuts' (whose
z_W columns the LP sets fractionally): 29.09 against 28.86 on the harder benchmark
family's first instance (the plain set cover's: 28.84), where HiGHS then proves the
optimum that the chain-cut MIP did not reach in 300 s.

:func:`spines` enumerates the minimal spines breadth-first (an extension of a non-minimal
spine is never minimal, so those are not extended), bounded by a count of states
(``max_states``, work, not time). :func:`solve_spines` drops the spines whose allowed
configurations cannot cover every feature, orders the rest by LP bound, and solves them
one after the other, each from the best program so far when that is a point of its model
(a cutoff row Σ x ≤ best − 1 instead was measured slower: 200 s of CPU without closing
the bound, against 79 s to the proof without it): a
spine whose LP bound reaches the best is closed without a MIP. The proven lower bound is
the least over the spines of what each proved.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ...arrays import BoolArray, IntArray
from ..bits import bit_count, pack_rows
from ..feasibility import distinct_rows, is_feasible
from ..mip import INF, Mip
from . import Deadline

log = logging.getLogger(__name__)

MAX_SPINE_STATES = 20_000   # spines looked at during enumeration (each one vector op)
MAX_SPINES = 12             # covering spines solved one by one; more: the chain-cut MIP


@dataclass
class Spine:
    """A minimal spine: its types (rows of the distinct sphere sets) and their union."""

    types: tuple[int, ...]
    union: int                      # bit mask over the spheres (bit j: sphere j)


def type_masks(types: BoolArray) -> IntArray:
    """(u, S ≤ 63) bool sphere sets → (u,) int64 bit masks (bit j: sphere j)."""
    t = np.asarray(types, dtype=bool)
    return (t.astype(np.int64) << np.arange(t.shape[1], dtype=np.int64)).sum(axis=1)


def spines(types: BoolArray, n_s: int, *, max_states: int = MAX_SPINE_STATES
           ) -> list[Spine] | None:
    """Every minimal spine over the distinct sphere sets ``types`` (u, S), or None when
    there are more than ``max_states`` (or more than 62 spheres)."""
    t = np.asarray(types, dtype=bool)
    if t.shape[1] > 62:
        return None
    masks = type_masks(t)
    words = masks.astype(np.uint64)
    usable = t.sum(axis=1) >= n_s
    minimal: dict[int, list[int]] = {}          # union → minimal spines (type bit sets)
    out: list[Spine] = []
    level = [(1 << int(k), int(masks[k])) for k in np.flatnonzero(usable)]
    seen = {p for p, _ in level}
    states = len(level)
    while level:
        nxt: list[tuple[int, int]] = []
        for p, union in level:
            if any(q & p == q for q in minimal.get(union, ())):
                continue                        # a smaller spine has this union: not minimal
            minimal.setdefault(union, []).append(p)
            out.append(Spine(tuple(k for k in range(t.shape[0]) if p >> k & 1), union))
            u64 = np.uint64(union)
            grow = usable & (bit_count(words & u64) >= n_s) & ((words & ~u64) != 0)
            for k in np.flatnonzero(grow):
                q = p | 1 << int(k)
                if q not in seen:
                    seen.add(q)
                    nxt.append((q, union | int(masks[k])))
        states += len(nxt)
        if states > max_states:
            return None
        level = nxt
    return out


@dataclass
class SpineResult:
    """The best program over the spines (rows, or None), the proven lower bound and stats."""

    chosen: IntArray | None
    bound: int
    proven: bool
    status: str                     # "optimal", "time_limit" or "interrupted"
    stats: dict[str, Any] = field(default_factory=dict)


def covering_spines(cov: BoolArray, sph: BoolArray, n_s: int, *,
                    max_states: int = MAX_SPINE_STATES
                    ) -> tuple[list[Spine], IntArray, IntArray] | None:
    """The minimal spines whose allowed configurations cover every feature, with the type
    of each configuration (n,) and each type's mask (u,); None if enumeration is too big."""
    uniq, type_of = distinct_rows(sph)
    sp = spines(uniq, n_s, max_states=max_states)
    if sp is None:
        return None
    masks = type_masks(uniq)
    usable = uniq.sum(axis=1) >= n_s
    words = pack_rows(np.ascontiguousarray(cov.T))     # (F, W): configurations per feature
    keep: list[Spine] = []
    for s in sp:                                       # few spines (≤ max_states)
        ok_type = usable & ((masks & ~np.int64(s.union)) == 0)
        allowed = pack_rows(ok_type[type_of][None])[0]
        if ((words & allowed[None]) != 0).any(axis=1).all():
            keep.append(s)
    return keep, type_of, masks


def _spine_mip(cov: BoolArray, type_of: IntArray, allowed: IntArray, spine: Spine,
               integer: bool) -> Mip:
    n = allowed.size
    mip = Mip(np.ones(n), np.zeros(n), np.ones(n), np.ones(n, dtype=bool) if integer else None)
    mip.add_bool_rows(np.ascontiguousarray(cov[allowed].T), 1.0, INF)
    mip.add_bool_rows(type_of[allowed][None, :] == np.array(spine.types)[:, None], 1.0, INF)
    return mip


def _start(mip: Mip, allowed: IntArray, type_of: IntArray, spine: Spine,
           best: IntArray | None) -> None:
    """The best program as the MIP's start when it is a point of this spine's model."""
    if best is None or not np.isin(best, allowed).all() or \
            not np.isin(np.array(spine.types), type_of[best]).all():
        return
    x = np.zeros(allowed.size)
    x[np.searchsorted(allowed, best)] = 1.0
    mip.set_start(x)


def solve_spines(cov: BoolArray, sph: BoolArray, n_s: int, found: tuple[list[Spine], IntArray, IntArray],
                 *, time_limit_s: float, incumbent: IntArray | None = None) -> SpineResult:
    """The optimum over the covering spines ``found`` (from :func:`covering_spines`).

    Each spine's set cover starts from the best program so far when it can; what it
    proves (its optimum, else its MIP or LP bound when the time runs out) enters the least
    bound over the spines.
    """
    deadline = Deadline(time_limit_s)
    sp, type_of, masks = found
    best = None if incumbent is None else np.sort(np.asarray(incumbent, dtype=np.int64))
    stats: dict[str, Any] = {"spines": len(sp), "spine_mips": 0, "mip_nodes": 0}
    if not sp:
        return SpineResult(best, INF_BOUND, best is not None, "optimal", stats)
    usable = sph.sum(axis=1) >= n_s
    allowed_of = [np.flatnonzero(usable & ((masks[type_of] & ~np.int64(s.union)) == 0)) for s in sp]
    lps = [0.0] * len(sp)
    if len(sp) > 1:                      # the order and the fallback bound of each spine
        for k, s in enumerate(sp):
            res = _spine_mip(cov, type_of, allowed_of[k], s, False).solve(deadline.left())
            lps[k] = res.value if res.status == "optimal" else 0.0
    proved = [math.ceil(v - 1e-6) for v in lps]
    status = "optimal"
    for k in sorted(range(len(sp)), key=lambda j: (lps[j], j)):
        if best is not None and proved[k] >= len(best):
            continue                     # closed by its LP bound
        if deadline.passed():
            break
        mip = _spine_mip(cov, type_of, allowed_of[k], sp[k], True)
        _start(mip, allowed_of[k], type_of, sp[k], best)
        res = mip.solve(deadline.left())
        stats["spine_mips"] += 1
        stats["mip_nodes"] += res.nodes
        if res.status == "infeasible":   # cannot happen: a covering spine has a program
            proved[k] = INF_BOUND
            continue
        if np.isfinite(res.bound):
            proved[k] = max(proved[k], math.ceil(res.bound - 1e-6))
        if res.x is not None:
            cand = np.sort(allowed_of[k][res.x > 0.5]).astype(np.int64)
            if cov[cand].any(axis=0).all() and is_feasible(sph[cand], n_s) and \
                    (best is None or cand.size < best.size):
                best = cand
            elif not is_feasible(sph[cand], n_s):    # cannot happen (see the module text)
                log.error("spine %s gave an infeasible station set; ignored", sp[k].types)
        if res.status == "optimal":
            proved[k] = max(proved[k], math.ceil(res.value - 1e-6))
        if res.status == "interrupted":
            status = "interrupted"
            break
    bound = min(proved) if proved else INF_BOUND
    if best is not None:
        bound = min(bound, len(best))
    stats["spine_bounds"] = proved
    proven = best is not None and bound >= len(best)
    if not proven and status == "optimal":
        status = "time_limit"
    return SpineResult(best, int(bound), proven, status, stats)


INF_BOUND = 1 << 30      # "no program at all": the bound of an empty spine list
