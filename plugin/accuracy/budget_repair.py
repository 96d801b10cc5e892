"""Repairing a budgeted program by greedy station insertions: the candidate configurations, the
cheap screening of insertions, the exact evaluation of the best few, within a counted work limit.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from ..arrays import BoolArray, FloatArray, IntArray
from ..solve.sequence import orders_feasible
from .budget_assess import _pair_u95, _Problem
from .chain_head import reroot
from .registration import chain_inserted, kept_prefix_states

log = logging.getLogger(__name__)


#: candidate configurations screened per repair step: each failing feature's best few
#: (smallest floor among its allowed ones), the tightest features first, up to this many
SCREEN_CANDIDATES = 64
#: configurations per failing feature among the screened candidates
PER_FEATURE = 3
#: screened insertions evaluated exactly (every station, every feature) per repair step
EXACT_PER_STEP = 8


def _candidates(prob: _Problem, allowed: BoolArray, fail: BoolArray, order: IntArray) -> IntArray:
    """Configurations (not in ``order``) worth screening for insertion, in a fixed order:
    each failing feature's PER_FEATURE best ones by floor (the features closest to their
    floor first), the best for the failing features together, and the ones seeing the most
    spheres (registration); at most SCREEN_CANDIDATES."""
    low = np.where(allowed[:, fail], prob.lower[:, fail], np.inf)                    # (N, f)
    low[order] = np.inf
    k = min(PER_FEATURE, low.shape[0])
    own = np.argsort(low, axis=0, kind="stable")[:k]                                # (k, f)
    val = np.take_along_axis(low, own, axis=0)
    slack = val[0] / np.maximum(prob.budget[fail], 1e-300)     # floor / target: the tight ones first
    by_tight = np.argsort(slack, kind="stable")
    pick = own[:, by_tight].T.reshape(-1)[np.isfinite(val[:, by_tight].T.reshape(-1))]
    score = low.min(axis=1) if low.shape[1] else np.full(low.shape[0], np.inf)
    by_feature = np.argsort(score, kind="stable")[:PER_FEATURE * 2]
    spheres = np.where(np.isin(np.arange(len(prob.conf)), order), -1, prob.vis.spheres.sum(axis=1))
    by_spheres = np.argsort(-spheres, kind="stable")[:PER_FEATURE * 2]
    every = np.concatenate([pick, by_feature[np.isfinite(score[by_feature])],
                            by_spheres[spheres[by_spheres] > 0]])
    _, first = np.unique(every, return_index=True)
    return every[np.sort(first)][:SCREEN_CANDIDATES].astype(np.int64)


def _insertions(prob: _Problem, order: IntArray, cands: IntArray) -> tuple[IntArray, IntArray, IntArray]:
    """Every N_s-feasible program ``order`` with one of ``cands`` inserted (any position),
    in (candidate, position) order: the programs (K, m + 1), their candidate and position."""
    m = len(order)
    pos = np.arange(m + 1)
    t = np.arange(m + 1)
    src = np.where(t[None] < pos[:, None], t[None], t[None] - 1)                      # (m+1, m+1)
    base = np.concatenate([order, [0]])[np.where(src >= 0, src, m)]
    trials = np.where(t[None, None] == pos[None, :, None], cands[:, None, None], base[None])
    trials = trials.reshape(-1, m + 1).astype(np.int64)
    cand = np.repeat(cands, m + 1)
    at = np.tile(pos, len(cands))
    ok = orders_feasible(trials, prob.masks, prob.cell.n_s) if len(trials) else np.zeros(0, dtype=bool)
    return trials[ok], cand[ok], at[ok]


def _screen(prob: _Problem, order: IntArray, allowed: BoolArray, best: FloatArray,
            states: list[Any] | None = None) -> tuple[IntArray, IntArray]:
    """The EXACT_PER_STEP most promising insertions (programs, insertion positions), ranked
    by the failing features' count, then total excess, after the insertion: each candidate
    at its best position after the first, and the best few as a new first station. ``chain``: the
    inserted station's registration on the state its prefix leaves
    (:func:`~.uncertainty.chain_inserted`; the stations after it kept as they are), one
    batch for every (candidate, position); ``nominal`` / ``network``: the registration does
    not depend on the order, so one position per candidate (the last feasible) and the
    whole program's registration, on the failing features only."""
    fail = prob.failing(best)
    cands = _candidates(prob, allowed, fail, order)
    trials, cand, at = _insertions(prob, order, cands)
    if len(trials) == 0:
        return trials, at
    if prob.cell.registration.strategy == "chain":
        states = prob.prefix_states(order) if states is None else states
        js, cov = prob.padded(cand)
        cov6, cen, broken = chain_inserted(prob.centres, states, at, js, cov)
        ok = np.flatnonzero(~broken)
        st, f, u = _pair_u95(prob.cache, cand[ok], cov6[ok], cen[ok], allowed, fail)
        prob.work += u.size
        got = np.full((len(trials), allowed.shape[1]), np.inf)
        got[ok[st], f] = u
        new = np.minimum(best[None], got)
    else:
        last = np.flatnonzero(np.r_[cand[1:] != cand[:-1], True])
        trials, at, cand = trials[last], at[last], cand[last]
        new = prob.u95(trials, allowed, mask=fail).min(axis=1, initial=np.inf)
        new = np.where(fail[None], new, best[None])
    counts, excess = prob.score(new)
    rank = np.lexsort((np.arange(len(trials)), excess, counts))
    # a new first station re-roots the chain (every later one changes): screened apart, fewer kept
    head = rank[at[rank] == 0][:EXACT_PER_STEP // 4]
    rest = rank[at[rank] > 0]
    _, first = np.unique(cand[rest], return_index=True)
    rank = np.concatenate([rest[np.sort(first)][:EXACT_PER_STEP - len(head)], head])
    return trials[rank], at[rank]


def _moves(prob: _Problem, order: IntArray) -> tuple[IntArray, IntArray]:
    """``chain``: every N_s-feasible program ``order`` with one station moved to the front or
    second (the stations registered best: the first on its own readings, the second on the
    first's residuals), and the first position that changes."""
    m = len(order)
    if m < 2 or prob.cell.registration.strategy != "chain":
        return np.zeros((0, m), dtype=np.int64), np.zeros(0, dtype=np.int64)
    out, at = [], []
    for p in (0, 1):
        for j in range(p + 1, m):
            rest = np.delete(order, j)
            out.append(np.insert(rest, p, order[j]))
            at.append(p)
    trials, first = np.array(out, dtype=np.int64), np.array(at, dtype=np.int64)
    ok = orders_feasible(trials, prob.masks, prob.cell.n_s)
    return trials[ok], first[ok]


def _repair(prob: _Problem, order: IntArray, allowed: BoolArray, max_insertions: int = 8,
            stop_at: int | None = None) -> IntArray:
    """:func:`_greedy`, then under ``chain``, when features still fail (and no ``stop_at``: a
    re-rooted program only adds stations), :func:`~.chain_head.reroot`: the program re-rooted
    at a head built for the failing features, repaired and pruned again, when that is better."""
    order = _greedy(prob, order, allowed, max_insertions, stop_at)
    if stop_at is not None or prob.cell.registration.strategy != "chain":
        return order
    return reroot(prob, order, allowed, lambda p, o, a, stop: _greedy(p, o, a, max_insertions, stop))


def _greedy(prob: _Problem, order: IntArray, allowed: BoolArray, max_insertions: int = 8,
            stop_at: int | None = None) -> IntArray:
    """Greedy insertions (up to ``max_insertions`` = 8 steps a round, stopping when none helps or
    the plan's work limit is spent): add the station (any configuration, at any position
    that keeps the N_s rule) that most lowers the failing features, then their total excess.
    Under ``chain``, before each insertion, a station moved to the front or second
    (:func:`_moves`) is kept instead when it alone leaves fewer failing (a step too).

    Each step screens the insertions cheaply (:func:`_screen`), then evaluates the best
    EXACT_PER_STEP exactly on every station and feature (:meth:`_Problem.u95`, the shared
    prefix copied); ties go to the first in screening order. ``stop_at``: no insertion that
    would give the program that many stations (a caller that keeps a program only if it has
    fewer); the moves are still tried. Deterministic: no clock."""
    u95 = prob.evaluate(order, allowed)[2]
    best = u95.min(axis=0, initial=np.inf)
    chain = prob.cell.registration.strategy == "chain"
    states: list[Any] | None = None  # chain: the prefix states of ``order``, kept from its evaluation
    for _ in range(max_insertions):  # steps: insertions, and the chain's moves between them
        count, excess = prob.score(best)
        if count == 0 or prob.work >= prob.work_limit or (stop_at is not None and len(order) >= stop_at):
            break
        if chain and states is None:
            states = prob.prefix_states(order)
        moved, moved_at = _moves(prob, order)  # chain: re-rooted, no station added
        if len(moved):
            kept: list[Any] = []
            rows_m = prob.u95(moved, allowed, base=u95, first=moved_at, states=states, after=kept)
            counts_m, excess_m = prob.score(rows_m.min(axis=1, initial=np.inf))
            j = int(np.lexsort((np.arange(len(moved)), excess_m, counts_m))[0])
            if counts_m[j] < count:  # fewer failing (excess alone would spend the steps)
                order, u95 = moved[j], rows_m[j]
                best = u95.min(axis=0, initial=np.inf)
                states = kept_prefix_states(states, kept, j) if states is not None else None
                log.debug("repair step: %d failing; a station moved to position %d leaves %d", count,
                          int(moved_at[j]), int(counts_m[j]))
                continue
        if stop_at is not None and len(order) + 1 >= stop_at:
            break  # an insertion would reach stop_at: the caller would not keep it
        trials, at = _screen(prob, order, allowed, best, states)
        if len(trials) == 0:
            break
        kept = []
        rows = prob.u95(trials, allowed, base=u95, first=at, states=states, after=kept)
        counts, excesses = prob.score(rows.min(axis=1, initial=np.inf))
        log.debug("repair step: %d failing (excess %.4f mm); best exact insertion %d", count, excess,
                  int(counts.min()))
        better = np.flatnonzero((counts < count) | ((counts == count) & (excesses < excess)))
        if better.size == 0:
            break
        pick = better[np.lexsort((better, excesses[better], counts[better]))[0]]
        order, u95 = trials[pick], rows[pick]
        best = u95.min(axis=0, initial=np.inf)
        states = kept_prefix_states(states, kept, int(pick)) if states is not None else None
    return order
