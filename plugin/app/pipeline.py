"""The pipeline and the API a host script calls: load → plan → export.

    cell = lrplan.load("cell.yaml")                  # or a .usda, or an open Usd.Stage
    program = lrplan.plan(cell, time_limit_s=120)    # sampling → visibility → … → sequencing
    lrplan.export(program, "program.lrp.xml")        # by extension: .json .xml .qif .dmi .usda .png

``plan_stage(stage, layer=...)`` does all three for a DCC's open ``Usd.Stage``.

Every keyword is typed: the planning options are listed once, in :class:`PlanOptions`
(with their defaults in :data:`PLAN_DEFAULTS`), and :func:`run`, :func:`plan` and
:func:`plan_stage` take exactly those, so a misspelt option is a type error for mypy or
an IDE, and a ``TypeError`` at run time. The export options are :class:`ExportOptions`.
"""

from __future__ import annotations

import copy
import dataclasses
import inspect
import json
import logging
import os
import time
import weakref
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final, TypedDict, Unpack

from ..accuracy.budget import BudgetResult, plan_with_budget, tolerance_spans_mm
from ..accuracy.uncertainty import Accuracy, accuracy_stats, chain_of_program, linearised, with_accuracy
from ..assembly.program import Program, assemble, stat_items
from ..errors import FormatError
from ..files.usdschema import StageUnits
from ..model.cell import Cell, Feature, require_features, validate_cell
from ..model.instrument import Instrument, budgets_mm, validate_budget
from ..model.kinematics import Configurations, grid, motion_of
from ..model.plausibility import warn_scale
from ..sampling.adaptive import AdaptiveOptions, AdaptiveResult, recheck_stations, refine
from ..solve.flow import INTERRUPTED, TIME_LIMIT, Solution, solve
from ..visibility.engine import Visibility, VisibilityEngine, compute_visibility
from ..visibility.fallback import try_next_patterns
from ..visibility.onpart import left_out_stats, place_on_part
from .cancel import CancelToken

if TYPE_CHECKING:
    from pxr import Sdf, Usd

log = logging.getLogger(__name__)

#: progress callback: (phase "load" | "visibility" | "adaptive" | "solve" | "export", done, total)
Progress = Callable[[str, int, int], None]


class PlanOptions(TypedDict, total=False):
    """The planning options of :func:`run`, :func:`plan` and :func:`plan_stage`: the one list.

    A new option is one line here and its default in :data:`PLAN_DEFAULTS`; :func:`run`
    receives it in its ``settings`` mapping.
    """

    #: solver method name (None: lrplan picks; see lrplan.solve.flow)
    method: str | None
    #: wall-clock budget of the exact solve, seconds (the answer says whether it is proven)
    time_limit_s: float
    #: samples of the track z and of the table angle θ (None: the cell's sampling)
    n_z: int | None
    n_theta: int | None
    #: sampling steps, mm and degrees (None: the cell's sampling)
    z_step_mm: float | None
    theta_step_deg: float | None
    #: ray engine: "auto", "embree" or "numpy"
    engine: str
    #: called as progress(phase, done, total)
    progress: Progress | None
    #: accuracy budget, U95 of each feature's position (mm): every feature / per feature
    #: name (wins); tolerance / ratio for features with a tolerance (default: the cell's)
    max_uncertainty_mm: float | None
    feature_max_uncertainty_mm: Mapping[str, float] | None
    #: budgets from the features' tolerances: U95 ≤ span / (2 · test_uncertainty_ratio)
    budget_from_tolerances: bool | None
    test_uncertainty_ratio: float | None
    #: adaptive sampling from the grid (lrplan.sampling.adaptive; None: the cell's sampling.adaptive)
    adaptive: bool | None
    #: adaptive: also try the exact lower bound over the finest lattice (lrplan.sampling.lattice.certify)
    certify_lattice: bool
    #: what the time limit is read from (s, monotonic; default the process's clock): a host's
    #: or a test's own, e.g. a frozen one, so that no result depends on the machine's speed
    clock: Callable[[], float]
    #: cancels the run from another thread (lrplan.app.execution: the solve keeps its best program)
    cancel: CancelToken | None


PLAN_DEFAULTS: Final[PlanOptions] = {
    "method": None, "time_limit_s": 300.0, "n_z": None, "n_theta": None, "z_step_mm": None,
    "theta_step_deg": None, "engine": "auto", "progress": None,
    "max_uncertainty_mm": None, "feature_max_uncertainty_mm": None,
    "budget_from_tolerances": None, "test_uncertainty_ratio": None, "adaptive": None,
    "certify_lattice": False, "clock": time.perf_counter, "cancel": None,
}


class ExportOptions(TypedDict, total=False):
    """Options of :func:`export`; each format takes only its own (others are refused)."""

    #: png: the visibility of the run (lrplan.run(...).visibility) for the configuration map
    visibility: Visibility | None
    #: png: resolution
    dpi: int
    #: json: indentation (None: one line)
    indent: int | None
    #: usd: the cell's USD stage the plan goes over (default: the program's source)
    stage_path: str | os.PathLike[str] | None
    #: usd: also write the flattened stage
    flatten: bool
    #: usd: the cell, to write its geometry as USD when it did not come from a USD stage
    cell: Cell | None


@dataclass
class Planned:
    """Everything one planning run produced, with wall times per phase (s)."""

    cell: Cell
    configurations: Configurations
    visibility: Visibility
    solution: Solution
    program: Program
    timings: dict[str, float] = field(default_factory=dict)
    accuracy: Accuracy | None = None        # linearised uncertainties of the program
    budget: BudgetResult | None = None      # with an accuracy budget: what planning found


# The cell each planned Program came from, by the program's id (a Program keeps a summary
# of its cell, CellInfo; export() needs the geometry): an entry goes with its program.
_PLANNED_CELLS: dict[int, tuple[weakref.ref[Program], Cell]] = {}


def _remember_cell(program: Program, cell: Cell) -> Program:
    key = id(program)
    _PLANNED_CELLS[key] = (weakref.ref(program, lambda _r: _PLANNED_CELLS.pop(key, None)), cell)
    return program


def cell_of(program: Program) -> Cell | None:
    """The cell ``program`` was planned from in this process (None: read from a file, or
    built elsewhere): what :func:`export` writes the geometry of (USD, HTML)."""
    entry = _PLANNED_CELLS.get(id(program))
    return entry[1] if entry is not None and entry[0]() is program else None


def plan_settings(options: Mapping[str, Any], caller: str = "run") -> dict[str, Any]:
    """The options with their defaults; an unknown name is a TypeError, as for any keyword."""
    unknown = [k for k in options if k not in PLAN_DEFAULTS]
    if unknown:
        raise TypeError(f"{caller}() got an unexpected keyword argument {unknown[0]!r} "
                        f"(planning options: {', '.join(PLAN_DEFAULTS)})")
    return {**PLAN_DEFAULTS, **options}


#: features given to :func:`load` / :func:`plan_stage`: a features file (QIF, CSV, YAML, a USD
#: stage's feature prims) or Feature objects (lrplan.build.feature)
FeaturesArg = str | os.PathLike[str] | Sequence[Feature]


def with_features(cell: Cell, features: FeaturesArg) -> Cell:
    """The cell with ``features`` instead of its own (a DCC scene carries geometry and
    spheres; the features come from a QIF or are picked): a file is read in mm."""
    from .. import importers

    if isinstance(features, str | os.PathLike):
        found = importers.read_features(features)
        cell.inputs = [*cell.inputs, os.path.abspath(os.fspath(features))]
        what = os.fspath(features)
    else:
        found = list(features)
        what = "the features given"
    if cell.features:
        log.info("%s: its %d features are replaced by %d from %s", cell.source or cell.name,
                 len(cell.features), len(found), what)
    cell.features = found
    return cell


def load(source: str | os.PathLike[str] | Usd.Stage, *, units: StageUnits | None = None,
         include_invisible: bool = False, include_purposes: Iterable[str] | None = None,
         features: FeaturesArg | None = None, progress: Progress | None = None) -> Cell:
    """A Cell from a file path (YAML cell file, USD stage) or an open ``Usd.Stage``.

    ``units``, ``include_invisible`` and ``include_purposes`` are for USD stages (see
    :func:`lrplan.importers.usd.read_cell`); a YAML cell refuses them. ``features``: a
    features file or Feature objects used instead of the cell's own (:func:`with_features`).
    A cell without features is a CellError; implausible units are warnings (lrplan.model.plausibility).
    ``progress("load", done, 4)``: opened, features, checked, plausibility.
    """
    from .. import importers

    options: dict[str, Any] = {}
    if units is not None:
        options["units"] = units
    if include_invisible:
        options["include_invisible"] = True
    if include_purposes is not None:
        options["include_purposes"] = tuple(include_purposes)
    step = (lambda k: progress("load", k, 4)) if progress is not None else (lambda k: None)
    step(0)
    if isinstance(source, str | os.PathLike):
        cell = importers.read_cell(source, **options)
    else:
        from ..importers import usd

        cell = usd.read_cell(source, **options)
    step(1)
    if features is not None:
        cell = with_features(cell, features)
    step(2)
    cell = require_features(validate_cell(cell))
    step(3)
    warn_scale(cell)  # implausible units or up axis: a warning naming the likely cause
    step(4)
    return cell


def _visibility_reaching(cell: Cell, conf: Configurations, engine: Any, progress: Any,
                         moved: list[str]) -> Visibility:
    """The grid's visibility, after the unseen derived features tried the strategy's next
    patterns (lrplan.visibility.fallback; what moved is appended to ``moved``)."""
    vis = compute_visibility(cell, conf, engine=engine, progress=progress)
    moved += try_next_patterns(cell, conf, vis, engine)
    return vis


def _working_copy(cell: Cell) -> Cell:
    """A copy to validate and plan: validation normalises directions and arrays by assignment,
    so copies of the cell's parts (not of their arrays) keep the caller's cell as it was."""
    out = copy.copy(cell)
    for f in dataclasses.fields(cell):
        value = getattr(cell, f.name)
        if isinstance(value, list):
            setattr(out, f.name, [copy.copy(item) for item in value])
        elif dataclasses.is_dataclass(value):
            setattr(out, f.name, copy.copy(value))
    return out


def _with_budget_options(cell: Cell, o: Mapping[str, Any]) -> Cell:
    """The cell with the budget options over its ``accuracy`` budget (checked): a copy when
    an option is given — the caller's cell and its budget are never changed."""
    b = cell.budget
    changes: dict[str, Any] = {}
    if o["max_uncertainty_mm"] is not None:
        changes["max_uncertainty_mm"] = o["max_uncertainty_mm"]
    if o["feature_max_uncertainty_mm"]:
        changes["feature_max_uncertainty_mm"] = {**b.feature_max_uncertainty_mm,
                                                 **o["feature_max_uncertainty_mm"]}
    if o["budget_from_tolerances"] is not None:
        changes["from_tolerances"] = bool(o["budget_from_tolerances"])
    if o["test_uncertainty_ratio"] is not None:
        changes["test_uncertainty_ratio"] = o["test_uncertainty_ratio"]
    if not changes:
        return cell
    budget = dataclasses.replace(b, **changes)
    validate_budget(budget, cell.feature_names, "planning options")
    return dataclasses.replace(cell, budget=budget)


def _guarded(progress: Progress | None, token: CancelToken | None) -> Progress | None:
    """``progress`` that first stops a cancelled run before the solve (no program exists yet:
    lrplan.app.execution.Cancelled); the solve itself is stopped through its clock."""
    if token is None:
        return progress

    def guarded(phase: str, done: int, total: int) -> None:
        if phase != "solve":
            token.check(phase)
        if progress is not None:
            progress(phase, done, total)
    return guarded


def _prepared(cell: Cell, o: Mapping[str, Any]) -> tuple[Cell, list[str]]:
    """A working copy of the cell to plan (the caller's cell stays as it was), validated,
    with the budget options, and every target on the part (given ones checked, derived
    ones placed: the notes say which)."""
    cell = _with_budget_options(require_features(validate_cell(_working_copy(cell))), o)
    moved = place_on_part(cell)
    warn_scale(cell)
    return cell, moved


def run(cell: Cell, **options: Unpack[PlanOptions]) -> Planned:
    """Plan a cell and keep the intermediate results (for reports, figures and studies).

    With an accuracy budget (``max_uncertainty_mm`` …, or the cell's ``accuracy`` block)
    the program is the fewest stations meeting it (:mod:`lrplan.accuracy.budget`); without one the
    usual program. Either way the predicted uncertainties come with it (``accuracy``).

    With ``adaptive`` (default: the cell's ``sampling.adaptive``) the grid is the coarse
    start of adaptive sampling (:mod:`lrplan.sampling.adaptive`); stations off it are marked.
    """
    o = plan_settings(options)
    t0 = time.perf_counter()  # the run's total counts the working copy's checks and on-part probe
    cell, moved = _prepared(cell, o)
    timings: dict[str, float] = {"prepare_s": time.perf_counter() - t0}
    token: CancelToken | None = o["cancel"]
    progress = _guarded(o["progress"], token)
    if token is not None:
        token.check("planning")
    # what the time limit is read from; a cancelled token stops the solve as its time limit would
    clock = o["clock"] if token is None else token.clock(o["clock"])
    t_vis, t0_limit = time.perf_counter(), clock()
    conf = grid(cell, n_z=o["n_z"], n_theta=o["n_theta"], z_step_mm=o["z_step_mm"],
                theta_step_deg=o["theta_step_deg"])
    log.info("sampled %d configurations (%d z × %d θ)", len(conf), conf.n_z, conf.n_theta)

    def vis_progress(done: int, total: int) -> None:
        if progress:
            progress("visibility", done, total)

    sampled: AdaptiveResult | None = None
    engine: str | VisibilityEngine = o["engine"]
    if cell.sampling.adaptive if o["adaptive"] is None else o["adaptive"]:
        engine = VisibilityEngine(cell, o["engine"])  # its scenes serve every round and the recheck
        sampled = refine(cell, conf, options=AdaptiveOptions.of(cell.sampling, o["certify_lattice"]),
                         method=o["method"], time_limit_s=o["time_limit_s"], engine=engine, clock=clock,
                         progress=(lambda r, n: progress("adaptive", r, n)) if progress else None)
        conf, vis = sampled.configurations, sampled.visibility
    else:
        vis = _visibility_reaching(cell, conf, o["engine"], vis_progress, moved)
    timings["visibility_s"] = time.perf_counter() - t_vis
    log.info("visibility done in %.2f s: %d of %d features covered by some configuration; solving",
             timings["visibility_s"], int(vis.coverage.any(axis=0).sum()), vis.coverage.shape[1])
    t1 = time.perf_counter()

    def solve_progress(done: int, total: int) -> None:
        if progress:
            progress("solve", done, total)

    # adaptive rounds count against the time limit too
    left = o["time_limit_s"] - (clock() - t0_limit) if sampled is not None else o["time_limit_s"]
    # no floor: a limit already spent stops the solve after its first (greedy) program,
    # reported as time_limit, rather than solving past the user's limit
    kwargs: dict[str, Any] = {"time_limit_s": max(0.0, left), "progress": solve_progress, "clock": clock}
    if o["method"]:
        kwargs["method"] = o["method"]
    motion = motion_of(cell, conf)
    budget = None
    if cell.budget.active:
        budget = plan_with_budget(
            cell, cell.instrument, conf, vis,
            budgets_mm(cell.budget, cell.feature_names, tolerance_spans_mm(cell)),
            lambda cov: solve(cov, vis.spheres, cell.n_s, motion, **kwargs),
            samples=cell.budget.samples, seed=cell.budget.seed,
            count_solver=lambda cov: solve(cov, vis.spheres, cell.n_s, motion, count_only=True, **kwargs))
        solution = budget.solution
        assigned = budget.assignment_visibility
    else:
        solution = solve(vis.coverage, vis.spheres, cell.n_s, motion, **kwargs)
        if sampled is not None:  # each station's visibility exactly at its own (z, θ)
            vis, changed = recheck_stations(cell, vis, solution.stations, engine)
            if changed:
                solution = solve(vis.coverage, vis.spheres, cell.n_s, motion, **kwargs)
        assigned = vis
    if token is not None and token.cancelled and solution.status == TIME_LIMIT:
        solution.status = INTERRUPTED  # the best program found, with its bound and gap
    if sampled is not None:
        solution.stats.update(sampled.stats(solution))
    timings["solve_s"] = time.perf_counter() - t1
    program = assemble(cell, assigned, solution, None if sampled is None else ~sampled.coarse)
    accuracy = budget.linearised if budget else linearised(chain_of_program(cell, cell.instrument, program))
    program = with_accuracy(program, accuracy, cell.feature_names, budget.budget_mm if budget else None)
    # where the U95 figures' noise model comes from: a stat in every program
    default_model = cell.instrument == Instrument()
    stats = {**{k: json.loads(v) for k, v in program.stats},
             "instrument_model": ("lrplan defaults (not a verified datasheet figure)" if default_model
                                  else "declared by the cell"),
             **accuracy_stats(cell)}
    stats.update(left_out_stats(cell, moved, {u.name for u in program.unreached if u.what == "feature"}))
    if budget:
        stats["budget"] = budget.report(cell.feature_names)
        if default_model:
            log.warning("instrument: the budget is checked against lrplan's default noise model, not a "
                        "verified datasheet figure; declare your instrument's figures (accuracy.instrument "
                        "in the cell file, inspection:instrument:* in USD)")
    program = dataclasses.replace(program, stats=stat_items(stats))
    timings["total_s"] = time.perf_counter() - t0
    _remember_cell(program, cell)
    log.info("planned %d stations (bound %d, status %s) in %.2f s", program.n_stations,
             program.station_lower_bound, program.status, timings["total_s"])
    return Planned(cell, conf, vis, solution, program, timings, accuracy, budget)


def plan(cell: Cell, **options: Unpack[PlanOptions]) -> Program:
    """The optimal ordered program of a cell (the options: :class:`PlanOptions`)."""
    plan_settings(options, "plan")
    return run(cell, **options).program


def export(program: Program, path: str | os.PathLike[str], *, fmt: str | None = None,
           progress: Progress | None = None, **options: Unpack[ExportOptions]) -> None:
    """Write a program; the format follows the extension (or ``fmt``).

    An option the format does not take is a FormatError (a typo is a type error). A program
    planned in this process knows its cell (:func:`cell_of`): the formats that write geometry
    (USD: the cell's stage under the plan layer, HTML: the 3D scene) take it without ``cell=``.
    ``progress("export", done, 2)``: checked, written.
    """
    from .. import exporters

    writer = exporters.format_for(path, fmt)
    known = cell_of(program)
    if known is not None and "cell" not in options and "cell" in inspect.signature(writer.write).parameters:
        options = {**options, "cell": known}
    try:
        inspect.signature(writer.write).bind(program, path, **options)
    except TypeError:
        params = [n for n, p in inspect.signature(writer.write).parameters.items()
                  if p.kind is inspect.Parameter.KEYWORD_ONLY]
        bad = [k for k in options if k not in params]
        raise FormatError(f"the {writer.name} format takes no option {', '.join(map(repr, bad))}",
                          where=str(path), hint=f"its options: {', '.join(params) or 'none'}") from None
    if progress is not None:
        progress("export", 1, 2)
    writer.write(program, path, **options)
    if progress is not None:
        progress("export", 2, 2)


def plan_stage(stage: Usd.Stage, *, layer: Sdf.Layer | None = None, annotate: bool = True,
               units: StageUnits | None = None, features: FeaturesArg | None = None,
               **options: Unpack[PlanOptions]) -> Program:
    """Plan an open ``Usd.Stage`` as a DCC host gives it.

    With ``annotate`` the plan is authored into ``layer`` (an ``Sdf.Layer``; the stage's
    current edit target by default) — the stage's other layers are not touched.
    ``units`` overrides the units the stage declares (see :func:`lrplan.files.usdschema.resolve_units`);
    the plan is read and written in the same units. ``features``: a features file or Feature
    objects instead of the stage's feature prims (:func:`with_features`).
    """
    from ..exporters import usd as usd_export
    from ..importers import usd as usd_import

    plan_settings(options, "plan_stage")
    cell = usd_import.read_cell(stage, units=units)
    if features is not None:
        cell = with_features(cell, features)
    cell = require_features(validate_cell(cell))
    program = plan(cell, **options)
    if annotate:
        usd_export.annotate(program, stage, layer, units=units)
    return program


__all__ = ["FeaturesArg", "cell_of", "with_features",
           "ExportOptions", "PLAN_DEFAULTS", "PlanOptions", "Planned", "Progress", "export", "load", "plan",
           "plan_settings", "plan_stage", "run"]


def import_step(step_path: str | os.PathLike[str], features_path: str | os.PathLike[str],
                cell_path: str | os.PathLike[str], out_path: str | os.PathLike[str], *,
                tol_linear_mm: float | None = None, translate_mm: Any = None,
                rotate_deg: float = 0.0, **options: Any) -> Path:
    """:func:`lrplan.importers.step.step_cell` written as a USD stage with the inspection schema; its path
    (``options``: step_cell's placement and cell-file keywords).

    The output may be none of the files read: the STEP, the features, the cell file and
    the files that one names (checked before the part is tessellated).
    """
    from ..exporters.usdcell import write_cell
    from ..files.io import check_output
    from ..importers.step import step_cell, step_inputs

    check_output(out_path, step_inputs(step_path, features_path, cell_path))
    cell = step_cell(step_path, features_path, cell_path, tol_linear_mm=tol_linear_mm,
                     translate_mm=translate_mm, rotate_deg=rotate_deg, **options)
    return Path(write_cell(cell, out_path))
