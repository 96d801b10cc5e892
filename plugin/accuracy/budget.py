"""Planning with an accuracy budget: the fewest stations whose every feature meets its U95.

Design (what is proven and what is not):

1. **Relaxation.** A feature measured from configuration i has at least its floor there
   (:func:`floor_u95`: the instrument noise plus the station's own sphere readings, fully
   weighted, as the only registration error — a lower bound in every program, for every
   strategy). Pairs (i, k) whose floor exceeds k's target can never meet it: dropping them
   from the coverage matrix loses no budget-feasible program, so the solver's minimum on
   that matrix (a set cover with the N_s rule) is a proven lower bound on the budgeted
   minimum. Under ``chain`` the floor is not always reached; the first station's figure
   (:func:`first_station_registration`) is the witness that a feature can meet its target
   (:func:`_chain_witness`).
2. **Verification.** The program found is assessed (linearised chain, then Monte Carlo):
   each feature is assigned to the chosen station that gives it the smallest U95. If
   every feature meets its budget (both paths), the program is budget-feasible; when the
   relaxation's minimum was proven, so is this station count. The Monte Carlo runs on the
   program kept, at the end: a round meeting every feature by the linearised check is taken
   as verified meanwhile, and a failure at the end takes the plan back to that round.
3. **Iteration.** Otherwise the pairs (station, feature) that failed *in this program's
   registration chain* are dropped (when only the Monte Carlo check failed, the failing
   features' own station pairs, so the round cannot repeat) and the solver runs again.
   This step is a heuristic: the same configuration might be registered better in another
   program, so the count found after an iteration is an upper bound; the lower bound stays
   the relaxation's, and the count is reported proven only when it reaches that bound.
   At most ``max_rounds`` rounds; planning stops after a round that does not improve the
   best program so far (fewer features over budget, then fewer stations), or when every
   feature is met with the bound's count. A round that meets every feature only with
   stations the repair inserted drops the pairs that failed in the solver's own program and
   re-solves, looking for a program of fewer stations (one that reaches the bound is proven).
4. **Repair.** Each round's program is repaired by greedy insertions (:func:`_repair`):
   the insertions are screened cheaply (:func:`_screen`), the best EXACT_PER_STEP
   evaluated exactly. The repair's effort over the whole plan is bounded in counted work:
   WORK_PER_PAIR × (covered configuration–feature pairs) (station, feature) evaluations
   (grows with the instance; no clock), after which the best program found is kept.

Features no configuration can measure within budget (by the relaxation) are measured
anyway, best effort, and reported with their best achievable u95 (the floor's minimum over
all configurations) and the u95 they get in the program. Features whose
pairs are all dropped by iterations are reported the same way, as "not met in the
programs tried" (not proven impossible).

The parts: :mod:`.budget_floor` (the floor, :func:`floor_u95`, :func:`instrument_u95`,
:func:`registration_floor`, :func:`first_station_registration`), :mod:`.budget_assess`
(:class:`BudgetResult`, :func:`station_feature_u95`, :func:`assess`), :mod:`.budget_repair`
(:func:`_repair`) and this module, the planning loop (:func:`plan_with_budget`: relaxation,
verification, iteration, the result and its notes); every name stays importable from here.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from ..arrays import BoolArray, FloatArray, IntArray
from ..model.cell import Cell
from ..model.instrument import Instrument
from ..model.kinematics import Configurations
from ..solve.flow import FEASIBLE, OPTIMAL, Solution
from ..visibility.engine import Visibility
from .budget_assess import U95_CHUNK as U95_CHUNK
from .budget_assess import WORK_PER_PAIR as WORK_PER_PAIR
from .budget_assess import BudgetResult as BudgetResult
from .budget_assess import _assign as _assign
from .budget_assess import _NoiseCache as _NoiseCache
from .budget_assess import _pair_u95 as _pair_u95
from .budget_assess import _Problem as _Problem
from .budget_assess import assess as assess
from .budget_assess import station_feature_u95 as station_feature_u95
from .budget_floor import PAIR_CHUNK as PAIR_CHUNK
from .budget_floor import R95_MIN_FACTOR as R95_MIN_FACTOR
from .budget_floor import TABLE_SLACK as TABLE_SLACK
from .budget_floor import _pair_chunks as _pair_chunks
from .budget_floor import _pair_figures as _pair_figures
from .budget_floor import _pair_point_covariances as _pair_point_covariances
from .budget_floor import _rotate as _rotate
from .budget_floor import _sources_in_table as _sources_in_table
from .budget_floor import configuration_sphere_covariances as configuration_sphere_covariances
from .budget_floor import first_station_registration as first_station_registration
from .budget_floor import floor_u95 as floor_u95
from .budget_floor import instrument_u95 as instrument_u95
from .budget_floor import registration_floor as registration_floor
from .budget_floor import tolerance_spans_mm as tolerance_spans_mm
from .budget_repair import EXACT_PER_STEP as EXACT_PER_STEP
from .budget_repair import PER_FEATURE as PER_FEATURE
from .budget_repair import SCREEN_CANDIDATES as SCREEN_CANDIDATES
from .budget_repair import _candidates as _candidates
from .budget_repair import _insertions as _insertions
from .budget_repair import _moves as _moves
from .budget_repair import _repair as _repair
from .budget_repair import _screen as _screen
from .chain import Accuracy
from .network_budget import network_complete, network_floor

log = logging.getLogger(__name__)


Solver = Callable[[BoolArray], Solution]


def plan_with_budget(cell: Cell, inst: Instrument, conf: Configurations, vis: Visibility,
                     budget_mm: FloatArray, solver: Solver, *, samples: int = 2000, seed: int = 0,
                     max_rounds: int = 5, verify_monte_carlo: bool = True,
                     margin: float | None = None, count_solver: Solver | None = None,
                     early_stop: bool = True, defer_monte_carlo: bool = True) -> BudgetResult:
    """The fewest stations whose every feature meets ``budget_mm`` (F,) (module docstring).

    ``solver(coverage)`` returns a :class:`~lrplan.solve.flow.Solution` for a coverage matrix
    (the caller binds spheres, N_s, motion and options). Planning holds each feature to its
    target budget · (1 − ``margin``) (default the cell's ``budget_margin``): a feature meets
    it when its linearised u95 is within the target and (``verify_monte_carlo``) its Monte
    Carlo u95 within the budget. ``early_stop`` ends a round once it cannot be kept, with the
    same result: once the best program meets every feature, when its solver's count or its
    repaired program reaches that program's count (:func:`_round_solution`); a round no better
    by the linearised check alone is not verified by Monte Carlo (which only adds failures).
    False runs every round to its end. ``count_solver`` (optional) returns ``solver``'s count
    for less work (no cycle-time search): such a round asks it first. ``defer_monte_carlo``
    (with ``early_stop``): a round that meets every feature by the linearised check is taken
    as verified and only the program kept is run through the Monte Carlo, at the end; when it
    fails there, the plan goes back to that round with its failures and verifies every round
    from then on (the same as verifying each round, unless a round it superseded would have
    failed). False verifies each such round in its turn."""
    budget = np.asarray(budget_mm, dtype=np.float64)
    m = cell.budget.budget_margin if margin is None else float(margin)
    target = budget * (1.0 - m)
    lower = floor_u95(cell, inst, conf, vis.coverage, vis.spheres, cell.registration)
    floor_best = lower.min(axis=0, initial=np.inf)
    if cell.registration.strategy == "network":  # the network's own bound, tighter (.network_budget)
        held = vis.coverage & (lower <= target[None]) & np.isfinite(target)[None]
        lower = network_floor(cell, inst, conf, vis.spheres, held, lower, target)
    best_achievable = lower.min(axis=0, initial=np.inf)
    seen = vis.coverage.any(axis=0)
    impossible = seen & (best_achievable > target)
    allowed = vis.coverage & ((lower <= target[None]) | impossible[None])
    prob = _Problem(cell, inst, conf, vis, target, lower, impossible.copy(),
                    _NoiseCache(cell, inst, conf, coverage=vis.coverage))
    over: dict[int, str] = {int(k): _impossible_reason(float(best_achievable[k]), float(budget[k]), m,
                                                       float(floor_best[k]))
                            for k in np.flatnonzero(impossible)}
    unshown, unshown_why, first_best = _chain_witness(prob, allowed, impossible)
    prob.exempt |= unshown  # not held to the target: no program is known to meet it (listed if over)
    held = prob.seen & ~impossible & ~unshown  # held to the target (exempted by a round or not)
    loop = _Rounds(prob, solver, count_solver, allowed, impossible, held, budget, samples, seed,
                   verify_monte_carlo, early_stop, verify_monte_carlo and early_stop and defer_monte_carlo)
    loop.run(max_rounds)
    best_run, rounds = loop.best_run, loop.rounds
    bound, proven = loop.bound, loop.proven
    assert best_run is not None
    _, sol, order, fs, fail, assessed = best_run
    if assessed is None:  # not verified in its round (it failed the linearised check)
        assessed = assess(cell, inst, conf, vis.spheres, order, fs, samples, seed, target)
    met = (np.where(fs >= 0, assessed[0].feature_u95_mm, np.inf) <= target) & \
        ((np.where(fs >= 0, assessed[1].feature_u95_mm, np.inf) <= budget) | (not verify_monte_carlo))
    # held to the target, or exempted by a round (its pairs all dropped), and over in the program kept
    fail = held & ~met
    notes = _not_met_notes(prob, order, fail, first_best)
    over.update({int(k): unshown_why[int(k)] for k in np.flatnonzero(unshown & ~met)})
    res = _result(prob, sol, order, fs, fail, over, best_achievable, rounds, bound, proven, assessed, notes)
    res.budget_mm = budget
    res.target_mm = target
    res.stats.update(_budget_stats(cell, m, int((seen & ~impossible).sum()), int(unshown.sum())))
    return res


class _Rounds:
    """The planning loop's rounds (:func:`plan_with_budget`): each solves, repairs and
    assesses a program, keeps it when it is the best so far, and drops the pairs that failed.
    With ``defer`` the Monte Carlo of a round meeting every feature by the linearised check
    is deferred: the round is taken as verified and the plan goes on; the best program is
    verified at the end, and when it fails there the plan is taken back to that round
    (``pending``: its pairs, exemptions, work and the best program before it) and goes on
    from it with the failures, verifying every round from then on (the rounds as before)."""

    def __init__(self, prob: _Problem, solver: Solver, count_solver: Solver | None, allowed: BoolArray,
                 impossible: BoolArray, held: BoolArray, budget: FloatArray, samples: int, seed: int,
                 verify: bool, early_stop: bool, defer: bool) -> None:
        self.prob, self.solver, self.count_solver = prob, solver, count_solver
        self.allowed, self.impossible, self.held, self.budget = allowed, impossible, held, budget
        self.samples, self.seed, self.verify = samples, seed, verify
        self.early_stop, self.defer = early_stop, defer
        self.bound, self.proven, self.rounds = 0, False, 0
        self.best_run: tuple[tuple[int, int], Solution, IntArray, IntArray, BoolArray, Any] | None = None
        self.pending: tuple[Any, ...] | None = None

    def _assess(self, order: IntArray, fs: IntArray, exempt: BoolArray) -> tuple[Any, BoolArray]:
        """The program's assessment and the features the Monte Carlo finds over the budget."""
        p = self.prob
        assessed = assess(p.cell, p.inst, p.conf, p.vis.spheres, order, fs, self.samples, self.seed, p.budget)
        mc = np.where(fs >= 0, assessed[1].feature_u95_mm, np.inf)  # NaN: over the target, not sampled
        return assessed, ~(mc <= self.budget) & ~exempt & p.seen

    def settle(self, sol: Solution, order: IntArray, fs: IntArray, u95: FloatArray, fail: BoolArray,
               assessed: Any, best: FloatArray) -> bool:
        """The round's outcome kept or not, and the next round's pairs; True: stop."""
        prob, target = self.prob, self.prob.budget
        # the round's score counts every feature held to its target, exempted by a round or not
        over_now = self.held & ((best > target) | (fail if assessed is not None else False))
        log.info("budget round %d: %d stations, %d features over budget", self.rounds, len(order),
                 int(over_now.sum()))
        key = (int(over_now.sum()), len(order))
        improved = self.best_run is None or key < self.best_run[0]
        if improved:
            self.best_run = (key, sol, order, fs, fail, assessed)
        if not improved or (not fail.any() and len(order) <= self.bound):  # no better, or proven: stop
            return True
        if not fail.any():  # met with stations inserted: drop what failed before the repair, re-solve
            order = np.asarray(sol.stations, dtype=np.int64)
            u95 = prob.evaluate(order, self.allowed)[2]
            if not prob.failing(u95.min(axis=0, initial=np.inf)).any():
                return True  # the solver's own program met it (its count is the solver's best)
        _drop_failed(prob, self.allowed, order, u95, fs, fail, self.impossible)  # heuristic step; re-solve
        return False

    def play(self, max_rounds: int) -> None:
        """Rounds until one stops the plan or ``max_rounds`` were played."""
        prob = self.prob
        while self.rounds < max_rounds:
            self.rounds += 1
            best_run = self.best_run
            met_with = best_run[0][1] if self.early_stop and best_run is not None and best_run[0][0] == 0 \
                else None
            got = _round_program(prob, self.solver, self.count_solver if self.early_stop else None,
                                 self.allowed, met_with, None if best_run is None else best_run[0], self.held)
            if got is None:
                return  # the round cannot be kept (logged there)
            sol, order = got
            if self.rounds == 1:
                self.bound, self.proven = sol.station_lower_bound, sol.stations_proven
            fs, best, u95 = prob.evaluate(order, self.allowed)
            fail = prob.failing(best)
            assessed = None
            # the Monte Carlo can only add failures: a round no better by the linearised check alone
            # is no better with it (the round is not kept), so it is verified only when it could be
            lin_key = (int((self.held & (best > prob.budget)).sum()), len(order))
            if self.verify and not fail.any() and (best_run is None or lin_key < best_run[0]
                                                   or not self.early_stop):
                if self.defer:  # taken back to here if the Monte Carlo fails it at the end
                    self.pending = (self.rounds, self.allowed.copy(), prob.exempt.copy(), prob.work, best_run,
                                    (sol, order, fs, u95, best))
                else:
                    assessed, fail = self._assess(order, fs, prob.exempt)
            if self.settle(sol, order, fs, u95, fail, assessed, best):
                return

    def run(self, max_rounds: int) -> None:
        """The rounds, then the deferred Monte Carlo of the best program (and, when it fails,
        the rounds again from that program's round)."""
        self.play(max_rounds)
        while self.defer:
            best_run, pending = self.best_run, self.pending
            assert best_run is not None
            if best_run[5] is not None or best_run[4].any():
                return
            # the best program, taken as verified in its round: its Monte Carlo now
            assert pending is not None and pending[5][1] is best_run[2]
            _, sol, order, fs, _, _ = best_run
            assessed, fail = self._assess(order, fs, pending[2])      # held as in its round
            if not fail.any():
                self.best_run = (best_run[0], sol, order, fs, fail, assessed)
                return
            log.info("budget: the Monte Carlo fails %d features of round %d's program; the plan goes on "
                     "from it", int(fail.sum()), pending[0])
            self.rounds, allowed, exempt, self.prob.work, self.best_run = pending[:5]
            self.allowed, self.prob.exempt = allowed.copy(), exempt.copy()
            self.defer = False
            sol, order, fs, u95, best = pending[5]
            if not self.settle(sol, order, fs, u95, fail, assessed, best):
                self.play(max_rounds)


def _drop_failed(prob: _Problem, allowed: BoolArray, order: IntArray, u95: FloatArray, fs: IntArray,
                 fail: BoolArray, impossible: BoolArray) -> None:
    """Drop from ``allowed`` (in place) the pairs that failed in this program's chain (the
    iteration's heuristic step, module docstring); when only the Monte Carlo failed, the
    failing features' own station pairs (the same round would repeat). Features left with no
    pair get all their covered pairs back and are exempted (measured best effort)."""
    before = int(allowed.sum())
    for t, c in enumerate(order):
        allowed[c, (u95[t] > prob.budget) & ~impossible] = False
    if int(allowed.sum()) == before:  # over by Monte Carlo only: the same round would repeat
        mc_only = np.flatnonzero(fail & (fs >= 0))
        allowed[order[fs[mc_only]], mc_only] = False
    emptied = prob.seen & ~allowed.any(axis=0)
    allowed[:, emptied] = prob.vis.coverage[:, emptied]
    prob.exempt |= emptied


def _budget_stats(cell: Cell, margin: float, achievable: int, unshown: int) -> dict[str, Any]:
    """The budget's settings and counts in the result's stats."""
    out: dict[str, Any] = {
        "budget_margin": margin,
        "budget_bounds": "u95_mm (the 95 % radius of each feature's 3-D position error)",
        "registration_strategy": cell.registration.strategy,
        "budget_features_achievable": achievable}
    if cell.registration.strategy == "chain":  # achievable by the floor, no chain program known to meet
        out["budget_features_without_chain_witness"] = unshown
    return out


def _round_solution(solver: Solver, count_solver: Solver | None, allowed: BoolArray,
                    met_with: int | None) -> Solution | None:
    """The round's solution; None when the round cannot beat a best program that meets every
    feature with ``met_with`` stations: the solver's program has no fewer, and the repair and
    the network completion only insert or append stations (a move keeps the count). The
    count does not depend on the cycle-time search, so ``count_solver`` (none: ``solver``)
    answers first; ``solver`` then gives the round's program."""
    if met_with is None:
        return solver(allowed)
    sol = (count_solver or solver)(allowed)
    if len(sol.stations) >= met_with:
        log.info("budget round: the solver needs %d stations, no fewer than the best program's %d",
                 len(sol.stations), met_with)
        return None
    return solver(allowed) if count_solver is not None else sol


def _round_program(prob: _Problem, solver: Solver, count_solver: Solver | None, allowed: BoolArray,
                   met_with: int | None, best_key: tuple[int, int] | None,
                   held: BoolArray) -> tuple[Solution, IntArray] | None:
    """The round's solution and program (its stations in order after the repair and, under
    ``network``, the completion); None when the round cannot be kept. A later round (a
    ``best_key`` to beat, a ``count_solver``) first plays its count-only program
    (:func:`_probe`): when that cannot beat the best program the round ends there; when it
    beats it with stations the repair inserted (or the completion appended), it is the
    round's program (more stations than the solver's minimum: it claims no minimal count, and
    its order is the repair's, so no cycle-time search is owed to it); when it beats it with
    the solver's count (as given, or with stations moved), the round is solved in full and
    played as the first (a program of the minimal count carries the full cycle-time search)."""
    if best_key is not None and count_solver is not None:
        probe = _probe(prob, count_solver, allowed, met_with, best_key, held)
        if probe is None:
            log.info("budget round: its count-only program, repaired, is no better than the best program")
            return None
        sol, order, work = probe
        if len(order) > len(sol.stations):  # stations inserted or appended: not the solver's count
            return sol, order
        prob.work -= work  # the round is played again from its full solve, with the work it had
        got: Solution | None = solver(allowed)
    else:
        got = _round_solution(solver, count_solver, allowed, met_with)
    if got is None:
        return None  # the solver needs no fewer stations than the best program (logged there)
    repaired = _repaired(prob, got, allowed, met_with)
    if repaired is None:
        log.info("budget round: no program of fewer stations than the best one's after the repair")
        return None
    return got, repaired


def _repaired(prob: _Problem, sol: Solution, allowed: BoolArray, met_with: int | None) -> IntArray | None:
    """The solution's program repaired and, under ``network``, completed (stations that tighten
    the network, :mod:`.network_budget`); None when a best program meets every feature with
    ``met_with`` stations and this one cannot beat it: a round is then kept only with fewer
    stations, and the repair inserts none that would reach that count, so a program one
    station short of it and still failing would need one (the completion only appends)."""
    order = _repair(prob, np.asarray(sol.stations, dtype=np.int64), allowed, stop_at=met_with)
    if met_with is not None and (len(order) >= met_with or (len(order) + 1 >= met_with and prob.failing(
            prob.evaluate(order, allowed)[1]).any())):
        return None
    if prob.cell.registration.strategy == "network":
        order = network_complete(prob, order, allowed, prob.cell.budget.completion_stations)
    return order


def _probe(prob: _Problem, count_solver: Solver, allowed: BoolArray, met_with: int | None,
           best_key: tuple[int, int], held: BoolArray) -> tuple[Solution, IntArray, int] | None:
    """A later round's count-only program (:func:`_round_solution`'s count, in a feasible
    order, no cycle-time search), repaired (and, under ``network``, completed) as the round's
    would be: (solution, program, the work it took) when the program beats the best one's
    ``best_key`` (features held to their target over it, stations) by the linearised check
    (the Monte Carlo only adds failures), with a best program meeting every feature
    (``met_with`` stations) with fewer stations; else None."""
    spent = prob.work
    sol = count_solver(allowed)
    if met_with is not None and len(sol.stations) >= met_with:
        return None
    order = _repaired(prob, sol, allowed, met_with)
    if order is None:
        return None
    best = prob.evaluate(order, allowed)[1]
    if (int((held & (best > prob.budget)).sum()), len(order)) >= best_key:
        return None
    return sol, order, prob.work - spent


def _chain_witness(prob: _Problem, allowed: BoolArray,
                   impossible: BoolArray) -> tuple[BoolArray, dict[int, str], FloatArray | None]:
    """``chain``: the features whose floor is within the target but whose u95 as measured by
    a first station (:func:`first_station_registration`, the same in every program) is over
    it at every configuration: no program is known to meet them under chain (a later
    station's own readings are weighted as at the first, and it inherits the earlier
    stations' errors). With, per feature, why, naming the ``network`` figure of one station
    at its best configuration when that meets the target; and every feature's best
    first-station u95 (+inf where none within its floor's pairs). Other strategies: none."""
    n_f = len(prob.budget)
    if prob.cell.registration.strategy != "chain":
        return np.zeros(n_f, dtype=bool), {}, None
    inst, conf, vis, cell = prob.inst, prob.conf, prob.vis, prob.cell
    pairs = allowed & ~impossible[None] & (prob.lower <= prob.budget[None])
    first = _pair_figures(cell, inst, conf, pairs, [first_station_registration(
        cell, inst, conf, vis.spheres, cell.registration, np.asarray(pairs.any(axis=1), dtype=bool))])[0]
    first_best = first.min(axis=0, initial=np.inf)
    unshown = prob.seen & ~impossible & (first_best > prob.budget)
    ks = np.flatnonzero(unshown)
    if ks.size == 0:
        return unshown, {}, first_best
    at = np.argmin(np.where(pairs[:, ks], prob.lower[:, ks], np.inf), axis=0)
    only = np.zeros_like(pairs)
    only[at, ks] = True
    net = prob.u95(at[:, None], only, strategy="network")[:, 0, ks] if ks.size else np.zeros((0, 0))
    why: dict[int, str] = {}
    for j, k in enumerate(ks):
        text = (f"under chain no program is known to meet it: its u95 measured by a first station "
                f"(registered on its own readings alone) is {first_best[k]:.4f} mm at best, over the "
                f"target {prob.budget[k]:.4f} mm; its floor on the best registration is "
                f"{prob.lower[at[j], k]:.4f} mm")
        if net[j, j] <= prob.budget[k]:
            text += (f"; network registration meets it (u95 {net[j, j]:.4f} mm with one station at its "
                     f"best configuration)")
        why[int(k)] = text
    return unshown, why, first_best


def _not_met_notes(prob: _Problem, order: IntArray, unmet: BoolArray,
                   first_best: FloatArray | None) -> dict[int, str]:
    """Per feature achievable by its floor but not met: what it gets under the declared
    strategy (``chain``: also ``first_best``, its best figure measured by a first station,
    the only one registered on its own readings alone) and which other strategy
    meets it in this same program (``network``; ``nominal`` when every sphere is calibrated)."""
    ks = np.flatnonzero(unmet)
    if ks.size == 0:
        return {}
    # every pair the program's stations see (not the round's allowed pairs: the note is about
    # this program, whichever round's pairs it was planned on)
    only = prob.vis.coverage & unmet[None]
    order = np.asarray(order, dtype=np.int64)
    lines: dict[int, list[str]] = {int(k): [] for k in ks}
    if first_best is not None:
        first = first_best
        for k in ks:
            if np.isfinite(first[k]):
                where = "within" if first[k] <= prob.budget[k] else "over"
                lines[int(k)].append(f"under chain its best u95 as the first station is {first[k]:.4f} mm, "
                                     f"{where} the target; later stations carry the earlier ones' errors")
    if prob.cell.registration.strategy == "network":
        best = prob.lower.min(axis=0, initial=np.inf)
        declared = prob.cell.budget.completion_stations
        limit = (f"appends at most {declared} stations (accuracy.completion_stations) and did not reach it"
                 if declared is not None
                 else "found no further station that improves it (or spent the plan's work limit)")
        for k in ks:
            lines[int(k)].append(f"under network its best u95 (every configuration measured) is "
                                 f"{best[k]:.4f} mm; the completion {limit}")
    cal = prob.cell.registration.calibration_mm(prob.cell.sphere_names)
    others = [s for s in ("network", "nominal") if s != prob.cell.registration.strategy
              and (s != "nominal" or bool(np.isfinite(cal).all()))]
    for strategy in others:
        got = prob.u95(order[None], only, strategy=strategy)[0].min(axis=0, initial=np.inf)
        for k in ks:
            if got[k] <= prob.budget[k]:
                lines[int(k)].append(f"{strategy} registration meets it in this program "
                                     f"(u95 {got[k]:.4f} mm)")
    return {k: "; " + "; ".join(v) for k, v in lines.items() if v}


def _impossible_reason(best: float, budget: float, margin: float, floor: float | None = None) -> str:
    """Why a feature cannot be planned within its target (``floor`` under it: the network's bound is over)."""
    if floor is not None and floor <= budget * (1.0 - margin) < best:
        return (f"no program can meet it under network registration: even the network of every "
                f"configuration gives it u95 {best:.6f} mm at best (a proven bound), over the target "
                f"{budget * (1.0 - margin):.6f} mm; its floor, the station's own sphere readings alone, is "
                f"{floor:.6f} mm")
    if best <= budget:
        return (f"within budget only without the {margin:.0%} margin: its best achievable u95 "
                f"(instrument noise plus the station's own sphere readings, on the best registration) "
                f"is over budget · (1 − margin)")
    return ("no configuration can measure it within budget, even on the best registration "
            "(instrument noise plus the station's own sphere readings)")


def _result(prob: _Problem, sol: Solution, order: IntArray, fs: IntArray, fail: BoolArray,
            over: dict[int, str], best_achievable: FloatArray, rounds: int, bound: int, proven: bool,
            assessed: tuple[Accuracy, Accuracy], notes: dict[int, str]) -> BudgetResult:
    """The chosen program as a Solution, its assessment (linearised, Monte Carlo) and the proof status."""
    vis = prob.vis
    lin, mc = assessed
    for k in np.flatnonzero(fail):
        over.setdefault(int(k), "not met in the programs tried (not proven impossible)"
                        + notes.get(int(k), ""))
    cov_assign = np.zeros_like(vis.coverage)
    meas = np.flatnonzero(fs >= 0)
    cov_assign[order[fs[meas]], meas] = True
    cov_assign[:, fs < 0] = vis.coverage[:, fs < 0]  # unmeasured: keep why (unseen, unreachable)
    met = not any(r.startswith("not met") for r in over.values())
    budget_proven = bool(met and proven and len(order) <= bound)
    stats = {"budget_rounds": rounds, "budget_relaxation_bound": int(bound),
             "budget_features_over": len(over), "budget_proven": budget_proven}
    if not np.array_equal(order, sol.stations):  # stations inserted: its order is not the solver's
        sol.sequence_proven = False
        sol.travel_lower_bound_s = 0.0
    sol.stations = order
    sol.station_lower_bound = int(min(bound, len(order)))
    sol.stations_proven = budget_proven
    if sol.status == OPTIMAL and not budget_proven:
        sol.status = FEASIBLE  # the budget search ran to its end; the count is not proven minimal
    sol.stats = {**sol.stats, "budget": stats}
    return BudgetResult(sol, replace(vis, coverage=cov_assign), lin, mc, prob.budget, best_achievable,
                        dict(sorted(over.items())), rounds, int(bound), budget_proven, stats)
