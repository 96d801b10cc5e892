"""USD stages (.usd/.usda/.usdc/.usdz) → :class:`~lrplan.model.cell.Cell`.

Every visible ``UsdGeom.Mesh`` (instance proxies included) is an obstacle, triangulated
with numpy (fan per face, Hydra's convention); geometry below the prim targeted by the
cell prim's ``inspection:turntable`` relationship rotates with the table, the rest is
static. ``UsdGeom.Sphere`` prims carrying ``LrToolingSphereAPI`` are tooling spheres,
prims carrying ``LrInspectionFeatureAPI`` are features, and the cell prim's
``LrInspectionCellAPI`` describes turntable, track and sensor. The stage at its default
time depicts θ = 0, so world space is the table frame. Everything is converted to the
cell frame (the cell prim's local space), Z-up, millimetres, in the units the author
meant (:func:`lrplan.files.usdschema.resolve_units`: never USD's cm/Y-up fallbacks).
Attributes are read by name, so a stage carrying them without the schema plugin
registered (or without ``apiSchemas``) imports the same way.

The parts, each tested alone: :mod:`.attributes` (:class:`Attributes`, typed attribute
access with the errors; :class:`StageFrame`, stage → cell frame), :mod:`.objects`
(:class:`Objects`, one mesh, sphere or feature; :func:`collect`, the traversal) and
:mod:`.settings` (:class:`CellSettings`, the cell API). This package opens the stage and
offers the readers (:func:`read_cell`, :func:`read_meshes`, :func:`read_features`).
The writer of cells is :mod:`lrplan.exporters.usdcell`.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from lrplan.errors import FormatError
from lrplan.files import usdfile
from lrplan.files.usdschema import (
    CELL_API,
    TURNTABLE_REL,
    USD_EXTENSIONS,
    StageUnits,
    check_composition,
    find_cell_prim,
    resolve_units,
    source_files,
)
from lrplan.importers import Format, register_format
from lrplan.model.cell import (
    REQUIREMENTS_ATTR,
    Cell,
    Feature,
    FloatArray,
    MeshPart,
    left_out_from_json,
    qif_sources_from_json,
    requirements_from_json,
    validate_cell,
)

from .attributes import _Y_UP_TO_Z_UP as _Y_UP_TO_Z_UP
from .attributes import Attributes as Attributes
from .attributes import StageFrame as StageFrame
from .attributes import _is_identity as _is_identity
from .attributes import _type_name as _type_name
from .objects import Objects as Objects
from .objects import _check_unique as _check_unique
from .objects import _is_sphere_marked as _is_sphere_marked
from .objects import _mesh_sphere as _mesh_sphere
from .objects import _unit_rows as _unit_rows
from .objects import collect as collect
from .objects import triangulate as triangulate
from .settings import CellSettings as CellSettings
from .settings import turntable_path as turntable_path

logger = logging.getLogger(__name__)


def _open(path_or_stage: Any) -> tuple[Any, str]:
    from pxr import Usd

    if isinstance(path_or_stage, Usd.Stage):
        layer = path_or_stage.GetRootLayer()
        return path_or_stage, str(layer.realPath or layer.identifier)
    path = Path(os.fspath(path_or_stage))
    if not path.is_file():
        raise FormatError("file not found", where=str(path))
    if not path.name.lower().endswith(USD_EXTENSIONS):
        raise FormatError("not a USD file name", where=str(path),
                          hint=f"use one of {', '.join(USD_EXTENSIONS)}")
    return usdfile.open_stage(path), str(path)


def _name(path_or_stage: Any) -> str:
    """The file name of a path or an open stage's root layer, for messages."""
    if isinstance(path_or_stage, str | os.PathLike):
        return str(path_or_stage)
    layer = path_or_stage.GetRootLayer()
    return str(layer.realPath or layer.identifier)


def _check_not_empty(stage: Any, source: str) -> None:
    if not list(stage.GetPseudoRoot().GetChildren()):
        raise FormatError("the USD stage is empty (no prims)", where=source,
                          hint="export the cell with its geometry, spheres and features")


def _keep_unit_normals(cell: Cell, before: list[FloatArray]) -> None:
    """Undo validate_cell's renormalisation of normals that were already unit (bit-exact I/O)."""
    for f, n0 in zip(cell.features, before, strict=True):
        n0 = np.asarray(n0, dtype=np.float64)
        if n0.shape == f.normals.shape:
            unit = np.abs(np.linalg.norm(n0, axis=1) - 1.0) < 1e-12
            if np.any(unit):
                f.normals = np.where(unit[:, None], n0, f.normals)


def validated(cell: Cell) -> Cell:
    """validate_cell, keeping unit normals bit-exact (what a round trip needs)."""
    before = [np.array(f.normals, dtype=np.float64, copy=True) for f in cell.features]
    validate_cell(cell)
    _keep_unit_normals(cell, before)
    return cell


def reader_errors() -> tuple[type[BaseException], ...]:
    """USD's own exception type (Tf.ErrorException), for wrapping into FormatError."""
    from pxr import Tf

    return (Tf.ErrorException,)


@dataclass
class _Opened:
    stage: Any
    source: str
    attrs: Attributes
    root: Any | None
    frame: StageFrame


def _prepare(path_or_stage: Any, *, need_cell: bool, units: StageUnits | None,
             meters_per_unit: float | None = None) -> _Opened:
    """Open, check composition and emptiness, find the cell prim, resolve units and frame."""
    stage, source = _open(path_or_stage)
    check_composition(stage, source)
    _check_not_empty(stage, source)
    attrs = Attributes(source)
    root = find_cell_prim(stage, source)
    if root is None and need_cell:
        raise FormatError(f"no prim carries {CELL_API} (turntable, track and sensor of the cell)",
                          where=source,
                          hint=f"apply {CELL_API} to the default prim and set its "
                               f"'{TURNTABLE_REL}' relationship to the rotating prim")
    resolved = resolve_units(stage, root, source, override=units, meters_per_unit=meters_per_unit)
    cell_to_world = None
    if root is not None:
        cell_to_world = Objects(attrs).world(root)
        if abs(np.linalg.det(cell_to_world[:3, :3])) < 1e-300:
            raise attrs.fail(root, None, "the cell prim's transform is singular")
    return _Opened(stage, source, attrs, root, StageFrame.of(resolved, cell_to_world))


# --------------------------------------------------------------------------- public readers


def read_cell(path_or_stage: Any, *, include_invisible: bool = False,
              include_purposes: Iterable[str] = ("default", "render"),
              units: StageUnits | None = None) -> Cell:
    """Read a cell from a USD file (.usd/.usda/.usdc/.usdz) or an open ``Usd.Stage``.

    Lengths are converted to mm, Y-up stages to Z-up, in the units the cell prim declares
    or the stage authors consistently (``units`` overrides both; see
    :func:`lrplan.files.usdschema.resolve_units`). Invisible prims and purposes not in
    ``include_purposes`` are not obstacles unless asked. ``Cell.inputs`` lists
    every file the stage reads (its layers, references and payloads).
    """
    try:
        o = _prepare(path_or_stage, need_cell=True, units=units)
        assert o.root is not None
        turntable = turntable_path(o.attrs, o.stage, o.root)
        reader = CellSettings(o.attrs, o.root, o.frame)
        settings = reader.settings()
        objects = Objects(o.attrs, include_invisible, include_purposes)
        meshes, spheres, features = collect(o.stage, objects, o.frame, turntable)
    except reader_errors() as exc:
        raise FormatError(f"USD error while reading: {usdfile.tf_message(exc)}",
                          where=_name(path_or_stage)) from None
    meshes.sort(key=lambda m: not m.rotating)  # stable: rotating first, as written
    cell = Cell(features=features, spheres=spheres, meshes=meshes, source=o.source, **settings)
    cell.registration = reader.registration([sp.name for sp in spheres])
    cell.budget.feature_max_uncertainty_mm = dict(objects.feature_budgets_mm)
    cell.inputs = source_files(o.stage)
    requirements = o.root.GetAttribute(REQUIREMENTS_ATTR)
    if requirements and requirements.HasAuthoredValue():  # characteristics, datums, frames
        cell.characteristics, cell.datums, cell.datum_frames = requirements_from_json(
            str(requirements.Get()), f"{o.source}: {o.root.GetPath()}.{REQUIREMENTS_ATTR}")
        cell.left_out = left_out_from_json(str(requirements.Get()))
        cell.qif_sources = qif_sources_from_json(str(requirements.Get()))
    logger.info("%s: %d features, %d spheres, %d meshes (%d triangles)", o.source, len(features),
                len(spheres), len(meshes), cell.n_triangles)
    return validated(cell)


def read_meshes(path_or_stage: Any, *, include_invisible: bool = False,
                include_purposes: Iterable[str] = ("default", "render"),
                units: str | StageUnits | None = None, scale: float | None = None) -> list[MeshPart]:
    """Triangle meshes of a USD stage in mm (cell frame when the stage has a cell prim).

    Meshes are rotating unless a cell prim's turntable relationship says otherwise.
    ``units`` (a StageUnits, or a length unit name such as "mm" with the up axis from the
    stage) or ``scale`` (mm per stage unit) override the stage's units.
    """
    from lrplan.importers.mesh import unit_scale_mm

    stage_units = units if isinstance(units, StageUnits) else None
    mm = scale if scale is not None else (unit_scale_mm(units, str(path_or_stage))
                                          if isinstance(units, str) else None)
    try:
        o = _prepare(path_or_stage, need_cell=False, units=stage_units,
                     meters_per_unit=None if mm is None else mm / 1000.0)
        turntable = turntable_path(o.attrs, o.stage, o.root) if o.root is not None else None
        meshes, _, _ = collect(o.stage, Objects(o.attrs, include_invisible, include_purposes),
                               o.frame, turntable)
    except reader_errors() as exc:
        raise FormatError(f"USD error while reading: {usdfile.tf_message(exc)}",
                          where=_name(path_or_stage)) from None
    return meshes


def read_features(path_or_stage: Any, *, units: StageUnits | None = None) -> list[Feature]:
    """Features (prims with LrInspectionFeatureAPI or inspection:points) in mm, table frame."""
    try:
        o = _prepare(path_or_stage, need_cell=False, units=units)
        _, _, features = collect(o.stage, Objects(o.attrs, False, ()), o.frame, None)
    except reader_errors() as exc:
        raise FormatError(f"USD error while reading: {usdfile.tf_message(exc)}",
                          where=_name(path_or_stage)) from None
    return features


def input_files(path_or_stage: Any) -> list[str]:
    """Every file a USD cell reads (root layer, sublayers, references, payloads), absolute."""
    stage, _ = _open(path_or_stage)
    return source_files(stage)


register_format(Format("usd", USD_EXTENSIONS, read_cell=read_cell, read_meshes=read_meshes,
                       read_features=read_features))

__all__ = ["Attributes", "CellSettings", "Objects", "StageFrame", "collect", "input_files", "read_cell",
           "read_features", "read_meshes", "triangulate", "turntable_path", "validated"]
