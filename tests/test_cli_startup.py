"""The command's start: what it imports, and a real Ctrl-C at any instant of it.

Each test runs a fresh Python (``import lrplan``, ``lrplan --help``, ``lrplan check``,
``lrplan plan``) and reads the modules it imported from ``python -X importtime``: heavy
modules load where they are used, never before, and the format registries load the
formats a command reads and writes only. The Ctrl-C test sends a real SIGINT to a real
``lrplan plan`` at stepped delays (docs/operations.md, "Interrupts").
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from cells import simple_cell

#: modules that cost tenths of a second to import, each needed by some commands only
HEAVY = ("numpy", "scipy", "trimesh", "pxr", "highspy", "matplotlib", "dask", "distributed", "plotly",
         "embreex", "cascadio", "lxml", "PIL")
#: what neither checking a YAML cell nor planning it to JSON uses: the solver, USD, the figures, dask,
#: trimesh (the cell's PLY meshes are read and probed with numpy and embreex)
#: and scipy (erf is lrplan's own, the registration's worst point needs no convex hull)
NOT_FOR_CHECK = ("highspy", "pxr", "matplotlib", "dask", "distributed", "plotly", "trimesh", "PIL", "scipy")
NOT_FOR_A_JSON_PLAN = ("pxr", "matplotlib", "dask", "distributed", "plotly", "trimesh", "PIL", "scipy")
#: the format modules neither reading a YAML cell (PLY meshes, CSV features) nor writing JSON uses
OTHER_FORMATS = ("lrplan.importers.usd", "lrplan.importers.qif", "lrplan.importers.step",
                 "lrplan.exporters.dmis", "lrplan.exporters.qif", "lrplan.exporters.usd",
                 "lrplan.exporters.html", "lrplan.exporters.figures", "lrplan.exporters.xml")


@pytest.fixture
def cell_yaml(tmp_path: Path) -> Path:
    from lrplan.importers.yaml_cell import write_cell

    folder = tmp_path / "cell"
    folder.mkdir()
    return Path(write_cell(simple_cell(), folder))


def _command() -> list[str]:
    """The installed console script (its first module is ``lrplan_command``), else the same
    module through this Python."""
    script = Path(sys.executable).parent / "lrplan"
    if script.is_file() and "lrplan_command" in script.read_text(errors="replace"):
        return [str(script)]
    return [sys.executable, "-c", "import sys, lrplan_command; sys.exit(lrplan_command.main())"]


def _modules(code: str, *argv: str) -> set[str]:
    """The modules a fresh ``python -X importtime -c CODE ARGV…`` imported."""
    done = subprocess.run([sys.executable, "-X", "importtime", "-c", code, *argv],
                          capture_output=True, text=True, timeout=600)
    names = {line.split("|")[-1].strip() for line in done.stderr.splitlines()
             if line.startswith("import time:") and "self [us]" not in line}
    assert names, done.stderr[-2000:]
    return names


def _imported(code: str, *argv: str) -> set[str]:
    """The top-level packages a fresh ``python -X importtime -c CODE ARGV…`` imported."""
    return {n.split(".")[0] for n in _modules(code, *argv)}


COMMAND = "import sys, lrplan_command; sys.argv[0] = 'lrplan'; sys.exit(lrplan_command.main())"


def test_import_lrplan_loads_no_heavy_module() -> None:
    mods = _imported("import lrplan")
    assert "lrplan" in mods
    assert not mods & set(HEAVY), sorted(mods & set(HEAVY))


def test_lrplan_help_loads_no_heavy_module() -> None:
    mods = _imported(COMMAND, "--help")
    assert "argparse" in mods and "lrplan" in mods
    assert not mods & set(HEAVY), sorted(mods & set(HEAVY))


def test_lrplan_check_and_plan_load_only_what_they_use(cell_yaml: Path, tmp_path: Path) -> None:
    check = _modules(COMMAND, "check", str(cell_yaml), "--json")
    top = {n.split(".")[0] for n in check}
    assert {"numpy", "embreex"} <= top                       # the meshes and the visibility pass
    assert not top & set(NOT_FOR_CHECK), sorted(top & set(NOT_FOR_CHECK))
    assert {"lrplan.importers.yaml_cell.loading", "lrplan.importers.ply"} <= check
    unused = {*OTHER_FORMATS, "lrplan.exporters"}                 # checking writes nothing
    assert not check & unused, sorted(check & unused)
    plan = _modules(COMMAND, "plan", str(cell_yaml), "-o", str(tmp_path / "p.json"), "--json")
    top = {n.split(".")[0] for n in plan}
    assert "highspy" in top and (tmp_path / "p.json").is_file()
    assert not top & set(NOT_FOR_A_JSON_PLAN), sorted(top & set(NOT_FOR_A_JSON_PLAN))
    assert "lrplan.exporters.json" in plan
    assert not plan & set(OTHER_FORMATS), sorted(plan & set(OTHER_FORMATS))


def test_the_registries_declare_what_their_modules_register() -> None:
    """Each declared format's module registers that very format, with those extensions
    (a format looked up by its extension is the one its module registers); listing the
    formats loads every declared one; an unknown format is still a clear error."""
    from lrplan import exporters, importers
    from lrplan.errors import FormatError

    for registry in (importers, exporters):
        assert sorted(registry.FORMATS) == sorted(registry.DECLARED)       # listing loads them all
        for name, fmt in registry.FORMATS.items():
            assert fmt.name == name and set(fmt.extensions) == set(registry.DECLARED[name][1]), name
    for name, (_, extensions) in exporters.DECLARED.items():
        for ext in extensions:
            assert exporters.format_for(f"p{ext.upper()}") is exporters.FORMATS[name]
    with pytest.raises(FormatError, match="no exporter"):
        exporters.format_for("p.txt")
    with pytest.raises(FormatError, match="unknown output format"):
        exporters.format_for("p.json", "yaml")
    with pytest.raises(FormatError, match="unknown input format"):
        importers.read_cell(__file__, "step-cell")


def test_a_format_lookup_loads_that_format_only() -> None:
    code = ("import sys; from lrplan import exporters, importers; "
            "assert exporters.format_for('p.lrp.xml').name == 'xml'; "
            "assert importers._candidates('.csv')[0].name == 'csv'; "
            "print(sorted(m for m in sys.modules if m.startswith(('lrplan.exporters.', "
            "'lrplan.importers.'))))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    loaded = set(json.loads(done.stdout.replace("'", '"')))
    assert {"lrplan.exporters.xml", "lrplan.importers.csv_features"} <= loaded
    assert not loaded & set(OTHER_FORMATS) - {"lrplan.exporters.xml"}, sorted(loaded)


def _before_the_first_line(stderr: str) -> bool:
    """Python's traceback of a KeyboardInterrupt in the console script's import of
    lrplan_command, before that module's first line ran (no frame of it, nor of lrplan)."""
    return ("from lrplan_command import main" in stderr and "lrplan_command.py" not in stderr
            and "plugin" not in stderr and "/lrplan/" not in stderr
            and stderr.rstrip().endswith("KeyboardInterrupt"))


#: the end of a report Python's start-up prints when an interrupt lands in it and goes on:
#: "Exception ignored in: <function _get_module_lock.<locals>.cb …>" (importlib's module
#: lock, seen at 0.015 s), "Error processing line 1 of …pth: … Remainder of file ignored"
#: (site, an editable install's finder, 0.074 s), "Failed checking if argv[0] is an import
#: path entry" (zipimport, 0.078 s); the command then runs
STARTUP_REPORT_END = re.compile(r"^(KeyboardInterrupt(: ?)?|Remainder of file ignored)\n", re.M)
#: where lrplan's own code lives: a frame there is lrplan's, never Python's start-up
OWN_CODE = tuple(str(Path(__file__).resolve().parents[1] / d) for d in ("plugin", "importers", "exporters"))


def _shows_lrplan(text: str) -> bool:
    """Whether ``text`` (stderr) shows lrplan at work: a line of its own, or a frame of its code."""
    frames = re.findall(r'File "([^"]+)"', text)
    return "lrplan:" in text or any(f.startswith(OWN_CODE) or f.endswith("lrplan_command.py")
                                    or "/site-packages/lrplan/" in f for f in frames)


def _startup_report(stderr: str) -> int:
    """The length of a leading report of Python's own start-up (``STARTUP_REPORT_END``)
    that shows no frame of lrplan's code (0 when there is none)."""
    ends = [m.end() for m in STARTUP_REPORT_END.finditer(stderr)]
    if not ends or _shows_lrplan(stderr[:ends[-1]]):
        return 0
    return ends[-1]


def outcome(code: int, stdout: str, stderr: str) -> str:
    """What a real Ctrl-C did to ``lrplan plan --json`` (exit ``code``, its output): one of the
    start-up windows no Python code covers, or ``exit 0`` / ``exit 3`` with the one line
    (assertion errors otherwise)."""
    if code == -signal.SIGINT and not stderr:
        return "before Python's handler"
    if code == 1 and "Fatal Python error: init_" in stderr:  # init_sys_streams, init_import_site
        return "Python's initialisation (its streams, its site import)"
    if _before_the_first_line(stderr):
        return "the console script's import line"
    if code == 1 and stderr.strip() == "KeyboardInterrupt":
        # Python's own report of an interrupt with no frame to show: raised before the
        # console script's first line ran (nothing of lrplan, nor of the script, had run)
        return "before the console script's first frame"
    if code == 1 and "KeyboardInterrupt" in stderr and not _shows_lrplan(stderr):
        # any other report of Python's start-up that ended it: no frame of lrplan's code, no
        # line of lrplan's (the console script's import through the editable install's
        # finder, seen at 0.075 s at load 8)
        return "Python's start-up, before lrplan's first line"
    ignored = _startup_report(stderr)
    if ignored:  # the interrupt went into Python's start-up and was reported there: the command ran on
        stderr = stderr[ignored:]
    assert "Traceback" not in stderr, stderr
    assert code in (0, 3), (code, stderr)
    assert len(stdout.splitlines()) == 1 and json.loads(stdout)["exit_code"] == code, stdout
    lines = [line for line in stderr.splitlines() if line.startswith("lrplan:")]
    assert (len(lines) == 1 and "interrupted" in lines[0]) if code == 3 else not lines, stderr
    return f"exit {code}" + (" (the interrupt reported and dropped by Python's start-up)" if ignored else "")


#: SIGINT this long after the command started (s): Python's start-up, the imports, the
#: load, the visibility pass, the solve (a fixed list, not random times)
DELAYS = (0.0, 0.005, 0.01, 0.02, 0.03, 0.05, 0.075, 0.1, 0.15, 0.2, 0.3, 0.45, 0.6, 0.8, 1.0, 2.0)


@pytest.mark.slow
def test_a_real_ctrl_c_at_any_instant_is_one_line_and_exit_3(cell_yaml: Path, tmp_path: Path) -> None:
    """Never a traceback from lrplan. The one window no Python code can cover is the
    interpreter's own start-up, before the first line of lrplan's first module runs:
    SIGINT's default action (killed by the signal, nothing printed), Python's
    ``init_import_site`` failure, or the console script's ``from lrplan_command import
    main`` while Python finds that module (docs/operations.md)."""
    out = tmp_path / "p.json"
    seen = []
    for delay in DELAYS:
        proc = subprocess.Popen([*_command(), "plan", str(cell_yaml), "-o", str(out), "--json"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        time.sleep(delay)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=300)
        try:
            seen.append((delay, outcome(proc.returncode, stdout, stderr)))
        except AssertionError as exc:
            raise AssertionError(f"SIGINT {delay} s into the command: {exc}") from None
    # Python's start-up takes well under a second even on a loaded machine: lrplan had it then
    assert all(what.startswith("exit") for delay, what in seen if delay >= 1.0), seen
    if out.exists():  # a run that got to write: the whole program
        from lrplan import exporters

        assert exporters.read(out).n_stations == 4, seen


#: what C code has turned a KeyboardInterrupt into: numpy's C-extension import (seen at 0.092 s
#: into a plan) and numpy.fromfile inside numpy.load (seen at 0.423 s, the visibility cache)
SWALLOWED = (ImportError('PyCapsule_Import could not import module "datetime"'),
             TypeError("expected str, bytes or os.PathLike object, not BufferedReader"))


def _swallowing_the_interrupt(error: Exception) -> Callable[[object], int]:
    """A command whose C code takes the Ctrl-C: the KeyboardInterrupt the handler raises comes
    out as that code's own ``error``."""
    def command(args: object) -> int:
        from lrplan.app import cli

        try:
            cli._interrupt(signal.SIGINT, None)
        except KeyboardInterrupt:
            raise error from None
        return 0
    return command


def _import_failing(args: object) -> int:
    raise ImportError("a module that is really missing")


def _type_error(args: object) -> int:
    raise TypeError("a real bug")


@pytest.mark.parametrize("error", SWALLOWED, ids=["import", "fromfile"])
@pytest.mark.parametrize("json_flag", [False, True])
def test_a_ctrl_c_turned_into_another_error_is_the_interrupt(
        json_flag: bool, error: Exception, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    from lrplan.app import cli

    monkeypatch.setattr(cli, "cmd_check", _swallowing_the_interrupt(error))
    argv = ["check", "cell.yaml"] + (["--json"] if json_flag else [])
    before = signal.getsignal(signal.SIGINT)
    assert cli.main(argv) == 3
    captured = capsys.readouterr()
    assert captured.err.strip() == "lrplan: interrupted; nothing written"
    if json_flag:
        assert json.loads(captured.out) == {"status": "interrupted", "error": "interrupted; nothing written",
                                            "exit_code": 3}
    assert signal.getsignal(signal.SIGINT) is before              # the caller's handler is back


@pytest.mark.parametrize("command, error", [(_import_failing, ImportError), (_type_error, TypeError)])
def test_an_error_without_a_ctrl_c_is_not_an_interrupt(command: Callable[[object], int], error: type,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    from lrplan.app import cli

    monkeypatch.setattr(cli, "cmd_check", command)
    with pytest.raises(error):
        cli.main(["check", "cell.yaml"])


class _DroppingTheInterrupt:
    """Deleted, it takes the Ctrl-C where Python cannot raise it (as importlib's module lock
    callback does): the handler's KeyboardInterrupt is reported "ignored" and dropped."""

    def __del__(self) -> None:
        from lrplan.app import cli

        cli._interrupt(signal.SIGINT, None)


def _command_whose_interrupt_is_dropped(args: object) -> int:
    _DroppingTheInterrupt()  # deleted at once
    for _ in range(1000):  # the rest of a command: many instructions where Python can raise
        time.sleep(0.001)
    return 0


@pytest.mark.parametrize("json_flag", [False, True])
def test_an_interrupt_python_drops_is_raised_again(json_flag: bool, monkeypatch: pytest.MonkeyPatch,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    """Without the command's unraisable hook the Ctrl-C is lost: "Exception ignored" on
    stderr and the command runs on to exit 0."""
    from lrplan.app import cli

    monkeypatch.setattr(cli, "cmd_check", _command_whose_interrupt_is_dropped)
    hook = sys.unraisablehook
    assert cli.main(["check", "cell.yaml"] + (["--json"] if json_flag else [])) == 3
    captured = capsys.readouterr()
    assert captured.err.strip() == "lrplan: interrupted; nothing written", captured.err
    assert sys.unraisablehook is hook                              # the caller's hook is back
