"""A :class:`~lrplan.model.cell.Cell` written as a USD stage: the inverse of :mod:`lrplan.importers.usd`.

/Cell carries LrInspectionCellAPI (and declares its units, ``inspection:metersPerUnit``
and ``inspection:upAxis``, so the cell keeps them when a host composes it into a stage
of other units); /Cell/Turntable holds the rotating meshes (Parts), the tooling spheres
and the features; /Cell/Static the static meshes. :func:`cell_stage` builds it in
memory, :func:`write_cell` writes it atomically.
"""

from __future__ import annotations

import copy
import logging
import math
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from lrplan.assembly.inputs import cell_inputs
from lrplan.errors import FormatError
from lrplan.files import usdschema
from lrplan.files.io import atomic_path
from lrplan.files.usdschema import (
    CELL_API,
    CELL_METERS_PER_UNIT,
    CELL_UP_AXIS,
    FEATURE_API,
    FEATURE_BUDGET,
    FEATURE_DERIVED,
    FEATURE_MAX_INCIDENCE,
    FEATURE_NAME,
    FEATURE_NOMINAL_SHAPE,
    FEATURE_NORMALS,
    FEATURE_POINTS,
    FEATURE_SOURCE_FILE,
    FEATURE_SOURCE_FORMAT,
    FEATURE_SOURCE_ID,
    FEATURE_TYPE,
    MESH_POINTS_DOUBLE,
    NOMINAL_ATTRIBUTES,
    SPHERE_API,
    SPHERE_NAME,
    TURNTABLE_REL,
)
from lrplan.model.cell import (
    REQUIREMENTS_ATTR,
    Cell,
    FeatureSource,
    FloatArray,
    nominal_fields,
    requirements_to_json,
)
from lrplan.model.settings import UNITS, written

logger = logging.getLogger(__name__)


Put = Callable[[Any, str, Any, Any], None]


def _identifier(name: str, used: set[str]) -> str:
    from pxr import Tf

    base = Tf.MakeValidIdentifier(name or "item")
    ident, i = base, 1
    while ident in used:
        i += 1
        ident = f"{base}_{i}"
    used.add(ident)
    return ident


class _Author:
    """Authoring helpers bound to one stage: schemas applied with or without the plugin."""

    def __init__(self, stage: Any, stage_units_per_mm: float) -> None:
        from pxr import Gf, Sdf, UsdGeom, Vt

        self.stage, self.k = stage, stage_units_per_mm
        self.Gf, self.Sdf, self.UsdGeom, self.Vt = Gf, Sdf, UsdGeom, Vt
        self.T = Sdf.ValueTypeNames
        self.with_schema = usdschema.schema_available()

    def apply(self, prim: Any, api: str) -> None:
        if self.with_schema:
            prim.ApplyAPI(api)
        else:
            prim.AddAppliedSchema(api)

    def put(self, prim: Any, name: str, tname: Any, value: Any) -> None:
        prim.CreateAttribute(name, tname, not self.with_schema).Set(value)

    def vec(self, a: FloatArray, scale: float = 1.0) -> Any:
        return self.Gf.Vec3d(*(float(x) * scale for x in np.asarray(a).reshape(3)))

    def vec3d_array(self, a: FloatArray) -> Any:
        rows = np.asarray(a, dtype=np.float64).reshape(-1, 3)
        return self.Vt.Vec3dArray.FromNumpy(np.ascontiguousarray(rows))


def _cell_api(au: _Author, root: Any, cell: Cell, meters_per_unit: float) -> None:
    """The cell prim's units, name and settings (from the settings table, lengths in stage units)."""
    put = au.put
    put(root, CELL_METERS_PER_UNIT, au.T.Double, float(meters_per_unit))
    root.CreateAttribute(CELL_UP_AXIS, au.T.Token, not au.with_schema, au.Sdf.VariabilityUniform).Set("Z")
    put(root, "inspection:cellName", au.T.String, cell.name)
    for s, value in written(cell):
        unit = UNITS[s.unit]
        scale = au.k if unit.scaled else 1.0
        put(root, s.usd, getattr(au.T, _VALUE_TYPES[unit.usd_type]),
            _usd_value(au, unit.usd_type, value, scale))


#: the settings table's USD types → Sdf.ValueTypeNames
_VALUE_TYPES = {"double": "Double", "int": "Int", "bool": "Bool", "point3d": "Point3d",
                "vector3d": "Vector3d", "matrix3d": "Matrix3d", "string": "String"}


def _usd_value(au: _Author, usd_type: str, value: Any, scale: float) -> Any:
    if usd_type == "string":
        return str(value)
    if usd_type == "bool":
        return bool(value)
    if usd_type == "int":
        return int(value)
    if usd_type in ("point3d", "vector3d"):
        return au.vec(value, scale)
    if usd_type == "matrix3d":
        return au.Gf.Matrix3d(*(float(x) for x in np.asarray(value).reshape(-1)))
    return float(value) * scale


def _meshes(au: _Author, cell: Cell) -> None:
    UsdGeom, Vt, stage = au.UsdGeom, au.Vt, au.stage
    parts = UsdGeom.Scope.Define(stage, "/Cell/Turntable/Parts").GetPath()
    static = UsdGeom.Xform.Define(stage, "/Cell/Static").GetPath()
    used: dict[Any, set[str]] = {parts: set(), static: set()}
    for m in cell.meshes:
        parent = parts if m.rotating else static
        mesh = UsdGeom.Mesh.Define(stage, parent.AppendChild(_identifier(m.name, used[parent])))
        v = np.asarray(m.vertices_mm, dtype=np.float64) * au.k
        faces = np.asarray(m.faces, dtype=np.int32)
        pts32 = Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(v, dtype=np.float32))
        mesh.CreatePointsAttr(pts32)
        mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 3, dtype=np.int32)))
        mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.ascontiguousarray(faces.reshape(-1))))
        mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        if len(v):
            mesh.CreateExtentAttr(UsdGeom.PointBased.ComputeExtent(pts32))
        mesh.GetPrim().CreateAttribute(MESH_POINTS_DOUBLE, au.T.Point3dArray, True).Set(au.vec3d_array(v))
        mesh.GetPrim().SetDisplayName(m.name)


def _spheres(au: _Author, cell: Cell) -> None:
    UsdGeom, Vt, Gf = au.UsdGeom, au.Vt, au.Gf
    spheres_path = UsdGeom.Scope.Define(au.stage, "/Cell/Turntable/Spheres").GetPath()
    used: set[str] = set()
    for s in cell.spheres:
        sph = UsdGeom.Sphere.Define(au.stage, spheres_path.AppendChild(_identifier(s.name, used)))
        r = float(s.radius_mm) * au.k
        sph.CreateRadiusAttr(r)
        sph.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(-r, -r, -r), Gf.Vec3f(r, r, r)]))
        sph.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble).Set(au.vec(s.center_mm, au.k))
        au.apply(sph.GetPrim(), SPHERE_API)
        au.put(sph.GetPrim(), SPHERE_NAME, au.T.String, s.name)


def _features(au: _Author, cell: Cell) -> None:
    T = au.T
    features_path = au.UsdGeom.Scope.Define(au.stage, "/Cell/Turntable/Features").GetPath()
    used: set[str] = set()
    for f in cell.features:
        path = features_path.AppendChild(_identifier(f.name, used))
        prim = au.UsdGeom.Scope.Define(au.stage, path).GetPrim()
        au.apply(prim, FEATURE_API)
        au.put(prim, FEATURE_NAME, T.String, f.name)
        prim.CreateAttribute(FEATURE_TYPE, T.Token, not au.with_schema, au.Sdf.VariabilityUniform).Set(f.kind)
        au.put(prim, FEATURE_POINTS, T.Point3dArray, au.vec3d_array(np.asarray(f.points_mm) * au.k))
        au.put(prim, FEATURE_NORMALS, T.Vector3dArray, au.vec3d_array(f.normals))
        au.put(prim, FEATURE_MAX_INCIDENCE, T.Double, float(f.max_incidence_deg))
        own = cell.budget.feature_max_uncertainty_mm.get(f.name)
        if own is not None:  # its own U95 budget, stage units
            au.put(prim, FEATURE_BUDGET, T.Double, float(own) * au.k)
        if f.nominal is not None:
            author_nominal(au, prim, nominal_fields(f.nominal))
            if f.derived:  # lrplan derived the points from the nominal: it may place them again
                au.put(prim, FEATURE_DERIVED, T.Bool, True)
        author_source(au, prim, f.source)


def author_nominal(au: _Author, prim: Any, values: Mapping[str, object]) -> None:
    """The inspection:nominal:* attributes of a nominal (:func:`lrplan.model.cell.nominal_fields`, mm)."""
    T = au.T
    prim.CreateAttribute(FEATURE_NOMINAL_SHAPE, T.Token, not au.with_schema,
                         au.Sdf.VariabilityUniform).Set(str(values["shape"]))
    for key, value in values.items():
        if key == "shape" or value is None:
            continue
        name, how = NOMINAL_ATTRIBUTES[key]
        if how == "flag":
            au.put(prim, name, T.Bool, bool(value))
        elif how == "length":
            au.put(prim, name, T.Double, float(value) * au.k)  # type: ignore[arg-type]
        elif how == "angle":
            au.put(prim, name, T.Double, float(value))  # type: ignore[arg-type]
        elif how == "points":
            au.put(prim, name, T.Point3dArray, au.vec3d_array(np.asarray(value) * au.k))
        elif how == "point":
            au.put(prim, name, T.Point3d, au.vec(np.asarray(value), au.k))
        else:
            au.put(prim, name, T.Vector3d, au.vec(np.asarray(value)))


def author_source(au: _Author, prim: Any, source: FeatureSource) -> None:
    """inspection:source:* when the feature has a source (unauthored means: this prim)."""
    if source.file or source.id or source.format:
        au.put(prim, FEATURE_SOURCE_FILE, au.T.String, source.file)
        au.put(prim, FEATURE_SOURCE_ID, au.T.String, source.id)
        au.put(prim, FEATURE_SOURCE_FORMAT, au.T.String, source.format)


def cell_stage(cell: Cell, *, meters_per_unit: float = 0.001) -> Any:
    """The cell as an in-memory Z-up ``Usd.Stage`` in stage units of ``meters_per_unit``."""
    from lrplan.importers.usd import validated
    from pxr import Usd, UsdGeom

    if not (isinstance(meters_per_unit, int | float) and math.isfinite(meters_per_unit)
            and meters_per_unit > 0):
        raise FormatError(f"meters_per_unit must be positive, got {meters_per_unit!r}")
    cell = validated(copy.deepcopy(cell))
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
    au = _Author(stage, 0.001 / meters_per_unit)  # stage units per mm
    root = UsdGeom.Xform.Define(stage, "/Cell").GetPrim()
    stage.SetDefaultPrim(root)
    table = UsdGeom.Xform.Define(stage, "/Cell/Turntable").GetPrim()
    au.apply(root, CELL_API)
    root.CreateRelationship(TURNTABLE_REL, not au.with_schema).SetTargets([table.GetPath()])
    _cell_api(au, root, cell, meters_per_unit)
    if cell.characteristics or cell.datums or cell.datum_frames or cell.left_out or cell.qif_sources:
        root.CreateAttribute(REQUIREMENTS_ATTR, au.T.String, True).Set(requirements_to_json(cell))
    _meshes(au, cell)
    _spheres(au, cell)
    _features(au, cell)
    return stage


def write_cell(cell: Cell, path: str | os.PathLike[str], *, meters_per_unit: float = 0.001) -> Path:
    """Write ``cell`` as a Z-up USD stage (.usda, .usdc or .usd); return the path.

    Lengths are written in stage units of ``meters_per_unit`` (default mm, exact round
    trip). Written atomically; refuses to overwrite any file the cell was read from.
    """
    target = Path(os.fspath(path))
    if not target.name.lower().endswith(usdschema.USD_WRITABLE_EXTENSIONS):
        raise FormatError("can write .usda, .usdc or .usd only", where=str(target))
    try:
        stage = cell_stage(cell, meters_per_unit=meters_per_unit)
    except FormatError as exc:
        if exc.where:
            raise
        raise FormatError(str(exc), where=str(target)) from None
    with atomic_path(target, cell_inputs(cell)) as tmp:
        if not stage.GetRootLayer().Export(str(tmp)):
            raise FormatError("USD could not write the stage", where=str(target))
    logger.info("wrote %s (%d meshes, %d spheres, %d features)", target, len(cell.meshes),
                len(cell.spheres), len(cell.features))
    return target


__all__ = ["cell_stage", "write_cell"]
