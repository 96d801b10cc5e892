"""CPU time of what ``lrplan plan`` does around the solve: load, assembly, export.

Per cell (those of :mod:`plan`: ``--cells rib_bay_fine door_fine …``), written once as a
YAML cell: the load (``lrplan.app.pipeline.load``), the working copy run() plans
(``_prepared``: validation, targets on the part), then, with visibility and the solve done
once, the assembly and the accuracy pass exactly as ``run`` does them after its solve
(assemble, linearised, the accuracy and run stats) and the export of ``program.lrp.xml``
and ``program.json`` (each export from a freshly assembled program: no rounding cached).
Medians of ``--runs`` (after one untimed assembly and export: a process's first imports
scipy's parts), CPU time of the process (``time.process_time``). ``--out DIR``
keeps the written programs, to compare revisions byte for byte (``cmp``); run the script
in a checkout of each revision for an A/B.

    python benchmarks/post_solve.py [--json] [--runs 5] [--cells rib_bay_fine door_fine] [--out DIR]
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import logging
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from plan import FAMILY, write_cell  # benchmarks/plan.py (this script's folder)


def _cpu(f: Callable[[], Any]) -> tuple[float, Any]:
    c = time.process_time()
    out = f()
    return time.process_time() - c, out


def _after_solve(cell: Any, vis: Any, solution: Any, moved: list[str]) -> Any:
    """What lrplan.app.pipeline.run does after its solve (no budget, no adaptive sampling)."""
    from lrplan.app import pipeline as p
    from lrplan.model.instrument import Instrument

    program = p.assemble(cell, vis, solution, None)
    accuracy = p.linearised(p.chain_of_program(cell, cell.instrument, program))
    program = p.with_accuracy(program, accuracy, cell.feature_names, None)
    default_model = cell.instrument == Instrument()
    stats = {**{k: json.loads(v) for k, v in program.stats},
             "instrument_model": ("lrplan defaults (not a verified datasheet figure)" if default_model
                                  else "declared by the cell"), **p.accuracy_stats(cell)}
    stats.update(p.left_out_stats(cell, moved, {u.name for u in program.unreached if u.what == "feature"}))
    return dataclasses.replace(program, stats=p.stat_items(stats))


def bench_cell(name: str, folder: Path, out: Path, runs: int) -> dict[str, Any]:
    from lrplan import exporters
    from lrplan.app.pipeline import _prepared, _visibility_reaching, load, plan_settings
    from lrplan.model.kinematics import grid, motion_of
    from lrplan.solve.flow import solve

    path = str(write_cell(name, folder))
    times: dict[str, list[float]] = {k: [] for k in ("load_s", "prepared_s", "assembly_s", "export_xml_s",
                                                      "export_json_s")}
    cell = load(path)
    for _ in range(runs):
        times["load_s"].append(_cpu(lambda: load(path))[0])
        t, (planned_cell, moved) = _cpu(lambda: _prepared(cell, plan_settings({})))  # noqa: B023
        times["prepared_s"].append(t)
    conf = grid(planned_cell)
    vis = _visibility_reaching(planned_cell, conf, "auto", None, moved)
    solution = solve(vis.coverage, vis.spheres, planned_cell.n_s, motion_of(planned_cell, conf))
    target = out / name
    target.mkdir(parents=True, exist_ok=True)
    for k in range(runs + 1):  # the first untimed: a process's first plan imports scipy's parts
        t, program = _cpu(lambda: _after_solve(planned_cell, vis, solution, moved))
        t_xml = _cpu(functools.partial(exporters.write, program, target / "program.lrp.xml"))[0]
        t_json = _cpu(functools.partial(exporters.write, program, target / "program.json"))[0]
        if k:
            times["assembly_s"].append(t)
            times["export_xml_s"].append(t_xml)
            times["export_json_s"].append(t_json)
    med = {k: round(statistics.median(v), 4) for k, v in times.items()}
    return {"cell": name, **med, "total_s": round(sum(med.values()), 4), "stations": program.n_stations,
            "configurations": len(conf)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--runs", type=int, default=5, help="runs per phase (median)")
    ap.add_argument("--cells", nargs="+", default=["rib_bay_fine", "door_fine"],
                    choices=["industrial", "demo", "one_feature", *FAMILY])
    ap.add_argument("--out", type=Path, help="keep the written programs here (default: a temporary folder)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING, format="%(message)s", stream=sys.stderr)
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp) / "out"
        cells = [bench_cell(c, Path(tmp), out, args.runs) for c in args.cells]
    if args.json:
        print(json.dumps({"benchmark": "post_solve", "runs": args.runs, "cells": cells}))
        return 0
    for c in cells:
        print(f"{c['cell']:13s} load {c['load_s']:.3f}  prepared {c['prepared_s']:.3f}  assembly "
              f"{c['assembly_s']:.3f}  XML {c['export_xml_s']:.3f}  JSON {c['export_json_s']:.3f}  "
              f"= {c['total_s']:.3f} s CPU ({c['stations']} stations)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
