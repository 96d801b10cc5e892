"""The per-target tests of visibility: what one feature point passes, before any ray.

:class:`Targets` holds the cell's targets and the instrument's limits as arrays (the one
input every test reads). The cheap-test kernel :func:`feature_tests` (and
:func:`stacked_feature_tests`, G θ groups at once) decides range, head limits and
incidence of every feature from a source line λ_t(z) = e + z·w, whole rows from the
z-range alone where it can; :func:`feature_rays` makes the :class:`Rays` of the pairs that
pass (plus the robust-mode jitter), which :mod:`.spheres` culls and :mod:`.batches` casts.
The status codes (``VISIBLE`` … ``OCCLUDED``) and their ``REASONS`` live here too.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..arrays import FloatArray, IntArray
from ..model.cell import Cell, Sensor, VisibilityOptions, feature_points

# Status codes in Visibility.feature_status / sphere_status (the first failing test wins,
# tested in this order: range, head limit, angle, occlusion).
VISIBLE, RANGE, HEAD_LIMIT, ANGLE, OCCLUDED = 0, 1, 2, 3, 4
REASONS = {VISIBLE: "visible", RANGE: "out of range", HEAD_LIMIT: "outside head limits",
           ANGLE: "incidence angle too large", OCCLUDED: "occluded"}

F32 = np.float32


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

    @functools.cached_property
    def pts_by_axis(self) -> FloatArray:
        """The points by coordinate (3, P), contiguous rows."""
        return np.ascontiguousarray(self.pts.T)

    @functools.cached_property
    def nrm_by_axis(self) -> FloatArray:
        """The normals by coordinate (3, P), contiguous rows."""
        return np.ascontiguousarray(self.nrm.T)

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
    components of d are qh − z·wh, ``wh`` per group (G, 3): rows g·P … g·P + P − 1 share it.
    ``qh`` (k, rows) holds the components the head limits read: (x, y, z) with azimuth
    limits, (z,) with elevation limits only, none without limits (z is always the last)."""

    b: FloatArray
    c: FloatArray
    dn: FloatArray
    perp2: FloatArray
    qh: FloatArray
    wh: FloatArray

    @classmethod
    def of(cls, t: Targets, e: FloatArray, w: FloatArray, head: FloatArray) -> _Line:
        """e, w (G, 3), head (G, 3, 3) of G groups → rows in (group, point) order.

        By coordinate on (G, P) arrays (a point's three components are far apart in memory
        otherwise): each row's sums in a fixed order, so a row's values do not depend on the
        other groups or points computed with it."""
        (px, py, pz), (nx, ny, nz) = t.pts_by_axis, t.nrm_by_axis
        qx, qy, qz = px[None, :] - e[:, :1], py[None, :] - e[:, 1:2], pz[None, :] - e[:, 2:]

        def dot(ax: FloatArray, ay: FloatArray, az: FloatArray, v: FloatArray) -> FloatArray:
            """(a · v) per row, v (G, 3) per group: ((x + y) + z)."""
            out = ax * v[:, :1]
            out += ay * v[:, 1:2]
            out += az * v[:, 2:]
            return out

        b = dot(qx, qy, qz, w)
        c = dot(nx[None, :], ny[None, :], nz[None, :], w)
        dn = nx[None, :] * qx
        dn += ny[None, :] * qy
        dn += nz[None, :] * qz
        perp2 = qx * qx
        perp2 += qz * qz  # (x² + z²) + y²
        perp2 += qy * qy
        perp2 -= b * b
        np.maximum(perp2, 0.0, out=perp2)
        axes = range(3) if t.limit_az else range(2, 3) if t.limit_el else range(0)
        qh = np.stack([dot(qx, qy, qz, head[:, k, :]).reshape(-1) for k in axes]) if len(axes) else \
            np.zeros((0, b.size))
        wh = np.matmul(head, w[:, :, None])[..., 0]
        return cls(b.reshape(-1), c.reshape(-1), dn.reshape(-1), perp2.reshape(-1), qh, wh)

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
    # Rounding is monotone, so each max/min below moved through a shared subtraction, or taken
    # per group, or decided by a constant's sign, is the very value of the per-row expression
    # it replaces (max(zl·c − dn, zh·c − dn) = max(zl·c, zh·c) − dn, …): the same bits.
    away = np.maximum(zl * c, zh * c)
    away -= dn
    away = (away < -1e-6).reshape(-1)
    to_lo, to_hi = zl - b, zh - b  # to the range's ends along the line (to_lo ≤ to_hi)
    r2_min = np.maximum(to_lo, np.minimum(to_hi, 0.0))  # = clip(b, zl, zh) − b
    r2_min *= r2_min
    r2_min += perp2
    np.abs(to_lo, out=to_lo)
    np.abs(to_hi, out=to_hi)
    r2_max = np.maximum(to_lo, to_hi, out=to_lo)
    r2_max *= r2_max  # = max((zl − b)², (zh − b)²)
    r2_max += perp2
    slack = 1e-5  # relative, ≫ float32 rounding of the per-pair tests
    safe = ((r2_min >= (se.range_min_mm * (1 + slack)) ** 2)
            & (r2_max <= (se.range_max_mm * (1 - slack)) ** 2))
    if t.limit_az:
        safe[:] = False
    elif t.limit_el:
        r_lo, r_hi = np.sqrt(r2_min), np.sqrt(r2_max)
        qz, wz = ln.grouped(ln.qh[-1]), ln.wh[:, 2:3]
        # the vertical component qz − z·wz over the range: its ends per group
        zw_lo, zw_hi = np.minimum(zl * wz, zh * wz), np.maximum(zl * wz, zh * wz)
        s_lo, s_hi = float(t.sin_el[0]), float(t.sin_el[1])
        pad = slack * r_hi
        # min(r_lo·s, r_hi·s) is r_lo·s for s ≥ 0, r_hi·s below (r_lo ≤ r_hi)
        top = (r_lo if s_hi >= 0.0 else r_hi) * s_hi
        top -= pad
        safe &= qz - zw_lo <= top
        bottom = (r_hi if s_lo >= 0.0 else r_lo) * s_lo
        bottom += pad
        safe &= qz - zw_hi >= bottom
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
        dz = qh[-1, pu].astype(F32)[:, None] - zu * wh[:, 2].astype(F32)[:, None]
        dxy = ((qh[0, pu].astype(F32)[:, None] - zu * wh[:, 0].astype(F32)[:, None],
                qh[1, pu].astype(F32)[:, None] - zu * wh[:, 1].astype(F32)[:, None]) if t.limit_az else None)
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
    row_group = rows // t.n_points  # per row, not per pair: the divisions once
    z_rows = zf if n_g == 1 else np.take(zf, row_group, axis=0)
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
    slot = np.take(row_group * n_z, rr) + zz if n_g > 1 else np.asarray(zz, np.int64)
    return FeatureTests(stacked(fstat), stacked(finc), slot, np.take(rows - row_group * t.n_points, rr))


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
