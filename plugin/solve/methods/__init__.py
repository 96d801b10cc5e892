"""Exact methods for the minimal station count: a registry name → method.

Every method takes the (pruned) matrices and returns a :class:`MethodResult` in their
row indices:

    method(coverage (N, F) bool, spheres (N, S) bool, n_s, *, time_limit_s,
           cover: CoverResult | None, incumbent: int array | None, progress) -> MethodResult

``incumbent`` is a known feasible program (rows), ``cover`` the set-cover bound.
Methods: "chains" (default: exact enumeration when small after forcing, else one set
cover per minimal sphere chain, else set cover with sphere-chain cuts), "active_after" and
"active_once"
(the paper's slot models).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from ...arrays import BoolArray, IntArray
from ...errors import SolverError
from ..feasibility import distinct_rows, grow, is_feasible

DEFAULT = "chains"


@dataclass
class MethodResult:
    """chosen: rows of the best feasible program found (empty when none); value = len(chosen)
    or -1 when none; bound: proven lower bound on the station count; status: "optimal",
    "time_limit", "interrupted" or "infeasible"."""

    chosen: IntArray
    value: int
    bound: int
    proven: bool
    status: str
    stats: dict[str, Any] = field(default_factory=dict)


class Method(Protocol):
    def __call__(self, coverage: BoolArray, spheres: BoolArray, n_s: int, *,
                 time_limit_s: float = ..., cover: Any = ..., incumbent: IntArray | None = ...,
                 progress: Callable[[int, int], None] | None = ...) -> MethodResult: ...


METHODS: dict[str, Method] = {}


def register(name: str) -> Callable[[Method], Method]:
    def deco(fn: Method) -> Method:
        METHODS[name] = fn
        return fn

    return deco


def get(name: str) -> Method:
    """The method registered under ``name`` (SolverError listing the known ones if none)."""
    if name not in METHODS:
        raise SolverError(f"unknown exact method {name!r}",
                          hint=f"choose one of: {', '.join(sorted(METHODS))}")
    return METHODS[name]


def names() -> list[str]:
    return sorted(METHODS)


class Deadline:
    """Wall-clock budget (s) shared by the phases of one method."""

    def __init__(self, seconds: float):
        self.end = time.perf_counter() + seconds

    def left(self) -> float:
        return max(0.0, self.end - time.perf_counter())

    def passed(self) -> bool:
        return time.perf_counter() >= self.end


def greedy_program(coverage: BoolArray, spheres: BoolArray, n_s: int, *,
                   max_starts: int = 8) -> IntArray | None:
    """A quick feasible program (rows) covering every feature coverable under the N_s rule.

    From a few good starts: add the admissible configuration (sharing ≥ n_s spheres with
    the union so far) that covers most uncovered features, or, when none covers any, the
    one that adds most spheres (a bridge); then drop redundant stations. None when no
    single sphere chain reaches every coverable feature.
    """
    cov = np.asarray(coverage, dtype=bool)
    sph = np.asarray(spheres, dtype=bool)
    n, f = cov.shape
    if f == 0:
        return np.zeros(0, dtype=np.int64)
    nsph = sph.sum(axis=1)
    can = np.flatnonzero(nsph >= n_s)
    if can.size == 0:
        return None
    covi = cov.astype(np.float32)     # float32: BLAS matrix-vector products
    spi = sph.astype(np.float32)
    # closures per start (on distinct sphere sets) decide which starts can reach everything
    uniq, inv = distinct_rows(sph)
    init = np.zeros((can.size, uniq.shape[0]), dtype=bool)
    init[np.arange(can.size), inv[can]] = True
    reach = grow(init, uniq, n_s)[:, inv]                      # (starts, n)
    reach_cov = (reach.astype(np.float32) @ covi) > 0
    target = np.asarray(reach_cov.any(axis=0), dtype=bool)
    full = reach_cov[:, target].all(axis=1)
    if not full.any():
        return None
    cand = can[full]
    order = np.argsort(-(covi[cand].sum(axis=1) * 1000 + nsph[cand]), kind="stable")
    best: IntArray | None = None
    for s in cand[order[:max_starts]]:
        chosen = [int(s)]
        used = np.zeros(n, dtype=bool)
        used[s] = True
        todo = target & ~cov[s]
        union = sph[s].copy()
        ok = True
        while todo.any():
            adm = ~used & ((spi @ union.astype(np.float32)) >= n_s - 0.5)
            gain = np.where(adm, covi @ todo.astype(np.float32), -1.0)
            if gain.max() > 0:
                new_sph = spi @ (~union).astype(np.float32)
                i = int(np.argmax(gain * 64 + np.minimum(new_sph, 63)))
            else:
                new_sph = np.where(adm, spi @ (~union).astype(np.float32), 0.0)
                if new_sph.max() <= 0:
                    ok = False
                    break
                i = int(np.argmax(new_sph))
            chosen.append(i)
            used[i] = True
            todo &= ~cov[i]
            union |= sph[i]
        if not ok:
            continue
        sel = np.array(chosen, dtype=np.int64)
        sel = drop_redundant(sel, cov, sph, n_s, target)
        if best is None or len(sel) < len(best):
            best = sel
    return None if best is None else np.sort(best)


def initial_program(coverage: BoolArray, spheres: BoolArray, n_s: int, cover: Any = None
                    ) -> IntArray | None:
    """A feasible program to start from: the set cover itself when it can be ordered under
    the N_s rule (then it is optimal), else :func:`greedy_program`."""
    if cover is not None and len(cover.chosen):
        chosen = np.asarray(cover.chosen, dtype=np.int64)
        if np.asarray(coverage)[chosen].any(axis=0).all() and is_feasible(spheres[chosen], n_s):
            return np.sort(chosen)
    return greedy_program(coverage, spheres, n_s)


def drop_redundant(sel: IntArray, cov: BoolArray, sph: BoolArray, n_s: int,
                   target: BoolArray) -> IntArray:
    """Remove stations (latest first) while the rest still covers ``target`` and is feasible."""
    sel = np.asarray(sel, dtype=np.int64)
    for i in sel[::-1].copy():
        rest = sel[sel != i]
        if rest.size and cov[rest][:, target].any(axis=0).all() and is_feasible(sph[rest], n_s):
            sel = rest
    return sel


def _register_builtin() -> None:
    from . import active_after, active_once, chains  # noqa: F401  (they register themselves)


_register_builtin()
