"""The set-cover lower bound (MODEL.md step 3) and a thin HiGHS MIP wrapper.

``set_cover`` solves min Σ c_i x_i s.t. every feature is covered, x binary. With unit
costs its optimum |C*| bounds the station count from below; its LP relaxation bounds
it further below. :class:`Mip` is the small HiGHS wrapper every exact method uses.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

log = logging.getLogger(__name__)

BoolArray = NDArray[np.bool_]
FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

INF = math.inf
_banner_done = False


@contextlib.contextmanager
def _quiet_stdout() -> Iterator[None]:
    """Silence fd 1 (HiGHS prints its banner once per process, before options apply)."""
    try:
        fd = os.dup(1)
    except OSError:
        yield
        return
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            try:
                yield
            finally:
                os.dup2(fd, 1)
    finally:
        os.close(fd)


def new_highs() -> object:
    """A silent ``highspy.Highs`` (no banner on stdout, output_flag off)."""
    global _banner_done
    import highspy

    if not _banner_done:
        with _quiet_stdout():
            h = highspy.Highs()
        _banner_done = True
    else:
        h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    return h


def csr_of(matrix: BoolArray) -> tuple[NDArray[np.int32], NDArray[np.int32]]:
    """Row starts and column indices of the True entries of a 2-D bool matrix."""
    rows, cols = np.nonzero(matrix)
    starts = np.zeros(matrix.shape[0], dtype=np.int32)
    if matrix.shape[0] > 1:
        starts[1:] = np.cumsum(np.bincount(rows, minlength=matrix.shape[0]))[:-1]
    return starts, cols.astype(np.int32)


@dataclass
class MipResult:
    """A HiGHS run: status ("optimal", "time_limit", "infeasible", "interrupted", "other")."""

    status: str
    x: FloatArray | None
    value: float
    bound: float
    nodes: int = 0
    seconds: float = 0.0

    @property
    def has_solution(self) -> bool:
        return self.x is not None


class Mip:
    """A minimisation MIP/LP in HiGHS, built from numpy arrays (rows added in CSR blocks)."""

    def __init__(self, cost: FloatArray, lower: FloatArray, upper: FloatArray,
                 integer: BoolArray | None = None):
        import highspy

        self._hs = highspy
        self.h: highspy.Highs = new_highs()  # type: ignore[assignment]
        n = int(len(cost))
        self.n = n
        self.is_mip = bool(integer is not None and np.any(integer))
        if n:
            self.h.addVars(n, np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64))
            idx = np.arange(n, dtype=np.int32)
            self.h.changeColsCost(n, idx, np.asarray(cost, dtype=np.float64))
            if integer is not None and np.any(integer):
                ii = np.flatnonzero(integer).astype(np.int32)
                self.h.changeColsIntegrality(
                    len(ii), ii, np.array([highspy.HighsVarType.kInteger] * len(ii)))
        self.h.setOptionValue("mip_rel_gap", 0.0)
        self.h.setOptionValue("mip_abs_gap", 1e-6)
        self.n_rows = 0
        self._started = False

    def add_rows(self, lower: FloatArray, upper: FloatArray, starts: NDArray[np.int32],
                 index: NDArray[np.int32], value: FloatArray) -> None:
        """Rows lower ≤ A x ≤ upper, A in CSR (starts, index, value)."""
        m = int(len(lower))
        if m == 0:
            return
        self.h.addRows(m, np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64),
                       int(len(index)), np.asarray(starts, dtype=np.int32),
                       np.asarray(index, dtype=np.int32), np.asarray(value, dtype=np.float64))
        self.n_rows += m

    def add_bool_rows(self, matrix: BoolArray, lower: float | FloatArray, upper: float | FloatArray,
                      offset: int = 0) -> None:
        """Rows Σ_{j: matrix[r, j]} x_{offset+j} in [lower, upper] (coefficients 1)."""
        m = matrix.shape[0]
        starts, cols = csr_of(matrix)
        self.add_rows(np.broadcast_to(np.asarray(lower, dtype=np.float64), (m,)),
                      np.broadcast_to(np.asarray(upper, dtype=np.float64), (m,)),
                      starts, cols + offset, np.ones(len(cols)))

    def set_start(self, x: FloatArray) -> None:
        """A feasible starting point (an incumbent) for branch-and-bound."""
        idx = np.arange(self.n, dtype=np.int32)
        self.h.setSolution(self.n, idx, np.asarray(x, dtype=np.float64))
        self._started = True

    def _run(self) -> bool:
        """Run HiGHS; True if Ctrl-C stopped it (HiGHS then keeps its incumbent)."""
        if threading.current_thread() is not threading.main_thread():
            self.h.run()   # signals reach the main thread only
            return False
        # HiGHS runs in a worker thread (it releases the GIL) so that Ctrl-C reaches us
        self.h.HandleKeyboardInterrupt = True
        self.h.startSolve()
        done: tuple[bool, object] = (False, None)
        try:
            while not done[0]:
                done = self.h.wait(0.1)
        except KeyboardInterrupt:
            self.h.cancelSolve()
            while not done[0]:
                try:
                    done = self.h.wait(0.1)
                except KeyboardInterrupt:
                    continue
            return True
        return False

    def solve(self, time_limit_s: float, *, threads: int | None = None) -> MipResult:
        """Run HiGHS up to ``time_limit_s`` seconds; Ctrl-C cancels and keeps the incumbent."""
        hs = self._hs
        t0 = time.perf_counter()
        self.h.setOptionValue("time_limit", float(max(time_limit_s, 0.01)))
        if threads is not None:
            self.h.setOptionValue("threads", int(threads))
        interrupted = self._run()
        status = self.h.getModelStatus()
        info = self.h.getInfo()
        has = info.primal_solution_status == 2
        x = np.asarray(self.h.getSolution().col_value, dtype=np.float64) if has else None
        value = float(info.objective_function_value) if has else INF
        if x is not None and self._started and not interrupted:
            # HiGHS 1.16 can return the user's start as the solution while reporting the
            # optimum's objective: detect it and solve again without the start
            cost = np.asarray(self.h.getLp().col_cost_, dtype=np.float64)
            if abs(float(cost @ x) + self.h.getObjectiveOffset()[1] - value) > \
                    1e-6 * max(1.0, abs(value)):
                log.debug("HiGHS returned a stale solution vector; solving again")
                self._started = False
                self.h.clearSolver()
                left = time_limit_s - (time.perf_counter() - t0)
                again = self.solve(max(left, 0.01), threads=threads)
                again.seconds = time.perf_counter() - t0
                return again
        bound = float(info.mip_dual_bound) if self.is_mip else value
        if interrupted:
            # Ctrl-C wins even when HiGHS finished in the same instant: the caller must stop
            # (an optimal result keeps its proof in the bound)
            name = "interrupted"
            if status == hs.HighsModelStatus.kOptimal:
                bound = value
        elif status == hs.HighsModelStatus.kOptimal:
            name = "optimal"
            bound = value
        elif status == hs.HighsModelStatus.kInfeasible:
            name, bound = "infeasible", INF
        elif status == hs.HighsModelStatus.kTimeLimit:
            name = "time_limit"
        elif status in (hs.HighsModelStatus.kInterrupt, hs.HighsModelStatus.kHighsInterrupt):
            name = "interrupted"
        else:
            name = "other"
        if not np.isfinite(bound) and name != "infeasible":
            bound = -INF
        return MipResult(name, x, value, bound, int(getattr(info, "mip_node_count", 0) or 0),
                         time.perf_counter() - t0)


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


def _cover_mip(coverage: BoolArray, cost: FloatArray, integer: bool) -> Mip:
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
    res = _cover_mip(coverage, c, integer=False).solve(time_limit_s)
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
    res = _cover_mip(coverage, c, integer=True).solve(max(time_limit_s - (time.perf_counter() - t0),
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


def read_orlib(path: os.PathLike[str] | str) -> tuple[BoolArray, FloatArray]:
    """An OR-Library set-cover file → (coverage (n_columns, m_rows) bool, costs (n,))."""
    from .errors import FormatError

    try:
        tokens = np.array(open(path).read().split(), dtype=np.int64)
    except (OSError, ValueError) as exc:
        raise FormatError(f"cannot read an OR-Library set-cover file: {exc}", where=str(path),
                          hint="expected whitespace-separated integers: m n, costs, rows") from exc
    m, n = int(tokens[0]), int(tokens[1])
    cost = tokens[2:2 + n].astype(np.float64)
    cov = np.zeros((n, m), dtype=bool)
    pos = 2 + n
    for r in range(m):  # rows are variable-length: a loop over rows of the file is unavoidable
        k = int(tokens[pos])
        cov[tokens[pos + 1:pos + 1 + k] - 1, r] = True
        pos += 1 + k
    return cov, cost
