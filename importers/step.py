"""STEP parts and assemblies tessellated to triangle meshes (mm).

Tessellation goes through **cascadio**, OpenCASCADE's mesher packaged as pip wheels for
all major platforms and maintained with trimesh, which loads its GLB output. The
alternative binding, pythonocc-core, is distributed through conda only, so a plain
``pip install lrplan`` could not depend on it.

The GLB that cascadio writes is in metres whatever the STEP unit; lrplan scales it to
mm. ``tol_linear_mm`` is OCCT's chord deflection in mm (default 0.01 mm, measured:
the worst chord of CTC-01's cylinders deviates 0.005 mm): well below the 0.1 mm
tolerance the visibility tests allow at a target, so features on curved faces stay
on the mesh. PMI graphics and supplemental geometry (Path3D/PointCloud nodes, and
the small "SHELL"/"COMPOUND" meshes of the NIST parts) are dropped unless asked — but
not when fewer parts come out closed than the file declares solids: a solid that lost a
face comes as an open "SHELL" too. Every open part is a named warning.
"""

from __future__ import annotations

import io
import logging
import os
import signal
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from lrplan.errors import FormatError
from lrplan.model.cell import Cell, MeshPart
from lrplan.model.geometry import open_boundary, transform_mesh_4x4

from . import Format, register_format

log = logging.getLogger(__name__)

SUPPLEMENTAL_PREFIXES = ("SHELL", "COMPOUND")


def read_meshes(path: str | os.PathLike[str], *, tol_linear_mm: float | None = None,
                tol_angular_deg: float = 28.6, keep_supplemental: bool = False,
                rotating: bool = True) -> list[MeshPart]:
    """Tessellate a STEP file: one MeshPart per solid/shell mesh node, in mm."""
    import trimesh

    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise FormatError(f"cannot read the file ({exc.strerror})", where=str(p)) from None
    if b"ISO-10303-21" not in data[:200]:
        raise FormatError("not a STEP file (no ISO-10303-21 header)", where=str(p),
                          hint="export the part as STEP AP203/AP214/AP242")
    tol = 0.01 if tol_linear_mm is None else float(tol_linear_mm)
    if not (tol > 0 and np.isfinite(tol)):
        raise FormatError(f"tessellation tolerance must be a positive number of mm, got {tol_linear_mm!r}")
    glb = tessellate(data, tol, float(np.radians(tol_angular_deg)), str(p))
    if not glb:
        raise FormatError("OpenCASCADE could not read or tessellate this STEP file", where=str(p))
    scene: Any = trimesh.load(io.BytesIO(glb), file_type="glb", force="scene")
    scale = 1000.0 if (scene.units or "meters").lower().startswith("met") else 1.0
    parts: list[MeshPart] = []
    for node in scene.graph.nodes_geometry:
        transform, geom_name = scene.graph[node]
        geom = scene.geometry[geom_name]
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            continue
        parts.append(_part(geom, transform, scale, f"{p.stem}/{geom_name}", rotating))
    if not parts:
        raise FormatError("the STEP file has no solids or shells to tessellate", where=str(p))
    return _kept_parts(parts, _declared_solids(data), keep_supplemental, str(p))


#: Open mesh boundary (mm) above which a tessellated part is reported: a closed solid has
#: none (the NIST parts: exactly 0 mm, their only open edges have zero length).
OPEN_BOUNDARY_WARN_MM = 1.0

#: The STEP entities that are solids (a MANIFOLD_SOLID_BREP and its subtypes).
_SOLID_ENTITIES = (b"MANIFOLD_SOLID_BREP(", b"BREP_WITH_VOIDS(", b"FACETED_BREP(")


def _declared_solids(data: bytes) -> int:
    """How many solid B-reps the STEP file declares."""
    return sum(data.count(name) for name in _SOLID_ENTITIES)


def _kept_parts(parts: list[MeshPart], solids: int, keep_supplemental: bool, where: str) -> list[MeshPart]:
    """The parts without the supplemental meshes (PMI graphics, the NIST parts' small
    "SHELL"/"COMPOUND" meshes) unless asked, and a named warning for each part not closed.

    OpenCASCADE leaves out a face it cannot read or mesh without an error: the solid then
    comes as an open "SHELL", named like supplemental geometry, and beams pass through the
    hole. So the supplemental meshes are dropped only while the closed other parts account
    for every solid the file declares; otherwise they are kept, with a warning.
    """
    boundary = [open_boundary(m.vertices_mm, m.faces) for m in parts]
    is_open = [length > OPEN_BOUNDARY_WARN_MM for _, length in boundary]
    supplemental = [m.name.rsplit("/", 1)[-1].upper().startswith(SUPPLEMENTAL_PREFIXES) for m in parts]
    # a closed mesh named like supplemental geometry stands for no solid
    closed = sum(1 for bad, sup in zip(is_open, supplemental, strict=True) if not bad and not sup)
    if not keep_supplemental and any(supplemental) and not all(supplemental):
        if closed >= solids:
            for m, sup in zip(parts, supplemental, strict=True):
                if sup:
                    log.info("%s: dropped supplemental mesh %s (%d triangles)", where, m.name, m.n_triangles)
            kept = [k for k, sup in enumerate(supplemental) if not sup]
            parts, boundary, is_open = [parts[k] for k in kept], [boundary[k] for k in kept], \
                [is_open[k] for k in kept]
        else:
            names = ", ".join(m.name for m, sup in zip(parts, supplemental, strict=True) if sup)
            log.warning("%s: the file declares %d solid(s) but only %d tessellated part(s) are closed: a "
                        "solid may have lost a face, so the supplemental meshes (%s) are kept, not dropped",
                        where, solids, closed, names)
    for m, (edges, length), bad in zip(parts, boundary, is_open, strict=True):
        if bad:
            log.warning("%s: the tessellated part %s is not closed (%d open edges, %.1f mm of boundary): a "
                        "face may have failed to tessellate, or the part is an open shell; beams pass "
                        "through such gaps. Check the STEP file (re-export it as AP214/AP242) or the "
                        "part's faces", where, m.name, edges, length)
    return parts


# Runs in a child interpreter: only cascadio is imported there, so it starts in ~0.1 s.
_TESSELLATE = """
import sys, cascadio
src, out, tol, ang = sys.argv[1:5]
with open(src, "rb") as f:
    data = f.read()
glb = cascadio.load(data, file_type="step", tol_linear=float(tol), tol_angular=float(ang))
with open(out, "wb") as f:
    f.write(glb)
"""


def tessellate(data: bytes, tol_linear_mm: float, tol_angular_rad: float, where: str) -> bytes:
    """STEP bytes → GLB bytes (metres) by OpenCASCADE, in a child process.

    OCCT crashes (a segfault) on some corrupt files; in a child process that is a
    FormatError naming the file, and the caller (the CLI, a DCC host) survives it.
    Empty bytes: OCCT read nothing it could tessellate.
    """
    with tempfile.TemporaryDirectory(prefix="lrplan-step-") as tmp:
        src, out = Path(tmp) / "in.step", Path(tmp) / "out.glb"
        src.write_bytes(data)
        args = [str(src), str(out), repr(tol_linear_mm), repr(tol_angular_rad)]
        proc = subprocess.run([sys.executable, "-c", _TESSELLATE, *args], stdin=subprocess.DEVNULL,
                              capture_output=True, check=False)
        if proc.returncode != 0:
            if proc.returncode < 0:
                try:
                    how = f"crashed ({signal.Signals(-proc.returncode).name})"
                except ValueError:
                    how = f"crashed (signal {-proc.returncode})"
            else:
                last = proc.stderr.decode("utf-8", "replace").strip().splitlines()[-1:]
                how = f"failed (exit {proc.returncode}{': ' + last[0][:200] if last else ''})"
            raise FormatError(f"the STEP tessellator (OpenCASCADE) {how} on this file", where=where,
                              hint="the file is probably corrupt: export it again as STEP AP214/AP242")
        return out.read_bytes() if out.exists() else b""


def _part(geom: Any, transform: Any, scale: float, name: str, rotating: bool) -> MeshPart:
    v, faces = transform_mesh_4x4(geom.vertices, np.asarray(geom.faces, dtype=np.int64), transform)
    return MeshPart(name, v * scale, faces, rotating)


_AXES = {"x": 0, "y": 1, "z": 2}


def placement_matrix(translate_mm: Any = None, rotate: Any = (), rotate_deg: float = 0.0) -> np.ndarray:
    """A 4×4 rigid placement of a part on the table: the rotations ``rotate`` ((axis "x", "y"
    or "z", degrees), applied in order about the table frame's axes; ``rotate_deg`` is one
    more about +z, the table axis), then the translation ``translate_mm``."""
    m = np.eye(4)
    for axis, deg in [*rotate, ("z", rotate_deg)]:
        a = str(axis).lower()
        if a not in _AXES:
            raise FormatError(f"cannot rotate about {axis!r}", where="placement", hint="use x, y or z")
        i, j = [k for k in range(3) if k != _AXES[a]]
        c, s_ = np.cos(np.radians(float(deg))), np.sin(np.radians(float(deg)))
        r = np.eye(4)
        r[i, i], r[i, j], r[j, i], r[j, j] = c, -s_, s_, c
        if a == "y":  # right-handed about y: z → x
            r[i, j], r[j, i] = s_, -s_
        m = r @ m
    if translate_mm is not None:
        t = np.asarray(translate_mm, dtype=np.float64).reshape(-1)
        if t.shape != (3,) or not np.all(np.isfinite(t)):
            raise FormatError(f"a translation is 3 finite numbers (mm), got {translate_mm!r}",
                              where="placement")
        m[:3, 3] = t
    return m


def _template_part_bytes() -> bytes:
    from importlib import resources

    try:
        return (resources.files("lrplan") / "data" / "template" / "part.stl").read_bytes()
    except OSError:
        return b""


def _cell_part(cell: Cell, cell_path: str | os.PathLike[str], keep_features: bool,
               keep_template_part: bool) -> list[str]:
    """What of the cell file's own part is kept (in place), said in the returned lines: its
    features only with ``keep_features``; its meshes, except the ``lrplan init`` template's
    example block (dropped unless ``keep_template_part``)."""
    said: list[str] = []
    if cell.features:
        names = ", ".join(f.name for f in cell.features[:6]) + (" …" if len(cell.features) > 6 else "")
        if keep_features:
            said.append(f"kept the cell file's {len(cell.features)} own feature(s): {names}")
        else:
            said.append(f"left out the cell file's {len(cell.features)} own feature(s) ({names}); "
                        "--keep-cell-features keeps them")
            cell.features, cell.characteristics, cell.datums, cell.datum_frames = [], [], [], []
    template = _template_part_bytes()
    base = Path(os.fspath(cell_path)).parent
    kept = []
    for mesh, path in zip(cell.meshes, _mesh_files(cell_path, len(cell.meshes)), strict=True):
        is_template = bool(template) and path is not None and (base / path).is_file() \
            and (base / path).read_bytes() == template
        if is_template and not keep_template_part:
            said.append(f"left out the cell file's mesh {mesh.name!r}: the lrplan init template's example "
                        "part (--keep-cell-part keeps it)")
            continue
        kept.append(mesh)
    cell.meshes = kept
    if kept:
        said.append("kept the cell file's mesh(es) " + ", ".join(
            f"{m.name} ({'on the table' if m.rotating else 'static'}, {m.n_triangles} triangles)"
            for m in kept))
    return said


def _cell_placement(cell_path: str | os.PathLike[str]) -> tuple[Any, list[tuple[str, float]]]:
    """The cell file's ``placement`` block: (translation in mm or None, rotations)."""
    import yaml
    from lrplan.importers.yaml_cell import unit_scale_mm

    try:
        doc = yaml.safe_load(Path(os.fspath(cell_path)).read_text(encoding="utf-8")) or {}
    except (OSError, yaml.YAMLError, UnicodeDecodeError):
        return None, []
    block = doc.get("placement") if isinstance(doc, dict) else None
    if not isinstance(block, dict):
        return None, []
    scale = unit_scale_mm(str(doc.get("units", "mm")), f"{cell_path}: units")
    t = block.get("translate")
    return (None if t is None else [float(x) * scale for x in t],
            [(str(a), float(d)) for a, d in block.get("rotate_deg", [])])


def _mesh_files(cell_path: str | os.PathLike[str], n: int) -> list[str | None]:
    """The ``file`` of each mesh entry of a YAML cell file (None when not a file mesh)."""
    import yaml

    try:
        doc = yaml.safe_load(Path(os.fspath(cell_path)).read_text(encoding="utf-8")) or {}
    except (OSError, yaml.YAMLError, UnicodeDecodeError):
        return [None] * n
    items = doc.get("meshes", []) if isinstance(doc, dict) else []
    files = [str(m.get("file")) if isinstance(m, dict) and m.get("file") else None for m in items]
    return (files + [None] * n)[:n]


def step_cell(step_path: str | os.PathLike[str], features_path: str | os.PathLike[str],
              cell_path: str | os.PathLike[str], *, tol_linear_mm: float | None = None,
              translate_mm: Any = None, rotate_deg: float = 0.0, rotate: Any = (),
              keep_cell_features: bool = False, keep_cell_part: bool = False,
              said: list[str] | None = None) -> Cell:
    """STEP part + features (CSV/YAML/QIF) + cell file (YAML) → a validated Cell.

    The cell file gives the kinematics, the sensor, the tooling spheres and the fixture
    meshes (what of its own part is kept is said in ``said``: see :func:`_cell_part`); the
    part is tessellated and placed on the table by one placement (:func:`placement_matrix`)
    that moves its meshes, the features' points and normals and their nominals together.
    QIF features are derived and checked against the part (lrplan.visibility.onpart); a derived
    feature with no hit pattern on the part, and every characteristic, datum and frame the
    QIF has that lrplan cannot carry, are listed in ``cell.left_out``. Every file read is
    listed in ``cell.inputs``.
    """
    from lrplan import importers
    from lrplan.assembly.inputs import cell_inputs
    from lrplan.model.cell import transform_nominal, validate_cell
    from lrplan.visibility.onpart import leave_out_features, surface_of

    cell: Cell = importers.read_cell(cell_path, validate=False)
    inputs = [*cell_inputs(cell), str(features_path)]
    notes = _cell_part(cell, cell_path, keep_cell_features, keep_cell_part)
    if translate_mm is None and not rotate and not rotate_deg:  # the cell file's placement block
        translate_mm, rotate = _cell_placement(cell_path)
        if translate_mm is not None or rotate:
            notes.append(f"placed the part by the cell file's placement: rotate {list(rotate)}, "
                         f"translate {translate_mm}")
    m = placement_matrix(translate_mm, rotate, rotate_deg)
    part = read_meshes(step_path, tol_linear_mm=tol_linear_mm)
    off: list[str] = []
    if str(features_path).lower().endswith(".qif"):
        from lrplan.importers import qif

        # QIF nominals are in the part frame: derive and check them on the part before placement
        report = qif.read_report(features_path, surface=surface_of(part))
        features = [f for f in report.features if f.name not in report.off_surface or not f.derived]
        off = [f.name for f in report.features if f.name in report.off_surface and f.derived]
        cell.characteristics = list(cell.characteristics) + report.characteristics
        cell.datums = list(cell.datums) + report.datums
        cell.datum_frames = list(cell.datum_frames) + report.datum_frames
        cell.left_out += [_left_out_item(d) for d in report.dropped]
        name = report.features[0].source.file if report.features else Path(features_path).name
        cell.qif_sources.append((name, report.qpid, report.id_max))
        cell.left_out += [("feature", f"{tag} id={i}",
                           report.skip_reasons.get(i, "lrplan does not measure this feature type"))
                          for i, tag in report.skipped_ids.items()]
    else:
        features = importers.read_features(features_path)
    for mesh in part:
        mesh.vertices_mm, mesh.faces = transform_mesh_4x4(mesh.vertices_mm, mesh.faces, m)
    for f in features:
        f.points_mm = np.asarray(f.points_mm) @ m[:3, :3].T + m[:3, 3]
        f.normals = np.asarray(f.normals) @ m[:3, :3].T
        if f.nominal is not None:
            f.nominal = transform_nominal(f.nominal, m[:3, :3], m[:3, 3])
    cell.meshes = list(cell.meshes) + part
    cell.features = list(cell.features) + features
    for name in off:
        cell.left_out.append(("feature", name, "no hit pattern of its measurement strategy lies on the part"))
    if off:
        leave_out_features(cell, off)
    cell.source = str(step_path)
    cell.inputs = inputs
    if said is not None:
        said.extend(notes)
    for line in notes:
        log.info("%s: %s", cell_path, line)
    return validate_cell(cell)


def _left_out_item(text: str) -> tuple[str, str, str]:
    """A QIF report's "what: why" as (what, id, reason)."""
    what, _, why = text.partition(": ")
    kind = what.split(" ", 1)[0] if what else "item"
    if what.startswith("datum reference frame"):
        kind = "datum reference frame"
    return kind, what.removeprefix(kind).strip(), why


def step_inputs(step_path: str | os.PathLike[str], features_path: str | os.PathLike[str],
                cell_path: str | os.PathLike[str]) -> list[str]:
    """The files :func:`step_cell` reads (the cell file is read to list the ones it names)."""
    from lrplan import importers
    from lrplan.assembly.inputs import cell_inputs

    partial: Cell = importers.read_cell(cell_path, validate=False)
    return [str(step_path), str(features_path), *cell_inputs(partial)]


register_format(Format("step", (".step", ".stp"), read_meshes=read_meshes))
