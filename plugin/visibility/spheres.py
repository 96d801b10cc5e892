"""The tooling spheres in the visibility tests: as targets and as obstacles.

As targets (s1): :func:`sphere_tests` gives each sphere's status by range and head
limits from every source and the rays to cast for the seen ones (near pole, hemisphere
and robust rays), those another sphere blocks marked. As obstacles:
:func:`feature_rays_vs_spheres` marks the feature rays a (solid) sphere blocks, by exact
analytic tests on the spheres near each beam's plane only. Both are pure functions over
:class:`~.targets.Targets` and :class:`~.targets.Rays`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..arrays import FloatArray, IntArray
from .targets import F32, HEAD_LIMIT, RANGE, VISIBLE, Rays, Targets, _perpendicular_basis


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
    # (rows, S) by coordinate, not plane @ c.T: a matrix product that size is handed to BLAS's
    # threads, which then spin for CPU time after it (the rows of scattered calls reach it)
    dist = plane[:, :1] * t.sph_c[None, :, 0]
    dist += plane[:, 1:2] * t.sph_c[None, :, 1]
    dist += plane[:, 2:3] * t.sph_c[None, :, 2]
    dist -= np.einsum("kj,kj->k", plane, pts)[:, None]
    np.abs(dist, out=dist)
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
