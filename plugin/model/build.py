"""Building a cell in memory from a host's arrays: meshes, tooling spheres, features.

What a DCC/CAD host (Blender, FreeCAD, a script over a CAD kernel) has are arrays: vertex
and face arrays of its objects, sphere centres or sphere meshes, picked points with their
normals, or a feature's nominal geometry. These functions turn them into the cell's
dataclasses, checked, in millimetres:

    cell = lrplan.Cell.from_arrays(
        meshes=[lrplan.build.mesh("part", verts, faces), lrplan.build.mesh("column", v, f, rotating=False)],
        spheres=[lrplan.build.sphere("TS1", (400, 0, 80), 19.05),
                 lrplan.build.sphere_from_points("TS2", sphere_mesh_vertices)],
        features=[lrplan.build.feature("P1", [[0, 0, 100]], [[0, 0, 1]]),
                  lrplan.build.feature("H1", nominal=CircleNominal(...))],   # points derived
        track=lrplan.Track(origin_mm=np.array([3000.0, 0, 0])))

Units: every function takes ``mm_per_unit`` (1 for a millimetre scene, 1000 for metres),
applied to lengths and positions, never to directions. ``transform`` (4×4, column vectors
as a host's object matrix, in the host's units) places local coordinates; a feature moves
with its nominal (:func:`transform_feature`), so a feature placed by a host still says
what it is.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..arrays import FloatArray, IntArray
from ..errors import CellError
from .cell import (
    Cell,
    Feature,
    FeatureSource,
    MeshPart,
    Nominal,
    Sampling,
    Sensor,
    ToolingSphere,
    Track,
    Turntable,
    transform_nominal,
)

#: points of a sphere mesh must lie on the fitted sphere within this share of the radius
SPHERE_FIT_TOLERANCE = 0.005


def _affine(transform: ArrayLike | None, mm_per_unit: float) -> tuple[FloatArray, FloatArray]:
    """(rotation-and-scale 3×3 acting on column vectors, translation mm) of a host's 4×4 matrix."""
    if not (math.isfinite(mm_per_unit) and mm_per_unit > 0):
        raise CellError(f"mm_per_unit must be a positive number, got {mm_per_unit!r}",
                        hint="1 for millimetres, 1000 for metres, 25.4 for inches")
    if transform is None:
        return np.eye(3) * mm_per_unit, np.zeros(3)
    m = np.asarray(transform, dtype=np.float64)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise CellError("transform must be a finite 4×4 matrix (column vectors, as an object's matrix)")
    return m[:3, :3] * mm_per_unit, m[:3, 3] * mm_per_unit


def _rows(values: ArrayLike, what: str) -> FloatArray:
    a = np.asarray(values, dtype=np.float64)
    if a.size == 0:
        return np.zeros((0, 3))
    if a.ndim == 1 and a.size == 3:
        a = a[None]
    if a.ndim != 2 or a.shape[1] != 3:
        raise CellError(f"expected (n, 3) coordinates, got shape {a.shape}", where=what)
    return a


def _faces(faces: ArrayLike | Sequence[Sequence[int]], where: str) -> IntArray:
    """Triangles (F, 3) from triangles or from polygons (a list of index lists, fan-triangulated)."""
    try:
        arr = np.asarray(faces, dtype=np.int64)
    except (ValueError, TypeError):  # ragged: polygons of several sizes
        arr = None
    if arr is not None and arr.ndim == 2 and arr.shape[1] == 3:
        return arr
    if arr is not None and arr.size == 0:
        return np.zeros((0, 3), dtype=np.int64)
    polys = [np.asarray(p, dtype=np.int64).reshape(-1) for p in faces]  # type: ignore[union-attr]
    counts = np.array([len(p) for p in polys], dtype=np.int64)
    if np.any(counts < 3):
        raise CellError("a face has fewer than 3 vertices", where=where)
    flat = np.concatenate(polys)
    start = np.repeat(np.cumsum(counts) - counts, counts - 2)
    k = np.arange(int((counts - 2).sum())) - np.repeat(np.cumsum(counts - 2) - (counts - 2), counts - 2)
    return np.stack([flat[start], flat[start + k + 1], flat[start + k + 2]], axis=1)


def mesh(name: str, vertices: ArrayLike, faces: ArrayLike | Sequence[Sequence[int]], *, rotating: bool = True,
         transform: ArrayLike | None = None, mm_per_unit: float = 1.0) -> MeshPart:
    """A mesh from vertex (V, 3) and face arrays (triangles (F, 3), or polygons as index lists).

    ``rotating``: on the turntable (the part, the fixture; table frame) or static (cell frame).
    """
    lin, t = _affine(transform, mm_per_unit)
    v = _rows(vertices, f"mesh {name!r}") @ lin.T + t
    return MeshPart(name=name, vertices_mm=np.ascontiguousarray(v), faces=_faces(faces, f"mesh {name!r}"),
                    rotating=rotating)


def sphere(name: str, centre: ArrayLike, radius: float, *, transform: ArrayLike | None = None,
           mm_per_unit: float = 1.0) -> ToolingSphere:
    """A tooling sphere by centre and radius (host units, placed by ``transform``)."""
    lin, t = _affine(transform, mm_per_unit)
    scale = float(abs(np.linalg.det(lin)) ** (1.0 / 3.0))
    c = _rows(centre, f"tooling sphere {name!r}")[0] @ lin.T + t
    return ToolingSphere(name=name, center_mm=c, radius_mm=float(radius) * scale)


def fit_sphere(points: ArrayLike) -> tuple[FloatArray, float, float]:
    """Least-squares sphere through points (n, 3): (centre, radius, largest |distance − radius|).

    The algebraic fit |p|² = 2 c·p + (r² − |c|²), one linear solve; fewer than 4 distinct
    points, or points in one plane, give an infinite deviation.
    """
    p = np.unique(np.asarray(points, dtype=np.float64).reshape(-1, 3), axis=0)
    if len(p) < 4:
        return np.zeros(3), 0.0, math.inf
    origin = p.mean(axis=0)
    q = p - origin
    a = np.hstack([2.0 * q, np.ones((len(q), 1))])
    sol, _res, rank, _sv = np.linalg.lstsq(a, np.einsum("ij,ij->i", q, q), rcond=None)
    if rank < 4:
        return np.zeros(3), 0.0, math.inf
    c = sol[:3]
    r2 = float(sol[3] + c @ c)
    if not r2 > 0:
        return np.zeros(3), 0.0, math.inf
    r = math.sqrt(r2)
    dev = float(np.abs(np.linalg.norm(q - c, axis=1) - r).max())
    return c + origin, r, dev


#: a sphere mesh's face centroids lie within this share of the radius inside the sphere (a 16-segment
#: UV sphere: 2 %, an icosahedron: 20 %, a cube, whose corners lie on a sphere: 42 %)
SPHERE_FACE_TOLERANCE = 0.1


def sphere_problem(vertices_mm: FloatArray, faces: IntArray | None, tolerance: float = SPHERE_FIT_TOLERANCE
                   ) -> tuple[FloatArray, float, str | None]:
    """(centre, radius, what is wrong or None) of the sphere fitted to a mesh: its vertices within
    ``tolerance`` × radius of it and, with ``faces``, its face centroids within
    :data:`SPHERE_FACE_TOLERANCE` × radius (a cube's corners alone lie on a sphere)."""
    centre, radius, dev = fit_sphere(vertices_mm)
    if not math.isfinite(dev) or radius <= 0:
        return centre, radius, "too few distinct points, or all in one plane"
    if dev > tolerance * radius:
        return centre, radius, (f"its points are up to {dev:.3g} mm off the best-fitting sphere (radius "
                                f"{radius:.4g} mm; tolerance {tolerance:.1%} of the radius)")
    if faces is not None and len(faces):
        v = np.asarray(vertices_mm, dtype=np.float64).reshape(-1, 3)
        g = v[np.asarray(faces, dtype=np.int64)].mean(axis=1)
        inside = float((radius - np.linalg.norm(g - centre, axis=1)).max())
        if inside > SPHERE_FACE_TOLERANCE * radius:
            return centre, radius, (f"its faces are up to {inside:.3g} mm inside the sphere through its "
                                    f"points (radius {radius:.4g} mm; a sphere mesh's are within "
                                    f"{SPHERE_FACE_TOLERANCE:.0%})")
    return centre, radius, None


def sphere_from_points(name: str, points: ArrayLike, *,
                       faces: ArrayLike | Sequence[Sequence[int]] | None = None,
                       transform: ArrayLike | None = None, mm_per_unit: float = 1.0,
                       tolerance: float = SPHERE_FIT_TOLERANCE) -> ToolingSphere:
    """A tooling sphere fitted to a sphere mesh's vertices (a DCC's UV or ico sphere, or a cap of
    one; with its ``faces`` they are checked too); a CellError naming it when it is not a sphere."""
    lin, t = _affine(transform, mm_per_unit)
    where = f"tooling sphere {name!r}"
    p = _rows(points, where) @ lin.T + t
    centre, radius, problem = sphere_problem(p, None if faces is None else _faces(faces, where), tolerance)
    if problem is not None:
        raise CellError(f"is not a sphere: {problem}", where=where,
                        hint="mark a sphere mesh (a UV or ico sphere) as the tooling sphere, or give its "
                             "centre and radius")
    return ToolingSphere(name=name, center_mm=centre, radius_mm=radius)


def _similarity(lin: FloatArray, where: str) -> tuple[FloatArray, float]:
    """(rotation, scale) of a linear map that is a uniform scale times a rotation, else a CellError."""
    u, sv, vt = np.linalg.svd(lin)
    if not np.allclose(sv, sv[0], rtol=1e-9) or np.linalg.det(u @ vt) < 0:
        raise CellError("a feature's nominal cannot take a non-uniform scale, a shear or a mirror",
                        where=where, hint="scale the object uniformly")
    return u @ vt, float(sv[0])


def feature(name: str, points: ArrayLike | None = None, normals: ArrayLike | None = None, *,
            kind: str | None = None, max_incidence_deg: float = 45.0, nominal: Nominal | None = None,
            transform: ArrayLike | None = None, mm_per_unit: float = 1.0,
            source: FeatureSource | None = None) -> Feature:
    """A feature from measured points and outward normals, or from its ``nominal`` alone (the
    points then follow lrplan.model.nominals' rule); all in host units, placed by ``transform``.

    ``kind``: one of lrplan.model.cell.FEATURE_KINDS; default "surface_point" for one point,
    the nominal's kind for a nominal; several points without a kind is an error (a hole's
    rim or a plane's points are measured differently). The nominal moves with the points.
    """
    from .nominals import derive_points

    where = f"feature {name!r}"
    lin, t = _affine(transform, mm_per_unit)
    moved = transform is not None or mm_per_unit != 1.0
    nominal_mm = nominal
    if nominal is not None and moved:
        rot, scale = _similarity(lin, where)
        nominal_mm = transform_nominal(nominal, rot, t, scale)
    if points is None:
        if nominal_mm is None:
            raise CellError("needs points and normals, or a nominal", where=where)
        derived_kind, p, n = derive_points(nominal_mm)
        kind = kind or derived_kind
    else:
        if normals is None:
            raise CellError("has points but no normals", where=where, hint="give the outward surface normals")
        p, n = _rows(points, where), _rows(normals, where)
        if kind is None and len(p) != 1:
            raise CellError(f"has {len(p)} points but no kind", where=where,
                            hint="give kind= (hole, plane, slot, cylinder, ...) for a multi-point feature")
        kind = kind or "surface_point"
        if moved:
            p = p @ lin.T + t
            n = n @ np.linalg.inv(lin)
            n = n / np.linalg.norm(n, axis=1, keepdims=True)
    # derived points are lrplan's: off the part the planner re-derives them on it (given ones are an error)
    return Feature(name=name, kind=kind, points_mm=p, normals=n, max_incidence_deg=float(max_incidence_deg),
                   nominal=nominal_mm, source=source or FeatureSource(), derived=points is None)


def transform_feature(feature: Feature, rotation: ArrayLike, translation_mm: ArrayLike,
                      scale: float = 1.0) -> Feature:
    """The feature after ``x → scale·R x + t`` (R a 3×3 rotation acting on column vectors, t in
    mm): its points, normals and nominal (lrplan.model.cell.transform_nominal) together, so a
    moved feature still says what it is."""
    r = np.asarray(rotation, dtype=np.float64)
    rot, s = _similarity(r, f"feature {feature.name!r}")
    t = np.asarray(translation_mm, dtype=np.float64).reshape(3)
    pts = scale * s * np.asarray(feature.points_mm, dtype=np.float64) @ rot.T + t
    nrm = np.asarray(feature.normals, dtype=np.float64) @ rot.T
    nominal = None if feature.nominal is None else transform_nominal(feature.nominal, rot, t, scale * s)
    return replace(feature, points_mm=pts, normals=nrm, nominal=nominal)


def from_arrays(*, meshes: Sequence[MeshPart], spheres: Sequence[ToolingSphere], features: Sequence[Feature],
                name: str = "cell", turntable: Turntable | None = None, track: Track | None = None,
                sensor: Sensor | None = None, n_s: int = 3, sampling: Sampling | None = None,
                **settings: Any) -> Cell:
    """A checked :class:`Cell` from meshes, spheres and features (the functions above) and the
    machine (defaults: :class:`Turntable`, :class:`Track`, :class:`Sensor`); ``settings`` are
    the other :class:`Cell` fields (home_z_mm, visibility, instrument, budget, characteristics …).

    Raises CellError naming the first offending item (lrplan.model.cell.validate_cell).
    """
    return Cell.from_arrays(meshes=list(meshes), spheres=list(spheres), features=list(features), name=name,
                            turntable=turntable, track=track, sensor=sensor, n_s=n_s, sampling=sampling,
                            **settings)

__all__ = ["SPHERE_FACE_TOLERANCE", "SPHERE_FIT_TOLERANCE", "sphere_problem",
           "feature", "fit_sphere", "from_arrays", "mesh", "sphere",
           "sphere_from_points", "transform_feature"]
