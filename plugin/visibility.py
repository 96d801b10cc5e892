"""Visibility of features and tooling spheres from every sampled configuration.

Implements MODEL.md: f1 (no occlusion), f2 (incidence ≤ Δ), instrument limits
(range, head azimuth/elevation), s1 (sphere seen, plus the hemisphere rays) and the
optional robust mode. The result is a :class:`Visibility`: boolean matrices
configurations × features and configurations × spheres, and what failed where.

How (see compute_visibility): configurations are grouped by θ. For one θ the beam
source moves on a line in the table frame, λ_t(z) = e + z·w, so range, incidence and
head limits of all (z, point) pairs are a few float32 array operations (point-major:
a row is one point at all z of the group). Whole rows are decided from the z-range
alone when the point faces away from the entire source segment and meets range and
head limits everywhere (about half the rows in an industrial cell). Only pairs that
pass are cast, in batches of ~1M rays: the rotating meshes form ONE scene in the table
frame (sources mapped by the inverse rotation); small static geometry is rotated into
each θ's table frame (one tiny scene per θ), larger static geometry is one cell-frame
scene; a static scene is skipped when the bundle's box meets none of its triangles'
boxes. Tooling spheres are exact analytic obstacles (culled per point and per sphere
pair before per-ray tests). The scenes are built in a background thread while the
first θ are tested; casts run in order on another thread, up to MAX_QUEUED batches
ahead; scenes are kept for the next call on the same meshes.
Precision: scene and rays are float32 relative to the rotating scene's centre; the
casters dilate triangles by a few µm so rays through shared edges/vertices are blocked.
"""

from __future__ import annotations

import hashlib
import logging
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .cell import Cell, MeshPart, Turntable, feature_points, validate_cell
from .kinematics import Configurations, beam_sources, cell_to_table, rotation_matrices
from .raycast import Caster, default_edge_margin_mm, make_caster, resolve_engine, scene_centre

# Status codes in Visibility.feature_status / sphere_status (the first failing test wins,
# tested in this order: range, head limit, angle, occlusion).
VISIBLE, RANGE, HEAD_LIMIT, ANGLE, OCCLUDED = 0, 1, 2, 3, 4
REASONS = {VISIBLE: "visible", RANGE: "out of range", HEAD_LIMIT: "outside head limits",
           ANGLE: "incidence angle too large", OCCLUDED: "occluded"}


@dataclass
class Visibility:
    """What each configuration sees.

    coverage:      (N, F) bool, feature k covered from configuration i (all its points pass)
    spheres:       (N, S) bool, sphere j seen from configuration i (s1 incl. hemisphere rays)
    incidence_deg: (N, F) float32, the worst (largest) incidence angle over the feature's
                   points; NaN where a point faces away
    feature_status:(N, F) uint8, the status code of the feature (worst point): 0 = visible
    sphere_status: (N, S) uint8
    """

    configurations: Configurations
    coverage: NDArray[np.bool_]
    spheres: NDArray[np.bool_]
    incidence_deg: NDArray[np.float32]
    feature_status: NDArray[np.uint8]
    sphere_status: NDArray[np.uint8]
    stats: dict[str, float | int | str] = field(default_factory=dict)

    def unseen_reason(self, status_column: NDArray[np.uint8]) -> str:
        """Why a target that no configuration sees is not seen: the most permissive failure."""
        codes = np.unique(status_column)
        # A target blocked only by occlusion somewhere passed range, head and angle there.
        for code in (OCCLUDED, ANGLE, HEAD_LIMIT, RANGE):
            if code in codes:
                return REASONS[code]
        return REASONS[VISIBLE]

    def unseen_features(self) -> dict[int, str]:
        """Feature index → reason, for features no configuration covers."""
        never = np.flatnonzero(~self.coverage.any(axis=0))
        return {int(k): self.unseen_reason(self.feature_status[:, k]) for k in never}

    def unseen_spheres(self) -> dict[int, str]:
        never = np.flatnonzero(~self.spheres.any(axis=0))
        return {int(j): self.unseen_reason(self.sphere_status[:, j]) for j in never}


# ---------------------------------------------------------------------------------------
# Computation
# ---------------------------------------------------------------------------------------

log = logging.getLogger(__name__)

Progress = Callable[[int, int], None]
FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
F32 = np.float32

# Pairs (configurations × points) evaluated at once: bounds the temporaries.
PAIR_CHUNK = 1_500_000
# Rays collected before a cast: casts run in the background while the next θ are tested.
RAY_CHUNK = 1_000_000
# Ray batches queued for the cast thread before the cheap tests wait (~40 MB each).
MAX_QUEUED = 4


def compute_visibility(cell: Cell, conf: Configurations, *, engine: str = "auto",
                       progress: Progress | None = None,
                       ray_log: list[tuple[Caster, Any, Any, Any]] | None = None) -> Visibility:
    """Visibility of every feature and tooling sphere from every configuration (MODEL.md).

    ``engine``: "auto" (Embree when installed), "embree" or "numpy". ``progress(done,
    total)`` is called with the number of configurations done. ``ray_log``, when given,
    receives (caster, origins, directions, max_distance) of every ray batch cast, float32
    in the caster's own frame (benchmarks replay them with ``caster.occluded_raw``).

    Feature status: per point, the first failing test (range, head limit, angle,
    occlusion); per feature, the first test that any of its points fails (a feature is
    occluded only when all its points pass the other tests). Rays are cast only for
    features that pass range, head and angle at all their points.
    """
    validate_cell(cell)
    t_start = time.perf_counter()
    return _VisibilityRun(cell, conf, engine, progress, ray_log, t_start).run()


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


def _perpendicular_basis(u: FloatArray, ref: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Unit e1 ⟂ u towards ``ref`` (another axis when ref ∥ u), e2 = u × e1; rows (R,3)."""
    e1 = ref[None, :] - (u @ ref)[:, None] * u
    n = np.linalg.norm(e1, axis=1)
    bad = n < 1e-9
    if np.any(bad):
        alt = np.array([1.0, 0.0, 0.0]) if abs(ref[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        ub = u[bad]
        e1[bad] = alt[None, :] - (ub @ alt)[:, None] * ub
        n[bad] = np.linalg.norm(e1[bad], axis=1)
    e1 /= n[:, None]
    return e1, np.cross(u, e1)


def _ray_sphere_block(o: FloatArray, d: FloatArray, length: FloatArray,
                      centre: FloatArray, radius: float) -> NDArray[np.bool_]:
    """Segments o + t·d, 0 < t < length (mm), that meet the solid ball (centre, radius)."""
    o, d = o.astype(np.float64), d.astype(np.float64)  # float32 would cancel in b² − c
    m = centre[None, :] - o
    b = np.einsum("ij,ij->i", m, d)
    c = np.einsum("ij,ij->i", m, m) - radius * radius
    disc = b * b - c
    root = np.sqrt(np.maximum(disc, 0.0))
    # Origin inside the ball (c ≤ 0) is blocked; else the entry point must be in (0, length).
    return np.asarray((c <= 0.0) | ((disc >= 0.0) & (b > 0.0) & (b - root < length)))


def _rays_vs_balls(o: FloatArray, d: FloatArray, length: FloatArray, centres: FloatArray,
                   radii: FloatArray) -> NDArray[np.bool_]:
    """(R, S): segment r (o + t·d, 0 < t < length, mm) meets solid ball s; as _ray_sphere_block."""
    # |c − o|² and (c − o)·d expanded into matrix products (no (R, S, 3) temporaries).
    cd = d @ centres.T  # (R, S)
    b = cd - np.einsum("ij,ij->i", o, d)[:, None]
    c = o @ (-2.0 * centres.T)
    c += np.einsum("ij,ij->i", o, o)[:, None]
    c += (np.einsum("ij,ij->i", centres, centres) - radii * radii)[None, :]
    disc = b * b - c
    root = np.sqrt(np.maximum(disc, 0.0))
    return np.asarray((c <= 0.0) | ((disc >= 0.0) & (b > 0.0) & (b - root < length[:, None])))


def _rotate_rows(x: NDArray[Any], rot: FloatArray) -> NDArray[Any]:
    """Rows x (R,3) rotated by rot (3,3): x @ rot.T, by columns (matmul is slow for K = 3)."""
    r = rot.astype(x.dtype)
    out = x[:, :1] * r[:, 0]
    out += x[:, 1:2] * r[:, 1]
    out += x[:, 2:3] * r[:, 2]
    return out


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

    def may_hit(self, lo: FloatArray, hi: FloatArray) -> bool:
        """Can a segment inside the box [lo, hi] (scene frame, mm) meet the scene at all?"""
        pad = 1.0  # ≫ the dilation margin
        if not (np.all(lo <= self.hi + pad) and np.all(hi >= self.lo - pad)):
            return False
        if self.boxes is None:
            return True
        b_lo, b_hi = self.boxes
        return bool(np.any(np.all(b_lo <= hi + pad, axis=1) & np.all(b_hi >= lo - pad, axis=1)))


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
    """A small static scene rotated into the table frame of each θ (built on first use).

    Its rays are then the very arrays cast into the rotating scene (same frame and centre),
    so no cell-frame copies of the rays are needed.
    """

    MAX_TRIANGLES = 20_000  # beyond this, one cell-frame scene is cheaper than a scene per θ

    def __init__(self, vertices: FloatArray, faces: IntArray, engine: str, table: Turntable,
                 centre: FloatArray, margin_mm: float) -> None:
        self.vertices, self.faces, self.engine, self.table = vertices, faces, engine, table
        self.centre, self.margin_mm = centre, margin_mm
        self._casters: dict[float, Caster] = {}

    def caster(self, theta: float) -> Caster:
        if theta not in self._casters:
            v_table = cell_to_table(self.vertices, np.full(len(self.vertices), theta), self.table)
            self._casters[theta] = make_caster(v_table, self.faces, self.engine, centre=self.centre,
                                               edge_margin_mm=self.margin_mm)
        return self._casters[theta]


class _VisibilityRun:
    """One visibility computation: cheap tests per θ group, rays batched across groups."""

    def __init__(self, cell: Cell, conf: Configurations, engine: str, progress: Progress | None,
                 ray_log: list[tuple[Caster, Any, Any, Any]] | None, t_start: float) -> None:
        self.cell, self.conf, self.progress, self.t_start = cell, conf, progress, t_start
        self.ray_log = ray_log
        self.opt = cell.visibility
        self.pts, self.nrm, self.owner, delta = feature_points(cell)
        self.cos_delta = np.cos(np.radians(delta)).astype(F32)
        self.n_points = len(self.pts)
        self.n_feat = len(cell.features)
        counts = [len(f.points_mm) for f in cell.features]
        self.starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64) if counts else \
            np.zeros(0, np.int64)
        self.single_point = self.n_points == self.n_feat
        self.cos_delta_f = self.cos_delta[self.starts]  # Δ is per feature
        self.n_pts_f = np.asarray(counts, dtype=np.int64)
        self.sph_c = (np.array([s.center_mm for s in cell.spheres], dtype=np.float64)
                      if cell.spheres else np.zeros((0, 3)))
        self.sph_r = np.array([s.radius_mm for s in cell.spheres], dtype=np.float64)
        self.axis = cell.turntable.axis_direction
        self.centre = cell.turntable.axis_point_mm
        self.frame = np.eye(3) if cell.sensor.frame is None else np.asarray(cell.sensor.frame)

        # Scenes build in the background while the cheap tests run; casts wait for them.
        self.engine = resolve_engine(engine)
        self._pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix="lrplan-visibility")
        # One dilation margin for all scenes, from the whole cell's extent.
        boxes = [(m.vertices_mm.min(axis=0), m.vertices_mm.max(axis=0))
                 for m in cell.meshes if len(m.vertices_mm)]
        margin = default_edge_margin_mm(np.array([np.min([b[0] for b in boxes], axis=0),
                                                  np.max([b[1] for b in boxes], axis=0)])) if boxes else 1e-3
        self.rot = _Scene.of([m for m in cell.meshes if m.rotating], self.engine, self._pool, margin)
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
            self.sta = _Scene.of(static, self.engine, self._pool, margin, boxes=True)
        self.build_s = 0.0
        self.pts_local = (self.pts - self.rot_centre).astype(F32)

        n, f, s = len(conf), self.n_feat, len(cell.spheres)
        self.feat_status = np.zeros((n, f), dtype=np.uint8)
        self.sph_status = np.zeros((n, s), dtype=np.uint8)
        self.incidence = np.full((n, f), np.nan, dtype=np.float32)
        self.feat_blocked = np.zeros((n, f), dtype=bool)
        self.sph_blocked = np.zeros((n, s), dtype=bool)
        self.pending: list[dict[str, Any]] = []
        self.pending_rays = 0
        self.counts = {"pairs": 0, "rays": 0, "rays_rotating": 0, "rays_static": 0,
                       "rays_sphere_blocked": 0}
        self.cast_s = 0.0
        self.cast_split: dict[str, float] = {}
        se = cell.sensor
        self.limit_el = se.elevation_min_deg > -90.0 or se.elevation_max_deg < 90.0
        self.limit_az = se.azimuth_min_deg > -180.0 or se.azimuth_max_deg < 180.0
        self.sin_el = (F32(np.sin(np.radians(max(se.elevation_min_deg, -90.0)))),
                       F32(np.sin(np.radians(min(se.elevation_max_deg, 90.0)))))
        # Casts run in order on one thread; up to MAX_QUEUED batches wait for it (the first ones
        # for the scene build), so the cheap tests never stall on a build.
        self._casts = ThreadPoolExecutor(max_workers=1, thread_name_prefix="lrplan-cast")
        self._inflight: list[Future[tuple[NDArray[Any], NDArray[Any], NDArray[Any]]]] = []
        self._tests_done = False  # then casts may use every core

    # -- driver -------------------------------------------------------------------------
    def run(self) -> Visibility:
        conf, cell = self.conf, self.cell
        n = len(conf)
        theta_values, inverse = np.unique(conf.theta_deg, return_inverse=True)
        order = np.argsort(inverse, kind="stable")
        bounds = np.searchsorted(inverse[order], np.arange(len(theta_values) + 1))
        per_chunk = max(1, PAIR_CHUNK // max(1, self.n_points + 8 * len(cell.spheres)))
        done = 0
        try:
            for g, theta in enumerate(theta_values):
                members = order[bounds[g]:bounds[g + 1]]
                for a in range(0, len(members), per_chunk):
                    idx = members[a:a + per_chunk]
                    self._group(float(theta), idx)
                    done += len(idx)
                    if self.pending_rays >= RAY_CHUNK:
                        self._submit()
                    if self.progress and done < n:
                        self.progress(done, n)
            self._tests_done = True
            self._submit()
            self._collect()
            for scene in (self.rot, self.sta):
                if scene is not None and scene._future is not None and not scene.from_cache:
                    self.build_s += float(getattr(scene.caster, "build_seconds", 0.0))
        finally:
            self._casts.shutdown(wait=True)
            self._pool.shutdown(wait=True)
        self.feat_status[self.feat_blocked & (self.feat_status == VISIBLE)] = OCCLUDED
        self.sph_status[self.sph_blocked & (self.sph_status == VISIBLE)] = OCCLUDED
        if self.progress:
            self.progress(n, n)
        seconds = time.perf_counter() - self.t_start
        stats: dict[str, float | int | str] = {
            "engine": self.engine, "seconds": seconds, "seconds_cast": self.cast_s,
            "seconds_build": self.build_s,
            "scene_from_cache": int(bool(self.rot and self.rot._future and self.rot.from_cache)),
            "configurations": n, "features": self.n_feat,
            "points": self.n_points, "spheres": len(cell.spheres),
            "triangles": cell.n_triangles,
            "triangles_rotating": self.rot.caster.n_triangles if self.rot else 0,
            "triangles_static": sum(m.n_triangles for m in cell.meshes if not m.rotating),
            **self.counts, **self.cast_split,
        }
        stats["rays_per_second"] = self.counts["rays"] / seconds if seconds > 0 else 0.0
        log.info("visibility: %d configurations × %d features, %d rays in %.2f s (%s)",
                 n, self.n_feat, self.counts["rays"], seconds, self.engine)
        return Visibility(conf, self.feat_status == VISIBLE, self.sph_status == VISIBLE,
                          self.incidence, self.feat_status, self.sph_status, stats)

    # -- one θ, several z -------------------------------------------------------------
    def _group(self, theta: float, idx: IntArray) -> None:
        cell = self.cell
        z = self.conf.z_mm[idx]
        rot = rotation_matrices(np.array([theta]), self.axis)[0]
        # Beam source in the table frame: λ_t(z) = e + z·w (affine in z).
        src0 = beam_sources(cell, np.zeros(1))[0]
        e = self.centre + rot.T @ (src0 - self.centre)
        w = rot.T @ cell.track.direction
        lam_t = e[None, :] + z[:, None] * w[None, :]
        lam_c = beam_sources(cell, z)
        head = self.frame @ rot  # table-frame beam direction → sensor frame
        if self.n_points:
            self._features(theta, z, idx, rot, e, w, lam_t, lam_c, head)
        if len(cell.spheres):
            self._spheres(theta, idx, rot, lam_t, lam_c, head)

    def _limits(self, d_head_z: NDArray[Any], r: NDArray[Any],
                d_head_xy: tuple[NDArray[Any], NDArray[Any]] | None) -> NDArray[np.bool_] | None:
        """Head limits on beams (sensor-frame components); None when unlimited."""
        se = self.cell.sensor
        ok: NDArray[np.bool_] | None = None
        if self.limit_el:
            ok = (d_head_z >= r * self.sin_el[0]) & (d_head_z <= r * self.sin_el[1])
        if self.limit_az and d_head_xy is not None:
            az = np.degrees(np.arctan2(d_head_xy[1], d_head_xy[0]))
            inside = np.zeros(az.shape, dtype=bool)
            for shift in (-360.0, 0.0, 360.0):  # limits may be given beyond ±180°
                inside |= (az + shift >= se.azimuth_min_deg) & (az + shift <= se.azimuth_max_deg)
            ok = inside if ok is None else ok & inside
        return ok

    def _features(self, theta: float, z: FloatArray, idx: IntArray, rot: FloatArray, e: FloatArray,
                  w: FloatArray, lam_t: FloatArray, lam_c: FloatArray, head: FloatArray) -> None:
        se, opt = self.cell.sensor, self.opt
        pts, nrm = self.pts, self.nrm
        # Per point (float64): d = p − λ_t = q − z·w, r² = (z − b)² + |q⊥|², n·(λ − p) = z·c − dn.
        q = pts - e
        b = q @ w
        c, dn = nrm @ w, np.einsum("ij,ij->i", nrm, q)
        perp2 = np.maximum(np.einsum("ij,ij->i", q, q) - b * b, 0.0)
        zl, zh = float(z.min()), float(z.max())
        n_z = len(z)
        self.counts["pairs"] += n_z * self.n_points
        # Whole rows (point × all z of the group) decided from the z-range alone:
        # facing away everywhere (n·(λ − p) is linear in z), range and head limits met everywhere.
        away = np.maximum(zl * c - dn, zh * c - dn) < -1e-6
        r2_min = (np.clip(b, zl, zh) - b) ** 2 + perp2
        r2_max = np.maximum((zl - b) ** 2, (zh - b) ** 2) + perp2
        slack = 1e-5  # relative, ≫ float32 rounding of the per-pair tests
        safe = ((r2_min >= (se.range_min_mm * (1 + slack)) ** 2)
                & (r2_max <= (se.range_max_mm * (1 - slack)) ** 2))
        qh, wh = q @ head.T, head @ w
        if self.limit_az:
            safe[:] = False
        elif self.limit_el:
            r_lo, r_hi = np.sqrt(r2_min), np.sqrt(r2_max)
            dz_lo = np.minimum(qh[:, 2] - zl * wh[2], qh[:, 2] - zh * wh[2])
            dz_hi = np.maximum(qh[:, 2] - zl * wh[2], qh[:, 2] - zh * wh[2])
            s_lo, s_hi = float(self.sin_el[0]), float(self.sin_el[1])
            pad = slack * r_hi
            safe &= dz_hi <= np.minimum(r_lo * s_hi, r_hi * s_hi) - pad
            safe &= dz_lo >= np.maximum(r_lo * s_lo, r_hi * s_lo) + pad
        if self.single_point:
            skip_f = away & safe
        else:
            skip_f = np.logical_or.reduceat(away, self.starts) & np.logical_and.reduceat(safe, self.starts)
        # Features with a point facing away everywhere (and no range/head failure): ANGLE, NaN.
        comp = np.flatnonzero(~skip_f)
        fstat = np.full((self.n_feat, n_z), ANGLE, dtype=np.uint8)
        finc = np.full((self.n_feat, n_z), np.nan, dtype=np.float32)
        if len(comp) == 0:
            self.feat_status[idx] = fstat.T
            return
        if self.single_point:
            rows, sub_starts = comp, None
        else:
            rows = np.flatnonzero(~skip_f[self.owner])
            own = self.owner[rows]
            sub_starts = np.flatnonzero(np.concatenate([[True], own[1:] != own[:-1]]))
        # Per pair (float32, point-major: rows × z).
        z_row = z.astype(F32)[None, :]
        r = z_row - b[rows].astype(F32)[:, None]
        r *= r
        r += perp2[rows].astype(F32)[:, None]
        np.sqrt(r, out=r)
        cos = z_row * c[rows].astype(F32)[:, None]
        cos -= dn[rows].astype(F32)[:, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            cos /= r
        if sub_starts is None:
            worst = cos
        else:  # min over each feature's points: k-th points of the features that have them
            worst = np.take(cos, sub_starts, axis=0)
            n_pts = self.n_pts_f[comp]
            for k in range(1, int(n_pts.max())):
                have = np.flatnonzero(n_pts > k)
                part = np.take(worst, have, axis=0)
                np.minimum(part, np.take(cos, sub_starts[have] + k, axis=0), out=part)
                worst[have] = part
        code = np.where(worst >= self.cos_delta_f[comp][:, None], np.uint8(VISIBLE), np.uint8(ANGLE))
        unsafe = np.flatnonzero(~safe[rows])
        if len(unsafe):
            # Range, then head limits, on the rows that may fail them; a feature takes the
            # lowest failing code of its points.
            ru = r[unsafe]
            rh = np.where((ru >= F32(se.range_min_mm)) & (ru <= F32(se.range_max_mm)),
                          np.uint8(255), np.uint8(RANGE))
            if self.limit_el or self.limit_az:
                pu = rows[unsafe]
                dz = qh[pu, 2].astype(F32)[:, None] - z_row * F32(wh[2])
                dxy = ((qh[pu, 0].astype(F32)[:, None] - z_row * F32(wh[0]),
                        qh[pu, 1].astype(F32)[:, None] - z_row * F32(wh[1])) if self.limit_az else None)
                ok_head = self._limits(dz, ru, dxy)
                if ok_head is not None:
                    rh = np.where(ok_head | (rh != 255), rh, np.uint8(HEAD_LIMIT))
            # Row of each unsafe point in ``code`` (its feature among ``comp``).
            frow = unsafe if sub_starts is None else np.searchsorted(sub_starts, unsafe, side="right") - 1
            fail = np.full(code.shape, np.uint8(255))
            np.minimum.at(fail, frow, rh)
            # RANGE and HEAD_LIMIT (1, 2) come before ANGLE (3): they win where they occur.
            code = np.where(fail != 255, fail, code)
        fstat[comp] = code
        self.feat_status[idx] = fstat.T
        with np.errstate(invalid="ignore"):
            inc = np.minimum(worst, F32(1.0))
            np.arccos(inc, out=inc)
            inc *= F32(180.0 / np.pi)
            inc[~(worst >= 0.0)] = np.nan
        finc[comp] = inc
        self.incidence[idx] = finc.T

        cand = code == VISIBLE
        if sub_starts is not None:
            cand = cand[np.repeat(np.arange(len(comp)), np.diff(np.append(sub_starts, len(rows))))]
        rr, zz = np.nonzero(cand)
        if len(rr) == 0:
            return
        pp, ii = np.take(rows, rr), zz
        lam_local = (lam_t - self.rot_centre).astype(F32)
        # np.take: ~8× faster than fancy indexing for row gathers.
        o = np.take(lam_local, ii, axis=0)
        d = np.take(self.pts_local, pp, axis=0)
        d -= o
        length = np.einsum("ij,ij->i", d, d)
        np.sqrt(length, out=length)
        d *= (F32(1.0) / length)[:, None]
        tol = F32(opt.target_tolerance_mm)
        origins, dirs, lens, ray_i, ray_p = o, d, length - tol, ii, pp
        if opt.robust and opt.robust_rays > 0:
            jo, jd, jl = self._feature_jitter(lam_t[ii], pts[pp], nrm[pp])
            m = opt.robust_rays
            origins = np.concatenate([o, (jo - self.rot_centre).astype(F32)])
            dirs = np.concatenate([d, jd.astype(F32)])
            lens = np.concatenate([lens, (jl - opt.target_tolerance_mm).astype(F32)])
            ray_i = np.concatenate([ii, np.repeat(ii, m)])
            ray_p = np.concatenate([pp, np.repeat(pp, m)])
        blocked = self._feature_rays_vs_spheres(origins, dirs, lens, ray_p, q, w, (zl, zh))
        # Static scene: only if the bundle's box (sources, targets in the cell frame) meets it.
        static: bool | tuple[NDArray[Any], NDArray[Any]] = False
        if self.sta is not None:
            tgt_c = self.centre + _rotate_rows(pts - self.centre, rot)
            slack = opt.robust_radius_mm if opt.robust else 0.0
            lo = np.minimum(lam_c.min(axis=0), tgt_c.min(axis=0)) - slack
            hi = np.maximum(lam_c.max(axis=0), tgt_c.max(axis=0)) + slack
            if self.sta.may_hit(lo, hi):
                static = True if self.sta_theta is not None else (
                    (lam_c - self.sta.centre).astype(F32)[ray_i], _rotate_rows(dirs, rot))
        self._queue(np.take(idx, ray_i), np.take(self.owner, ray_p), origins, dirs, lens, blocked, 0, theta,
                    static)

    def _feature_jitter(self, o: FloatArray, p: FloatArray, n: FloatArray
                        ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Robust-mode rays (table frame, float64): source → points robust_radius around p,
        on p's tangent plane; returns origins, unit directions, lengths (mm)."""
        m, rho = self.opt.robust_rays, self.opt.robust_radius_mm
        d = p - o
        d /= np.linalg.norm(d, axis=1)[:, None]
        e1, e2 = _perpendicular_basis(d, self.axis)
        phi = 2.0 * np.pi * np.arange(m) / m
        off = rho * (np.cos(phi)[None, :, None] * e1[:, None, :]
                     + np.sin(phi)[None, :, None] * e2[:, None, :])
        # Slide each offset point along the beam onto the tangent plane n·(x − p) = 0.
        nd = np.einsum("ij,ij->i", n, d)
        slide = -np.einsum("rmj,rj->rm", off, n) / nd[:, None]
        tgt = p[:, None, :] + off + slide[:, :, None] * d[:, None, :]
        dj = tgt - o[:, None, :]
        lj = np.linalg.norm(dj, axis=2)
        dj /= lj[:, :, None]
        return (np.repeat(o, m, axis=0), dj.reshape(-1, 3), lj.reshape(-1))

    def _feature_rays_vs_spheres(self, o: NDArray[Any], d: NDArray[Any], lens: NDArray[Any],
                                 ray_p: IntArray, q: FloatArray, w: FloatArray,
                                 z_lo_hi: tuple[float, float]) -> NDArray[np.bool_]:
        """Tooling spheres are solid: analytic tests, only for spheres near each beam's plane."""
        blocked = np.zeros(len(o), dtype=bool)
        if len(self.sph_r) == 0:
            return blocked
        # All beams to point k at this θ lie in the plane through p_k containing the source
        # line (direction w); a sphere farther than R from that plane cannot block them.
        plane = np.cross(q, w)
        plen = np.linalg.norm(plane, axis=1)
        slack = self.opt.robust_radius_mm if self.opt.robust else 0.0
        dist = np.abs(plane @ self.sph_c.T - np.einsum("kj,kj->k", plane, self.pts)[:, None])
        reach = self.sph_r + slack + 1e-3
        near = (dist <= reach[None, :] * plen[:, None]) | (plen[:, None] < 1e-9)
        # ... and they lie in the triangle (p_k, λ(z_lo), λ(z_hi)): its box, grown by R, must hold c.
        ends = np.stack([np.zeros_like(q), z_lo_hi[0] * w - q, z_lo_hi[1] * w - q])  # (3, P, 3) from p_k
        lo = self.pts + ends.min(axis=0)
        hi = self.pts + ends.max(axis=0)
        for s in range(len(self.sph_r)):
            near[:, s] &= np.all((self.sph_c[s] >= lo - reach[s]) & (self.sph_c[s] <= hi + reach[s]), axis=1)
        centres = self.sph_c - self.rot_centre
        near_any = near.any(axis=1)
        if not near_any.any():
            return blocked
        cand = np.flatnonzero(near_any[ray_p])
        cand_p = np.take(ray_p, cand)
        for j in np.flatnonzero(near.any(axis=0)):
            sel = cand[near[cand_p, j] & ~blocked[cand]]
            if len(sel):
                blocked[sel] = _ray_sphere_block(o[sel], d[sel], lens[sel], centres[j], self.sph_r[j])
        return blocked

    def _spheres(self, theta: float, idx: IntArray, rot: FloatArray, lam_t: FloatArray, lam_c: FloatArray,
                 head: FloatArray) -> None:
        se, opt = self.cell.sensor, self.opt
        c, rad = self.sph_c, self.sph_r
        to_c = c[None, :, :] - lam_t[:, None, :]  # (n, S, 3) table frame
        dist = np.linalg.norm(to_c, axis=2)
        ok_range = (dist >= se.range_min_mm) & (dist <= se.range_max_mm)
        dh = to_c @ head.T
        ok_head = self._limits(dh[..., 2], dist, (dh[..., 0], dh[..., 1]) if self.limit_az else None)
        code = np.zeros(dist.shape, dtype=np.uint8)
        if ok_head is not None:
            code[~ok_head] = HEAD_LIMIT
        code[~ok_range] = RANGE
        self.sph_status[idx] = code
        ii, jj = np.nonzero(code == VISIBLE)
        if len(ii) == 0:
            return
        o = lam_t[ii]
        centre, radius = c[jj], rad[jj]
        u = -to_c[ii, jj] / dist[ii, jj][:, None]  # centre → source
        tol = opt.target_tolerance_mm
        # Nominal ray: to the near pole (stopped R before the centre).
        rays_o, rays_d, rays_l, rays_i, rays_j = [o], [-u], [dist[ii, jj] - radius - tol], [ii], [jj]
        own_blocked = [np.zeros(len(ii), dtype=bool)]
        e1, e2 = _perpendicular_basis(u, self.axis)
        # Extra rays: (angle at the centre from the near pole (R,), count) per family.
        families: list[tuple[FloatArray, int]] = []
        if opt.sphere_rays > 0:
            families.append((np.full(len(ii), np.radians(opt.sphere_ray_angle_deg)), opt.sphere_rays))
        if opt.robust and opt.robust_rays > 0:
            # Robust jitter: points robust_radius (arc) around the near pole.
            families.append((np.minimum(opt.robust_radius_mm / radius, np.pi / 4), opt.robust_rays))
        for ang, m in families:
            phi = 2.0 * np.pi * np.arange(m) / m  # the first towards the table axis direction
            dirs_on = (np.cos(ang)[:, None, None] * u[:, None, :] + np.sin(ang)[:, None, None] * (
                np.cos(phi)[None, :, None] * e1[:, None, :] + np.sin(phi)[None, :, None] * e2[:, None, :]))
            tgt = centre[:, None, :] + radius[:, None, None] * dirs_on  # (R, m, 3) on the sphere
            dj = tgt - o[:, None, :]
            lj = np.linalg.norm(dj, axis=2)
            dj /= lj[:, :, None]
            # The point must face the source, or the sphere itself hides it.
            own = np.einsum("rmj,rmj->rm", dj, dirs_on) >= 0.0
            rays_o.append(np.repeat(o, m, axis=0))
            rays_d.append(dj.reshape(-1, 3))
            rays_l.append(lj.reshape(-1) - tol)
            rays_i.append(np.repeat(ii, m))
            rays_j.append(np.repeat(jj, m))
            own_blocked.append(own.reshape(-1))
        ro, rd, rl = np.concatenate(rays_o), np.concatenate(rays_d), np.concatenate(rays_l)
        ri, rj = np.concatenate(rays_i), np.concatenate(rays_j)
        blocked = np.concatenate(own_blocked)
        # The other spheres are solid obstacles: all rays × all spheres at once.
        free = np.flatnonzero(~blocked)
        if len(free) and len(rad) > 1:
            # Sphere k can block a ray from λ_i to sphere j only if it comes within R_k + R_j of
            # the segment λ_i → c_j (every such ray stays within R_j of that segment).
            rel = c[None, :, :] - lam_t[:, None, :]  # (n, S_k, 3) source → c_k
            s_par = np.clip(np.einsum("njx,nkx->njk", to_c, rel) / (dist * dist)[:, :, None], 0.0, 1.0)
            gap = rel[:, None, :, :] - s_par[:, :, :, None] * to_c[:, :, None, :]
            reach = rad[:, None] + rad[None, :] + 1.0  # (S_j, S_k), 1 mm slack
            near = np.einsum("njkx,njkx->njk", gap, gap) <= (reach * reach)[None]
            near[:, np.arange(len(rad)), np.arange(len(rad))] = False
            free = free[near.any(axis=2)[ri[free], rj[free]]]
        if len(free):
            hit = _rays_vs_balls(ro[free], rd[free], rl[free], c, rad)
            hit[np.arange(len(free)), rj[free]] = False  # a target's own sphere is handled above
            blocked[free] = hit.any(axis=1)
        static: bool | tuple[NDArray[Any], NDArray[Any]] = False
        if self.sta is not None:
            tgt_c = self.centre + _rotate_rows(c - self.centre, rot)
            lo = np.minimum(lam_c.min(axis=0), tgt_c.min(axis=0) - rad.max())
            hi = np.maximum(lam_c.max(axis=0), tgt_c.max(axis=0) + rad.max())
            if self.sta.may_hit(lo, hi):
                static = True if self.sta_theta is not None else (
                    (lam_c - self.sta.centre).astype(F32)[ri], _rotate_rows(rd.astype(F32), rot))
        self._queue(idx[ri], rj, (ro - self.rot_centre).astype(F32), rd.astype(F32), rl.astype(F32),
                    blocked, 1, theta, static)

    # -- ray batches --------------------------------------------------------------------
    def _queue(self, conf_idx: IntArray, target: IntArray, o: NDArray[Any], d: NDArray[Any],
               lens: NDArray[Any], pre_blocked: NDArray[np.bool_], kind: int, theta: float,
               static: bool | tuple[NDArray[Any], NDArray[Any]]) -> None:
        """``static``: whether the static scene may block these rays; its cell-frame rays
        (origins, directions) when it is not cast per θ in the table frame."""
        """Record analytic blocks now; queue the other rays (float32, scene frames)."""
        self.counts["rays_sphere_blocked"] += int(pre_blocked.sum())
        out = self.feat_blocked if kind == 0 else self.sph_blocked
        out[conf_idx[pre_blocked], target[pre_blocked]] = True
        dead = pre_blocked | ~(lens > 0)
        if dead.all():
            return
        if dead.any():  # marked, not compacted (a copy of every array): max = 0 is never blocked
            lens[dead] = 0.0
        if len(o) == 0:
            return
        batch: dict[str, Any] = {
            "conf": conf_idx.astype(np.int32), "target": target.astype(np.int32),
            "kind": np.full(len(o), kind, np.int8), "o": o, "d": d, "len": lens,
            "static": static is not False, "theta": theta}
        if isinstance(static, tuple):
            batch["o_cell"], batch["d_cell"] = static
        self.pending.append(batch)
        self.pending_rays += len(o)

    def _submit(self) -> None:
        """Queue the pending rays for casting in the background."""
        if not self.pending:
            return
        batches, self.pending, self.pending_rays = self.pending, [], 0
        while len(self._inflight) >= MAX_QUEUED:
            self._collect_one()
        self._inflight.append(self._casts.submit(self._cast_batches, batches))

    def _collect(self) -> None:
        while self._inflight:
            self._collect_one()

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

    def _cast_batches(self, batches: list[dict[str, Any]]
                      ) -> tuple[NDArray[Any], NDArray[Any], NDArray[Any]]:
        """Static geometry first, then the rotating scene for the rays still free."""
        def cat(key: str, sel: list[dict[str, Any]]) -> NDArray[Any]:
            return np.concatenate([b[key] for b in sel]) if len(sel) > 1 else sel[0][key]

        sizes = np.array([len(b["o"]) for b in batches])
        starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        blocked = np.zeros(int(sizes.sum()), dtype=bool)
        if self.sta_theta is not None:  # small static scene, in the table frame of each θ
            for b, a in zip(batches, starts, strict=True):
                if b["static"]:
                    caster = self.sta_theta.caster(b["theta"])
                    blocked[a:a + len(b["o"])] = self._cast(caster, "static", b["o"], b["d"], b["len"])
        elif self.sta is not None:  # static scene in the cell frame
            sel = [k for k, b in enumerate(batches) if b["static"]]
            if sel:
                chosen = [batches[k] for k in sel]
                hit = self._cast(self.sta.caster, "static", cat("o_cell", chosen), cat("d_cell", chosen),
                                 cat("len", chosen))
                index = np.concatenate([np.arange(starts[k], starts[k] + sizes[k]) for k in sel])
                blocked[index[hit]] = True
        if self.rot is not None:
            o, d, t = cat("o", batches), cat("d", batches), cat("len", batches)
            caster = self.rot.caster  # waits for the background build
            if blocked.any():  # rays the static scene blocks need no second cast (max = 0)
                blocked |= self._cast(caster, "rotating", o, d, np.where(blocked, F32(0.0), t))
            else:
                blocked = self._cast(caster, "rotating", o, d, t)
        hit_idx = np.flatnonzero(blocked)
        return cat("conf", batches)[hit_idx], cat("target", batches)[hit_idx], cat("kind", batches)[hit_idx]
