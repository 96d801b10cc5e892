"""lrplan batch and the dask layer, on a real LocalCluster of two worker processes.

One cluster for the module (about 1 s to start). The fault test kills a worker process
with SIGKILL while it plans a cell and checks that the batch completes with the cell
planned on another worker and marked as retried.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import distributed
import numpy as np
import pytest
from cells import simple_cell
from lrplan.app.batch import (
    BatchJob,
    exit_code,
    find_cells,
    load_jobs,
    output_names,
    plan_cell,
    run_batch,
)
from lrplan.app.cli import main
from lrplan.app.distributed import compute_visibility_distributed, run_tasks, theta_groups
from lrplan.app.example import example_cell
from lrplan.errors import LrplanError
from lrplan.importers.yaml_cell import write_cell
from lrplan.model.cell import Cell, Feature
from lrplan.model.kinematics import grid
from lrplan.visibility.engine import compute_visibility

# The cycle-time search has a budget of 5 % of the limit: these cells finish it well inside
# 1.5 s (the cycle time proven), so the programs do not depend on the machine's load.
OPTIONS: dict[str, Any] = {"time_limit_s": 30.0}


def _frozen() -> float:
    return 0.0


@pytest.fixture(autouse=True)
def _no_clock_decides(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every plan in this process reads a frozen clock: its status follows from the work
    done, never from the machine's speed (a test of a stop passes its own clock or limit 0)."""
    from lrplan.app import pipeline

    monkeypatch.setitem(pipeline.PLAN_DEFAULTS, "clock", _frozen)  # type: ignore[misc]



@pytest.fixture(scope="module")
def cluster() -> Iterator[Any]:
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as c:
        yield c


@pytest.fixture(scope="module")
def client(cluster: Any) -> Iterator[Any]:
    with distributed.Client(cluster) as c:
        yield c


def variant(k: int) -> Cell:
    """Small cells that differ in sampling and Δ (each plans in well under a second)."""
    cell = simple_cell(name=f"simple{k}")
    steps = ((90.0, 1000.0), (90.0, 500.0), (60.0, 500.0))[k % 3]
    cell.sampling.theta_step_deg, cell.sampling.z_step_mm = steps
    for f in cell.features:
        f.max_incidence_deg = 40.0 + 5 * (k % 2)
    return cell


def infeasible_cell() -> Cell:
    """A feature inside the solid box: no configuration sees it."""
    cell = simple_cell(name="hidden")
    cell.features.append(Feature("INSIDE", "surface_point", np.array([[0.0, 0.0, 300.0]]),
                                 np.array([[1.0, 0.0, 0.0]]), 45.0))
    return cell


@pytest.fixture
def cell_folder(tmp_path: Path) -> Path:
    folder = tmp_path / "cells"
    for k in range(3):
        write_cell(variant(k), folder, name=f"c{k}.yaml")
    write_cell(infeasible_cell(), folder, name="hidden.yaml")
    (folder / "broken.yaml").write_text("name: broken\n")
    return folder


def bare(program: Any) -> Any:
    """A program without its run statistics (they hold timings)."""
    return dataclasses.replace(program, stats=())


def test_cells_from_files_folders_and_globs(tmp_path: Path) -> None:
    for sub in ("a", "b"):
        write_cell(variant(0), tmp_path / sub)
    (tmp_path / "a" / "notes.txt").write_text("not a cell")
    by_folder = find_cells([str(tmp_path / "a"), str(tmp_path / "b")])
    by_glob = find_cells([str(tmp_path / "*" / "cell.yaml")])
    assert [p.resolve() for p in by_folder] == [p.resolve() for p in by_glob]
    assert [p.name for p in by_folder] == ["cell.yaml", "cell.yaml"]
    assert output_names(by_folder) == ["a-cell", "b-cell"]  # distinct outputs for same-named files
    assert find_cells([str(by_folder[0]), str(tmp_path / "a")]) == [by_folder[0]]  # no duplicates
    with pytest.raises(LrplanError, match="no-such"):
        find_cells([str(tmp_path / "no-such.yaml")])


def test_serial_batch_reports_every_cell_and_goes_on_after_failures(cell_folder: Path, tmp_path: Path
                                                                    ) -> None:
    out = tmp_path / "out"
    out.mkdir()
    rows, interrupted = run_batch(load_jobs(find_cells([str(cell_folder)])), out, ["lrp.xml", "json"],
                                  OPTIONS, workers=1)
    by = {r["cell"]: r for r in rows}
    assert not interrupted and set(by) == {"broken", "c0", "c1", "c2", "hidden"}
    assert by["broken"]["status"] == "error" and "broken.yaml" in by["broken"]["error"]
    assert by["hidden"]["status"] == "infeasible" and "1 features cannot be measured" in by["hidden"]["error"]
    for k in range(3):
        r = by[f"c{k}"]
        assert r["status"] == "optimal" and r["proven"] is True and r["stations"] == r["bound"] >= 1
        assert (out / f"c{k}.lrp.xml").is_file() and (out / f"c{k}.json").is_file()
    assert not (out / "broken.json").exists()
    assert exit_code(rows, interrupted) == 1
    doc = json.loads((out / "summary.json").read_text())
    assert doc["failed"] == 1 and doc["rows"] == rows and doc["retried"] == []
    csv_lines = (out / "summary.csv").read_text().splitlines()
    assert csv_lines[0].startswith("cell,source,status,stations,bound,proven,cycle_s,seconds")
    assert len(csv_lines) == 6


def test_cluster_results_equal_serial_and_need_no_files(cluster: Any, tmp_path: Path) -> None:
    folder = tmp_path / "cells"
    for k in range(3):
        write_cell(variant(k), folder, name=f"c{k}.yaml")
    jobs = load_jobs(find_cells([str(folder)]))
    shutil.rmtree(folder)  # the cells travel as data: workers never read the files
    # a budget (5 s) that the cycle-time search finishes inside even on a loaded machine
    exact = {"time_limit_s": 100.0}
    serial = [plan_cell(j.cell, exact, False) for j in jobs if j.cell is not None]
    out = tmp_path / "out"
    out.mkdir()
    rows, _ = run_batch(jobs, out, ["json"], exact, scheduler=cluster.scheduler_address)
    assert [r["status"] for r in rows] == ["optimal"] * 3
    from lrplan.exporters import write
    from lrplan.exporters.json import read

    for job, ref in zip(jobs, serial, strict=True):
        assert json.loads(dict(ref.program.stats)["cycle"])["cycle_time_proven"] is True
        write(ref.program, tmp_path / f"serial-{job.name}.json")  # the same rounding as the batch's file
        got, want = read(out / f"{job.name}.json"), read(tmp_path / f"serial-{job.name}.json")
        assert got.stations == want.stations and got.cycle_s == want.cycle_s
    # and the task itself gives the very same Program on a worker
    with distributed.Client(cluster) as c:
        remote = c.submit(plan_cell, jobs[0].cell, exact, False).result()
    assert repr(bare(remote.program)) == repr(bare(serial[0].program))  # repr: NaN fields compare equal


def _executing(dask_worker: Any) -> int:
    return len(dask_worker.state.executing)


def test_a_worker_killed_mid_task_is_retried_and_the_batch_completes(cluster: Any, client: Any,
                                                                     tmp_path: Path) -> None:
    cell = example_cell()
    cell.sampling.z_step_mm /= 4  # 16 × the configurations: a few seconds of planning, time to
    cell.sampling.theta_step_deg /= 4  # kill the worker during it
    jobs = [BatchJob(f"ex{k}", f"ex{k}.yaml", cell) for k in range(2)]
    result: dict[str, Any] = {}
    runner = threading.Thread(target=lambda: result.update(out=run_batch(
        jobs, tmp_path, ["json"], OPTIONS, scheduler=cluster.scheduler_address)))
    runner.start()
    deadline, victim = time.monotonic() + 60, None
    while victim is None and time.monotonic() < deadline:
        busy = client.run(_executing)
        victim = next((w for w, n in sorted(busy.items()) if n), None)
        time.sleep(0.05)
    assert victim is not None, "no worker started a task"
    os.kill(client.run(os.getpid)[victim], signal.SIGKILL)
    runner.join(240)
    rows, interrupted = result["out"]
    assert not interrupted and [r["status"] for r in rows] == ["optimal", "optimal"], rows
    assert sum(r["retried"] for r in rows) >= 1, rows
    assert json.loads((tmp_path / "summary.json").read_text())["retried"]


def test_ctrl_c_cancels_pending_and_writes_what_finished(cluster: Any, tmp_path: Path) -> None:
    jobs = [BatchJob(f"c{k}", f"c{k}.yaml", variant(k)) for k in range(6)]

    def interrupt(done: int, total: int) -> None:
        if done == 1:
            raise KeyboardInterrupt

    for where in ({"workers": 1}, {"scheduler": cluster.scheduler_address}):
        out = tmp_path / str(len(list(tmp_path.iterdir())))
        out.mkdir()
        rows, interrupted = run_batch(jobs, out, ["json"], OPTIONS, progress=interrupt, **where)
        statuses = [r["status"] for r in rows]
        assert interrupted and statuses.count("optimal") >= 1 and "cancelled" in statuses
        finished = [r["cell"] for r in rows if r["status"] == "optimal"]
        assert sorted(p.stem for p in out.glob("c*.json")) == sorted(finished)
        assert json.loads((out / "summary.json").read_text())["interrupted"] is True
        assert exit_code(rows, interrupted) == 3


def _fails_on_odd(k: int) -> int:
    if k % 2:
        raise LrplanError("odd input", where=f"job{k}")
    return k * k


def test_a_failing_task_is_reported_and_the_others_run(client: Any) -> None:
    jobs = [(f"job{k}", (k,)) for k in range(4)]
    for c in (None, client):
        got = run_tasks(_fails_on_odd, jobs, c)
        assert [o.state for o in got] == ["done", "failed", "done", "failed"]
        assert [o.result for o in got if o.state == "done"] == [0, 4]
        assert got[1].error == "job1: odd input"


def test_distributed_visibility_equals_serial(client: Any) -> None:
    cell = example_cell()
    conf = grid(cell)
    serial = compute_visibility(cell, conf)
    client.wait_for_workers(2, timeout=240)  # a worker killed by an earlier test restarts
    split = compute_visibility_distributed(cell, conf, client, parts_per_worker=3)
    assert split.stats["parts"] == 3 * split.stats["workers"] >= 3
    for name in ("coverage", "spheres", "feature_status", "sphere_status"):
        assert np.array_equal(getattr(split, name), getattr(serial, name)), name
    assert np.array_equal(split.incidence_deg, serial.incidence_deg, equal_nan=True)
    assert split.stats["rays"] == serial.stats["rays"]


def test_theta_groups_partition_whole_theta_values() -> None:
    theta = np.repeat([30.0, -10.0, 0.0, 90.0, 45.0], 3)[np.random.default_rng(1).permutation(15)]
    groups = theta_groups(theta, 3)
    assert sorted(np.concatenate(groups).tolist()) == list(range(15))
    assert len({float(t) for g in groups for t in theta[g]}) == 5
    seen = [set(theta[g].tolist()) for g in groups]
    assert all(a.isdisjoint(b) for i, a in enumerate(seen) for b in seen[i + 1:])


def test_cli_batch_json_and_exit_code(cell_folder: Path, tmp_path: Path, capsys: Any) -> None:
    code = main(["batch", str(cell_folder / "c0.yaml"), str(cell_folder / "c1.yaml"), "-o",
                 str(tmp_path / "o"), "--workers", "1", "--json", "--format", "json", "dmi",
                 "--time-limit", "30"])
    doc = json.loads(capsys.readouterr().out)
    assert code == 0 and [r["status"] for r in doc["rows"]] == ["optimal", "optimal"]
    assert (tmp_path / "o" / "c1.dmi").is_file()
    code = main(["batch", str(cell_folder), "-o", str(tmp_path / "o2"), "--workers", "1", "-q",
                 "--time-limit", "30"])
    assert code == 1  # broken.yaml failed; the others were planned
    assert (tmp_path / "o2" / "c2.lrp.xml").is_file()


def test_cli_batch_on_a_scheduler_from_the_environment(cluster: Any, cell_folder: Path, tmp_path: Path
                                                       ) -> None:
    env = {**os.environ, "DASK_SCHEDULER_ADDRESS": cluster.scheduler_address}
    r = subprocess.run([sys.executable, "-m", "lrplan.app.cli", "batch", str(cell_folder / "c2.yaml"),
                        str(cell_folder / "hidden.yaml"), "-o", str(tmp_path / "o"), "--json",
                        "--time-limit", "30"],
                       capture_output=True, text=True, timeout=300, env=env)
    doc = json.loads(r.stdout)
    assert r.returncode == 2, r.stderr  # hidden.yaml is infeasible
    assert [row["status"] for row in doc["rows"]] == ["optimal", "infeasible"]
    assert "Traceback" not in r.stderr


def test_a_real_ctrl_c_stops_the_batch_and_writes_the_summary(tmp_path: Path) -> None:
    """SIGINT to `lrplan batch --workers 1` once the first program is written."""
    folder = tmp_path / "cells"
    for k in range(8):
        cell = variant(k)
        if k:  # the later cells plan for a while, so the signal surely lands mid-batch (even under load)
            cell.sampling.theta_step_deg, cell.sampling.z_step_mm = 1.0, 10.0
        write_cell(cell, folder, name=f"c{k}.yaml")
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "lrplan.app.cli", "batch", str(folder), "-o", str(out),
                             "--workers", "1", "--json", "--time-limit", "30"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 120
    while not list(out.glob("c*.json")) and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    doc = json.loads(stdout)
    statuses = [r["status"] for r in doc["rows"]]
    assert proc.returncode == 3 and doc["interrupted"] is True, stderr
    assert "cancelled" in statuses and statuses[0] == "optimal"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True and summary["rows"] == doc["rows"]
    written = {p.name.split(".")[0] for p in out.glob("c*.json")}
    assert written == {r["cell"] for r in doc["rows"] if r["status"] not in ("cancelled",)}



def _row(table: np.ndarray, k: int) -> dict[str, Any]:
    if k < 0:
        raise LrplanError("negative", where=f"row {k}")
    return {"k": k, "value": float(table[k])}


def test_shared_task_data_reaches_every_task(client: Any) -> None:
    table = np.arange(10.0) ** 2
    jobs = [(f"r{k}", (k,)) for k in (3, -1, 7)]
    here = run_tasks(_row, jobs, None, shared=(table,))
    there = run_tasks(_row, jobs, client, shared=(table,))
    assert [o.result for o in here] == [o.result for o in there] == [{"k": 3, "value": 9.0}, None,
                                                                     {"k": 7, "value": 49.0}]
    assert here[1].error == there[1].error == "row -1: negative"


def _warns(k: int) -> int:
    logging.getLogger("lrplan.visibility.onpart").warning("cell %d: a feature point off the part", k)
    return k


def test_a_tasks_warnings_reach_the_user_from_a_worker(client: Any, caplog: pytest.LogCaptureFixture) -> None:
    """A cell's warnings, logged while a worker plans it, are said again in this process under
    their own logger: the same records as planning it here gives (a worker's log is not the
    user's terminal)."""
    jobs = [(f"w{k}", (k,)) for k in (1, 2)]
    said = {}
    for where in (None, client):
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="lrplan"):
            got = run_tasks(_warns, jobs, where)
        assert [o.result for o in got] == [1, 2]
        said[where is None] = sorted((r.name, r.levelno, r.getMessage()) for r in caplog.records
                                     if r.name == "lrplan.visibility.onpart")
    want = [("lrplan.visibility.onpart", logging.WARNING, f"cell {k}: a feature point off the part")
            for k in (1, 2)]
    assert said[True] == said[False] == want


def test_sweep_rows_on_the_cluster_equal_serial(cluster: Any, cell_folder: Path, capsys: Any) -> None:
    from lrplan.app.batch import sweep_rows

    cell = variant(0)
    options: dict[str, Any] = {"time_limit_s": 100.0, "method": None, "engine": "auto"}
    here, _ = sweep_rows(cell, [40.0, 45.0], [None, 3], workers=1, **options)
    there, interrupted = sweep_rows(cell, [40.0, 45.0], [None, 3], scheduler=cluster.scheduler_address,
                                    **options)
    keys = ("delta_deg", "samples_per_axis", "configurations", "stations", "bound", "proven", "cycle_s",
            "common_features", "stations_common")
    assert not interrupted and len(here) == 4
    assert [[r[k] for k in keys] for r in here] == [[r[k] for k in keys] for r in there]
    code = main(["sweep", str(cell_folder / "c0.yaml"), "--delta", "40", "45", "--workers", "1", "--json",
                 "--time-limit", "100"])
    rows = json.loads(capsys.readouterr().out)["rows"]
    own_sampling = [r["stations"] for r in here if r["samples_per_axis"] is None]
    assert code == 0 and [r["stations"] for r in rows] == own_sampling


def test_a_cell_whose_outputs_cannot_be_written_is_that_cell_s_error(tmp_path: Path) -> None:
    out = tmp_path / "out"
    (out / "c0.json").mkdir(parents=True)  # a folder where c0's program should go
    jobs = [BatchJob(f"c{k}", f"c{k}.yaml", variant(k)) for k in range(2)]
    rows, _ = run_batch(jobs, out, ["json"], OPTIONS, workers=1)
    assert [r["status"] for r in rows] == ["error", "optimal"]
    assert rows[0]["error"].startswith("writing its program") and (out / "c1.json").is_file()
    assert exit_code(rows, False) == 1


def test_each_mesh_goes_to_every_worker_once_and_the_cells_arrive_whole(client: Any) -> None:
    """Three cells with the same box (equal content, separate arrays): the box is sent once,
    to every worker before any task (no task waits for a fetch from another worker), each
    task carries its cell without meshes, and every worker plans the whole cell (the
    programs equal the in-process ones)."""
    from lrplan.app.distributed import _MeshPost

    client.wait_for_workers(2, timeout=240)  # a worker killed by an earlier test restarts
    cells = [variant(k) for k in range(3)]
    options = {"time_limit_s": 60.0}
    post = _MeshPost(client)
    packed = post.pack_all([(c, options, False) for c in cells])
    assert len(post.sent) == 1
    assert all(where == (0,) and len(futures) == 1 and light.meshes == []
               for where, futures, light, *_ in packed)
    holders = client.who_has(list(post.sent.values()))
    assert [len(h) for h in holders.values()] == [len(client.scheduler_info()["workers"])]
    assert post.pack((cells[0], options, False))[1] == packed[0][1]  # sent already: not again
    assert all(c.meshes for c in cells)  # the client's own cells keep their meshes
    out = run_tasks(plan_cell, [(c.name, (c, options, False)) for c in cells], client)
    here = [plan_cell(c, options, False) for c in cells]
    assert [o.state for o in out] == ["done"] * 3
    # repr: NaN fields compare equal
    assert [repr(bare(o.result.program)) for o in out] == [repr(bare(h.program)) for h in here]


STARTED: list[int] = []


def _record(k: int) -> int:
    STARTED.append(k)
    return k


def test_the_largest_jobs_start_first_and_the_outcomes_keep_the_jobs_order() -> None:
    """On a worker of one thread (in this process: it records the order it ran them), the
    jobs run by cost, largest first (ties in the given order); the outcomes come back in
    the jobs' order, and without costs the jobs run as given."""
    jobs = [(f"j{k}", (k,)) for k in range(5)]
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=":0") as c, distributed.Client(c) as client:
        STARTED.clear()
        got = run_tasks(_record, jobs, client, cost=[1.0, 5.0, 3.0, 5.0, 2.0])
        assert STARTED == [1, 3, 2, 4, 0]
        assert [o.key for o in got] == [k for k, _ in jobs] and [o.result for o in got] == list(range(5))
        STARTED.clear()
        run_tasks(_record, jobs, client)
        assert STARTED == list(range(5))
        for where in (client, None):
            with pytest.raises(ValueError, match="2 costs for 5 jobs"):
                run_tasks(_record, jobs, where, cost=[1.0, 2.0])


def _a_function_of(k: int) -> Any:
    return lambda: k * 10


def test_a_result_plain_pickle_cannot_carry_comes_back_by_value(client: Any) -> None:
    """Results travel pickled in one piece; one that pickle refuses (a lambda) goes by value."""
    got = run_tasks(_a_function_of, [("f", (4,))], client)
    assert got[0].state == "done" and got[0].result() == 40


def test_planning_work_counts_the_grid_the_plan_samples() -> None:
    """The cost a batch orders its cells by: the rays of the very grid ``grid`` samples
    (cross-checked on the cell's own sampling, on samples per axis and on steps); a finer
    grid is more work; a refused sampling is 0 (the task fails at once)."""
    from lrplan.app.batch import planning_work
    from lrplan.model.kinematics import estimate_grid

    cell = example_cell()
    for options in ({}, {"n_z": 7, "n_theta": 9}, {"z_step_mm": 125.0, "theta_step_deg": 7.5},
                    {"n_z": 5, "theta_step_deg": 20.0}, {"z_step_mm": 0.0}):  # 0: the cell's own step
        conf = grid(cell, **options)
        assert planning_work(cell, options) == estimate_grid(cell, conf.n_z, conf.n_theta).rays > 0
    assert planning_work(cell, {"n_z": 70, "n_theta": 70}) > planning_work(cell, {"n_z": 40, "n_theta": 40})
    assert planning_work(cell, {"z_step_mm": 1e-9}) == 0.0


def test_the_local_cluster_s_workers_use_one_thread_each_and_keep_dask_quiet(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """lrplan's own cluster: two workers on the machine's cores get one ray-cast (and BLAS)
    thread each, glibc's malloc tuning, and dask's housekeeping at the measured intervals."""
    from lrplan.app.distributed import WORKER_CONFIG, client_for

    def settings() -> dict[str, Any]:
        import dask
        from lrplan.visibility.raycast import worker_threads

        return {"threads": worker_threads(), "blas": os.environ.get("OPENBLAS_NUM_THREADS"),
                "malloc": os.environ.get("MALLOC_TRIM_THRESHOLD_"),
                **{k: dask.config.get(k) for k in WORKER_CONFIG if "environ" not in k}}

    cores = len(os.sched_getaffinity(0))
    monkeypatch.delenv("MALLOC_TRIM_THRESHOLD_", raising=False)  # put here by the module's plain cluster
    before = dict(os.environ)
    with client_for(2) as client:
        got = list(client.run(settings).values())
        assert dict(os.environ) == before  # this process is no worker: its threads stay its own
    assert dict(os.environ) == before and len(got) == 2
    want = {k: v for k, v in WORKER_CONFIG.items() if "environ" not in k}
    for g in got:
        assert g == {"threads": max(1, cores // 2), "blas": "1", "malloc": None, **want}


def test_lrplan_threads_caps_the_ray_cast_threads(monkeypatch: pytest.MonkeyPatch) -> None:
    from lrplan.visibility.raycast import worker_threads

    cores = len(os.sched_getaffinity(0))
    monkeypatch.setenv("LRPLAN_THREADS", "1")
    assert worker_threads() == 1
    monkeypatch.setenv("LRPLAN_THREADS", "64")
    assert worker_threads() == cores
    monkeypatch.setenv("LRPLAN_THREADS", "many")
    assert worker_threads() == cores


def test_the_warm_up_plans_a_valid_tiny_cell_on_every_worker(client: Any) -> None:
    """What a local cluster's workers plan once when it starts: a real cell, planned to a
    valid proven program, whose box shares nothing with the cells of a batch."""
    from lrplan.app.distributed import _warm_up_cell, warm_up
    from lrplan.app.pipeline import run
    from lrplan.assembly.program import check_program

    program = run(_warm_up_cell(), time_limit_s=60.0, clock=_frozen).program
    assert program.stations_proven and program.n_stations == 4 and not check_program(program)
    seconds = client.run(warm_up)  # every worker, at once
    assert len(seconds) == 2 and all(s > 0 for s in seconds.values())
