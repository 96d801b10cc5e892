"""A small PLY reader (numpy only): the triangle meshes of ASCII and binary PLY files.

The cell files lrplan writes and most CAD/scanner exports are PLY triangle meshes; reading
them through trimesh costs its import (~0.6 s: it imports scipy.spatial and more) on
every command. :func:`read_ply` reads the header and the ``vertex`` (``x``, ``y``, ``z``)
and ``face`` (``vertex_indices`` or ``vertex_index``) elements of ``ascii``,
``binary_little_endian`` and ``binary_big_endian`` files, every element's other
properties skipped, and gives the same vertices and faces as trimesh's loader
(``process=False``). It answers None where trimesh's loader does more than read
triangles — faces with other than three corners (trimesh triangulates them), a list
property in an element before the faces — and the caller uses trimesh there. A file
that is not a valid PLY (a bad header, an unknown type, data shorter than the header
declares) is a :class:`~lrplan.errors.FormatError` naming the file and what is wrong.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from lrplan.errors import FormatError

#: PLY scalar types → numpy type characters (both spellings of the standard)
TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
FORMATS = {"ascii": "", "binary_little_endian": "<", "binary_big_endian": ">"}
FACE_LISTS = ("vertex_indices", "vertex_index")
HINT = "export the mesh again as binary PLY (or STL); see the PLY format's header rules"


class _Element:
    """One ``element`` of the header: its name, count and properties (name, type, list count type)."""

    def __init__(self, name: str, count: int) -> None:
        self.name, self.count = name, count
        self.properties: list[tuple[str, str, str | None]] = []

    @property
    def has_list(self) -> bool:
        return any(p[2] is not None for p in self.properties)


def _header(data: bytes, where: str) -> tuple[str, list[_Element], int]:
    """(format, elements, offset of the data) of a PLY file's header."""
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise FormatError("not a PLY file (no 'ply' ... 'end_header' header)", where=where, hint=HINT)
    stop = data.find(b"\n", end)
    offset = len(data) if stop < 0 else stop + 1
    fmt: str | None = None
    elements: list[_Element] = []
    for number, raw in enumerate(data[:end].decode("ascii", "replace").splitlines()[1:], start=2):
        words = raw.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        bad = FormatError(f"PLY header line {number} is not valid: {raw.strip()!r}", where=where, hint=HINT)
        if words[0] == "format":
            if len(words) < 2 or words[1] not in FORMATS:
                raise bad
            fmt = words[1]
        elif words[0] == "element":
            if len(words) != 3 or not words[2].isdigit():
                raise bad
            elements.append(_Element(words[1], int(words[2])))
        elif words[0] == "property":
            if not elements:
                raise bad
            if len(words) == 5 and words[1] == "list" and words[2] in TYPES and words[3] in TYPES:
                elements[-1].properties.append((words[4], TYPES[words[3]], TYPES[words[2]]))
            elif len(words) == 3 and words[1] in TYPES:
                elements[-1].properties.append((words[2], TYPES[words[1]], None))
            else:
                raise bad
        else:
            raise bad
    if fmt is None:
        raise FormatError("PLY header has no 'format' line", where=where, hint=HINT)
    return fmt, elements, offset


def _dtype(element: _Element, order: str, corners: int) -> np.dtype[Any]:
    """The record of one element in a binary file, each list with ``corners`` entries."""
    fields: list[tuple[str, str] | tuple[str, str, tuple[int]]] = []
    for k, (_, kind, count) in enumerate(element.properties):
        if count is None:
            fields.append((f"p{k}", order + kind))
        else:
            fields.append((f"n{k}", order + count))
            fields.append((f"p{k}", order + kind, (corners,)))
    return np.dtype(fields)


def _columns(element: _Element, names: tuple[str, ...]) -> list[int]:
    index = {p[0]: k for k, p in enumerate(element.properties)}
    return [index[n] for n in names if n in index]


def _xyz(element: _Element, where: str) -> list[int]:
    """The property indices of x, y and z."""
    cols = _columns(element, ("x", "y", "z"))
    if len(cols) != 3:
        raise FormatError("PLY vertices need the properties x, y and z", where=where, hint=HINT)
    return cols


def _face_column(element: _Element, where: str) -> int | None:
    lists = [k for k, p in enumerate(element.properties) if p[2] is not None]
    named = _columns(element, FACE_LISTS)
    if named and element.properties[named[0]][2] is not None:
        return named[0]
    if len(lists) == 1:
        return lists[0]
    return None


def _binary(data: bytes, offset: int, order: str, elements: list[_Element],
            where: str) -> tuple[np.ndarray, np.ndarray] | None:
    vertices, faces = np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    for element in elements:
        if element.name not in ("vertex", "face"):
            if element.has_list:
                return None          # its size is not known without walking it: trimesh's loader
            offset += element.count * _dtype(element, order, 0).itemsize
            continue
        if element.name == "vertex" and element.has_list:
            return None
        dtype = _dtype(element, order, 3)
        size = element.count * dtype.itemsize
        if offset + size > len(data):
            raise FormatError(f"PLY data ends inside the {element.name} element ({element.count} declared)",
                              where=where, hint="the file is truncated; export it again")
        rec = np.frombuffer(data, dtype=dtype, count=element.count, offset=offset)
        offset += size
        if element.name == "vertex":
            vertices = np.column_stack([rec[f"p{k}"] for k in _xyz(element, where)])
            continue
        column = _face_column(element, where)
        if column is None or element.count == 0:
            return None if column is None else (vertices, faces)
        if np.any(rec[f"n{column}"] != 3) or sum(p[2] is not None for p in element.properties) != 1:
            return None              # polygons (or several lists): trimesh triangulates them
        faces = np.asarray(rec[f"p{column}"], dtype=np.int64)
    return vertices, faces


def _ascii(data: bytes, offset: int, elements: list[_Element],
           where: str) -> tuple[np.ndarray, np.ndarray] | None:
    try:
        tokens = np.array(data[offset:].split(), dtype=np.float64)
    except ValueError as exc:
        raise FormatError(f"PLY data is not numeric: {exc}", where=where, hint=HINT) from exc
    vertices, faces = np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    start = 0
    for element in elements:
        if element.has_list and element.name != "face":
            return None              # its size is not known without walking it: trimesh's loader
        widths = [1 if p[2] is None else 4 for p in element.properties]
        size = element.count * sum(widths)
        if start + size > len(tokens):
            raise FormatError(f"PLY data ends inside the {element.name} element ({element.count} declared)",
                              where=where, hint="the file is truncated; export it again")
        table = tokens[start:start + size].reshape(element.count, sum(widths))
        start += size
        first = np.cumsum([0, *widths])
        if element.name == "vertex":
            kinds = [p[1] for p in element.properties]
            vertices = np.column_stack([table[:, first[k]].astype(kinds[k]) for k in _xyz(element, where)])
        elif element.name == "face" and element.count:
            column = _face_column(element, where)
            if column is None or sum(p[2] is not None for p in element.properties) != 1:
                return None
            if np.any(table[:, first[column]] != 3):
                return None          # polygons: trimesh triangulates them
            corners = table[:, first[column] + 1:first[column] + 4]
            faces = corners.astype(element.properties[column][1]).astype(np.int64)
    return vertices, faces


def read_ply(path: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """(vertices (V, 3), faces (F, 3) int64) of a PLY file, or None where trimesh's loader
    should read it (see the module docstring). FormatError on a file that is not valid PLY."""
    where = str(path)
    data = path.read_bytes()
    fmt, elements, offset = _header(data, where)
    if FORMATS[fmt]:
        read = _binary(data, offset, FORMATS[fmt], elements, where)
    else:
        read = _ascii(data, offset, elements, where)
    if read is not None and not len(read[0]):
        return read[0].reshape(0, 3), np.zeros((0, 3), dtype=np.int64)   # no vertices: no triangles
    return read
