"""Benchmark of the whole ``lrplan plan``: load → visibility → solve phases → export.

Cells: the generated industrial example (``generate_cell(0, "industrial")``: 800
features, 10,836 configurations at 10 mm × 10°, ~733k triangles), the packaged demo
cell, and a one-feature cell (the demo cell with its first feature only); ``--family``
adds the many-station family (:mod:`family`: nacelle skin, wing-rib bay, door surround,
900 features each, 17–26 stations) at 100 mm × 15° (624 configurations) and at
10 mm × 9° (10,040 configurations; ``--family-seed N``: the family's other parts and
posts), ``--fine`` the industrial example's uniform
2 mm × 1° grid (540,360 configurations, one run, with the process's peak RSS). Each is
written once as a YAML cell (not timed), then planned ``--runs`` times exactly as
``lrplan plan CELL -o program.lrp.xml -o program.json`` does it (in process, so the
phases can be timed): load, sampling + visibility, the solver's phases (reachability,
pruning, bound, exact, cycle_time), assembly and export. Figures are medians.

Every in-process run is a user's first plan, as the command's is: before it the ray
scenes kept from earlier plans (``lrplan.visibility.batches._SCENE_CACHE``) and the
``functools`` caches of lrplan's modules are cleared (:func:`forget_caches`), so
``total_s`` pays the visibility scene's build the command always pays, and the command's
target compares like with like: what remains between them is the fresh process (Python's
start and the imports). Right after each such run the same plan runs again with what it
left cached: ``total_warm_s``, ``visibility_warm_s``, ``cpu_total_warm_s`` (a second plan
of the same meshes in one process, e.g. a sweep), beside the first-plan figures, never in
a target.

``total_over_visibility`` = total ÷ visibility of the same run (target ≤ 2). ``targets``
per cell: ``solve_s`` ≤ visibility + 1 s (up to 1,000 configurations), total ≤ 2 ×
visibility (10,000 or more), cycle gap ≤ 2 %, ``cli_wall_s`` ≤ ``total_s`` + 1 s. Also
reported: the program (stations, cycle time, its bound and gap, what is proven) and a
fixed numpy kernel (``baseline_sort_s``) measuring the machine in the same run, and
``cli_wall_s``: the same plan as the command an engineer types, in a fresh process, its
modules' bytecode compiled first as an install compiles it (:func:`compile_bytecode`,
``cli_bytecode_modules``); ``cli_cpu_s`` its CPU time beside the in-process
``cpu_total_s``; ``cli_over_total_s`` and ``cli_cpu_over_cpu_total_s`` the command's cost
above the in-process plan, wall and CPU. Each round runs the first plan, the warm plan
and the command one after the other, so a change of the machine's load touches all three
alike.

    python benchmarks/plan.py [--json] [--runs 3] [--cells industrial demo one_feature]
                              [--family] [--family-seed N] [--fine] [--no-cli] [--no-warm]
"""

from __future__ import annotations

import argparse
import copy
import json
import logging
import math
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from baseline import baseline_s  # benchmarks/baseline.py (this script's folder)

CELLS = ("industrial", "demo", "one_feature")
FAMILY = {f"{shape}{suffix}": (shape, steps) for shape in ("nacelle", "rib_bay", "door")
          for suffix, steps in (("", (100.0, 15.0)), ("_fine", (10.0, 9.0)))}
FINE = "industrial_2x1"


def write_cell(name: str, folder: Path, family_seed: int = 0) -> Path:
    """The benchmark cell ``name`` as a YAML cell file in ``folder`` (a family cell of the
    family's ``family_seed``: other parts and posts of the same shapes)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))  # the example-cell generator
    from example_cells import generate_cell
    from lrplan.app.example import example_cell
    from lrplan.importers.yaml_cell import write_cell as write_yaml

    if name == "industrial":
        cell = generate_cell(0, "industrial")
    elif name == "demo":
        cell = example_cell()
    elif name == "one_feature":
        cell = copy.copy(example_cell())
        cell.features = cell.features[:1]
        cell.name = "example-small-one-feature"
    elif name == FINE:
        cell = generate_cell(0, "industrial", z_step_mm=2.0, theta_step_deg=1.0)
    elif name in FAMILY:
        from family import FEATURES, family_cell  # benchmarks/family.py

        shape, (z_step, theta_step) = FAMILY[name]
        cell = family_cell(shape, family_seed, features=FEATURES, z_step_mm=z_step, theta_step_deg=theta_step)
        cell.name = f"{cell.name}-{name}" + (f"-seed{family_seed}" if family_seed else "")
    else:
        raise SystemExit(f"unknown cell {name!r}: choose from {', '.join(CELLS)}")
    return Path(write_yaml(cell, folder / name))


def plan_once(path: Path, out: Path) -> dict[str, Any]:
    """One ``lrplan plan`` in process: per-phase wall times (s) and the program's figures."""
    from lrplan import exporters
    from lrplan.app.pipeline import load, run

    t0, c0 = time.perf_counter(), time.process_time()
    cell = load(str(path))
    t_load = time.perf_counter() - t0
    planned = run(cell)
    t1 = time.perf_counter()
    for name in ("program.lrp.xml", "program.json"):
        exporters.write(planned.program, out / name)
    t_export = time.perf_counter() - t1
    total = time.perf_counter() - t0
    sol, p = planned.solution, planned.program
    phases = {f"solve_{k}_s": float(v) for k, v in sol.timings_s.items() if k != "total"}
    vis = planned.timings["visibility_s"]
    return {
        "load_s": t_load, "visibility_s": vis, "solve_s": planned.timings["solve_s"],
        "prepare_s": planned.timings["prepare_s"],  # the working copy's checks, the on-part probe
        **phases, "assemble_s": (planned.timings["total_s"] - planned.timings["prepare_s"] - vis
                                 - planned.timings["solve_s"]),
        "export_s": t_export, "total_s": total, "total_over_visibility": total / vis,
        "cpu_total_s": time.process_time() - c0,      # all threads: read it on a shared machine
        "program": {"configurations": len(planned.configurations), "features": len(cell.features),
                    "triangles": cell.n_triangles, "stations": p.n_stations,
                    "status": p.status, "stations_proven": p.stations_proven,
                    "cycle_s": round(p.cycle_s, 6), "cycle_lower_bound_s": round(p.cycle_lower_bound_s, 6),
                    "cycle_gap": round(p.cycle_gap, 6), "cycle_time_proven": p.cycle_time_proven},
    }


def forget_caches() -> None:
    """Forget what an earlier plan in this process left for the next: the ray scenes and the
    ``functools`` caches of lrplan's modules (a fresh process, as the command's, has none)."""
    from lrplan.visibility.batches import clear_scene_cache

    clear_scene_cache()
    for name, module in list(sys.modules.items()):
        if module is None or not (name == "lrplan" or name.startswith("lrplan.")):
            continue
        for value in list(vars(module).values()):
            clear = getattr(value, "cache_clear", None)
            if callable(clear) and getattr(value, "__module__", None) == name:
                clear()


def bench_cell(name: str, folder: Path, runs: int, cli: bool = True, warm: bool = True,
               family_seed: int = 0) -> dict[str, Any]:
    path = write_cell(name, folder, family_seed)
    out = folder / f"{name}-out"
    out.mkdir(exist_ok=True)
    results, warms, walls, cpus = [], [], [], []
    for _ in range(runs):  # one round: a first plan, the same plan warm, the command
        forget_caches()
        results.append(plan_once(path, out))
        if warm:
            warms.append(plan_once(path, out))
        if cli:
            wall, cpu = cli_once(path, out)
            walls.append(wall)
            cpus.append(cpu)
    times = {k: statistics.median(r[k] for r in results) for k in results[0] if k != "program"}
    if warm:
        for key, as_warm in (("total_s", "total_warm_s"), ("visibility_s", "visibility_warm_s"),
                             ("cpu_total_s", "cpu_total_warm_s")):
            times[as_warm] = statistics.median(r[key] for r in warms)
    if cli:
        times["cli_wall_s"], times["cli_cpu_s"] = statistics.median(walls), statistics.median(cpus)
        times["cli_over_total_s"] = times["cli_wall_s"] - times["total_s"]
        times["cli_cpu_over_cpu_total_s"] = times["cli_cpu_s"] - times["cpu_total_s"]
    programs = [r["program"] for r in results + warms]
    same = all(p == programs[0] for p in programs)
    n = programs[0]["configurations"]
    targets: dict[str, bool] = {"cycle_gap_le_2pct": programs[0]["cycle_gap"] <= 0.02}
    if n <= 1000:
        targets["solve_le_visibility_plus_1s"] = times["solve_s"] <= times["visibility_s"] + 1.0
    if n >= 10_000:
        targets["total_le_2x_visibility"] = times["total_over_visibility"] <= 2.0
    if cli:  # against the first plan's total: the command's plan is always a first one
        targets["cli_wall_le_total_plus_1s"] = times["cli_wall_s"] <= times["total_s"] + 1.0
    return {"cell": name, **{k: round(v, 4) for k, v in times.items()},
            "program": programs[0], "same_program_every_run": same, "targets": targets}


def compile_bytecode() -> int:
    """Compile lrplan's modules to bytecode (``__pycache__``), as ``pip install`` does, so the
    command starts as an installed one; an editable install under ``PYTHONDONTWRITEBYTECODE``
    (set on this project's build machines) would compile them from source at every start
    (~0.3 s CPU for ``lrplan plan``, docs/performance.md). The number of modules compiled."""
    import compileall
    import importlib

    files: set[Path] = set()
    for name in ("lrplan", "lrplan.importers", "lrplan.exporters", "lrplan_command"):
        where = Path(importlib.import_module(name).__file__ or "")
        if where.name == "__init__.py":
            files.update(where.parent.rglob("*.py"))
            compileall.compile_dir(where.parent, quiet=1)
        else:
            files.add(where)
            compileall.compile_file(where, quiet=1)
    return len(files)


def cli_once(path: Path, out: Path) -> tuple[float, float]:
    """Wall and CPU time (s, every thread) of the command itself, ``lrplan plan CELL -o
    program.lrp.xml -o program.json``, in a fresh process: Python's start, the imports and
    the scene build (nothing cached) come on top of the in-process phases. On a loaded
    machine compare ``cli_cpu_s`` with ``cpu_total_s``: a fresh process's one-thread
    start waits longer for a core than the in-process phases, which cast rays on two."""
    script = Path(sys.executable).parent / "lrplan"  # the console script, as typed
    command = [str(script)] if script.is_file() else [sys.executable, "-m", "lrplan.app.cli"]
    cmd = [*command, "plan", str(path), "-o", str(out / "cli.lrp.xml"), "-o", str(out / "cli.json")]
    t0, before = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
    done = subprocess.run(cmd, capture_output=True)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode not in (0, 2):           # 2: a partial program, written all the same
        raise SystemExit(f"lrplan plan {path}: exit {done.returncode}\n{done.stderr.decode()}")
    cpu = after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime
    return time.perf_counter() - t0, cpu


TARGETS = {"cycle_gap_le_2pct": "cycle gap ≤ 2 %",
           "solve_le_visibility_plus_1s": "solve ≤ visibility + 1 s",
           "total_le_2x_visibility": "total ≤ 2 × visibility",
           "cli_wall_le_total_plus_1s": "the command ≤ in-process total + 1 s"}


def _missed(targets: dict[str, bool]) -> str:
    """Each target of the cell, by name, as met / NOT met."""
    return "; ".join(f"{TARGETS.get(k, k)}: {'met' if v else 'NOT met'}" for k, v in targets.items())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--runs", type=int, default=3, help="runs per cell (median)")
    ap.add_argument("--cells", nargs="+", default=list(CELLS), choices=[*CELLS, *FAMILY, FINE])
    ap.add_argument("--family", action="store_true", help="add the many-station family's cells")
    ap.add_argument("--family-seed", type=int, default=0,
                    help="the family's seed (other parts and sphere posts of the same shapes; default 0)")
    ap.add_argument("--fine", action="store_true", help="add the industrial 2 mm × 1° grid (one run)")
    ap.add_argument("--no-cli", action="store_true", help="skip the command's wall time (cli_wall_s)")
    ap.add_argument("--no-warm", action="store_true", help="skip the warm plans (total_warm_s, ...)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING, format="%(message)s", stream=sys.stderr)
    result: dict[str, Any] = {"benchmark": "plan", "runs": args.runs, "family_seed": args.family_seed,
                              "baseline_sort_s": baseline_s()}
    if not args.no_cli:
        result["cli_bytecode_modules"] = compile_bytecode()
    cells = list(args.cells) + (list(FAMILY) if args.family else [])
    with tempfile.TemporaryDirectory() as tmp:
        result["cells"] = [bench_cell(c, Path(tmp), args.runs, not args.no_cli, not args.no_warm,
                                      args.family_seed) for c in cells]
        if args.fine:
            fine = bench_cell(FINE, Path(tmp), 1, cli=False, warm=False)
            fine["peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
            result["cells"].append(fine)
    if args.json:
        print(json.dumps(result))
        return 0
    for c in result["cells"]:
        p = c["program"]
        phases = ", ".join(f"{k[6:-2]} {v:.3f}" for k, v in c.items() if k.startswith("solve_") and
                           k != "solve_s")
        print(f"{c['cell']:12s} total {c['total_s']:.2f} s = {c['total_over_visibility']:.2f} × "
              f"visibility ({c['visibility_s']:.2f} s); solve {c['solve_s']:.3f} s ({phases}); "
              f"{p['stations']} station(s), cycle {p['cycle_s']:.1f} s, gap {100 * p['cycle_gap']:.2f} %"
              f"{' (proven)' if p['cycle_time_proven'] else ''}; "
              f"warm {c.get('total_warm_s', math.nan):.2f} s; "
              f"the command {c.get('cli_wall_s', math.nan):.2f} s "
              f"({c.get('cli_over_total_s', math.nan):+.2f} s, "
              f"CPU {c.get('cli_cpu_over_cpu_total_s', math.nan):+.2f} s)")
        print(f"{'':12s} targets: {_missed(c['targets'])}")
    print(f"baseline sort {result['baseline_sort_s']:.3f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
