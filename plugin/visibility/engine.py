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

The parts, each tested alone, each in its module: :mod:`.targets`, the per-target tests
(:class:`Targets`, the arrays every test reads; the cheap-test kernel :func:`feature_tests`:
range, head limits, incidence of one θ group, no rays; :func:`feature_rays`); :mod:`.spheres`,
the sphere tests :func:`sphere_tests` and :func:`feature_rays_vs_spheres`; :mod:`.batches`,
the ray batches (background casts of ``_RayBatches`` over the scenes of ``_Scenes``, and
the scene cache); and here the public API (:func:`compute_visibility`,
:class:`VisibilityEngine`, :class:`Visibility`) and the driver ``_VisibilityRun`` that feeds
stacks of θ groups through them. Any configuration list
works, grid or not: each row depends only on its own (z, θ), so a subset of rows
(``lrplan.app.distributed``) gives the same rows.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..arrays import FloatArray, IntArray
from ..model.cell import Cell, validate_cell
from ..model.kinematics import Configurations, beam_sources, rotation_matrices
from .batches import MAX_QUEUED, RAY_CHUNK, _RayBatches, _Scenes, _StaticRays, clear_scene_cache
from .raycast import Caster
from .spheres import feature_rays_vs_spheres, sphere_tests
from .targets import (
    ANGLE,
    F32,
    HEAD_LIMIT,
    OCCLUDED,
    RANGE,
    REASONS,
    VISIBLE,
    FeatureTests,
    Rays,
    Targets,
    _Rows,
    feature_rays,
    feature_tests,
    stacked_feature_tests,
)

__all__ = ["ANGLE", "HEAD_LIMIT", "MAX_QUEUED", "OCCLUDED", "PAIR_CHUNK", "PROGRESS_STEPS", "RANGE",
           "RAY_CHUNK", "REASONS", "VISIBLE", "FeatureTests", "Progress", "Rays", "Targets", "Visibility",
           "VisibilityEngine", "clear_scene_cache", "compute_visibility", "feature_rays",
           "feature_rays_vs_spheres", "feature_tests", "progress_stacks", "source_line", "source_lines",
           "sphere_tests", "stacked_feature_tests", "theta_stacks"]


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

# Pairs (configurations × points) evaluated at once: bounds the temporaries.
PAIR_CHUNK = 1_500_000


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


def _rotate_rows(x: NDArray[Any], rot: FloatArray) -> NDArray[Any]:
    """Rows x (R,3) rotated by rot, one (3,3) for all or one per row (R,3,3): x @ rot.T,
    by columns (matmul is slow for K = 3)."""
    r = rot.astype(x.dtype)
    out = x[:, :1] * r[..., 0]
    out += x[:, 1:2] * r[..., 1]
    out += x[:, 2:3] * r[..., 2]
    return out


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
