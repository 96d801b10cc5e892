"""A program's registration chain and its accuracy: :class:`Chain` (the stations, their spheres and
features' points, the instrument noise of every reading, table frame), :class:`Accuracy` (the figures
per station and per feature), and building a chain from a cell's stations or a program.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ..arrays import FloatArray, IntArray
from ..model.cell import Cell, feature_points
from ..model.instrument import (
    Instrument,
    beam_frames,
    lateral_sigmas_mm,
    point_covariances_mm2,
    range_sigma_mm,
    sphere_covariances_mm2,
)
from ..model.kinematics import beam_sources, rotation_matrices

#: A registration whose condition number exceeds this is flagged ill-conditioned: the
#: spheres are nearly collinear (cond ≈ (length / width)² of the sphere triangle).
ILL_CONDITIONED = 1e4


@dataclass
class Chain:
    """A program's measurements, in the table frame, as the propagation needs them.

    Per station t (visiting order): ``spheres[t]`` sphere indices measured,
    ``sphere_cov[t]`` (S_t, 3, 3) their centre covariances (mm²); ``points[t]`` the
    global point rows (of :func:`~lrplan.model.cell.feature_points`) measured, ``point_cov[t]``
    (P_t, 3, 3). ``feature_station[k]``: the station measuring feature k, −1 if none.
    """

    centres: FloatArray          # (S, 3) nominal sphere centres
    points: FloatArray           # (P, 3) all feature points (nominal)
    normals: FloatArray          # (P, 3)
    owner: IntArray              # (P,) feature of each point
    spheres: list[IntArray]
    sphere_cov: list[FloatArray]
    station_points: list[IntArray]
    point_cov: list[FloatArray]
    feature_station: IntArray
    depth: IntArray              # (m,) re-registrations to station 1
    strategy: str = "chain"      # registration strategy: chain, nominal or network
    calibration_mm: FloatArray = field(default_factory=lambda: np.zeros(0))  # (S,) σ; inf: free
    #: per station the sphere readings' beam frames (S_t, 3, 3) (rows: range, azimuth,
    #: elevation; table frame) and point variances (S_t, 3) (mm²), for per-scan simulation
    sphere_frames: list[FloatArray] = field(default_factory=list)
    sphere_point_var: list[FloatArray] = field(default_factory=list)
    scan: tuple[str, int, float, float] = ("even", 25, 45.0, 1.0)  # pattern, points, cap°, exponent

    @property
    def n_stations(self) -> int:
        return len(self.spheres)

    @property
    def n_features(self) -> int:
        return len(self.feature_station)


@dataclass
class Accuracy:
    """Predicted uncertainties of one program (one path: linearised or Monte Carlo)."""

    method: str                               # "linearised" or "monte_carlo"
    registration_u95_mm: FloatArray           # (m,) 95 % radius, part's worst point; inf: ill-conditioned
    condition: FloatArray                     # (m,) of the registration geometry (λmax/λmin of H)
    ill_conditioned: NDArray[np.bool_]        # (m,)
    depth: IntArray                           # (m,)
    feature_u95_mm: FloatArray                # (F,) 95 % radius of the position error; NaN if not measured
    feature_normal_u95_mrad: FloatArray       # (F,) 95 % radius of the normal's error; NaN if not measured
    feature_depth: IntArray                   # (F,) chain depth of its station; −1 if not measured
    transform_cov: FloatArray                 # (m, 6, 6) covariance of each station's (ω rad, τ mm)
    centroid_mm: FloatArray                   # (m, 3) the point c of τ (registration centroid)
    samples: int = 0
    strategy: str = "chain"
    #: k = 2 along the worst direction (2·√λ_max): per station at its worst point, per feature
    registration_u_k2_worst_mm: FloatArray = field(default_factory=lambda: np.zeros(0))
    feature_u_k2_worst_mm: FloatArray = field(default_factory=lambda: np.zeros(0))
    feature_cov_mm2: FloatArray = field(default_factory=lambda: np.zeros((0, 3, 3)))  # (F, 3, 3) position


# ----------------------------------------------------------------------------- the chain

def _skew(v: FloatArray) -> FloatArray:
    """[v]× for vectors (..., 3) → (..., 3, 3)."""
    z = np.zeros(v.shape[:-1])
    return np.stack([np.stack([z, -v[..., 2], v[..., 1]], -1),
                     np.stack([v[..., 2], z, -v[..., 0]], -1),
                     np.stack([-v[..., 1], v[..., 0], z], -1)], -2)


def _depths(spheres: list[IntArray]) -> IntArray:
    """Chain depth per station (as :func:`lrplan.assembly.program.registration_geometry`)."""
    first: dict[int, int] = {}
    depth: list[int] = []
    for t, js in enumerate(spheres):
        if t == 0:
            depth.append(0)
        else:
            olds = [first[int(j)] for j in js if int(j) in first]
            depth.append(1 + min(depth[s] for s in olds) if olds else 0)
        for j in js:
            first.setdefault(int(j), t)
    return np.asarray(depth, dtype=np.int64)


def build_chain(cell: Cell, inst: Instrument, z_mm: FloatArray, theta_deg: FloatArray,
                spheres: list[IntArray], feature_station: IntArray) -> Chain:
    """The chain of stations (z, θ) in visiting order, measuring ``spheres[t]`` and the
    features with ``feature_station == t``; covariances from the instrument model."""
    pts, nrm, owner, _ = feature_points(cell)
    centres = np.array([s.center_mm for s in cell.spheres], dtype=np.float64).reshape(-1, 3)
    tt = cell.turntable
    rot = rotation_matrices(np.asarray(theta_deg, dtype=np.float64), tt.axis_direction)
    src = beam_sources(cell, np.asarray(z_mm, dtype=np.float64))
    c0 = tt.axis_point_mm
    frame = cell.sensor.frame
    fs = np.asarray(feature_station, dtype=np.int64)
    sph_cov, st_pts, pt_cov, frames, pvar = [], [], [], [], []
    for t in range(len(spheres)):
        r = rot[t]
        js = np.asarray(spheres[t], dtype=np.int64)
        d = c0 + (centres[js] - c0) @ r.T - src[t]
        rng = np.linalg.norm(d, axis=1)
        cov = sphere_covariances_mm2(inst, d, rng, frame)
        sph_cov.append(r.T @ cov @ r)
        u, e_az, e_el, cos_el = beam_frames(d, frame)
        frames.append(np.stack([u, e_az, e_el], axis=1) @ r)       # rows in the table frame
        s_az, s_el = lateral_sigmas_mm(inst, rng, cos_el)
        pvar.append(np.stack([range_sigma_mm(inst, rng, 0.0) ** 2, s_az**2, s_el**2], axis=1))
        rows = np.flatnonzero(fs[owner] == t)
        d = c0 + (pts[rows] - c0) @ r.T - src[t]
        rng = np.linalg.norm(d, axis=1)
        n_cell = nrm[rows] @ r.T
        cos_inc = np.clip(-np.einsum("ij,ij->i", n_cell, d) / np.maximum(rng, 1e-300), -1.0, 1.0)
        cov = point_covariances_mm2(inst, d, rng, np.degrees(np.arccos(np.abs(cos_inc))), frame)
        st_pts.append(rows)
        pt_cov.append(r.T @ cov @ r)
    reg = cell.registration
    return Chain(centres, pts, nrm, owner, [np.asarray(s, dtype=np.int64) for s in spheres],
                 sph_cov, st_pts, pt_cov, fs, _depths(spheres), reg.strategy,
                 reg.calibration_mm(cell.sphere_names), frames, pvar,
                 (inst.sphere_pattern, int(inst.points_per_sphere), float(inst.sphere_cap_deg),
                  float(inst.incidence_exponent)))


def chain_of_program(cell: Cell, inst: Instrument, program: object) -> Chain:
    """The chain of an assembled :class:`~lrplan.assembly.program.Program` (its stations, in order)."""
    stations = program.stations  # type: ignore[attr-defined]
    s_index = {s.name: j for j, s in enumerate(cell.spheres)}
    f_index = {f.name: k for k, f in enumerate(cell.features)}
    fs = np.full(len(cell.features), -1, dtype=np.int64)
    for t, st in enumerate(stations):
        for fm in st.features:
            fs[f_index[fm.feature]] = t
    spheres = [np.array([s_index[sm.sphere] for sm in st.spheres], dtype=np.int64) for st in stations]
    return build_chain(cell, inst, np.array([st.z_mm for st in stations], dtype=np.float64),
                       np.array([st.theta_deg for st in stations], dtype=np.float64), spheres, fs)
