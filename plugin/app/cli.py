"""The ``lrplan`` command.

Exit codes: 0 ok, 1 user error (bad input, explained, no traceback), 2 infeasible
(a partial program was written), 3 time limit or Ctrl-C: the best program found was
written with its gap, or, when none was found yet, nothing was written (and the
message says so).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import signal
import subprocess
import sys
import threading
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from ..errors import LrplanError
from .console import EXIT_CODES, EXIT_LIMIT, EXIT_OK, EXIT_PARTIAL, EXIT_USER, Progress, plan_options
from .console import console as _console
from .outputs import (
    Stopped,
    WriteInterrupted,
    all_output_files,
    check_files,
    check_outputs,
    make_folders,
    prepare_folders,
    root_stage,
    write_all,
)

log = logging.getLogger("lrplan")

__all__ = ["EXIT_LIMIT", "EXIT_OK", "EXIT_PARTIAL", "EXIT_USER", "build_parser", "main"]
DEMO_OUTPUTS = ("program.lrp.xml", "program.json", "program.qif", "program.dmi", "report.png", "report.html")


def _cycle_proof(solution: Any) -> dict[str, Any]:
    """What is known of the cycle time: the order, its bound, the station sets compared."""
    cycle = solution.stats.get("cycle") or {}
    return {
        "sequence_proven": bool(solution.sequence_proven),
        "cycle_time_proven": bool(getattr(solution, "cycle_time_proven", False)),
        "cycle_lower_bound_s": round(float(getattr(solution, "cycle_lower_bound_s", 0.0)), 6),
        "cycle_gap": round(float(getattr(solution, "cycle_gap", 0.0)), 6),
        "station_sets_compared": int(cycle.get("station_sets_compared", 1) or 1),
        "stopped_in": getattr(solution, "stopped_in", "") or None,
    }


def _proven_text(program: Any) -> str:
    """The proof's figures in words, without why the search stopped."""
    if program.stations_proven and program.cycle_time_proven:
        return "proven optimal: stations minimal, cycle time shortest"
    from .display import percent, seconds

    stations = ("stations proven minimal" if program.stations_proven else
                f"stations: bound {program.station_lower_bound}, gap "
                f"{percent(program.station_gap)}")
    cycle = ("cycle time proven shortest" if program.cycle_time_proven else
             f"cycle time within {percent(program.cycle_gap, 1)} of its bound "
             f"({seconds(program.cycle_lower_bound_s)} s)")
    return f"{stations}; {cycle}"


def proof_line(program: Any, stopped_in: str | None = None) -> str:
    """What is proven and what is not, in words ("stations proven minimal; cycle time …")."""
    text = _proven_text(program)
    if program.status == "time_limit":
        text += f"; stopped by the time limit{' in the ' + stopped_in + ' phase' if stopped_in else ''}"
    elif program.status == "interrupted":
        text += f"; interrupted{' in the ' + stopped_in + ' phase' if stopped_in else ''}"
    return text


ADAPTIVE_SUMMARY = ("adaptive_stop", "adaptive_lattice_lower_bound", "adaptive_lattice_gap",
                    "adaptive_proven_over_lattice")


def _summary(program: Any, timings: dict[str, float]) -> dict[str, Any]:
    def num(x: float) -> float | None:
        return None if not math.isfinite(x) else round(float(x), 6)

    return {
        "cell": program.cell.name,
        "status": program.status,
        "partial": program.partial,
        "method": program.method,
        "stations": program.n_stations,
        "bound": program.station_lower_bound,
        "gap": num(program.station_gap),
        "stations_proven": program.stations_proven,
        "sequence_proven": program.sequence_proven,
        "cycle_time_s": num(program.cycle_s),
        "cycle_lower_bound_s": num(program.cycle_lower_bound_s),
        "cycle_gap": num(program.cycle_gap),
        "cycle_time_proven": program.cycle_time_proven,
        "travel_s": num(program.travel_s),
        "calibration_s": num(program.calibration_s),
        "measuring_s": num(program.measuring_s),
        "quality": num(program.quality),
        "min_registration_area_mm2": num(program.min_registration_area_mm2),
        "features": len(program.features),
        "off_grid_stations": [s.index for s in program.stations if s.off_grid],
        "unreached": [{"name": u.name, "what": u.what, "reason": u.reason} for u in program.unreached],
        "timings": {k: round(v, 3) for k, v in timings.items()},
        # adaptive sampling: the lattice bound and why the rounds stopped (lrplan.sampling.adaptive)
        **{k: json.loads(v) for k, v in program.stats if k in ADAPTIVE_SUMMARY},
        **_accuracy_summary(program),
    }


def _accuracy_summary(program: Any) -> dict[str, Any]:
    """The predicted accuracy in the summary: the largest u95 (95 % radius) and u_k2_worst
    (k = 2, worst direction) of the features, and how many are over their budget (u95)."""
    feats = [fm for st in program.stations for fm in st.features if not math.isnan(fm.u95_mm)]
    if not feats:
        return {}
    return {"accuracy": {"u95_mm_max": round(max(fm.u95_mm for fm in feats), 6),
                         "u_k2_worst_mm_max": round(max(fm.u_k2_worst_mm for fm in feats), 6),
                         "over_budget": sum(1 for fm in feats if fm.u95_mm > fm.budget_mm),
                         "u95": "95 % radius of the 3-D position error (budgets bound it)",
                         "u_k2_worst": "2 sqrt(lambda_max), k = 2 along the worst direction"}}


def _unreached_features(program: Any) -> int:
    return sum(1 for u in program.unreached if u.what == "feature")


def _plural(n: int, word: str) -> str:
    return f"{n} {word}" if n == 1 else f"{n} {word}s"


def _stations_line(program: Any) -> str:
    """'3 stations (proven minimal)', '1 station (bound 1, gap 0%)', 'no station: …'."""
    if program.n_stations == 0:
        if not program.features:
            return "no station (the cell has no features)"
        if _unreached_features(program) == len(program.features):
            return "no station: no feature can be reached (see below)"
        return "no station found"
    from .display import percent

    proof = ("proven minimal" if program.stations_proven   # the cycle's proof: proof_line
             else f"bound {program.station_lower_bound}, gap {percent(program.station_gap)}")
    return f"{_plural(program.n_stations, 'station')} ({proof})"


def _print_table(program: Any, timings: dict[str, float], cycle: dict[str, Any]) -> None:
    from rich.table import Table

    con = _console()
    t = Table(title=f"lrplan: {program.cell.name}", title_justify="left", pad_edge=False)
    # "work s": calibration + measuring at the station; "reg cm²": its registration
    # triangle area (small = nearly collinear spheres); 9 columns fit 80 characters (no edge padding)
    for col in ("#", "z mm", "θ °", "spheres", "common", "feats", "travel s", "work s", "reg cm²"):
        t.add_column(col, justify="right")
    from .display import area_cm2, deg, mm, seconds

    for s in program.stations:
        t.add_row(
            f"{s.index}*" if s.off_grid else str(s.index),
            mm(s.z_mm),
            deg(s.theta_deg),
            str(len(s.spheres)),
            str(len(s.common_spheres)) if s.index > 1 else "—",
            str(len(s.features)),
            seconds(s.travel_s),
            seconds(s.calibration_s + s.measuring_s),
            area_cm2(s.registration_area_mm2),
        )
    if program.n_stations:
        con.print(t)
    if any(s.off_grid for s in program.stations):
        con.print("* off the coarse grid (found by adaptive sampling)")
    con.print(
        f"{_stations_line(program)}; cycle {seconds(program.cycle_s)} s "
        f"(travel {seconds(program.travel_s)}, calibration {seconds(program.calibration_s)}, "
        f"measuring {seconds(program.measuring_s)}); status {program.status}; "
        f"time {seconds(timings.get('total_s', 0))} s"
    )
    con.print(proof_line(program, cycle.get("stopped_in")))
    from ..exporters.figures import accuracy_line  # the predicted accuracy, both figures named

    if accuracy_line(program):
        con.print(accuracy_line(program))
    if program.n_stations:
        order = "the shortest order" if cycle["sequence_proven"] else "a good order (not proven shortest)"
        con.print(f"cycle time: {order} of its stations; "
                  f"{cycle['station_sets_compared']} station sets compared")
    for u in program.unreached:
        con.print(f"[yellow]unreached {u.what} {u.name!r}: {u.reason}[/yellow]")


def _exit_code(program: Any) -> int:
    if program.status in ("time_limit", "interrupted"):
        return EXIT_LIMIT
    if program.partial:
        return EXIT_PARTIAL
    return EXIT_OK


def _nothing_found(program: Any) -> bool:
    """Stopped (Ctrl-C, time limit) before a first program: nothing that could be written."""
    return bool(program.status in ("time_limit", "interrupted") and program.n_stations == 0
                and _unreached_features(program) < len(program.features))


def cmd_plan(args: argparse.Namespace) -> int:
    from .. import exporters
    from ..assembly.inputs import cell_inputs
    from .pipeline import load, run

    outputs = args.output or []
    for out in outputs:
        exporters.format_for(out)  # an unknown format fails before any folder is made
    make_folders(outputs)
    check_outputs(outputs, [args.cell])
    cell = load(args.cell)
    check_outputs(outputs, cell_inputs(cell))  # the meshes, feature files, layers it read
    notes = prepare_folders(all_output_files(outputs)) if outputs else []
    try:
        with Progress(not args.json and not args.quiet) as progress:
            planned = run(cell, progress=progress, **plan_options(args))
    except KeyboardInterrupt:
        raise Stopped("interrupted before any program was found; nothing written") from None
    if _nothing_found(planned.program):
        why = "interrupted" if planned.program.status == "interrupted" else "time limit reached"
        raise Stopped(f"{why} before any program was found; nothing written")
    return _write_and_report(planned, outputs, args, notes)


def _write_and_report(planned: Any, outputs: Sequence[str], args: argparse.Namespace, notes: list[str],
                      usd_stage: str | None = None, before: Sequence[str] = ()) -> int:
    """Write the set; Ctrl-C while writing still shows the plan (it is in memory) and what is on disk.
    ``before``: files written earlier in this run (listed first)."""
    try:
        written = [*before, *write_all(planned, outputs, usd_stage)]
    except WriteInterrupted as exc:
        _report(planned, [*before, *exc.files], args, notes, interrupted=exc.on_disk())
        print(f"lrplan: {exc.on_disk()}", file=sys.stderr)
        return EXIT_LIMIT
    return _report(planned, written, args, notes)


def _report(planned: Any, written: Sequence[str], args: argparse.Namespace, notes: Sequence[str] = (),
            interrupted: str | None = None) -> int:
    from ..exporters.identity import run_identity

    code = EXIT_LIMIT if interrupted else _exit_code(planned.program)
    summary = _summary(planned.program, planned.timings)
    cycle = _cycle_proof(planned.solution)
    summary.update(cycle)
    summary["proof"] = proof_line(planned.program, cycle.get("stopped_in"))
    summary["run"] = run_identity(planned.program)
    summary["outputs"] = list(written)
    summary["open"] = root_stage(written)
    summary["notes"] = list(notes)
    if interrupted:
        summary["interrupted_while_writing"] = interrupted
    summary["exit_code"] = code
    if not interrupted and planned.program.status in ("time_limit", "interrupted"):
        # the one line on stderr of a stop with a program (docs/operations.md, "Interrupts"),
        # with --json and --quiet too: exit 3 always says why on stderr
        print(f"lrplan: {_stopped_line(planned.program, cycle.get('stopped_in'), bool(written))}",
              file=sys.stderr)
    if args.json:
        print(json.dumps(summary))
    elif not args.quiet:
        _print_table(planned.program, planned.timings, cycle)
        stats = {k: json.loads(v) for k, v in planned.program.stats}
        if stats.get("left_out") or stats.get("moved_onto_part") or stats.get("not_evaluable"):
            _print_left_out(_console(), stats.get("left_out") or [], stats.get("moved_onto_part") or [],
                            stats.get("not_evaluable") or [])
        _print_written(written, args.command == "plan" and not interrupted, summary["run"])
    return code


def _stopped_line(program: Any, stopped_in: str | None, written: bool) -> str:
    """``interrupted in the cycle phase: the best program found so far is written (…)``."""
    why = "interrupted" if program.status == "interrupted" else "stopped by the time limit"
    where = f" in the {stopped_in} phase" if stopped_in else ""
    kept = "the best program found so far is written" if written else "the best program found so far"
    return f"{why}{where}: {kept} ({_proven_text(program)})"


def _print_written(written: Sequence[str], hint_when_none: bool, run: str) -> None:
    from .display import file_size

    con = _console()
    for w in written:
        con.print(f"wrote {w} ({file_size(Path(w).stat().st_size)})", soft_wrap=True)  # a path stays whole
    if written:
        con.print(f"run {run}: every file above carries it (docs/operations.md)")
    root = root_stage(written)
    if root:
        con.print(f"open {root} in a USD viewer: the plan layer over the untouched cell stage",
                  soft_wrap=True)
    if not written and hint_when_none:
        con.print("no output written: add -o FILE (.lrp.xml .json .qif .dmi .usda .png .html; "
                  "repeatable) to write the program")


def cmd_demo(args: argparse.Namespace) -> int:
    from ..exporters.usdcell import write_cell
    from ..files.io import output_set
    from .example import example_cell
    from .pipeline import run

    out = Path(args.output)
    make_folders([str(out / "x")])
    outputs = [str(out / name) for name in (*DEMO_OUTPUTS, "cell_plan.usda")]
    check_outputs([*outputs, str(out / "cell.usda")], [])
    notes = prepare_folders([str(out / "cell.usda")])
    cell = example_cell()
    with Progress(not args.json and not args.quiet) as progress:
        planned = run(cell, progress=progress, time_limit_s=args.time_limit, engine=args.engine)
    stage = out / "cell.usda"
    with output_set():  # the example cell's stage: the same bytes every run, the plan goes over it
        write_cell(cell, stage)
    return _write_and_report(planned, outputs, args, notes, usd_stage=str(stage), before=[str(stage)])


def cmd_check(args: argparse.Namespace) -> int:
    from ..assembly.program import explain_unreached
    from ..model.kinematics import grid
    from ..solve.feasibility import unreachable_features
    from ..visibility.engine import compute_visibility
    from .pipeline import load

    cell = load(args.cell)
    from ..visibility.onpart import place_on_part

    moved = place_on_part(cell)  # every target on the part (a given point off it is an error)
    summary: dict[str, Any] = dict(cell.summary())
    summary["moved_onto_part"] = moved
    summary["left_out"] = [{"what": w, "id": i, "reason": r} for w, i, r in cell.left_out]
    if not args.no_visibility:
        conf = grid(cell)
        vis = compute_visibility(cell, conf, engine=args.engine)
        reasons = explain_unreached(unreachable_features(vis.coverage, vis.spheres, cell.n_s), vis)
        unreachable = {cell.features[k].name: r for k, r in sorted(reasons.items())}
        summary.update(
            {
                "configurations": len(conf),
                "covered_by_some_configuration": int(vis.coverage.any(axis=0).sum()),
                "unreachable_features": unreachable,
                "unseen_spheres": {cell.spheres[j].name: r for j, r in vis.unseen_spheres().items()},
                "visibility_s": vis.stats.get("seconds"),
            }
        )
    if args.json:
        print(json.dumps({**summary, "exit_code": EXIT_OK}, default=str))
    elif not args.quiet:
        from .display import check_tables

        con = _console()
        for part in check_tables(summary, f"{cell.name} ({args.cell}): valid cell"):
            con.print(part)
        _print_left_out(con, cell.left_out, moved)
    return EXIT_OK


def _print_left_out(con: Any, left_out: list[tuple[str, str, str]] | list[dict[str, str]],
                    moved: list[str], not_evaluable: Sequence[Mapping[str, str]] = ()) -> None:
    """What the plan does not carry (each with its reason), the characteristics the program
    cannot evaluate, and the derived points moved onto the part."""
    for note in moved:
        con.print(f"[yellow]{note}[/yellow]")
    if left_out:
        con.print(f"[yellow]{_plural(len(left_out), 'item')} of the inputs lrplan cannot carry "
                  "(listed in every output):[/yellow]")
        for item in left_out:
            w, i, r = (item["what"], item["id"], item["reason"]) if isinstance(item, dict) else item
            con.print(f"  {w} {i}: {r}")
    if not_evaluable:
        con.print(f"[yellow]{_plural(len(not_evaluable), 'characteristic')} the program cannot evaluate "
                  "(listed in every output):[/yellow]")
        for ne in not_evaluable:
            con.print(f"  {ne['characteristic']}: {ne['reason']}")


def cmd_import_step(args: argparse.Namespace) -> int:
    from ..exporters.usdcell import write_cell
    from ..files.usdschema import USD_WRITABLE_EXTENSIONS
    from ..importers.step import step_cell, step_inputs

    make_folders([args.output])
    check_files([args.output], step_inputs(args.step, args.features, args.cell))
    if not args.output.lower().endswith(USD_WRITABLE_EXTENSIONS):
        raise LrplanError("the output must be a USD stage (.usda, .usdc or .usd)", where=args.output)
    said: list[str] = []
    cell = step_cell(args.step, args.features, args.cell, tol_linear_mm=args.tolerance,
                     translate_mm=args.translate, rotate=[(a, float(d)) for a, d in args.rotate or []],
                     keep_cell_features=args.keep_cell_features, keep_cell_part=args.keep_cell_part,
                     said=said)
    out = write_cell(cell, args.output)
    if args.json:
        print(json.dumps({**cell.summary(), "output": str(out), "cell_file": said,
                          "left_out": [{"what": w, "id": i, "reason": r} for w, i, r in cell.left_out],
                          "exit_code": EXIT_OK}, default=str))
    elif not args.quiet:
        con = _console()
        for line in said:
            con.print(f"{args.cell}: {line}")
        if cell.left_out:
            con.print(f"left out {_plural(len(cell.left_out), 'item')} lrplan cannot carry (listed in every "
                      "output): " + "; ".join(f"{w} {i}" for w, i, _ in cell.left_out[:8])
                      + (" …" if len(cell.left_out) > 8 else ""))
        con.print(f"wrote {out} ({_plural(len(cell.features), 'feature')}, "
                  f"{_plural(cell.n_triangles, 'triangle')})")
    return EXIT_OK


def cmd_sweep(args: argparse.Namespace) -> int:
    from .batch import sweep_rows
    from .pipeline import load

    if args.output:
        make_folders([args.output])
        check_files([args.output], [args.cell])
    cell = load(args.cell)
    with Progress(not args.json and not args.quiet) as bar:
        rows, interrupted = sweep_rows(
            cell,
            args.delta or [None],
            args.samples or [None],
            time_limit_s=args.time_limit,
            method=args.method,
            engine=args.engine,
            workers=args.workers,
            scheduler=args.scheduler,
            progress=lambda done, total: bar("rows", done, total),
            adaptive=args.adaptive,
        )
    if args.output:
        from ..exporters.figures import plot_tradeoff

        plot_tradeoff(rows, args.output)
    code = EXIT_LIMIT if interrupted else EXIT_OK
    if args.json:
        print(json.dumps({"rows": rows, "plot": args.output, "interrupted": interrupted, "exit_code": code}))
    elif not args.quiet:
        _print_sweep(rows, args.output)
    return code


#: sweep row key → short header; dropped right to left (SWEEP_DROP) when the terminal is narrow:
#: Δ, samples, stations and cycle tell the rows apart and always stay
SWEEP_COLUMNS = {
    "delta_deg": "Δ °", "samples_per_axis": "n/axis", "stations": "stations", "cycle_s": "cycle s",
    "seconds": "time s", "proven": "proven", "bound": "bound", "unreached": "missed", "coverage": "cover",
    "stations_common": "common", "configurations": "configs",
}
SWEEP_DROP = ("configurations", "stations_common", "coverage", "bound", "unreached", "proven", "seconds")


def _sweep_text(r: dict[str, Any], c: str) -> str:
    v = r[c]
    if v is None:
        return "—"
    if c == "coverage":
        return f"{100 * v:.0f}%"
    if c == "samples_per_axis" and r.get("adaptive"):
        return f"{v}+ad"
    if c == "delta_deg":
        return f"{v:g}"
    return f"{v:.1f}" if isinstance(v, float) else str(v)


def _print_sweep(rows: Sequence[dict[str, Any]], plot: str | None) -> None:
    from rich import box
    from rich.table import Table

    from .console import column_width, fit_columns

    texts = [{c: _sweep_text(r, c) for c in SWEEP_COLUMNS} for r in rows]
    shown = fit_columns(SWEEP_COLUMNS, texts, SWEEP_DROP)
    t = Table(title="trade-off: incidence tolerance and sampling against stations and time",
              box=box.SIMPLE_HEAD, pad_edge=False)
    for c in shown:
        t.add_column(SWEEP_COLUMNS[c], justify="right", no_wrap=True,
                     min_width=column_width(c, SWEEP_COLUMNS, texts))
    for text in texts:
        t.add_row(*[text[c] for c in shown])
    con = _console()
    con.print(t)
    dropped = [SWEEP_COLUMNS[c] for c in SWEEP_COLUMNS if c not in shown]
    if dropped:
        con.print(f"(narrow terminal: {', '.join(dropped)} left out; --json has every column)")
    if rows and "stations_common" in shown:
        con.print(f"common: stations for the {rows[0]['common_features']} features "
                  "every row reaches; cover: share of the cell's features reached")
    if plot:
        con.print(f"wrote {plot}")


def cmd_bench(args: argparse.Namespace) -> int:
    root = Path(__file__).resolve().parents[2] / "benchmarks"
    if not root.is_dir():
        raise LrplanError(
            "the benchmarks are not installed with the package",
            hint="run `lrplan bench` from a clone of the repository",
        )
    names = args.names or sorted(p.stem for p in root.glob("*.py") if not p.stem.startswith("_"))
    scripts = []
    for name in names:
        script = root / f"{name}.py"
        if not script.exists():
            raise LrplanError(
                f"no benchmark named {name!r}",
                hint=f"choose from {', '.join(sorted(p.stem for p in root.glob('*.py')))}",
            )
        scripts.append(script)
    failed, results = [], {}
    for script in scripts:
        # every benchmark takes --json; --quick where it has a short version
        quick = args.quick and '"--quick"' in script.read_text(encoding="utf-8")
        flags = (["--quick"] if quick else []) + (["--json"] if args.json else [])
        cmd = [sys.executable, str(script), *flags]
        if args.json:  # each script's JSON, gathered into the command's one object
            done = subprocess.run(cmd, stdout=subprocess.PIPE, text=True)
            code = done.returncode
            try:
                results[script.stem] = json.loads(done.stdout)
            except ValueError:
                results[script.stem] = {"output": done.stdout}
        else:
            code = subprocess.call(cmd)
        if code != 0:
            failed.append(f"{script.stem} (exit {code})")
    if failed:  # not EXIT_PARTIAL: 2 means an infeasible cell
        raise LrplanError(f"benchmark(s) failed: {', '.join(failed)}", hint="see their output above")
    if args.json:
        print(json.dumps({"benchmarks": results, "exit_code": EXIT_OK}))
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    from ..version import __version__

    p = _Parser(
        prog="lrplan",
        description="Optimal station planning for laser-radar inspection cells (turntable + vertical track).",
        epilog=exit_code_text(), formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--version", action="version", version=f"lrplan {__version__}")
    common = _Parser(add_help=False)
    common.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv: debug)")
    common.add_argument("-q", "--quiet", action="store_true", help="only errors")
    common.add_argument("--json", action="store_true", help="print one JSON object on stdout, nothing else")
    common.add_argument(
        "--engine",
        default="auto",
        choices=("auto", "embree", "numpy"),
        help="ray engine (default: Embree when installed)",
    )
    solver = _Parser(add_help=False)
    solver.add_argument(
        "--time-limit",
        type=float,
        default=300.0,
        metavar="S",
        help="solver time limit in seconds (default 300)",
    )
    solver.add_argument(
        "--method", default=None, help="exact method: chains (default), active_after, active_once"
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    d = sub.add_parser(
        "demo", parents=[common, solver], help="plan the packaged example cell, write every export"
    )
    d.add_argument(
        "-o", "--output", default="lrplan-demo", metavar="DIR", help="output folder (default lrplan-demo)"
    )
    d.set_defaults(func=cmd_demo)

    from .init_template import add_parser as add_init

    add_init(sub, common)

    c = sub.add_parser("check", parents=[common], help="validate a cell and summarize it")
    c.add_argument("cell", help="cell file: .yaml or USD (.usda/.usdc/.usdz)")
    c.add_argument("--no-visibility", action="store_true", help="skip the visibility pass")
    c.set_defaults(func=cmd_check)

    pl = sub.add_parser("plan", parents=[common, solver], help="plan a cell and write the program")
    pl.add_argument("cell", help="cell file: .yaml or USD (.usda/.usdc/.usdz)")
    pl.add_argument(
        "-o",
        "--output",
        action="append",
        metavar="OUT",
        help="output file, format by extension (.lrp.xml .json .qif .dmi .usda .png .html); repeatable",
    )
    pl.add_argument("--samples", type=int, help="samples per axis (overrides the cell's steps)")
    pl.add_argument("--z-step", type=float, help="z sampling step, mm")
    pl.add_argument("--theta-step", type=float, help="θ sampling step, degrees")
    pl.add_argument("--max-uncertainty", type=float, metavar="MM",
                    help="budget on every feature's u95 (95 % radius of its position error), mm")
    pl.add_argument("--adaptive", action="store_true",
                    help="adaptive sampling from that grid (as the cell's sampling: {adaptive: true})")
    pl.add_argument("--certify-lattice", action="store_true",
                    help="with adaptive sampling: try to prove the count minimal over the whole finest "
                         "lattice by exact visibility (costly: ~1 million configurations on big cells)")
    pl.set_defaults(func=cmd_plan)

    _import_step_parser(sub, common)

    sw = sub.add_parser(
        "sweep", parents=[common, solver], help="trade-off: Δ and sampling vs stations and time"
    )
    sw.add_argument("cell")
    sw.add_argument("--delta", type=float, nargs="+", help="Δ values to try, degrees (e.g. 30 35 40 45)")
    sw.add_argument("--samples", type=int, nargs="+", help="samples per axis to try (e.g. 10 20 30 40)")
    sw.add_argument("-o", "--output", help="plot file (.png), like the paper's Figures 7 and 8")
    sw.add_argument("--adaptive", action="store_true",
                    help="one more row per Δ: adaptive sampling from the coarsest --samples")
    sw.set_defaults(func=cmd_sweep)

    from .batch import add_batch_parser, add_cluster_arguments
    add_cluster_arguments(sw)
    add_batch_parser(sub, [common, solver])

    b = sub.add_parser("bench", parents=[common], help="run the benchmarks (from a clone)")
    b.add_argument("names", nargs="*", help="benchmarks to run (default: all)")
    b.add_argument("--quick", action="store_true", help="short versions")
    b.set_defaults(func=cmd_bench)
    return p



def _import_step_parser(sub: Any, common: argparse.ArgumentParser) -> None:
    """The ``import-step`` command's options (placement, what of the cell file is kept)."""
    st = sub.add_parser("import-step", parents=[common], help="STEP part + features + cell file → USD stage")
    st.add_argument("step", help="STEP part or assembly (.step/.stp)")
    st.add_argument("--features", required=True, help="features: .csv, .yaml or QIF 3 (.qif)")
    st.add_argument("--cell", required=True, help="cell file (.yaml): kinematics, sensor, spheres, fixture")
    st.add_argument("-o", "--output", required=True, help="output USD stage (.usda/.usdc)")
    st.add_argument(
        "--tolerance", type=float, default=None, metavar="MM", help="tessellation chord tolerance, mm"
    )
    st.add_argument("--translate", type=float, nargs=3, metavar=("X", "Y", "Z"), default=None,
                    help="place the part: move it by X Y Z mm (table frame), after the rotations")
    st.add_argument("--rotate", nargs=2, action="append", metavar=("AXIS", "DEG"),
                    help="place the part: turn it DEG degrees about the table frame's x, y or z axis "
                         "(repeatable, in order); meshes, feature points, normals and nominals move together")
    st.add_argument("--keep-cell-features", action="store_true",
                    help="keep the cell file's own features (left out by default, and said so)")
    st.add_argument("--keep-cell-part", action="store_true",
                    help="keep the lrplan init template's example part if the cell file has it")
    st.set_defaults(func=cmd_import_step)


def exit_code_text() -> str:
    """The exit codes as ``lrplan --help`` lists them."""
    import textwrap

    return "exit codes (every command):\n" + "\n".join(
        textwrap.fill(what, 78, initial_indent=f"  {code}  ", subsequent_indent="     ")
        for code, what in EXIT_CODES)


class UsageError(Exception):
    """A bad command line: exit 1 (a user error), with the usage line."""

    def __init__(self, message: str, usage: str):
        super().__init__(message)
        self.usage = usage


class _Parser(argparse.ArgumentParser):
    """argparse, but a bad command line is a user error (exit 1), not argparse's exit 2
    (which lrplan keeps for an infeasible cell)."""

    def error(self, message: str) -> Any:  # noqa: D102 - argparse's hook
        raise UsageError(message, self.format_usage().strip())


def _interrupted_again(signum: int, frame: Any) -> None:
    """A second Ctrl-C while the first is being handled: out at once, one line, exit 3
    (a half-renamed set is finished by the next run, see docs/operations.md)."""
    os.write(2, b"lrplan: interrupted\n")
    os._exit(EXIT_LIMIT)


#: set by the command's SIGINT handler: a Ctrl-C arrived (see :func:`_interrupted_into`)
_CTRL_C = threading.Event()


def _interrupt(signum: int, frame: Any) -> None:
    _CTRL_C.set()
    signal.signal(signal.SIGINT, _interrupted_again)
    raise KeyboardInterrupt


def _dropped_interrupt(unraisable: Any) -> None:
    """``sys.unraisablehook`` while the command runs. The KeyboardInterrupt its handler raises
    can land where Python cannot raise it (the module lock's weakref callback in importlib,
    a C callback) and be reported as "Exception ignored" and dropped: the Ctrl-C would be
    lost (seen at 0.98 s into a plan under load: the plan ran on and exited 0). So a dropped
    interrupt is not printed but raised again, as a new SIGINT to the command's handler, from
    a thread: the main thread takes it once it has left the callback (a SIGINT sent from
    here would be raised inside this hook, and dropped again; one dropped again comes back
    here). Every other report goes to Python's hook."""
    if unraisable.exc_type is not None and issubclass(unraisable.exc_type, KeyboardInterrupt):
        if threading.current_thread() is threading.main_thread():
            import _thread

            signal.signal(signal.SIGINT, _interrupt)
            _thread.start_new_thread(_thread.interrupt_main, ())  # not threading's: it waits
            return
    sys.__unraisablehook__(unraisable)


def _interrupted_into(exc: BaseException) -> bool:
    """Whether ``exc`` stands for the Ctrl-C that arrived. The KeyboardInterrupt raised while C
    code runs can come out of it as that code's own error: numpy's C-extension import turns it
    into ``ImportError: PyCapsule_Import could not import module "datetime"``, and
    ``numpy.fromfile`` (inside ``numpy.load``) into ``TypeError: expected str, bytes or
    os.PathLike object, not BufferedReader`` when the interrupt lands in its file handling.
    So any error after a Ctrl-C on record is taken as the interrupt: the user asked to stop."""
    return _CTRL_C.is_set() and isinstance(exc, Exception)


def _fail(args_json: bool, message: str, code: int, status: str = "error") -> int:
    """An outcome without a program: the one line on stderr (``lrplan: error: …`` for an
    error), and with --json the one object on stdout."""
    print(f"lrplan: {'error: ' if status == 'error' else ''}{message}", file=sys.stderr)
    if args_json:
        print(json.dumps({"status": status, "error": message, "exit_code": code}))
    return code


def main(argv: Sequence[str] | None = None) -> int:
    """The ``lrplan`` command; returns its exit code (never raises, never a traceback)."""
    on_main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, _interrupt) if on_main else None  # first: Ctrl-C at any instant
    hook = sys.unraisablehook
    if on_main:
        sys.unraisablehook = _dropped_interrupt
    wants_json = "--json" in (sys.argv[1:] if argv is None else argv)
    _CTRL_C.clear()
    try:
        return _main(argv, wants_json)
    except KeyboardInterrupt:  # while parsing or importing: nothing was written
        return _fail(wants_json, "interrupted; nothing written", EXIT_LIMIT, "interrupted")
    except Exception as exc:  # a Ctrl-C that C code turned into its own error (_interrupted_into)
        if not _interrupted_into(exc):
            raise
        return _fail(wants_json, "interrupted; nothing written", EXIT_LIMIT, "interrupted")
    finally:
        if on_main:  # a real command ends here: a late Ctrl-C (interpreter shutdown) is ignored
            signal.signal(signal.SIGINT, signal.SIG_IGN if argv is None else previous)
            sys.unraisablehook = hook


def _main(argv: Sequence[str] | None, wants_json: bool) -> int:
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
    except UsageError as exc:
        print(exc.usage, file=sys.stderr)
        return _fail(wants_json, str(exc), EXIT_USER)
    level = (
        logging.ERROR
        if args.quiet or args.json
        else (logging.WARNING, logging.INFO, logging.DEBUG)[min(args.verbose, 2)]
    )
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    try:
        try:
            return int(args.func(args))
        except Stopped:
            raise
        except Exception as exc:  # a Ctrl-C that C code turned into its own error (_interrupted_into)
            if _interrupted_into(exc):
                raise KeyboardInterrupt from exc
            raise
    except LrplanError as exc:
        return _fail(args.json, str(exc), EXIT_USER)
    except Stopped as exc:
        status = "interrupted" if "interrupt" in str(exc) else "time_limit"
        return _fail(args.json, str(exc), EXIT_LIMIT, status)
    except KeyboardInterrupt:
        return _fail(args.json, "interrupted; nothing written", EXIT_LIMIT, "interrupted")
    except BrokenPipeError:  # `lrplan … --json | head`: the reader left; not an error
        # Python flushes stdout at exit: point it at devnull so that raises nothing more
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return EXIT_OK
    except OSError as exc:  # unwritable folder, disk full, …: the user's to fix
        where = f"{exc.filename}: " if exc.filename else ""
        return _fail(args.json, f"{where}{exc.strerror or exc}", EXIT_USER)


if __name__ == "__main__":
    sys.exit(main())
