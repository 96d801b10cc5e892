"""Benchmark of the predicted accuracy: Monte Carlo over a whole program vs linearised.

Plans the industrial example (``python examples/make_example_cell.py --size industrial
-o DIR``; made in a temporary folder unless ``--cell`` names a cell file), then times the
two uncertainty paths over its program and compares them:

    python benchmarks/uncertainty.py [--json] [--quick] [--runs 3] [--samples 2000] [--cell cell.yaml]
    python benchmarks/uncertainty.py --budget 0.03 [--strategy network] [--calibration 5] [--json] [--runs 3]
    python benchmarks/uncertainty.py --strategies [--stations 25] [--table u95.csv] [--json]
    python benchmarks/uncertainty.py --per-scan [--cell cell.yaml] [--json]

``--strategies``: the program's u95 per feature under chain (free spheres, and spheres
calibrated to 5 µm), nominal (5 µm) and network (free, 5 µm), linearised and Monte Carlo
side by side (summary; the per-feature table with ``--table``); ``--stations N`` extends the
program to N stations first (configurations that keep the N_s rule, farthest in (z, θ) from
those chosen), features at the station of smallest instrument-only u95.

``--per-scan``: Monte Carlo with every sphere reading a simulated scan (9 points placed at
random on a 20° cap, fitted scan by scan) against the linearised models of the ``random``,
``spiral`` and ``even`` patterns with those points.

``--quick``: the medium example, one run.

``--budget MM``: instead, plan the cell with the global budget ``max_uncertainty_mm = MM``
(``lrplan.accuracy.budget.plan_with_budget``: solve, repair, verify) and report its median wall
and CPU time beside the unbudgeted plan's (same cell, same run; ``budgeted_to_unbudgeted_cpu_ratio``,
target ≤ 2), its ratio to the baseline kernel, the stations found, the relaxation's
bound, the rounds, the number of candidate programs evaluated (linearised) and the features
over budget.

Figures: the median wall time of the Monte Carlo path (``--samples`` samples of every
sphere and point reading of the program, batched Kabsch fits) and of the linearised path,
the Monte Carlo's CPU time too (all threads: on a shared machine wall time includes
waiting), and its ratio to a fixed numpy kernel timed in the same run (sort of 2^22 floats);
``max_relative_difference``: the largest |MC − linearised| / linearised over the stations'
registration uncertainty (the figure the issue checks, ≤ 5 %), and the same over the
features' position U95 and normal U95 (sampling noise of ~1/√(2N) per figure, N samples;
the maximum over 800 features is ~3.5 of those), with the features' signed mean and rms
relative difference beside 1/√(2N): a bias of the linearised path would show in the mean.
Target: Monte Carlo within 2 s for ≥ 1,000 samples.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import lrplan
import numpy as np
from baseline import baseline_s  # benchmarks/baseline.py (this script's folder)
from lrplan.accuracy.uncertainty import chain_of_program, linearised, monte_carlo, relative_difference
from lrplan.app.pipeline import run

ROOT = Path(__file__).resolve().parents[1]


def _median_s(fn: Any, runs: int) -> tuple[float, float, Any]:
    """Median wall time and median CPU time (all threads; tells a busy machine apart) of fn()."""
    times, cpu, out = [], [], None
    for _ in range(runs):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(times), statistics.median(cpu), out


def _random_pattern(inst: Any) -> Any:
    from lrplan.model.instrument import Instrument

    return Instrument(**{**inst.__dict__, "sphere_pattern": "random"})


def measure(cell_path: Path, runs: int, samples: int) -> dict[str, Any]:
    cell = lrplan.load(cell_path)
    planned = run(cell, time_limit_s=120.0)
    chain = chain_of_program(cell, cell.instrument, planned.program)
    base = baseline_s(runs)
    lin_s, _, lin = _median_s(lambda: linearised(chain), runs)
    mc_s, mc_cpu, mc = _median_s(lambda: monte_carlo(chain, samples, 0), runs)
    rel = relative_difference(mc, lin)
    random_chain = chain_of_program(cell, _random_pattern(cell.instrument), planned.program)
    rel_scan = relative_difference(monte_carlo(random_chain, samples, 1, per_scan=True),
                                   linearised(random_chain))
    ok = np.isfinite(lin.feature_u95_mm) & np.isfinite(mc.feature_u95_mm)
    signed = (mc.feature_u95_mm[ok] - lin.feature_u95_mm[ok]) / lin.feature_u95_mm[ok]
    return {
        "cell": cell.name, "stations": planned.program.n_stations, "features": len(cell.features),
        "points_measured": int(sum(len(p) for p in chain.station_points)),
        "samples": samples, "runs": runs,
        "monte_carlo_s": round(mc_s, 3), "monte_carlo_cpu_s": round(mc_cpu, 3),
        "linearised_s": round(lin_s, 4),
        "baseline_sort_2e22_s": round(base, 4),
        "monte_carlo_ratio_to_baseline": round(mc_s / base, 2),
        "max_relative_difference": round(rel["stations"], 4),
        "max_relative_difference_features": round(rel["features"], 4),
        "max_relative_difference_normals": round(rel["normals"], 4),
        # bias check of the features' linearised U95: the signed mean and the spread of
        # (MC − lin)/lin over the features, against MC's sampling noise ≈ 1/√(2N) per figure
        "mean_signed_relative_difference_features": round(float(np.mean(signed)), 4),
        "rms_relative_difference_features": round(float(np.sqrt(np.mean(signed**2))), 4),
        "sampling_noise_1_over_sqrt_2n": round(1.0 / np.sqrt(2.0 * samples), 4),
        "max_relative_difference_stations_k2": round(rel["stations_k2"], 4),
        "max_relative_difference_features_k2": round(rel["features_k2"], 4),
        # the per-scan random pattern: each sphere reading a simulated scan, against the random model
        "per_scan_random_max_relative_difference_stations": round(rel_scan["stations"], 4),
        "per_scan_random_max_relative_difference_features": round(rel_scan["features"], 4),
        "registration_u95_mm_max": round(float(np.max(lin.registration_u95_mm)), 5),
        "registration_u_k2_worst_mm_max": round(float(np.max(lin.registration_u_k2_worst_mm)), 5),
        "feature_u95_mm_max": round(float(np.nanmax(lin.feature_u95_mm)), 5),
        "monte_carlo_within_2s": mc_s <= 2.0,
    }


STRATEGIES = (("chain", None), ("chain", 5.0), ("nominal", 5.0), ("network", None), ("network", 5.0))


def _extended(planned: Any, stations: int) -> tuple[np.ndarray, list[np.ndarray], np.ndarray]:
    """The program's configurations, extended to ``stations`` by configurations that keep the
    N_s rule, each the one farthest (normalised z, θ) from those chosen; every feature then
    measured at the chosen station of smallest instrument-only u95 (configuration indices,
    spheres per station, feature → station)."""
    from lrplan.accuracy.budget import instrument_u95

    vis, conf, cell = planned.visibility, planned.configurations, planned.cell
    order = [int(st.configuration) for st in planned.program.stations]
    seen = vis.spheres[order].any(axis=0)
    zn = (conf.z_mm - conf.z_mm.min()) / max(float(np.ptp(conf.z_mm)), 1.0)
    tn = np.radians(conf.theta_deg)
    while len(order) < stations:
        ok = (vis.spheres & seen[None]).sum(axis=1) >= cell.n_s
        ok[order] = False
        if not ok.any():
            break
        dt = np.abs(np.angle(np.exp(1j * (tn[:, None] - tn[order][None])))) / np.pi
        d = np.min(np.abs(zn[:, None] - zn[order][None]) + dt, axis=1)
        c = int(np.argmax(np.where(ok, d, -1.0)))
        order.append(c)
        seen |= vis.spheres[c]
    o = np.array(order, dtype=np.int64)
    lower = instrument_u95(cell, cell.instrument, conf, vis.coverage)[o]
    fs = np.where(np.isfinite(lower).any(axis=0), np.argmin(lower, axis=0), -1)
    return o, [np.flatnonzero(vis.spheres[c]) for c in o], fs


def measure_strategies(cell_path: Path, samples: int, stations: int | None,
                       out: Path | None) -> dict[str, Any]:
    """u95 per feature for chain, nominal and network (free and calibrated spheres) on one
    program, linearised and Monte Carlo; the per-feature table to ``out`` (CSV) if given."""
    from lrplan.accuracy.uncertainty import build_chain
    from lrplan.model.instrument import Registration

    cell = lrplan.load(cell_path)
    planned = run(cell, time_limit_s=120.0)
    conf = planned.configurations
    if stations:
        order, spheres, fs = _extended(planned, stations)
    else:
        ch0 = chain_of_program(cell, cell.instrument, planned.program)
        order = np.array([st.configuration for st in planned.program.stations], dtype=np.int64)
        spheres, fs = ch0.spheres, ch0.feature_station
    rows: dict[str, Any] = {}
    table = {}
    for strategy, cal in STRATEGIES:
        cell.registration = Registration(strategy, cal)
        chain = build_chain(cell, cell.instrument, conf.z_mm[order], conf.theta_deg[order], spheres, fs)
        t0 = time.perf_counter()
        lin = linearised(chain)
        lin_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        mc = monte_carlo(chain, samples, 0)
        mc_s = time.perf_counter() - t0
        rel = relative_difference(mc, lin)
        key = f"{strategy}" + (f"_calibrated_{cal:g}um" if cal is not None else "_free")
        table[key] = (lin.feature_u95_mm, mc.feature_u95_mm)
        ok = np.isfinite(lin.feature_u95_mm)
        rows[key] = {"feature_u95_mm_median": round(float(np.median(lin.feature_u95_mm[ok])), 5),
                     "feature_u95_mm_max": round(float(np.max(lin.feature_u95_mm[ok])), 5),
                     "feature_u_k2_worst_mm_max": round(float(np.nanmax(lin.feature_u_k2_worst_mm)), 5),
                     "registration_u95_mm_max": round(float(np.max(lin.registration_u95_mm)), 5),
                     "max_relative_difference_stations": round(rel["stations"], 4),
                     "max_relative_difference_features": round(rel["features"], 4),
                     "linearised_s": round(lin_s, 3), "monte_carlo_s": round(mc_s, 3)}
    if out is not None:
        names = cell.feature_names
        with open(out, "w", encoding="utf-8") as fh:
            fh.write("feature," + ",".join(f"{k}_lin,{k}_mc" for k in table) + "\n")
            for i, name in enumerate(names):
                fh.write(name + "," + ",".join(f"{a[i]:.6f},{b[i]:.6f}" for a, b in table.values()) + "\n")
    return {"cell": cell.name, "stations": len(order), "features": len(cell.features), "samples": samples,
            "strategies": rows}


def measure_per_scan(cell_path: Path, samples: int) -> dict[str, Any]:
    """The per-scan random pattern: every sphere reading a simulated scan of 9 points placed at
    random on a 20° cap, fitted (Monte Carlo), against the linearised model of the ``random``
    pattern and, for contrast, of the ``spiral`` pattern with the same points and cap."""
    from lrplan.model.instrument import Instrument

    cell = lrplan.load(cell_path)
    planned = run(cell, time_limit_s=120.0)
    out: dict[str, Any] = {"cell": cell.name, "stations": planned.program.n_stations, "samples": samples}
    rand = Instrument(**{**cell.instrument.__dict__, "sphere_pattern": "random", "points_per_sphere": 9,
                         "sphere_cap_deg": 20.0})
    chain = chain_of_program(cell, rand, planned.program)
    mc = monte_carlo(chain, samples, 0, per_scan=True)
    for name in ("random", "spiral", "even"):
        model = Instrument(**{**rand.__dict__, "sphere_pattern": name})
        rel = relative_difference(mc, linearised(chain_of_program(cell, model, planned.program)))
        out[f"model_{name}_max_relative_difference_stations"] = round(rel["stations"], 4)
        out[f"model_{name}_max_relative_difference_features"] = round(rel["features"], 4)
    return out


def measure_budget(cell_path: Path, runs: int, budget_mm: float, strategy: str | None = None,
                   calibration_um: float | None = None) -> dict[str, Any]:
    """The budgeted plan of the cell (global budget ``budget_mm``; registration ``strategy``
    instead of the cell's; spheres as the cell declares them, or every one calibrated to
    ``calibration_um`` (1σ per axis; ``nominal`` needs it)): time and outcome."""
    from lrplan.accuracy import budget as budget_module
    def load() -> Any:
        cell = lrplan.load(cell_path)
        if strategy:
            cell.registration = dataclasses.replace(cell.registration, strategy=strategy)
        if calibration_um is not None:
            cell.registration = dataclasses.replace(cell.registration, sphere_calibration_um=calibration_um,
                                                    sphere_calibration_by_name_um={})
        return cell

    base = baseline_s(runs)
    calls = {"n": 0}
    u95 = budget_module._Problem.u95

    def counted(self: Any, orders: Any, *a: Any, **k: Any) -> Any:
        calls["n"] += len(orders)
        return u95(self, orders, *a, **k)

    # the unbudgeted plan (same cell, same options, with its accuracy) timed in the same run
    free_wall, free_cpu, _ = _median_s(lambda: run(load(), time_limit_s=120.0), runs)
    budget_module._Problem.u95 = counted  # type: ignore[method-assign]
    try:
        wall, cpu, planned = _median_s(lambda: run(load(), max_uncertainty_mm=budget_mm,
                                                   time_limit_s=120.0), runs)
    finally:
        budget_module._Problem.u95 = u95  # type: ignore[method-assign]
    b = planned.budget
    lin = b.linearised.feature_u95_mm
    possible = np.isfinite(b.best_achievable_mm) & (b.best_achievable_mm <= b.target_mm)
    reasons: dict[str, int] = {}
    for why in b.over_budget.values():
        key = why.split(":")[0].split(";")[0]  # the reason, without its figures
        reasons[key] = reasons.get(key, 0) + 1
    return {
        "cell": planned.cell.name, "budget_mm": budget_mm, "runs": runs,
        "registration_strategy": planned.cell.registration.strategy,
        "sphere_calibration_um": planned.cell.registration.sphere_calibration_um,
        "budget_margin": planned.cell.budget.budget_margin,
        "features": len(lin),
        # the goal: every feature whose best achievable u95 is within the target ends within it
        "features_achievable": int(possible.sum()),
        "features_achievable_met": int((possible & (lin <= b.target_mm)
                                        & (b.monte_carlo.feature_u95_mm <= b.budget_mm)).sum()),
        "features_not_achievable": int((~possible & np.isfinite(b.best_achievable_mm)).sum()),
        # chain: achievable by the floor, but over the target even as the first station everywhere
        "features_without_chain_witness": b.stats.get("budget_features_without_chain_witness", 0),
        "features_listed": len(b.over_budget),
        "best_achievable_u95_mm_median": round(float(np.nanmedian(
            np.where(np.isfinite(b.best_achievable_mm), b.best_achievable_mm, np.nan))), 6),
        "over_budget_reasons": reasons,
        "budgeted_plan_s": round(wall, 3), "budgeted_plan_cpu_s": round(cpu, 3),
        "unbudgeted_plan_s": round(free_wall, 3), "unbudgeted_plan_cpu_s": round(free_cpu, 3),
        "budgeted_to_unbudgeted_cpu_ratio": round(cpu / max(free_cpu, 1e-9), 2),
        "baseline_sort_2e22_s": round(base, 4), "budgeted_plan_ratio_to_baseline": round(wall / base, 2),
        "stations": planned.program.n_stations, "relaxation_bound": b.relaxation_bound,
        "station_gap": planned.program.n_stations - b.relaxation_bound,
        "budget_proven": b.proven, "rounds": b.rounds, "programs_evaluated": calls["n"] // max(runs, 1),
        "features_over_budget": len(b.over_budget),
        "station_configurations": [int(c) for c in b.solution.stations],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--samples", type=int, default=2000)
    ap.add_argument("--cell", type=Path, help="a cell file (default: the industrial example)")
    ap.add_argument("--quick", action="store_true", help="the medium example, one run")
    ap.add_argument("--budget", type=float, metavar="MM", help="time the plan with this u95 budget (mm)")
    ap.add_argument("--strategy", choices=("chain", "nominal", "network"),
                    help="with --budget: plan with this registration strategy instead of the cell's")
    ap.add_argument("--calibration", type=float, metavar="UM",
                    help="with --budget: every sphere calibrated to UM (1σ per axis; nominal needs it)")
    ap.add_argument("--strategies", action="store_true",
                    help="u95 per feature for chain, nominal and network, linearised and Monte Carlo")
    ap.add_argument("--stations", type=int,
                    help="with --strategies: extend the program to this many stations")
    ap.add_argument("--table", type=Path, help="with --strategies: write the per-feature u95 table (CSV)")
    ap.add_argument("--per-scan", action="store_true",
                    help="the per-scan random sphere pattern (9 points, 20° cap) against the models")
    args = ap.parse_args()
    if args.quick:
        args.runs = 1
    with tempfile.TemporaryDirectory() as tmp:
        cell_path = args.cell
        if cell_path is None:
            subprocess.run([sys.executable, str(ROOT / "examples" / "make_example_cell.py"), "--size",
                            "medium" if args.quick else "industrial", "-o", tmp], check=True,
                           capture_output=True)
            cell_path = Path(tmp) / "cell.yaml"
        if args.strategies:
            out = measure_strategies(cell_path, args.samples, args.stations, args.table)
        elif args.per_scan:
            out = measure_per_scan(cell_path, args.samples)
        elif args.budget is not None:
            out = measure_budget(cell_path, args.runs, args.budget, args.strategy, args.calibration)
        else:
            out = measure(cell_path, args.runs, args.samples)
    if args.json:
        print(json.dumps(out))
        return
    for k, v in out.items():
        print(f"{k}: {v}")


if __name__ == "__main__":
    main()
