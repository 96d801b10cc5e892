"""lrplan's version, in one place (the package and ``lrplan --version`` read it)."""

__version__ = "0.1.0"


def numpy_problem() -> str | None:
    """What is wrong with the numpy this Python imported (or would import: found without
    importing it, so ``import lrplan`` stays light), or None: lrplan needs numpy ≥ 2.0, and
    inside a host (Blender, FreeCAD) an older system numpy earlier on sys.path wins silently."""
    import importlib.util
    import os
    import sys

    mod = sys.modules.get("numpy")
    if mod is not None:
        version = str(getattr(mod, "__version__", ""))
        where = os.path.dirname(os.path.dirname(mod.__file__ or ""))
    else:
        spec = importlib.util.find_spec("numpy")
        if spec is None or not spec.origin:
            return None  # no numpy at all: its import says so
        where = os.path.dirname(os.path.dirname(spec.origin))
        found = _numpy_version(os.path.dirname(spec.origin), where)
        if found is None:
            return None
        version = found
    head = version.split(".")[0]
    if not head.isdigit() or int(head) >= 2:
        return None
    verb = "imported" if mod is not None else "imports"
    return (f"lrplan needs numpy >= 2.0, but this Python {verb} numpy {version} from {where}: an older "
            "numpy is earlier on sys.path (a host's own site-packages, "
            "e.g. /usr/lib/python3/dist-packages). Put the environment lrplan is installed in first "
            "(sys.path.insert(0, <its site-packages>), before anything imports numpy), or upgrade that numpy")



def _numpy_version(package: str, where: str) -> str | None:
    """The version of the numpy in ``package`` (its folder) without importing it: its
    ``version.py`` when it holds the literal (``version = "2.4.6"``; Debian's computes it:
    ``version = vinfo["version"]``), else its distribution's
    metadata in ``where`` (importlib.metadata: 0.1 s of imports, so only when needed)."""
    import re

    try:
        with open(f"{package}/version.py", encoding="utf-8") as f:
            m = re.search(r"^version\s*[:=][^\n'\"]*['\"](\d[^'\"]*)['\"]", f.read(), re.M)
    except OSError:
        m = None
    if m:
        return m.group(1)
    import importlib.metadata

    found = list(importlib.metadata.Distribution.discover(name="numpy", path=[where]))
    return found[0].version if found else None
