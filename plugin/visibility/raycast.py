"""Ray engines for occlusion queries: Embree (embreex) or plain numpy, one interface.

A caster is built once from a triangle mesh (vertices in mm, faces as vertex
indices) and answers batches of occlusion queries: ray r is blocked when it hits
any triangle at a distance t with t_min < t < max_distance[r] (mm).

Watertightness: Embree (even with its robust scene flag, which is set) and any
floating-point ray/triangle test can miss a ray that passes exactly through an edge
or vertex shared by two triangles (tests/test_visibility.py shows dozens of misses on
an icosphere). Both casters therefore intersect *dilated* triangles: each triangle
is scaled about its centroid so that its edges move outward, in its own plane, by at
least ``edge_margin_mm`` (default: ~96 float32 ulps of the scene's half-size, at least
1 µm; ~0.03 mm for a 5 m cell). A ray through a shared edge or vertex then lies well
inside a neighbouring triangle, so it is blocked; the price is that a ray grazing a
silhouette edge within the margin counts as blocked too (conservative).
``edge_margin_mm=0`` keeps the shared-vertex mesh as given. (Moving shared vertices
instead would not do: triangles that still share an edge never overlap across it.)

Embree scenes are built without copies: the dilated float32 triangles are handed to
Embree as shared buffers, and the BVH is committed through ctypes (which releases the
GIL, so a build in a background thread overlaps numpy work). embreex's own
TriangleMesh copies vertex by vertex under the GIL (~1.1 s for 730k triangles); it
remains the fallback when the library or the object layout is not the expected one.

Precision: Embree works in float32, so the scene and the rays are translated so
that ``centre`` (default: the bounding-box centre) is at the origin before casting;
:meth:`occluded_raw` takes rays already in that frame.

Hosts with their own Embree: a host process (Debian's Blender links the system Embree 3)
may already carry ``rtc*`` symbols in the global symbol scope. embreex's calls then bind
to that library, not to its own Embree 4, and the first scene crashes the process.
:func:`foreign_embree` detects it (a global ``rtcNewDevice`` that is not embreex's); the
"auto" and "embree" engines then cast in a child Python process (:class:`ChildCaster`,
engine "embree-child", the same Embree results), or, when no child can be started, fall
back to the numpy caster with a warning.
"""

from __future__ import annotations

import atexit
import ctypes
import ctypes.util
import json
import logging
import os
import pickle
import shutil
import subprocess
import sys
import threading
import time
import warnings
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from ..arrays import BoolArray, FloatArray
from ..errors import LrplanError

log = logging.getLogger(__name__)


ENGINES = ("auto", "embree", "numpy", "embree-child")
# Rays per Embree call: bounds the float32 copies (~40 bytes a ray).
EMBREE_CHUNK = 2_000_000


@runtime_checkable
class Caster(Protocol):
    """Occlusion queries against one fixed triangle scene (coordinates in mm)."""

    engine: str
    n_triangles: int
    edge_margin_mm: float
    centre: FloatArray  # the caster's own frame: scene coordinates minus this (mm)

    def occluded(self, origins: FloatArray, directions: FloatArray, max_distance: FloatArray,
                 *, t_min_mm: float = 0.0) -> BoolArray:
        """Blocked flags (R,) of rays origins (R,3) + t·directions (R,3, unit), t in (t_min, max)."""
        ...

    def occluded_raw(self, o32: NDArray[np.float32], d32: NDArray[np.float32],
                     t32: NDArray[np.float32], *, threads: int | None = None) -> BoolArray:
        """Like :meth:`occluded` for float32 rays already in the caster's frame, max ≥ 0.

        max = 0 is never blocked (marks a ray to skip); a negative max is not allowed
        (embreex reports such rays as blocked).
        """
        ...


def embree_available() -> bool:
    """True when the embreex package can be imported."""
    try:
        import embreex.rtcore_scene  # noqa: F401
    except ImportError:
        return False
    return True


def worker_threads() -> int:
    """Threads for Embree's ray batches: the CPU cores this process may use, at most
    ``LRPLAN_THREADS`` when that is set (lrplan's local cluster sets it in its worker
    processes: the workers share the cores, one each)."""
    try:
        cores = max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        cores = max(1, os.cpu_count() or 1)
    cap = os.environ.get("LRPLAN_THREADS", "").strip()
    return max(1, min(cores, int(cap))) if cap.isdigit() else cores


def default_edge_margin_mm(vertices: FloatArray) -> float:
    """Dilation margin (mm): 32 float32 ulps at 3× the scene's half-size, at least 0.001 mm."""
    if len(vertices) == 0:
        return 1e-3
    extent = 0.5 * float(np.max(np.ptp(vertices, axis=0)))
    # Rays start up to a few scene sizes away; 2**-18 ≈ 32 ulp of float32 at that scale.
    return max(1e-3, 3.0 * extent * 2.0**-18)


def dilated_triangles(vertices: FloatArray, faces: NDArray[np.int64], margin_mm: float,
                      dtype: type[np.floating[Any]] = np.float64,
                      out: NDArray[Any] | None = None) -> NDArray[Any]:
    """Triangles (F,3,3) scaled about their centroids so every edge moves out by ≥ margin (mm).

    Degenerate (zero-area) triangles are dropped. The displacement of a vertex is capped
    at 20 margins, so slivers get a smaller edge margin (they cannot be dilated fully
    without growing far beyond themselves). Computed in ``dtype`` (float32 for Embree).
    ``out``: a flat buffer of at least 9·F values of ``dtype`` to write the result into
    (the returned array is then a view of it). Each triangle is computed on its own
    (element-wise), so a triangle's result does not depend on the others given with it.
    """
    return dilated_soup(vertices, faces, margin_mm, dtype, out)[0]


def dilated_soup(vertices: FloatArray, faces: NDArray[np.int64], margin_mm: float,
                 dtype: type[np.floating[Any]] = np.float64,
                 out: NDArray[Any] | None = None) -> tuple[NDArray[Any], NDArray[np.bool_]]:
    """:func:`dilated_triangles` and which faces it kept ((F,) bool: not degenerate)."""
    vt = np.ascontiguousarray(np.asarray(vertices, dtype=dtype).reshape(-1, 3).T)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(f) == 0:
        return np.zeros((0, 3, 3), dtype=dtype), np.zeros(0, dtype=bool)
    # One pass per coordinate and corner over contiguous 1-D arrays (the (F,3,3) layout
    # with einsum was ~5× slower at 700k triangles).
    fc = [np.ascontiguousarray(f[:, k]) for k in range(3)]
    corner = [[np.take(vt[j], fc[k]) for j in range(3)] for k in range(3)]  # [corner][coord]
    a, b, c = corner
    ab = [b[j] - a[j] for j in range(3)]
    ac = [c[j] - a[j] for j in range(3)]
    nx = ab[1] * ac[2] - ab[2] * ac[1]
    ny = ab[2] * ac[0] - ab[0] * ac[2]
    nz = ab[0] * ac[1] - ab[1] * ac[0]
    area2 = np.sqrt(nx * nx + ny * ny + nz * nz)  # twice the area
    del nx, ny, nz
    longest2 = np.maximum(_sq3(ab), _sq3(ac))
    np.maximum(longest2, _sq3([c[j] - b[j] for j in range(3)]), out=longest2)
    keep = np.asarray(area2 > 1e-12 * np.maximum(1.0, longest2))
    if not keep.all():
        corner = [[x[keep] for x in row] for row in corner]
        area2, longest2 = area2[keep], longest2[keep]
    n = len(area2)
    res = np.empty((n, 3, 3), dtype=dtype) if out is None else out[:9 * n].reshape(n, 3, 3)
    if margin_mm <= 0:
        for k in range(3):
            for j in range(3):
                res[:, k, j] = corner[k][j]
        return res, keep
    third = dtype(1.0 / 3.0)
    g = [(corner[0][j] + corner[1][j] + corner[2][j]) * third for j in range(3)]
    rel = [[corner[k][j] - g[j] for j in range(3)] for k in range(3)]
    reach2 = np.maximum(np.maximum(_sq3(rel[0]), _sq3(rel[1])), _sq3(rel[2]))
    # Distance from the centroid to an edge = (2·area)/(3·edge length): smallest at the longest edge.
    h_min = area2 / (dtype(3.0) * np.sqrt(longest2))
    with np.errstate(divide="ignore", invalid="ignore"):
        grow = np.minimum(dtype(margin_mm) / h_min, dtype(20.0 * margin_mm) / np.sqrt(reach2))
    grow += dtype(1.0)
    for k in range(3):
        for j in range(3):
            x = rel[k][j]
            x *= grow
            x += g[j]
            res[:, k, j] = x
    return res, keep


def _sq3(x: list[NDArray[Any]]) -> NDArray[Any]:
    out = x[0] * x[0]
    out += x[1] * x[1]
    out += x[2] * x[2]
    return out


def _proper_faces(vertices: FloatArray, faces: NDArray[np.int64]) -> NDArray[np.int64]:
    """Faces with a non-zero area (the ones a caster keeps)."""
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(f) == 0:
        return f
    a, b, c = vertices[f[:, 0]], vertices[f[:, 1]], vertices[f[:, 2]]
    area2 = np.sqrt(_sq(np.cross(b - a, c - a)))
    longest2 = np.maximum(np.maximum(_sq(b - a), _sq(c - b)), _sq(a - c))
    return f[area2 > 1e-12 * np.maximum(1.0, longest2)]


def _sq(x: NDArray[Any]) -> NDArray[Any]:
    return np.einsum("ij,ij->i", x, x)


def _prepare(origins: FloatArray, directions: FloatArray, max_distance: FloatArray,
             t_min_mm: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    o = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    t = np.asarray(max_distance, dtype=np.float64).reshape(-1)
    if not (len(o) == len(d) == len(t)):
        raise ValueError(f"origins {o.shape}, directions {d.shape}, max_distance {t.shape} differ in length")
    if t_min_mm > 0:
        o = o + t_min_mm * d
        t = t - t_min_mm
    return o, d, t


class _EmbreeC:
    """ctypes access to the libembree4 that embreex loaded, for zero-copy scene builds.

    embreex copies every vertex into Embree with Python-level indexing while holding the
    GIL (~1.1 s for 730k triangles) and commits with the GIL held too. Here the geometry
    buffers are shared with numpy (no copy) and the commit runs through ctypes, which
    releases the GIL, so a build in a background thread overlaps the caller's numpy work.
    The scene is still created (and later cast) by embreex: its handle is read from the
    EmbreeScene object after the memory layout is checked; any mismatch → embreex's path.
    """

    TRIANGLE, INDEX, VERTEX = 0, 0, 1
    FLOAT3, UINT3 = 0x9003, 0x5003

    def __init__(self, lib: ctypes.CDLL) -> None:
        vp, u, i = ctypes.c_void_p, ctypes.c_uint, ctypes.c_int
        sig: dict[str, tuple[Any, list[Any]]] = {
            "rtcGetSceneDevice": (vp, [vp]), "rtcReleaseDevice": (None, [vp]),
            "rtcNewGeometry": (vp, [vp, i]), "rtcCommitGeometry": (None, [vp]),
            "rtcSetSharedGeometryBuffer": (None, [vp, i, u, i, vp, ctypes.c_size_t, ctypes.c_size_t,
                                                  ctypes.c_size_t]),
            "rtcAttachGeometry": (u, [vp, vp]), "rtcReleaseGeometry": (None, [vp]),
            "rtcSetSceneBuildQuality": (None, [vp, i]), "rtcSetGeometryBuildQuality": (None, [vp, i]),
            "rtcCommitScene": (None, [vp]),
            "rtcGetDeviceError": (i, [vp]),
        }
        for name, (res, args) in sig.items():
            fn = getattr(lib, name)
            fn.restype, fn.argtypes = res, args
        self.lib = lib

    def handles(self, scene: Any, device: Any) -> tuple[int, int] | None:
        """(RTCScene, RTCDevice) of an embreex EmbreeScene created with ``device``, or None."""
        # EmbreeScene: PyObject head (16 bytes), RTCScene scene_i, int is_committed, device;
        # EmbreeDevice: head, RTCDevice device (embreex 4.x, rtcore_scene.pxd / rtcore.pxd).
        if (sys.implementation.name != "cpython" or type(scene).__basicsize__ != 40
                or type(device).__basicsize__ != 24
                or ctypes.c_void_p.from_address(id(scene) + 32).value != id(device)):
            return None
        scene_ptr = ctypes.c_void_p.from_address(id(scene) + 16).value
        device_ptr = ctypes.c_void_p.from_address(id(device) + 16).value
        if not scene_ptr or not device_ptr:
            return None
        got = self.lib.rtcGetSceneDevice(scene_ptr)  # takes a reference
        if got:
            self.lib.rtcReleaseDevice(got)
        return (scene_ptr, device_ptr) if got == device_ptr else None

    def build(self, scene_ptr: int, device_ptr: int, vertex_buffer: NDArray[np.float32], n_vertices: int,
              index_buffer: NDArray[np.uint32], quality: int) -> None:
        """Attach one shared triangle mesh and commit (BVH build, GIL released)."""
        lib = self.lib
        geom = lib.rtcNewGeometry(device_ptr, self.TRIANGLE)
        lib.rtcSetGeometryBuildQuality(geom, quality)
        lib.rtcSetSharedGeometryBuffer(geom, self.VERTEX, 0, self.FLOAT3, vertex_buffer.ctypes.data,
                                       0, 12, n_vertices)
        lib.rtcSetSharedGeometryBuffer(geom, self.INDEX, 0, self.UINT3, index_buffer.ctypes.data,
                                       0, 12, len(index_buffer))
        lib.rtcCommitGeometry(geom)
        lib.rtcAttachGeometry(scene_ptr, geom)
        lib.rtcReleaseGeometry(geom)
        lib.rtcSetSceneBuildQuality(scene_ptr, quality)
        lib.rtcCommitScene(scene_ptr)
        err = lib.rtcGetDeviceError(device_ptr)
        if err:
            raise RuntimeError(f"Embree error {err} while building a scene")


_EMBREE_C: list[_EmbreeC | None] = []


def _embree_c() -> _EmbreeC | None:
    """The ctypes handle on embreex's own libembree4 (None if it cannot be found)."""
    if not _EMBREE_C:
        import embreex.rtcore_scene  # noqa: F401  (loads the library)

        lib: _EmbreeC | None = None
        try:
            with open("/proc/self/maps", encoding="utf-8") as maps:
                paths = [line.split(maxsplit=5)[-1].strip() for line in maps if "libembree4" in line]
            if paths:
                lib = _EmbreeC(ctypes.CDLL(paths[0]))
        except (OSError, AttributeError) as exc:  # not Linux, or an unexpected library
            log.info("Embree scenes are built through embreex (%s)", exc)
        _EMBREE_C.append(lib)
    return _EMBREE_C[0]


class EmbreeCaster:
    """Embree occlusion queries (embreex, robust scene flag, float32, several threads)."""

    engine = "embree"
    # Embree's BVH build quality (0 low/Morton, 1 medium/SAH, 2 high).
    BUILD_QUALITY = 1

    def __init__(self, vertices: FloatArray, faces: NDArray[np.int64], *,
                 edge_margin_mm: float | None = None, threads: int | None = None,
                 centre: FloatArray | None = None) -> None:
        t0 = time.perf_counter()
        v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
        margin = default_edge_margin_mm(v) if edge_margin_mm is None else float(edge_margin_mm)
        centre = scene_centre(v) if centre is None else np.asarray(centre, dtype=np.float64)
        if margin > 0:  # a triangle soup (dilated triangles share no vertices)
            n_max = len(np.asarray(faces).reshape(-1, 3))
            buf = np.zeros(9 * n_max + 4, np.float32)
            n_tri = len(dilated_triangles(v - centre, faces, margin, np.float32, out=buf))
            n_vertices, idx32 = 3 * n_tri, np.arange(3 * n_tri, dtype=np.uint32).reshape(-1, 3)
        else:  # shared vertices: a third of the vertices
            buf = np.zeros(3 * len(v) + 4, np.float32)
            buf[:3 * len(v)] = (v - centre).reshape(-1)
            n_vertices = len(v)
            idx32 = np.ascontiguousarray(_proper_faces(v, faces), dtype=np.uint32)
        self._commit(buf, n_vertices, idx32, margin, centre, threads, None)
        self.build_seconds = time.perf_counter() - t0

    @classmethod
    def poses(cls, vertices: FloatArray, faces: NDArray[np.int64], *, edge_margin_mm: float,
              centre: FloatArray) -> list[EmbreeCaster]:
        """Casters of one mesh in K poses (``vertices`` (K, V, 3), mm; ``edge_margin_mm`` > 0):
        the very scenes of K ``EmbreeCaster(vertices[k], faces, ...)`` (the dilation is per
        triangle), dilated in one numpy pass and built on one shared Embree device, so a
        small mesh costs a fraction of K separate builds (the static scene per θ)."""
        from embreex import rtcore

        t0 = time.perf_counter()
        v = np.asarray(vertices, dtype=np.float64)
        n_poses, n_v = v.shape[:2]
        f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        centre = np.asarray(centre, dtype=np.float64)
        every = (f[None, :, :] + n_v * np.arange(n_poses)[:, None, None]).reshape(-1, 3)
        tri, keep = dilated_soup((v - centre).reshape(-1, 3), every, float(edge_margin_mm), np.float32)
        ends = np.concatenate([[0], np.cumsum(keep.reshape(n_poses, len(f)).sum(axis=1))])
        device = rtcore.EmbreeDevice()
        out = []
        for a, b in zip(ends[:-1], ends[1:], strict=True):  # one scene per pose
            buf = np.zeros(9 * int(b - a) + 4, np.float32)
            buf[:9 * int(b - a)] = tri[a:b].reshape(-1)
            caster = cls.__new__(cls)
            caster._commit(buf, 3 * int(b - a), np.arange(3 * int(b - a), dtype=np.uint32).reshape(-1, 3),
                           float(edge_margin_mm), centre, None, device)
            out.append(caster)
        for caster in out:
            caster.build_seconds = (time.perf_counter() - t0) / max(1, n_poses)
        return out

    def _commit(self, buf: NDArray[np.float32], n_vertices: int, idx32: NDArray[np.uint32], margin: float,
                centre: FloatArray, threads: int | None, device: Any) -> None:
        """Build the scene of the float32 vertex buffer (centred frame; a triangle soup when
        ``margin`` > 0, else shared vertices indexed by ``idx32``) on ``device`` (a new one
        if None)."""
        from embreex import rtcore, rtcore_scene
        from embreex.mesh_construction import TriangleMesh

        self.centre, self.edge_margin_mm = centre, margin
        self.threads = threads or worker_threads()
        self._device = rtcore.EmbreeDevice() if device is None else device
        self._scene = rtcore_scene.EmbreeScene(self._device, robust=True)
        self._pool: ThreadPoolExecutor | None = None
        self.n_triangles = int(len(idx32))
        lib = _embree_c()
        handles = lib.handles(self._scene, self._device) if lib is not None else None
        self.zero_copy = handles is not None
        # Kept alive with the scene: Embree reads these buffers at every query.
        self._mesh_data: tuple[NDArray[Any], ...] = (buf, idx32)
        if not self.n_triangles:
            return
        if handles is not None:
            lib.build(handles[0], handles[1], buf, n_vertices, idx32, self.BUILD_QUALITY)  # type: ignore[union-attr]
            self._scene.is_committed = 1
            return
        if margin > 0:
            TriangleMesh(self._scene, np.ascontiguousarray(buf[:3 * n_vertices].reshape(-1, 3, 3)))
        else:
            TriangleMesh(self._scene, np.ascontiguousarray(buf[:3 * n_vertices].reshape(-1, 3)),
                         idx32.astype(np.int32))
        # Commit now (Embree builds its BVH on the first query), in the building thread.
        self._scene.run(np.zeros((1, 3), np.float32), np.array([[0, 0, 1]], np.float32),
                        dists=np.ones(1, np.float32), query="OCCLUDED")

    def _run(self, o: NDArray[np.float32], d: NDArray[np.float32], t: NDArray[np.float32]) -> BoolArray:
        res = self._scene.run(o, d, dists=t, query="OCCLUDED")
        return np.asarray(res) != -1

    def occluded(self, origins: FloatArray, directions: FloatArray, max_distance: FloatArray,
                 *, t_min_mm: float = 0.0) -> BoolArray:
        o, d, t = _prepare(origins, directions, max_distance, t_min_mm)
        out = np.zeros(len(o), dtype=bool)
        if self.n_triangles == 0 or len(o) == 0:
            return out
        live = np.flatnonzero(t > 0)  # an empty interval cannot be blocked
        if len(live) == 0:
            return out
        o32 = np.ascontiguousarray(o[live] - self.centre, dtype=np.float32)
        d32 = np.ascontiguousarray(d[live], dtype=np.float32)
        t32 = np.ascontiguousarray(t[live], dtype=np.float32)
        out[live] = self.occluded_raw(o32, d32, t32)
        return out

    def occluded_raw(self, o32: NDArray[np.float32], d32: NDArray[np.float32],
                     t32: NDArray[np.float32], *, threads: int | None = None) -> BoolArray:
        """Occlusion of float32 rays already in the scene's centred frame, max ≥ 0 (no checks)."""
        n = len(o32)
        nthreads = self.threads if threads is None else threads
        # Embree's calls release the GIL: split big batches over the cores.
        parts = max(1, min(nthreads * max(1, -(-n // EMBREE_CHUNK)), -(-n // 20_000)))
        if parts == 1:
            return self._run(o32, d32, t32)
        bounds = np.linspace(0, n, parts + 1).astype(np.int64)
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=self.threads, thread_name_prefix="lrplan-embree")
        futures = [self._pool.submit(self._run, o32[a:b], d32[a:b], t32[a:b])
                   for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
        return np.concatenate([f.result() for f in futures])

    def to_scene_frame(self, origins: FloatArray) -> NDArray[np.float32]:
        """Origins (mm) translated into the caster's centred float32 frame."""
        return np.ascontiguousarray(np.asarray(origins) - self.centre, dtype=np.float32)

    def __del__(self) -> None:
        pool = getattr(self, "_pool", None)
        if pool is not None:
            pool.shutdown(wait=False)


class NumpyCaster:
    """Plain-numpy occlusion (vectorized Möller–Trumbore, float64) for small scenes.

    Triangles are sorted along a Morton curve into blocks of ``BLOCK`` with bounding
    boxes; a ray is tested only against the triangles of blocks its segment's slab
    test accepts.
    """

    engine = "numpy"
    BLOCK = 32

    def __init__(self, vertices: FloatArray, faces: NDArray[np.int64], *,
                 edge_margin_mm: float | None = None, centre: FloatArray | None = None) -> None:
        t0 = time.perf_counter()
        v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
        margin = default_edge_margin_mm(v) if edge_margin_mm is None else float(edge_margin_mm)
        tri = dilated_triangles(v, faces, margin)
        self.edge_margin_mm = margin
        self.n_triangles = int(len(tri))
        self.centre = scene_centre(v) if centre is None else np.asarray(centre, dtype=np.float64)
        tri = tri - self.centre
        if len(tri):
            g = tri.mean(axis=1)
            lo, span = g.min(axis=0), np.ptp(g, axis=0) + 1e-9
            q = np.minimum((1023 * (g - lo) / span).astype(np.int64), 1023)
            tri = tri[np.argsort(_morton(q), kind="stable")]
        nb = -(-len(tri) // self.BLOCK)
        pad = nb * self.BLOCK - len(tri)
        if pad:  # padding triangles are degenerate (det = 0): never hit
            tri = np.concatenate([tri, np.repeat(tri[-1:, :1], 3, axis=1).repeat(pad, axis=0)])
        blocks = tri.reshape(nb, self.BLOCK, 3, 3)
        self._a = blocks[:, :, 0]
        self._e1 = blocks[:, :, 1] - blocks[:, :, 0]
        self._e2 = blocks[:, :, 2] - blocks[:, :, 0]
        flat = blocks.reshape(nb, -1, 3)
        self._lo = flat.min(axis=1) if nb else np.zeros((0, 3))
        self._hi = flat.max(axis=1) if nb else np.zeros((0, 3))
        self.build_seconds = time.perf_counter() - t0
        if self.n_triangles > 200_000:
            log.warning("numpy ray caster on %d triangles is slow; install embreex", self.n_triangles)

    def occluded(self, origins: FloatArray, directions: FloatArray, max_distance: FloatArray,
                 *, t_min_mm: float = 0.0) -> BoolArray:
        o, d, t = _prepare(origins, directions, max_distance, t_min_mm)
        out = np.zeros(len(o), dtype=bool)
        nb = len(self._lo)
        if nb == 0 or len(o) == 0:
            return out
        o = o - self.centre
        live = np.flatnonzero(t > 0)
        step = max(1, 2_000_000 // nb)
        for start in range(0, len(live), step):
            rays = live[start:start + step]
            out[rays] = self._occluded_chunk(o[rays], d[rays], t[rays])
        return out

    def occluded_raw(self, o32: NDArray[np.float32], d32: NDArray[np.float32],
                     t32: NDArray[np.float32], *, threads: int | None = None) -> BoolArray:
        """Occlusion of rays already in the caster's centred frame (``threads`` is ignored)."""
        out = np.zeros(len(o32), dtype=bool)
        nb = len(self._lo)
        if nb == 0 or len(o32) == 0:
            return out
        o, d, t = (np.asarray(x, dtype=np.float64) for x in (o32, d32, t32))
        step = max(1, 2_000_000 // nb)
        for start in range(0, len(o), step):
            sl = slice(start, start + step)
            out[sl] = self._occluded_chunk(o[sl], d[sl], t[sl])
        return out

    def _occluded_chunk(self, o: FloatArray, d: FloatArray, t: FloatArray) -> BoolArray:
        # Slab test of each ray segment against each block's box: (R, B).
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / d
            t0 = (self._lo[None] - o[:, None]) * inv[:, None]
            t1 = (self._hi[None] - o[:, None]) * inv[:, None]
        # A zero direction component: inside the slab ⇔ both products are NaN/±inf with
        # the right signs; nan_to_num maps them to a wide-open interval or an empty one.
        tn = np.nan_to_num(np.minimum(t0, t1), nan=-np.inf).max(axis=2)
        tf = np.nan_to_num(np.maximum(t0, t1), nan=np.inf).min(axis=2)
        ray_i, blk_i = np.nonzero((tn <= tf) & (tf >= 0.0) & (tn <= t[:, None]))
        hit = np.zeros(len(o), dtype=bool)
        step = 40_000
        for s in range(0, len(ray_i), step):
            ri, bi = ray_i[s:s + step], blk_i[s:s + step]
            keep = ~hit[ri]  # a ray already blocked needs no more triangles
            ri, bi = ri[keep], bi[keep]
            found = _moller_trumbore(o[ri], d[ri], t[ri], self._a[bi], self._e1[bi], self._e2[bi])
            hit[ri[found]] = True
        return hit


def _moller_trumbore(o: FloatArray, d: FloatArray, tmax: FloatArray,
                     a: FloatArray, e1: FloatArray, e2: FloatArray) -> BoolArray:
    """Any hit of ray r with one of its (K) triangles a/e1/e2 (n,K,3), 0 < t < tmax (inclusive edges)."""
    dd = d[:, None, :]
    p = np.cross(dd, e2)
    det = np.einsum("nkj,nkj->nk", e1, p)
    ok = np.abs(det) > 1e-12 * np.einsum("nkj,nkj->nk", e1, e1)
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = o[:, None, :] - a
    u = np.einsum("nkj,nkj->nk", s, p) * inv
    q = np.cross(s, e1)
    v = np.einsum("nkj,nkj->nk", dd, q) * inv
    tt = np.einsum("nkj,nkj->nk", e2, q) * inv
    hit = ok & (u >= 0.0) & (v >= 0.0) & (u + v <= 1.0) & (tt > 0.0) & (tt < tmax[:, None])
    return np.asarray(hit.any(axis=1))


def _morton(q: NDArray[np.int64]) -> NDArray[np.int64]:
    """Interleave 10-bit integer coordinates (n,3) into a 30-bit Morton code."""
    def spread(x: NDArray[np.int64]) -> NDArray[np.int64]:
        x = x & 0x3FF
        x = (x | (x << 16)) & 0x030000FF
        x = (x | (x << 8)) & 0x0300F00F
        x = (x | (x << 4)) & 0x030C30C3
        x = (x | (x << 2)) & 0x09249249
        return x
    return spread(q[:, 0]) | (spread(q[:, 1]) << 1) | (spread(q[:, 2]) << 2)


# ---------------------------------------------------------------- a host's own Embree


class _DlInfo(ctypes.Structure):
    _fields_ = [("dli_fname", ctypes.c_char_p), ("dli_fbase", ctypes.c_void_p),
                ("dli_sname", ctypes.c_char_p), ("dli_saddr", ctypes.c_void_p)]


def foreign_embree() -> str | None:
    """The file of an Embree library whose ``rtc*`` symbols are in this process's global
    scope and that is not embreex's own (None: there is none, or not Linux).

    Such a library (Debian's Blender links the system Embree 3) wins the symbol lookup of
    embreex's extension modules, whose ``rtcNewScene``/``rtcIntersect1`` then call into an
    Embree of another ABI and crash the process.
    """
    if not sys.platform.startswith("linux"):
        return None
    try:
        glob = ctypes.CDLL(None)
        addr = ctypes.cast(glob.rtcNewDevice, ctypes.c_void_p).value
    except (OSError, AttributeError):  # no rtcNewDevice in the global scope
        return None
    info = _DlInfo()
    try:
        found = glob.dladdr(ctypes.c_void_p(addr), ctypes.byref(info))
    except AttributeError:  # pragma: no cover - a libc without dladdr
        found = 0
    path = os.path.realpath(info.dli_fname.decode(errors="replace")) if found and info.dli_fname else "?"
    own = _embreex_libs()
    if own and path.startswith(own):
        return None  # embreex's own library, loaded globally: its calls bind to themselves
    return path


def _embreex_libs() -> str:
    """The folder holding embreex's bundled libembree4 ("" when embreex is not installed)."""
    import importlib.util

    spec = importlib.util.find_spec("embreex")
    if spec is None or not spec.submodule_search_locations:
        return ""
    return os.path.realpath(os.path.join(list(spec.submodule_search_locations)[0], os.pardir))


def _child_python() -> str | None:
    """The Python interpreter a child caster runs: this one's (a host's sys.executable may be
    the host itself), else ``pythonX.Y`` on the PATH."""
    exe = sys.executable or ""
    if exe and os.path.basename(exe).lower().startswith("python") and os.access(exe, os.X_OK):
        return exe
    return shutil.which(f"python{sys.version_info.major}.{sys.version_info.minor}")


class _Child:
    """One child Python process that builds Embree scenes and casts rays for this process.

    Requests go over a pipe as pickles (numpy arrays, protocol 5), one at a time (a lock):
    the child spreads each batch over its own threads. The child runs this process's
    ``sys.path`` in order (the same lrplan, numpy and embreex), and exits when the pipe closes.
    """

    # The parent's sys.path in its order; site folders processed (.pth files: an editable lrplan)
    CODE = ("import json, os, site, sys\n"
            "paths = json.loads(os.environ.pop('LRPLAN_CHILD_PATH'))\n"
            "for p in paths:\n"
            "    if os.path.basename(p) in ('site-packages', 'dist-packages'):\n"
            "        site.addsitedir(p)\n"
            "sys.path[:] = paths + [p for p in sys.path if p not in paths]\n"
            "from lrplan.visibility.raycast import serve_child\n"
            "serve_child(int(sys.argv[1]), int(sys.argv[2]))\n")

    def __init__(self, python: str) -> None:
        to_r, to_w = os.pipe()
        from_r, from_w = os.pipe()
        env = dict(os.environ)
        env["LRPLAN_CHILD_PATH"] = json.dumps([p for p in sys.path if p and os.path.isdir(p)])
        for key in ("PYTHONHOME", "PYTHONPATH", "PYTHONSTARTUP"):
            env.pop(key, None)
        self.proc = subprocess.Popen([python, "-c", self.CODE, str(to_r), str(from_w)],
                                     pass_fds=(to_r, from_w),
                                     env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
        os.close(to_r)
        os.close(from_w)
        self._out = os.fdopen(to_w, "wb")
        self._in = os.fdopen(from_r, "rb")
        self._lock = threading.Lock()
        self._next = 0

    def call(self, *request: Any) -> Any:
        with self._lock:
            try:
                _send(self._out, pickle.dumps(request, protocol=5))
                status, value = pickle.loads(_receive(self._in))
            except (EOFError, OSError, BrokenPipeError):
                code = self.proc.poll()
                raise LrplanError(f"the ray-casting child process stopped (exit code {code})",
                                  where="visibility engine",
                                  hint="run with engine 'numpy', or outside the host") from None
        if status != "ok":
            raise LrplanError(f"the ray-casting child process failed: {value}", where="visibility engine")
        return value

    def send(self, *request: Any) -> None:
        """A request without a reply (dropping a scene); ignored once the child is gone."""
        with self._lock:
            try:
                _send(self._out, pickle.dumps(request, protocol=5))
            except (OSError, BrokenPipeError):
                pass

    def new_key(self) -> int:
        with self._lock:
            self._next += 1
            return self._next

    def close(self) -> None:
        for conn in (self._out, self._in):
            conn.close()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:  # pragma: no cover
            self.proc.kill()


class HostEmbreeWarning(RuntimeWarning):
    """The process already carries another Embree: lrplan casts in a child process or with numpy."""


def _warn_clash(message: str) -> None:
    log.warning("%s", message)
    warnings.warn(message, HostEmbreeWarning, stacklevel=3)


def _send(f: Any, data: bytes) -> None:
    """One message: its length (8 bytes) and the bytes. (Not multiprocessing.connection:
    importing it makes Debian's Blender 3.4 crash when it quits.)"""
    f.write(len(data).to_bytes(8, "little"))
    f.write(data)
    f.flush()


def _receive(f: Any) -> bytes:
    head = f.read(8)
    if len(head) < 8:
        raise EOFError
    n = int.from_bytes(head, "little")
    data = f.read(n)
    if len(data) < n:
        raise EOFError
    return bytes(data)


_CHILD: list[_Child] = []
_CLASH_WARNED: set[str] = set()
_CHILD_LOCK = threading.Lock()


def _child() -> _Child:
    with _CHILD_LOCK:
        if not _CHILD or _CHILD[0].proc.poll() is not None:
            python = _child_python()
            if python is None:
                raise LrplanError("no Python interpreter found for the ray-casting child process",
                                  where="visibility engine", hint="use engine 'numpy'")
            _CHILD[:] = [_Child(python)]
            _CHILD[0].call("ping")  # the child imports lrplan and embreex, or says why not
        return _CHILD[0]


@atexit.register
def _close_child() -> None:
    for c in _CHILD:
        c.close()
    _CHILD.clear()


def serve_child(read_fd: int, write_fd: int) -> None:
    """The child's loop: build scenes, cast rays, drop scenes, until the pipe closes."""
    inp, out = os.fdopen(read_fd, "rb"), os.fdopen(write_fd, "wb")
    casters: dict[int, EmbreeCaster] = {}
    while True:
        try:
            request = pickle.loads(_receive(inp))
        except (EOFError, OSError):
            return
        op, args = request[0], request[1:]
        try:
            if op == "drop":
                casters.pop(args[0], None)
                continue
            if op == "ping":
                reply: Any = embree_available()
                if not reply:
                    raise LrplanError("embreex is not installed in the child's Python")
            elif op == "build":
                key, vertices, faces, margin, centre = args
                c = casters[key] = EmbreeCaster(vertices, faces, edge_margin_mm=margin, centre=centre)
                reply = (c.n_triangles, c.edge_margin_mm, c.centre, c.build_seconds)
            else:  # "cast"
                key, o32, d32, t32, threads = args
                reply = np.packbits(casters[key].occluded_raw(o32, d32, t32, threads=threads))
            _send(out, pickle.dumps(("ok", reply), protocol=5))
        except Exception as exc:  # noqa: BLE001 - reported to the parent, which raises
            _send(out, pickle.dumps(("error", f"{type(exc).__name__}: {exc}")))


class ChildCaster:
    """Embree occlusion queries cast in a child process (for hosts with their own Embree).

    The same scene, frame and results as :class:`EmbreeCaster` (the child builds one);
    the rays and the answers cross a pipe, about 30 bytes a ray.
    """

    engine = "embree-child"

    def __init__(self, vertices: FloatArray, faces: NDArray[np.int64], *,
                 edge_margin_mm: float | None = None, centre: FloatArray | None = None) -> None:
        v = np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1, 3)
        f = np.ascontiguousarray(faces, dtype=np.int64).reshape(-1, 3)
        self._child = _child()
        self._key = self._child.new_key()
        c = None if centre is None else np.asarray(centre, dtype=np.float64)
        n, margin, centre_used, seconds = self._child.call("build", self._key, v, f, edge_margin_mm, c)
        self.n_triangles, self.edge_margin_mm = int(n), float(margin)
        self.centre = np.asarray(centre_used, dtype=np.float64)
        self.build_seconds = float(seconds)

    def occluded(self, origins: FloatArray, directions: FloatArray, max_distance: FloatArray,
                 *, t_min_mm: float = 0.0) -> BoolArray:
        o, d, t = _prepare(origins, directions, max_distance, t_min_mm)
        out = np.zeros(len(o), dtype=bool)
        live = np.flatnonzero(t > 0)
        if self.n_triangles == 0 or len(live) == 0:
            return out
        out[live] = self.occluded_raw(np.ascontiguousarray(o[live] - self.centre, dtype=np.float32),
                                      np.ascontiguousarray(d[live], dtype=np.float32),
                                      np.ascontiguousarray(t[live], dtype=np.float32))
        return out

    def occluded_raw(self, o32: NDArray[np.float32], d32: NDArray[np.float32],
                     t32: NDArray[np.float32], *, threads: int | None = None) -> BoolArray:
        n = len(o32)
        if n == 0 or self.n_triangles == 0:
            return np.zeros(n, dtype=bool)
        bits = self._child.call("cast", self._key, np.ascontiguousarray(o32), np.ascontiguousarray(d32),
                                np.ascontiguousarray(t32), threads)
        return np.unpackbits(bits, count=n).astype(bool)

    def to_scene_frame(self, origins: FloatArray) -> NDArray[np.float32]:
        return np.ascontiguousarray(np.asarray(origins) - self.centre, dtype=np.float32)

    def __del__(self) -> None:
        child = getattr(self, "_child", None)
        if child is not None and child.proc.poll() is None:
            child.send("drop", self._key)


def resolve_engine(engine: str) -> str:
    """The ray engine to use: "embree", "embree-child" or "numpy".

    "auto": Embree when installed, else numpy. "auto" and "embree" give "embree-child" when
    the process already carries another Embree (:func:`foreign_embree`, a warning names it),
    or numpy with a warning when no child process can start there.
    """
    if engine not in ENGINES:
        raise LrplanError(f"unknown ray engine {engine!r}", where="visibility engine",
                          hint=f"use one of {', '.join(ENGINES)}")
    if engine == "numpy":
        return engine
    if not embree_available():
        if engine == "auto":
            log.info("embreex is not installed: using the numpy ray caster")
            return "numpy"
        raise LrplanError("the Embree ray engine is not installed", where="visibility engine",
                          hint="pip install embreex, or use engine 'numpy'")
    other = foreign_embree()
    if engine == "embree-child" or other is None:
        return "embree" if engine == "auto" else engine
    if engine == "embree" or engine == "auto":
        try:
            _child()
        except (LrplanError, OSError) as exc:
            _warn_clash(f"host Embree clash: this process already carries {other}, which embreex's calls "
                        f"would bind to (a crash), and no ray-casting child process starts ({exc}); using "
                        "the numpy ray caster (slower)")
            return "numpy"
        if other not in _CLASH_WARNED:  # once a process
            _CLASH_WARNED.add(other)
            _warn_clash(f"host Embree clash: this process already carries {other}, which embreex's calls "
                        "would bind to (a crash); ray casting runs in a child process "
                        "(engine 'embree-child')")
    return "embree-child"


def scene_centre(vertices: FloatArray) -> FloatArray:
    """The centre of a caster's frame: the bounding-box centre of its vertices (mm)."""
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    return 0.5 * (v.min(axis=0) + v.max(axis=0)) if len(v) else np.zeros(3)


def make_caster(vertices: FloatArray, faces: NDArray[np.int64], engine: str = "auto", *,
                edge_margin_mm: float | None = None, centre: FloatArray | None = None
                ) -> EmbreeCaster | ChildCaster | NumpyCaster:
    """Build an occlusion caster for a mesh (mm): "embree", "numpy", "embree-child" (Embree in a
    child process), or "auto" (Embree if installed; see :func:`resolve_engine`).

    ``centre``: the origin of the caster's own frame (default: the bounding-box centre).
    """
    resolved = resolve_engine(engine)
    if resolved == "embree":
        return EmbreeCaster(vertices, faces, edge_margin_mm=edge_margin_mm, centre=centre)
    if resolved == "embree-child":
        return ChildCaster(vertices, faces, edge_margin_mm=edge_margin_mm, centre=centre)
    return NumpyCaster(vertices, faces, edge_margin_mm=edge_margin_mm, centre=centre)
