"""The objects of a USD stage: :func:`triangulate` (numpy fan triangulation), :class:`Objects`
(one mesh, tooling sphere or feature prim into the cell frame) and :func:`collect` (the
traversal: obstacles, tooling spheres, features, unique names).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable
from dataclasses import fields
from typing import Any

import numpy as np
from lrplan.errors import CellError, FormatError
from lrplan.files.usdschema import (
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
    applied_schemas,
    is_feature_prim,
    stage_prims,
)
from lrplan.model.build import sphere_problem
from lrplan.model.cell import (
    FEATURE_KINDS,
    NOMINAL_SHAPES,
    NOMINAL_TYPES,
    Feature,
    FeatureSource,
    FloatArray,
    IntArray,
    MeshPart,
    Nominal,
    ToolingSphere,
    nominal_from_fields,
    source_file,
)
from lrplan.model.geometry import transform_mesh

from .attributes import Attributes, StageFrame

logger = logging.getLogger(__name__)


def triangulate(counts: Any, indices: Any, *, holes: Any = None, left_handed: bool = False) -> IntArray:
    """Fan-triangulate polygon faces: (T, 3) vertex indices, triangles (v0, vk, vk+1).

    ``counts`` are the face vertex counts, ``indices`` the flat face vertex indices,
    ``holes`` face indices to drop. Faces with fewer than 3 vertices give no triangle.
    ``left_handed`` reverses the winding. Vectorised over all faces.
    """
    c = np.asarray(counts, dtype=np.int64).reshape(-1)
    idx = np.asarray(indices, dtype=np.int64).reshape(-1)
    start = np.cumsum(c) - c
    n_tri = np.maximum(c - 2, 0)
    if holes is not None and np.size(holes):
        n_tri = n_tri.copy()
        n_tri[np.asarray(holes, dtype=np.int64).reshape(-1)] = 0
    total = int(n_tri.sum())
    if total == 0:
        return np.zeros((0, 3), dtype=np.int64)
    first = np.repeat(start, n_tri)
    # k = 1 .. c-2 within each face
    tri_start = np.cumsum(n_tri) - n_tri
    k = np.arange(total, dtype=np.int64) - np.repeat(tri_start, n_tri) + 1
    tris = np.empty((total, 3), dtype=np.int64)
    tris[:, 0] = idx[first]
    if left_handed:
        tris[:, 1] = idx[first + k + 1]
        tris[:, 2] = idx[first + k]
    else:
        tris[:, 1] = idx[first + k]
        tris[:, 2] = idx[first + k + 1]
    return tris


class Objects:
    """Reads one mesh, tooling sphere or feature prim into the cell frame."""

    def __init__(self, attrs: Attributes, include_invisible: bool = False,
                 include_purposes: Iterable[str] = ("default", "render")) -> None:
        from pxr import UsdGeom, Vt

        self.attrs = attrs
        self.UsdGeom, self.Vt = UsdGeom, Vt
        self.include_invisible = include_invisible
        self.include_purposes = {str(p) for p in include_purposes}
        self.xf = UsdGeom.XformCache(attrs.time)
        self.cache: dict[Any, tuple[FloatArray, IntArray]] = {}  # instance prototypes
        self.feature_budgets_mm: dict[str, float] = {}  # feature name → its own U95 budget (mm)

    def world(self, prim: Any) -> FloatArray:
        m = np.array(self.xf.GetLocalToWorldTransform(prim), dtype=np.float64)
        if not np.all(np.isfinite(m)):
            raise self.attrs.fail(prim, None, "has a non-finite transform")
        return m

    def obstacle_included(self, prim: Any) -> bool:
        img = self.UsdGeom.Imageable(prim)
        invisible = img.ComputeVisibility(self.attrs.time) == self.UsdGeom.Tokens.invisible
        if invisible and not self.include_invisible:
            return False
        return str(img.ComputePurpose()) in self.include_purposes

    def mesh(self, prim: Any, frame: StageFrame, rotating: bool) -> MeshPart:
        key = prim.GetPrimInPrototype().GetPath() if prim.IsInstanceProxy() else None
        if key is not None and key in self.cache:
            local, tris = self.cache[key]
        else:
            local, tris = self.mesh_local(prim)
            if key is not None:
                self.cache[key] = (local, tris)
        lin, t, exact = frame.affine(self.world(prim))
        vertices, tris = (local, tris) if exact else transform_mesh(local, tris, lin.T, t)
        name_meta = prim.GetMetadata("displayName")
        name = str(name_meta) if isinstance(name_meta, str) and name_meta else str(prim.GetPath())
        return MeshPart(name=name, vertices_mm=np.ascontiguousarray(vertices), faces=tris,
                        rotating=rotating)

    def mesh_local(self, prim: Any) -> tuple[FloatArray, IntArray]:
        """Vertices (stage units, local) and triangles of one UsdGeom.Mesh."""
        a = self.attrs
        pts = a.array(prim, "points", (-1, 3), "point3f[] points", required=True)
        assert pts is not None
        exact = a.array(prim, MESH_POINTS_DOUBLE, (-1, 3), "point3d[]") if prim.HasAttribute(
            MESH_POINTS_DOUBLE) else None
        if exact is not None and exact.shape == pts.shape and np.array_equal(
                exact.astype(np.float32), pts.astype(np.float32)):
            pts = exact
        counts = a.int_array(prim, "faceVertexCounts", required=True)
        indices = a.int_array(prim, "faceVertexIndices", required=True)
        ok, reason = self.UsdGeom.Mesh.ValidateTopology(
            self.Vt.IntArray.FromNumpy(indices.astype(np.int32)),
            self.Vt.IntArray.FromNumpy(counts.astype(np.int32)), len(pts))
        if not ok:
            raise a.fail(prim, "faceVertexIndices", f"invalid mesh topology: {reason}")
        holes = a.int_array(prim, "holeIndices", required=False)
        if holes.size and (holes.min() < 0 or holes.max() >= len(counts)):
            raise a.fail(prim, "holeIndices", f"face index out of range [0, {len(counts)})")
        orientation = a.text(prim, "orientation", "rightHanded")
        if orientation not in ("rightHanded", "leftHanded"):
            raise a.fail(prim, "orientation", f"must be rightHanded or leftHanded, got {orientation!r}")
        tris = triangulate(counts, indices, holes=holes, left_handed=orientation == "leftHanded")
        return pts, tris

    def sphere(self, prim: Any, frame: StageFrame) -> ToolingSphere:
        lin, t, exact = frame.affine(self.world(prim))
        radius_local = self.attrs.number(prim, "radius", 1.0)
        if not prim.GetAttribute("radius").HasAuthoredValue():
            logger.warning("%s: radius not authored, using USD's fallback 1 stage unit",
                           self.attrs.where(prim))
        if exact:
            scale = 1.0
        else:
            rows = np.linalg.norm(lin, axis=1)
            gram = lin @ lin.T
            scale = float(rows.mean())
            if scale <= 0 or not np.allclose(gram, np.eye(3) * scale**2, rtol=1e-9, atol=1e-12 * scale**2):
                raise self.attrs.fail(prim, None, "tooling sphere has a non-uniform scale or shear",
                                      hint="scale tooling spheres uniformly or set their radius instead")
        name = self.attrs.text(prim, SPHERE_NAME, "") or prim.GetName()
        return ToolingSphere(name=name, center_mm=np.array(t, dtype=np.float64),
                             radius_mm=float(radius_local) * scale)

    def feature(self, prim: Any, frame: StageFrame) -> Feature:
        a = self.attrs
        name = a.text(prim, FEATURE_NAME, "") or prim.GetName()
        kind = a.text(prim, FEATURE_TYPE, "surface_point")
        if kind not in FEATURE_KINDS:
            raise a.fail(prim, FEATURE_TYPE, f"unknown feature type {kind!r}",
                         hint=f"use one of {', '.join(FEATURE_KINDS)}")
        pts = a.array(prim, FEATURE_POINTS, (-1, 3), "point3d[]", required=True)
        nrm = a.array(prim, FEATURE_NORMALS, (-1, 3), "vector3d[]", required=True)
        assert pts is not None and nrm is not None
        if len(pts) == 0:
            raise a.fail(prim, FEATURE_POINTS, "is empty", hint="give at least one point")
        if nrm.shape != pts.shape:
            raise a.fail(prim, FEATURE_NORMALS, f"has {len(nrm)} normals for {len(pts)} points")
        if np.any(np.linalg.norm(nrm, axis=1) < 1e-12):
            raise a.fail(prim, FEATURE_NORMALS, "contains a zero normal",
                         hint="give the outward surface normal")
        delta = a.number(prim, FEATURE_MAX_INCIDENCE, 45.0)
        budget = a.number(prim, FEATURE_BUDGET, math.nan)
        if not math.isnan(budget):
            if budget <= 0:
                raise a.fail(prim, FEATURE_BUDGET, f"must be > 0 (a U95 in stage units), got {budget!r}",
                             hint="give the feature's largest allowed U95, or leave it unauthored")
            self.feature_budgets_mm[name] = frame.length(float(budget))
        lin, t, exact = frame.affine(self.world(prim))
        if not exact:
            if abs(np.linalg.det(lin)) < 1e-300:
                raise a.fail(prim, None, "the feature's transform is singular")
            pts = pts @ lin + t
            nrm = _unit_rows(nrm @ np.linalg.inv(lin).T)
        return Feature(name=name, kind=kind, points_mm=pts, normals=nrm, max_incidence_deg=float(delta),
                       nominal=self.nominal(prim, lin, t, exact), source=self.feature_source(prim),
                       derived=a.flag(prim, FEATURE_DERIVED, False))

    def nominal(self, prim: Any, lin: FloatArray, t: FloatArray, exact: bool) -> Nominal | None:
        """The feature's nominal geometry in the cell frame, or None when no shape is authored."""
        a = self.attrs
        shape = a.text(prim, FEATURE_NOMINAL_SHAPE, "")
        if not shape:
            return None
        if shape not in NOMINAL_TYPES:
            raise a.fail(prim, FEATURE_NOMINAL_SHAPE, f"unknown nominal shape {shape!r}",
                         hint=f"use one of {', '.join(NOMINAL_SHAPES)}")
        values: dict[str, object] = {"shape": shape}
        for f in fields(NOMINAL_TYPES[shape]):
            name, how = NOMINAL_ATTRIBUTES[f.name]
            value = self._nominal_value(prim, name, how, lin, t, exact)
            if value is not None:
                values[f.name] = value
        try:
            return nominal_from_fields(values, where=a.where(prim, FEATURE_NOMINAL_SHAPE))
        except CellError as exc:
            raise FormatError(str(exc)) from None

    def _nominal_value(self, prim: Any, name: str, how: str, lin: FloatArray, t: FloatArray,
                       exact: bool) -> object:
        a = self.attrs
        if how == "flag":
            return None if a.authored(prim, name) is None else a.flag(prim, name, True)
        if how == "length":
            value = a.number(prim, name, math.nan)
            return None if math.isnan(value) else float(value) * (1.0 if exact else self._scale(prim, lin))
        if how == "angle":  # degrees: no unit, no scale; a mirroring transform would turn an arc's sense
            value = a.number(prim, name, math.nan)
            if not math.isnan(value) and not exact and float(np.linalg.det(lin)) < 0:
                raise a.fail(prim, name, "a cylindrical segment under a mirroring transform",
                             hint="place the part with a rotation, not a reflection")
            return None if math.isnan(value) else float(value)
        shape = (-1, 3) if how == "points" else (3,)
        arr = a.array(prim, name, shape, "point3d[]" if how == "points" else f"a {how} (3 numbers)")
        if arr is None or exact:
            return arr
        if how in ("point", "points"):
            return arr @ lin + t
        mapped = arr @ np.linalg.inv(lin).T if how == "normal" else arr @ lin
        return _unit_rows(mapped.reshape(1, 3))[0]

    def _scale(self, prim: Any, lin: FloatArray) -> float:
        rows = np.linalg.norm(lin, axis=1)
        scale = float(rows.mean())
        if scale <= 0 or not np.allclose(lin @ lin.T, np.eye(3) * scale**2, rtol=1e-9, atol=1e-12 * scale**2):
            raise self.attrs.fail(prim, None, "a feature with nominal sizes has a non-uniform scale or shear",
                                  hint="scale features uniformly")
        return scale

    def feature_source(self, prim: Any) -> FeatureSource:
        """Where the feature came from: the authored inspection:source:*, else this prim."""
        a = self.attrs
        names = (FEATURE_SOURCE_FILE, FEATURE_SOURCE_ID, FEATURE_SOURCE_FORMAT)
        authored = [a.text(prim, n, "") for n in names]
        if any(authored):
            return FeatureSource(file=authored[0], id=authored[1], format=authored[2])
        stage_file = "" if a.source.startswith("anon:") else source_file(a.source)
        return FeatureSource(file=stage_file, id=str(prim.GetPath()), format="usd")


def _unit_rows(v: FloatArray) -> FloatArray:
    return np.asarray(v / np.linalg.norm(v, axis=1)[:, None], dtype=np.float64)


def _is_sphere_marked(prim: Any, applied: list[str]) -> bool:
    return SPHERE_API in applied or prim.HasAttribute(SPHERE_NAME)


def _mesh_sphere(objects: Objects, prim: Any, frame: StageFrame) -> ToolingSphere:
    """A tooling sphere from a Mesh prim carrying the sphere API (DCC exporters write spheres as
    meshes): the least-squares sphere through its points, checked against them."""
    m = objects.mesh(prim, frame, True)
    centre, radius, problem = sphere_problem(m.vertices_mm, m.faces)  # a UV or ico sphere fits
    where = objects.attrs.where(prim)
    if problem is not None:
        raise FormatError(f"this Mesh carries {SPHERE_API} but is not a sphere: {problem}", where=where,
                          hint=f"apply {SPHERE_API} to a UsdGeom.Sphere or to a sphere mesh, or remove it")
    logger.info("%s: tooling sphere fitted to the mesh: centre %s mm, radius %.4f mm",
                where, np.round(centre, 3).tolist(), radius)
    name = objects.attrs.text(prim, SPHERE_NAME, "") or prim.GetName()
    return ToolingSphere(name=name, center_mm=centre, radius_mm=radius)


def _check_unique(kind: str, named: list[tuple[str, str]], attribute: str, source: str) -> None:
    """Two prims that give the same name: a FormatError naming both and the attribute to set."""
    seen: dict[str, str] = {}
    for name, path in named:
        if name in seen:
            raise FormatError(f"{kind} prims {seen[name]} and {path} both give the name {name!r}",
                              where=source,
                              hint=f"set {attribute} on one of them to a unique name (a {kind}'s name is "
                                   f"its {attribute}, else its prim name)")
        seen[name] = path


def collect(stage: Any, objects: Objects, frame: StageFrame, turntable: Any | None) -> tuple[
        list[MeshPart], list[ToolingSphere], list[Feature]]:
    """Meshes (rotating below ``turntable``, or all when None), tooling spheres and features.

    A Mesh carrying the sphere API is a tooling sphere (fitted, not an obstacle); the sphere
    API on any other non-Sphere prim is an error naming it.
    """
    UsdGeom = objects.UsdGeom
    meshes: list[MeshPart] = []
    spheres: list[ToolingSphere] = []
    features: list[Feature] = []
    ignored: list[str] = []
    sphere_paths: list[tuple[str, str]] = []
    feature_paths: list[tuple[str, str]] = []
    for prim in stage_prims(stage):
        applied = applied_schemas(prim)
        if is_feature_prim(prim):
            features.append(objects.feature(prim, frame))
            feature_paths.append((features[-1].name, str(prim.GetPath())))
        sphere_marked = _is_sphere_marked(prim, applied)
        if sphere_marked:
            if turntable is not None and not prim.GetPath().HasPrefix(turntable):
                logger.warning("%s: tooling sphere is not below the turntable prim; it is "
                               "taken as fixed to the table anyway", objects.attrs.where(prim))
            if prim.IsA(UsdGeom.Sphere):
                spheres.append(objects.sphere(prim, frame))
            elif prim.IsA(UsdGeom.Mesh):
                spheres.append(_mesh_sphere(objects, prim, frame))
            else:
                kind = prim.GetTypeName() or "typeless"
                raise objects.attrs.fail(prim, None, f"{SPHERE_API} is on a {kind} prim, which has no "
                                         "sphere to measure",
                                         hint=f"apply {SPHERE_API} to a UsdGeom.Sphere or to a sphere Mesh")
            sphere_paths.append((spheres[-1].name, str(prim.GetPath())))
        elif prim.IsA(UsdGeom.Mesh):
            if objects.obstacle_included(prim):
                rotating = turntable is None or prim.GetPath().HasPrefix(turntable)
                meshes.append(objects.mesh(prim, frame, rotating))
        elif prim.IsA(UsdGeom.Gprim) or prim.IsA(UsdGeom.PointInstancer):
            ignored.append(str(prim.GetPath()))
    _check_unique("tooling sphere", sphere_paths, SPHERE_NAME, objects.attrs.source)
    _check_unique("feature", feature_paths, FEATURE_NAME, objects.attrs.source)
    if ignored:
        logger.warning("%s: %d prims that are not meshes are ignored as obstacles (e.g. %s); "
                       "convert them to UsdGeom.Mesh", objects.attrs.source, len(ignored),
                       ", ".join(ignored[:3]))
    return meshes, spheres, features
