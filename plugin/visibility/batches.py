"""The ray batches of visibility: the scenes rays are cast into, and the casts.

:class:`_Scenes` builds a cell's ray scenes once, in the background: the rotating meshes
as ONE scene in the table frame (:class:`_Scene`), small static geometry rotated into
each θ's table frame (:class:`_StaticPerTheta`), larger static geometry as one cell-frame
scene whose triangle boxes let a ray bundle that meets none of them skip it. Built
scenes are kept for the next call on the same meshes (:func:`clear_scene_cache`).
:class:`_RayBatches` collects the :class:`~.targets.Rays` of the tests and casts them in
batches of ~RAY_CHUNK on one thread, in order, up to MAX_QUEUED batches ahead; the
blocked (configuration, target) pairs are its result.
"""

from __future__ import annotations

import hashlib
import threading
import time
from collections import OrderedDict
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..arrays import FloatArray, IntArray
from ..model.cell import Cell, MeshPart, Turntable
from ..model.kinematics import cell_to_table
from .raycast import (
    Caster,
    EmbreeCaster,
    default_edge_margin_mm,
    make_caster,
    resolve_engine,
    scene_centre,
)
from .targets import F32, Rays

# Rays collected before a cast: casts run in the background while the next θ are tested.
RAY_CHUNK = 1_000_000
# Ray batches queued for the cast thread before the cheap tests wait (~40 MB each).
MAX_QUEUED = 4


# Built scenes of recent calls, by content: planning the same cell again (sweeps over Δ
# or sampling) skips the scene build. Two entries (rotating and static scene).
_SCENE_CACHE: OrderedDict[tuple[str, float, bytes], Caster] = OrderedDict()
_SCENE_CACHE_SIZE = 2
_SCENE_CACHE_LOCK = threading.Lock()


def clear_scene_cache() -> None:
    """Forget the ray scenes kept from earlier calls (frees their memory)."""
    with _SCENE_CACHE_LOCK:
        _SCENE_CACHE.clear()


def _cached_caster(vertices: FloatArray, faces: IntArray, engine: str, margin_mm: float
                   ) -> tuple[Caster, bool]:
    """(caster, whether it came from the cache)."""
    digest = hashlib.sha256()  # the fastest hashlib digest here (SHA extensions)
    for arr in (np.ascontiguousarray(vertices, dtype=np.float64),
                np.ascontiguousarray(faces, dtype=np.int64)):
        digest.update(str(arr.shape).encode())
        digest.update(arr.data)
    key = (engine, float(margin_mm), digest.digest())
    with _SCENE_CACHE_LOCK:
        caster = _SCENE_CACHE.get(key)
        if caster is not None:
            _SCENE_CACHE.move_to_end(key)
            return caster, True
    caster = make_caster(vertices, faces, engine, edge_margin_mm=margin_mm)
    with _SCENE_CACHE_LOCK:
        _SCENE_CACHE[key] = caster
        while len(_SCENE_CACHE) > _SCENE_CACHE_SIZE:
            _SCENE_CACHE.popitem(last=False)
    return caster, False


class _Scene:
    """A caster (built in the background) and its frame's centre and bounding boxes (mm).

    ``boxes``: boxes of the scene's triangles (or of blocks of them), so that a ray bundle
    whose box misses every one of them skips the scene (a static column right behind the
    sensor fills the bundle's box but no ray comes near it).
    """

    BOX_TRIANGLES = 20_000  # above this, boxes of blocks of triangles
    BOX_BLOCK = 64

    def __init__(self, meshes: list[MeshPart], engine: str, pool: ThreadPoolExecutor | None,
                 margin_mm: float, boxes: bool = False) -> None:
        self.lo = np.min([m.vertices_mm.min(axis=0) for m in meshes], axis=0)
        self.hi = np.max([m.vertices_mm.max(axis=0) for m in meshes], axis=0)
        self.centre = 0.5 * (self.lo + self.hi)  # = scene_centre of all vertices, the caster's centre
        self.boxes = _triangle_boxes(*_concat(meshes), self.BOX_TRIANGLES, self.BOX_BLOCK) if boxes else None
        # The casters dilate their triangles: rays through shared edges/vertices are blocked.
        self._future: Future[tuple[Caster, bool]] | None = None if pool is None else pool.submit(
            lambda: _cached_caster(*_concat(meshes), engine, margin_mm))  # concatenated in the background

    @classmethod
    def of(cls, meshes: list[MeshPart], engine: str, pool: ThreadPoolExecutor | None, margin_mm: float,
           boxes: bool = False) -> _Scene | None:
        """The scene of these meshes; ``pool`` None: frame and boxes only (casters built elsewhere)."""
        meshes = [m for m in meshes if m.n_triangles]
        return cls(meshes, engine, pool, margin_mm, boxes) if meshes else None

    @property
    def caster(self) -> Caster:
        assert self._future is not None
        return self._future.result()[0]

    @property
    def from_cache(self) -> bool:
        return self._future is not None and self._future.result()[1]

    def may_hit(self, lo: FloatArray, hi: FloatArray) -> NDArray[np.bool_]:
        """Per box [lo, hi] (G, 3; scene frame, mm): can a segment inside it meet the scene?"""
        pad = 1.0  # ≫ the dilation margin
        hit = np.all(lo <= self.hi + pad, axis=1) & np.all(hi >= self.lo - pad, axis=1)
        if self.boxes is None or not hit.any():
            return np.asarray(hit)
        b_lo, b_hi = self.boxes
        inside = np.flatnonzero(hit)  # only the bundles inside the scene's box
        hit[inside] = np.any(np.all(b_lo[None] <= hi[inside, None] + pad, axis=2)
                             & np.all(b_hi[None] >= lo[inside, None] - pad, axis=2), axis=1)
        return np.asarray(hit)


def _concat(meshes: list[MeshPart]) -> tuple[FloatArray, IntArray]:
    """Vertices and faces of several meshes as one."""
    offsets = np.cumsum([0] + [len(m.vertices_mm) for m in meshes[:-1]])
    v = np.concatenate([m.vertices_mm for m in meshes])
    f = np.concatenate([m.faces + o for m, o in zip(meshes, offsets, strict=True)])
    return v, f


def _triangle_boxes(v: FloatArray, f: IntArray, max_single: int, block: int
                    ) -> tuple[FloatArray, FloatArray]:
    """Bounding boxes (lo, hi) of each triangle, or of blocks of triangles sorted along the
    scene's longest axis when there are more than ``max_single`` (mm)."""
    tri = v[f]
    lo, hi = tri.min(axis=1), tri.max(axis=1)
    if len(f) > max_single:
        axis = int(np.argmax(np.ptp(v, axis=0)))
        order = np.argsort(lo[:, axis] + hi[:, axis], kind="stable")
        starts = np.arange(0, len(f), block)
        lo = np.minimum.reduceat(lo[order], starts, axis=0)
        hi = np.maximum.reduceat(hi[order], starts, axis=0)
    return lo, hi


class _StaticPerTheta:
    """A small static scene rotated into the table frame of each θ (built on first use, and
    kept for the engine's later calls).

    Its rays are then the very arrays cast into the rotating scene (same frame and centre),
    so no cell-frame copies of the rays are needed. The scenes of all θ a batch needs are
    built at once (:meth:`prepare`: one rotation and dilation pass, one Embree device), so
    scattered configurations — hundreds of θ with a few z each — do not pay a build per θ.
    """

    MAX_TRIANGLES = 20_000  # beyond this, one cell-frame scene is cheaper than a scene per θ

    def __init__(self, vertices: FloatArray, faces: IntArray, engine: str, table: Turntable,
                 centre: FloatArray, margin_mm: float) -> None:
        self.vertices, self.faces, self.engine, self.table = vertices, faces, engine, table
        self.centre, self.margin_mm = centre, margin_mm
        self._casters: dict[float, Caster] = {}

    def prepare(self, thetas: FloatArray) -> None:
        """Build the scenes of the θ (degrees) not built yet, together."""
        new = [float(t) for t in np.unique(thetas) if float(t) not in self._casters]
        if not new:
            return
        nv = len(self.vertices)
        v_table = cell_to_table(np.tile(self.vertices, (len(new), 1)), np.repeat(new, nv),
                                self.table).reshape(len(new), nv, 3)
        if self.engine == "embree" and self.margin_mm > 0:
            casters: list[Caster] = list(EmbreeCaster.poses(v_table, self.faces, centre=self.centre,
                                                            edge_margin_mm=self.margin_mm))
        else:
            casters = [make_caster(v, self.faces, self.engine, centre=self.centre,
                                   edge_margin_mm=self.margin_mm) for v in v_table]
        self._casters.update(zip(new, casters, strict=True))

    def caster(self, theta: float) -> Caster:
        self.prepare(np.array([theta]))
        return self._casters[theta]


class _Scenes:
    """The ray scenes of a cell's meshes, built once in the background (one engine's calls
    share them): the rotating scene in the table frame, the static one per θ (small) or in
    the cell frame, and the frame the table-frame rays are given in."""

    def __init__(self, cell: Cell, engine: str) -> None:
        self.engine = resolve_engine(engine)
        pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix="lrplan-scenes")
        # One dilation margin for all scenes, from the whole cell's extent.
        boxes = [(m.vertices_mm.min(axis=0), m.vertices_mm.max(axis=0))
                 for m in cell.meshes if len(m.vertices_mm)]
        margin = default_edge_margin_mm(np.array([np.min([b[0] for b in boxes], axis=0),
                                                  np.max([b[1] for b in boxes], axis=0)])) if boxes else 1e-3
        self.rot = _Scene.of([m for m in cell.meshes if m.rotating], self.engine, pool, margin)
        static = [m for m in cell.meshes if not m.rotating and m.n_triangles]
        # The table-frame rays are float32 relative to this centre (Embree's precision).
        self.rot_centre = self.rot.centre if self.rot else (
            scene_centre(np.concatenate([m.vertices_mm for m in static])) if static else np.zeros(3))
        self.sta: _Scene | None = None
        self.sta_theta: _StaticPerTheta | None = None
        if static and sum(m.n_triangles for m in static) <= _StaticPerTheta.MAX_TRIANGLES:
            vs, fs = _concat(static)
            self.sta_theta = _StaticPerTheta(vs, fs, self.engine, cell.turntable, self.rot_centre, margin)
            self.sta = _Scene.of(static, self.engine, None, margin, boxes=True)
        else:
            self.sta = _Scene.of(static, self.engine, pool, margin, boxes=True)
        pool.shutdown(wait=False)  # the builds go on in the background
        self._build_reported = False

    def build_seconds(self) -> tuple[float, bool]:
        """(seconds spent building scenes, whether the scenes came ready: from the cache or
        an earlier call); the build is reported by the first call only."""
        ready = self._build_reported or bool(self.rot and self.rot._future and self.rot.from_cache)
        seconds = 0.0
        if not self._build_reported:
            for scene in (self.rot, self.sta):
                if scene is not None and scene._future is not None and not scene.from_cache:
                    seconds += float(getattr(scene.caster, "build_seconds", 0.0))
        self._build_reported = True
        return seconds, ready

    def static_hits(self, lo: FloatArray, hi: FloatArray) -> NDArray[np.bool_]:
        """Per cell-frame box [lo, hi] (G, 3): whether the static scene may block rays in it."""
        if self.sta is None:
            return np.zeros(len(lo), dtype=bool)
        return self.sta.may_hit(lo, hi)


@dataclass
class _StaticRays:
    """The rays of a queued batch that the static scene may block (``mask``), and what
    its cast needs: the θ of each ray (scene per θ) or their cell-frame origins and
    directions (one cell-frame scene)."""

    mask: NDArray[np.bool_]
    theta: FloatArray | None = None
    o_cell: NDArray[np.float32] | None = None
    d_cell: NDArray[np.float32] | None = None


class _RayBatches:
    """The background casts of one visibility call's rays.

    Rays are queued per stack of θ groups and cast in batches of ~RAY_CHUNK on one thread,
    in order, up to MAX_QUEUED batches ahead (the first wait for the scene build); the
    blocked (configuration, target) pairs land in ``feat_blocked`` and ``sph_blocked``
    (N, F) / (N, S).
    """

    def __init__(self, scenes: _Scenes, shape: tuple[int, int, int],
                 ray_log: list[tuple[Caster, Any, Any, Any]] | None) -> None:
        self.scenes, self.ray_log = scenes, ray_log
        n, f, s = shape
        self.feat_blocked = np.zeros((n, f), dtype=bool)
        self.sph_blocked = np.zeros((n, s), dtype=bool)
        self.pending: list[dict[str, Any]] = []
        self.pending_rays = 0
        self.counts = {"pairs": 0, "rays": 0, "rays_rotating": 0, "rays_static": 0, "rays_sphere_blocked": 0}
        self.cast_s = 0.0
        self.cast_split: dict[str, float] = {}
        self._casts = ThreadPoolExecutor(max_workers=1, thread_name_prefix="lrplan-cast")
        self._inflight: list[Future[tuple[NDArray[Any], NDArray[Any], NDArray[Any]]]] = []
        self._tests_done = False  # then casts may use every core

    def queue(self, conf_idx: IntArray, rays: Rays, kind: int, static: _StaticRays | None) -> None:
        """Record analytic blocks now; queue the other rays (``conf_idx``: each ray's
        configuration; kind 0 features, 1 spheres)."""
        pre_blocked, lens = rays.blocked, rays.length
        self.counts["rays_sphere_blocked"] += int(pre_blocked.sum())
        out = self.feat_blocked if kind == 0 else self.sph_blocked
        out[conf_idx[pre_blocked], rays.target[pre_blocked]] = True
        dead = pre_blocked | ~(lens > 0)
        if dead.all():
            return
        if dead.any():  # marked, not compacted (a copy of every array): max = 0 is never blocked
            lens[dead] = 0.0
        self.pending.append({
            "conf": conf_idx.astype(np.int32), "target": rays.target.astype(np.int32),
            "kind": np.full(len(rays.o), kind, np.int8), "o": rays.o, "d": rays.d, "len": lens,
            "static": static})
        self.pending_rays += len(rays.o)
        if self.pending_rays >= RAY_CHUNK:
            self._submit()

    def finish(self) -> None:
        """Cast what is queued (with every core now) and collect all blocked pairs."""
        self._tests_done = True
        self._submit()
        while self._inflight:
            self._collect_one()

    def close(self) -> None:
        self._casts.shutdown(wait=True)

    def _submit(self) -> None:
        """Queue the pending rays for casting in the background."""
        if not self.pending:
            return
        batches, self.pending, self.pending_rays = self.pending, [], 0
        while len(self._inflight) >= MAX_QUEUED:
            self._collect_one()
        self._inflight.append(self._casts.submit(self._cast_batches, batches))

    def _collect_one(self) -> None:
        conf_idx, target, kind = self._inflight.pop(0).result()
        f = kind == 0
        self.feat_blocked[conf_idx[f], target[f]] = True
        self.sph_blocked[conf_idx[~f], target[~f]] = True

    def _cast(self, caster: Caster, key: str, o: NDArray[Any], d: NDArray[Any], t: NDArray[Any]
              ) -> NDArray[np.bool_]:
        t0 = time.perf_counter()
        # While the cheap tests run they have the other core; then casts take them all.
        res = caster.occluded_raw(o, d, t, threads=None if self._tests_done else 1)
        dt = time.perf_counter() - t0
        self.cast_s += dt
        self.cast_split[f"seconds_cast_{key}"] = self.cast_split.get(f"seconds_cast_{key}", 0.0) + dt
        live = int(np.count_nonzero(t > 0))  # rays marked dead (max = 0) cost Embree nothing
        self.counts[f"rays_{key}"] += live
        self.counts["rays"] += live
        if self.ray_log is not None:
            self.ray_log.append((caster, o, d, t))
        return res

    def _cast_static(self, batches: list[dict[str, Any]], starts: IntArray,
                     blocked: NDArray[np.bool_]) -> None:
        """The static scene's casts of the rays it may block (``blocked`` filled in)."""
        sc = self.scenes
        with_static = [(b, a) for b, a in zip(batches, starts, strict=True) if b["static"] is not None]
        if sc.sta_theta is not None and with_static:  # small static scene, in the table frame of each θ
            index = np.concatenate([a + np.flatnonzero(b["static"].mask) for b, a in with_static])
            theta = np.concatenate([b["static"].theta[b["static"].mask] for b, _ in with_static])
            sc.sta_theta.prepare(theta)
            cat = {k: np.concatenate([b[k][b["static"].mask] for b, _ in with_static])
                   for k in ("o", "d", "len")}
            order = np.argsort(theta, kind="stable")  # the rays of each θ together: one cast per θ
            values, starts = np.unique(theta[order], return_index=True)
            for value, lo, hi in zip(values, starts, np.append(starts[1:], len(order)), strict=True):
                sel = order[lo:hi]
                blocked[index[sel]] = self._cast(sc.sta_theta.caster(float(value)), "static", cat["o"][sel],
                                                 cat["d"][sel], cat["len"][sel])
        elif sc.sta is not None and with_static:  # static scene in the cell frame
            index = np.concatenate([a + np.flatnonzero(b["static"].mask) for b, a in with_static])
            statics: list[_StaticRays] = [b["static"] for b, _ in with_static]
            hit = self._cast(sc.sta.caster, "static", np.concatenate([st.o_cell for st in statics]),
                             np.concatenate([st.d_cell for st in statics]),
                             np.concatenate([b["len"][st.mask] for (b, _), st in zip(with_static, statics,
                                                                                    strict=True)]))
            blocked[index[hit]] = True

    def _cast_batches(self, batches: list[dict[str, Any]]
                      ) -> tuple[NDArray[Any], NDArray[Any], NDArray[Any]]:
        """Static geometry first, then the rotating scene for the rays still free."""
        def cat(key: str) -> NDArray[Any]:
            return np.concatenate([b[key] for b in batches]) if len(batches) > 1 else batches[0][key]

        sizes = np.array([len(b["o"]) for b in batches])
        starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
        blocked = np.zeros(int(sizes.sum()), dtype=bool)
        self._cast_static(batches, starts, blocked)
        rot = self.scenes.rot
        if rot is not None:
            o, d, t = cat("o"), cat("d"), cat("len")
            caster = rot.caster  # waits for the background build
            if blocked.any():  # rays the static scene blocks need no second cast (max = 0)
                blocked |= self._cast(caster, "rotating", o, d, np.where(blocked, F32(0.0), t))
            else:
                blocked = self._cast(caster, "rotating", o, d, t)
        hit_idx = np.flatnonzero(blocked)
        return cat("conf")[hit_idx], cat("target")[hit_idx], cat("kind")[hit_idx]
