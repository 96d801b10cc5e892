"""Mesh geometry helpers shared by the importers (one home for each idea)."""

from __future__ import annotations

import numpy as np

from ..arrays import FloatArray, IntArray


def transform_mesh(vertices: FloatArray, faces: IntArray, linear: FloatArray,
                   translation: FloatArray) -> tuple[FloatArray, IntArray]:
    """Vertices mapped by ``p' = linear @ p + translation`` (column vectors), and the faces.

    A mirroring map (det(linear) < 0) turns outward normals inward unless the winding is
    reversed too, so the faces come back reversed then; otherwise they are returned as
    given (not copied).
    """
    lin = np.asarray(linear, dtype=np.float64).reshape(3, 3)
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3) @ lin.T + np.asarray(
        translation, dtype=np.float64).reshape(3)
    f = np.asarray(faces)
    if np.linalg.det(lin) < 0:
        f = np.ascontiguousarray(f[:, ::-1])
    return v, f


def transform_mesh_4x4(vertices: FloatArray, faces: IntArray,
                       matrix: FloatArray) -> tuple[FloatArray, IntArray]:
    """:func:`transform_mesh` with a 4×4 homogeneous matrix (column vectors, affine)."""
    m = np.asarray(matrix, dtype=np.float64).reshape(4, 4)
    return transform_mesh(vertices, faces, m[:3, :3], m[:3, 3])


def open_boundary(vertices_mm: FloatArray, faces: IntArray) -> tuple[int, float]:
    """The edges of a triangle mesh that only one triangle uses, and their total length
    (mm), after merging vertices that coincide to 1e-6 mm: (0, 0.0) for a closed surface.

    Zero-length edges (the degenerate slivers a tessellator leaves along seams) are not
    counted: a real gap, such as a CAD face that failed to tessellate, has a length.
    """
    v = np.asarray(vertices_mm, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(f) == 0:
        return 0, 0.0
    merged, inverse = np.unique(np.round(v, 6), axis=0, return_inverse=True)
    tri = inverse.reshape(-1)[f]
    edges = np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1)
    unique, count = np.unique(edges, axis=0, return_counts=True)
    once = unique[count == 1]
    length = np.linalg.norm(merged[once[:, 0]] - merged[once[:, 1]], axis=1)
    return int(np.count_nonzero(length > 0.0)), float(length.sum())
