"""Predicted measurement uncertainty of a program: the registration chain, two ways.

Model (all in the part = table frame, mm). At station t the laser radar measures the
centres of its tooling spheres and its features' points, each with the noise of
:mod:`lrplan.model.instrument` at its range and incidence. Its transform to the part frame is
the weighted least-squares rigid fit (Kabsch/Umeyama, scalar weights) of its measured
sphere centres onto reference positions:

* station 1: onto the spheres' nominal centres (they define the part frame);
* station t ≥ 2: onto the best estimates so far of the spheres it shares with the
  earlier stations (the program's N_s rule). A sphere's best estimate is the weighted
  mean of its measured centres mapped by each earlier station's fitted transform.

Weights are fixed by the geometry (1 / the mean variance of the fit's residual), so
the estimator is one deterministic function of the instrument noise; the two paths
evaluate it:

* :func:`linearised`: first-order propagation. A station's transform error is a small
  rigid motion ξ = (ω, τ): a point x moves by ω × (x − c) + τ (c the weighted centroid
  of its registration spheres), with τ = −Σwg/Σw, ω = −H⁻¹ Σ w r × g, H = Σ w (|r|²I − rrᵀ),
  r = s − c and g the centre error minus the reference error. The sphere estimates are
  carried as a linear-Gaussian state (their weighted sums and joint covariance; a new
  station's readings are independent of it), which gives the exact covariances of the
  linear model; :func:`registrations` runs many programs at once (planning with a budget).
* :func:`monte_carlo`: samples every reading (N ≥ 1000), runs the batched weighted Kabsch
  fits (SVD) station after station, fits feature normals (plane fit), and takes sample
  covariances. Vectorised over samples, spheres and points.

Registration strategies (the cell's ``registration``): ``chain`` as above (station 1's
calibrated spheres referred to their calibrated centres with that uncertainty, the
calibration kept as one more estimate of each sphere); ``nominal`` and ``network`` in
:mod:`.network` (every station onto the calibrated centres; one bundle adjustment).

Outputs (:mod:`.quantile` defines the figures): per station the registration uncertainty
at the part — ``registration_u95_mm``, the 95 % radius of the transform's displacement at
the part's worst feature point, and ``registration_u_k2_worst_mm``, 2·√λ_max there — the
condition number of its registration geometry (λ_max/λ_min of H; ∞ for collinear spheres)
and its chain depth; per feature ``feature_u95_mm``, the 95 % radius of its position error
(mean of its points, mm), ``feature_u_k2_worst_mm`` (2·√λ_max), and the 95 % radius of its
normal direction's error (mrad; plane fit of its points when they span a plane, else the
nominal normal carried by the station's rotation).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..arrays import FloatArray, IntArray
from ..model.cell import Cell, feature_points
from ..model.instrument import (
    K95,
    Instrument,
    beam_frames,
    lateral_sigmas_mm,
    pattern_normals,
    point_covariances_mm2,
    range_sigma_mm,
    sphere_covariances_mm2,
)
from ..model.kinematics import beam_sources, rotation_matrices
from .network import bundle_fit, check_strategy, network_cov6, nominal_cov6
from .quantile import k2_worst, radius95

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


# ----------------------------------------------------------------------------- registration plan

@dataclass
class _Registration:
    """What both paths share: the fixed weights and geometry of every fit."""

    reg: list[IntArray]              # per station: positions (into spheres[t]) registered on
    weights: list[FloatArray]        # per station: Kabsch weight of each registration sphere
    centroid: FloatArray             # (m, 3) weighted centroid of the registration spheres
    condition: FloatArray            # (m,)
    est_weights: list[FloatArray]    # per station: weight of each measured sphere's estimate
    broken: NDArray[np.bool_]        # (m,) ill-conditioned here or upstream
    cov6: FloatArray                 # (m, 6, 6) linearised covariance of (ω, τ)


@dataclass
class Registrations:
    """The registration of B chains of m stations with n sphere slots (:func:`registrations`).

    Per chain and station: ``cov6`` (B, m, 6, 6) the linearised covariance of the
    transform error (ω rad, τ mm), ``centroid`` (B, m, 3) the point τ refers to,
    ``condition`` (B, m), ``broken`` (B, m) ill-conditioned here or upstream; per slot
    ``registered`` (B, m, n) in the fit, ``weights`` its Kabsch weight (0 if not),
    ``est_weights`` the weight of the sphere estimate it gives (0 for padding)."""

    cov6: FloatArray
    centroid: FloatArray
    condition: FloatArray
    broken: NDArray[np.bool_]
    registered: NDArray[np.bool_]
    weights: FloatArray
    est_weights: FloatArray


def _fit_operator(s: FloatArray, w: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """B weighted fits at once: centres s (B, n, 3), weights w (B, n) (0 = not in the fit) →
    centroid c (B, 3), Ω-operator rows A (B, n, 3, 3) with ω = Σ A_j g_j (τ = −Σ w g / Σ w),
    condition λmax/λmin of H = Σ w (|r|²I − rrᵀ), r = s − c (∞ when degenerate or empty).
    H⁻¹ is the pseudo-inverse (eigenvalues ≤ 1e-15 of the largest dropped, as np.linalg.pinv)."""
    wsum = w.sum(1)
    c = np.einsum("bn,bni->bi", w, s) / np.where(wsum > 0, wsum, 1.0)[:, None]
    r = s - c[:, None]
    rr = np.einsum("bni,bni->bn", r, r)
    h = np.einsum("bn,bnij->bij", w, rr[..., None, None] * np.eye(3) - r[..., :, None] * r[..., None, :])
    lam, vec = np.linalg.eigh(h)
    top = lam[:, -1:]
    cond = np.where(lam[:, 0] > 1e-12 * np.maximum(top[:, 0], 1e-300),
                    top[:, 0] / np.where(lam[:, 0] > 0, lam[:, 0], 1.0), np.inf)
    inv = np.where(lam > 1e-15 * np.maximum(top, 1e-300), 1.0 / np.where(lam != 0, lam, 1.0), 0.0)
    hinv = (vec * inv[:, None, :]) @ np.swapaxes(vec, 1, 2)
    a = -w[..., None, None] * (hinv[:, None] @ _skew(r))
    return c, a, cond


@dataclass
class _State:
    """The sphere estimates of B chains so far, as a linear-Gaussian state: X (B, S, 3) the
    weighted sums Σ w·estimate per sphere (best estimate X_j / Σw_j), P (B, S, 3, S, 3) their
    joint covariance. New readings are independent of X, so P is all the past needs."""

    p: FloatArray
    sum_w: FloatArray                 # (B, S)
    known: NDArray[np.bool_]          # (B, S) measured at an earlier station
    bad: NDArray[np.bool_]            # (B, S) estimated through an ill-conditioned station

    def cov_of(self, gx: FloatArray) -> FloatArray:
        """Covariance of G·X for G (B, k, S, 3) → (B, k, k)."""
        b, k, n_s, _ = gx.shape
        g2 = gx.reshape(b, k, 3 * n_s)
        out: FloatArray = g2 @ self.p.reshape(b, 3 * n_s, 3 * n_s) @ np.swapaxes(g2, 1, 2)
        return out


def _reading_cov(gy: FloatArray, cov: FloatArray) -> FloatArray:
    """Covariance of Σ_q G_q y_q for independent readings y_q: G (..., k, n, 3), cov (B, n, 3, 3)."""
    out: FloatArray = np.einsum("b...kqi,bqij,b...lqj->b...kl", gy, cov, gy)
    return out


def _station(st: _State, centres: FloatArray, t: int | IntArray, jt: IntArray, ok: NDArray[np.bool_],
             cov: FloatArray) -> tuple[Any, ...]:
    """One station of B chains (at position ``t``, per chain or for all): its fit and
    transform covariance, then the state update.

    Every quantity is linear in (the station's readings y, the state X): the transform
    ξ = [ω; τ] = Gʸ y + Gˣ X, each sphere's new estimate y_q − [r_q]×ω + τ = Eʸ y + Eˣ X;
    covariances are Gʸ D Gʸᵀ + Gˣ P Gˣᵀ with D the readings' (block-diagonal) covariance.
    """
    b_n, n = jt.shape
    n_s = len(centres)
    rows, eye = np.arange(b_n)[:, None], np.eye(3)
    has_ref = ok & st.known[rows, jt]                 # fitted to its best estimate (t > 0)
    reg = np.where((np.broadcast_to(np.asarray(t), (b_n,)) == 0)[:, None], ok, has_ref)
    sw = np.where(has_ref, st.sum_w[rows, jt], 1.0)
    p_jj = st.p[rows, jt, :, jt]                                              # (B, n, 3, 3)
    ref_var = np.where(has_ref, np.einsum("bqii->bq", p_jj) / (3 * sw**2), 0.0)
    w = np.where(reg, 1.0 / np.where(reg, np.einsum("bqii->bq", cov) / 3 + ref_var, 1.0), 0.0)
    c, a, cond = _fit_operator(centres[jt], w)
    wsum = np.maximum(w.sum(1), 1e-300)[:, None]
    gy = np.concatenate([np.swapaxes(a, 1, 2), (-w / wsum)[:, None, :, None] * eye[None, :, None, :]], 1)
    gx = np.zeros((b_n, 6, n_s, 3))
    if has_ref.any():  # referred to the estimates (at station 1: the calibrated spheres)
        bi, qi = np.nonzero(has_ref)
        gx[bi, :3, jt[bi, qi]] = -a[bi, qi] / sw[bi, qi, None, None]
        gx[bi, 3:, jt[bi, qi]] = (w[bi, qi] / (wsum[bi, 0] * sw[bi, qi]))[:, None, None] * eye
    cov6 = _reading_cov(gy, cov) + st.cov_of(gx)
    broken = (st.bad[rows, jt] & reg).any(1) | ~np.isfinite(cond) | (cond > ILL_CONDITIONED)
    # every sphere measured here gets a new estimate: reading + ω × (s − c) + τ
    k = _skew(centres[jt] - c[:, None])                                       # (B, n, 3, 3)
    ey = np.zeros((b_n, n, 3, n, 3))
    ey[:, np.arange(n), :, np.arange(n), :] = eye
    ey += -np.einsum("bqij,bjpk->bqipk", k, gy[:, :3]) + gy[:, None, 3:]
    ex = -np.einsum("bqij,bjsk->bqisk", k, gx[:, :3]) + gx[:, None, 3:]       # (B, n, 3, S, 3)
    ex2 = ex.reshape(b_n, n, 3, 3 * n_s)
    var = (np.einsum("bqipk,bpkl,bqipl->bq", ey, cov, ey)
           + np.einsum("bqia,bac,bqic->bq", ex2, st.p.reshape(b_n, 3 * n_s, 3 * n_s), ex2)) / 3
    ew = np.where(ok, 1.0 / np.maximum(var, 1e-300), 0.0)
    # X_j += ew_q · estimate_q: X' = M X + N y, P' = M P Mᵀ + N D Nᵀ
    bi, qi = np.nonzero(ok)
    ji = jt[bi, qi]
    m_op = np.broadcast_to(np.eye(3 * n_s).reshape(n_s, 3, n_s, 3), (b_n, n_s, 3, n_s, 3)).copy()
    m_op[bi, ji] += ew[bi, qi, None, None, None] * ex[bi, qi]
    n_op = np.zeros((b_n, n_s, 3, n, 3))
    n_op[bi, ji] = ew[bi, qi, None, None, None] * ey[bi, qi]
    m2 = m_op.reshape(b_n, 3 * n_s, 3 * n_s)
    p2 = m2 @ st.p.reshape(b_n, 3 * n_s, 3 * n_s) @ np.swapaxes(m2, 1, 2)
    st.p = (p2 + _reading_cov(n_op.reshape(b_n, 3 * n_s, n, 3), cov)).reshape(st.p.shape)
    st.sum_w[bi, ji] += ew[bi, qi]
    st.bad[bi, ji] |= broken[bi]
    st.known[bi, ji] = True
    return cov6, c, cond, broken, reg, w, ew


#: state entries (programs × (3S)²) propagated at once by :func:`registrations` (bounds memory)
STATE_CHUNK = 2_000_000


def registrations(centres: FloatArray, spheres: IntArray, sphere_cov: FloatArray, strategy: str = "chain",
                  calibration_mm: FloatArray | None = None) -> Registrations:
    """The registration of B programs of m stations at once (vectorised over programs).

    ``spheres`` (B, m, n): each station's measured sphere indices, −1 padding (no sphere
    twice in one station); ``sphere_cov`` (B, m, n, 3, 3) their table-frame covariances;
    ``calibration_mm`` (S,) each sphere's calibration σ (inf or absent: uncalibrated).
    ``chain``: station 1 is fitted to the nominals (its calibrated spheres to their
    calibrated centres with that uncertainty), every later one to the best estimates so far
    of the spheres it shares (module docstring); weights 1 / mean variance, fixed by
    geometry. ``nominal`` and ``network``: :mod:`.network`. Programs go in chunks whose
    state covariances hold ≤ STATE_CHUNK numbers.
    """
    check_strategy(strategy)
    step = max(1, STATE_CHUNK // max(1, (3 * len(centres)) ** 2))
    if strategy != "chain":
        step = max(1, STATE_CHUNK // max(1, spheres.shape[1] * spheres.shape[2] ** 2 * 9 + 1))

    def one(sp: IntArray, cv: FloatArray) -> Registrations:
        if strategy == "chain":
            return _registrations(centres, sp, cv, calibration_mm)
        return _registrations_other(centres, sp, cv, strategy, calibration_mm)

    parts = [one(spheres[a:a + step], sphere_cov[a:a + step])
             for a in range(0, len(spheres), step)] or [one(spheres, sphere_cov)]
    return Registrations(*(np.concatenate([getattr(p, f.name) for p in parts])
                           for f in fields(Registrations)))


def _initial_state(b_n: int, n_s: int, calibration_mm: FloatArray | None) -> _State:
    """The state before station 1: the calibrated spheres known, each its calibrated centre
    with weight 1/σ² (X_j = w·κ_j, P_jj = w²σ² I), the others unknown."""
    st = _State(np.zeros((b_n, n_s, 3, n_s, 3)), np.zeros((b_n, n_s)), np.zeros((b_n, n_s), dtype=bool),
                np.zeros((b_n, n_s), dtype=bool))
    if calibration_mm is not None and len(calibration_mm):
        sig = np.maximum(np.asarray(calibration_mm, dtype=np.float64), 1e-6)
        known = np.isfinite(sig)
        w0 = np.where(known, 1.0 / sig**2, 0.0)
        st.sum_w[:] = w0
        st.known[:] = known
        j = np.flatnonzero(known)
        st.p[:, j, :, j, :] = w0[j, None, None, None] * np.eye(3)  # w²σ² = w
    return st


def _registrations(centres: FloatArray, spheres: IntArray, sphere_cov: FloatArray,
                   calibration_mm: FloatArray | None = None) -> Registrations:
    b_n, m, n = spheres.shape
    n_s = len(centres)
    valid = spheres >= 0
    js = np.where(valid, spheres, 0)
    cov = np.where(valid[..., None, None], sphere_cov, 0.0)
    st = _initial_state(b_n, n_s, calibration_mm)
    per = [_station(st, centres, t, js[:, t], valid[:, t], cov[:, t]) for t in range(m)]

    def stacked(i: int, shape: tuple[int, ...]) -> Any:
        return np.stack([x[i] for x in per], axis=1) if per else np.zeros((b_n, 0, *shape))

    return Registrations(stacked(0, (6, 6)), stacked(1, (3,)), stacked(2, ()), stacked(3, ()).astype(bool),
                         stacked(4, (n,)).astype(bool), stacked(5, (n,)), stacked(6, (n,)))


def chain_prefix_states(centres: FloatArray, spheres: IntArray, sphere_cov: FloatArray,
                        calibration_mm: FloatArray | None = None) -> list[_State]:
    """The chain's sphere-estimate state before each of its stations and after the last
    (m + 1 states) for one program (``spheres`` (1, m, n), ``sphere_cov`` (1, m, n, 3, 3)):
    what a station inserted at position p is registered on."""
    _, m, _ = spheres.shape
    valid = spheres >= 0
    js = np.where(valid, spheres, 0)
    cov = np.where(valid[..., None, None], sphere_cov, 0.0)
    st = _initial_state(1, len(centres), calibration_mm)
    out = [_State(st.p.copy(), st.sum_w.copy(), st.known.copy(), st.bad.copy())]
    for t in range(m):
        _station(st, centres, t, js[:, t], valid[:, t], cov[:, t])
        out.append(_State(st.p.copy(), st.sum_w.copy(), st.known.copy(), st.bad.copy()))
    return out


def chain_inserted(centres: FloatArray, states: list[_State], at: IntArray, spheres: IntArray,
                   sphere_cov: FloatArray) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """The registration (cov6 (B, 6, 6), centroid (B, 3), broken (B,)) of B stations, each
    inserted at position ``at[b]`` of the program whose :func:`chain_prefix_states` are
    ``states``, measuring ``spheres`` (B, n) (−1 padding) with covariances (B, n, 3, 3). The
    stations after it are not recomputed (screening; the exact figure is :func:`registrations`)."""
    pick = [states[int(a)] for a in at]
    st = _State(np.concatenate([x.p for x in pick]), np.concatenate([x.sum_w for x in pick]),
                np.concatenate([x.known for x in pick]), np.concatenate([x.bad for x in pick]))
    valid = spheres >= 0
    cov6, c, _cond, broken, *_ = _station(st, centres, np.asarray(at), np.where(valid, spheres, 0), valid,
                                          np.where(valid[..., None, None], sphere_cov, 0.0))
    return cov6, c, broken


def _registrations_other(centres: FloatArray, spheres: IntArray, sphere_cov: FloatArray, strategy: str,
                         calibration_mm: FloatArray | None) -> Registrations:
    """``nominal`` or ``network`` (:mod:`.network`), in the :class:`Registrations` form (the
    Kabsch weights are the nominal fit's; for the network the scalar weights only serve the
    condition number)."""
    b_n, m, n = spheres.shape
    valid = spheres >= 0
    js = np.where(valid, spheres, 0)
    cov = np.where(valid[..., None, None], sphere_cov, np.eye(3) * 0.0)
    w_s = np.where(valid, 1.0 / np.maximum(np.einsum("bmqii->bmq", cov) / 3, 1e-300), 0.0)
    _c, _a, cond = _fit_operator(centres[js].reshape(b_n * m, n, 3), w_s.reshape(b_n * m, n))
    cond = cond.reshape(b_n, m)
    if strategy == "nominal":
        cov6, centroid, cond_n, w = nominal_cov6(centres, js, valid, cov, calibration_mm, _fit_operator)
        cond = np.where(np.isfinite(cond_n), cond, np.inf)
    else:
        cov6, centroid = network_cov6(centres, js, valid, cov, calibration_mm)
        w = w_s
    broken = ~np.isfinite(cond) | (cond > ILL_CONDITIONED)
    return Registrations(cov6, centroid, cond, broken, valid.copy(), w, np.where(valid, w_s, 0.0))


def _padded(spheres: list[IntArray], sphere_cov: list[FloatArray]) -> tuple[IntArray, FloatArray]:
    """One chain's stations as (1, m, n) sphere slots (−1 padding) and their covariances."""
    n = max([len(js) for js in spheres], default=0)
    idx = np.full((1, len(spheres), n), -1, dtype=np.int64)
    cov = np.zeros((1, len(spheres), n, 3, 3))
    for t, (js, c) in enumerate(zip(spheres, sphere_cov, strict=True)):
        idx[0, t, :len(js)], cov[0, t, :len(js)] = js, c
    return idx, cov


def _plan_registration(chain: Chain) -> _Registration:
    """The registration of one chain (:func:`registrations` with B = 1), per station."""
    r = registrations(chain.centres, *_padded(chain.spheres, chain.sphere_cov), chain.strategy,
                      chain.calibration_mm)
    sizes = [len(js) for js in chain.spheres]
    reg = [r.registered[0, t, :k] for t, k in enumerate(sizes)]
    return _Registration([np.flatnonzero(x) for x in reg], [r.weights[0, t, :k][x] for t, (k, x) in
                                                            enumerate(zip(sizes, reg, strict=True))],
                         r.centroid[0], r.condition[0],
                         [r.est_weights[0, t, :k] for t, k in enumerate(sizes)], r.broken[0], r.cov6[0])


# ----------------------------------------------------------------------------- feature geometry

@dataclass
class _FeatureGeometry:
    """Per feature: mean point, and for a plane fit its in-plane operator (else None)."""

    mean: FloatArray                     # (F, 3)
    normal: FloatArray                   # (F, 3) reference unit normal (plane fit or nominal mean)
    plane: NDArray[np.bool_]             # (F,) the normal comes from a plane fit of its points
    starts: IntArray                     # (F,) first point row of each feature
    counts: IntArray                     # (F,)


def _feature_geometry(chain: Chain) -> _FeatureGeometry:
    n_f = chain.n_features
    counts = np.bincount(chain.owner, minlength=n_f).astype(np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    mean = np.add.reduceat(chain.points, starts, axis=0) / counts[:, None] if n_f else np.zeros((0, 3))
    nmean = np.add.reduceat(chain.normals, starts, axis=0) if n_f else np.zeros((0, 3))
    nmean /= np.linalg.norm(nmean, axis=1, keepdims=True)
    d = chain.points - mean[chain.owner]
    scatter = np.add.reduceat(d[:, :, None] * d[:, None, :], starts, axis=0) if n_f else np.zeros((0, 3, 3))
    lam, vec = np.linalg.eigh(scatter)
    plane = (counts >= 3) & (lam[:, 1] > 1e-9 * np.maximum(lam[:, 2], 1e-300)) & (lam[:, 1] >= 4 * lam[:, 0])
    e0 = vec[:, :, 0]
    along = np.einsum("ij,ij->i", e0, nmean)
    e0 *= (np.sign(along) + (along == 0))[:, None]
    normal = np.where(plane[:, None], e0, nmean)
    return _FeatureGeometry(mean, normal, plane, starts, counts)


def _plane_jacobians(chain: Chain, geo: _FeatureGeometry) -> FloatArray:
    """∂n/∂x_i (P, 3, 3) of the plane-fit normal for every point (zero where no plane fit).

    Perturbation of the smallest eigenvector e0 of the scatter C: δn = Σ_k e_k e_kᵀ δC e0 /
    (λ0 − λk), δC e0 = Σ_i [δx_i ((x_i − c)·e0) + (x_i − c)(δx_i·e0)] (centroid terms vanish).
    """
    if chain.n_features == 0:  # reduceat needs an index; an empty cell has no plane fit
        return np.zeros((0, 3, 3))
    d = chain.points - geo.mean[chain.owner]
    scatter = np.add.reduceat(d[:, :, None] * d[:, None, :], geo.starts, axis=0)
    lam, vec = np.linalg.eigh(scatter)
    e0 = geo.normal
    gap = lam[:, 0:1] - lam[:, 1:]                       # (F, 2), < 0
    safe = np.where(geo.plane[:, None], gap, -1.0)
    proj = np.einsum("fik,fjk->fij", vec[:, :, 1:] / safe[:, None, :], vec[:, :, 1:])  # Σ e_k e_kᵀ/(λ0−λk)
    o = chain.owner
    de0 = np.einsum("pi,pi->p", d, e0[o])
    inner = de0[:, None, None] * np.eye(3) + d[:, :, None] * e0[o][:, None, :]
    jac: FloatArray = np.where(geo.plane[o][:, None, None], proj[o] @ inner, 0.0)
    return jac


# ----------------------------------------------------------------------------- the two paths

def _displacement_operator(x: FloatArray, c: FloatArray) -> FloatArray:
    """A(x) (…, 3, 6): displacement ω × (x − c) + τ = A ξ."""
    a = np.zeros(x.shape[:-1] + (3, 6))
    a[..., :3] = -_skew(x - c)
    a[..., 3:] = np.eye(3)
    return a


def _hull_vertices(points: FloatArray) -> FloatArray:
    """The vertices of the points' convex hull (all points when it is degenerate)."""
    if len(points) < 5:
        return points
    from scipy.spatial import ConvexHull, QhullError  # here: scipy.spatial costs `import lrplan` 0.4 s

    try:
        return points[ConvexHull(points).vertices]
    except QhullError:  # flat or collinear: every point
        return points


def _registration_u95(chain: Chain, centroid: FloatArray, cov6: FloatArray,
                      broken: NDArray[np.bool_]) -> tuple[FloatArray, FloatArray]:
    """Per station (95 % radius, k = 2 worst-direction figure) (mm) of its transform's
    displacement at the part's worst feature point. The k = 2 figure 2 max_v |vᵀA(x)L| is
    convex in x, so its maximum is at a vertex of the points' convex hull; the radius is not
    known to be, so it is evaluated at every point (vectorised over points)."""
    part = chain.points if len(chain.points) else chain.centres
    hull = _hull_vertices(part)
    r95, k2 = np.zeros(len(cov6)), np.zeros(len(cov6))
    for t in range(len(cov6)):
        if broken[t]:
            r95[t] = k2[t] = np.inf
            continue
        a = _displacement_operator(part, centroid[t])
        cov = a @ cov6[t] @ np.swapaxes(a, 1, 2)
        worst = int(np.argmax(radius95(cov, exact=False)))  # the table, then the exact figure there
        r95[t] = float(radius95(cov[worst]))
        ah = _displacement_operator(hull, centroid[t])
        k2[t] = float(k2_worst(ah @ cov6[t] @ np.swapaxes(ah, 1, 2)).max())
    return r95, k2


def _finish(method: str, chain: Chain, reg: _Registration, cov6: FloatArray,
            pos_cov: FloatArray, nrm_cov: FloatArray, samples: int) -> Accuracy:
    fs = chain.feature_station
    measured = fs >= 0
    bad = measured & reg.broken[np.maximum(fs, 0)] if len(reg.broken) else measured & False
    pos = np.where(measured, radius95(pos_cov), np.nan)
    k2 = np.where(measured, k2_worst(pos_cov), np.nan)
    nrm = np.where(measured, radius95(nrm_cov) * 1e3, np.nan)
    pos[bad] = np.inf
    k2[bad] = np.inf
    nrm[bad] = np.inf
    depth = np.where(measured, chain.depth[np.maximum(fs, 0)] if chain.n_stations else -1, -1)
    if chain.strategy != "chain":  # every station is registered directly, not through a chain
        depth = np.where(measured, 0, -1)
    r95, rk2 = _registration_u95(chain, reg.centroid, cov6, reg.broken)
    return Accuracy(method, r95, reg.condition.copy(), reg.condition > ILL_CONDITIONED,
                    chain.depth.copy() if chain.strategy == "chain" else np.zeros(chain.n_stations, np.int64),
                    pos, nrm, depth.astype(np.int64), cov6, reg.centroid.copy(), samples, chain.strategy,
                    rk2, k2, pos_cov)


def linearised(chain: Chain) -> Accuracy:
    """First-order covariances of every station's transform and every feature (exact for the linear model)."""
    reg = _plan_registration(chain)
    geo = _feature_geometry(chain)
    n_f = chain.n_features
    pos_cov = np.zeros((n_f, 3, 3))
    nrm_cov = np.zeros((n_f, 3, 3))
    pjac = _plane_jacobians(chain, geo)
    for t in range(chain.n_stations):
        rows = chain.station_points[t]
        if rows.size == 0:
            continue
        o = chain.owner[rows]
        cnt = geo.counts[o].astype(np.float64)
        np.add.at(pos_cov, o, chain.point_cov[t] / (cnt**2)[:, None, None])
        np.add.at(nrm_cov, o, pjac[rows] @ chain.point_cov[t] @ np.swapaxes(pjac[rows], 1, 2))
        feats = np.unique(o)
        a = _displacement_operator(geo.mean[feats], reg.centroid[t])          # (f, 3, 6)
        pos_cov[feats] += a @ reg.cov6[t] @ np.swapaxes(a, 1, 2)
        # the normal under the transform: plane fit Σ_i J_i A(x_i); nominal normal ω × n
        ja = pjac[rows] @ _displacement_operator(chain.points[rows], reg.centroid[t])
        na = np.zeros((n_f, 3, 6))
        np.add.at(na, o, ja)
        rot_only = ~geo.plane[feats]
        na[feats[rot_only], :, :3] = -_skew(geo.normal[feats[rot_only]])
        nrm_cov[feats] += na[feats] @ reg.cov6[t] @ np.swapaxes(na[feats], 1, 2)
    return _finish("linearised", chain, reg, reg.cov6, pos_cov, nrm_cov, 0)


def _kabsch(p: FloatArray, q: FloatArray, w: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Batched weighted rigid fit q ≈ R (p − p̄) + q̄: p, q (N, n, 3), w (n,) → R (N,3,3), p̄, q̄."""
    ws = w / w.sum()
    pb = np.einsum("n,snj->sj", ws, p)
    qb = np.einsum("n,snj->sj", ws, q)
    h = np.einsum("n,sni,snj->sij", ws, p - pb[:, None], q - qb[:, None])
    u, _s, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.swapaxes(vt, 1, 2) @ np.swapaxes(u, 1, 2)))
    fix = np.ones((len(p), 3))
    fix[:, 2] = d
    r = np.swapaxes(vt, 1, 2) @ (fix[:, :, None] * np.swapaxes(u, 1, 2))
    return r, pb, qb


def _apply(m: NDArray[np.floating[Any]], v: NDArray[np.floating[Any]]) -> FloatArray:
    """m @ v for 3×3 matrices m (…, 3, 3) and vectors v (…, 3), broadcast, as 3 fused products
    (float32 in, float32 out: the annotation is the float64 case)."""
    out: FloatArray = v[..., 0:1] * m[..., :, 0] + v[..., 1:2] * m[..., :, 1] + v[..., 2:3] * m[..., :, 2]
    return out


def _sample(rng: np.random.Generator, cov: FloatArray, n: int, dtype: type = np.float64) -> FloatArray:
    """n samples (n, k, 3) of zero-mean normal errors with covariances (k, 3, 3).

    ``dtype`` float32 serves the feature points' errors (µm-sized: 7 digits are plenty,
    and it halves the memory traffic); sphere centres stay float64 for the fits."""
    lam, vec = np.linalg.eigh(cov)
    root = (vec * np.sqrt(np.maximum(lam, 0.0))[:, None, :]).astype(dtype)
    return _apply(root[None], rng.standard_normal((n, len(cov), 3), dtype=dtype))


def _smallest_eigenvector(c: FloatArray, guess: FloatArray, steps: int = 3) -> FloatArray:
    """Unit eigenvector of the smallest eigenvalue of symmetric 3×3 matrices (…, 3, 3).

    Inverse iteration with the adjugate (∝ C⁻¹, cross products of rows) from ``guess``:
    each step shrinks the error by λ0/λ1, ~0 for the nearly planar point sets it sees.
    """
    adj = np.stack([np.cross(c[..., 1, :], c[..., 2, :]), np.cross(c[..., 2, :], c[..., 0, :]),
                    np.cross(c[..., 0, :], c[..., 1, :])], axis=-2)
    v = np.broadcast_to(guess, c.shape[:-1]).copy()
    for _ in range(steps):
        v = _apply(adj, v)
        v /= np.linalg.norm(v, axis=-1, keepdims=True)
    v *= np.sign(np.einsum("...i,...i->...", v, guess))[..., None]
    return v


def _mc_chain(chain: Chain, reg: _Registration, p: list[FloatArray], kappa: FloatArray) -> list[tuple[
        FloatArray, FloatArray, FloatArray]]:
    """The chain's fits, station after station, on sampled readings ``p[t]`` (N, n_t, 3) and
    calibration errors ``kappa`` (N, S, 3): per station (R, p̄, q̄) of x ↦ R (x − p̄) + q̄."""
    n = len(kappa)
    best_sum: dict[int, FloatArray] = {}
    best_w: dict[int, float] = {}
    cal = chain.calibration_mm if len(chain.calibration_mm) else np.full(len(chain.centres), np.inf)
    for j in np.flatnonzero(np.isfinite(cal)):
        w0 = 1.0 / max(float(cal[j]), 1e-6) ** 2
        best_sum[int(j)], best_w[int(j)] = w0 * (chain.centres[j] + kappa[:, j]), w0
    out = []
    for t in range(chain.n_stations):
        js = chain.spheres[t]
        reg_q = reg.reg[t]
        q = np.stack([best_sum[int(js[i])] / best_w[int(js[i])] if int(js[i]) in best_w else
                      np.broadcast_to(chain.centres[js[i]], (n, 3)) for i in reg_q], axis=1)
        r, pb, qb = _kabsch(p[t][:, reg_q], q, reg.weights[t])
        est = _apply(r[:, None], p[t] - pb[:, None]) + qb[:, None]
        for q_i, j in enumerate(js):
            wj = float(reg.est_weights[t][q_i])
            best_sum[int(j)] = best_sum.get(int(j), 0.0) + wj * est[:, q_i]
            best_w[int(j)] = best_w.get(int(j), 0.0) + wj
        out.append((r, pb, qb))
    return out


def _mc_network(chain: Chain, reg: _Registration, p: list[FloatArray], kappa: FloatArray) -> list[tuple[
        FloatArray, FloatArray, FloatArray]]:
    """The non-linear bundle adjustment (:func:`lrplan.accuracy.network.bundle_fit`) of the readings."""
    idx, cov = _padded(chain.spheres, chain.sphere_cov)
    valid = idx[0] >= 0
    js = np.where(valid, idx[0], 0)
    n, m, width = len(kappa), chain.n_stations, idx.shape[2]
    readings = np.zeros((n, m, width, 3))
    for t in range(m):
        readings[:, t, :len(chain.spheres[t])] = p[t]
    safe = np.where(valid[..., None, None], cov[0], np.eye(3))
    weights = np.where(valid[..., None, None], np.linalg.inv(safe), 0.0)
    cal = chain.calibration_mm if len(chain.calibration_mm) else np.full(len(chain.centres), np.inf)
    cal_w = np.where(np.isfinite(cal), 1.0 / np.maximum(cal, 1e-6) ** 2, 0.0)
    c = reg.centroid
    rot, tau = bundle_fit(readings, valid, js, chain.centres, weights, c, chain.centres[None] + kappa, cal_w)
    return [(rot[:, t], np.broadcast_to(c[t], (n, 3)), c[t] + tau[:, t]) for t in range(m)]


def _scan_errors(rng: np.random.Generator, chain: Chain, t: int, n: int) -> FloatArray:
    """n simulated centre errors (n, S_t, 3) (table frame) of station t's sphere scans: every
    scan its own random pattern (uniform in solid angle over the cap), point errors with the
    range (÷ cos^p φ), azimuth and elevation variances, and the linearised known-radius fit
    δc = M⁻¹ Σ uᵢuᵢᵀεᵢ of those points — the fit's real geometry, scan by scan."""
    pattern, n_pts, cap, p = chain.scan
    k = len(chain.spheres[t])
    u = pattern_normals("random", n_pts, cap, draws=n * k, seed=int(rng.integers(2**31)))
    u = u.reshape(n, k, n_pts, 3)
    var = chain.sphere_point_var[t]                                                   # (S_t, 3)
    eps = rng.standard_normal((n, k, n_pts, 3)) * np.sqrt(var)[None, :, None, :]
    eps[..., 0] /= np.clip(u[..., 0], 1e-12, 1.0) ** p
    m = np.einsum("nkpi,nkpj->nkij", u, u)
    rhs = np.einsum("nkpi,nkp->nki", u, np.einsum("nkpi,nkpi->nkp", u, eps))
    local = np.linalg.solve(m, rhs[..., None])[..., 0]                                # beam frame
    out: FloatArray = np.einsum("nki,kij->nkj", local, chain.sphere_frames[t])
    return out


def monte_carlo(chain: Chain, samples: int = 2000, seed: int = 0, per_scan: bool = False) -> Accuracy:
    """Sample every reading of the program (and the spheres' calibration errors) and run the
    actual non-linear fits of its strategy: the chain's sequential Kabsch fits, each
    station's Kabsch fit onto the calibrated nominals, or the bundle adjustment; sample
    covariances of the transforms and the features. ``per_scan``: every sphere reading is a
    simulated scan with its own random pattern and fit (:func:`_scan_errors`) instead of a
    Gaussian draw from the model's centre covariance (the model should then be ``random``)."""
    reg = _plan_registration(chain)
    geo = _feature_geometry(chain)
    rng = np.random.default_rng(seed)
    n, n_f = int(samples), chain.n_features
    cal = chain.calibration_mm if len(chain.calibration_mm) else np.full(len(chain.centres), np.inf)
    sig = np.where(np.isfinite(cal), cal, 0.0)
    kappa = rng.standard_normal((n, len(chain.centres), 3)) * sig[None, :, None]
    p = [chain.centres[js][None] + (_scan_errors(rng, chain, t, n) if per_scan else
                                    _sample(rng, chain.sphere_cov[t], n))
         for t, js in enumerate(chain.spheres)]
    if chain.strategy == "chain":
        fits = _mc_chain(chain, reg, p, kappa)
    elif chain.strategy == "nominal":
        fits = [_kabsch(p[t][:, reg.reg[t]], chain.centres[js[reg.reg[t]]][None] + kappa[:, js[reg.reg[t]]],
                        reg.weights[t]) for t, js in enumerate(chain.spheres)]
    else:
        fits = _mc_network(chain, reg, p, kappa)
    xi = np.zeros((chain.n_stations, n, 6))
    pos_cov = np.zeros((n_f, 3, 3))
    nrm_cov = np.zeros((n_f, 3, 3))
    for t, (r, pb, qb) in enumerate(fits):
        c = reg.centroid[t]
        xi[t, :, :3] = 0.5 * np.stack([r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0],
                                       r[:, 1, 0] - r[:, 0, 1]], -1)
        xi[t, :, 3:] = _apply(r, c - pb) + qb - c
        rows = chain.station_points[t]
        if rows.size:
            err = _sample(rng, chain.point_cov[t], n, np.float32)
            feats, pos, nrm = _feature_errors(chain, geo, rows, err, r, pb, qb)
            pos_cov[feats] = _sample_cov(pos)
            nrm_cov[feats] = _sample_cov(nrm)
    cov6 = _sample_cov(np.swapaxes(xi, 0, 1)) if chain.n_stations else np.zeros((0, 6, 6))
    return _finish("monte_carlo", chain, reg, cov6, pos_cov, nrm_cov, n)


def _sample_cov(x: FloatArray) -> FloatArray:
    """Sample covariances (k, d, d) of samples (n, k, d)."""
    d = np.moveaxis(x - x.mean(0), 0, -1)          # (k, d, n)
    out: FloatArray = d @ np.swapaxes(d, 1, 2) / (x.shape[0] - 1)
    return out


def _feature_errors(chain: Chain, geo: _FeatureGeometry, rows: IntArray, err: FloatArray, r: FloatArray,
                    pb: FloatArray, qb: FloatArray) -> tuple[IntArray, FloatArray, FloatArray]:
    """Features measured by the points ``rows`` with sampled reading errors err (N, P_t, 3),
    mapped by the station's fitted transforms x ↦ R (x − p̄) + q̄, and their position and
    normal errors (N, f, 3). The fits are affine-equivariant, so the mean point and the
    plane normal are fitted on the readings, then mapped (exact, fewer operations)."""
    o = chain.owner[rows]
    feats, first = np.unique(o, return_index=True)
    cnt = geo.counts[feats][None, :, None]
    mean_err = (np.add.reduceat(err, first, axis=1) / cnt).astype(np.float64)
    x_bar = geo.mean[feats][None]
    pos = _apply(r[:, None], x_bar + mean_err - pb[:, None]) + qb[:, None] - x_bar
    fitted = np.broadcast_to(geo.normal[feats], pos.shape).copy()
    plane = geo.plane[feats]
    if plane.any():
        sel = plane[np.searchsorted(feats, o)]
        k = np.searchsorted(feats, o[sel])
        offset = (chain.points[rows[sel]] - geo.mean[o[sel]]).astype(np.float32)
        d = offset[None] + (err[:, sel] - mean_err[:, k].astype(np.float32))
        starts = np.flatnonzero(np.r_[True, o[sel][1:] != o[sel][:-1]])
        ii, jj = np.triu_indices(3)
        six = np.add.reduceat(d[..., ii] * d[..., jj], starts, axis=1)       # the 6 distinct entries
        scat = six[..., [[0, 1, 2], [1, 3, 4], [2, 4, 5]]].astype(np.float64)
        fitted[:, plane] = _smallest_eigenvector(scat, geo.normal[feats[plane]][None])
    nrm = _apply(r[:, None], fitted) - geo.normal[feats][None]
    return feats, pos, nrm


def relative_difference(a: Accuracy, b: Accuracy) -> dict[str, float]:
    """Largest relative differences |a − b| / b of the stations' and features' U95 (finite ones)."""
    def rel(x: FloatArray, y: FloatArray) -> float:
        ok = np.isfinite(x) & np.isfinite(y) & (y > 0)
        return float(np.max(np.abs(x[ok] - y[ok]) / y[ok], initial=0.0))

    return {"stations": rel(a.registration_u95_mm, b.registration_u95_mm),
            "stations_k2": rel(a.registration_u_k2_worst_mm, b.registration_u_k2_worst_mm),
            "features": rel(a.feature_u95_mm, b.feature_u95_mm),
            "features_k2": rel(a.feature_u_k2_worst_mm, b.feature_u_k2_worst_mm),
            "normals": rel(a.feature_normal_u95_mrad, b.feature_normal_u95_mrad)}


def with_accuracy(program: Any, accuracy: Accuracy, feature_names: list[str],
                  budget_mm: FloatArray | None = None) -> Any:
    """The :class:`~lrplan.assembly.program.Program` with the predicted accuracy in its fields:
    each station's ``registration_uncertainty_mm`` (95 % radius) / ``registration_u_k2_worst_mm``
    / ``registration_condition``, each measured feature's ``u95_mm`` (95 % radius) /
    ``u_k2_worst_mm`` / ``normal_u95_mrad`` / ``budget_mm`` (cell order of
    ``feature_names``, as ``accuracy``; stations in visiting order)."""
    index = {n: k for k, n in enumerate(feature_names)}
    budget = np.full(len(feature_names), np.nan) if budget_mm is None else \
        np.where(np.isfinite(budget_mm), budget_mm, np.nan)
    stations = []
    for t, st in enumerate(program.stations):
        feats = tuple(replace(fm, u95_mm=float(accuracy.feature_u95_mm[index[fm.feature]]),
                              u_k2_worst_mm=float(accuracy.feature_u_k2_worst_mm[index[fm.feature]]),
                              normal_u95_mrad=float(accuracy.feature_normal_u95_mrad[index[fm.feature]]),
                              budget_mm=float(budget[index[fm.feature]]))
                      for fm in st.features)
        stations.append(replace(st, features=feats,
                                registration_uncertainty_mm=float(accuracy.registration_u95_mm[t]),
                                registration_u_k2_worst_mm=float(accuracy.registration_u_k2_worst_mm[t]),
                                registration_condition=float(accuracy.condition[t])))
    return replace(program, stations=tuple(stations))


def accuracy_stats(cell: Cell) -> dict[str, Any]:
    """What the program's accuracy figures mean and what they rest on, as typed stats: the
    figures' definitions, the registration strategy, the spheres' calibration (or that it
    is unknown), the instrument's standard uncertainties and the MPE rule, and which of
    them are lrplan's defaults."""
    from ..model.instrument import Instrument, Registration

    inst, reg = cell.instrument, cell.registration
    cal = reg.calibration_mm(cell.sphere_names) * 1e3
    d0 = Instrument()
    defaults = sorted(f.name for f in fields(Instrument) if getattr(inst, f.name) == getattr(d0, f.name))
    return {"accuracy_figures": {
        "u95_mm": "95 % radius of the 3-D position error: P(|e| <= u95) = 0.95 (linearised Gaussian)",
        "u_k2_worst_mm": "k = 2 expanded uncertainty along the worst direction, 2 sqrt(lambda_max); "
                         "not a 95 % radius",
        "registration_uncertainty_mm": "95 % radius of a station's transform displacement at the part's "
                                       "worst point",
        "budget_mm": "a bound on u95_mm"},
        "registration_strategy": reg.strategy,
        "registration_strategy_default": reg == Registration(),
        "sphere_calibration_um": [round(float(c), 6) if np.isfinite(c) else None for c in cal],
        "sphere_calibration": "declared" if np.isfinite(cal).any() else "unknown (spheres free)",
        "instrument_sigma": {k: round(v, 6) for k, v in inst.standard_uncertainties().items()},
        "instrument_mpe_rule": inst.mpe_rule,
        "instrument_sphere_pattern": inst.sphere_pattern,
        "instrument_defaults_used": defaults}


#: Colours (linear RGB) of the accuracy views: within budget, within 20 % of it, over
#: budget (or an ill-conditioned registration), not measured.
COLOUR_OK, COLOUR_NEAR, COLOUR_OVER, COLOUR_NONE = (0.1, 0.65, 0.2), (0.95, 0.7, 0.1), (0.85, 0.1, 0.1), \
    (0.5, 0.5, 0.5)


def u95_colour(u95_mm: float, budget_mm: float, scale_mm: float) -> tuple[float, float, float]:
    """A feature's colour from its U95: against its budget when it has one (green / amber
    from 80 % / red over), else on a green → red ramp up to ``scale_mm`` (the program's
    largest U95). Grey when not measured."""
    if not np.isfinite(u95_mm) and not (np.isinf(u95_mm) and u95_mm > 0):
        return COLOUR_NONE
    if np.isfinite(budget_mm) and budget_mm > 0:
        r = u95_mm / budget_mm
        return COLOUR_OK if r <= 0.8 else COLOUR_NEAR if r <= 1.0 else COLOUR_OVER
    r = float(np.clip(u95_mm / scale_mm, 0.0, 1.0)) if np.isfinite(u95_mm) and scale_mm > 0 else 1.0
    ok, over = np.array(COLOUR_OK), np.array(COLOUR_OVER)
    c = (1 - r) * ok + r * over
    return (round(float(c[0]), 4), round(float(c[1]), 4), round(float(c[2]), 4))


__all__ = ["ILL_CONDITIONED", "K95", "Accuracy", "Chain", "accuracy_stats", "build_chain", "chain_of_program",
           "linearised", "monte_carlo", "relative_difference", "u95_colour", "with_accuracy"]
