"""The flow of the paper's Figure 3: prune, bound, exact solve, sequence.

The solver layer sees only matrices (coverage, spheres), the configurations' (z, θ)
and the cell's speeds and times (:class:`~lrplan.kinematics.Motion`): no geometry.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from .bounds import CoverResult, set_cover
from .errors import SolverError
from .feasibility import greedy_order, is_feasible, reach
from .kinematics import Motion, theta_distance_deg
from .reduce import reduce

log = logging.getLogger(__name__)

IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
FloatArray = NDArray[np.float64]

# Solution.status values
OPTIMAL = "optimal"            # station count proven minimal (gap 0)
TIME_LIMIT = "time_limit"      # stopped by the time limit: best program with its gap
INTERRUPTED = "interrupted"    # stopped by Ctrl-C: best program with its gap
EMPTY = "empty"                # nothing coverable at all


@dataclass
class Solution:
    """The solver's answer, in the indices of the coverage matrix it was given.

    stations:            configuration indices in visiting order (home → … → home)
    station_lower_bound: proven lower bound on the number of stations
    stations_proven:     the station count is proven minimal
    sequence_proven:     the visiting order is proven the shortest for this station set
    covered:             (F,) features the program covers
    unreachable:         feature index → reason, for every feature the program cannot cover:
                         "seen by no configuration", "seen only from configurations that no
                         sphere chain can reach", or (rare: two sphere chains that cannot join,
                         the one seeing more is kept) "seen only from configurations whose
                         sphere chain cannot join the chain of the program's other stations"
    partial:             some feature is unreachable
    stats:               counts before/after pruning, set-cover bound, timings_s per phase,
                         method_stats (slots, cuts, rounds, proof), cycle (alternatives
                         enumerated, alternatives_complete, cycle_time_proven)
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

    @property
    def n_stations(self) -> int:
        return int(len(self.stations))

    @property
    def partial(self) -> bool:
        return bool(self.unreachable)

    @property
    def station_gap(self) -> float:
        """Relative gap (n − bound) / n on the station count; 0 when proven."""
        n = self.n_stations
        return 0.0 if n == 0 else max(0.0, (n - self.station_lower_bound) / n)


class OrderLike(Protocol):
    """What sequencing returns (lrplan.sequence.Tour): positions in visiting order."""

    order: IntArray
    travel_s: float
    lower_bound_s: float
    proven: bool


Orderer = Callable[..., "OrderLike | None"]
Progress = Callable[[int, int], None]

_PHASES = 5  # reachability, pruning, bound, exact method, cycle time


@dataclass
class _Tour:
    order: IntArray
    travel_s: float
    lower_bound_s: float
    proven: bool
    method: str = "greedy"


def _default_orderer() -> Orderer:
    try:
        from .sequence import order_stations
    except ImportError:  # sequencing not available: a feasible order, unproven
        return _greedy_orderer
    return order_stations


def _greedy_orderer(spheres: BoolArray, travel: FloatArray, n_s: int, *,
                    time_limit_s: float = 10.0) -> _Tour | None:
    order = greedy_order(spheres, n_s)
    if order is None:
        return None
    nodes = np.concatenate([[0], order + 1, [0]])
    t = float(travel[nodes[:-1], nodes[1:]].sum())
    return _Tour(order, t, 0.0, len(order) <= 1)


@dataclass
class _Program:
    """A program candidate in original indices, with its cycle time parts (s)."""

    stations: IntArray            # visiting order
    travel_s: float
    travel_lower_bound_s: float
    sequence_proven: bool
    calibration_s: float
    measuring_s: float

    @property
    def cycle_s(self) -> float:
        return self.travel_s + self.calibration_s + self.measuring_s

    @property
    def cycle_lower_bound_s(self) -> float:
        return self.travel_lower_bound_s + self.calibration_s + self.measuring_s


def _sequence(stations: IntArray, spheres: BoolArray, n_s: int, motion: Motion,
              orderer: Orderer, measuring_s: float, time_limit_s: float) -> _Program:
    """Order a feasible station set (original indices) and price its cycle time."""
    st = np.asarray(stations, dtype=np.int64)
    return _sequence_rows(st, n_s, motion, orderer, measuring_s, time_limit_s, spheres[st])


def _empty(n_feat: int, unreachable: dict[int, str], method: str,
           stats: dict[str, object]) -> Solution:
    return Solution(np.zeros(0, dtype=np.int64), EMPTY, 0, True, 0.0, 0.0, True, 0.0,
                    np.zeros(n_feat, dtype=bool), unreachable, method, stats)


def solve(coverage: BoolArray, spheres: BoolArray, n_s: int, motion: Motion, *,
          method: str = "chains", time_limit_s: float = 300.0,
          progress: Progress | None = None, orderer: Orderer | None = None,
          alternatives_time_s: float | None = None, max_alternatives: int = 100,
          keep_for_travel: bool = True) -> Solution:
    """The fewest stations, then the shortest cycle time (MODEL.md, the paper's Figure 3).

    coverage (N, F), spheres (N, S) bool; n_s spheres to share; motion gives positions,
    speeds and times of the N configurations. Phases: reachability (features no sphere
    chain can reach are reported), pruning, set-cover bound, the exact ``method``, then
    cycle time: alternative minimal station sets (no dominance pruning when
    ``keep_for_travel``) are enumerated in order of a cycle-time lower bound within
    ``alternatives_time_s`` (default 5 % of the limit, at most 5 s) and sequenced.
    Cycle time = travel + calibration (spheres seen × time per sphere) + measuring
    (features to cover × time per point). The time limit (s) or Ctrl-C return the best
    program found with its proven bound. ``orderer`` replaces
    :func:`lrplan.sequence.order_stations` (same signature).
    """
    from . import methods

    t0 = time.perf_counter()
    end = t0 + float(time_limit_s)
    cov = np.asarray(coverage, dtype=bool)
    sph = np.asarray(spheres, dtype=bool)
    if cov.ndim != 2 or sph.ndim != 2 or cov.shape[0] != sph.shape[0]:
        raise SolverError(f"coverage {cov.shape} and spheres {sph.shape} need one row per "
                          "configuration", hint="pass Visibility.coverage and Visibility.spheres")
    if len(motion.z_mm) != cov.shape[0] or len(motion.theta_deg) != cov.shape[0]:
        raise SolverError(f"motion has {len(motion.z_mm)} configurations, coverage has "
                          f"{cov.shape[0]}", hint="build Motion.of(cell, configurations)")
    if n_s < 0:
        raise SolverError(f"n_s = {n_s} must be ≥ 0", hint="the cell's N_s (3 by default)")
    solver = methods.get(method)
    order_fn = orderer or _default_orderer()
    n_conf, n_feat = cov.shape
    timings: dict[str, float] = {}
    stats: dict[str, object] = {"configurations": n_conf, "features": n_feat,
                                "spheres": sph.shape[1], "timings_s": timings}

    def left() -> float:
        return max(0.0, end - time.perf_counter())

    def tick(phase: int, name: str, since: float) -> float:
        now = time.perf_counter()
        timings[name] = now - since
        if progress:
            progress(phase, _PHASES)
        return now

    # -- state kept for an interrupt ----------------------------------------------------------
    best: IntArray | None = None           # original indices, unordered
    lower = 0
    proven = False
    status = TIME_LIMIT
    unreachable: dict[int, str] = {}
    target = np.zeros(n_feat, dtype=bool)
    program: _Program | None = None
    measuring = 0.0
    try:
        # 1. reachability: the maximal sphere chains (closures)
        t = time.perf_counter()
        r = reach(cov, sph, n_s)
        unreachable, allowed, target = r.unreachable, r.allowed, r.target
        stats["closures"] = r.closures
        if r.closures == 0:
            return _empty(n_feat, unreachable, method, stats)
        stats["reachable_configurations"] = r.reachable_configurations
        measuring = float(target.sum()) * motion.time_per_point_s
        t = tick(1, "reachability", t)
        if not target.any():
            return _empty(n_feat, unreachable, method, stats)

        # 2. pruning
        conf_allowed = np.flatnonzero(allowed)
        feat_target = np.flatnonzero(target)
        prob = reduce(cov[np.ix_(conf_allowed, feat_target)], sph[conf_allowed])
        conf_map = conf_allowed[prob.conf_index]
        stats.update({"configurations_after_pruning": prob.n_conf,
                      "features_after_pruning": prob.n_feat,
                      "features_to_cover": int(target.sum()), **prob.stats})
        t = tick(2, "pruning", t)

        # 3. a greedy N_s-feasible incumbent first (kept on Ctrl-C), then the bound
        inc = methods.greedy_program(prob.coverage, prob.spheres, n_s)
        if inc is not None:
            best = conf_map[inc]
            stats["greedy_stations"] = int(len(inc))
        cover: CoverResult = set_cover(prob.coverage, time_limit_s=max(0.05, 0.5 * left()))
        lower = cover.bound_int
        if cover.stats.get("status") == "interrupted":
            raise KeyboardInterrupt
        stats.update({"set_cover": cover.value, "set_cover_lp": cover.lp_bound,
                      "set_cover_bound": lower, "set_cover_proven": cover.proven})
        chosen = np.sort(cover.chosen)
        if len(chosen) and (inc is None or len(chosen) < len(inc)) and \
                prob.coverage[chosen].any(axis=0).all() and is_feasible(prob.spheres[chosen], n_s):
            inc = chosen           # the set cover can be ordered: optimal already
            best = conf_map[inc]
        t = tick(3, "bound", t)

        # 4. the exact method on the pruned matrices
        reserve = min(10.0, 0.1 * float(time_limit_s))
        res = solver(prob.coverage, prob.spheres, n_s, time_limit_s=max(0.05, left() - reserve),
                     cover=cover, incumbent=inc)
        stats["method_stats"] = res.stats
        if res.value >= 0 and (best is None or res.value <= len(best)):
            best = conf_map[res.chosen]
        lower = max(lower, res.bound)
        proven = res.proven
        status = OPTIMAL if proven else (INTERRUPTED if res.status == "interrupted" else TIME_LIMIT)
        if best is None:
            raise SolverError("no program found within the time limit",
                              hint="raise the time limit")
        if proven:
            lower = len(best)
        t = tick(4, "exact", t)

        # 5. cycle time among minimal station sets
        log.info("%d stations (bound %d%s); looking for the shortest cycle", len(best), lower,
                 ", proven" if proven else "")
        program = _sequence(best, sph, n_s, motion, order_fn, measuring, min(10.0, left()))
        if status != INTERRUPTED:
            budget = alternatives_time_s if alternatives_time_s is not None \
                else min(0.05 * float(time_limit_s), 5.0)
            program = _best_cycle(cov[np.ix_(conf_allowed, feat_target)], sph[conf_allowed],
                                  conf_allowed, n_s, motion, order_fn, program, measuring,
                                  min(budget, left()), max_alternatives, keep_for_travel, stats)
            if stats["cycle"].get("interrupted"):  # type: ignore[attr-defined]
                status = INTERRUPTED
        tick(5, "cycle_time", t)
    except KeyboardInterrupt:
        status = INTERRUPTED
        log.warning("interrupted: returning the best program found so far")
        if program is None and best is not None:
            program = _sequence(best, sph, n_s, motion, _greedy_orderer, measuring, 0.1)

    if program is None:
        if best is None:
            stats["note"] = "interrupted before any program was found"
            sol = _empty(n_feat, unreachable, method, stats)
            sol.status = status
            sol.station_lower_bound = lower
            sol.stations_proven = False
            return sol
        program = _sequence(best, sph, n_s, motion, _greedy_orderer, measuring, 0.1)
    covered = np.asarray(cov[program.stations].any(axis=0), dtype=bool) if program.stations.size \
        else np.zeros(n_feat, dtype=bool)
    stats["calibration_s"] = program.calibration_s
    stats["measuring_s"] = program.measuring_s
    stats["seconds"] = time.perf_counter() - t0
    stats = _plain(stats)
    if not proven and status == OPTIMAL:
        status = TIME_LIMIT
    return Solution(program.stations, status, int(min(lower, len(program.stations))), proven,
                    program.travel_s, program.travel_lower_bound_s, program.sequence_proven,
                    program.cycle_s, covered, dict(sorted(unreachable.items())), method, stats)


def _best_cycle(cov: BoolArray, sph: BoolArray, conf: IntArray, n_s: int, motion: Motion,
                orderer: Orderer, first: _Program, measuring_s: float, budget_s: float,
                max_alternatives: int, keep_for_travel: bool,
                stats: dict[str, object]) -> _Program:
    """Enumerate minimal station sets by a cycle-time lower bound; keep the shortest cycle.

    cov/sph are the reachable rows ``conf`` (original indices) and the features to cover.
    Each set found is sequenced, then excluded by a no-good cut. The sets come in order
    of a lower bound on their cycle time: first a cheap one (calibration + mean round
    trip from home), for half the budget, then a strong one (calibration + the axis-sweep
    travel bound of :func:`_add_travel_bound`). The cycle time is proven shortest among
    all minimal sets when the bound of the next set reaches the best cycle (or no set is
    left) and every set seen has a sequence bound at least that long.
    """
    from .methods.chains import ChainModel, closure_unions, solve_chains

    t0 = time.perf_counter()
    m = len(first.stations)
    info: dict[str, object] = {"alternatives": 1, "cycle_time_proven": False,
                               "alternatives_complete": False}
    stats["cycle"] = info
    if m == 0 or budget_s <= 0.05 or max_alternatives <= 1:
        info["cycle_time_proven"] = m == 0 or (first.sequence_proven and m == 0)
        return first
    prob = reduce(cov, sph, keep_for_travel=keep_for_travel)
    rows = conf[prob.conf_index]
    pos = {int(c): r for r, c in enumerate(rows)}
    first_rows = np.array([pos.get(int(c), -1) for c in first.stations], dtype=np.int64)
    if (first_rows < 0).any():  # its stations were pruned away (not keep_for_travel)
        return first
    calib = prob.spheres.sum(axis=1) * motion.time_per_sphere_s
    cheap = calib + _round_trip_s(rows, motion) / m
    cuts = [w for w in closure_unions(prob.spheres[first_rows], n_s)]
    nogoods: list[IntArray] = [first_rows]

    def build(strong: bool) -> Any:
        model = ChainModel(prob.coverage, prob.spheres, n_s,
                           station_cost=calib if strong else cheap, n_stations=m)
        for w in cuts:
            model.add_cut(w)
        if strong:
            _add_travel_bound(model, rows, motion)
        for ng in nogoods:
            _add_nogood(model, ng)
        return model

    best = first
    seen: list[_Program] = [first]
    complete = False
    strong = False
    model = build(strong)
    phases = {"cheap": 0, "strong": 0}
    while len(seen) < max_alternatives:
        spent = time.perf_counter() - t0
        left = budget_s - spent
        if left <= 0.05:
            break
        if not strong and spent >= 0.5 * budget_s:
            strong = True
            model = build(strong)
        limit = left if strong else min(left, 0.5 * budget_s - spent + 0.05)
        status, sol, lower_s, _ = solve_chains(prob.coverage, prob.spheres, n_s,
                                               time_limit_s=limit, model=model)
        cuts.extend(w for w in model.cuts if not any((w == c).all() for c in cuts))
        if status == "infeasible":
            complete = True     # no other minimal set exists
            break
        if status == "interrupted":
            info["interrupted"] = True
            break
        if sol is None or status != "optimal":
            if strong:
                break
            strong = True
            model = build(strong)
            continue
        if lower_s + measuring_s >= best.cycle_s - 1e-9:
            if strong:
                complete = True  # every remaining set's cycle bound reaches the best cycle
                break
            strong = True        # the cheap bound says so already: complete as well
            complete = True
            break
        phases["strong" if strong else "cheap"] += 1
        cand = _sequence_rows(rows[sol], n_s, motion, orderer, measuring_s, min(5.0, left),
                              prob.spheres[sol])
        seen.append(cand)
        if cand.cycle_s < best.cycle_s - 1e-9:
            best = cand
        nogoods.append(sol)
        _add_nogood(model, sol)
    others_ok = all(p.cycle_lower_bound_s >= best.cycle_s - 1e-6 for p in seen if p is not best)
    info.update({"alternatives": len(seen), "alternatives_complete": complete,
                 "cycle_time_proven": bool(complete and others_ok and best.sequence_proven),
                 "alternatives_s": time.perf_counter() - t0, "enumerated": phases,
                 "dominance_kept_for_travel": keep_for_travel})
    return best


def _sequence_rows(stations: IntArray, n_s: int, motion: Motion, orderer: Orderer,
                   measuring_s: float, time_limit_s: float, spheres_rows: BoolArray) -> _Program:
    """Order stations (original indices; ``spheres_rows`` their sphere rows), price the cycle."""
    st = np.asarray(stations, dtype=np.int64)
    calib = float(spheres_rows.sum()) * motion.time_per_sphere_s
    if st.size == 0:
        return _Program(st, 0.0, 0.0, True, 0.0, measuring_s)
    travel = motion.travel(st)
    tour = None
    try:
        tour = orderer(spheres_rows, travel, n_s, time_limit_s=max(0.05, time_limit_s))
    except KeyboardInterrupt:
        raise
    except Exception as exc:  # a sequencing bug must not lose the program: fall back
        log.warning("sequencing failed (%s); using a feasible greedy order", exc)
    if tour is None:
        tour = _greedy_orderer(spheres_rows, travel, n_s)
    if tour is None:
        raise SolverError("internal: a feasible station set has no order under the N_s rule",
                          hint="please report this with the cell")
    return _Program(st[np.asarray(tour.order, dtype=np.int64)], float(tour.travel_s),
                    float(tour.lower_bound_s), bool(tour.proven), calib, measuring_s)


def _add_nogood(model: Any, rows: IntArray) -> None:
    """Σ_{i∈X} x_i ≤ |X| − 1: this station set again is excluded."""
    from .methods.active_after import add_triplets

    r = np.asarray(rows, dtype=np.int64)
    add_triplets(model.mip, np.zeros(r.size, dtype=np.int64), r, np.ones(r.size), 1,
                 -math.inf, float(r.size - 1))


def _round_trip_s(rows: IntArray, motion: Motion) -> FloatArray:
    """d(h, c) + d(c, h) (s) for each configuration ``rows`` (no N × N matrix)."""
    dt = theta_distance_deg(motion.theta_deg[rows], np.full(len(rows), motion.home_theta_deg),
                            motion.continuous)
    dz = np.abs(motion.z_mm[rows] - motion.home_z_mm)
    return 2.0 * np.maximum(dt / motion.speed_deg_s, dz / motion.speed_mm_s)


def _add_travel_bound(model: Any, rows: IntArray, motion: Motion) -> None:
    """τ ≥ a lower bound on the travel of the chosen set, as MIP columns and rows.

    Every tour home → C → home makes each axis sweep from home to both extremes and
    back, and a move takes the longer of its axis times: travel ≥ 2·span_θ/ω and
    ≥ 2·span_z/v, with span = max(home, max_C) − min(home, min_C) (on a continuous table
    the θ sweep is left out), and travel ≥ d(h, c) + d(c, h) for each station c.
    Columns appended: τ, θ_hi, θ_lo, z_hi, z_lo (cost 1 on τ).
    """
    from .methods.active_after import add_triplets

    mip = model.mip
    n = len(rows)
    base = model.n_cols
    tau, th_hi, th_lo, z_hi, z_lo = range(base, base + 5)
    big = 1e9
    mip.h.addVars(5, np.array([0.0, -big, -big, -big, -big]), np.full(5, big))
    mip.h.changeColsCost(5, np.arange(base, base + 5, dtype=np.int32),
                         np.array([1.0, 0.0, 0.0, 0.0, 0.0]))
    mip.n += 5
    model.n_cols += 5
    x = np.arange(n)
    rr = np.arange(n)
    round_trip = _round_trip_s(rows, motion)
    # τ − rt_i x_i ≥ 0
    add_triplets(mip, np.concatenate([rr, rr]), np.concatenate([np.full(n, tau), x]),
                 np.concatenate([np.ones(n), -round_trip]), n, 0.0, math.inf)
    axes = [(motion.z_mm[rows], motion.home_z_mm, z_hi, z_lo, motion.speed_mm_s)]
    if not motion.continuous:
        axes.append((motion.theta_deg[rows], motion.home_theta_deg, th_hi, th_lo,
                     motion.speed_deg_s))
    for pos, home, hi, lo, speed in axes:
        # hi ≥ home + (p_i − home) x_i, lo ≤ home + (p_i − home) x_i, hi ≥ home ≥ lo
        delta = np.asarray(pos, dtype=np.float64) - home
        add_triplets(mip, np.concatenate([rr, rr]), np.concatenate([np.full(n, hi), x]),
                     np.concatenate([np.ones(n), -delta]), n, home, math.inf)
        add_triplets(mip, np.concatenate([rr, rr]), np.concatenate([np.full(n, lo), x]),
                     np.concatenate([np.ones(n), -delta]), n, -math.inf, home)
        add_triplets(mip, np.array([0, 1]), np.array([hi, lo]), np.array([1.0, 1.0]), 2,
                     np.array([home, -math.inf]), np.array([math.inf, home]))
        # τ ≥ 2 (hi − lo) / speed
        k = 2.0 / speed
        add_triplets(mip, np.zeros(3, dtype=np.int64), np.array([tau, hi, lo]),
                     np.array([1.0, -k, k]), 1, 0.0, math.inf)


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
