"""A thin HiGHS wrapper built from numpy arrays: every MIP and LP of the solver goes here.

:class:`Mip` holds a minimisation model; rows arrive as CSR blocks or (row, column,
value) triplets, columns can be appended (lazy cut variables), and :meth:`Mip.solve`
runs HiGHS in a worker thread so that Ctrl-C stops it with its incumbent kept.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..arrays import BoolArray, FloatArray, IntArray

log = logging.getLogger(__name__)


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


def csr(rows: IntArray, cols: IntArray, vals: FloatArray, n_rows: int
        ) -> tuple[NDArray[np.int32], NDArray[np.int32], FloatArray]:
    """Triplets → CSR (starts, index, value) with ``n_rows`` rows."""
    order = np.argsort(rows, kind="stable")
    counts = np.bincount(rows, minlength=n_rows)
    starts = np.zeros(n_rows, dtype=np.int32)
    starts[1:] = np.cumsum(counts)[:-1]
    return starts, cols[order].astype(np.int32), vals[order].astype(np.float64)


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
        self.n = 0
        self.is_mip = False
        self.n_rows = 0
        self._started = False
        self.h.setOptionValue("mip_rel_gap", 0.0)
        self.h.setOptionValue("mip_abs_gap", 1e-6)
        self.add_columns(cost, lower, upper, integer)

    def add_columns(self, cost: FloatArray, lower: FloatArray, upper: FloatArray,
                    integer: BoolArray | None = None) -> int:
        """Append columns (cost, bounds, integrality); returns the index of the first one."""
        first = self.n
        k = int(len(cost))
        if k == 0:
            return first
        self.h.addVars(k, np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64))
        idx = np.arange(first, first + k, dtype=np.int32)
        self.h.changeColsCost(k, idx, np.asarray(cost, dtype=np.float64))
        if integer is not None and np.any(integer):
            ii = idx[np.flatnonzero(integer)]
            self.h.changeColsIntegrality(
                len(ii), ii, np.array([self._hs.HighsVarType.kInteger] * len(ii)))
            self.is_mip = True
        self.n += k
        return first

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

    def add_triplets(self, rows: IntArray, cols: IntArray, vals: FloatArray, n_rows: int,
                     lower: float | FloatArray, upper: float | FloatArray) -> None:
        """``n_rows`` rows lower ≤ A x ≤ upper with A given as (row, column, value) triplets."""
        starts, idx, val = csr(np.asarray(rows, dtype=np.int64), np.asarray(cols, dtype=np.int64),
                               np.asarray(vals, dtype=np.float64), n_rows)
        self.add_rows(np.broadcast_to(np.asarray(lower, dtype=np.float64), (n_rows,)),
                      np.broadcast_to(np.asarray(upper, dtype=np.float64), (n_rows,)),
                      starts, idx, val)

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
            # signals reach the main thread only. HiGHS refuses to run (kError, the model
            # status kNotset) when ``threads`` differs from its global scheduler's, which only
            # the main thread's path resets: say so, never a silent "other"
            if self.h.run() == self._hs.HighsStatus.kError:
                log.warning("HiGHS did not run this model (its options conflict with an earlier "
                            "solve in this process, e.g. the thread count): the result proves nothing")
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
        name, bound = _status_name(hs, status, interrupted, value, bound)
        if not np.isfinite(bound) and name != "infeasible":
            bound = -INF
        return MipResult(name, x, value, bound, int(getattr(info, "mip_node_count", 0) or 0),
                         time.perf_counter() - t0)


def _status_name(hs: object, status: object, interrupted: bool, value: float,
                 bound: float) -> tuple[str, float]:
    """HiGHS's model status as one of MipResult's names, with the bound it proves."""
    st = hs.HighsModelStatus  # type: ignore[attr-defined]
    if interrupted:
        # Ctrl-C wins even when HiGHS finished in the same instant: the caller must stop
        # (an optimal result keeps its proof in the bound)
        return "interrupted", (value if status == st.kOptimal else bound)
    if status == st.kOptimal:
        return "optimal", value
    if status == st.kInfeasible:
        return "infeasible", INF
    if status == st.kTimeLimit:
        return "time_limit", bound
    if status in (st.kInterrupt, st.kHighsInterrupt):
        return "interrupted", bound
    return "other", bound
