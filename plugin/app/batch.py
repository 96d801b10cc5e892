"""``lrplan batch``: plan many cells, one program each, with a summary of all.

The client loads every cell (so a bad file is reported at once, with its name) and sends
the cell to a worker as data: workers need no access to the cells' files. The worker
plans; the program comes back and the client writes it, as each one finishes. The
summary (terminal, ``summary.csv``, ``summary.json``) has one row per cell: stations,
proven, cycle time, time taken, status, and whether the cell needed a retry.
"""

from __future__ import annotations

import argparse
import csv
import glob
import io
import json
import logging
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any

from ..errors import LrplanError

if TYPE_CHECKING:      # the CLI builds its parser from here: the heavy modules load on use
    from ..assembly.program import Program
    from ..model.cell import Cell
    from ..visibility.engine import Visibility
    from .distributed import Outcome

log = logging.getLogger(__name__)

CELL_SUFFIXES = (".yaml", ".yml", ".usda", ".usdc", ".usd", ".usdz")
DEFAULT_FORMATS = ("lrp.xml", "json")
SUMMARY_FILES = ("summary.csv", "summary.json")
SUMMARY_COLUMNS = ("cell", "source", "status", "stations", "bound", "proven", "cycle_s", "seconds",
                   "retried", "error", "run")


def find_cells(arguments: Sequence[str]) -> list[Path]:
    """Cell files named by files, folders (their cell files, not recursive) or glob patterns."""
    found: list[Path] = []
    for arg in arguments:
        path = Path(arg)
        if path.is_dir():
            found += sorted(p for p in path.iterdir() if p.suffix.lower() in CELL_SUFFIXES and p.is_file())
        elif path.exists():
            found.append(path)
        elif glob.has_magic(arg):
            for match in sorted(glob.glob(arg, recursive=True)):
                found += find_cells([match]) if Path(match).is_dir() else [Path(match)]
        else:
            raise LrplanError("no such cell file, folder or pattern", where=arg)
    unique: dict[Path, Path] = {}
    for p in found:
        unique.setdefault(p.resolve(), p)
    if not unique:
        raise LrplanError("no cell files found", where=" ".join(arguments),
                          hint=f"cell files end in {', '.join(CELL_SUFFIXES)}")
    return list(unique.values())


def output_names(cells: Sequence[Path]) -> list[str]:
    """One output name per cell: its path below the cells' common folder, '-' for '/', no suffix."""
    resolved = [p.resolve() for p in cells]
    common = Path(os.path.commonpath([p.parent for p in resolved]))
    names = ["-".join(p.relative_to(common).with_suffix("").parts) for p in resolved]
    if len(set(names)) < len(names):  # a.yaml beside a.usda: keep the suffix
        names = ["-".join(p.relative_to(common).parts).replace(".", "-") for p in resolved]
    return names


@dataclass
class CellPlan:
    """What a worker sends back for one cell: the program and, for figures, its visibility."""

    program: Program
    visibility: Visibility | None
    timings: dict[str, float] = field(default_factory=dict)
    seconds: float = 0.0
    cpu_s: float = 0.0  # CPU time of the planning thread (benchmarks: parallelism = Σ cpu_s / wall)
    process_cpu_s: float = 0.0  # CPU time of its process meanwhile, every thread (the ray casts' too)


def plan_cell(cell: Cell, options: dict[str, Any], keep_visibility: bool) -> CellPlan:
    """Plan one cell (runs on a worker; the cell arrives as data)."""
    from .pipeline import run

    t0, cpu0, all0 = time.perf_counter(), time.thread_time(), time.process_time()
    planned = run(cell, **options)
    return CellPlan(planned.program, planned.visibility if keep_visibility else None, planned.timings,
                    time.perf_counter() - t0, time.thread_time() - cpu0, time.process_time() - all0)


def planning_work(cell: Cell, options: dict[str, Any]) -> float:
    """A cell's expected planning work with these options, to start a batch's largest cells
    first: the rays of its grid (lrplan.model.kinematics.estimate_grid, the sampling as
    ``grid`` takes it from the options and the cell); 0 for a sampling step that cannot be
    counted (its task fails at once)."""
    from ..model.kinematics import _axis_count, estimate_grid

    s, tt, tr = cell.sampling, cell.turntable, cell.track
    z_step, t_step = options.get("z_step_mm"), options.get("theta_step_deg")
    n_z = options.get("n_z") if options.get("n_z") is not None else (s.n_z if z_step is None else None)
    n_t = options.get("n_theta") if options.get("n_theta") is not None else (
        s.n_theta if t_step is None else None)
    full_circle = tt.theta_max_deg - tt.theta_min_deg >= 360.0 - 1e-9
    try:  # the counts grid() samples, without allocating them
        nz = _axis_count(tr.z_min_mm, tr.z_max_mm, z_step or s.z_step_mm, n_z, False, "sampling")
        nt = _axis_count(tt.theta_min_deg, tt.theta_max_deg, t_step or s.theta_step_deg, n_t, full_circle,
                         "sampling")
    except (LrplanError, TypeError, ZeroDivisionError):  # no step, or a step of 0
        return 0.0
    return float(estimate_grid(cell, nz, nt).rays)


@dataclass
class BatchJob:
    """One cell of a batch: where it came from, its output stem, and the loaded cell (or why not)."""

    name: str
    source: str
    cell: Cell | None
    error: str | None = None


def load_jobs(cells: Sequence[Path]) -> list[BatchJob]:
    """Load every cell here; a file that does not load is a failed job, not a stop."""
    from .pipeline import load

    jobs = []
    for name, path in zip(output_names(cells), cells, strict=True):
        try:
            jobs.append(BatchJob(name, str(path), load(path)))
        except LrplanError as exc:
            jobs.append(BatchJob(name, str(path), None, str(exc)))
    return jobs


def summary_row(job: BatchJob, outcome: Outcome | None) -> dict[str, Any]:
    """The summary's row for one cell (numbers rounded: cycle 0.01 s, time 0.1 s)."""
    row: dict[str, Any] = dict.fromkeys(SUMMARY_COLUMNS)
    row.update(cell=job.name, source=job.source, retried=bool(outcome and outcome.retried))
    if job.error is not None or outcome is None:
        row.update(status="error", error=job.error)
    elif outcome.state == "failed":
        row.update(status="error", error=outcome.error)
    elif outcome.state == "cancelled":
        row.update(status="cancelled", error="interrupted before it finished")
    else:
        from ..exporters.identity import run_identity

        p: Program = outcome.result.program
        row.update(run=run_identity(p), status="infeasible" if p.partial else p.status, stations=p.n_stations,
                   bound=p.station_lower_bound, proven=p.stations_proven, cycle_s=round(p.cycle_s, 2),
                   seconds=round(outcome.result.seconds, 1))
        if p.partial:
            row["error"] = f"{sum(1 for u in p.unreached if u.what == 'feature')} features cannot be measured"
    return row


def exit_code(rows: Sequence[dict[str, Any]], interrupted: bool) -> int:
    """1 if a cell failed, 2 if one is infeasible (partial program), 3 if a time limit or
    Ctrl-C stopped one, else 0 (the codes of ``lrplan plan``, worst first)."""
    statuses = {r["status"] for r in rows}
    if "error" in statuses:
        return 1
    if "infeasible" in statuses:
        return 2
    if interrupted or statuses & {"time_limit", "interrupted", "cancelled"}:
        return 3
    return 0


def summary_csv(rows: Sequence[dict[str, Any]]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(SUMMARY_COLUMNS), lineterminator="\n")
    writer.writeheader()
    writer.writerows({k: ("" if r[k] is None else r[k]) for k in SUMMARY_COLUMNS} for r in rows)
    return buf.getvalue()


def write_summary(rows: Sequence[dict[str, Any]], directory: Path, interrupted: bool,
                  inputs: Sequence[str], finished: bool = True) -> list[str]:
    """summary.csv and summary.json; ``finished`` False while the batch runs (and so after a kill)."""
    from ..files.io import write_text_atomic

    csv_path, json_path = (directory / name for name in SUMMARY_FILES)
    write_text_atomic(csv_path, summary_csv(rows), list(inputs))
    doc = {"cells": len(rows), "finished": finished, "failed": sum(r["status"] == "error" for r in rows),
           "retried": [r["cell"] for r in rows if r["retried"]], "interrupted": interrupted,
           "rows": list(rows)}
    write_text_atomic(json_path, json.dumps(doc, indent=1, ensure_ascii=False) + "\n", list(inputs))
    return [str(csv_path), str(json_path)]


def output_paths(directory: Path, name: str, formats: Sequence[str]) -> list[str]:
    return [str(directory / f"{name}.{fmt.lstrip('.')}") for fmt in formats]


def pending_row(job: BatchJob) -> dict[str, Any]:
    """A cell's row before it is planned (in the summary of an unfinished batch)."""
    row: dict[str, Any] = dict.fromkeys(SUMMARY_COLUMNS)
    row.update(cell=job.name, source=job.source, retried=False,
               status="error" if job.error is not None else "pending", error=job.error)
    return row


def run_batch(jobs: Sequence[BatchJob], directory: Path, formats: Sequence[str], options: dict[str, Any],
              *, workers: int | None = None, scheduler: str | None = None,
              progress: Any = None, note: Any = None) -> tuple[list[dict[str, Any]], bool]:
    """Plan the jobs (here or on a cluster), write each program as it arrives; (rows, interrupted).

    The summary is written first (every cell "pending", ``finished`` false), again after
    each cell, and last with ``finished`` true: a killed batch's summary says it is
    unfinished and which cells were written. A killed earlier batch's half-renamed sets
    are finished and its temporary files removed first (lrplan.app.outputs.prepare_folders).
    """
    from ..files.io import check_not_input
    from .outputs import WriteInterrupted, prepare_folders, write_all

    inputs = [j.source for j in jobs]
    for j in jobs:  # before planning: no output may land on an input
        for out in [*output_paths(directory, j.name, formats), *SUMMARY_FILES]:
            check_not_input(directory / out, inputs)
    prepare_folders([str(directory / SUMMARY_FILES[0])])
    runnable = [j for j in jobs if j.cell is not None]
    keep_vis = any(fmt.lower().endswith(("png", "html")) for fmt in formats)  # figures need the matrices
    by_name = {j.name: j for j in runnable}
    rows = {j.name: pending_row(j) for j in jobs}
    write_summary(list(rows.values()), directory, False, inputs, finished=False)

    def write(outcome: Outcome) -> None:
        job = by_name[outcome.key]
        if outcome.state == "done":
            res = outcome.result
            planned = SimpleNamespace(program=res.program, visibility=res.visibility, cell=job.cell)
            try:
                write_all(planned, output_paths(directory, job.name, formats))
            except WriteInterrupted as exc:
                if not exc.committed:
                    outcome.state, outcome.error = "cancelled", "interrupted while writing its program"
                rows[job.name] = summary_row(job, outcome)
                raise KeyboardInterrupt from None
            except (LrplanError, OSError) as exc:  # this cell's outputs failed, not the batch
                outcome.state, outcome.error = "failed", f"writing its program: {exc}"
        rows[job.name] = summary_row(job, outcome)
        write_summary(list(rows.values()), directory, False, inputs, finished=False)
        if outcome.state == "done" and outcome.result.program.status == "interrupted":
            raise KeyboardInterrupt  # the solver took this process's Ctrl-C

    from .distributed import run_auto

    outcomes = run_auto(plan_cell, [(j.name, (j.cell, options, keep_vis)) for j in runnable],
                        workers=workers, scheduler=scheduler, progress=progress, on_done=write, note=note,
                        cost=[planning_work(j.cell, options) for j in runnable if j.cell is not None])
    interrupted = any(o.state == "cancelled" for o in outcomes)
    by_job = {o.key: o for o in outcomes}
    final = [summary_row(j, by_job.get(j.name)) for j in jobs]
    write_summary(final, directory, interrupted, inputs)
    return final, interrupted


# -- the command ----------------------------------------------------------------------
def add_batch_parser(sub: Any, parents: Sequence[argparse.ArgumentParser]) -> None:
    """``lrplan batch``: wired into the CLI's subcommands."""
    b = sub.add_parser("batch", parents=list(parents), help="plan many cells (here or on a dask cluster)")
    b.add_argument("cells", nargs="+", help="cell files, folders of cell files, or glob patterns")
    b.add_argument("-o", "--output", required=True, metavar="DIR", help="output folder (made if missing)")
    b.add_argument("--format", nargs="+", default=list(DEFAULT_FORMATS), metavar="EXT",
                   help="program formats by extension (default: lrp.xml json; also qif dmi usda png html)")
    add_cluster_arguments(b)
    b.add_argument("--samples", type=int, help="samples per axis (overrides the cells' steps)")
    b.add_argument("--z-step", type=float, help="z sampling step, mm")
    b.add_argument("--theta-step", type=float, help="θ sampling step, degrees")
    b.add_argument("--max-uncertainty", type=float, metavar="MM",
                   help="U95 budget of every feature's position, mm (as lrplan plan)")
    b.add_argument("--adaptive", action="store_true", help="adaptive sampling (as lrplan plan)")
    b.set_defaults(func=cmd_batch)


def add_cluster_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="worker processes of a local dask cluster (1: in this process; default: in this "
                        "process unless the work repays starting one worker a core; needs lrplan[cluster])")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="submit to this dask scheduler (default: $DASK_SCHEDULER_ADDRESS, else embedded)")


def cmd_batch(args: argparse.Namespace) -> int:
    from .. import exporters
    from .console import Progress, console, plan_options

    for fmt in args.format:
        exporters.format_for(f"x.{fmt.lstrip('.')}")  # an unknown format fails before planning
    if args.workers is not None and args.workers < 1:
        raise LrplanError("--workers must be at least 1", where="--workers")
    directory = Path(args.output)
    directory.mkdir(parents=True, exist_ok=True)
    jobs = load_jobs(find_cells(args.cells))
    show = not args.json and not args.quiet
    notes: list[str] = []
    with Progress(show) as bar:
        rows, interrupted = run_batch(jobs, directory, args.format, plan_options(args), workers=args.workers,
                                      scheduler=args.scheduler,
                                      progress=lambda done, total: bar("cells", done, total),
                                      note=notes.append)
    code = exit_code(rows, interrupted)
    if args.json:
        print(json.dumps({"rows": rows, "interrupted": interrupted, "exit_code": code,
                          "summary": [str(directory / "summary.csv"), str(directory / "summary.json")]}))
    elif show:
        _print_summary(rows, interrupted, directory, console())
        for text in notes:  # where the cells were planned, and how to get workers
            console().print(text, markup=False, soft_wrap=True)
    return code


#: the batch table's columns; dropped in BATCH_DROP's order on a narrow terminal (the cell,
#: its status, stations and cycle tell the rows apart and stay; summary.csv has them all)
BATCH_COLUMNS = {"cell": "cell", "status": "status", "stations": "stations", "bound": "bound",
                 "proven": "proven", "cycle_s": "cycle s", "seconds": "time s", "retried": "retried"}
BATCH_DROP = ("retried", "seconds", "bound", "proven")


def _print_summary(rows: Sequence[dict[str, Any]], interrupted: bool, directory: Path, con: Any) -> None:
    from rich import box
    from rich.markup import escape
    from rich.table import Table

    from .console import fit_columns

    def text(v: Any) -> str:
        return "—" if v is None else ("yes" if v else "no") if isinstance(v, bool) else str(v)

    texts = [{k: text(r[k]) for k in BATCH_COLUMNS} for r in rows]
    shown = fit_columns(BATCH_COLUMNS, texts, BATCH_DROP)
    t = Table(title=f"lrplan batch: {len(rows)} cell{'' if len(rows) == 1 else 's'}", title_justify="left",
              box=box.SIMPLE_HEAD, pad_edge=False)
    for key in shown:  # a cell's name is never cut: it wraps (fold) if it must
        t.add_column(BATCH_COLUMNS[key], justify="left" if key in ("cell", "status") else "right",
                     overflow="fold", no_wrap=key != "cell",
                     min_width=min(48, max([len(x["cell"]) for x in texts], default=4))
                     if key == "cell" else None)
    for x in texts:
        t.add_row(*[escape(x[k]) for k in shown])
    con.print(t)
    for r in rows:
        if r["error"]:
            con.print(f"[yellow]{escape(r['cell'])}: {escape(r['error'])}[/yellow]")
    retried = [r["cell"] for r in rows if r["retried"]]
    if retried:
        con.print(f"a worker died while planning {', '.join(retried)}: planned again on another worker")
    if interrupted:
        con.print("[yellow]interrupted: the cells marked 'cancelled' were not planned; "
                  "the others' programs are written[/yellow]")
    con.print(f"wrote {directory / 'summary.csv'} and {directory / 'summary.json'}")



# -- lrplan sweep: its rows as tasks ---------------------------------------------------
def _sweep_row(cell: Cell, delta_deg: float | None, samples_per_axis: int | None, adaptive: bool,
               time_limit_s: float, method: str | None, engine: str) -> Any:
    """One sweep row on a worker (the cell arrives once per worker)."""
    from .sweep import plan_row

    return plan_row(cell, delta_deg, samples_per_axis, time_limit_s=time_limit_s, method=method,
                    engine=engine, adaptive=adaptive)


def sweep_rows(cell: Cell, deltas_deg: Sequence[float | None], samples_per_axis: Sequence[int | None], *,
               time_limit_s: float, method: str | None, engine: str, workers: int | None = None,
               scheduler: str | None = None, progress: Any = None,
               adaptive: bool = False, note: Any = None) -> tuple[list[dict[str, Any]], bool]:
    """``lrplan sweep``'s rows run the way a batch runs its cells (here, on worker
    processes or a cluster; Ctrl-C keeps the finished rows); (rows, interrupted). A row
    that fails is logged with its error and left out."""
    from .sweep import finish_rows, row_settings

    settings = row_settings(deltas_deg, samples_per_axis, adaptive)
    jobs = [(f"delta={d} samples={n}{' adaptive' if a else ''}", (d, n, a, time_limit_s, method, engine))
            for d, n, a in settings]
    from .distributed import run_auto

    outcomes = run_auto(_sweep_row, jobs, workers=workers, scheduler=scheduler, shared=(cell,),
                        progress=progress, note=note,
                        cost=[planning_work(cell, {"n_z": n, "n_theta": n}) for _d, n, _a in settings])
    for o in outcomes:
        if o.state == "failed":
            log.error("sweep row %s failed: %s", o.key, o.error)
        elif o.retried:
            log.warning("sweep row %s was planned again after a worker died", o.key)
    planned = [o.result for o in outcomes if o.state == "done"]
    if not planned and any(o.state == "failed" for o in outcomes):
        raise LrplanError("every sweep row failed", where=cell.source or cell.name,
                          hint=next(o.error for o in outcomes if o.error))
    rows = finish_rows(planned, time_limit_s=time_limit_s, method=method)
    return rows, any(o.state == "cancelled" for o in outcomes)
