"""Motion: what the solve needs of a cell, in plain numbers, and travel times.

The positions of the candidate configurations, the axis speeds, the home position and
the measuring times: no geometry and no cell, so the solve layer (:mod:`lrplan.solve`)
sees only matrices and these numbers. :func:`lrplan.model.kinematics.motion_of` builds
one from a cell and its configurations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .arrays import FloatArray, IntArray


def theta_distance_deg(theta_a: FloatArray, theta_b: FloatArray, continuous: bool) -> FloatArray:
    """|Δθ| in degrees, the shorter way round on a continuous table."""
    d = np.abs(np.asarray(theta_a, dtype=np.float64) - np.asarray(theta_b, dtype=np.float64))
    if continuous:
        d = np.mod(d, 360.0)
        d = np.minimum(d, 360.0 - d)
    return d


def pairwise_travel(z_a: FloatArray, theta_a: FloatArray, z_b: FloatArray, theta_b: FloatArray, *,
                    speed_mm_s: float, speed_deg_s: float, continuous: bool) -> FloatArray:
    """d(i, k) = max(|Δθ|/ω, |Δz|/v) in seconds, for all pairs: (len(a), len(b))."""
    dt = theta_distance_deg(np.asarray(theta_a)[:, None], np.asarray(theta_b)[None, :], continuous)
    dz = np.abs(np.asarray(z_a, dtype=np.float64)[:, None] - np.asarray(z_b, dtype=np.float64)[None, :])
    dt /= speed_deg_s                  # in place: the same values, no further (a, b) temporaries
    dz /= speed_mm_s
    return np.maximum(dt, dz, out=dt)


class GridTravel:
    """:func:`pairwise_travel` among fixed positions, by lookup: the few distinct z and θ
    values of a grid give two small tables (|Δθ|/ω, |Δz|/v), and a block is the larger of
    two gathers — the same floats (each entry is computed as pairwise_travel computes it),
    about 3× less work than computing it. Beyond ``max_values`` distinct values on an axis
    (positions not on a grid) it computes the blocks instead."""

    def __init__(self, z_mm: FloatArray, theta_deg: FloatArray, *, speed_mm_s: float,
                 speed_deg_s: float, continuous: bool, max_values: int = 2048):
        self.z = np.asarray(z_mm, dtype=np.float64)
        self.theta = np.asarray(theta_deg, dtype=np.float64)
        self.speeds = (float(speed_mm_s), float(speed_deg_s), bool(continuous))
        uz, zi = np.unique(self.z, return_inverse=True)
        ut, ti = np.unique(self.theta, return_inverse=True)
        self.tables: tuple[FloatArray, FloatArray, IntArray, IntArray] | None = None
        if uz.size <= max_values and ut.size <= max_values:
            dz = np.abs(uz[:, None] - uz[None, :])
            dz /= speed_mm_s
            dt = theta_distance_deg(ut[:, None], ut[None, :], continuous)
            dt /= speed_deg_s
            self.tables = (dz, dt, zi.reshape(-1).astype(np.intp), ti.reshape(-1).astype(np.intp))

    def __call__(self, a: IntArray, b: IntArray) -> FloatArray:
        """(len(a), len(b)) travel (s) between positions ``a`` and ``b`` (indices)."""
        if self.tables is None:
            v, w, c = self.speeds
            return pairwise_travel(self.z[a], self.theta[a], self.z[b], self.theta[b],
                                   speed_mm_s=v, speed_deg_s=w, continuous=c)
        dz, dt, zi, ti = self.tables
        out = np.take(dt[ti[a]], ti[b], axis=1)
        return np.maximum(out, np.take(dz[zi[a]], zi[b], axis=1), out=out)


@dataclass
class Motion:
    """What sequencing needs of the cell, without geometry: positions, speeds, times.

    ``z_mm``/``theta_deg`` are those of all candidate configurations (indexable by the
    configuration index the coverage matrices use). ``points_per_feature`` (F,) counts
    the measured points of each feature (None: one each); measuring a feature takes its
    points × ``time_per_point_s``, the one definition program totals use too.
    """

    z_mm: FloatArray
    theta_deg: FloatArray
    home_z_mm: float = 0.0
    home_theta_deg: float = 0.0
    speed_mm_s: float = 100.0
    speed_deg_s: float = 10.0
    continuous: bool = False
    time_per_sphere_s: float = 0.0
    time_per_point_s: float = 0.0
    points_per_feature: IntArray | None = None

    def measuring_s(self, features: IntArray | np.ndarray) -> float:
        """Measuring time (s) of ``features`` (indices or an (F,) bool mask): points × time."""
        f = np.asarray(features)
        if f.dtype == bool:
            f = np.flatnonzero(f)
        points = f.size if self.points_per_feature is None else \
            int(np.asarray(self.points_per_feature)[f].sum())
        return float(points) * self.time_per_point_s

    def travel(self, index: IntArray) -> FloatArray:
        """Travel times (s) among configurations ``index``, home prepended as node 0."""
        idx = np.asarray(index, dtype=np.int64)
        z = np.concatenate([[self.home_z_mm], self.z_mm[idx]])
        t = np.concatenate([[self.home_theta_deg], self.theta_deg[idx]])
        return pairwise_travel(z, t, z, t, speed_mm_s=self.speed_mm_s, speed_deg_s=self.speed_deg_s,
                               continuous=self.continuous)
