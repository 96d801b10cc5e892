"""What operators and scripts rely on: exit codes, one JSON object, file sets that say what
they are (a kill at every rename step is repaired), Ctrl-C at any phase, batch without dask."""

from __future__ import annotations

import json
import os
import signal
import sys
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest
from cells import simple_cell
from lrplan.app.cli import main

COMMANDS = ("demo", "init", "check", "plan", "import-step", "sweep", "batch", "bench")


def _frozen() -> float:
    return 0.0


@pytest.fixture(autouse=True)
def _no_clock_decides(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every plan in this process reads a frozen clock: its status follows from the work
    done, never from the machine's speed (a test of a stop passes its own clock or limit 0)."""
    from lrplan.app import pipeline

    monkeypatch.setitem(pipeline.PLAN_DEFAULTS, "clock", _frozen)  # type: ignore[misc]



@pytest.fixture
def cell_yaml(tmp_path: Path) -> Path:
    from lrplan.importers.yaml_cell import write_cell

    folder = tmp_path / "cell"
    folder.mkdir()
    return Path(write_cell(simple_cell(), folder))


# -- exit codes and --json ---------------------------------------------------------------
def test_the_exit_codes_are_listed_in_help(capsys: pytest.CaptureFixture[str]) -> None:
    from lrplan.app.console import EXIT_CODES

    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "exit codes" in out
    for code, what in EXIT_CODES:
        assert f"{code}  {what.split(':')[0]}" in out


@pytest.mark.parametrize("argv", [["nosuch"], ["plan"], ["check", "--bogus", "x.yaml"], [],
                                  ["plan", "x.yaml", "--time-limit", "soon"]])
def test_a_usage_error_is_a_user_error_with_the_usage_line(argv: list[str],
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 1  # never 2: that is an infeasible cell's
    err = capsys.readouterr().err
    assert err.startswith("usage: lrplan") and "lrplan: error:" in err and "Traceback" not in err
    assert main([*argv, "--json"]) == 1
    captured = capsys.readouterr()
    doc = json.loads(captured.out)  # the whole of stdout: one object
    assert doc["status"] == "error" and doc["exit_code"] == 1 and doc["error"]


def _user_error_argv(command: str, tmp_path: Path) -> list[str]:
    missing = str(tmp_path / "no-such-cell.yaml")
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    return {
        "demo": ["demo", "-o", str(blocker)],
        "init": ["init", str(blocker)],
        "check": ["check", missing],
        "plan": ["plan", missing],
        "import-step": ["import-step", str(tmp_path / "no.step"), "--features", missing, "--cell", missing,
                        "-o", str(tmp_path / "x.usda")],
        "sweep": ["sweep", missing],
        "batch": ["batch", missing, "-o", str(tmp_path / "out")],
        "bench": ["bench", "no_such_benchmark"],
    }[command]


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_s_user_error_is_exit_1_and_one_json_object(command: str, tmp_path: Path,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    argv = _user_error_argv(command, tmp_path)
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert "lrplan: error:" in err and "Traceback" not in err
    assert main([*argv, "--json"]) == 1
    captured = capsys.readouterr()
    doc = json.loads(captured.out)
    assert doc == {"status": "error", "error": doc["error"], "exit_code": 1}
    assert doc["error"] in captured.err


def test_every_success_prints_one_object_with_its_exit_code(cell_yaml: Path, tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    runs = [["check", str(cell_yaml), "--no-visibility"], ["plan", str(cell_yaml)],
            ["sweep", str(cell_yaml), "--samples", "6", "--workers", "1"],
            ["batch", str(cell_yaml), "-o", str(tmp_path / "b"), "--workers", "1"]]
    for argv in runs:
        assert main([*argv, "--json"]) == 0, argv
        doc = json.loads(capsys.readouterr().out)
        assert doc["exit_code"] == 0, argv


def test_quiet_means_quiet(cell_yaml: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for argv in (["check", str(cell_yaml)], ["plan", str(cell_yaml), "-o", str(tmp_path / "p.json")],
                 ["sweep", str(cell_yaml), "--samples", "6", "--workers", "1"],
                 ["batch", str(cell_yaml), "-o", str(tmp_path / "b")]):
        assert main([*argv, "-q"]) == 0, argv
        captured = capsys.readouterr()
        assert captured.out == "" and captured.err == "", argv


# -- outputs -----------------------------------------------------------------------------
def test_every_file_written_is_listed_and_the_root_stage_named(cell_yaml: Path, tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "new folder" / "plan.usda"
    assert main(["plan", str(cell_yaml), "-o", str(out), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    written = {Path(f).name for f in doc["outputs"]}
    assert written == {"plan.usda", "plan_root.usda", "plan_cell.usda"}
    assert Path(doc["open"]).name == "plan_root.usda"
    assert main(["plan", str(cell_yaml), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    for name in written:
        assert f"{name} (" in text  # with its size
    assert f"open {out.parent / 'plan_root.usda'} in a USD viewer" in text


# -- file sets ---------------------------------------------------------------------------
FORMATS = ("p.lrp.xml", "p.json", "p.qif", "p.dmi", "p.usda", "p.png", "p.html")


def _planned(samples: int) -> Any:
    from lrplan.app.pipeline import run

    cell = simple_cell()
    return run(cell, n_z=samples, n_theta=samples, time_limit_s=60.0)


@pytest.fixture(scope="module")
def two_plans() -> tuple[Any, Any]:
    old, new = _planned(6), _planned(9)
    from lrplan.exporters.identity import run_identity

    assert run_identity(old.program) != run_identity(new.program)
    return old, new


def test_every_format_carries_the_run_identity(two_plans: tuple[Any, Any], tmp_path: Path) -> None:
    from lrplan.app.outputs import write_all
    from lrplan.exporters.identity import read_run_identity, run_identity

    _, new = two_plans
    written = write_all(new, [str(tmp_path / f) for f in FORMATS])
    assert len(written) == len(FORMATS) + 2  # the USD plan's root and cell stages
    run = run_identity(new.program)
    assert {Path(f).name: read_run_identity(f) for f in written} == {Path(f).name: run for f in written}
    manifest = json.loads((tmp_path / ".lrplan-files.json").read_text())
    assert {k: v["run"] for k, v in manifest["files"].items()} == {Path(f).name: run for f in written}
    again = tmp_path / "again"
    again.mkdir()
    write_all(new, [str(again / f) for f in FORMATS if not f.endswith((".png", ".html"))])
    for name in ("p.lrp.xml", "p.json", "p.qif", "p.dmi", "p.usda", "p_root.usda"):
        assert (again / name).read_bytes() == (tmp_path / name).read_bytes(), name  # no time in it


SET = ("p.lrp.xml", "p.json", "p.qif", "p.dmi", "p.usda")   # + p_root.usda, p_cell.usda: 7 files


def _kill_during_write(planned: Any, folder: Path, step: int) -> int:
    """Write the set in a child process that SIGKILLs itself just before bookkeeping step
    ``step`` (0: the journal, 1…7: the renames, 8: the manifest, 9: removing the journal);
    the child's exit status."""
    pid = os.fork()
    if pid == 0:  # the child: no cleanup handler runs after SIGKILL, as with a real kill
        try:
            from lrplan.app.outputs import write_all
            from lrplan.files import io

            count = [0]
            rename, unlink = io._rename_onto, Path.unlink

            def counted_rename(tmp: Path, target: Path) -> None:
                if count[0] == step:
                    os.kill(os.getpid(), signal.SIGKILL)
                count[0] += 1
                rename(tmp, target)

            def counted_unlink(self: Path, missing_ok: bool = False) -> None:
                if self.name.startswith(".lrplan-journal-") and count[0] == step:
                    os.kill(os.getpid(), signal.SIGKILL)
                unlink(self, missing_ok=missing_ok)

            io._rename_onto = counted_rename  # type: ignore[assignment]
            Path.unlink = counted_unlink  # type: ignore[method-assign]
            write_all(planned, [str(folder / f) for f in SET])
        finally:
            os._exit(0)
    return os.waitpid(pid, 0)[1]


@pytest.mark.parametrize("step", range(10))
def test_a_kill_at_every_step_leaves_a_set_the_next_run_makes_whole(step: int, two_plans: tuple[Any, Any],
                                                                    tmp_path: Path) -> None:
    from lrplan.app.outputs import prepare_folders, write_all
    from lrplan.exporters.identity import read_run_identity, run_identity
    from lrplan.files.io import check_manifest

    old, new = two_plans
    folder = tmp_path / "out"
    folder.mkdir()
    files = write_all(old, [str(folder / f) for f in SET])
    status = _kill_during_write(new, folder, step)
    assert os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGKILL, status
    notes = prepare_folders([str(folder / "p.json")])  # what the next run in that folder does first
    runs = {Path(f).name: read_run_identity(f) for f in files}
    expected = run_identity(old.program if step == 0 else new.program)
    assert set(runs.values()) == {expected}, (step, runs)  # never a mixed set
    assert sorted(p.name for p in folder.iterdir()) == sorted([".lrplan-files.json", *runs])  # no leftovers
    assert check_manifest(folder) == []
    if step in range(1, 9):
        assert any("interrupted run" in n for n in notes), notes


def test_a_set_mixed_by_hand_is_named(two_plans: tuple[Any, Any], tmp_path: Path) -> None:
    from lrplan.app.outputs import prepare_folders, write_all

    old, new = two_plans
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    write_all(old, [str(a / f) for f in SET])
    write_all(new, [str(b / f) for f in SET])
    (a / "p.qif").write_bytes((b / "p.qif").read_bytes())  # copied over by hand
    notes = prepare_folders([str(a / "p.json")])
    assert len(notes) == 1 and "p.qif is not the file run" in notes[0] and "mixed" in notes[0]


def test_a_killed_batch_says_it_is_unfinished_and_the_next_cleans_up(cell_yaml: Path,
                                                                      tmp_path: Path) -> None:
    from lrplan.app import batch

    cells = tmp_path / "cells"
    cells.mkdir()
    for name in ("a", "b", "c"):
        (cells / f"{name}.yaml").write_text(cell_yaml.read_text().replace(
            "file: box.ply", f"file: {cell_yaml.parent / 'box.ply'}"))
    out = tmp_path / "out"
    out.mkdir()
    jobs = batch.load_jobs(batch.find_cells([str(cells)]))
    pid = os.fork()
    if pid == 0:
        try:
            plan = batch.plan_cell

            def dies_on_b(cell: Any, options: Any, keep: bool) -> Any:
                if cell.source.endswith("b.yaml"):
                    from lrplan.files.io import _temp_path

                    _temp_path(out / "b.json").write_text("half a program")  # this (killed) process's
                    os.kill(os.getpid(), signal.SIGKILL)
                return plan(cell, options, keep)

            batch.plan_cell = dies_on_b  # type: ignore[assignment]
            batch.run_batch(jobs, out, ["json"], {"time_limit_s": 60.0}, workers=1)
        finally:
            os._exit(0)
    os.waitpid(pid, 0)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["finished"] is False
    assert [r["status"] for r in summary["rows"]] == ["optimal", "pending", "pending"]
    assert (out / "a.json").exists() and not (out / "b.json").exists()
    rows, _ = batch.run_batch(jobs, out, ["json"], {"time_limit_s": 60.0}, workers=1)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["finished"] is True and [r["status"] for r in rows] == ["optimal"] * 3
    assert not [p for p in out.iterdir() if ".lrplan-" in p.name and p.name != ".lrplan-files.json"]


# -- Ctrl-C at every phase ---------------------------------------------------------------
def _ctrl_c() -> None:
    signal.raise_signal(signal.SIGINT)  # as the terminal sends it: through lrplan's handler


def _ctrl_c_from_another_thread() -> None:
    """The terminal's SIGINT as another thread of the process (a progress bar's) takes it."""
    import threading

    t = threading.Thread(target=os.kill, args=(os.getpid(), signal.SIGINT))
    t.start()
    t.join()


@pytest.mark.parametrize("phase", ["parse", "load", "plan", "write", "rename", "rename-other-thread"])
def test_ctrl_c_at_every_phase_is_one_line_and_exit_3(phase: str, cell_yaml: Path, tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    from lrplan.app import cli, pipeline
    from lrplan.exporters import json as json_export
    from lrplan.files import io

    outputs = [tmp_path / "p.json", tmp_path / "p.lrp.xml"]
    for o in outputs:
        o.write_text("earlier")
    if phase == "parse":
        parser = cli.build_parser
        monkeypatch.setattr(cli, "build_parser", lambda: (_ctrl_c(), parser())[1])
    elif phase == "load":
        monkeypatch.setattr(pipeline, "load", lambda *a, **k: _ctrl_c())
    elif phase == "plan":
        run = pipeline.run
        monkeypatch.setattr(pipeline, "run", lambda *a, **k: (_ctrl_c(), run(*a, **k))[1])
    elif phase == "write":
        write = json_export.write
        monkeypatch.setattr(json_export, "write", lambda *a, **k: (write(*a, **k), _ctrl_c()))
        from lrplan import exporters

        monkeypatch.setitem(exporters._BY_EXTENSION, ".json", SimpleNamespace(
            name="json", write=json_export.write))
    else:
        rename = io._rename_onto
        hit = _ctrl_c if phase == "rename" else _ctrl_c_from_another_thread
        monkeypatch.setattr(io, "_rename_onto", lambda t, g: (hit(), rename(t, g))[1])
    argv = ["plan", str(cell_yaml), *[a for o in outputs for a in ("-o", str(o))]]
    assert main(argv) == 3
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    lines = [line for line in captured.err.splitlines() if line.startswith("lrplan:")]
    assert len(lines) == 1, captured.err
    if phase.startswith("rename"):  # Ctrl-C waited for the renames: the new set is whole
        assert "all 2 files are the new set" in lines[0]
        assert all(o.read_text() != "earlier" for o in outputs)
    else:
        assert all(o.read_text() == "earlier" for o in outputs)
    if phase == "write":  # the plan was in memory: its table is shown
        assert "none was written or changed" in lines[0] and "stations (proven minimal)" in captured.out
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # main gave it back


# -- batch without dask ------------------------------------------------------------------
def test_batch_runs_in_process_without_dask(cell_yaml: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    for name in [m for m in sys.modules if m == "distributed" or m.startswith("distributed.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed → ImportError
    from lrplan.app.distributed import cluster_available

    assert not cluster_available()
    out = tmp_path / "out"
    assert main(["batch", str(cell_yaml), str(cell_yaml.parent), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "planning in this process (dask is not installed; for worker processes: pip install " in text
    assert "'lrplan[cluster]')" in text
    assert (out / "cell.json").exists()
    assert main(["batch", str(cell_yaml), "-o", str(out), "--workers", "2"]) == 1
    assert "lrplan[cluster]" in capsys.readouterr().err
    assert main(["sweep", str(cell_yaml), "--samples", "5", "6", "-q"]) == 0  # sweep's rows too


# -- 80 columns ----------------------------------------------------------------------------
def test_tables_at_80_columns_keep_what_tells_rows_apart(monkeypatch: pytest.MonkeyPatch,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    from lrplan.app import batch, cli

    monkeypatch.setenv("COLUMNS", "80")
    names = ["ex_small_fixture_variant_alpha", "ex_small_fixture_variant_beta"]
    rows = [{**dict.fromkeys(batch.SUMMARY_COLUMNS), "cell": n, "source": n + ".yaml", "status": "optimal",
             "stations": 4, "bound": 4, "proven": True, "cycle_s": 123.45, "seconds": 1.2, "retried": False}
            for n in names]
    batch._print_summary(rows, False, Path("out"), cli._console())
    text = capsys.readouterr().out
    assert all(n in text for n in names) and "…" not in text
    assert max(len(line) for line in text.splitlines()) <= 80
    sweep = [{"delta_deg": d, "samples_per_axis": 40, "adaptive": False, "configurations": 1600,
              "stations": s, "bound": s, "proven": True, "cycle_s": 301.25, "seconds": 12.5, "unreached": 0,
              "coverage": 1.0, "stations_common": s, "common_features": 12}
             for d, s in ((30.0, 5), (32.5, 4))]
    cli._print_sweep(sweep, None)
    text = capsys.readouterr().out
    assert max(len(line) for line in text.splitlines()) <= 80
    for value in ("30", "32.5", "301.2", "cycle s", "stations"):
        assert value in text, value
    assert "…" not in text


# -- plan() leaves its arguments as they were ----------------------------------------------
def _same(a: Any, b: Any) -> bool:
    import dataclasses

    import numpy as np

    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        return type(a) is type(b) and all(_same(getattr(a, f.name), getattr(b, f.name))
                                          for f in dataclasses.fields(a))
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        x, y = np.asarray(a), np.asarray(b)
        return bool(np.array_equal(x, y) and x.dtype == y.dtype)
    if isinstance(a, list | tuple):
        return type(a) is type(b) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    return bool(a == b)


def test_plan_never_changes_its_arguments() -> None:
    import copy

    import numpy as np
    from lrplan import plan
    from lrplan.exporters.json import programs_equal

    cell = simple_cell()
    cell.track.direction = np.array([0.0, 0.0, 2.0])  # valid, normalised by validation: on a copy
    cell.features[0].normals = cell.features[0].normals * 3.0
    before = copy.deepcopy(cell)
    options = {"max_uncertainty_mm": 0.05, "time_limit_s": 60.0}
    kept = dict(options)
    first = plan(cell)
    assert _same(cell, before)
    budgeted = plan(cell, **options)  # type: ignore[arg-type]
    assert _same(cell, before) and cell.budget.max_uncertainty_mm is None and options == kept
    assert programs_equal(plan(cell), first)  # the same program before and after a budgeted plan
    assert "budget" in dict(budgeted.stats) and "budget" not in dict(first.stats)


# -- units: the documented rule, said -------------------------------------------------------
def test_units_other_than_mm_say_the_mm_keys_take_them(cell_yaml: Path,
                                                       caplog: pytest.LogCaptureFixture) -> None:
    import logging

    from lrplan.importers.yaml_cell import read_cell

    text = cell_yaml.read_text()
    with caplog.at_level(logging.WARNING):
        mm = read_cell(cell_yaml)
    assert not [r for r in caplog.records if "units" in r.getMessage()]
    metres = cell_yaml.with_name("metres.yaml")
    metres.write_text(text.replace("units: mm", "units: cm"))
    with caplog.at_level(logging.WARNING):
        cm = read_cell(metres)
    [line] = [r.getMessage() for r in caplog.records if "units: cm" in r.getMessage()]
    assert "every length is read in cm, the _mm keys too (" in line and "_mm" in line and "× 10 to mm" in line
    assert cm.track.z_max_mm == 10 * mm.track.z_max_mm


# -- the operator's page keeps up with the code ----------------------------------------------
def test_operations_page_lists_the_exit_codes_and_every_format_s_identity() -> None:
    import lrplan.exporters as exporters
    from lrplan.app.console import EXIT_CODES

    root = Path(__file__).resolve().parents[1]
    page = (root / "docs" / "operations.md").read_text(encoding="utf-8")
    assert "(docs/operations.md)" in (root / "README.md").read_text(encoding="utf-8")
    for code, what in EXIT_CODES:
        assert f"| {code} | {what} |" in page, code
    for fmt in exporters.FORMATS.values():
        assert any(f"`{ext}`" in page for ext in fmt.extensions), fmt.name


def test_the_default_place_pays_or_stays_here(monkeypatch: pytest.MonkeyPatch) -> None:
    from lrplan.app import distributed as d

    monkeypatch.setattr(d, "default_workers", lambda: 2)
    monkeypatch.setattr(d.os, "getloadavg", lambda: (1.0, 1.0, 1.0))  # only this process
    assert d._stay_here(100.0, 1, 1.0) == "one core"
    assert "less than a cluster's start-up repays" in (d._stay_here(5.0, 2, 1.0) or "")
    assert d._stay_here(100.0, 2, 1.0) is None  # worth it, cores free: workers
    assert "busy" in (d._stay_here(100.0, 2, 0.4) or "")  # the first task got 40 % of a core
    monkeypatch.setattr(d.os, "getloadavg", lambda: (6.0, 6.0, 6.0))
    assert "load 6.0 on 2 cores" in (d._stay_here(100.0, 2, 1.0) or "")


# -- two runs into one folder ------------------------------------------------------------
#: a real ``lrplan plan`` whose commit stops where a second run would lose its manifest
#: entries (between reading the folder's manifest and writing it back) until the test says go
_SLOW_COMMIT = """
import sys, time
from pathlib import Path
from lrplan.files import io
read = io.read_manifest
def slow_read(folder):
    files = read(folder)
    if list(Path(folder).glob(".lrplan-journal-*")):  # inside the commit: the journal is there
        Path(sys.argv[1]).write_text("committing")
        deadline = time.monotonic() + 120
        while not Path(sys.argv[2]).exists() and time.monotonic() < deadline:
            time.sleep(0.02)
    return files
io.read_manifest = slow_read
from lrplan.app.cli import main
sys.exit(main(sys.argv[3:]))
"""


def test_two_runs_into_one_folder_take_turns_and_keep_the_manifest_whole(cell_yaml: Path,
                                                                         tmp_path: Path) -> None:
    """Two real processes: the second waits for the first's lock, naming it, and the
    folder's manifest keeps both runs' files (unlocked, the second's entry was lost)."""
    import subprocess
    import time

    from lrplan.app.outputs import LOCK_FILE
    from lrplan.files.io import check_manifest, file_digest, read_manifest

    out = tmp_path / "out"
    out.mkdir()
    committing, go = tmp_path / "committing", tmp_path / "go"
    first = subprocess.Popen([sys.executable, "-c", _SLOW_COMMIT, str(committing), str(go), "plan",
                              str(cell_yaml), "-o", str(out / "a.json"), "-o", str(out / "a.lrp.xml"), "-q"],
                             stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 300
    while not committing.exists():  # the first run is in its commit, holding the folder's lock
        assert first.poll() is None and time.monotonic() < deadline, first.stderr and first.stderr.read()
        time.sleep(0.02)
    second = subprocess.Popen([sys.executable, "-m", "lrplan.app.cli", "plan", str(cell_yaml),
                               "-o", str(out / "b.json")], stderr=subprocess.PIPE, text=True)
    assert second.stderr is not None
    said = next((line for line in second.stderr if "waiting for" in line), "")  # …or it ended
    go.write_text("go")
    err = second.stderr.read()
    assert first.wait(timeout=300) == 0 and second.wait(timeout=300) == 0, err
    manifest = read_manifest(out)
    assert sorted(manifest) == ["a.json", "a.lrp.xml", "b.json"]  # no run lost its entries
    assert f"waiting for lrplan plan (pid {first.pid} on" in said, (said, err)
    assert all(manifest[name]["sha256"] == file_digest(out / name) for name in manifest)
    assert check_manifest(out) == [] and not (out / LOCK_FILE).exists()  # no run holds it now
