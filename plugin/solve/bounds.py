"""The set-cover lower bound (docs/model.md step 3).

``set_cover`` solves min Σ c_i x_i s.t. every feature is covered, x binary. With unit
costs its optimum |C*| bounds the station count from below; its LP relaxation bounds
it further below. The HiGHS wrapper is :mod:`lrplan.solve.mip`.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..arrays import BoolArray, FloatArray, IntArray
from .mip import INF, Mip

log = logging.getLogger(__name__)


@dataclass
class CoverResult:
    """Set cover: ``value`` of the best cover found, ``lp_bound`` of the LP relaxation,
    ``best_bound`` the proven lower bound (= value when ``proven``), ``chosen`` its
    configuration indices."""

    value: float
    lp_bound: float
    best_bound: float
    chosen: IntArray
    proven: bool
    seconds: float = 0.0
    stats: dict[str, object] = field(default_factory=dict)

    @property
    def bound_int(self) -> int:
        """The proven bound on the station count (integer costs): ⌈best_bound⌉."""
        return int(math.ceil(self.best_bound - 1e-6)) if np.isfinite(self.best_bound) else 0


def cover_mip(coverage: BoolArray, cost: FloatArray, integer: bool) -> Mip:
    """The set cover's model: min Σ cost_i x_i, every column of ``coverage`` (N, F) covered
    by a row chosen, 0 ≤ x ≤ 1 (binary when ``integer``, else its LP relaxation)."""
    n = coverage.shape[0]
    mip = Mip(cost, np.zeros(n), np.ones(n), np.ones(n, dtype=bool) if integer else None)
    mip.add_bool_rows(np.ascontiguousarray(coverage.T), 1.0, INF)
    return mip


def lp_bound(coverage: BoolArray, *, cost: FloatArray | None = None,
             time_limit_s: float = 60.0) -> float:
    """The set-cover LP relaxation's optimum (a lower bound; ∞ if a feature is uncoverable)."""
    coverage = np.asarray(coverage, dtype=bool)
    if coverage.shape[1] == 0:
        return 0.0
    if not coverage.any(axis=0).all():
        return INF
    c = np.ones(coverage.shape[0]) if cost is None else np.asarray(cost, dtype=np.float64)
    res = cover_mip(coverage, c, integer=False).solve(time_limit_s)
    return res.value if res.status == "optimal" else 0.0


def set_cover(coverage: BoolArray, *, time_limit_s: float = 60.0,
              cost: FloatArray | None = None, lp_first: bool = True) -> CoverResult:
    """min Σ cost_i x_i s.t. every feature (column of ``coverage``) covered; x binary.

    coverage: (N, F) bool. Unit costs unless ``cost`` (N,) is given. Features no
    configuration covers must be removed first (else the result is infeasible: value ∞).
    """
    t0 = time.perf_counter()
    coverage = np.asarray(coverage, dtype=bool)
    n, f = coverage.shape
    if f == 0:
        return CoverResult(0.0, 0.0, 0.0, np.zeros(0, dtype=np.int64), True, 0.0)
    if not coverage.any(axis=0).all():
        return CoverResult(INF, INF, INF, np.zeros(0, dtype=np.int64), True, 0.0)
    c = np.ones(n) if cost is None else np.asarray(cost, dtype=np.float64)
    lp = lp_bound(coverage, cost=c, time_limit_s=time_limit_s) if lp_first else 0.0
    integral = bool(np.all(c == np.round(c)))
    res = cover_mip(coverage, c, integer=True).solve(max(time_limit_s - (time.perf_counter() - t0),
                                                          0.01))
    if res.x is None:
        # no incumbent within the limit: fall back to a greedy cover
        chosen = greedy_cover(coverage, c)
        value = float(c[chosen].sum())
    else:
        chosen = np.flatnonzero(res.x > 0.5).astype(np.int64)
        value = float(c[chosen].sum())
    best = max(res.bound, lp)
    if integral and np.isfinite(best):
        best = math.ceil(best - 1e-6)
    proven = res.status == "optimal" or best >= value - 1e-9
    if proven:
        best = value
    return CoverResult(value, lp, float(best), chosen, proven, time.perf_counter() - t0,
                       {"nodes": res.nodes, "status": res.status})


def greedy_cover(coverage: BoolArray, cost: FloatArray | None = None) -> IntArray:
    """Chvátal's greedy cover (then redundant columns removed): a quick upper bound."""
    coverage = np.asarray(coverage, dtype=bool)
    n, f = coverage.shape
    c = np.ones(n) if cost is None else np.asarray(cost, dtype=np.float64)
    todo = coverage.any(axis=0)
    cov = coverage.astype(np.int32)
    chosen: list[int] = []
    while todo.any():
        gain = cov @ todo.astype(np.int32)
        score = np.where(gain > 0, gain / np.maximum(c, 1e-12), -1.0)
        i = int(np.argmax(score))
        chosen.append(i)
        todo &= ~coverage[i]
    sel = np.array(chosen, dtype=np.int64)
    # drop redundant columns, most expensive first
    for i in sel[np.argsort(-c[sel], kind="stable")]:
        rest = sel[sel != i]
        if coverage[rest].any(axis=0).sum() == coverage[sel].any(axis=0).sum():
            sel = rest
    return np.sort(sel)
