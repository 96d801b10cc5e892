"""Visibility of features and tooling spheres from every sampled configuration.

Implements docs/model.md: f1 (no occlusion), f2 (incidence ≤ Δ), instrument limits
(range, head azimuth/elevation), s1 (sphere seen, plus the hemisphere rays) and the
optional robust mode. The result is a :class:`Visibility`: boolean matrices
configurations × features and configurations × spheres, and what failed where.

How (see compute_visibility): configurations are grouped by θ. For one θ the beam source
moves on a line in the table frame, λ_t(z) = e + z·w, so range, incidence and head
limits of all (z, point) pairs are a few float32 array operations (point-major: a row is
one point at all z of the group). Groups of similar size are stacked
(:func:`theta_stacks`): a row is then one point at one θ, on that θ's own line, so the
many small groups of adaptive rounds (a few z per θ) share each numpy call. Whole rows
are decided from the z-range alone when the point faces away from the entire source
segment and meets range and head limits everywhere (about half the rows in an industrial
cell). Only pairs that pass are cast, in batches of ~1M rays: the rotating meshes form
ONE scene in the table frame (sources mapped by the inverse rotation); small static
geometry is rotated into each θ's table frame (one tiny scene per θ), larger static
geometry is one cell-frame scene; a static scene is skipped when the bundle's box meets
none of its triangles' boxes. Tooling spheres are exact analytic obstacles (culled per
point and per sphere pair before per-ray tests). The scenes are built in a background
thread while the first θ are tested; casts run in order on another thread, up to
MAX_QUEUED batches ahead; scenes are kept for the next call on the same meshes, and a
:class:`VisibilityEngine` keeps them (and the target arrays) for all its calls.
Precision: scene and rays are float32 relative to the rotating scene's centre; the
casters dilate triangles by a few µm so rays through shared edges/vertices are blocked.

The parts, each tested alone: :class:`Targets` (the arrays every test reads); the
cheap-test kernel :func:`feature_tests` (range, head limits, incidence of one θ group,
no rays) and :func:`feature_rays`; the sphere tests :func:`sphere_tests` and
:func:`feature_rays_vs_spheres`; the batching and threading :class:`_RayBatches`
(background casts) over the scenes of :class:`_Scenes`; and the driver
``_VisibilityRun`` that feeds stacks of θ groups through them. Any configuration list
works, grid or not: each row depends only on its own (z, θ), so a subset of rows
(``lrplan.app.distributed``) gives the same rows.
"""

from __future__ import annotations

import functools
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

from ..arrays import FloatArray, IntArray
from ..model.cell import (
    Cell,
    MeshPart,
    Sensor,
    Turntable,
    VisibilityOptions,
    feature_points,
    validate_cell,
)
from ..model.kinematics import Configurations, beam_sources, cell_to_table, rotation_matrices
from .raycast import (
    Caster,
    EmbreeCaster,
    default_edge_margin_mm,
    make_caster,
    resolve_engine,
    scene_centre,
)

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
    """Visibility of every feature and tooling sphere from every configuration (docs/model.md).

    ``engine``: "auto" (Embree when installed), "embree" or "numpy". ``progress(done,
    total)`` is called with the number of configurations done. ``ray_log``, when given,
    receives (caster, origins, directions, max_distance) of every ray batch cast, float32
    in the caster's own frame (benchmarks replay them with ``caster.occluded_raw``).

    Feature status: per point, the first failing test (range, head limit, angle,
    occlusion); per feature, the first test that any of its points fails (a feature is
    occluded only when all its points pass the other tests). Rays are cast only for
    features that pass range, head and angle at all their points.
    """
    t_start = time.perf_counter()
    return _VisibilityRun(VisibilityEngine(cell, engine), conf, progress, ray_log, t_start).run()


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
    """Rows x (R,3) rotated by rot, one (3,3) for all or one per row (R,3,3): x @ rot.T,
    by columns (matmul is slow for K = 3)."""
    r = rot.astype(x.dtype)
    out = x[:, :1] * r[..., 0]
    out += x[:, 1:2] * r[..., 1]
    out += x[:, 2:3] * r[..., 2]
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
            casters: list[Caster] = list(EmbreeCaster.poses(v_table, self.faces, edge_margin_mm=self.margin_mm,
                                                            centre=self.centre))
        else:
            casters = [make_caster(v, self.faces, self.engine, centre=self.centre, edge_margin_mm=self.margin_mm)
                       for v in v_table]
        self._casters.update(zip(new, casters, strict=True))

    def caster(self, theta: float) -> Caster:
        self.prepare(np.array([theta]))
        return self._casters[theta]


# ---------------------------------------------------------------------------------------
# The targets and limits every test reads
# ---------------------------------------------------------------------------------------

@dataclass
class Targets:
    """The cell's targets and the instrument's limits as arrays (mm, table frame).

    Feature points (P, 3) with unit normals and their feature (``owner``); per feature
    its first point (``starts``), point count and cos Δ; sphere centres (S, 3) and radii;
    the table axis and centre; the sensor frame and which head limits apply.
    """

    sensor: Sensor
    opt: VisibilityOptions
    pts: FloatArray
    nrm: FloatArray
    owner: IntArray
    starts: IntArray
    n_pts_f: IntArray
    cos_delta_f: NDArray[np.float32]
    sph_c: FloatArray
    sph_r: FloatArray
    axis: FloatArray
    centre: FloatArray
    frame: FloatArray
    limit_el: bool
    limit_az: bool
    sin_el: tuple[np.float32, np.float32]

    @property
    def n_points(self) -> int:
        return len(self.pts)

    @functools.cached_property
    def pts_rel_t(self) -> FloatArray:
        """The points about the table's centre, by coordinate (3, P)."""
        return np.ascontiguousarray((self.pts - self.centre).T)

    @property
    def n_feat(self) -> int:
        return len(self.starts)

    @property
    def single_point(self) -> bool:
        return self.n_points == self.n_feat

    @classmethod
    def of(cls, cell: Cell) -> Targets:
        pts, nrm, owner, delta = feature_points(cell)
        counts = [len(f.points_mm) for f in cell.features]
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64) if counts else \
            np.zeros(0, np.int64)
        se = cell.sensor
        return cls(
            sensor=se, opt=cell.visibility, pts=pts, nrm=nrm, owner=owner, starts=starts,
            n_pts_f=np.asarray(counts, dtype=np.int64),
            cos_delta_f=np.cos(np.radians(delta)).astype(F32)[starts],  # Δ is per feature
            sph_c=(np.array([s.center_mm for s in cell.spheres], dtype=np.float64)
                   if cell.spheres else np.zeros((0, 3))),
            sph_r=np.array([s.radius_mm for s in cell.spheres], dtype=np.float64),
            axis=cell.turntable.axis_direction, centre=cell.turntable.axis_point_mm,
            frame=np.eye(3) if se.frame is None else np.asarray(se.frame),
            limit_el=se.elevation_min_deg > -90.0 or se.elevation_max_deg < 90.0,
            limit_az=se.azimuth_min_deg > -180.0 or se.azimuth_max_deg < 180.0,
            sin_el=(F32(np.sin(np.radians(max(se.elevation_min_deg, -90.0)))),
                    F32(np.sin(np.radians(min(se.elevation_max_deg, 90.0))))))

    def head_ok(self, d_head_z: NDArray[Any], r: NDArray[Any],
                d_head_xy: tuple[NDArray[Any], NDArray[Any]] | None) -> NDArray[np.bool_] | None:
        """Head limits on beams (sensor-frame components, length r); None when unlimited."""
        se = self.sensor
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


# ---------------------------------------------------------------------------------------
# The cheap-test kernel: range, head limits and incidence of one θ group (no rays)
# ---------------------------------------------------------------------------------------

@dataclass
class FeatureTests:
    """The cheap tests of G stacked θ groups: status and incidence (G, n_z, F) of every
    feature, and the (slot, point) pairs that passed and need a ray (``ray_z``: the slot
    g·n_z + z of the group's z; with one group, the z index). Padded slots (z = NaN) fail."""

    status: NDArray[np.uint8]
    incidence: NDArray[np.float32]
    ray_z: IntArray
    ray_point: IntArray


@dataclass
class _Rows:
    """The bookkeeping of G θ groups stacked: rows are (group, point), features (group,
    feature), each block in the targets' order; per feature its first row, point count
    and cos Δ."""

    owner: IntArray
    starts: IntArray
    n_pts_f: IntArray
    cos_delta_f: NDArray[np.float32]
    single_point: bool

    @classmethod
    def of(cls, t: Targets, groups: int) -> _Rows:
        g = np.arange(groups)
        return cls((t.owner[None, :] + t.n_feat * g[:, None]).reshape(-1),
                   (t.starts[None, :] + t.n_points * g[:, None]).reshape(-1),
                   np.tile(t.n_pts_f, groups), np.tile(t.cos_delta_f, groups), t.single_point)


@dataclass
class _Line:
    """Per row (one point at one θ, float64), that θ's source line λ_t(z) = e + z·w in the
    table frame: d = p − λ_t = q − z·w, r² = (z − b)² + perp2, n·(λ − p) = z·c − dn; head
    components of d are qh − z·wh, ``wh`` per group (G, 3): rows g·P … g·P + P − 1 share it."""

    q: FloatArray
    b: FloatArray
    c: FloatArray
    dn: FloatArray
    perp2: FloatArray
    qh: FloatArray
    wh: FloatArray

    @classmethod
    def of(cls, t: Targets, e: FloatArray, w: FloatArray, head: FloatArray) -> _Line:
        """e, w (G, 3), head (G, 3, 3) of G groups → rows in (group, point) order."""
        p = t.n_points
        q3 = t.pts[None, :, :] - e[:, None, :]
        # batched matmul: per group the very sums (and rounding) of the 2-D products
        b = np.matmul(q3, w[:, :, None])[..., 0]
        c = np.matmul(t.nrm[None], w[:, :, None])[..., 0]
        dn = np.einsum("gpj,gpj->gp", np.broadcast_to(t.nrm, q3.shape), q3)
        perp2 = np.maximum(np.einsum("gpj,gpj->gp", q3, q3) - b * b, 0.0)
        qh = np.matmul(q3, head.transpose(0, 2, 1))
        wh = np.matmul(head, w[:, :, None])[..., 0]
        return cls(q3.reshape(-1, 3), b.reshape(-1), c.reshape(-1), dn.reshape(-1), perp2.reshape(-1),
                   qh.reshape(-1, 3), wh)

    def grouped(self, x: FloatArray) -> FloatArray:
        """A per-row array as (G, P): group by point."""
        return x.reshape(len(self.wh), -1)


def _whole_rows(t: Targets, rs: _Rows, ln: _Line, z_lo: FloatArray, z_hi: FloatArray
                ) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """(features decided for all z in [z_lo, z_hi] at once, rows safe from range/head
    failures); z_lo, z_hi per group (G,), the tests on (G, P) (each row its group's range).

    A feature is decided when a point faces away over the whole z-range (n·(λ − p) is
    linear in z) and all its points meet range and head limits everywhere (ANGLE, NaN).
    """
    se = t.sensor
    zl, zh = z_lo[:, None], z_hi[:, None]
    b, c, dn, perp2 = (ln.grouped(x) for x in (ln.b, ln.c, ln.dn, ln.perp2))
    away = (np.maximum(zl * c - dn, zh * c - dn) < -1e-6).reshape(-1)
    r2_min = (np.clip(b, zl, zh) - b) ** 2 + perp2
    r2_max = np.maximum((zl - b) ** 2, (zh - b) ** 2) + perp2
    slack = 1e-5  # relative, ≫ float32 rounding of the per-pair tests
    safe = ((r2_min >= (se.range_min_mm * (1 + slack)) ** 2)
            & (r2_max <= (se.range_max_mm * (1 - slack)) ** 2))
    if t.limit_az:
        safe[:] = False
    elif t.limit_el:
        r_lo, r_hi = np.sqrt(r2_min), np.sqrt(r2_max)
        qz, wz = ln.grouped(ln.qh[:, 2]), ln.wh[:, 2:3]
        dz_lo = np.minimum(qz - zl * wz, qz - zh * wz)
        dz_hi = np.maximum(qz - zl * wz, qz - zh * wz)
        s_lo, s_hi = float(t.sin_el[0]), float(t.sin_el[1])
        pad = slack * r_hi
        safe &= dz_hi <= np.minimum(r_lo * s_hi, r_hi * s_hi) - pad
        safe &= dz_lo >= np.maximum(r_lo * s_lo, r_hi * s_lo) + pad
    safe = safe.reshape(-1)
    if rs.single_point:
        return away & safe, safe
    return np.logical_or.reduceat(away, rs.starts) & np.logical_and.reduceat(safe, rs.starts), safe


def _worst_cosines(rs: _Rows, ln: _Line, z_rows: NDArray[np.float32], rows: IntArray, comp: IntArray,
                   sub_starts: IntArray | None) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Per pair (float32, point-major: rows × z; ``z_rows`` per row, or one row for all):
    the range r, and per feature of ``comp`` the smallest cos of incidence over its points."""
    r = z_rows - ln.b[rows].astype(F32)[:, None]
    r *= r
    r += ln.perp2[rows].astype(F32)[:, None]
    np.sqrt(r, out=r)
    cos = z_rows * ln.c[rows].astype(F32)[:, None]
    cos -= ln.dn[rows].astype(F32)[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        cos /= r
    if sub_starts is None:
        return r, cos
    # min over each feature's points: k-th points of the features that have them
    worst = np.take(cos, sub_starts, axis=0)
    n_pts = rs.n_pts_f[comp]
    for k in range(1, int(n_pts.max())):
        have = np.flatnonzero(n_pts > k)
        part = np.take(worst, have, axis=0)
        np.minimum(part, np.take(cos, sub_starts[have] + k, axis=0), out=part)
        worst[have] = part
    return r, worst


def _range_head_codes(t: Targets, ln: _Line, code: NDArray[np.uint8], r: NDArray[np.float32],
                      z_rows: NDArray[np.float32], rows: IntArray, unsafe: IntArray,
                      sub_starts: IntArray | None) -> NDArray[np.uint8]:
    """Range, then head limits, on the rows that may fail them; a feature takes the lowest
    failing code of its points (RANGE and HEAD_LIMIT come before ANGLE)."""
    se = t.sensor
    ru = r[unsafe]
    rh = np.where((ru >= F32(se.range_min_mm)) & (ru <= F32(se.range_max_mm)), np.uint8(255), np.uint8(RANGE))
    if t.limit_el or t.limit_az:
        pu = rows[unsafe]
        zu = z_rows[unsafe] if len(z_rows) > 1 else z_rows
        qh, wh = ln.qh, np.take(ln.wh, pu // t.n_points, axis=0)
        dz = qh[pu, 2].astype(F32)[:, None] - zu * wh[:, 2].astype(F32)[:, None]
        dxy = ((qh[pu, 0].astype(F32)[:, None] - zu * wh[:, 0].astype(F32)[:, None],
                qh[pu, 1].astype(F32)[:, None] - zu * wh[:, 1].astype(F32)[:, None]) if t.limit_az else None)
        ok_head = t.head_ok(dz, ru, dxy)
        if ok_head is not None:
            rh = np.where(ok_head | (rh != 255), rh, np.uint8(HEAD_LIMIT))
    # Row of each unsafe point in ``code`` (its feature among the computed ones).
    frow = unsafe if sub_starts is None else np.searchsorted(sub_starts, unsafe, side="right") - 1
    fail = np.full(code.shape, np.uint8(255))
    np.minimum.at(fail, frow, rh)
    return np.where(fail != 255, fail, code)


def feature_tests(t: Targets, z: FloatArray, e: FloatArray, w: FloatArray, head: FloatArray
                  ) -> FeatureTests:
    """Range, head limits and incidence of every feature from the sources λ_t(z) = e + z·w
    (table frame of one θ; ``head``: table-frame direction → sensor frame): status and
    incidence (n_z, F), ``ray_z`` indexing z."""
    z = np.asarray(z, dtype=np.float64)
    out = stacked_feature_tests(t, _Rows.of(t, 1), z[None, :], np.array([z.min()]), np.array([z.max()]),
                                e[None, :], w[None, :], head[None, :, :])
    return FeatureTests(out.status[0], out.incidence[0], out.ray_z, out.ray_point)


def stacked_feature_tests(t: Targets, rs: _Rows, z: FloatArray, z_lo: FloatArray, z_hi: FloatArray,
                          e: FloatArray, w: FloatArray, head: FloatArray) -> FeatureTests:
    """:func:`feature_tests` of G θ groups at once: z (G, n_z) padded with NaN, each group's
    z range (G,), e, w (G, 3), head (G, 3, 3); ``rs`` the stacked bookkeeping (:class:`_Rows`
    of G)."""
    ln = _Line.of(t, e, w, head)
    n_g, n_z = z.shape
    n_rows, n_feat = n_g * t.n_points, n_g * t.n_feat
    skip_f, safe = _whole_rows(t, rs, ln, z_lo, z_hi)
    comp = np.flatnonzero(~skip_f)
    fstat = np.full((n_feat, n_z), ANGLE, dtype=np.uint8)
    finc = np.full((n_feat, n_z), np.nan, dtype=np.float32)

    def stacked(a: NDArray[Any]) -> NDArray[Any]:  # (G·F, n_z) → (G, n_z, F)
        return a.reshape(n_g, t.n_feat, n_z).transpose(0, 2, 1)

    none = np.zeros(0, np.int64)
    if len(comp) == 0 or n_rows == 0:
        return FeatureTests(stacked(fstat), stacked(finc), none, none)
    if rs.single_point:
        rows, sub_starts = comp, None
    else:
        rows = np.flatnonzero(~skip_f[rs.owner])
        own = rs.owner[rows]
        sub_starts = np.flatnonzero(np.concatenate([[True], own[1:] != own[:-1]]))
    zf = z.astype(F32)
    z_rows = zf if n_g == 1 else np.take(zf, rows // t.n_points, axis=0)
    r, worst = _worst_cosines(rs, ln, z_rows, rows, comp, sub_starts)
    code = np.where(worst >= rs.cos_delta_f[comp][:, None], np.uint8(VISIBLE), np.uint8(ANGLE))
    unsafe = np.flatnonzero(~safe[rows])
    if len(unsafe):
        code = _range_head_codes(t, ln, code, r, z_rows, rows, unsafe, sub_starts)
    fstat[comp] = code
    with np.errstate(invalid="ignore"):
        inc = np.minimum(worst, F32(1.0))
        np.arccos(inc, out=inc)
        inc *= F32(180.0 / np.pi)
        inc[~(worst >= 0.0)] = np.nan
    finc[comp] = inc
    cand = code == VISIBLE
    if sub_starts is not None:
        cand = cand[np.repeat(np.arange(len(comp)), np.diff(np.append(sub_starts, len(rows))))]
    rr, zz = np.nonzero(cand)
    row = np.take(rows, rr)
    slot = (row // t.n_points) * n_z + zz if n_g > 1 else np.asarray(zz, np.int64)
    return FeatureTests(stacked(fstat), stacked(finc), slot, row % t.n_points)


def _feature_jitter(t: Targets, o: FloatArray, p: FloatArray, n: FloatArray
                    ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Robust-mode rays (table frame, float64): source → points robust_radius around p,
    on p's tangent plane; returns origins, unit directions, lengths (mm)."""
    m, rho = t.opt.robust_rays, t.opt.robust_radius_mm
    d = p - o
    d /= np.linalg.norm(d, axis=1)[:, None]
    e1, e2 = _perpendicular_basis(d, t.axis)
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


@dataclass
class Rays:
    """Rays of one θ group (float32, relative to the rotating scene's centre): origins,
    unit directions, lengths (mm), the configuration (index in the group) and the target
    (point or sphere) of each, and whether a sphere test already blocked it."""

    o: NDArray[np.float32]
    d: NDArray[np.float32]
    length: NDArray[np.float32]
    conf: IntArray
    target: IntArray
    blocked: NDArray[np.bool_]


def feature_rays(t: Targets, lam_t: FloatArray, rot_centre: FloatArray, ray_z: IntArray,
                 ray_point: IntArray) -> Rays:
    """The rays of the pairs that passed the cheap tests (plus the robust-mode jitter)."""
    opt = t.opt
    lam_local = (lam_t - rot_centre).astype(F32)
    # np.take: ~8× faster than fancy indexing for row gathers.
    o = np.take(lam_local, ray_z, axis=0)
    d = np.take((t.pts - rot_centre).astype(F32), ray_point, axis=0)
    d -= o
    length = np.einsum("ij,ij->i", d, d)
    np.sqrt(length, out=length)
    d *= (F32(1.0) / length)[:, None]
    tol = F32(opt.target_tolerance_mm)
    rays = Rays(o, d, length - tol, ray_z, ray_point, np.zeros(len(o), dtype=bool))
    if opt.robust and opt.robust_rays > 0:
        jo, jd, jl = _feature_jitter(t, lam_t[ray_z], t.pts[ray_point], t.nrm[ray_point])
        m = opt.robust_rays
        rays = Rays(np.concatenate([o, (jo - rot_centre).astype(F32)]), np.concatenate([d, jd.astype(F32)]),
                    np.concatenate([rays.length, (jl - opt.target_tolerance_mm).astype(F32)]),
                    np.concatenate([ray_z, np.repeat(ray_z, m)]),
                    np.concatenate([ray_point, np.repeat(ray_point, m)]), np.zeros(len(o) * (m + 1), bool))
    return rays


# ---------------------------------------------------------------------------------------
# The sphere tests: tooling spheres as targets (s1, hemisphere rays) and as obstacles
# ---------------------------------------------------------------------------------------

def feature_rays_vs_spheres(t: Targets, rays: Rays, rot_centre: FloatArray, e: FloatArray, w: FloatArray,
                            z_lo: FloatArray, z_hi: FloatArray, group: IntArray) -> NDArray[np.bool_]:
    """Feature rays blocked by a tooling sphere (solid): analytic tests, only for spheres
    near each beam's plane. ``rays`` relative to ``rot_centre``; G stacked θ groups with
    λ_t(z) = e + z·w, z in [z_lo, z_hi] (each (G, 3) / (G,)); ``group``: each ray's group."""
    blocked = np.zeros(len(rays.o), dtype=bool)
    if len(t.sph_r) == 0 or len(rays.o) == 0:
        return blocked
    # The (group, point) rows that have rays: the culling is per row, the tests per ray.
    ray_row = group * t.n_points + rays.target
    row_of = np.zeros(len(e) * t.n_points, dtype=np.int64)
    row_of[ray_row] = 1
    live = np.flatnonzero(row_of)
    row_of[live] = np.arange(len(live))
    g, p = live // t.n_points, live % t.n_points
    pts, wl = np.take(t.pts, p, axis=0), np.take(w, g, axis=0)
    q = pts - np.take(e, g, axis=0)
    # All beams to point k at one θ lie in the plane through p_k containing the source
    # line (direction w); a sphere farther than R from that plane cannot block them.
    plane = np.empty_like(q)  # q × w, as np.cross computes it
    for k in range(3):
        a, b = (k + 1) % 3, (k + 2) % 3
        plane[:, k] = q[:, a] * wl[:, b] - q[:, b] * wl[:, a]
    plen = np.linalg.norm(plane, axis=1)
    slack = t.opt.robust_radius_mm if t.opt.robust else 0.0
    dist = np.abs(plane @ t.sph_c.T - np.einsum("kj,kj->k", plane, pts)[:, None])
    reach = t.sph_r + slack + 1e-3
    near = (dist <= reach[None, :] * plen[:, None]) | (plen[:, None] < 1e-9)
    # ... and they lie in the triangle (p_k, λ(z_lo), λ(z_hi)): its box, grown by R, must hold
    # c (tested on the rows some sphere's plane test kept).
    hot = np.flatnonzero(near.any(axis=1))
    if len(hot) == 0:
        return blocked
    gh, qh, wh, ph = g[hot], q[hot], wl[hot], pts[hot]
    to_lo, to_hi = z_lo[gh][:, None] * wh - qh, z_hi[gh][:, None] * wh - qh
    lo = ph + np.minimum(np.minimum(to_lo, to_hi), 0.0)
    hi = ph + np.maximum(np.maximum(to_lo, to_hi), 0.0)
    near_hot = near[hot]
    for k in range(3):  # (rows, S) per coordinate: no reduction over a short axis
        c_k = t.sph_c[None, :, k]
        near_hot &= (c_k >= lo[:, k:k + 1] - reach[None, :]) & (c_k <= hi[:, k:k + 1] + reach[None, :])
    near[hot] = near_hot
    centres = t.sph_c - rot_centre
    near_any = near.any(axis=1)
    if not near_any.any():
        return blocked
    ray_row = np.take(row_of, ray_row)
    cand = np.flatnonzero(near_any[ray_row])
    cand_row = np.take(ray_row, cand)
    for j in np.flatnonzero(near.any(axis=0)):
        sel = cand[near[cand_row, j] & ~blocked[cand]]
        if len(sel):
            blocked[sel] = _ray_sphere_block(rays.o[sel], rays.d[sel], rays.length[sel], centres[j],
                                             t.sph_r[j])
    return blocked


def _sphere_ray_families(t: Targets, o: FloatArray, centre: FloatArray, radius: FloatArray,
                         u: FloatArray) -> list[tuple[FloatArray, FloatArray, FloatArray, NDArray[np.bool_]]]:
    """The extra rays to points on each seen sphere (hemisphere rays, robust jitter): per
    family (origins, unit directions, lengths to the point, whether the sphere hides it)."""
    opt = t.opt
    e1, e2 = _perpendicular_basis(u, t.axis)
    # (angle at the centre from the near pole (R,), count) per family.
    families: list[tuple[FloatArray, int]] = []
    if opt.sphere_rays > 0:
        families.append((np.full(len(o), np.radians(opt.sphere_ray_angle_deg)), opt.sphere_rays))
    if opt.robust and opt.robust_rays > 0:
        # Robust jitter: points robust_radius (arc) around the near pole.
        families.append((np.minimum(opt.robust_radius_mm / radius, np.pi / 4), opt.robust_rays))
    out = []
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
        out.append((np.repeat(o, m, axis=0), dj.reshape(-1, 3), lj.reshape(-1), own.reshape(-1)))
    return out


def _spheres_hide_spheres(t: Targets, lam_t: FloatArray, to_c: FloatArray, dist: FloatArray,
                          ro: FloatArray, rd: FloatArray, rl: FloatArray, ri: IntArray, rj: IntArray,
                          blocked: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """``blocked`` plus the rays another (solid) sphere blocks: all rays × all spheres."""
    c, rad = t.sph_c, t.sph_r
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
    return blocked


def sphere_tests(t: Targets, lam_t: FloatArray, head: FloatArray, rot_centre: FloatArray
                 ) -> tuple[NDArray[np.uint8], Rays]:
    """Status (n, S) of every sphere from the sources ``lam_t`` (n, 3; table frame of one θ,
    or each of its own θ with ``head`` per source (n, 3, 3)) by
    range and head limits, and the rays to cast for the seen ones (near pole, hemisphere
    and robust rays), those that a sphere blocks marked."""
    se = t.sensor
    c, rad = t.sph_c, t.sph_r
    to_c = c[None, :, :] - lam_t[:, None, :]  # (n, S, 3) table frame
    dist = np.linalg.norm(to_c, axis=2)
    ok_range = (dist >= se.range_min_mm) & (dist <= se.range_max_mm)
    dh = to_c @ head.T if head.ndim == 2 else np.matmul(to_c, head.transpose(0, 2, 1))  # per source
    ok_head = t.head_ok(dh[..., 2], dist, (dh[..., 0], dh[..., 1]) if t.limit_az else None)
    code = np.zeros(dist.shape, dtype=np.uint8)
    if ok_head is not None:
        code[~ok_head] = HEAD_LIMIT
    code[~ok_range] = RANGE
    ii, jj = np.nonzero(code == VISIBLE)
    o = lam_t[ii]
    centre, radius = c[jj], rad[jj]
    u = -to_c[ii, jj] / dist[ii, jj][:, None]  # centre → source
    tol = t.opt.target_tolerance_mm
    # Nominal ray: to the near pole (stopped R before the centre).
    parts = [(o, -u, dist[ii, jj] - radius, np.zeros(len(ii), dtype=bool))]
    parts += _sphere_ray_families(t, o, centre, radius, u) if len(ii) else []
    reps = [len(p[0]) // max(1, len(ii)) for p in parts]
    ro, rd = np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
    rl = np.concatenate([p[2] for p in parts]) - tol
    ri = np.concatenate([np.repeat(ii, k) for k in reps])
    rj = np.concatenate([np.repeat(jj, k) for k in reps])
    blocked = _spheres_hide_spheres(t, lam_t, to_c, dist, ro, rd, rl, ri, rj,
                                    np.concatenate([p[3] for p in parts]))
    return code, Rays((ro - rot_centre).astype(F32), rd.astype(F32), rl.astype(F32), ri, rj, blocked)


# ---------------------------------------------------------------------------------------
# Batching and threading: scenes built in the background, rays cast in batches
# ---------------------------------------------------------------------------------------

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
            cat = {k: np.concatenate([b[k][b["static"].mask] for b, _ in with_static]) for k in ("o", "d", "len")}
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


# ---------------------------------------------------------------------------------------
# The driver: θ groups stacked through the tests, rays to the batches, matrices assembled
# ---------------------------------------------------------------------------------------

def source_lines(cell: Cell, t: Targets, theta_deg: FloatArray
                 ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """At table angles θ (degrees, (G,)): the rotations (G, 3, 3), the beam source lines in
    the table frame λ_t(z) = e + z·w (affine in z, mm; e, w (G, 3)), and ``head`` (G, 3, 3):
    table-frame direction → sensor frame."""
    rot = rotation_matrices(np.asarray(theta_deg, dtype=np.float64), t.axis)
    rot_t = rot.transpose(0, 2, 1)
    src0 = beam_sources(cell, np.zeros(1))[0]
    e = t.centre + np.matmul(rot_t, (src0 - t.centre)[:, None])[..., 0]
    w = np.matmul(rot_t, cell.track.direction[:, None])[..., 0]
    return rot, e, w, np.matmul(t.frame, rot)


def source_line(cell: Cell, t: Targets, theta: float
                ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """:func:`source_lines` at one θ (degrees): rot (3, 3), e, w (3,), head (3, 3)."""
    rot, e, w, head = source_lines(cell, t, np.array([theta]))
    return rot[0], e[0], w[0], head[0]


#: a visibility run with a progress callback reports at least this many steps
PROGRESS_STEPS = 10


def progress_stacks(stacks: list[tuple[FloatArray, IntArray]], steps: int = PROGRESS_STEPS
                    ) -> list[tuple[FloatArray, IntArray]]:
    """The stacks cut along z into at least ``steps`` pieces, so that a small cell's progress
    moves too (each configuration is tested alone: the same results, a few more numpy calls)."""
    if len(stacks) >= steps:
        return stacks
    per = -(-steps // max(1, len(stacks)))
    out: list[tuple[FloatArray, IntArray]] = []
    for theta, idx in stacks:
        for cols in np.array_split(np.arange(idx.shape[1]), min(per, idx.shape[1])):
            piece = idx[:, cols]
            rows = (piece >= 0).any(axis=1)
            if rows.any():
                out.append((theta[rows], piece[rows]))
    return out


def theta_stacks(theta_deg: FloatArray, pair_cost: int) -> list[tuple[FloatArray, IntArray]]:
    """The configurations grouped by θ, groups cut to PAIR_CHUNK pairs (``pair_cost`` pairs
    per configuration) and packed into stacks of groups of similar size (padding ≤ 1/3):
    per stack the θ of each group (G,) and its configuration indices (G, n_z), −1 padded.

    Small groups (adaptive rounds: a few z per θ) share their numpy calls this way; each
    group is still tested on its own source line."""
    values, inverse = np.unique(np.asarray(theta_deg, dtype=np.float64), return_inverse=True)
    order = np.argsort(inverse, kind="stable")
    bounds = np.searchsorted(inverse[order], np.arange(len(values) + 1))
    per_chunk = max(1, PAIR_CHUNK // max(1, pair_cost))
    pieces = -(-np.diff(bounds) // per_chunk)
    group = np.repeat(np.arange(len(values)), pieces)
    piece = np.arange(len(group)) - np.repeat(np.cumsum(pieces) - pieces, pieces)  # within its group
    start = bounds[group] + per_chunk * piece
    length = np.minimum(per_chunk, bounds[group + 1] - start)
    by_size = np.lexsort((group, -length))
    neg_sorted = -length[by_size]  # ascending
    stacks: list[tuple[FloatArray, IntArray]] = []
    a = 0
    while a < len(by_size):  # one pass per stack: its widest group sets its width
        width = int(length[by_size[a]])
        most = max(1, PAIR_CHUNK // max(1, width * pair_cost))
        b = min(a + most, int(np.searchsorted(neg_sorted, -2.0 * width / 3.0, side="right")))
        part = by_size[a:b]
        cols = np.arange(width)
        pos = start[part][:, None] + cols[None, :]
        inside = cols[None, :] < length[part][:, None]
        stacks.append((values[group[part]], np.where(inside, order[np.minimum(pos, len(order) - 1)], -1)))
        a = b
    return stacks


class VisibilityEngine:
    """Visibility of one cell from any configurations, its ray scenes and target arrays
    made once: calls on the same cell (adaptive rounds, the lattice certificate) reuse
    them. The cell must not change between calls. :func:`compute_visibility` is one call
    of a fresh engine."""

    def __init__(self, cell: Cell, engine: str = "auto") -> None:
        validate_cell(cell)
        self.cell = cell
        self.targets = Targets.of(cell)
        self.scenes = _Scenes(cell, engine)
        self._rows: dict[int, _Rows] = {}

    @classmethod
    def of(cls, cell: Cell, engine: str | VisibilityEngine) -> VisibilityEngine:
        """``engine`` itself when it is an engine (of this very cell), else a new engine
        with that ray engine ("auto", "embree", "numpy")."""
        if isinstance(engine, str):
            return cls(cell, engine)
        if engine.cell is not cell:
            raise ValueError("a VisibilityEngine answers for the cell it was made for only")
        return engine

    @property
    def engine(self) -> str:
        """The ray engine's name ("embree" or "numpy")."""
        return self.scenes.engine

    def rows(self, groups: int) -> _Rows:
        """The stacked bookkeeping of ``groups`` θ groups (kept: stacks repeat their sizes)."""
        if groups not in self._rows:
            self._rows[groups] = _Rows.of(self.targets, groups)
        return self._rows[groups]

    def compute(self, conf: Configurations, *, progress: Progress | None = None,
                ray_log: list[tuple[Caster, Any, Any, Any]] | None = None) -> Visibility:
        """As :func:`compute_visibility` on this engine's cell."""
        return _VisibilityRun(self, conf, progress, ray_log, time.perf_counter()).run()


class _VisibilityRun:
    """One visibility computation: cheap tests per stack of θ groups, rays batched across."""

    def __init__(self, eng: VisibilityEngine, conf: Configurations, progress: Progress | None,
                 ray_log: list[tuple[Caster, Any, Any, Any]] | None, t_start: float) -> None:
        self.eng, self.cell, self.conf, self.progress, self.t_start = eng, eng.cell, conf, progress, t_start
        self.t = eng.targets
        n, f, s = len(conf), len(self.cell.features), len(self.cell.spheres)
        self.rays = _RayBatches(eng.scenes, (n, f, s), ray_log)
        self.feat_status = np.zeros((n, f), dtype=np.uint8)
        self.sph_status = np.zeros((n, s), dtype=np.uint8)
        self.incidence = np.full((n, f), np.nan, dtype=np.float32)

    def run(self) -> Visibility:
        conf, n = self.conf, len(self.conf)
        done = 0
        stacks = theta_stacks(conf.theta_deg, self.t.n_points + 8 * len(self.cell.spheres))
        if self.progress:
            stacks = progress_stacks(stacks)
            self.progress(0, n)
        try:
            for theta, idx in stacks:
                self._stack(theta, idx)
                done += int(np.count_nonzero(idx >= 0))
                if self.progress and done < n:
                    self.progress(done, n)
            self.rays.finish()
        finally:
            self.rays.close()
        self.feat_status[self.rays.feat_blocked & (self.feat_status == VISIBLE)] = OCCLUDED
        self.sph_status[self.rays.sph_blocked & (self.sph_status == VISIBLE)] = OCCLUDED
        if self.progress:
            self.progress(n, n)
        return Visibility(conf, self.feat_status == VISIBLE, self.sph_status == VISIBLE,
                          self.incidence, self.feat_status, self.sph_status, self._stats())

    def _stats(self) -> dict[str, float | int | str]:
        rays, cell, n = self.rays, self.cell, len(self.conf)
        sc = self.eng.scenes
        build_s, ready = sc.build_seconds()
        seconds = time.perf_counter() - self.t_start
        stats: dict[str, float | int | str] = {
            "engine": sc.engine, "seconds": seconds, "seconds_cast": rays.cast_s,
            "seconds_build": build_s, "scene_from_cache": int(ready),
            "configurations": n, "features": self.t.n_feat,
            "points": self.t.n_points, "spheres": len(cell.spheres),
            "triangles": cell.n_triangles,
            "triangles_rotating": sc.rot.caster.n_triangles if sc.rot else 0,
            "triangles_static": sum(m.n_triangles for m in cell.meshes if not m.rotating),
            **rays.counts, **rays.cast_split,
        }
        stats["rays_per_second"] = rays.counts["rays"] / seconds if seconds > 0 else 0.0
        log.info("visibility: %d configurations × %d features, %d rays in %.2f s (%s)",
                 n, self.t.n_feat, rays.counts["rays"], seconds, sc.engine)
        return stats

    # -- one stack: G θ groups, each with up to n_z heights ----------------------------
    def _stack(self, theta: FloatArray, idx: IntArray) -> None:
        valid = idx >= 0
        z = np.where(valid, self.conf.z_mm[np.maximum(idx, 0)], np.nan)  # (G, n_z)
        g = _StackGeometry.of(self.cell, self.t, theta, idx, z)
        if self.t.n_points:
            self._features(g)
        if len(self.cell.spheres):
            self._spheres(g)

    def _static(self, g: _StackGeometry, tgt_lo: FloatArray, tgt_hi: FloatArray, rays: Rays,
                group: IntArray) -> _StaticRays | None:
        """Which rays the static scene may block: those of groups whose bundle's cell-frame
        box (sources, targets (G, 3) boxes) meets it."""
        sc = self.eng.scenes
        hit = sc.static_hits(np.minimum(g.src_lo, tgt_lo), np.maximum(g.src_hi, tgt_hi))
        if not hit.any():
            return None
        mask = hit[group]
        if sc.sta_theta is not None:
            return _StaticRays(mask, theta=g.theta[group])
        sel = np.flatnonzero(mask)
        assert sc.sta is not None
        o_cell = (g.lam_c - sc.sta.centre).astype(F32)[np.take(rays.conf, sel)]
        return _StaticRays(mask, o_cell=o_cell, d_cell=_rotate_rows(rays.d[sel], g.rot[group[sel]]))

    def _features(self, g: _StackGeometry) -> None:
        t, batches, rot_centre = self.t, self.rays, self.eng.scenes.rot_centre
        valid = g.idx >= 0
        batches.counts["pairs"] += int(valid.sum()) * t.n_points
        tests = stacked_feature_tests(t, self.eng.rows(len(g.theta)), g.z, g.z_lo, g.z_hi, g.e, g.w, g.head)
        self.feat_status[g.idx[valid]] = tests.status[valid]
        self.incidence[g.idx[valid]] = tests.incidence[valid]
        if len(tests.ray_z) == 0:
            return
        rays = feature_rays(t, g.lam_t.reshape(-1, 3), rot_centre, tests.ray_z, tests.ray_point)
        group = rays.conf // g.idx.shape[1]
        rays.blocked = feature_rays_vs_spheres(t, rays, rot_centre, g.e, g.w, g.z_lo, g.z_hi, group)
        # Static scene: only if the bundle's box (sources, targets in the cell frame) meets it;
        # the targets by coordinate (G, 3, P), so their box reduces along contiguous rows.
        tgt_c = np.matmul(g.rot, t.pts_rel_t)
        slack = t.opt.robust_radius_mm if t.opt.robust else 0.0
        static = self._static(g, t.centre + tgt_c.min(axis=2) - slack, t.centre + tgt_c.max(axis=2) + slack,
                              rays, group)
        rays.target = np.take(t.owner, rays.target)  # the batches want feature indices
        batches.queue(np.take(g.idx.reshape(-1), rays.conf), rays, 0, static)

    def _spheres(self, g: _StackGeometry) -> None:
        t, batches = self.t, self.rays
        valid = g.idx >= 0
        slots = np.flatnonzero(valid.reshape(-1))
        src_group = slots // g.idx.shape[1]
        code, rays = sphere_tests(t, g.lam_t.reshape(-1, 3)[slots], g.head[src_group],
                                  self.eng.scenes.rot_centre)
        self.sph_status[g.idx[valid]] = code
        if len(rays.o) == 0:
            return
        c, rad = t.sph_c, t.sph_r
        tgt_c = t.centre + np.matmul(c - t.centre, g.rot.transpose(0, 2, 1))  # (G, S, 3)
        group = np.take(src_group, rays.conf)
        slot = np.take(slots, rays.conf)
        rays.conf = slot  # as feature rays: the (group, z) slot
        static = self._static(g, tgt_c.min(axis=1) - rad.max(), tgt_c.max(axis=1) + rad.max(), rays, group)
        batches.queue(np.take(g.idx.reshape(-1), slot), rays, 1, static)


@dataclass
class _StackGeometry:
    """The source geometry of one stack of G θ groups: per group its θ (degrees), rotation,
    source line e + z·w and head matrix (table frame), z range (mm); per slot (G, n_z) the
    configuration index (−1: padding), z, λ_t (G, n_z, 3) and λ in the cell frame (G·n_z, 3);
    the cell-frame box of each group's sources."""

    theta: FloatArray
    idx: IntArray
    z: FloatArray
    rot: FloatArray
    e: FloatArray
    w: FloatArray
    head: FloatArray
    z_lo: FloatArray
    z_hi: FloatArray
    lam_t: FloatArray
    lam_c: FloatArray
    src_lo: FloatArray
    src_hi: FloatArray

    @classmethod
    def of(cls, cell: Cell, t: Targets, theta: FloatArray, idx: IntArray, z: FloatArray) -> _StackGeometry:
        rot, e, w, head = source_lines(cell, t, theta)
        with np.errstate(invalid="ignore"):
            z_lo, z_hi = np.nanmin(z, axis=1), np.nanmax(z, axis=1)
        lam_t = e[:, None, :] + z[:, :, None] * w[:, None, :]
        lam_c = beam_sources(cell, z.reshape(-1))
        # λ is affine in z: each group's box is that of its two ends
        ends = beam_sources(cell, np.concatenate([z_lo, z_hi])).reshape(2, len(theta), 3)
        return cls(theta, idx, z, rot, e, w, head, z_lo, z_hi, lam_t, lam_c, ends.min(axis=0),
                   ends.max(axis=0))
