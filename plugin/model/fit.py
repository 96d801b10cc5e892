"""Least-squares fits of the features lrplan plans: line, plane, circle (in 3-D), sphere,
cylinder and slot, through measured points (mm).

Each fit minimises the sum of squared orthogonal (geometric) distances, the Gaussian
criterion of ISO 10360-6 for the reference software of coordinate measuring machines:
an algebraic start, then Gauss-Newton on the geometric residuals. They are here so a
program's hits can be checked to determine the feature it declares (the fit-back test)
and so the strategy can refuse a hit pattern that does not (e.g. coplanar cylinder hits).
Pure numpy; a fit needs at least the feature's number of degrees of freedom in points
and raises ValueError with fewer or with a degenerate pattern.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..arrays import FloatArray


@dataclass(frozen=True)
class Fit:
    """A fitted feature: ``centre`` (a point on a plane or an axis; a circle's, sphere's or
    slot's centre), unit ``direction`` (plane normal, circle/cylinder axis, slot face normal;
    zero for a sphere), ``diameter`` (0 for a plane; a slot's width), ``length`` (a slot's
    end-to-end length, else 0), ``length_direction`` (a slot's), and ``rms`` of the
    orthogonal residuals."""

    centre: FloatArray
    direction: FloatArray
    diameter: float
    rms: float
    length: float = 0.0
    length_direction: FloatArray | None = None


def _points(points: FloatArray, at_least: int, what: str) -> FloatArray:
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(p) < at_least:
        raise ValueError(f"a {what} needs at least {at_least} points, got {len(p)}")
    return p


def _perpendicular(axis: FloatArray) -> tuple[FloatArray, FloatArray]:
    ref = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(axis, ref)
    u /= np.linalg.norm(u)
    return u, np.cross(axis, u)


def fit_line(points: FloatArray) -> Fit:
    """Total least squares: the centroid and the largest principal direction (a line's
    ``length`` is the hits' extent along it)."""
    p = _points(points, 2, "line")
    c = p.mean(axis=0)
    _, s, vt = np.linalg.svd(p - c)
    if s[0] <= 1e-9 * max(float(np.abs(p).max()), 1.0):
        raise ValueError("the points coincide: no line is determined")
    d = vt[0]
    w = p - c
    res = np.linalg.norm(w - np.outer(w @ d, d), axis=1)
    return Fit(c, d, 0.0, float(np.sqrt(np.mean(res**2))), float(np.ptp(w @ d)))


def fit_plane(points: FloatArray) -> Fit:
    """Total least squares: the centroid and the smallest principal direction."""
    p = _points(points, 3, "plane")
    c = p.mean(axis=0)
    _, s, vt = np.linalg.svd(p - c)
    if s[1] <= 1e-9 * max(s[0], 1e-300):
        raise ValueError("the points are collinear: no plane is determined")
    n = vt[2]
    return Fit(c, n, 0.0, float(np.sqrt(np.mean(((p - c) @ n) ** 2))))


def _gauss_newton(
    residual: Callable[[FloatArray], FloatArray], x0: FloatArray, iterations: int = 50
) -> FloatArray:
    """Minimise ‖residual(x)‖² from x0 by Gauss-Newton with a numerical Jacobian and step halving."""
    x = np.asarray(x0, dtype=np.float64)
    r = residual(x)
    cost = float(r @ r)
    for _ in range(iterations):
        h = 1e-7 * np.maximum(1.0, np.abs(x))
        jac = np.stack([(residual(x + h[k] * np.eye(len(x))[k]) - r) / h[k] for k in range(len(x))], axis=1)
        step = np.linalg.lstsq(jac, -r, rcond=None)[0]
        t = 1.0
        while t > 1e-6:
            cand = x + t * step
            rc = residual(cand)
            if float(rc @ rc) <= cost:
                break
            t /= 2
        else:
            break
        done = float(np.max(np.abs(t * step))) < 1e-12 * max(1.0, float(np.max(np.abs(x))))
        x, r, cost = cand, rc, float(rc @ rc)
        if done:
            break
    return x


def _circle_2d(uv: FloatArray) -> tuple[FloatArray, float]:
    """Geometric circle fit in a plane: Kåsa's algebraic start, then Gauss-Newton."""
    a = np.c_[2 * uv, np.ones(len(uv))]
    sol = np.linalg.lstsq(a, (uv**2).sum(axis=1), rcond=None)[0]
    x0 = np.r_[sol[:2], np.sqrt(max(sol[2] + sol[:2] @ sol[:2], 1e-12))]
    x = _gauss_newton(lambda q: np.linalg.norm(uv - q[:2], axis=1) - q[2], x0)
    return x[:2], float(abs(x[2]))


def fit_circle(points: FloatArray) -> Fit:
    """A circle in space: the best-fit plane, then the geometric circle in it (the in-plane
    residuals; the out-of-plane ones are the plane's)."""
    p = _points(points, 3, "circle")
    plane = fit_plane(p)
    u, v = _perpendicular(plane.direction)
    uv = np.c_[(p - plane.centre) @ u, (p - plane.centre) @ v]
    centre, radius = _circle_2d(uv)
    c3 = plane.centre + centre[0] * u + centre[1] * v
    res = np.linalg.norm(uv - centre, axis=1) - radius
    return Fit(
        c3, plane.direction, 2 * radius, float(np.sqrt(np.mean(res**2 + ((p - c3) @ plane.direction) ** 2)))
    )


def fit_sphere(points: FloatArray) -> Fit:
    """Linear (algebraic) start, then Gauss-Newton on the distances to the sphere."""
    p = _points(points, 4, "sphere")
    s = np.linalg.svd(p - p.mean(axis=0), compute_uv=False)
    if s[2] <= 1e-9 * max(s[0], 1e-300):
        raise ValueError("the points are coplanar: no sphere is determined")
    a = np.c_[2 * p, np.ones(len(p))]
    sol = np.linalg.lstsq(a, (p**2).sum(axis=1), rcond=None)[0]
    x0 = np.r_[sol[:3], np.sqrt(max(sol[3] + sol[:3] @ sol[:3], 1e-12))]
    x = _gauss_newton(lambda q: np.linalg.norm(p - q[:3], axis=1) - q[3], x0)
    res = np.linalg.norm(p - x[:3], axis=1) - x[3]
    return Fit(x[:3], np.zeros(3), 2 * float(abs(x[3])), float(np.sqrt(np.mean(res**2))))


def fit_cylinder(points: FloatArray, axis_guess: FloatArray) -> Fit:
    """A cylinder through the points, from an axis direction guess (the nominal's): the axis
    is parametrised about the guess (two tilts and two offsets), the radius free.
    Needs points on at least two levels along the axis."""
    p = _points(points, 5, "cylinder")
    a0 = np.asarray(axis_guess, dtype=np.float64)
    a0 = a0 / np.linalg.norm(a0)
    heights = (p - p.mean(axis=0)) @ a0
    if np.ptp(heights) < 1e-6 * max(1.0, float(np.ptp(p, axis=0).max())):
        raise ValueError("the points lie in one plane across the axis: no cylinder axis is determined")
    u, v = _perpendicular(a0)
    c0 = p.mean(axis=0)
    # start: the circle through the points projected along the guess
    uv = np.c_[(p - c0) @ u, (p - c0) @ v]
    centre, radius = _circle_2d(uv)

    def axis_of(q: FloatArray) -> tuple[FloatArray, FloatArray]:
        d = a0 + q[2] * u + q[3] * v
        d = d / np.linalg.norm(d)
        return c0 + q[0] * u + q[1] * v, d

    def residual(q: FloatArray) -> FloatArray:
        point, d = axis_of(q)
        w = p - point
        return np.asarray(np.linalg.norm(w - np.outer(w @ d, d), axis=1) - q[4])

    x = _gauss_newton(residual, np.r_[centre, 0.0, 0.0, radius])
    point, d = axis_of(x)
    res = residual(x)
    return Fit(point, d, 2 * float(abs(x[4])), float(np.sqrt(np.mean(res**2))))


def _stadium_distance(uv: FloatArray, q: FloatArray) -> FloatArray:
    """Signed distance of plane points to a slot outline: centre q[0:2], angle q[2], the
    half-length of its straight part q[3], its half-width (end radius) q[4]."""
    ld = np.array([np.cos(q[2]), np.sin(q[2])])
    s = np.clip((uv - q[:2]) @ ld, -abs(q[3]), abs(q[3]))
    nearest = q[:2] + s[:, None] * ld
    return np.asarray(np.linalg.norm(uv - nearest, axis=1) - q[4])


def fit_slot(points: FloatArray, normal_guess: FloatArray, length_direction_guess: FloatArray) -> Fit:
    """A slot (two half circles joined by parallel sides) in the best-fit plane of its
    points: centre, length direction, width and end-to-end length. Needs points on both
    ends and both sides."""
    p = _points(points, 6, "slot")
    plane = fit_plane(p)
    n = plane.direction if plane.direction @ normal_guess >= 0 else -plane.direction
    ld0 = np.asarray(length_direction_guess, dtype=np.float64)
    ld0 = ld0 - (ld0 @ n) * n
    ld0 /= np.linalg.norm(ld0)
    wd0 = np.cross(n, ld0)
    uv = np.c_[(p - plane.centre) @ ld0, (p - plane.centre) @ wd0]
    half_l = 0.5 * float(np.ptp(uv[:, 0]))
    half_w = 0.5 * float(np.ptp(uv[:, 1]))
    x0 = np.r_[0.5 * (uv.max(axis=0) + uv.min(axis=0)), 0.0, max(half_l - half_w, 0.0), half_w]
    x = _gauss_newton(lambda q: _stadium_distance(uv, q), x0)
    ld = np.cos(x[2]) * ld0 + np.sin(x[2]) * wd0
    centre = plane.centre + x[0] * ld0 + x[1] * wd0
    res = _stadium_distance(uv, x)
    return Fit(
        centre,
        n,
        2 * float(abs(x[4])),
        float(np.sqrt(np.mean(res**2))),
        2 * (abs(float(x[3])) + abs(float(x[4]))),
        ld,
    )
