"""A triangle mesh for the on-part test, and its first-hit rays through embreex, without trimesh.

:class:`MeshSurface` holds what :mod:`.onpart` reads of a mesh (triangles, face normals,
face areas) and :meth:`MeshSurface.first_hits` casts rays to their first triangle. Both
compute what trimesh's ``Trimesh`` and its embreex ray intersector
(``mesh.ray.intersects_location(..., multiple_hits=False)``) compute, the same numpy
operations in the same order, so the on-part test gives bit-identical distances and
angles (``tests/test_placement.py`` checks it against trimesh): importing trimesh costs a
command ~0.6 s (it imports scipy.spatial and more), this module only numpy and embreex.

The intersector, as trimesh's: the vertices are shifted to their minimum corner and scaled
by 100 / (the diagonal of the referenced vertices' box), cast in float32 on an embreex scene
of default flags, and each hit's location is the ray's intersection with its triangle's
plane in float64 (rays nearly parallel to that plane, |d·n| ≤ 1e-5, are dropped).

A probe's rays are short (the on-part test keeps hits within 2 mm): on a mesh of
``LOCAL_MIN_FACES`` or more triangles, :meth:`MeshSurface.first_hits` with a ``reach``
builds its scene on the triangles whose boxes come near the rays' segments only (the same
float32 vertices, the same factor: the same intersections), not on all of them. The
industrial example's skin panel (717k triangles) takes ~0.22 s to build whole; its 1,687
targets come near ~4 % of it (:meth:`MeshSurface.faces_near`, one grid pass over the triangles).
"""

from __future__ import annotations

from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..arrays import FloatArray

#: the probe's Embree build quality: RTC_BUILD_QUALITY_MEDIUM, embreex's default (what
#: trimesh's intersector gets). LOW (a Morton build) builds the industrial example's skin
#: panel (717k triangles) 2.4 × faster, with the same hits on its 1,687 targets, but on a
#: FreeCAD-tessellated part (tests/test_hosts.py, the picked faces) it gave a face's target
#: another first hit: that feature went unreached. Tried on 2026-12-22 and dropped.
PROBE_BUILD_QUALITY = 1
#: a mesh of this many triangles or more is probed on the triangles near the rays only
#: (:meth:`MeshSurface.first_hits` with ``reach``); a smaller one on one scene of them all,
#: built once
LOCAL_MIN_FACES = 50_000
#: the local scene's grid: at most this many cells (a cell a byte)
LOCAL_MAX_CELLS = 1 << 24
#: trimesh's zero (``trimesh.util.TOL_ZERO``): shorter vectors are not unitized
TOL_ZERO = float(np.finfo(np.float64).resolution * 100)


def _unitize(vectors: FloatArray) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Unit rows and the mask of rows longer than TOL_ZERO (trimesh's ``util.unitize``)."""
    norm = np.sqrt(np.dot(vectors * vectors, [1.0] * vectors.shape[1]))
    valid = norm > TOL_ZERO
    norm[valid] **= -1
    return vectors * norm.reshape((-1, 1)), valid


def _row_dot(a: FloatArray, b: FloatArray) -> FloatArray:
    out: FloatArray = np.dot(a * b, [1.0] * a.shape[1])
    return out


class MeshSurface:
    """One triangle mesh (vertices (V, 3) mm, faces (F, 3)) with trimesh's derived arrays."""

    def __init__(self, vertices: FloatArray, faces: NDArray[np.int64]) -> None:
        self.vertices = np.asarray(vertices, dtype=np.float64)
        self.faces = np.asarray(faces, dtype=np.int64)
        self._scene: Any = None
        self._buffers: tuple[Any, ...] = ()

    @cached_property
    def triangles(self) -> FloatArray:
        out: FloatArray = self.vertices[self.faces]
        return out

    @cached_property
    def triangles_cross(self) -> FloatArray:
        v = self.triangles[:, 1:, :] - self.triangles[:, :2, :]
        out: FloatArray = np.cross(v[:, 0], v[:, 1])
        return out

    @cached_property
    def face_normals(self) -> FloatArray:
        """Unit normals (F, 3); zero for a degenerate face."""
        if not len(self.faces):
            return np.zeros((0, 3))
        unit, valid = _unitize(self.triangles_cross)
        if valid.all():
            return unit
        padded = np.zeros((len(self.faces), 3))
        padded[valid] = unit[valid]
        return padded

    def normals_of(self, tris: NDArray[np.int64]) -> FloatArray:
        """The unit normals (k, 3) of the faces ``tris``: rows of :attr:`face_normals`, bit for
        bit (the same row-wise operations), without computing every face's (the on-part probe
        reads a few thousand of a mesh's 700k)."""
        if "face_normals" in self.__dict__:
            out: FloatArray = self.face_normals[tris]
            return out
        if not len(tris):
            return np.zeros((0, 3))
        tri = self.vertices[self.faces[tris]]
        v = tri[:, 1:, :] - tri[:, :2, :]
        unit, valid = _unitize(np.cross(v[:, 0], v[:, 1]))
        unit[~valid] = 0.0
        return unit

    @cached_property
    def area_faces(self) -> FloatArray:
        out: FloatArray = np.sqrt((self.triangles_cross**2).sum(axis=1)) / 2.0
        return out

    @cached_property
    def _boxes(self) -> tuple[NDArray[np.float32], NDArray[np.float32], FloatArray, FloatArray]:
        """(each triangle's largest box extent (F,), its box centre by axis (3, F), float32;
        the referenced vertices' box: lo (3,), hi (3,)), mm (an axis at a time: no (F, 3, 3)
        array)."""
        extent = np.zeros(len(self.faces), dtype=np.float32)
        centre = np.empty((3, len(self.faces)), dtype=np.float32)
        lo, hi = np.zeros(3), np.zeros(3)
        corners = [np.ascontiguousarray(self.faces[:, k]) for k in range(3)]
        for axis in range(3):
            x = np.ascontiguousarray(self.vertices[:, axis])
            a, b, c = (x[k] for k in corners)
            low, high = np.minimum(np.minimum(a, b), c), np.maximum(np.maximum(a, b), c)
            np.maximum(extent, high - low, out=extent, casting="unsafe")
            centre[axis] = (low + high) / 2
            if len(low):
                lo[axis], hi[axis] = low.min(), high.max()
        return extent, centre, lo, hi

    @cached_property
    def scale(self) -> float:
        """The diagonal of the referenced vertices' box (1.0 when there is none)."""
        if not len(self.faces):
            return 1.0
        _, _, lo, hi = self._boxes
        scale = float((np.ptp(np.array([lo, hi]), axis=0) ** 2).sum() ** 0.5)
        return 1.0 if scale < TOL_ZERO else scale

    def faces_near(self, origins: FloatArray, directions: FloatArray, reach: float) -> NDArray[np.int64]:
        """The triangles (sorted indices) whose boxes may meet a segment origin → origin +
        reach · direction (unit directions): every one that does, and some beside them.

        A grid over the triangles' box centres: e is the 99.9th percentile of their largest
        box extent; a triangle of extent up to e is taken when its centre lies in a cell
        that the box of a segment, grown by e / 2 on each side, reaches (a box of extent up
        to e that meets the segment's has its centre there); a larger one is always taken.
        One gather a triangle; at most ``LOCAL_MAX_CELLS`` cells."""
        extent, centre, lo, hi = self._boxes
        if not len(extent) or not len(origins):
            return np.zeros(0, dtype=np.int64)
        sample = extent[::max(1, len(extent) // 10_000)]     # any e is right: a cheap estimate
        e = float(np.quantile(sample, 0.999))
        grow = e * (0.5 + 1e-6) + 1e-6 * self.scale + 1e-9   # float32 centres and hits: a margin
        ends = origins + reach * directions
        qlo, qhi = np.minimum(origins, ends) - grow, np.maximum(origins, ends) + grow
        base = np.minimum(lo, qlo.min(axis=0))
        span = np.maximum(hi, qhi.max(axis=0)) - base
        size = float((qhi - qlo).max()) / 3                # each grown box: ≤ 4 cells an axis
        size = max(size, (float(np.prod(span + size)) / LOCAL_MAX_CELLS) ** (1 / 3))
        # one monotone map from mm to cells for the boxes and the centres (the margin covers
        # its rounding): truncation of a non-negative product, not a slower floor division
        inv = 1.0 / size
        dims = (span * inv).astype(np.int64) + 1
        cell_lo = ((qlo - base) * inv).astype(np.int64)
        cell_hi = np.minimum(((qhi - base) * inv).astype(np.int64), dims - 1)
        width = int((cell_hi - cell_lo).max()) + 1
        steps = np.array(np.meshgrid(*[np.arange(width)] * 3, indexing="ij")).reshape(3, -1).T
        cells = (cell_lo[:, None, :] + steps[None, :, :]).reshape(-1, 3)
        cells = cells[(cells <= np.repeat(cell_hi, len(steps), axis=0)).all(axis=1)]
        grid = np.zeros(int(np.prod(dims)), dtype=bool)
        grid[(cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]] = True
        key = np.zeros(len(extent), dtype=np.int64)
        for axis in range(3):
            at = ((centre[axis] - np.float32(base[axis])) * np.float32(inv)).astype(np.int64)
            key = key * dims[axis] + np.clip(at, 0, dims[axis] - 1)
        near = grid[key] | (extent > e)
        return np.flatnonzero(near).astype(np.int64)

    def _scaled(self) -> tuple[FloatArray, float]:
        """(origin, factor): the shift and scale of trimesh's intersector."""
        return self.vertices.min(axis=0), 100.0 / self.scale

    def _new_scene(self, faces: NDArray[np.int64]) -> tuple[Any, ...]:
        """(embreex scene, origin, factor, device, buffers) on ``faces`` (rows of the mesh's
        faces, their vertices the mesh's own), shifted and scaled as trimesh does."""
        from embreex import rtcore, rtcore_scene

        from .raycast import _embree_c

        origin, factor = self._scaled()
        scaled = ((self.vertices - origin) * factor).astype(np.float32)
        device = rtcore.EmbreeDevice()
        scene = rtcore_scene.EmbreeScene(device)
        lib = _embree_c()
        handles = lib.handles(scene, device) if lib is not None else None
        buffers: tuple[Any, ...] = ()
        if handles is not None and lib is not None:
            buffer = np.zeros(3 * len(scaled) + 4, np.float32)   # Embree reads 16 bytes a vertex
            buffer[:3 * len(scaled)] = scaled.reshape(-1)
            index = np.ascontiguousarray(faces, dtype=np.uint32)
            lib.build(handles[0], handles[1], buffer, len(scaled), index, PROBE_BUILD_QUALITY)
            scene.is_committed = 1
            buffers = (buffer, index)  # kept alive with the scene: Embree reads them
        else:
            from embreex.mesh_construction import TriangleMesh

            TriangleMesh(scene=scene, vertices=scaled, indices=faces.astype(np.int32))
        return scene, origin, factor, device, buffers

    def _embree(self) -> tuple[Any, FloatArray, float]:
        """(embreex scene, origin, factor) on every triangle, built once: the mesh shifted and
        scaled as trimesh does, in float32, on a scene of default flags (build quality
        PROBE_BUILD_QUALITY). Its buffers are shared with Embree through ctypes
        (:class:`~.raycast._EmbreeC`: embreex's own copy takes ~0.55 s CPU for 700k
        triangles), else copied by embreex."""
        if self._scene is None:
            scene, origin, factor, device, self._buffers = self._new_scene(self.faces)
            self._scene = (scene, origin, factor, device)
        return self._scene[:3]

    def first_hits(self, origins: FloatArray, directions: FloatArray, reach: float | None = None
                   ) -> tuple[FloatArray, NDArray[np.int64], NDArray[np.int64]]:
        """(locations (m, 3), ray index (m,), triangle index (m,)) of each ray's first hit.

        ``reach`` (mm): the caller keeps hits within it only; on a mesh of
        ``LOCAL_MIN_FACES`` triangles or more the rays are cast on the triangles near their
        first ``reach`` mm (:meth:`faces_near`), so a hit farther along may be missing."""
        o = np.array(origins, dtype=np.float64)
        d, _ = _unitize(np.array(directions, dtype=np.float64))
        subset: NDArray[np.int64] | None = None
        if reach is not None and len(self.faces) >= LOCAL_MIN_FACES:
            subset = self.faces_near(o, d, reach)
            local = self._new_scene(self.faces[subset])
            scene, origin, factor = local[:3]
        else:
            scene, origin, factor = self._embree()
        query = scene.run(((o - origin) * factor).astype(np.float32), d.astype(np.float32))
        rays = np.flatnonzero(query != -1)
        tris = np.asarray(query[rays], dtype=np.int64)
        if subset is not None:
            tris = subset[tris]
        normals = self.normals_of(tris)
        along = _row_dot(d[rays], normals)
        valid = np.abs(along) > 1e-5
        corner = self.vertices[self.faces[tris, 0]]
        distance = np.divide(_row_dot(corner - o[rays], normals)[valid], along[valid])
        locations = d[rays][valid] * distance.reshape((-1, 1))
        locations += o[rays][valid]
        return locations, rays[valid], tris[valid]
