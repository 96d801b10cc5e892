"""The flow of the paper's Figure 3: reach, prune, bound, exact solve, shortest cycle.

The solver layer sees only matrices (coverage, spheres), the configurations' (z, θ)
and the cell's speeds and times (:class:`~lrplan.motion.Motion`): no geometry.
The objective is lexicographic: the fewest stations, then, among the programs with
that count, the shortest cycle time (:mod:`lrplan.solve.cycle`). Every stop is reported
truthfully: the time limit or Ctrl-C return the best program found so far, what is
proven says so, the rest carry their lower bounds.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..arrays import BoolArray, FloatArray, IntArray
from ..errors import SolverError
from ..motion import Motion
from . import methods
from .bounds import set_cover
from .cycle import CycleResult, Priced, TimeUp, polish_price, price, shortest_cycle
from .feasibility import Reach, feasible_order, is_feasible, reach
from .reduce import Problem, implied_features, reduce, submatrix
from .sequence import HELD_KARP_STATES, held_karp_states, local_search, order_stations

log = logging.getLogger(__name__)


# Solution.status values
OPTIMAL = "optimal"            # station count proven minimal, every phase ran to its end
TIME_LIMIT = "time_limit"      # stopped by the time limit: best program with its gaps
INTERRUPTED = "interrupted"    # stopped by Ctrl-C: best program with its gaps
FEASIBLE = "feasible"          # ran to its end, station count not proven minimal (its bound and gap)
EMPTY = "empty"                # nothing coverable at all

Progress = Callable[[int, int], None]
Orderer = Callable[..., Any]
HINT_STATIONS = 16       # from here a minimal program's exact order is bounded by a local search's first
HINT_ORDERS_PER_M3 = 10  # orders that local search may evaluate (m = stations): ~0.05 s at m = 19
PHASES = ("reachability", "pruning", "bound", "exact", "cycle_time")


def gap(value: float, lower_bound: float, proven: bool = False) -> float:
    """The relative gap (value − bound) / value of a minimised value and its proven lower
    bound: 0 when proven or when there is nothing (value ≤ 0), never negative. The station
    gap and the cycle gap of every solution and program, and every report of them."""
    if proven or value <= 0:
        return 0.0
    return max(0.0, (float(value) - float(lower_bound)) / float(value))


@dataclass
class Solution:
    """The solver's answer, in the indices of the coverage matrix it was given.

    stations:            configuration indices in visiting order (home → … → home)
    station_lower_bound: proven lower bound on the number of stations
    stations_proven:     the station count is proven minimal
    sequence_proven:     the visiting order is proven the shortest for this station set
    cycle_time_s:        travel + calibration + measuring (s); measuring = points of the
                         covered features × time per point, calibration = spheres seen
                         at each station × time per sphere
    cycle_lower_bound_s: proven lower bound on the cycle time of every program with the
                         minimal station count (when stations_proven; else of every
                         program with as many stations as this one's bound)
    cycle_time_proven:   the cycle time is proven the shortest among those programs
    stopped_in:          the phase a time limit or Ctrl-C stopped ("" when none did)
    covered:             (F,) features the program covers
    unreachable:         feature index → reason, for every feature the program cannot cover
                         (see :mod:`lrplan.solve.feasibility`)
    stats:               counts before/after pruning, set-cover bound, method_stats, cycle
                         (the cycle search's bounds and counts): no clock readings, so the
                         same input gives the same stats (and byte-identical exports)
    timings_s:           wall time (s) per phase (PHASES) and "total": kept apart
    """

    stations: IntArray
    status: str
    station_lower_bound: int
    stations_proven: bool
    travel_time_s: float
    travel_lower_bound_s: float
    sequence_proven: bool
    cycle_time_s: float
    covered: BoolArray
    unreachable: dict[int, str]
    method: str
    stats: dict[str, object] = field(default_factory=dict)
    calibration_s: float = 0.0
    measuring_s: float = 0.0
    cycle_lower_bound_s: float = 0.0
    cycle_time_proven: bool = False
    stopped_in: str = ""
    timings_s: dict[str, float] = field(default_factory=dict)

    @property
    def n_stations(self) -> int:
        return int(len(self.stations))

    @property
    def partial(self) -> bool:
        return bool(self.unreachable)

    @property
    def station_gap(self) -> float:
        """Relative gap (n − bound) / n on the station count; 0 when proven."""
        return gap(self.n_stations, self.station_lower_bound)

    @property
    def cycle_gap(self) -> float:
        """Relative gap (cycle − bound) / cycle on the cycle time; 0 when proven."""
        return gap(self.cycle_time_s, self.cycle_lower_bound_s, self.cycle_time_proven)


class _Clock:
    """The time limit: phases call :meth:`check` between steps (TimeUp once it passed).

    ``now`` reads the time (s) the limit is measured in: the process's monotonic clock,
    or a caller's own (a test's frozen clock, so that no result depends on the machine's
    speed). ``start`` is always the real clock, for the reported timings.
    """

    def __init__(self, limit_s: float, now: Callable[[], float] = time.perf_counter):
        self.start = time.perf_counter()
        self.now = now
        self.end = now() + float(limit_s)

    def left(self) -> float:
        return max(0.0, self.end - self.now())

    def check(self) -> None:
        if self.now() >= self.end:
            raise TimeUp


class _Run:
    """One solve: the phases in order, and the best state kept for a stop."""

    def __init__(self, cov: BoolArray, sph: BoolArray, n_s: int, motion: Motion, method: str,
                 clock: _Clock, progress: Progress | None, orderer: Orderer, quick_cycle: bool = False,
                 count_only: bool = False):
        self.cov, self.sph, self.n_s, self.motion = cov, sph, n_s, motion
        self.quick_cycle, self.count_only = quick_cycle, count_only
        self.method, self.clock, self.progress = method, clock, progress

        def bounded(sp: BoolArray, travel: FloatArray, n_s: int, *, time_limit_s: float,
                    upper_s: float = np.inf) -> Any:
            # an order search never runs past the time limit (but gets a moment to finish);
            # the known travel is a hint only the default orderer takes
            hint = {"upper_s": upper_s} if orderer is order_stations and np.isfinite(upper_s) else {}
            return orderer(sp, travel, n_s, time_limit_s=min(time_limit_s, max(0.05, clock.left())), **hint)

        self.orderer: Orderer = bounded
        self.solver = methods.get(method)
        n_conf, n_feat = cov.shape
        self.timings: dict[str, float] = {}
        self.stats: dict[str, object] = {"configurations": n_conf, "features": n_feat,
                                         "spheres": sph.shape[1]}
        self.reach: Reach | None = None
        self.prob: Problem | None = None
        self.travel_rows: tuple[BoolArray, BoolArray, IntArray] = (
            np.zeros((0, n_feat), dtype=bool), np.zeros((0, sph.shape[1]), dtype=bool),
            np.zeros(0, dtype=np.int64))
        self.conf_map = np.zeros(0, dtype=np.int64)
        self.best: IntArray | None = None      # a feasible program (original indices)
        self.lower = 0
        self.proven = False
        self.cycle: CycleResult | None = None
        self.measuring = 0.0
        self.phase = 0
        self._since = time.perf_counter()

    # -- bookkeeping ------------------------------------------------------------------
    def done(self, name: str) -> None:
        now = time.perf_counter()
        self.timings[name] = now - self._since
        self._since = now
        self.phase += 1
        if self.progress:
            self.progress(self.phase, len(PHASES))

    # -- phases ---------------------------------------------------------------------------
    def reachability(self) -> bool:
        """The maximal sphere chains; False when no feature can be covered."""
        r = reach(self.cov, self.sph, self.n_s)
        self.reach = r
        self.stats["closures"] = r.closures
        self.stats["reachable_configurations"] = r.reachable_configurations
        self.measuring = self.motion.measuring_s(r.target)
        self.done("reachability")
        return r.closures > 0 and bool(r.target.any())

    def pruning(self) -> None:
        """Dominated configurations and implied features out; a greedy program at once."""
        assert self.reach is not None
        conf = np.flatnonzero(self.reach.allowed)
        feat = np.flatnonzero(self.reach.target)
        cov, sph = submatrix(self.cov, conf, feat), self.sph[conf]
        implied = implied_features(cov)
        # the cycle search keeps every allowed row (for travel) and needs only the
        # features no other one implies: the same first pruning round, done once
        self.travel_rows = (cov[:, ~implied] if implied.any() else cov, sph, conf)
        prob = reduce(cov, sph, implied=implied)
        self.prob, self.conf_map = prob, conf[prob.conf_index]
        self.stats.update({"configurations_after_pruning": prob.n_conf,
                           "features_after_pruning": prob.n_feat,
                           "features_to_cover": int(feat.size), **prob.stats})
        inc = methods.greedy_program(prob.coverage, prob.spheres, self.n_s)
        if inc is not None:
            self.best = self.conf_map[inc]
            self.stats["greedy_stations"] = int(len(inc))
        self.done("pruning")

    def bound(self) -> Any:
        """The set-cover bound (and its cover, when it can be ordered: optimal at once)."""
        assert self.prob is not None
        prob = self.prob
        cover = set_cover(prob.coverage, time_limit_s=max(0.01, self.clock.left()))
        if cover.stats.get("status") == "interrupted":
            raise KeyboardInterrupt
        self.lower = cover.bound_int
        self.stats.update({"set_cover": cover.value, "set_cover_lp": cover.lp_bound,
                           "set_cover_bound": self.lower, "set_cover_proven": cover.proven})
        chosen = np.sort(cover.chosen)
        if len(chosen) and (self.best is None or len(chosen) < len(self.best)) and \
                prob.coverage[chosen].any(axis=0).all() and \
                is_feasible(prob.spheres[chosen], self.n_s):
            self.best = self.conf_map[chosen]
        self.done("bound")
        return cover

    def exact(self, cover: Any) -> None:
        """The exact method on the pruned matrices (TimeUp when it could not prove)."""
        assert self.prob is not None
        prob = self.prob
        inc = None if self.best is None else \
            np.flatnonzero(np.isin(self.conf_map, self.best)).astype(np.int64)
        res = self.solver(prob.coverage, prob.spheres, self.n_s,
                          time_limit_s=max(0.01, self.clock.left()), cover=cover, incumbent=inc)
        self.stats["method_stats"] = res.stats
        if res.value >= 0 and (self.best is None or res.value <= len(self.best)):
            self.best = self.conf_map[res.chosen]
        self.lower = max(self.lower, int(res.bound))
        self.proven = bool(res.proven)
        if self.best is None:
            raise SolverError("no program found within the time limit", hint="raise the time limit")
        if res.status == "interrupted":
            raise KeyboardInterrupt
        if not self.proven:       # the method stopped at the time limit
            raise TimeUp
        self.lower = len(self.best)
        self.done("exact")

    def cycle_time(self) -> None:
        """The shortest cycle among the minimal programs (lrplan.solve.cycle)."""
        assert self.reach is not None and self.best is not None
        log.info("%d stations (bound %d%s); looking for the shortest cycle", len(self.best),
                 self.lower, ", proven" if self.proven else "")
        # beyond Held-Karp, priced as the search prices its candidates (the set it ends
        # with is ordered fully then): no full local search on a set the search replaces
        first = polish_price(self.best, self.sph[self.best], self.n_s, self.motion, self.measuring) \
            if held_karp_states(len(self.best)) > HELD_KARP_STATES else None
        self.cycle = CycleResult(first if first is not None else self.price(self.best, self.hint(self.best)),
                                 self.measuring, False, {"station_sets_compared": 1})
        cov, sph, conf = self.travel_rows
        try:
            shortest_cycle(cov, sph, conf, self.n_s, self.motion, self.cycle, self.measuring,
                           self.orderer, self.clock.check, self.clock.left, quick=self.quick_cycle)
        finally:     # the time of the N_s-rule tour bound (inside this phase), when it ran
            self.timings.update({f"cycle_time_{k}": v for k, v in self.cycle.timings_s.items()})
        self.done("cycle_time")

    def count_order(self) -> None:
        """``count_only``: the minimal program in a feasible order (Algorithm 2's rounds), no
        cycle-time search."""
        assert self.best is not None
        self.cycle = CycleResult(self.rounds_order(self.best), self.measuring, False,
                                 {"station_sets_compared": 1, "search": "none (count only)"})
        self.done("cycle_time")

    def rounds_order(self, stations: IntArray) -> Priced:
        """A feasible order without a search (after Ctrl-C): Algorithm 2's rounds."""
        st = np.asarray(stations, dtype=np.int64)
        order = feasible_order(self.sph[st], self.n_s)
        if order is None:
            raise SolverError("internal: a feasible station set has no order under the N_s rule",
                              hint="please report this with the cell")
        st = st[order]
        nodes = np.concatenate([[0], np.arange(1, st.size + 1), [0]])
        travel = float(self.motion.travel(st)[nodes[:-1], nodes[1:]].sum())
        calib = float(self.sph[st].sum()) * self.motion.time_per_sphere_s
        return Priced(st, travel, 0.0, st.size <= 1, calib, self.measuring)

    def hint(self, stations: IntArray) -> float:
        """The travel (s) of a good order of ``stations`` (a short local search: HINT_ORDERS_PER_M3
        · m³ orders), which bounds Held-Karp's states (the same exact order, less work);
        ∞ below HINT_STATIONS stations, where Held-Karp is cheap anyway."""
        m = len(stations)
        if m < HINT_STATIONS or held_karp_states(m) > HELD_KARP_STATES:
            return np.inf
        st = np.asarray(stations, dtype=np.int64)
        found = local_search(self.sph[st], self.motion.travel(st), self.n_s,
                             max_orders=HINT_ORDERS_PER_M3 * m ** 3)
        return np.inf if found is None else float(found[1])

    def price(self, stations: IntArray, upper_s: float = np.inf) -> Priced:
        return price(stations, self.sph[stations], self.n_s, self.motion, self.orderer,
                     self.measuring, self.clock.left(), upper_s)


def solve(coverage: BoolArray, spheres: BoolArray, n_s: int, motion: Motion, *,
          method: str = "chains", time_limit_s: float = 300.0,
          progress: Progress | None = None, orderer: Orderer | None = None,
          quick_cycle: bool = False, count_only: bool = False,
          clock: Callable[[], float] = time.perf_counter) -> Solution:
    """The fewest stations, then the shortest cycle time (docs/model.md, the paper's Figure 3).

    coverage (N, F), spheres (N, S) bool; n_s spheres to share; motion gives positions,
    speeds, times and the points of each feature. Phases (:data:`PHASES`): reachability
    (features no sphere chain can reach are reported), pruning, set-cover bound, the
    exact ``method``, then the shortest cycle among the minimal programs. Each phase ends
    when its bound is met or its work is done; the time limit (s) or Ctrl-C stop the run
    with the best program found and its proven bounds. ``orderer`` replaces
    :func:`lrplan.solve.sequence.order_stations` (same signature). ``quick_cycle`` skips the
    calibration model, the N_s-rule tour bound (:mod:`lrplan.solve.chainfloor`) and the
    re-ordered swaps: the same proven
    station count, a cycle that may be longer and a weaker cycle bound — for a caller that
    needs a minimal program, not the shortest one (adaptive sampling's rounds; the final
    solve there is a full one). ``count_only`` goes further: no cycle-time phase at all,
    the minimal program in a feasible order (the paper's Algorithm 2 rounds), its cycle
    bound the weak one. ``clock`` is what the time limit is read from (seconds,
    monotonic): a host or test may pass its own, e.g. a frozen one to make the limit
    never pass.
    """
    cov = np.asarray(coverage, dtype=bool)
    sph = np.asarray(spheres, dtype=bool)
    _check_input(cov, sph, n_s, motion)
    limit = _Clock(time_limit_s, clock)
    run = _Run(cov, sph, n_s, motion, method, limit, progress, orderer or order_stations, quick_cycle,
               count_only)
    status, stopped = OPTIMAL, ""
    try:
        if not run.reachability():
            return _empty(run)
        run.pruning()             # always: it gives the first program (a greedy one)
        limit.check()
        cover = run.bound()
        limit.check()
        run.exact(cover)
        limit.check()
        if count_only:
            run.count_order()
        else:
            run.cycle_time()
    except TimeUp:
        status, stopped = TIME_LIMIT, PHASES[min(run.phase, len(PHASES) - 1)]
        log.warning("time limit in the %s phase: returning the best program found", stopped)
    except KeyboardInterrupt:
        status, stopped = INTERRUPTED, PHASES[min(run.phase, len(PHASES) - 1)]
        log.warning("interrupted in the %s phase: returning the best program found", stopped)
    return _finish(run, status, stopped)


_MOTION_HINT = "build it with lrplan.model.kinematics.motion_of(cell, configurations)"


def _check_input(cov: BoolArray, sph: BoolArray, n_s: int, motion: Motion) -> None:
    if cov.ndim != 2 or sph.ndim != 2 or cov.shape[0] != sph.shape[0]:
        raise SolverError(f"coverage {cov.shape} and spheres {sph.shape} need one row per "
                          "configuration", hint="pass Visibility.coverage and Visibility.spheres")
    if len(motion.z_mm) != cov.shape[0] or len(motion.theta_deg) != cov.shape[0]:
        raise SolverError(f"motion has {len(motion.z_mm)} configurations, coverage has "
                          f"{cov.shape[0]}", hint=_MOTION_HINT)
    if motion.points_per_feature is not None and len(motion.points_per_feature) != cov.shape[1]:
        raise SolverError(f"motion has points for {len(motion.points_per_feature)} features, "
                          f"coverage has {cov.shape[1]}", hint=_MOTION_HINT)
    if n_s < 0:
        raise SolverError(f"n_s = {n_s} must be ≥ 0", hint="the cell's N_s (3 by default)")


def _empty(run: _Run) -> Solution:
    unreachable = {} if run.reach is None else run.reach.unreachable
    n_feat = run.cov.shape[1]
    return Solution(np.zeros(0, dtype=np.int64), EMPTY, 0, True, 0.0, 0.0, True, 0.0,
                    np.zeros(n_feat, dtype=bool), dict(sorted(unreachable.items())),
                    run.method, _plain(run.stats), cycle_time_proven=True,
                    timings_s=_timings(run))


def _finish(run: _Run, status: str, stopped: str) -> Solution:
    """The Solution from whatever the run reached, every claim backed by a proof."""
    if run.best is None:                 # stopped before any program: nothing to show
        sol = _empty(run)
        sol.status, sol.stopped_in, sol.stations_proven = status, stopped, False
        sol.station_lower_bound, sol.cycle_time_proven = run.lower, False
        sol.stats["note"] = "stopped before any program was found"
        return sol
    cyc = run.cycle
    if cyc is None:   # stopped before the cycle phase: order the best program found
        first = run.price(run.best) if status != INTERRUPTED and not run.count_only \
            else run.rounds_order(run.best)
        cyc = CycleResult(first, run.measuring, False, {"station_sets_compared": 1})
    best = cyc.best
    proven_cycle = bool(cyc.proven and run.proven)
    lower_cycle = cyc.lower_bound_s if run.proven else _weak_cycle_bound(run)
    stats = dict(run.stats)
    stats["cycle"] = {**cyc.stats, "cycle_time_proven": proven_cycle,
                      "cycle_lower_bound_s": lower_cycle}
    stats["calibration_s"] = best.calibration_s
    stats["measuring_s"] = best.measuring_s
    if stopped:
        stats["stopped_in"] = stopped
    cov = run.cov
    covered = np.asarray(cov[best.stations].any(axis=0), dtype=bool)
    unreachable = {} if run.reach is None else run.reach.unreachable
    return Solution(best.stations, status, int(min(run.lower, len(best.stations))), run.proven,
                    best.travel_s, best.travel_lower_bound_s, best.sequence_proven, best.cycle_s,
                    covered, dict(sorted(unreachable.items())), run.method, _plain(stats),
                    calibration_s=best.calibration_s, measuring_s=best.measuring_s,
                    cycle_lower_bound_s=min(lower_cycle, best.cycle_s),
                    cycle_time_proven=proven_cycle, stopped_in=stopped,
                    timings_s=_timings(run))


def _timings(run: _Run) -> dict[str, float]:
    return {**run.timings, "total": time.perf_counter() - run.clock.start}


def _weak_cycle_bound(run: _Run) -> float:
    """A cycle bound when the station count is not proven: measuring plus the cheapest
    calibration of ``lower`` stations (valid for every program with ≥ lower stations)."""
    if run.reach is None or not run.reach.allowed.any():
        return run.measuring
    per = np.sort(run.sph[run.reach.allowed].sum(axis=1))[:max(run.lower, 0)]
    return run.measuring + float(per.sum()) * run.motion.time_per_sphere_s


def _plain(value: Any) -> Any:
    """Stats as plain Python values (exporters write them as JSON)."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value
