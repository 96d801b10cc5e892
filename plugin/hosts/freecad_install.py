"""Install the lrplan workbench into FreeCAD in one step (no FreeCAD import needed):

    python -m lrplan.hosts.freecad_install                      # asks freecadcmd where user Mods go
    python -m lrplan.hosts.freecad_install --freecadcmd /usr/bin/freecadcmd
    python -m lrplan.hosts.freecad_install --mod-dir ~/.local/share/FreeCAD/Mod   # only write it

Run it with the Python environment lrplan is installed in. It writes ``Mod/lrplan/InitGui.py``
into FreeCAD's user folder (``FreeCAD.getUserAppDataDir()``; ``FREECAD_USER_HOME`` moves it):
at FreeCAD's start it puts this environment's site-packages *first* on ``sys.path`` (lrplan's
numpy ≥ 2 before Debian's) and adds the workbench **lrplan**, whose toolbar and menu hold
*Plan stations* and *Cancel planning* (:mod:`lrplan.hosts.freecad_command`). FreeCAD must run
the same Python minor version as this environment (Debian's FreeCAD 0.20: 3.11); a
different one is refused with what to do.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from pathlib import Path

from ..files.io import atomic_path
from .blender_install import environment_site_packages, python_problem

MOD_NAME = "lrplan"

_TEMPLATE = '''"""The lrplan workbench, written by python -m lrplan.hosts.freecad_install (do not edit)."""

def _lrplan_environment(site_packages):
    """lrplan's environment first on sys.path (at FreeCAD's start: before a workbench imports
    Debian's numpy). Everything is local: FreeCAD runs this file with separate namespaces."""
    import site
    import sys

    before = list(sys.path)
    for path in site_packages:
        site.addsitedir(path)  # .pth files too (an editable lrplan)
    ours = [p for p in sys.path if p not in before] + [p for p in site_packages if p in before]
    sys.path[:] = ours + [p for p in before if p not in ours]


_lrplan_environment({site_packages!r})


class LrplanWorkbench(Workbench):  # noqa: F821 - FreeCAD's InitGui namespace
    MenuText = "lrplan"
    ToolTip = "Laser-radar inspection planning: plan stations for the active document"

    def Initialize(self):
        from lrplan.hosts import freecad_command

        freecad_command.register()
        commands = [freecad_command.COMMAND, freecad_command.CANCEL]
        self.appendToolbar("lrplan", commands)
        self.appendMenu("lrplan", commands)

    def GetClassName(self):
        return "Gui::PythonWorkbench"


Gui.addWorkbench(LrplanWorkbench())  # noqa: F821
'''


def init_gui_source(site_packages: list[str] | None = None) -> str:
    """The workbench's InitGui.py."""
    return _TEMPLATE.format(site_packages=site_packages or environment_site_packages())


def _ask(freecadcmd: str) -> tuple[Path, tuple[int, int]]:
    """That FreeCAD's user Mod folder and its Python (major, minor)."""
    code = ("import sys, FreeCAD\nprint('LRPLAN_ANSWER=%s|%d.%d' % (FreeCAD.getUserAppDataDir(), "
            "*sys.version_info[:2]))\n")
    try:
        res = subprocess.run([freecadcmd, "-c", code], capture_output=True, text=True, timeout=300,
                             check=False)
    except OSError as exc:
        raise SystemExit(f"cannot run {freecadcmd}: {exc}") from exc
    for line in res.stdout.splitlines():
        if "LRPLAN_ANSWER=" in line:
            folder, version = line.split("LRPLAN_ANSWER=", 1)[1].rsplit("|", 1)
            major, minor = version.split(".")
            return Path(folder) / "Mod", (int(major), int(minor))
    said = (res.stdout + res.stderr).strip()[-500:]
    raise SystemExit(f"{freecadcmd} did not say where its Mods go: {said}")


def install(mod_dir: Path, site_packages: list[str] | None = None) -> Path:
    """Write ``mod_dir``/lrplan/InitGui.py; its path."""
    target = mod_dir / MOD_NAME / "InitGui.py"
    target.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(target, []) as tmp:
        Path(tmp).write_text(init_gui_source(site_packages), encoding="utf-8")
    return target


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--freecadcmd", help="the FreeCAD command line (asked for its user Mod folder)")
    ap.add_argument("--mod-dir", type=Path, help="write the workbench into this Mod folder instead")
    args = ap.parse_args(argv)
    mod_dir = args.mod_dir
    if mod_dir is None:
        cmd = args.freecadcmd or shutil.which("freecadcmd") or shutil.which("FreeCADCmd")
        if cmd is None:
            ap.error("no freecadcmd on PATH: give --freecadcmd or --mod-dir")
        mod_dir, python = _ask(cmd)
        if problem := python_problem(python, host="FreeCAD"):
            raise SystemExit(f"{cmd}: {problem}")
    path = install(mod_dir)
    print(f"wrote {path}")
    print("restart FreeCAD and choose the workbench 'lrplan' (View → Workbench): its toolbar has "
          "Plan stations and Cancel planning")
    return 0


if __name__ == "__main__":
    sys.exit(main())
