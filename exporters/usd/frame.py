"""Names and frames of the plan layer: valid prim names, where the plan scope goes, the cell
frame (mm, Z up) → stage mapping (:class:`_Frame`, the inverse of the USD importer's), the
table frame at θ = 0, and the stage's own feature and tooling-sphere prims by name.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np
from lrplan.arrays import FloatArray
from lrplan.assembly.program import Program
from lrplan.files.usdschema import (
    FEATURE_API,
    FEATURE_MARKERS,
    FEATURE_NAME,
    PLAN_SCOPE,
    SPHERE_API,
    SPHERE_NAME,
    StageUnits,
    applied_schemas,
    find_cell_prim,
    has_authored,
    resolve_units,
    stage_prims,
)
from lrplan.model.kinematics import rotation_matrices

DEFAULT_ROOT = "Cell"


def prim_name(name: str) -> str:
    """A valid USD prim name for ``name`` (UTF-8 identifiers kept, other characters → '_')."""
    from pxr import Sdf

    if name and Sdf.Path.IsValidIdentifier(name):
        return name
    chars = [c if Sdf.Path.IsValidIdentifier("a" + c) else "_" for c in name]
    out = "".join(chars) or "_"
    return out if Sdf.Path.IsValidIdentifier(out) else "_" + out


def _unique_names(names: Iterable[str]) -> list[str]:
    seen: set[str] = set()
    out = []
    for n in names:
        base = prim_name(n)
        cand, k = base, 2
        while cand in seen:
            cand, k = f"{base}_{k}", k + 1
        seen.add(cand)
        out.append(cand)
    return out


def station_prim_name(index: int) -> str:
    return f"Station_{index:03d}"


# the importer's Y-up → Z-up rotation (row vectors: p_cell = p_world @ _Y_UP_TO_Z_UP)
_Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def _stage_name(stage: Any) -> str:
    layer = stage.GetRootLayer()
    return str(layer.realPath or layer.identifier)


def cell_root_prim(stage: Any) -> Any:
    """The prim whose local space is the cell frame, as the USD importer finds it.

    The cell prim (:func:`lrplan.files.usdschema.find_cell_prim`), else the default prim;
    None: the stage's world is the cell frame.
    """
    found = find_cell_prim(stage, _stage_name(stage))
    if found is not None:
        return found
    default = stage.GetDefaultPrim()
    return default if default else None


class _Frame:
    """Cell frame (mm, Z up) → stage world (stage units, stage up axis), row vectors.

    The inverse of the USD importer's mapping: p_cell = (p_world · W⁻¹) · U · mm-per-unit,
    with W the cell prim's local-to-world matrix and U the up-axis rotation. ``matrix``
    (4×4) maps [p_mm, 1] to the stage; it is stored on the plan scope.
    """

    def __init__(self, matrix: FloatArray):
        self.matrix = np.asarray(matrix, dtype=np.float64)
        self.length_scale = float(np.abs(np.linalg.det(self.matrix[:3, :3])) ** (1.0 / 3.0))

    @classmethod
    def of_stage(cls, stage: Any, units: StageUnits | None = None) -> _Frame:
        """The frame of ``stage`` in ``units`` (default: as the importer resolves them)."""
        from pxr import Usd, UsdGeom

        root = cell_root_prim(stage)
        units = resolve_units(stage, root, _stage_name(stage), override=units)
        scale = 0.001 / units.meters_per_unit  # stage units per mm
        up = _Y_UP_TO_Z_UP if units.up_axis == "Y" else np.eye(3)
        world = np.eye(4) if root is None else np.array(
            UsdGeom.XformCache(Usd.TimeCode.Default()).GetLocalToWorldTransform(root), dtype=np.float64)
        m = np.eye(4)
        m[:3, :3] = scale * (up.T @ world[:3, :3])
        m[3, :3] = world[3, :3]
        return cls(m)

    def points(self, p_mm: FloatArray) -> FloatArray:
        p = np.asarray(p_mm, dtype=np.float64).reshape(-1, 3)
        return p @ self.matrix[:3, :3] + self.matrix[3, :3]

    def under(self, parent_to_world: FloatArray) -> _Frame:
        """Cell frame → the local space of a prim whose local-to-world is ``parent_to_world``
        (what its children author: no ``!resetXformStack!``, which some importers ignore)."""
        return _Frame(self.matrix @ np.linalg.inv(np.asarray(parent_to_world, dtype=np.float64)))

    def length(self, mm: float) -> float:
        return float(mm) * self.length_scale


def _to_table_frame(program: Program, p_cell: FloatArray, theta_deg: float) -> FloatArray:
    """Cell-frame points at table angle θ back into the table frame (θ = 0)."""
    c = np.asarray(program.cell.table_axis_point_mm, dtype=np.float64)
    r = rotation_matrices(np.array([theta_deg]), np.asarray(program.cell.table_axis_direction))[0]
    return c + (np.asarray(p_cell, dtype=np.float64).reshape(-1, 3) - c) @ r  # rows: Rᵀ(p − c)


def _target_name(prim: Any, key: str) -> str:
    """The target's name as the USD importer reads it: ``key`` when authored, else the prim name."""
    attr = prim.GetAttribute(key)
    v = attr.Get() if attr and attr.HasAuthoredValue() else None
    return v if isinstance(v, str) and v else str(prim.GetName())


def find_target_prims(stage: Any) -> tuple[dict[str, Any], dict[str, Any]]:
    """Feature and tooling-sphere prims of the stage by name: ({feature: path}, {sphere: path}).

    A feature prim carries the LrInspectionFeatureAPI schema or authored
    ``inspection:points``/``normals``/``maxIncidenceDeg``; a sphere prim is a UsdGeom.Sphere,
    preferably with the LrToolingSphereAPI schema or ``inspection:sphereName``. Names as the
    importer reads them: ``inspection:name`` / ``inspection:sphereName``, else the prim name.
    """
    from pxr import UsdGeom

    features: dict[str, Any] = {}
    spheres: dict[str, Any] = {}
    plain_spheres: dict[str, Any] = {}
    for prim in stage_prims(stage, instance_proxies=False):  # lrplan's own plan prims left out
        applied = applied_schemas(prim)
        if SPHERE_API in applied or has_authored(prim, SPHERE_NAME):
            spheres.setdefault(_target_name(prim, SPHERE_NAME), prim.GetPath())
        elif prim.IsA(UsdGeom.Sphere):
            plain_spheres.setdefault(prim.GetName(), prim.GetPath())
        elif FEATURE_API in applied or any(has_authored(prim, a) for a in FEATURE_MARKERS):
            features.setdefault(_target_name(prim, FEATURE_NAME), prim.GetPath())
    return features, {**plain_spheres, **spheres}


def plan_scope_path(stage: Any) -> Any:
    """Where the plan goes: ``<defaultPrim>/InspectionPlan``, or ``/Cell/InspectionPlan``."""
    from pxr import Sdf

    dp = stage.GetDefaultPrim()
    parent = dp.GetPath() if dp else Sdf.Path.absoluteRootPath.AppendChild(DEFAULT_ROOT)
    return parent.AppendChild(PLAN_SCOPE)
