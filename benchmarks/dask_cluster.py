"""Benchmark of lrplan on dask.distributed: a 16-cell batch on 1 and 2 workers, and one
very fine visibility grid spread over the workers.

    python benchmarks/dask_cluster.py [--json] [--repeats 1] [--quick] [--batch-only]

Batch: 16 variants of the shipped example cell (Δ 40, 42.5, 45, 47.5° × 40, 50, 60, 70
samples per axis; each plans in about half a second to a second). ``seconds_1_worker`` is the
in-process path (``--workers 1``), ``seconds_2_workers`` a LocalCluster of 2 worker
processes (its start-up and the workers' first import of lrplan reported apart,
``cluster_start_s``); both get the cells in the same order with the costs ``lrplan batch``
gives them (:func:`lrplan.app.batch.planning_work`: on workers the largest start first).
``speedup_2_workers`` = the ratio of their medians over ``--repeats``;
``identical_programs`` the cells whose programs have one run identity (a hash of the whole
program) in every run, in-process and on workers. Target on a 2-core machine: speedup ≥ 1.6.

Visibility: the example cell at 1 mm × 1° (3001 z × 360 θ = 1,080,360 configurations),
computed once by ``compute_visibility`` in this process and once split by θ groups over
the 2 workers (``compute_visibility_distributed``, scenes built once per worker); both
in configurations per second, the cluster figure per worker, and whether the two
results are equal. ``--quick``: 4 cells and a 10 mm × 1° grid (108,360 configurations).

Default: ``seconds_default`` is the same 16 cells with no ``--workers`` (lrplan's choice,
lrplan.app.distributed.run_auto), ``seconds_default_3`` / ``seconds_1_worker_3`` three
cells either way: the default must never be slower than in-process. ``parallelism_1`` /
``parallelism_2``: the tasks' summed CPU time over the wall time, how many cores the batch
actually got. The CPU figures (every thread of the planning processes; medians):
``task_cpu_s_1_worker`` / ``task_cpu_s_2_workers`` the tasks' CPU in this process and on
the workers, ``cpu_over_in_process_2`` their ratio; ``cpu_s_1_worker`` this process's CPU
over the in-process batch, ``worker_cpu_s_2_workers`` the worker processes' and
``client_cpu_s_2_workers`` this process's (client and scheduler) over the 2-worker batch,
``all_cpu_over_in_process_2`` = (workers + client) / in-process: what going to workers costs
in work; ``serial_fraction_2`` the client's part; ``cores_1_worker`` / ``cores_2_workers`` the
cores each run got, and ``speedup_bound_2_free_cores`` the speed-up that work allows on two
free cores (:func:`overhead_figures`): whether the target is reachable, read on a loaded machine.

The figures depend on what else runs on the machine: ``load_average`` is printed beside
them, and ``sched_autogroup`` (Linux): with it on, the kernel shares the CPU between
terminal sessions first, so worker processes started from one session share that
session's part of a busy machine and cannot speed it up.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import statistics
import sys
import time
from typing import Any

import numpy as np
from lrplan.app.batch import BatchJob, plan_cell, planning_work
from lrplan.app.distributed import client_for, compute_visibility_distributed, run_auto, run_tasks
from lrplan.app.example import example_cell
from lrplan.exporters.json import run_identity
from lrplan.model.cell import Cell
from lrplan.model.kinematics import grid
from lrplan.visibility.engine import clear_scene_cache, compute_visibility

OPTIONS: dict[str, Any] = {"time_limit_s": 100.0}


def batch_cells(count: int) -> list[tuple[Cell, int]]:
    """(cell, samples per axis): Δ variants × sampling variants of the example cell."""
    base = example_cell()
    out = []
    for k in range(count):
        cell = example_cell() if k else base
        delta = (40.0, 42.5, 45.0, 47.5)[k % 4]
        for f in cell.features:
            f.max_incidence_deg = delta
        n = 40 + 10 * ((k // 4) % 4)
        cell.name = f"example-d{delta:g}-n{n}"
        out.append((cell, n))
    return out


def _jobs(cells: list[tuple[Cell, int]]) -> list[tuple[str, tuple[Any, ...]]]:
    return [(c.name, (c, {**OPTIONS, "n_z": n, "n_theta": n}, False)) for c, n in cells]


def _costs(cells: list[tuple[Cell, int]]) -> list[float]:
    """What ``lrplan batch`` gives the scheduler (largest cells first on workers)."""
    return [planning_work(c, {"n_z": n, "n_theta": n}) for c, n in cells]


def default_seconds(cells: list[tuple[Cell, int]]) -> tuple[float, list[str]]:
    """(batch s, lrplan's notes on where it ran) with the default place (no --workers)."""
    notes: list[str] = []
    t0 = time.perf_counter()
    outcomes = run_auto(plan_cell, _jobs(cells), note=notes.append, cost=_costs(cells))
    if any(o.state != "done" for o in outcomes):
        raise SystemExit("cells failed")
    return time.perf_counter() - t0, notes


def _worker_cpu(client: Any) -> float:
    """The CPU seconds of every worker process so far (every thread: tasks, dask's own)."""
    return sum(client.run(time.process_time).values())


def batch_seconds(cells: list[tuple[Cell, int]], workers: int
                  ) -> tuple[float, float, list[Any], float, float]:
    """(cluster start s, batch s, results, this process's CPU s during the batch, the worker
    processes' CPU s during it) of one batch run on ``workers`` (1: in this process)."""
    jobs = [BatchJob(c.name, "", c) for c, _ in cells]
    worker_cpu = 0.0
    t0 = time.perf_counter()
    with client_for(workers) as client:
        if client is not None:  # started, and lrplan imported and warmed up on every worker
            client.wait_for_workers(workers)
            client.run(importlib.import_module, "lrplan.app.pipeline")
            worker_cpu = -_worker_cpu(client)
        t1, cpu1 = time.perf_counter(), time.process_time()
        outcomes = run_tasks(plan_cell, _jobs([(j.cell, n) for j, (_, n) in zip(jobs, cells, strict=True)]),
                             client, cost=_costs(cells))
        t2, cpu2 = time.perf_counter(), time.process_time()
        if client is not None:
            worker_cpu += _worker_cpu(client)
    failed = [o.key for o in outcomes if o.state != "done"]
    if failed:
        raise SystemExit(f"cells failed: {failed}")
    return t1 - t0, t2 - t1, [o.result for o in outcomes], cpu2 - cpu1, worker_cpu


def overhead_figures(s1: float, p1: list[Any], here_cpu_1: float, s2: float, p2: list[Any],
                     client_cpu_2: float, worker_cpu_2: float) -> dict[str, float]:
    """Where the two workers' time goes, in CPU seconds (what a loaded machine does not
    change much, unlike wall times): the tasks' CPU in this process and on the workers
    (every thread of the process: the ray casts too), the worker processes' whole CPU
    (between tasks too: dask's own work), this process's CPU while the workers ran
    (sending, receiving, the scheduler: the serial part), and the speed-up that CPU allows
    on two free cores: the in-process wall time over the larger of the longest task and
    half of all the CPU the 2-worker run spent (workers and this process share the two
    cores; the in-process batch counted at one core, or at the cores it got when more)."""
    cpu1, cpu2 = sum(r.process_cpu_s for r in p1), sum(r.process_cpu_s for r in p2)
    cores_1 = here_cpu_1 / s1
    free_1 = here_cpu_1 / max(1.0, cores_1)
    bound = free_1 / max((worker_cpu_2 + client_cpu_2) / 2, max(r.process_cpu_s for r in p2))
    return {"task_cpu_s_1_worker": round(cpu1, 2), "task_cpu_s_2_workers": round(cpu2, 2),
            "cpu_over_in_process_2": round(cpu2 / cpu1, 3), "cpu_s_1_worker": round(here_cpu_1, 2),
            "worker_cpu_s_2_workers": round(worker_cpu_2, 2),
            "client_cpu_s_2_workers": round(client_cpu_2, 2),
            "all_cpu_over_in_process_2": round((worker_cpu_2 + client_cpu_2) / here_cpu_1, 3),
            "cores_1_worker": round(cores_1, 2), "cores_2_workers": round(worker_cpu_2 / s2, 2),
            "serial_fraction_2": round(client_cpu_2 / (client_cpu_2 + worker_cpu_2), 3),
            "task_cpu_s_median": round(statistics.median(r.process_cpu_s for r in p1), 3),
            "speedup_bound_2_free_cores": round(bound, 2)}


def identity(result: Any) -> str:
    """The program's run identity: a hash of its whole content (its files carry it)."""
    return run_identity(result.program)


def autogroup() -> bool | None:
    try:
        with open("/proc/sys/kernel/sched_autogroup_enabled", encoding="ascii") as f:
            return f.read().strip() == "1"
    except OSError:
        return None


def visibility_figures(z_step_mm: float) -> dict[str, Any]:
    cell = example_cell()
    conf = grid(cell, z_step_mm=z_step_mm, theta_step_deg=1.0)
    clear_scene_cache()
    t0 = time.perf_counter()
    serial = compute_visibility(cell, conf)
    serial_s = time.perf_counter() - t0
    with client_for(2) as client:
        client.wait_for_workers(2)
        t0 = time.perf_counter()
        split = compute_visibility_distributed(cell, conf, client)
        split_s = time.perf_counter() - t0
    equal = all(np.array_equal(getattr(serial, k), getattr(split, k))
                for k in ("coverage", "spheres", "feature_status", "sphere_status"))
    equal = equal and np.array_equal(serial.incidence_deg, split.incidence_deg, equal_nan=True)
    return {"configurations": len(conf), "z_step_mm": z_step_mm, "theta_step_deg": 1.0,
            "serial_s": round(serial_s, 2), "serial_configurations_per_s": round(len(conf) / serial_s),
            "cluster_s": round(split_s, 2), "cluster_workers": 2, "cluster_parts": split.stats["parts"],
            "configurations_per_s_per_worker": round(len(conf) / split_s / 2),
            "equal_to_serial": bool(equal)}


def main(argv: list[str] | None = None) -> int:
    # Run as a script, this file's folder comes first on sys.path, and this file's name
    # would hide the dask ``distributed`` package (imported when the first cluster starts).
    here = os.path.dirname(os.path.abspath(__file__))
    sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != here]
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--repeats", type=int, default=1, help="batch runs per worker count (median)")
    ap.add_argument("--quick", action="store_true", help="4 cells, a 10 mm × 1° visibility grid")
    ap.add_argument("--batch-only", action="store_true", help="the batch figures only")
    args = ap.parse_args(argv)
    cells = batch_cells(4 if args.quick else 16)
    one, two, start, default, par1, par2, one3, default3 = [], [], [], [], [], [], [], []
    notes: list[str] = []
    overheads: list[dict[str, float]] = []
    identities: list[set[str]] = [set() for _ in cells]
    for _ in range(max(1, args.repeats)):
        _, s1, p1, here1, _ = batch_seconds(cells, 1)
        c2, s2, p2, client2, workers2 = batch_seconds(cells, 2)
        overheads.append(overhead_figures(s1, p1, here1, s2, p2, client2, workers2))
        for seen, a, b in zip(identities, p1, p2, strict=True):
            seen.update((identity(a), identity(b)))
        sd, notes = default_seconds(cells)
        one.append(s1)
        two.append(s2)
        start.append(c2)
        default.append(sd)
        par1.append(sum(r.cpu_s for r in p1) / s1)
        par2.append(sum(r.cpu_s for r in p2) / s2)
        one3.append(batch_seconds(cells[:3], 1)[1])
        default3.append(default_seconds(cells[:3])[0])
    same = sum(len(seen) == 1 for seen in identities)
    complete = sum(bool(r.program.cycle_time_proven) for r in p1)
    result: dict[str, Any] = {
        "cells": len(cells), "repeats": len(one),
        "seconds_1_worker": round(statistics.median(one), 2),
        "seconds_2_workers": round(statistics.median(two), 2),
        "cluster_start_s": round(statistics.median(start), 2),
        "speedup_2_workers": round(statistics.median(one) / statistics.median(two), 3),
        "speedup_target": 1.6, "identical_programs": same, "cycle_time_proven": complete,
        "seconds_default": round(statistics.median(default), 2), "default_notes": notes,
        "default_over_1_worker": round(statistics.median(default) / statistics.median(one), 3),
        "seconds_1_worker_3": round(statistics.median(one3), 2),
        "seconds_default_3": round(statistics.median(default3), 2),
        "parallelism_1": round(statistics.median(par1), 2),
        "parallelism_2": round(statistics.median(par2), 2),
        **{k: statistics.median(o[k] for o in overheads) for k in overheads[0]},
        "sched_autogroup": autogroup(),
        "visibility": None if args.batch_only else visibility_figures(10.0 if args.quick else 1.0),
        "load_average": [round(x, 2) for x in os.getloadavg()], "cpus": os.cpu_count(),
    }
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key:>24}: {value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
