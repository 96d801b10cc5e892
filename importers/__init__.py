"""Importers: one module a format, registered by name and file extension (the meshio way).

Each module calls :func:`register_format` once at import with the readers it offers:
``read_cell(path, **options) -> Cell`` for cell files, ``read_meshes(path, **options)
-> list[MeshPart]`` for geometry and ``read_features(path, **options) -> list[Feature]``
for feature lists. Heavy dependencies (pxr, cascadio) are imported inside the readers.

The modules load on first use: :data:`DECLARED` names each format's module and file
extensions, so reading a YAML cell of PLY meshes and a CSV feature list imports neither
the USD, QIF nor STEP readers; :data:`FORMATS` loads them all when it is listed
(tests/test_cli_startup.py checks both).

May import: :mod:`lrplan.model`, :mod:`lrplan.files`, :mod:`lrplan.assembly` (the files a cell
was read from) and what they may; never :mod:`lrplan.exporters` or :mod:`lrplan.app`.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from lrplan.errors import FormatError
from lrplan.model.cell import Cell, Feature, MeshPart

if TYPE_CHECKING:
    from _collections_abc import dict_items, dict_keys, dict_values


@dataclass(frozen=True)
class Format:
    name: str
    extensions: tuple[str, ...]
    read_cell: Callable[..., Cell] | None = None
    read_meshes: Callable[..., list[MeshPart]] | None = None
    read_features: Callable[..., list[Feature]] | None = None


#: format name → (its module in this package, its file extensions), as the module registers it
DECLARED: dict[str, tuple[str, tuple[str, ...]]] = {
    "csv": ("csv_features", (".csv",)),
    "mesh": ("mesh", (".stl", ".obj", ".ply", ".glb", ".gltf", ".off")),
    "qif": ("qif", (".qif",)), "step": ("step", (".step", ".stp")),
    "usd": ("usd", (".usd", ".usda", ".usdc", ".usdz")), "yaml": ("yaml_cell", (".yaml", ".yml")),
}
_DECLARED_EXTENSIONS: dict[str, list[str]] = {}
for _name, (_, _extensions) in DECLARED.items():
    for _ext in _extensions:
        _DECLARED_EXTENSIONS.setdefault(_ext, []).append(_name)


_F = TypeVar("_F")


class LazyFormats(dict[str, _F]):
    """A registry's formats by name, each registered by its module when that is imported
    (here and in :mod:`lrplan.exporters`): looking up a declared format not loaded yet
    imports its module, listing the formats imports every declared one."""

    def __init__(self, package: str, declared: Mapping[str, tuple[str, tuple[str, ...]]]) -> None:
        super().__init__()
        self.package, self.declared = package, declared

    def load(self, name: str) -> None:
        """Import the module of the declared format ``name`` unless it is registered."""
        if not dict.__contains__(self, name):  # an import statement's path (-X importtime lists it)
            __import__(f"{self.package}.{self.declared[name][0]}")

    def load_all(self) -> None:
        for name in self.declared:
            self.load(name)

    def __missing__(self, name: str) -> _F:
        if name in self.declared:
            self.load(name)
            if dict.__contains__(self, name):
                return dict.__getitem__(self, name)
        raise KeyError(name)

    def __contains__(self, name: object) -> bool:
        return name in self.declared or dict.__contains__(self, name)

    def __iter__(self) -> Iterator[str]:
        self.load_all()
        return dict.__iter__(self)

    def __len__(self) -> int:
        self.load_all()
        return dict.__len__(self)

    def keys(self) -> dict_keys[str, _F]:
        self.load_all()
        return dict.keys(self)

    def values(self) -> dict_values[str, _F]:
        self.load_all()
        return dict.values(self)

    def items(self) -> dict_items[str, _F]:
        self.load_all()
        return dict.items(self)

    def get(self, name: str, default: Any = None) -> Any:
        return self[name] if name in self else default


FORMATS: LazyFormats[Format] = LazyFormats(__name__, DECLARED)
_BY_EXTENSION: dict[str, list[Format]] = {}


def register_format(fmt: Format) -> None:
    FORMATS[fmt.name] = fmt
    for ext in fmt.extensions:
        _BY_EXTENSION.setdefault(ext.lower(), []).append(fmt)


def _suffix(path: str | os.PathLike[str]) -> str:
    name = Path(path).name.lower()
    for ext in sorted(set(_BY_EXTENSION) | set(_DECLARED_EXTENSIONS), key=len, reverse=True):
        if name.endswith(ext):
            return ext
    return Path(path).suffix.lower()


def _candidates(ext: str) -> list[Format]:
    """The formats of files ending in ``ext``, their modules loaded."""
    for name in _DECLARED_EXTENSIONS.get(ext, []):
        FORMATS.load(name)
    return _BY_EXTENSION.get(ext, [])


def _find(path: str | os.PathLike[str], kind: str, fmt: str | None) -> Callable[..., Any]:
    if fmt and fmt not in FORMATS:
        raise FormatError(f"unknown input format {fmt!r}", hint=f"known: {', '.join(sorted(FORMATS))}")
    candidates = [FORMATS[fmt]] if fmt else _candidates(_suffix(path))
    for c in candidates:
        reader = getattr(c, kind)
        if reader is not None:
            return reader
    FORMATS.load_all()
    known = sorted(e for e, fs in _BY_EXTENSION.items() if any(getattr(f, kind) for f in fs))
    raise FormatError(f"no {kind.replace('read_', '')} reader for files like this",
                      where=str(path), hint=f"supported extensions: {', '.join(known)}")


def _exists(path: str | os.PathLike[str]) -> None:
    if not Path(path).exists():
        raise FormatError("file not found", where=str(path))


def read_cell(path: str | os.PathLike[str], fmt: str | None = None, **options: Any) -> Cell:
    """Read a cell (YAML cell file, USD stage, …) chosen by extension or ``fmt``."""
    _exists(path)
    return _find(path, "read_cell", fmt)(path, **options)


def read_meshes(path: str | os.PathLike[str], fmt: str | None = None, **options: Any) -> list[MeshPart]:
    """Read triangle meshes (STL, OBJ, PLY, GLB, STEP, …) in mm."""
    _exists(path)
    return _find(path, "read_meshes", fmt)(path, **options)


def read_features(path: str | os.PathLike[str], fmt: str | None = None, **options: Any) -> list[Feature]:
    """Read a feature list (CSV, YAML, QIF 3) in mm, table frame."""
    _exists(path)
    return _find(path, "read_features", fmt)(path, **options)
