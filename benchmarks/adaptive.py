"""Benchmark of adaptive sampling against uniform grids.

Cells: the example generator's (``example_cells.generate_cell``: several seeds and
sizes, open and with sphere shields) and the industrial example (seed 0, ~730k
triangles, 800 features). Each is planned end to end (``lrplan.app.pipeline.run``: sampling,
visibility, solve with the cycle-time search) on uniform grids of 60 mm × 15°,
10 mm × 5°, 10 mm × 2° and 2 mm × 1°, and adaptively from the 60 mm × 15° grid.
``--family`` adds the many-station family (``benchmarks/family.py``: nacelle skin, wing-rib
bay, door surround; 900 features and 13–26 stations by default, ``--family-features N``,
another of the family's seeds with ``--family-seed N``) beside them.

    python benchmarks/adaptive.py [--json] [--runs 3] [--quick] [--max-configurations N]
                                  [--cells NAME …] [--grids 60x15 10x5 10x2 2x1] [--jsonl FILE]
                                  [--certify] [--family] [--family-features N] [--family-seed N]
                                  [--no-scattered]
                                  [--scattered-only]

Each adaptive row also gives the lower bound on the station count over the whole finest
lattice (``adaptive_lattice_lower_bound``, ``adaptive_lattice_gap``,
``adaptive_proven_over_lattice``, the witnesses: features with pairwise-disjoint visibility
windows; see :mod:`lrplan.sampling.lattice`); ``--certify`` runs adaptive with the exact certificate
(``adaptive_lattice_exact_configurations``: lattice configurations cast for it).

Target: adaptive never has more stations or more unreached features than the best
uniform grid tried (compared as (unreached, stations)), and reaches every feature some
uniform grid reaches, in at most 2 × the time of the uniform 10 mm × 5° plan measured
in the same run (the baseline). Times are medians of ``--runs`` runs, as CPU time of the
process (all threads: ``time.process_time``), because the 2-core machine is shared and
wall times mostly measure the other work; wall times are reported beside them.

``visibility_scattered`` (per cell; ``--no-scattered`` leaves it out, ``--scattered-only``
gives only it): the visibility CPU per configuration of every call adaptive sampling makes
(its coarse grid and each round's scattered configurations, on one engine as the plan
does), against one call on the uniform 10 mm × 5° grid, each on a fresh engine,
alternating, median of max(3, ``--runs``) runs (one with ``--quick``); ``one_call_ratio``:
the adaptive set cast again in one call; the rays cast per configuration beside them.
Target: ``ratio`` ≤ 2.

A uniform grid with more than ``--max-configurations`` configurations (the 2 mm × 1° grid:
540,000 on the 3 m track) is not planned end to end here (it can be: ``benchmarks/plan.py
--fine`` plans the industrial one in 1.3 × its visibility time, 3.6 GB peak; streaming
keeps this benchmark's memory small). Its optimal station count is computed by streaming: visibility in
chunks of ``CHUNK`` configurations, keeping only the maximal ones (no other sees a
superset of features and spheres; dominated ones never lower the count), then the exact
solve on those (no cycle-time search). Reported with ``"streamed": true`` and its time.
"""

from __future__ import annotations

import argparse
import json
import logging
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from lrplan.app.pipeline import Planned, run
from lrplan.model.cell import Cell
from lrplan.model.kinematics import Configurations, grid, motion_of
from lrplan.sampling.adaptive import refine
from lrplan.solve.flow import solve
from lrplan.solve.reduce import dominated_rows
from lrplan.visibility.engine import VisibilityEngine

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))  # the example-cell generator
from example_cells import generate_cell  # noqa: E402
from family import FEATURES  # noqa: E402  (benchmarks/family.py, this script's folder)

GRIDS = (("60x15", 60.0, 15.0), ("10x5", 10.0, 5.0), ("10x2", 10.0, 2.0), ("2x1", 2.0, 1.0))
FAMILY_FEATURES = FEATURES  # the many-station family's default (benchmarks/family.py)
COARSE = (60.0, 15.0)
TIME_LIMIT_S = 300.0
CHUNK = 20_000
#: the adaptive stats about the lower bound over the finest lattice (lrplan.sampling.adaptive)
LATTICE_KEYS = ("lattice_lower_bound", "lattice_gap", "proven_over_lattice", "lattice_witnesses",
                "lattice_exact_configurations", "lattice_certify_tries")


def streamed_count(cell: Cell, z_step_mm: float, theta_step_deg: float) -> tuple[dict[str, Any], float]:
    """The optimal station count of a uniform grid too big to plan end to end (see above)."""
    t0, c0 = time.perf_counter(), time.process_time()
    conf = grid(cell, z_step_mm=z_step_mm, theta_step_deg=theta_step_deg)
    keep_z, keep_t = np.zeros(0), np.zeros(0)
    keep_cov = np.zeros((0, len(cell.features)), dtype=bool)
    keep_sph = np.zeros((0, len(cell.spheres)), dtype=bool)
    seen = np.zeros(len(cell.features), dtype=bool)
    eng = VisibilityEngine(cell)  # its scenes for every chunk
    for a in range(0, len(conf), CHUNK):
        part = conf.subset(np.arange(a, min(a + CHUNK, len(conf))))
        vis = eng.compute(part)
        usable = vis.spheres.sum(axis=1) >= cell.n_s
        seen |= vis.coverage.any(axis=0)
        cov = np.concatenate([keep_cov, vis.coverage[usable]])
        sph = np.concatenate([keep_sph, vis.spheres[usable]])
        z = np.concatenate([keep_z, part.z_mm[usable]])
        t = np.concatenate([keep_t, part.theta_deg[usable]])
        rows = np.concatenate([cov, sph], axis=1)
        _, first = np.unique(rows, axis=0, return_index=True)
        first = np.sort(first)
        maximal = first[~dominated_rows(rows[first])]
        keep_cov, keep_sph, keep_z, keep_t = cov[maximal], sph[maximal], z[maximal], t[maximal]
    motion = motion_of(cell, Configurations(keep_z, keep_t, 0, 0))
    sol = solve(keep_cov, keep_sph, cell.n_s, motion, time_limit_s=TIME_LIMIT_S)
    unreached = sorted(cell.features[k].name for k in sol.unreachable)
    out = {"stations": sol.n_stations, "unreached": len(unreached), "unreached_names": unreached,
           "bound": sol.station_lower_bound, "proven": sol.stations_proven, "configurations": len(conf),
           "maximal_configurations": len(keep_z), "streamed": True, "off_grid_stations": 0,
           "wall_s": round(time.perf_counter() - t0, 3)}
    return out, time.process_time() - c0


class _CountedEngine(VisibilityEngine):
    """A visibility engine that adds up the CPU time (all threads) and configurations of
    its calls."""

    def __init__(self, cell: Cell) -> None:
        super().__init__(cell)
        self.cpu_s, self.configurations, self.rays = 0.0, 0, 0

    def compute(self, conf: Configurations, **kwargs: Any) -> Any:
        c0 = time.process_time()
        out = super().compute(conf, **kwargs)
        self.cpu_s += time.process_time() - c0
        self.configurations += len(conf)
        self.rays += int(out.stats["rays"])
        return out


def scattered_visibility(cell: Cell, runs: int) -> dict[str, Any]:
    """Visibility CPU per configuration: every call adaptive sampling makes (its coarse grid
    and each round's scattered configurations, one engine for all, as the plan does)
    against one call on the uniform 10 mm × 5° grid, and the adaptive set cast again in one
    call; each on a fresh engine, alternating, median of ``runs`` (µs)."""
    uniform = grid(cell, z_step_mm=10.0, theta_step_deg=5.0)
    coarse = grid(cell, z_step_mm=COARSE[0], theta_step_deg=COARSE[1])
    per: dict[str, list[float]] = {"uniform": [], "adaptive": [], "one_call": []}
    n_ada, rays = 0, {"uniform": 0.0, "adaptive": 0.0}
    for _ in range(runs):
        eng = _CountedEngine(cell)
        eng.compute(uniform)
        per["uniform"].append(1e6 * eng.cpu_s / eng.configurations)
        rays["uniform"] = eng.rays / eng.configurations
        eng = _CountedEngine(cell)
        res = refine(cell, coarse, engine=eng, time_limit_s=TIME_LIMIT_S)
        per["adaptive"].append(1e6 * eng.cpu_s / eng.configurations)
        n_ada, rays["adaptive"] = eng.configurations, eng.rays / eng.configurations
        eng = _CountedEngine(cell)
        eng.compute(res.configurations)
        per["one_call"].append(1e6 * eng.cpu_s / eng.configurations)
    med = {k: statistics.median(v) for k, v in per.items()}
    return {"uniform_10x5_us_per_configuration": round(med["uniform"], 1),
            "adaptive_us_per_configuration": round(med["adaptive"], 1),
            "adaptive_one_call_us_per_configuration": round(med["one_call"], 1),
            "ratio": round(med["adaptive"] / med["uniform"], 3),
            "one_call_ratio": round(med["one_call"] / med["uniform"], 3),
            "uniform_configurations": len(uniform), "adaptive_configurations": n_ada, "runs": runs,
            # rays cast per configuration (counts, not times): adaptive's configurations see more
            "uniform_rays_per_configuration": round(rays["uniform"], 1),
            "adaptive_rays_per_configuration": round(rays["adaptive"], 1),
            "meets_target": med["adaptive"] <= 2.0 * med["uniform"]}


def cells(quick: bool, family: bool = False, family_features: int = FAMILY_FEATURES, family_seed: int = 0
          ) -> list[tuple[str, Callable[[], Cell]]]:
    """(label, builder) of the benchmark cells: the example cells, and with ``family``
    the many-station family's (benchmarks/family.py, ``family_features`` features, seed
    ``family_seed``)."""
    def example(**kw: Any) -> Callable[[], Cell]:
        return lambda: generate_cell(**kw)

    def fam(shape: str) -> Callable[[], Cell]:
        from family import family_cell  # benchmarks/family.py

        return lambda: family_cell(shape, family_seed, features=family_features, z_step_mm=COARSE[0],
                                   theta_step_deg=COARSE[1])

    extra = [(f"family-{shape}", fam(shape)) for shape in ("nacelle", "rib_bay", "door")] if family else []
    if quick:
        return [("small-seed0", example(seed=0, size="small")), *extra]
    return [("small-seed0", example(seed=0, size="small")),
            ("industrial", example(seed=0, size="industrial")),
            ("small-seed1", example(seed=1, size="small")),
            ("small-seed2", example(seed=2, size="small")),
            ("small-seed0-shielded", example(seed=0, size="small", sphere_shields=True)),
            ("medium-seed0", example(seed=0, size="medium")), *extra]


def _outcome(planned: Planned) -> dict[str, Any]:
    p = planned.program
    unreached = sorted(u.name for u in p.unreached if u.what == "feature")
    return {"stations": p.n_stations, "unreached": len(unreached), "unreached_names": unreached,
            "bound": p.station_lower_bound, "proven": p.stations_proven,
            "configurations": len(planned.configurations),
            "visibility_s": planned.timings["visibility_s"],
            "off_grid_stations": sum(1 for s in p.stations if s.off_grid)}


def _timed(cell: Cell, runs: int, **options: Any) -> tuple[dict[str, Any], float]:
    """The outcome of the first run and the median CPU time (s, all threads) of ``runs``
    runs; the median wall time goes into the outcome (``wall_s``)."""
    times, walls, first = [], [], None
    for _ in range(runs):
        t0, c0 = time.perf_counter(), time.process_time()
        planned = run(cell, time_limit_s=TIME_LIMIT_S, **options)
        times.append(time.process_time() - c0)
        walls.append(time.perf_counter() - t0)
        first = first or _outcome(planned)
        first["wall_s"] = round(statistics.median(walls), 3)
        if options.get("adaptive"):
            stats = planned.solution.stats
            first["rounds"] = stats.get("adaptive_rounds")
            first["stop"] = stats.get("adaptive_stop")
            first.update({k: stats.get(f"adaptive_{k}") for k in LATTICE_KEYS})
    assert first is not None
    return first, statistics.median(times)


def bench_cell(label: str, cell: Cell, runs: int, max_conf: int, grids: list[str],
               certify: bool = False, scattered_runs: int = 3) -> dict[str, Any]:
    vis = scattered_visibility(cell, scattered_runs) if scattered_runs else None
    if vis is not None:
        logging.info("%s visibility: %.1f µs/configuration scattered, %.1f µs uniform 10x5 (%.2f ×)", label,
                     vis["adaptive_us_per_configuration"], vis["uniform_10x5_us_per_configuration"],
                     vis["ratio"])
    uniform: dict[str, Any] = {}
    for name, dz, dt in (g for g in GRIDS if g[0] in grids):
        n = len(grid(cell, z_step_mm=dz, theta_step_deg=dt))
        if n > max_conf:
            out, sec = streamed_count(cell, dz, dt)
        else:
            out, sec = _timed(cell, runs, z_step_mm=dz, theta_step_deg=dt)
        uniform[name] = {**out, "cpu_s": round(sec, 3)}
        logging.info("%s uniform %s: %d stations, %d unreached, %.1f s CPU", label, name, out["stations"],
                     out["unreached"], sec)
    ada, sec = _timed(cell, runs, z_step_mm=COARSE[0], theta_step_deg=COARSE[1], adaptive=True,
                      certify_lattice=certify)
    logging.info("%s adaptive: %d stations, %d unreached, %.1f s CPU", label, ada["stations"],
                 ada["unreached"], sec)
    tried = list(uniform.values())
    best = min(tried, key=lambda u: (u["unreached"], u["stations"]))
    reached_by_some = set.intersection(*(set(u["unreached_names"]) for u in tried))
    base = uniform["10x5"]
    ratio = sec / base["cpu_s"]
    score, best_score = (ada["unreached"], ada["stations"]), (best["unreached"], best["stations"])
    return {
        "cell": label, "features": len(cell.features), "triangles": cell.n_triangles,
        "adaptive_stations": ada["stations"], "adaptive_unreached": ada["unreached"],
        "best_uniform_stations": best["stations"], "best_uniform_unreached": best["unreached"],
        "time_ratio_vs_10x5": round(ratio, 3), "wall_ratio_vs_10x5": round(ada["wall_s"] / base["wall_s"], 3),
        "adaptive_cpu_s": round(sec, 3), "adaptive_wall_s": ada["wall_s"],
        "adaptive_configurations": ada["configurations"],
        "visibility_scattered": vis,
        "adaptive_off_grid_stations": ada["off_grid_stations"], "adaptive_rounds": ada["rounds"],
        "adaptive_stop": ada["stop"], "adaptive_proven": ada["proven"],
        **{f"adaptive_{k}": ada[k] for k in LATTICE_KEYS},
        "reaches_every_feature_a_grid_reaches": set(ada["unreached_names"]) <= reached_by_some,
        "beats_every_uniform": all((ada["unreached"], ada["stations"]) < (u["unreached"], u["stations"])
                                   for u in tried),
        "meets_target": score <= best_score and ratio <= 2.0
        and set(ada["unreached_names"]) <= reached_by_some,
        "uniform": {k: {kk: vv for kk, vv in v.items() if kk != "unreached_names"}
                    for k, v in uniform.items()},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="one JSON object on stdout")
    ap.add_argument("--runs", type=int, default=3, help="timed runs per plan (median)")
    ap.add_argument("--quick", action="store_true", help="one small cell, one run")
    ap.add_argument("--max-configurations", type=int, default=100_000,
                    help="uniform grids larger than this get their count streamed, not planned")
    ap.add_argument("--cells", nargs="+", help="only these cells (labels as printed)")
    ap.add_argument("--grids", nargs="+", default=[g[0] for g in GRIDS], choices=[g[0] for g in GRIDS],
                    help="uniform grids to compare with (10x5 is the time baseline: always run)")
    ap.add_argument("--family", action="store_true",
                    help="also the many-station family's cells (benchmarks/family.py)")
    ap.add_argument("--family-features", type=int, default=FAMILY_FEATURES,
                    help=f"features of each family cell (default {FAMILY_FEATURES})")
    ap.add_argument("--family-seed", type=int, default=0,
                    help="the family's seed (default 0; another shows what is not tuned to seed 0)")
    ap.add_argument("--jsonl", help="also append each cell's result to this file as it finishes")
    ap.add_argument("--certify", action="store_true",
                    help="adaptive with the exact lattice certificate (lrplan.sampling.lattice.certify): "
                         "a proof, not a speed figure — the time target is for the plain adaptive plan")
    ap.add_argument("--no-scattered", action="store_true",
                    help="leave out the scattered-visibility figure (visibility_scattered)")
    ap.add_argument("--scattered-only", action="store_true",
                    help="only the scattered-visibility figure, no plans")
    args = ap.parse_args()
    grids = sorted(set(args.grids) | {"10x5"}, key=[g[0] for g in GRIDS].index)
    logging.basicConfig(level=logging.INFO, format="%(message)s")  # stderr: progress, also with --json
    for name in ("lrplan",):
        logging.getLogger(name).setLevel(logging.WARNING)
    runs = 1 if args.quick else args.runs
    rows = []
    for label, build in cells(args.quick, args.family, args.family_features, args.family_seed):
        if args.cells and label not in args.cells:
            continue
        cell = build()
        if args.scattered_only:
            rows.append({"cell": label,
                         "visibility_scattered": scattered_visibility(cell, max(3, args.runs))})
            logging.info("%s: %s", label, rows[-1]["visibility_scattered"])
            continue
        scattered_runs = 0 if args.no_scattered else 1 if args.quick else max(3, runs)
        rows.append(bench_cell(label, cell, runs, args.max_configurations, grids, args.certify,
                               scattered_runs))
        if args.jsonl:
            with open(args.jsonl, "a", encoding="utf-8") as out:
                out.write(json.dumps(rows[-1]) + "\n")
    ratios = [r["visibility_scattered"]["ratio"] for r in rows if r.get("visibility_scattered")]
    if args.scattered_only:
        print(json.dumps({"cells": rows, "max_scattered_visibility_ratio": max(ratios, default=None)}))
        return
    summary = {
        "cells": len(rows), "runs": runs, "coarse_grid": "60x15", "certify": args.certify,
        "family_seed": args.family_seed, "family_features": args.family_features,
        "meets_target": sum(r["meets_target"] for r in rows),
        "beats_every_uniform": [r["cell"] for r in rows if r["beats_every_uniform"]],
        "max_time_ratio_vs_10x5": max(r["time_ratio_vs_10x5"] for r in rows),
        "proven_over_lattice": [r["cell"] for r in rows if r["adaptive_proven_over_lattice"]],
        # visibility CPU per configuration, adaptive's calls over the uniform 10 × 5 grid's
        "max_scattered_visibility_ratio": max(ratios, default=None),
    }
    if args.json:
        print(json.dumps({"cells": rows, "summary": summary}))
        return
    print(f"{'cell':<22} {'60x15':>7} {'10x5':>7} {'10x2':>7} {'2x1':>7} {'adaptive':>9} {'lattice LB':>10} "
          f"{'time ×10x5':>10}  target")
    for r in rows:
        u = r["uniform"]
        cols = [f"{u[g]['stations']}/{u[g]['unreached']}" if g in u else "—"
                for g in ("60x15", "10x5", "10x2", "2x1")]
        verdict = ("met" if r["meets_target"] else "MISSED") + (
            " (beats every grid)" if r["beats_every_uniform"] else "")
        ada = f"{r['adaptive_stations']}/{r['adaptive_unreached']}"
        lb = f"{r['adaptive_lattice_lower_bound']}" + (" proven" if r["adaptive_proven_over_lattice"] else "")
        print(f"{r['cell']:<22} {cols[0]:>7} {cols[1]:>7} {cols[2]:>7} {cols[3]:>7} {ada:>9} {lb:>10} "
              f"{r['time_ratio_vs_10x5']:>10.2f}  {verdict}")
    print("stations/unreached features; time: median of", runs,
          "run(s), CPU time of adaptive over uniform 10x5;",
          "grids over --max-configurations: count streamed (see --help)")
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
