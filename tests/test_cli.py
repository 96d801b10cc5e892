"""The lrplan command end to end: exit codes, --json, user errors without tracebacks."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from cells import simple_cell
from lrplan.app.cli import DEMO_OUTPUTS, main
from lrplan.model.cell import Feature

COMMANDS = ("demo", "check", "plan", "import-step", "sweep", "bench")


def _frozen() -> float:
    return 0.0


@pytest.fixture(autouse=True)
def _no_clock_decides(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every plan in this process reads a frozen clock: its status follows from the work
    done, never from the machine's speed (a test of a stop passes its own clock or limit 0)."""
    from lrplan.app import pipeline

    monkeypatch.setitem(pipeline.PLAN_DEFAULTS, "clock", _frozen)  # type: ignore[misc]



def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "lrplan.app.cli", *args], capture_output=True, text=True, timeout=600
    )


@pytest.fixture
def cell_yaml(tmp_path: Path) -> Path:
    from lrplan.importers.yaml_cell import write_cell

    folder = tmp_path / "cell dir"  # a space in the path
    folder.mkdir()
    return Path(write_cell(simple_cell(), folder))


@pytest.mark.parametrize("command", COMMANDS)
def test_help_on_every_command(command: str) -> None:
    with pytest.raises(SystemExit) as exc:
        main([command, "--help"])
    assert exc.value.code == 0


def test_missing_file_is_a_user_error() -> None:
    r = run_cli("check", "no/such/cell.yaml")
    assert r.returncode == 1
    assert "lrplan: error:" in r.stderr and "no/such/cell.yaml" in r.stderr
    assert "Traceback" not in r.stderr


def test_unknown_output_extension_is_a_user_error(cell_yaml: Path, tmp_path: Path) -> None:
    r = run_cli("plan", str(cell_yaml), "-o", str(tmp_path / "program.docx"), "-q")
    assert r.returncode == 1 and "Traceback" not in r.stderr and "program.docx" in r.stderr


def test_plan_json_prints_one_object(cell_yaml: Path, tmp_path: Path) -> None:
    out = tmp_path / "my program.lrp.xml"
    r = run_cli("plan", str(cell_yaml), "-o", str(out), "-o", str(tmp_path / "p.json"), "--json")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)  # the whole of stdout is one JSON object
    assert summary["stations"] >= 1 and summary["stations_proven"] is True
    assert summary["gap"] == 0 and summary["bound"] == summary["stations"]
    keys = {"cycle_time_s", "timings", "unreached", "cycle_time_proven", "station_sets_compared"}
    assert keys <= set(summary)
    assert out.exists() and (tmp_path / "p.json").exists()


def _usd_mesh(path: Path) -> Path:
    """A 400 mm cube as a plain USD mesh (mm, Z up): a mesh file a cell may reference."""
    import trimesh
    from pxr import Usd, UsdGeom, Vt

    box = trimesh.creation.box(extents=(400.0, 400.0, 400.0))
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageMetersPerUnit(stage, 0.001)
    UsdGeom.SetStageUpAxis(stage, "Z")
    mesh = UsdGeom.Mesh.Define(stage, "/fixture")
    stage.SetDefaultPrim(mesh.GetPrim())
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(box.vertices, dtype=np.float32)))
    mesh.CreateFaceVertexCountsAttr([3] * len(box.faces))
    mesh.CreateFaceVertexIndicesAttr([int(i) for i in box.faces.ravel()])
    stage.Save()
    return path


def test_refuses_to_overwrite_the_input(cell_yaml: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Every file the cell reads is an input: the cell file, a USD mesh, a QIF features file."""
    from lrplan.exporters.usdcell import write_cell

    folder = cell_yaml.parent
    mesh = _usd_mesh(folder / "fixture.usda")
    qif = folder / "features.qif"
    qif.write_text(QIF_ON_THE_CUBE, encoding="utf-8")
    text = cell_yaml.read_text().replace("file: box.ply", "file: fixture.usda")
    text += "features_file: features.qif\n"
    cell = folder / "with inputs.yaml"
    cell.write_text(text)
    stage = write_cell(simple_cell(), folder / "cell stage.usda")
    before = {p: p.read_bytes() for p in (mesh, qif, cell, stage)}
    for source, target in ((cell, mesh), (cell, qif), (stage, stage)):
        assert main(["plan", str(source), "-o", str(folder / "ok.json"), "-o", str(target), "-q"]) == 1
        err = capsys.readouterr().err
        assert f"{target}: refusing to overwrite an input file" in err, err
    assert {p: p.read_bytes() for p in before} == before
    assert not (folder / "ok.json").exists()  # refused before planning: nothing written


QIF_ON_THE_CUBE = """<?xml version="1.0"?>
<QIFDocument xmlns="http://qifstandards.org/xsd/qif3" versionQIF="3.0.0"><Features><FeatureNominals n="1">
<PointFeatureNominal id="5"><Name>Q1</Name><FeatureDefinitionId>4</FeatureDefinitionId>
<Location>200 50 350</Location><Normal>1 0 0</Normal></PointFeatureNominal>
</FeatureNominals></Features></QIFDocument>
"""


def test_the_api_export_refuses_every_input_of_the_cell(cell_yaml: Path) -> None:
    """``lrplan.export`` (no CLI) knows every file the planned cell read, not only its cell
    file: a features file or mesh named as the output is refused; no output names them."""
    import lrplan
    from lrplan.assembly.program import for_output
    from lrplan.errors import FormatError

    folder = cell_yaml.parent
    mesh = _usd_mesh(folder / "fixture.usda")
    qif = folder / "features.qif"
    qif.write_text(QIF_ON_THE_CUBE, encoding="utf-8")
    cell = folder / "with inputs.yaml"
    cell.write_text(cell_yaml.read_text().replace("file: box.ply", "file: fixture.usda")
                    + "features_file: features.qif\n")
    program = lrplan.plan(lrplan.load(cell))
    assert {str(mesh), str(qif), str(cell)} <= set(program.cell.inputs)
    before = {p: p.read_bytes() for p in (mesh, qif, cell)}
    for target in (qif, mesh):  # (a .yaml is no output format at all)
        with pytest.raises(FormatError, match="refusing to overwrite an input file"):
            lrplan.export(program, target)
    assert {p: p.read_bytes() for p in before} == before
    lrplan.export(program, folder / "out.json")
    text = (folder / "out.json").read_text(encoding="utf-8")
    assert str(folder) not in text and '"inputs"' not in text  # in memory only
    back = lrplan.exporters.read(folder / "out.json")
    assert back.cell == for_output(program).cell and back.cell.inputs == ()  # inputs are not compared


def test_outputs_are_checked_before_planning(cell_yaml: Path, tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    read_only = tmp_path / "read-only"
    read_only.mkdir()
    read_only.chmod(0o555)
    locked = tmp_path / "locked.json"
    locked.write_text("old")
    locked.chmod(0o444)
    (tmp_path / "a folder.json").mkdir()
    cases = {
        str(read_only / "p.json"): "the output folder",
        str(tmp_path / "a folder.json"): "is a folder; give a file name",
        str(locked): "is read-only; lrplan does not replace it",
    }
    try:
        for out, message in cases.items():
            assert main(["plan", str(cell_yaml), "-o", out, "-q"]) == 1
            err = capsys.readouterr().err
            assert f"lrplan: error: {out}: {message}" in err, err
        twice = [str(tmp_path / "p.json"), str(tmp_path / "." / "p.json")]
        assert main(["plan", str(cell_yaml), "-o", twice[0], "-o", twice[1], "-q"]) == 1
        assert "is named twice as an output" in capsys.readouterr().err
    finally:
        read_only.chmod(0o755)
    assert locked.read_text() == "old" and sorted(os.listdir(read_only)) == []
    assert not (tmp_path / "p.json").exists()


def test_several_outputs_are_written_all_or_none(cell_yaml: Path, tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    """A failing writer leaves the previous set whole and no temporary file behind."""
    import dataclasses

    from lrplan import exporters
    from lrplan.errors import FormatError

    out = tmp_path / "out"
    out.mkdir()
    (out / "p.json").write_text("old program")

    def broken_dmis(*_: object, **__: object) -> None:
        raise FormatError("disk full (simulated)", where=str(out / "p.dmi"))

    dmis = dataclasses.replace(exporters.FORMATS["dmis"], write=broken_dmis)
    monkeypatch.setitem(exporters._BY_EXTENSION, ".dmi", dmis)
    args = ["plan", str(cell_yaml), "-q", "-o", str(out / "p.json"), "-o", str(out / "p.lrp.xml"),
            "-o", str(out / "p.dmi")]
    assert main(args) == 1
    assert sorted(os.listdir(out)) == ["p.json"] and (out / "p.json").read_text() == "old program"
    monkeypatch.undo()
    assert main(args) == 0
    assert sorted(os.listdir(out)) == [".lrplan-files.json", "p.dmi", "p.json", "p.lrp.xml"]


def test_a_killed_runs_temporary_files_are_removed(cell_yaml: Path, tmp_path: Path) -> None:
    import socket

    from lrplan.files.io import _host, _temp_path

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True, check=True)
    stale = tmp_path / f".p.json.lrplan-{_host()}-{int(dead.stdout)}-0123abcd.tmp.json"
    stale.write_text("half a program")
    alive = _temp_path(tmp_path / "p.json")  # this process's: a run in progress, kept
    alive.write_text("being written")
    other_host = tmp_path / f".p.json.lrplan-{socket.gethostname()}x-{int(dead.stdout)}-0123abcd.tmp.json"
    other_host.write_text("another machine's")
    assert main(["plan", str(cell_yaml), "-o", str(tmp_path / "p.json"), "-q"]) == 0
    assert not stale.exists() and alive.exists() and other_host.exists()


def test_ctrl_c_during_visibility_writes_nothing_and_says_so(cell_yaml: Path, tmp_path: Path) -> None:
    import signal
    import time

    big = tmp_path / "big.yaml"
    big.write_text(cell_yaml.read_text().replace("z_step_mm: 250.0", "n_z: 1000\n  n_theta: 1000")
                   .replace("file: box.ply", f"file: {cell_yaml.parent / 'box.ply'}"))
    out = tmp_path / "p.json"
    proc = subprocess.Popen([sys.executable, "-m", "lrplan.app.cli", "plan", str(big), "-o", str(out), "-v"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    assert proc.stderr is not None
    for line in proc.stderr:
        if "sampled 1000000 configurations" in line:
            break
    time.sleep(0.3)
    proc.send_signal(signal.SIGINT)
    err = proc.stderr.read()
    assert proc.wait(timeout=120) == 3, err
    assert "interrupted before any program was found; nothing written" in err
    assert "Traceback" not in err and not out.exists() and not list(tmp_path.glob(".p.json*"))


def test_plan_without_outputs_says_nothing_was_written(cell_yaml: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plan", str(cell_yaml)]) == 0
    out = capsys.readouterr().out
    assert "4 stations (proven minimal)" in out and "no output written: add -o FILE" in out


def test_station_counts_read_naturally() -> None:
    import dataclasses

    from factories import sample_program
    from lrplan.app.cli import _stations_line

    one = sample_program(n_stations=1, n_features=2)
    assert _stations_line(one) == "1 station (proven minimal)"
    assert _stations_line(dataclasses.replace(one, stations_proven=False)).startswith("1 station (bound ")
    assert _stations_line(sample_program(empty=True)) == "no station: no feature can be reached (see below)"
    assert _stations_line(sample_program(n_stations=3)).startswith("3 stations (")


def test_import_step_json_and_inputs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sys.path.append(str(Path(__file__).resolve().parents[1] / "benchmarks"))  # appended: test_fuzz_harness
    import fuzz
    from lrplan.importers.yaml_cell import write_cell

    step = tmp_path / "part.stp"
    step.write_text(fuzz.box_step((100.0, 80.0, 60.0)))
    feats = tmp_path / "features.csv"
    feats.write_text("name,x,y,z,nx,ny,nz\nF1,100,40,30,1,0,0\n")
    cell = write_cell(simple_cell(meshes=[]), tmp_path / "cell", name="cell.yaml")
    out = tmp_path / "stage.usda"
    assert main(["import-step", str(step), "--features", str(feats), "--cell", str(cell), "-o", str(out),
                 "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    # the cell file's own 4 features are left out (and said so): only the one of features.csv
    assert summary["output"] == str(out) and summary["features"] == 1 and summary["triangles_rotating"] == 12
    assert "left out the cell file's 4 own feature(s)" in summary["cell_file"][0]
    assert "refusing" not in capsys.readouterr().err
    for bad in (feats, step, cell.parent / "box.ply"):
        assert main(["import-step", str(step), "--features", str(feats), "--cell", str(cell), "-o",
                     str(bad), "-q"]) == 1
    err = capsys.readouterr().err
    assert err.count("refusing to overwrite an input file") == 2 and err.count("must be a USD stage") == 1


def test_bench_quick_passes_quick_only_where_accepted(monkeypatch: pytest.MonkeyPatch,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    """`lrplan bench --quick` must not exit 2 (= infeasible): --quick goes only to the benchmarks
    that take it, and a failing benchmark is exit 1 naming it."""
    import lrplan.app.cli as cli

    root = Path(__file__).resolve().parents[1] / "benchmarks"
    calls: list[list[str]] = []
    monkeypatch.setattr(cli.subprocess, "call", lambda cmd: calls.append(cmd) or 0)
    assert main(["bench", "--quick"]) == 0
    assert len(calls) == len([p for p in root.glob("*.py") if not p.stem.startswith("_")]) >= 5
    for cmd in calls:
        takes_quick = '"--quick"' in Path(cmd[1]).read_text(encoding="utf-8")
        assert ("--quick" in cmd) == takes_quick, cmd
    assert any("--quick" in cmd for cmd in calls) and any("--quick" not in cmd for cmd in calls)
    monkeypatch.setattr(cli.subprocess, "call", lambda cmd: 2 if cmd[1].endswith("sequence.py") else 0)
    assert main(["bench", "sequence", "visibility"]) == 1
    assert "benchmark(s) failed: sequence (exit 2)" in capsys.readouterr().err


def test_a_closed_pipe_is_not_an_error(cell_yaml: Path) -> None:
    proc = subprocess.Popen([sys.executable, "-m", "lrplan.app.cli", "check", str(cell_yaml), "--json",
                             "--no-visibility"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()  # like `lrplan check … --json | head -c 0`
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 0, err
    assert "Traceback" not in err and "error" not in err


def test_infeasible_cell_writes_a_partial_program(tmp_path: Path) -> None:
    from lrplan.importers.yaml_cell import write_cell

    cell = simple_cell()
    # Inside the box: every ray to it is blocked.
    cell.features.append(
        Feature("HIDDEN", "surface_point", np.array([[0.0, 0.0, 300.0]]), np.array([[1.0, 0.0, 0.0]]), 45.0)
    )
    path = write_cell(cell, tmp_path)
    out = tmp_path / "partial.json"
    r = run_cli("plan", str(path), "-o", str(out), "--json")
    assert r.returncode == 2, r.stderr
    summary = json.loads(r.stdout)
    assert summary["partial"] is True
    assert [u["name"] for u in summary["unreached"] if u["what"] == "feature"] == ["HIDDEN"]
    assert (
        "occluded" in summary["unreached"][0]["reason"]
        or "no configuration" in summary["unreached"][0]["reason"]
    )
    assert out.exists()


def test_check_reports_the_cell(cell_yaml: Path) -> None:
    r = run_cli("check", str(cell_yaml), "--json")
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["features"] == 4 and s["spheres"] == 4 and s["unreachable_features"] == {}


def test_demo_writes_every_export(tmp_path: Path) -> None:
    out = tmp_path / "demo out"
    r = run_cli("demo", "-o", str(out), "--json")
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["stations"] >= 2 and s["features"] >= 300
    assert all(Path(p).is_file() for p in s["outputs"])  # machine-readable: plain paths
    every = (*DEMO_OUTPUTS, "cell.usda", "cell_plan.usda", "cell_plan_root.usda")
    assert sorted(Path(p).name for p in s["outputs"]) == sorted(every)  # every file written is listed
    assert Path(s["open"]).name == "cell_plan_root.usda"
    for name in every:
        assert (out / name).stat().st_size > 0, name
    from lrplan import exporters
    from lrplan.assembly.program import check_program, for_output

    program = exporters.read(out / "program.json")
    assert program.n_stations == s["stations"] and not check_program(program)
    assert exporters.read(out / "program.lrp.xml") == program
    # the annotated stage keeps the exact program; the text outputs write it rounded
    assert for_output(exporters.read(out / "cell_plan_root.usda")) == program


def test_sweep_tradeoff(cell_yaml: Path, tmp_path: Path) -> None:
    plot = tmp_path / "trade off.png"
    r = run_cli(
        "sweep", str(cell_yaml), "--delta", "20", "45", "--samples", "6", "12", "-o", str(plot), "--json"
    )
    assert r.returncode == 0, r.stderr
    rows = json.loads(r.stdout)["rows"]
    assert [(row["delta_deg"], row["samples_per_axis"]) for row in rows] == [
        (20, 6),
        (20, 12),
        (45, 6),
        (45, 12),
    ]
    assert [row["configurations"] for row in rows] == [36, 144, 36, 144]
    by = {(row["delta_deg"], row["samples_per_axis"]): row for row in rows}
    for n in (6, 12):  # a wider incidence tolerance never loses a feature
        assert by[(45, n)]["unreached"] <= by[(20, n)]["unreached"]
    assert all(row["proven"] for row in rows)
    # like with like: every row also solves the features all rows reach, and says its coverage
    assert len({row["common_features"] for row in rows}) == 1
    assert all(row["proven_common"] and row["stations_common"] <= row["stations"] for row in rows)
    assert all(0.0 < row["coverage"] <= 1.0 for row in rows)
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bench_names_an_unknown_benchmark(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "no_such_benchmark"]) == 1
    err = capsys.readouterr().err
    assert "no benchmark named 'no_such_benchmark'" in err and "visibility" in err


def test_exit_codes_follow_the_program_status() -> None:
    import dataclasses

    from factories import sample_program
    from lrplan.app.cli import EXIT_LIMIT, EXIT_OK, EXIT_PARTIAL, _exit_code

    p = sample_program()
    assert _exit_code(dataclasses.replace(p, status="optimal")) == EXIT_OK
    assert _exit_code(dataclasses.replace(p, status="time_limit")) == EXIT_LIMIT
    assert _exit_code(dataclasses.replace(p, status="interrupted")) == EXIT_LIMIT
    assert _exit_code(sample_program(partial=True)) in (EXIT_PARTIAL, EXIT_LIMIT)
    assert _exit_code(dataclasses.replace(sample_program(partial=True), status="optimal")) == EXIT_PARTIAL


def test_plan_makes_a_missing_output_folder(cell_yaml: Path, tmp_path: Path) -> None:
    missing = tmp_path / "no such folder" / "deeper" / "p.json"
    assert main(["plan", str(cell_yaml), "-o", str(missing), "-q"]) == 0
    assert missing.is_file()
    assert main(["plan", str(cell_yaml), "-o", str(tmp_path / "new" / "p.docx"), "-q"]) == 1
    assert not (tmp_path / "new").exists()  # an unknown format fails before any folder is made


def test_bad_outputs_fail_before_planning(cell_yaml: Path, tmp_path: Path) -> None:
    assert main(["plan", str(cell_yaml), "-o", str(tmp_path / "p.json"), "-o", str(cell_yaml), "-q"]) == 1
    assert not (tmp_path / "p.json").exists()  # nothing planned, nothing written


def test_ctrl_c_while_solving_writes_the_best_program(tmp_path: Path) -> None:
    """Ctrl-C during the solve: exit 3 and the best program so far, written with its gap."""
    import signal

    from example_cells import generate_cell
    from lrplan.importers.yaml_cell import write_cell

    path = write_cell(generate_cell(0, "industrial"), tmp_path)  # a solve of several seconds
    out = tmp_path / "best.json"
    proc = subprocess.Popen([sys.executable, "-m", "lrplan.app.cli", "plan", str(path), "-o", str(out), "-v"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    assert proc.stderr is not None
    for line in proc.stderr:  # the first program is there: the cycle-time search starts now
        if "looking for the shortest cycle" in line:
            break
    proc.send_signal(signal.SIGINT)
    err = proc.stderr.read()
    assert proc.wait(timeout=120) == 3, err
    assert "Traceback" not in err
    said = [line for line in err.splitlines() if line.startswith("lrplan: ")]  # the one line of exit 3
    assert len(said) == 1 and said[0].startswith("lrplan: interrupted in the "), err
    assert "the best program found so far is written (" in said[0], err
    from lrplan import exporters

    program = exporters.read(out)
    assert program.status == "interrupted" and program.n_stations > 0
    assert program.station_lower_bound <= program.n_stations



def test_a_stopped_solve_without_a_program_is_not_written() -> None:
    """Ctrl-C or the time limit before a first program: 0 stations is not a result to write."""
    import dataclasses

    from factories import sample_program
    from lrplan.app.cli import _nothing_found

    p = sample_program()
    for status in ("interrupted", "time_limit"):
        assert _nothing_found(dataclasses.replace(p, stations=(), status=status, unreached=()))
        assert not _nothing_found(dataclasses.replace(p, status=status))  # the best so far: written
    nothing_reachable = dataclasses.replace(sample_program(empty=True), status="interrupted")
    assert not _nothing_found(nothing_reachable)  # a result: the unreachable features are listed
