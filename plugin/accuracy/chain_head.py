"""Re-rooting a budgeted ``chain`` program: a head of stations built for the features the greedy
repair left over, the program's own stations after it, then the repair again and a pruning pass.

Why: under ``chain`` only the first station is registered on its own readings alone; a later
one is registered on the sphere estimates the stations before it left, and inherits their
errors. A feature whose u95 is within its target only at a few configurations, and there by
a fraction of a per cent as the first station, is met later in the chain only once the
sphere estimates are nearly exact. Features whose first-station witnesses (the
configurations where a first station meets them) share no configuration cannot all be met
by the first station; the others are met by a later station after stations that see many
spheres (each adds an estimate of every sphere it sees, and the estimates' errors average
out), placed before the program's own stations.

:func:`reroot` builds, from each of a few roots (the failing features' best first-station
configurations, the tightest first), a head greedily (:func:`build_head`): at each position
the witness configuration that, registered on the state the head leaves, meets the most
failing features; when none meets one, the station seeing the most spheres (of the
HEAD_HEAVY with the smallest sphere variances) after which the failing features' best
witnesses come closest to their targets (a two-step look-ahead, every (station, witness)
pair at once). The program's stations follow in their order; the repair
(:func:`~.budget_repair._greedy`) and :func:`prune` (drop stations whose features stay met
without them) finish it. The best program by (features failing, stations) is kept; the
original one when none is better. Effort: HEAD_WORK_PER_PAIR × (covered pairs), at least
HEAD_MIN_WORK, (station, feature) evaluations over the whole plan beyond the repair's own
limit, counted like the
repair's (``prob.work``); deterministic (no clock, ties to the first in a fixed order).
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import numpy as np

from ..arrays import BoolArray, FloatArray, IntArray
from ..solve.sequence import orders_feasible
from .budget_assess import _pair_u95, _Problem
from .budget_floor import _pair_figures, first_station_registration
from .registration import _initial_state, _State, _station, _take, kept_prefix_states

log = logging.getLogger(__name__)

#: roots tried (the failing features' best first-station configurations, tightest first)
HEAD_ROOTS = 3
#: witness configurations per failing feature considered at each head position (best first figure)
HEAD_PER_FEATURE = 12
#: witness configurations considered at each head position, at most (bounds the look-ahead's batch)
HEAD_WITNESSES = 96
#: stations seeing the most spheres considered for a look-ahead step (smallest sphere variances)
HEAD_HEAVY = 24
#: the re-rooting's effort over a plan beyond the repair's limit: (station, feature) evaluations
#: per covered pair
HEAD_WORK_PER_PAIR = 2
#: and at least this many (a small cell's trials are cheap; its pairs would allow next to none)
HEAD_MIN_WORK = 200_000
#: the second head of a root: a look-ahead step takes one of the program's own stations (moved,
#: no station added) when it brings the witnesses as close as the best other one within this
#: factor (excess summed)
OWN_FACTOR = 1.5

Greedy = Callable[[_Problem, IntArray, BoolArray, int | None], IntArray]


def _repeat(st: _State, b: int) -> _State:
    return _State(np.repeat(st.p, b, 0), np.repeat(st.sum_w, b, 0), np.repeat(st.known, b, 0),
                  np.repeat(st.bad, b, 0))


def _after(prob: _Problem, st: _State, confs: IntArray, t: int) -> _State:
    """The states (batch B) after each of ``confs`` (B,) is measured at position ``t`` on the
    state ``st`` (batch 1)."""
    js, cov = prob.padded(np.asarray(confs, dtype=np.int64))
    valid = js >= 0
    out = _repeat(st, len(confs))
    _station(out, prob.centres, t, np.where(valid, js, 0), valid, np.where(valid[..., None, None], cov, 0.0),
             products=True)
    return out


def _figures(prob: _Problem, st: _State, confs: IntArray, feats: IntArray, allowed: BoolArray) -> FloatArray:
    """(B, f) linearised u95 of features ``feats`` measured by a later station at ``confs[b]``
    registered on state b of ``st`` (batch B); +inf where not allowed or ill-conditioned."""
    confs = np.asarray(confs, dtype=np.int64)
    js, cov = prob.padded(confs)
    valid = js >= 0
    cov6, cen, _c, broken, *_ = _station(st, prob.centres, 1, np.where(valid, js, 0), valid,
                                         np.where(valid[..., None, None], cov, 0.0), update=False,
                                         products=True)
    mask = np.zeros(allowed.shape[1], dtype=bool)
    mask[feats] = True
    ok = np.flatnonzero(~broken)
    s, f, u = _pair_u95(prob.cache, confs[ok], cov6[ok], cen[ok], allowed, mask)
    prob.work += u.size
    out = np.full((len(confs), allowed.shape[1]), np.inf)
    out[ok[s], f] = u
    return out[:, feats]


def first_figures(prob: _Problem, allowed: BoolArray, feats: IntArray) -> FloatArray:
    """(N, f) u95 of features ``feats`` measured by a first station at every configuration
    (the same in every program); +inf where not allowed or the floor is over the target."""
    pairs = np.zeros_like(allowed)
    pairs[:, feats] = allowed[:, feats] & (prob.lower[:, feats] <= prob.budget[feats][None])
    reg = first_station_registration(prob.cell, prob.inst, prob.conf, prob.vis.spheres,
                                     prob.cell.registration, np.asarray(pairs.any(axis=1), dtype=bool))
    return _pair_figures(prob.cell, prob.inst, prob.conf, pairs, [reg])[0][:, feats]


def _next_ok(prob: _Problem, union: BoolArray, head: list[int], cands: IntArray) -> IntArray:
    """The candidates not in the head that keep the N_s rule after it."""
    ok = ((prob.vis.spheres[cands] & union[None]).sum(axis=1) >= prob.cell.n_s) & ~np.isin(cands, head)
    return cands[ok]


def _heavy(prob: _Problem, union: BoolArray, head: list[int]) -> IntArray:
    """The HEAD_HEAVY configurations that may come next seeing the most spheres, smallest total
    sphere variance first."""
    every = _next_ok(prob, union, head, np.arange(len(prob.vis.spheres), dtype=np.int64))
    if every.size == 0:
        return every
    n = prob.vis.spheres[every].sum(axis=1)
    top = every[n == n.max()]
    js, cov = prob.padded(top)
    var = np.where(js >= 0, np.einsum("bqii->bq", cov), 0.0).sum(axis=1)
    return top[np.argsort(var, kind="stable")[:HEAD_HEAVY]]


def _witnesses(first: FloatArray, tgt: FloatArray, k: int) -> IntArray:
    """Each feature's ``k`` best first-station configurations (finite), the tightest features
    (best first figure / target largest) first, without repeats, at most HEAD_WITNESSES."""
    best = np.argsort(first, axis=0, kind="stable")[:k]                              # (k, f)
    fin = np.isfinite(np.take_along_axis(first, best, axis=0))
    by_tight = np.argsort(-(first.min(axis=0, initial=np.inf) / np.maximum(tgt, 1e-300)), kind="stable")
    every = best[:, by_tight].T.reshape(-1)[fin[:, by_tight].T.reshape(-1)]
    _, at = np.unique(every, return_index=True)
    return every[np.sort(at)][:HEAD_WITNESSES].astype(np.int64)


def build_head(prob: _Problem, allowed: BoolArray, feats: IntArray, first: FloatArray, root: int,
               max_len: int, work_end: int, own: IntArray,
               own_factor: float = 0.0) -> tuple[list[int], BoolArray, list[int]]:
    """A head rooted at configuration ``root`` for the features ``feats`` (their first-station
    figures ``first`` (N, f)), greedily (module docstring), at most ``max_len`` stations, until
    every one is met or ``prob.work`` reaches ``work_end``. A look-ahead step weighs the
    program's own stations ``own`` too, and with ``own_factor`` > 0 takes the best of them
    when it reaches as many witnesses with a summed excess within that factor of the best
    station's (fewer stations added). Returns the head, which it meets, and the
    head's lengths after which a feature was met (its shorter heads worth trying: the greedy
    head of a given length is its prefix)."""
    tgt = prob.budget[feats]
    cal = prob.cell.registration.calibration_mm(prob.cell.sphere_names)
    st = _after(prob, _initial_state(1, len(prob.centres), cal), np.array([root]), 0)
    head, union = [int(root)], prob.vis.spheres[root].copy()
    met = first[root] <= tgt
    cuts = [1] if met.any() else []
    k = min(HEAD_PER_FEATURE, len(first))
    while not met.all() and len(head) < max_len and prob.work < work_end:
        rem = np.flatnonzero(~met)
        wit = _next_ok(prob, union, head, _witnesses(first[:, rem], tgt[rem], k))
        if wit.size == 0:
            break
        fw = _figures(prob, _repeat(st, len(wit)), wit, feats[rem], allowed)
        ok = fw <= tgt[rem]
        if ok.any():  # a witness meets some: the one meeting most, then least excess
            exc = np.maximum(fw - tgt[rem], 0.0).sum(axis=1)
            j = int(np.lexsort((np.arange(len(wit)), exc, -ok.sum(axis=1)))[0])
            c, nxt = int(wit[j]), _after(prob, st, wit[[j]], len(head))
            met[rem[ok[j]]] = True
            cuts.append(len(head) + 1)
        else:  # look ahead: the station after which the witnesses come closest
            hv = _heavy(prob, union, head)
            mine = _next_ok(prob, union, head, own[~np.isin(own, hv)])
            hv = np.concatenate([hv, mine])
            if hv.size == 0:
                break
            sts = _after(prob, st, hv, len(head))
            big = _State(np.repeat(sts.p, len(wit), 0), np.repeat(sts.sum_w, len(wit), 0),
                         np.repeat(sts.known, len(wit), 0), np.repeat(sts.bad, len(wit), 0))
            fhw = _figures(prob, big, np.tile(wit, len(hv)), feats[rem], allowed).reshape(
                len(hv), len(wit), len(rem))
            reach = (fhw <= tgt[rem]).any(axis=1).sum(axis=1)
            pot = np.maximum(fhw.min(axis=1) - tgt[rem], 0.0).sum(axis=1)
            rank = np.lexsort((np.arange(len(hv)), pot, -reach))
            j = int(rank[0])
            # the program's own station (no station added) when it does nearly as well
            o = rank[np.isin(hv[rank], own)]
            if o.size and reach[o[0]] >= reach[j] and pot[o[0]] <= own_factor * pot[j]:
                j = int(o[0])
            c, nxt = int(hv[j]), _take(sts, np.array([j]))
        head.append(c)
        union |= prob.vis.spheres[c]
        st = nxt
    return head, met, cuts


def _failing(prob: _Problem, order: IntArray, allowed: BoolArray) -> tuple[BoolArray, float]:
    """The features failing in ``order`` and their total excess (mm)."""
    best = prob.evaluate(order, allowed)[1]
    fail = prob.failing(best)
    return fail, float(np.where(fail, best - prob.budget, 0.0).sum())


def prune(prob: _Problem, order: IntArray, allowed: BoolArray, work_end: int) -> IntArray:
    """Drop stations, one at a time, while no feature becomes failing or unmeasured: each
    step evaluates every N_s-feasible program with one station removed (the shared prefix
    copied) and keeps the one with the fewest failing, then least excess, then the most room
    left (the smallest largest u95 / target of the features met; ties: the first)."""
    order = np.asarray(order, dtype=np.int64)
    u95 = prob.u95(order[None], allowed)[0]
    best = u95.min(axis=0, initial=np.inf)
    states = prob.prefix_states(order) if prob.cell.registration.strategy == "chain" else None
    while len(order) > 1 and prob.work < work_end:
        fail0, seen0 = prob.failing(best), np.isfinite(best)
        m = len(order)
        trials = np.array([np.delete(order, t) for t in range(m)], dtype=np.int64)
        at = np.arange(m)
        ok = orders_feasible(trials, prob.masks, prob.cell.n_s)
        trials, at = trials[ok], at[ok]
        if len(trials) == 0:
            break
        kept: list[_State] = []
        rows = prob.u95(trials, allowed, base=u95, first=at, states=states, after=kept)
        got = rows.min(axis=1, initial=np.inf)
        fail = prob.failing(got)
        keep = ~(fail & ~fail0[None]).any(axis=1) & ~(seen0[None] & ~np.isfinite(got)).any(axis=1)
        if not keep.any():
            break
        counts, excess = prob.score(got)
        # then the removal leaving the held features the most room (smallest worst u95 / target)
        held = prob.seen & ~prob.exempt & ~fail0 & np.isfinite(prob.budget)
        ratio = got / np.maximum(prob.budget, 1e-300)[None]
        tight = np.where(held[None], ratio, 0.0).max(axis=1, initial=0.0)
        cand = np.flatnonzero(keep)
        j = int(cand[np.lexsort((cand, tight[cand], excess[cand], counts[cand]))[0]])
        order, u95, best = trials[j], rows[j], got[j]
        states = kept_prefix_states(states, kept, j) if states is not None else None
    return order


def reroot(prob: _Problem, order: IntArray, allowed: BoolArray, greedy: Greedy) -> IntArray:
    """``chain``: the best of ``order`` and its re-rooted programs (module docstring) by
    (features failing, stations, excess), a re-rooted one kept only when it fails fewer and no
    feature ``order`` meets; ``order`` itself when no feature fails or none is better. The roots
    are tried in turn, each with a head of fresh stations and one preferring the program's own
    (:func:`build_head`); each head whole, then (while some feature still fails) cut after each
    feature it met (shorter), while this call's effort lasts."""
    order = np.asarray(order, dtype=np.int64)
    fail, excess = _failing(prob, order, allowed)
    if prob.cell.registration.strategy != "chain" or not fail.any():
        return order
    # over the whole plan (every round's call): this much beyond the repair's own limit
    work_end = prob.work_limit + max(HEAD_WORK_PER_PAIR * int(prob.vis.coverage.sum()), HEAD_MIN_WORK)
    if prob.work >= work_end:
        return order
    feats = np.flatnonzero(fail)
    first = first_figures(prob, allowed, feats)
    low = first.min(axis=0, initial=np.inf)
    slack = low / np.maximum(prob.budget[feats], 1e-300)
    usable = np.flatnonzero(np.isfinite(low) & (low <= prob.budget[feats]))
    roots = np.argmin(first[:, usable[np.argsort(-slack[usable], kind="stable")]], axis=0)
    _, at = np.unique(roots, return_index=True)
    roots = roots[np.sort(at)][:HEAD_ROOTS]
    best, best_key = order, (int(fail.sum()), len(order), excess)
    for root in (int(r) for r in roots):
        if prob.work >= work_end or best_key[0] == 0:
            break  # a later root wins only with no feature failing and fewer stations: not sought
        heads = [build_head(prob, allowed, feats, first, root, len(order), work_end, order, f)
                 for f in (0.0, OWN_FACTOR)]
        # both heads whole first, then each cut after a feature it met, the longest (most met) first
        trials = [(f, h, len(h)) for f, (h, _, _) in zip((0.0, OWN_FACTOR), heads, strict=True)] + \
            [(f, h, cut) for f, (h, _, cuts) in zip((0.0, OWN_FACTOR), heads, strict=True)
             for cut in sorted(set(cuts) - {len(h)}, reverse=True)]
        for i, (factor, head, cut) in enumerate(trials):
            if prob.work >= work_end or (best_key[0] == 0 and i >= 2):
                break  # every feature met: only the other whole head is tried, for fewer stations
            stop = best_key[1] if best_key[0] == 0 else None  # then only fewer stations can win
            got = _finish(prob, head[:cut], order, allowed, greedy, work_end, stop)
            if got is None:
                continue
            prog, now, now_excess = got
            key = (int(now.sum()), len(prog), now_excess)
            log.info("re-rooted at configuration %d (own factor %g): head of %d stations, %d stations, %d "
                     "failing (before %d, %d)", root, factor, cut, key[1], key[0], best_key[0], best_key[1])
            if key < best_key and not (now & ~fail).any():
                best, best_key = prog, key
    return best


def _finish(prob: _Problem, head: list[int], order: IntArray, allowed: BoolArray, greedy: Greedy,
            work_end: int, stop_at: int | None) -> tuple[IntArray, BoolArray, float] | None:
    """The head, then ``order``'s other stations in their order, repaired (``greedy``, this
    call's effort) and pruned: the program, its failing features and their excess; None when
    that order breaks the N_s rule."""
    prog = np.array(head + [int(c) for c in order if int(c) not in head], dtype=np.int64)
    if not orders_feasible(prog[None], prob.masks, prob.cell.n_s)[0]:
        return None
    limit = prob.work_limit
    prob.work_limit = max(limit, work_end)  # the repair of a re-rooted program: this call's effort
    try:
        prog = greedy(prob, prog, allowed, stop_at)
    finally:
        prob.work_limit = limit
    prog = prune(prob, prog, allowed, work_end)
    now, excess = _failing(prob, prog, allowed)
    return prog, now, excess
