"""Install the lrplan Blender add-on in one step (no ``bpy`` needed):

    python -m lrplan.hosts.blender_install --blender /usr/bin/blender     # finds, installs, enables
    python -m lrplan.hosts.blender_install --bpy-python /path/to/venv/bin/python   # bpy as a module
    python -m lrplan.hosts.blender_install --addons-dir ~/.config/blender/4.2/scripts/addons  # only write

Run it with the Python environment lrplan is installed in. It writes ``lrplan_blender.py``
into Blender's user add-on folder: a small add-on that puts this environment's
site-packages *first* on Blender's ``sys.path`` (so lrplan's numpy ≥ 2, usd-core, embreex
and highspy win over a system numpy) and registers :mod:`lrplan.hosts.blender`.

With ``--blender`` (the application) or ``--bpy-python`` (a Python that imports ``bpy``)
that Blender is asked for its version, its Python and its add-on folder; a Python minor
version other than this environment's is refused with what to do (the compiled packages
are built for one). The add-on is then enabled and checked to register: the application's
preferences (the user's, loaded) are saved with it enabled. Blender 4.2+ still loads
legacy add-ons from ``scripts/addons`` (no extension is needed). Blender as a module
reads no preferences at ``import bpy``: there the add-on is loaded once to check it, the
preferences are left alone, and the installer says to call
``addon_utils.enable("lrplan_blender")`` after ``import bpy``.
"""

from __future__ import annotations

import argparse
import json
import os
import site
import subprocess
import sys
import sysconfig
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..files.io import atomic_path

ADDON_MODULE = "lrplan_blender"

_TEMPLATE = '''"""lrplan add-on bootstrap, written by python -m lrplan.hosts.blender_install (do not edit)."""

bl_info = {{
    "name": "lrplan: laser-radar inspection planning",
    "author": "lrplan",
    "version": (0, 1, 0),
    "blender": (3, 4, 0),
    "location": "View3D > Sidebar > lrplan",
    "description": "Plan laser-radar stations for the scene's part, fixture and tooling spheres",
    "category": "Object",
}}

import site
import sys

SITE_PACKAGES = {site_packages!r}  # the environment lrplan is installed in, first on sys.path


def _environment():
    before = list(sys.path)
    for path in SITE_PACKAGES:
        site.addsitedir(path)  # .pth files too (an editable lrplan)
    ours = [p for p in sys.path if p not in before] + [p for p in SITE_PACKAGES if p in before]
    sys.path[:] = ours + [p for p in before if p not in ours]


_environment()

from lrplan.hosts.blender import register, unregister  # noqa: E402,F401
'''


def environment_site_packages() -> list[str]:
    """This environment's site-packages folders (a venv's first)."""
    paths = [sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"], *site.getsitepackages()]
    out: list[str] = []
    for p in paths:
        if p not in out and os.path.isdir(p):
            out.append(p)
    return out


def bootstrap_source(site_packages: list[str] | None = None) -> str:
    """The add-on file's text."""
    return _TEMPLATE.format(site_packages=site_packages or environment_site_packages())


@dataclass(frozen=True)
class Host:
    """A Blender to install into: the application (``blender``) or a Python that imports ``bpy``
    (Blender as a module, ``pip install bpy``)."""

    command: str
    module: bool = False  # bpy as a module: ``command`` is a Python interpreter

    def run(self, code: str, *, user_prefs: bool = False) -> str:
        """Run ``code`` in that Blender (background); its stdout. The application runs with
        its factory settings unless ``user_prefs`` (enabling must keep the user's preferences)."""
        code = "import bpy\n" + code
        if self.module:
            argv = [self.command, "-c", code]
        else:
            factory = [] if user_prefs else ["--factory-startup"]
            argv = [self.command, "-b", *factory, "--python-exit-code", "1", "--python-expr", code]
        try:
            res = subprocess.run(argv, capture_output=True, text=True, timeout=300, check=False)
        except OSError as exc:
            raise SystemExit(f"cannot run {self.command}: {exc}") from exc
        if res.returncode != 0:
            raise SystemExit(f"{self.command} failed (exit {res.returncode}): {res.stderr.strip()[-800:]}")
        return res.stdout

    def ask(self, code: str, **kw: bool) -> dict[str, Any]:
        """Run ``code`` (it sets ``answer``, a JSON-able dict) and return ``answer``."""
        out = self.run(f"import json\n{code}\nprint('LRPLAN_ANSWER=' + json.dumps(answer))", **kw)
        for line in out.splitlines():
            if line.startswith("LRPLAN_ANSWER="):
                return dict(json.loads(line.removeprefix("LRPLAN_ANSWER=")))
        raise SystemExit(f"{self.command} did not answer (is it Blender?): {out.strip()[-500:]}")


_FACTS = """import sys
answer = {"version": list(bpy.app.version), "python": list(sys.version_info[:2]),
          "addons": bpy.utils.user_resource('SCRIPTS', path='addons', create=True),
          "extensions": bpy.utils.user_resource('EXTENSIONS') if bpy.app.version >= (4, 2, 0) else ""}
"""


def host_facts(host: Host) -> dict[str, Any]:
    """That Blender's version, Python (major, minor), user add-on folder and (4.2+) extensions folder."""
    return host.ask(_FACTS)


def blender_addons_dir(blender: str) -> Path:
    """The user add-on folder of that Blender application (it is asked)."""
    return Path(host_facts(Host(blender))["addons"])


def python_problem(host_python: Sequence[int], ours: Sequence[int] = tuple(sys.version_info[:2]),
                   host: str = "Blender") -> str | None:
    """Why this environment cannot serve that Blender's Python (compiled extensions: numpy,
    usd-core, embreex, highspy are built for one minor version), or None."""
    if tuple(host_python[:2]) == tuple(ours[:2]):
        return None
    want = ".".join(map(str, host_python[:2]))
    return (f"that {host} runs Python {want} but this environment is Python {'.'.join(map(str, ours[:2]))}: "
            f"its compiled packages would not load there; create a Python {want} environment, "
            f"pip install lrplan into it and run this installer with that environment's python")


def install(addons_dir: Path, site_packages: list[str] | None = None) -> Path:
    """Write the bootstrap add-on into ``addons_dir``; its path."""
    addons_dir.mkdir(parents=True, exist_ok=True)
    target = addons_dir / f"{ADDON_MODULE}.py"
    with atomic_path(target, []) as tmp:
        Path(tmp).write_text(bootstrap_source(site_packages), encoding="utf-8")
    return target


_ENABLE = f"""import addon_utils, sys
mod = addon_utils.enable({ADDON_MODULE!r}, default_set=SAVE, handle_error=None)
answer = {{"module": getattr(mod, "__file__", None), "registered": hasattr(bpy.types.Scene, "lrplan")}}
if SAVE and answer["registered"]:
    bpy.ops.wm.save_userpref()
"""


def enable(blender: str | Host) -> dict[str, Any]:
    """Enable the add-on and check that it registers. The application's preferences (the
    user's own, loaded) are saved with it enabled; Blender as a module reads no preferences
    at ``import bpy`` (and must not overwrite an application's), so there it is only loaded."""
    host = blender if isinstance(blender, Host) else Host(blender)
    code = _ENABLE.replace("SAVE", "False" if host.module else "True")
    answer = host.ask(code, user_prefs=True)
    if not answer["registered"]:
        raise SystemExit(f"{host.command} could not enable {ADDON_MODULE}: see its messages above")
    return answer


def advice(facts: dict[str, Any], module: bool) -> list[str]:
    """What the user does next in that Blender."""
    version = ".".join(map(str, facts["version"][:2]))
    out = []
    if tuple(facts["version"][:2]) >= (4, 2):
        out.append(f"Blender {version} loads it as a legacy add-on from {facts['addons']} "
                   "(Preferences → Add-ons; it is not an extension, none is needed)")
    if module:
        out.append("bpy as a module reads no preferences: after `import bpy` run "
                   f"`import addon_utils; addon_utils.enable({ADDON_MODULE!r})` "
                   "(or `from lrplan.hosts import blender; blender.register()`)")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--blender", help="the Blender application (asked for its add-on folder; enabled)")
    ap.add_argument("--bpy-python", help="a Python that imports bpy (Blender as a module), instead")
    ap.add_argument("--addons-dir", type=Path, help="write the add-on here (alone: only write it)")
    args = ap.parse_args(argv)
    if args.blender and args.bpy_python:
        ap.error("give --blender or --bpy-python, not both")
    host = (Host(args.bpy_python, module=True) if args.bpy_python
            else Host(args.blender) if args.blender else None)
    if host is None and args.addons_dir is None:
        ap.error("give --blender, --bpy-python or --addons-dir")
    facts = host_facts(host) if host else None
    if facts is not None and (problem := python_problem(facts["python"])):
        raise SystemExit(f"{host.command}: {problem}" if host else problem)
    path = install(args.addons_dir or Path(facts["addons"] if facts else ""))
    print(f"wrote {path}")
    if host is not None and facts is not None:
        enable(host)
        where = "loaded and registered in" if host.module else "enabled in the preferences of"
        print(f"{ADDON_MODULE} {where} Blender {'.'.join(map(str, facts['version']))} ({host.command})")
        for line in advice(facts, host.module):
            print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
