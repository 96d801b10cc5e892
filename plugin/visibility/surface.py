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
    def scale(self) -> float:
        """The diagonal of the referenced vertices' box (1.0 when there is none)."""
        used = np.zeros(len(self.vertices), dtype=bool)
        used[self.faces] = True
        if not used.any():
            return 1.0
        v = self.vertices[used]
        scale = float((np.ptp(np.array([v.min(axis=0), v.max(axis=0)]), axis=0) ** 2).sum() ** 0.5)
        return 1.0 if scale < TOL_ZERO else scale

    def _embree(self) -> tuple[Any, FloatArray, float]:
        """(embreex scene, origin, factor): the mesh shifted and scaled as trimesh does, in
        float32, on a scene of default flags (build quality PROBE_BUILD_QUALITY). Its buffers are shared
        with Embree through ctypes (:class:`~.raycast._EmbreeC`: embreex's own copy takes
        ~0.55 s CPU for 700k triangles), else copied by embreex."""
        if self._scene is None:
            from embreex import rtcore, rtcore_scene

            from .raycast import _embree_c

            origin = self.vertices.min(axis=0)
            factor = 100.0 / self.scale
            scaled = ((self.vertices - origin) * factor).astype(np.float32)
            device = rtcore.EmbreeDevice()
            scene = rtcore_scene.EmbreeScene(device)
            lib = _embree_c()
            handles = lib.handles(scene, device) if lib is not None else None
            if handles is not None and lib is not None:
                buffer = np.zeros(3 * len(scaled) + 4, np.float32)   # Embree reads 16 bytes a vertex
                buffer[:3 * len(scaled)] = scaled.reshape(-1)
                index = np.ascontiguousarray(self.faces, dtype=np.uint32)
                lib.build(handles[0], handles[1], buffer, len(scaled), index, PROBE_BUILD_QUALITY)
                scene.is_committed = 1
                self._buffers = (buffer, index)  # kept alive with the scene: Embree reads them
            else:
                from embreex.mesh_construction import TriangleMesh

                TriangleMesh(scene=scene, vertices=scaled, indices=self.faces.astype(np.int32))
            self._scene = (scene, origin, factor, device)
        return self._scene[:3]

    def first_hits(self, origins: FloatArray,
                   directions: FloatArray) -> tuple[FloatArray, NDArray[np.int64], NDArray[np.int64]]:
        """(locations (m, 3), ray index (m,), triangle index (m,)) of each ray's first hit."""
        o = np.array(origins, dtype=np.float64)
        d, _ = _unitize(np.array(directions, dtype=np.float64))
        scene, origin, factor = self._embree()
        query = scene.run(((o - origin) * factor).astype(np.float32), d.astype(np.float32))
        rays = np.flatnonzero(query != -1)
        tris = np.asarray(query[rays], dtype=np.int64)
        normals = self.normals_of(tris)
        along = _row_dot(d[rays], normals)
        valid = np.abs(along) > 1e-5
        corner = self.vertices[self.faces[tris, 0]]
        distance = np.divide(_row_dot(corner - o[rays], normals)[valid], along[valid])
        locations = d[rays][valid] * distance.reshape((-1, 1))
        locations += o[rays][valid]
        return locations, rays[valid], tris[valid]
