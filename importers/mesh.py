"""Triangle-mesh files (STL, OBJ, PLY, GLB, glTF, OFF) through trimesh → MeshPart in mm.

Units: a file's coordinates are taken as mm unless the file declares its units (glTF/GLB
are metres by specification, trimesh reports that) or the caller gives ``units``
(overrides the declaration) or ``scale`` (factor to mm, overrides everything).
Scene-graph transforms are applied; non-mesh geometry (paths, point clouds) is skipped.

:func:`write_mesh` writes a part losslessly: binary PLY with float64 (``double``)
vertices, or OBJ with 17 significant digits, both standard and read back bit-exact.
"""

from __future__ import annotations

import io
import logging
import os
from pathlib import Path
from typing import Any

import numpy as np
from lrplan.errors import FormatError
from lrplan.files.io import write_bytes_atomic
from lrplan.model.cell import MeshPart
from lrplan.model.geometry import transform_mesh_4x4

from . import Format, register_format

log = logging.getLogger(__name__)

#: Length units accepted in files and options, as millimetres per unit.
LENGTH_UNITS: dict[str, float] = {
    "mm": 1.0, "millimeter": 1.0, "millimeters": 1.0, "millimetre": 1.0, "millimetres": 1.0,
    "cm": 10.0, "centimeter": 10.0, "centimeters": 10.0, "centimetre": 10.0, "centimetres": 10.0,
    "m": 1000.0, "meter": 1000.0, "meters": 1000.0, "metre": 1000.0, "metres": 1000.0,
    "in": 25.4, "inch": 25.4, "inches": 25.4,
}

MESH_EXTENSIONS = (".stl", ".obj", ".ply", ".glb", ".gltf", ".off")


def unit_scale_mm(unit: object, where: str) -> float:
    """Millimetres per ``unit`` (e.g. 'm' → 1000.0); FormatError naming ``where`` otherwise."""
    if isinstance(unit, str) and unit.strip().lower() in LENGTH_UNITS:
        return LENGTH_UNITS[unit.strip().lower()]
    raise FormatError(f"unknown length unit {unit!r}", where=where,
                      hint="use mm, cm, m or inch")


def is_file(path: Path) -> bool:
    """``path.is_file()`` that says False (not raises) for over-long or NUL-containing names."""
    try:
        return path.is_file()
    except (OSError, ValueError):
        return False


def _declared_scale(units: object) -> float | None:
    if isinstance(units, str) and units.strip().lower() in LENGTH_UNITS:
        return LENGTH_UNITS[units.strip().lower()]
    return None


def read_meshes(path: str | os.PathLike[str], *, units: str | None = None,
                scale: float | None = None, rotating: bool = True,
                name: str | None = None) -> list[MeshPart]:
    """Read every triangle mesh of a file as MeshParts in mm, scene transforms applied.

    ``rotating``: the parts stand on the turntable (table frame) or are static (cell
    frame). ``name`` defaults to the file stem; with several meshes in one file each
    part is named ``name/node``.
    """
    p = Path(path)
    where = str(p)
    if not is_file(p):
        raise FormatError("mesh file not found", where=where, hint="check the path")
    if scale is not None:
        if not (isinstance(scale, int | float) and not isinstance(scale, bool)
                and np.isfinite(scale) and scale > 0):
            raise FormatError(f"scale must be a positive number, got {scale!r}", where=where)
        factor: float | None = float(scale)
    elif units is not None:
        factor = unit_scale_mm(units, where)
    else:
        factor = None
    meshes, declared = _file_meshes(p, where)
    if factor is None:
        factor = declared if declared is not None else 1.0

    base = name or p.stem
    parts: list[MeshPart] = []
    for node, transform, vertices, faces in meshes:
        faces = np.asarray(faces, dtype=np.int64)
        v = np.asarray(vertices, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
            raise FormatError(f"mesh {node!r} has vertices of shape {v.shape} and faces of shape "
                              f"{faces.shape}; expected (V, 3) and (F, 3)", where=where,
                              hint="every vertex needs x, y and z; export the mesh as 3-D triangles")
        t = np.asarray(transform, dtype=np.float64)
        if not np.array_equal(t, np.eye(4)):
            v, faces = transform_mesh_4x4(v, faces, t)
        if factor != 1.0:
            v = v * factor
        if not np.all(np.isfinite(v)):
            raise FormatError(f"mesh {node!r} has non-finite vertex coordinates", where=where)
        if faces.min() < 0 or faces.max() >= len(v):
            raise FormatError(f"mesh {node!r} has face indices out of range", where=where)
        part_name = base if len(meshes) == 1 else f"{base}/{node}"
        parts.append(MeshPart(name=part_name, vertices_mm=v, faces=faces, rotating=bool(rotating)))
    if not parts:
        raise FormatError("the file contains no triangles", where=where,
                          hint="check the export; point clouds and curves are not geometry")
    log.debug("%s: %d parts, %d triangles, ×%g to mm", where, len(parts),
              sum(x.n_triangles for x in parts), factor)
    return parts


def _file_meshes(p: Path, where: str) -> tuple[list[tuple[str, Any, Any, Any]], float | None]:
    """The file's meshes as (node, 4 × 4 transform, vertices, faces) and its declared mm per
    unit (None: undeclared). PLY triangle meshes are read by :mod:`.ply` (no trimesh import);
    every other file, and PLY polygons, through trimesh."""
    if p.suffix.lower() == ".ply":
        from .ply import read_ply

        read = read_ply(p)
        if read is not None:
            return ([(p.name, np.eye(4), *read)] if len(read[1]) else []), None
    import trimesh

    try:
        scene = trimesh.load_scene(str(p), process=False)
    except FormatError:
        raise
    except Exception as exc:  # trimesh raises many types on corrupt files
        raise FormatError(f"cannot read mesh file: {type(exc).__name__}: {exc}", where=where,
                          hint="export it again as binary STL, PLY or GLB") from exc
    meshes = []
    for node in scene.graph.nodes_geometry:
        transform, geom_name = scene.graph[node]
        geom = scene.geometry.get(geom_name)
        if not isinstance(geom, trimesh.Trimesh):
            log.info("%s: skipping non-mesh geometry %r (%s)", where, geom_name, type(geom).__name__)
        elif len(geom.faces):
            meshes.append((node, transform, geom.vertices, geom.faces))
    return meshes, _declared_scale(getattr(scene, "units", None))


def _ply_bytes(vertices: np.ndarray, faces: np.ndarray, comment: str) -> bytes:
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"comment {comment}\n"
        f"element vertex {len(vertices)}\n"
        "property double x\nproperty double y\nproperty double z\n"
        f"element face {len(faces)}\n"
        "property list uchar int vertex_indices\nend_header\n"
    ).encode("ascii")
    rec = np.zeros(len(faces), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    rec["n"] = 3
    rec["i"] = faces
    return header + np.ascontiguousarray(vertices, dtype="<f8").tobytes() + rec.tobytes()


def _obj_bytes(vertices: np.ndarray, faces: np.ndarray, comment: str) -> bytes:
    buf = io.StringIO()
    buf.write(f"# {comment}\n")
    # 17 significant digits round-trip float64 exactly
    np.savetxt(buf, vertices, fmt="v %.17g %.17g %.17g")
    np.savetxt(buf, faces + 1, fmt="f %d %d %d")
    return buf.getvalue().encode("ascii")


def write_mesh(part: MeshPart, path: str | os.PathLike[str], mesh_format: str = "ply",
               inputs: tuple[str, ...] | list[str] = ()) -> None:
    """Write one MeshPart (mm) atomically as lossless binary PLY (default) or OBJ."""
    v = np.asarray(part.vertices_mm, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(part.faces, dtype=np.int64).reshape(-1, 3)
    comment = f"lrplan mesh {part.name} units mm"
    comment = "".join(ch if ch.isprintable() and ch.isascii() else "_" for ch in comment)
    if mesh_format == "ply":
        data = _ply_bytes(v, f, comment)
    elif mesh_format == "obj":
        data = _obj_bytes(v, f, comment)
    else:
        raise FormatError(f"cannot write meshes as {mesh_format!r}", where=str(path),
                          hint="use 'ply' (binary, float64) or 'obj'; both are exact")
    write_bytes_atomic(path, data, inputs)


def _read_meshes_entry(path: str | os.PathLike[str], **options: Any) -> list[MeshPart]:
    return read_meshes(path, **options)


register_format(Format("mesh", MESH_EXTENSIONS, read_meshes=_read_meshes_entry))
