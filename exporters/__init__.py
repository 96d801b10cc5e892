"""Exporters: one module a format, registered by name and file extension (the meshio way).

Each module calls :func:`register_format` once with ``write(program, path, **options)``
and, where the format is lossless, ``read(path) -> Program``. Writers must write
atomically (:func:`lrplan.files.io.atomic_path`) and refuse to overwrite the program's input.

The modules load on first use: :data:`DECLARED` names each format's module and file
extensions, so a command writing JSON and program XML imports neither the DMIS, QIF, USD
nor figure writers (~0.1 s CPU of imports); :data:`FORMATS` loads them all when it is
listed (tests/test_cli_startup.py checks both).

May import: everything below the application (:mod:`lrplan.assembly`, :mod:`lrplan.accuracy`,
:mod:`lrplan.model`, :mod:`lrplan.files`, ...) and :mod:`lrplan.importers` (to check what
they wrote); never :mod:`lrplan.app`.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lrplan.assembly.program import Program
from lrplan.errors import FormatError
from lrplan.importers import LazyFormats


@dataclass(frozen=True)
class Format:
    name: str
    extensions: tuple[str, ...]
    write: Callable[..., None]
    read: Callable[..., Program] | None = None
    description: str = ""


#: format name → (its module in this package, its file extensions), as the module registers it
DECLARED: dict[str, tuple[str, tuple[str, ...]]] = {
    "dmis": ("dmis", (".dmi",)), "png": ("figures", (".png",)), "html": ("html", (".html", ".htm")),
    "json": ("json", (".json",)), "qif": ("qif", (".qif",)), "usd": ("usd", (".usda", ".usdc", ".usd")),
    "xml": ("xml", (".lrp.xml", ".xml")),
}
_DECLARED_EXTENSIONS = {ext: name for name, (_, exts) in DECLARED.items() for ext in exts}


FORMATS: LazyFormats[Format] = LazyFormats(__name__, DECLARED)
_BY_EXTENSION: dict[str, Format] = {}


def register_format(fmt: Format) -> None:
    FORMATS[fmt.name] = fmt
    for ext in fmt.extensions:
        _BY_EXTENSION[ext.lower()] = fmt


def format_for(path: str | os.PathLike[str], fmt: str | None = None) -> Format:
    if fmt:
        if fmt not in FORMATS:
            raise FormatError(f"unknown output format {fmt!r}", hint=f"known: {', '.join(sorted(FORMATS))}")
        return FORMATS[fmt]
    name = Path(path).name.lower()
    for ext in sorted(set(_BY_EXTENSION) | set(_DECLARED_EXTENSIONS), key=len, reverse=True):
        if name.endswith(ext):
            if ext not in _BY_EXTENSION:  # a declared format not loaded yet
                FORMATS.load(_DECLARED_EXTENSIONS[ext])
            return _BY_EXTENSION[ext]
    raise FormatError("no exporter for this file extension", where=str(path),
                      hint=f"supported: {', '.join(sorted(set(_BY_EXTENSION) | set(_DECLARED_EXTENSIONS)))}")


def write(program: Program, path: str | os.PathLike[str], fmt: str | None = None, **options: Any) -> None:
    """Write ``program`` to ``path`` in the format its extension (or ``fmt``) names."""
    format_for(path, fmt).write(program, path, **options)


def read(path: str | os.PathLike[str], fmt: str | None = None, *, check: bool = True) -> Program:
    """Read a program back from a lossless format (JSON, program XML, annotated USD).

    With ``check`` (default) the program must pass :func:`lrplan.assembly.program.check_program`
    (the N_s rule, each feature measured once, times that add up): a program edited or
    damaged since it was written is a FormatError listing what is wrong, never re-exported.
    """
    from lrplan.assembly.program import check_program

    f = format_for(path, fmt)
    where = str(path)
    if f.read is None:
        raise FormatError(f"the {f.name} format cannot be read back", where=where)
    if not Path(path).is_file():
        raise FormatError("file not found" if not Path(path).exists() else "is not a file", where=where)
    try:
        program = f.read(path)
    except RecursionError:  # nesting deeper than Python's parsers recurse
        raise FormatError("is nested too deeply to be a program", where=where) from None
    except (ValueError, OverflowError) as exc:  # a value no reader check foresaw: a 5000-digit integer, …
        what = ("an integer of thousands of digits" if "integer string conversion" in str(exc)
                else _short(str(exc)))
        raise FormatError(f"has a value that cannot be read ({what})", where=where,
                          hint="the file is damaged; export the program again") from None
    if check:
        problems = check_program(program)
        if problems:
            more = f" and {len(problems) - 3} more" if len(problems) > 3 else ""
            raise FormatError("is not a consistent program: " + "; ".join(problems[:3]) + more,
                              where=where, hint="it was edited or damaged after export; plan again")
    return program


def _short(text: str, limit: int = 120) -> str:
    return text if len(text) <= limit else text[: limit - 1] + "…"
