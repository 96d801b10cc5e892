"""Same-run A/B of the solver: an older revision's ``solve`` against this tree's, on the
same matrices, alternating, median of ``--runs`` (CPU time of the process, all threads,
because the machine may be shared; wall time beside).

The older revision's ``plugin/`` is extracted with ``git archive REV plugin`` into a
temporary folder and imported as ``lrplan_old`` (its imports are relative). Cells: the
many-station family (``benchmarks/family.py``, ``FEATURES`` features) at ``--steps`` (default
100 mm × 15°: 624 configurations), visibility computed once with this tree.

    python benchmarks/solve_ab.py --base REV [--json] [--runs 3] [--shapes nacelle rib_bay door]
        [--seeds 0 1 2] [--steps 10 9] [--industrial]

``--seeds``: the family cells of each seed (default 0). Each row says whether the two
revisions gave the same result on every run (``same_result``: the stations in order, the
station bound and proof, the cycle, its bound, gap and proof, the order's proof).

``--industrial`` adds the generated industrial example (``generate_cell(0, "industrial")``,
10,836 configurations, as ``benchmarks/plan.py --cells industrial`` plans it).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path
from typing import Any

from family import FEATURES, SHAPES, family_cell  # benchmarks/family.py
from lrplan.model.kinematics import grid, motion_of
from lrplan.solve.flow import solve
from lrplan.visibility.engine import compute_visibility

ROOT = Path(__file__).resolve().parents[1]


def old_solver(rev: str, folder: Path) -> Any:
    """``solve`` of revision ``rev`` (its plugin/ imported as lrplan_old)."""
    archive = folder / "old.tar"
    subprocess.run(["git", "-C", str(ROOT), "archive", "-o", str(archive), rev, "plugin"], check=True)
    with tarfile.open(archive) as tar:
        tar.extractall(folder, filter="data")
    (folder / "plugin").rename(folder / "lrplan_old")
    sys.path.insert(0, str(folder))
    from lrplan_old.solve.flow import solve as old_solve  # type: ignore[import-not-found]

    return old_solve


def one(fn: Any, cov: Any, sph: Any, n_s: int, motion: Any) -> dict[str, Any]:
    t, w = time.process_time(), time.perf_counter()
    sol = fn(cov, sph, n_s, motion, time_limit_s=600.0)
    cpu, wall = time.process_time() - t, time.perf_counter() - w
    result = [[int(x) for x in sol.stations], int(sol.station_lower_bound), bool(sol.stations_proven),
              bool(sol.sequence_proven), repr(float(sol.cycle_time_s)), repr(float(sol.cycle_lower_bound_s)),
              repr(float(sol.cycle_gap)), bool(sol.cycle_time_proven), str(sol.status)]
    return {"cpu_s": cpu, "wall_s": wall,
            "result": hashlib.sha256(json.dumps(result).encode()).hexdigest()[:12],
            "stations": len(sol.stations), "cycle_s": round(float(sol.cycle_time_s), 3),
            "cycle_gap": round(float(sol.cycle_gap), 5), "cycle_time_proven": bool(sol.cycle_time_proven)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True, help="the older revision (a commit, branch or tag)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--shapes", nargs="*", default=list(SHAPES), choices=SHAPES)
    ap.add_argument("--seeds", "--seed", nargs="*", type=int, default=[0], help="family cell seeds")
    ap.add_argument("--steps", nargs=2, type=float, default=(100.0, 15.0), metavar=("Z_MM", "THETA_DEG"))
    ap.add_argument("--industrial", action="store_true", help="add the industrial example")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        old = old_solver(args.base, Path(tmp))
        cells = [(shape, seed) for seed in args.seeds for shape in args.shapes] + \
            ([("industrial", 0)] if args.industrial else [])
        for shape, seed in cells:
            if shape == "industrial":
                sys.path.insert(0, str(ROOT / "examples"))      # the example-cell generator
                from example_cells import generate_cell

                cell = generate_cell(0, "industrial")
            else:
                cell = family_cell(shape, seed, features=FEATURES, z_step_mm=args.steps[0],
                                   theta_step_deg=args.steps[1])
            conf = grid(cell)
            vis = compute_visibility(cell, conf)
            motion = motion_of(cell, conf)
            runs: dict[str, list[dict[str, Any]]] = {"base": [], "this": []}
            for _ in range(args.runs):
                for name, fn in (("base", old), ("this", solve)):
                    runs[name].append(one(fn, vis.coverage, vis.spheres, cell.n_s, motion))
            row: dict[str, Any] = {"cell": shape, "seed": seed, "configurations": len(conf),
                                   "same_result": len({r["result"] for rs in runs.values() for r in rs}) == 1}
            for name, rs in runs.items():
                row[name] = {**rs[0], "cpu_s": round(statistics.median(r["cpu_s"] for r in rs), 3),
                             "wall_s": round(statistics.median(r["wall_s"] for r in rs), 3)}
            row["cpu_ratio_base_over_this"] = round(row["base"]["cpu_s"] / row["this"]["cpu_s"], 2)
            rows.append(row)
            if not args.json:
                print(json.dumps(row))
    if args.json:
        print(json.dumps({"benchmark": "solve_ab", "base": args.base, "runs": args.runs, "cells": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
