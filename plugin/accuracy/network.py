"""The ``nominal`` and ``network`` registrations, linearised and by Monte Carlo.

Frame and notation as :mod:`lrplan.accuracy.uncertainty`: a station's transform error is a
small rigid motion ξ = (ω, τ) about a point c_t; a reading y of a sphere whose true centre
is s (table frame) is y = s − A(s, c_t) ξ_t + ε, A(x, c) ξ = ω × (x − c) + τ, ε ~ N(0, D).

* ``nominal``: every station is fitted, on its own, onto the spheres' calibrated centres
  s̃_j = s_j + κ_j (κ_j ~ N(0, σ_j² I), the calibration error, the same at every station), by
  the weighted rigid fit of :mod:`.uncertainty` (scalar weights 1 / (tr D / 3 + σ_j²)):
  Cov ξ = Gʸ (D + σ² I) Gʸᵀ per station.
* ``network``: all stations and all sphere positions adjusted together — the linearised
  bundle adjustment of laser-tracker networks, predicted before anything is measured.
  Unknowns ξ_t (6 per station) and δs_j (3 per sphere); observations every sphere reading
  (weight W = D⁻¹, full 3 × 3) and, for calibrated spheres, the pseudo-observation δs_j = κ_j
  (weight 1/σ_j²). The normal equations are reduced onto the spheres (Schur complement of the
  6 × 6 station blocks): N_red = N_ss − Σ_t N_sξ N_ξξ⁻¹ N_ξs. The datum: the calibrated
  spheres where they fix it; else a minimal constraint — the pseudo-inverse of N_red, i.e.
  the inner constraint (the sphere estimates' rigid motion relative to the nominals is
  zero, least squares), over the directions the calibration leaves free. Then
  Cov ξ_t = N_ξξ⁻¹ + K_t Q_ss K_tᵀ, K_t = N_ξξ⁻¹ N_ξs. Each station's part (N_ξξ⁻¹, K_t and
  its block of N_red, :class:`StationTerms`) depends on that station alone, so planning
  computes it once per configuration and a program's network is the sum of its stations'
  blocks and one 3S × 3S pseudo-inverse (:func:`network_from_terms`; :mod:`.network_plan`).
  Batched over programs (B) and stations; no loop over features or programs.

Monte Carlo (:mod:`.montecarlo`): samples the readings (and calibration errors) and runs the
*non-linear* estimators — per-station weighted Kabsch fits (nominal), or the bundle
adjustment (:func:`bundle_fit`: the exact least-squares solution, rotations on SO(3), the
same datum).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..arrays import FloatArray, IntArray
from ..errors import CellError

#: eigenvalues of N_red below this fraction of the largest are the datum's free directions
DATUM_RTOL = 1e-9


def _skew(v: FloatArray) -> FloatArray:
    z = np.zeros(v.shape[:-1])
    return np.stack([np.stack([z, -v[..., 2], v[..., 1]], -1),
                     np.stack([v[..., 2], z, -v[..., 0]], -1),
                     np.stack([-v[..., 1], v[..., 0], z], -1)], -2)


def _design(x: FloatArray, c: FloatArray) -> FloatArray:
    """A(x, c) (..., 3, 6): ω × (x − c) + τ = A ξ."""
    a = np.zeros(x.shape[:-1] + (3, 6))
    a[..., :3] = -_skew(x - c)
    a[..., 3:] = np.eye(3)
    return a


def _pinv_sym(n: FloatArray, rtol: float = DATUM_RTOL) -> FloatArray:
    """Pseudo-inverses of symmetric PSD matrices (..., k, k) (eigenvalues ≤ rtol·max dropped)."""
    lam, vec = np.linalg.eigh(n)
    top = np.maximum(lam[..., -1:], 1e-300)
    inv = np.where(lam > rtol * top, 1.0 / np.where(lam > 0, lam, 1.0), 0.0)
    out: FloatArray = (vec * inv[..., None, :]) @ np.swapaxes(vec, -1, -2)
    return out


def _calibration_weights(calibration_mm: FloatArray | None, n_s: int) -> FloatArray:
    """1/σ² per sphere (0 where uncalibrated, σ = inf)."""
    if calibration_mm is None or len(calibration_mm) == 0:
        return np.zeros(n_s)
    cal = np.maximum(np.asarray(calibration_mm, dtype=np.float64), 1e-6)   # σ = 0 read as 1 nm
    out: FloatArray = np.where(np.isfinite(cal), 1.0 / cal**2, 0.0)
    return out


def station_centroids(centres: FloatArray, js: IntArray, valid: Any) -> FloatArray:
    """c_t (B, m, 3): the mean nominal centre of each station's spheres (the point τ refers to)."""
    v = np.asarray(valid, dtype=np.float64)
    cnt = np.maximum(v.sum(-1), 1.0)
    out: FloatArray = np.einsum("bmn,bmni->bmi", v, centres[js]) / cnt[..., None]
    return out


@dataclass
class StationTerms:
    """Each station's own part of the network, B programs of m stations with n sphere slots (the
    slots' coordinates flattened, row 3q + i): ``n_inv`` (B, m, 6, 6) N_ξξ⁻¹, ``k`` (B, m, 6, 3n)
    K = N_ξξ⁻¹ (W A)ᵀ, ``red`` (B, m, 3n, 3n) the station's block of the reduced normal matrix
    W − (W A) N_ξξ⁻¹ (W A)ᵀ (positive semi-definite, zero on padding), ``centroid`` (B, m, 3) c_t.
    They depend on the station alone: planning computes them once per configuration."""

    n_inv: FloatArray
    k: FloatArray
    red: FloatArray
    centroid: FloatArray


def station_terms(centres: FloatArray, js: IntArray, valid: Any, cov: FloatArray) -> StationTerms:
    """:class:`StationTerms` of stations measuring spheres ``js`` (B, m, n) (any value where not
    ``valid``) with reading covariances ``cov`` (B, m, n, 3, 3)."""
    v = np.asarray(valid, dtype=bool)
    safe = np.where(v[..., None, None], cov, np.eye(3))
    w = np.where(v[..., None, None], np.linalg.inv(safe), 0.0)
    return _terms_of_weights(centres, js, v, w, station_centroids(centres, js, v))


def _terms_of_weights(centres: FloatArray, js: IntArray, v: Any, w: FloatArray,
                      c: FloatArray) -> StationTerms:
    b_n, m, n = js.shape
    a = _design(centres[js], c[:, :, None]).reshape(b_n, m, 3 * n, 6)
    wa = (w @ a.reshape(b_n, m, n, 3, 6)).reshape(a.shape)                      # zero where not valid
    n_inv = _pinv_sym(np.swapaxes(a, -1, -2) @ wa, 1e-12)
    k = n_inv @ np.swapaxes(wa, -1, -2)
    blocks = np.zeros((b_n, m, n, 3, n, 3))
    q = np.arange(n)
    blocks[:, :, q, :, q, :] = np.moveaxis(w, 2, 0)
    red = blocks.reshape(b_n, m, 3 * n, 3 * n) - wa @ k
    return StationTerms(n_inv, k, red, c)


def _slot_rows(js: IntArray) -> IntArray:
    """(B, m, 3n): each slot coordinate's row 3 j + i in the spheres' unknowns."""
    b_n, m, n = js.shape
    out: IntArray = (3 * np.asarray(js)[..., None] + np.arange(3)).reshape(b_n, m, 3 * n)
    return out


def reduced_matrix(terms: StationTerms, js: IntArray, n_s: int, cal_w: FloatArray) -> FloatArray:
    """N_red (B, 3S, 3S): the stations' blocks scattered onto their spheres (summed in station
    order), plus the calibration weights on the diagonal."""
    b_n = js.shape[0]
    dim = 3 * n_s
    rows = _slot_rows(js)
    lin = np.arange(b_n)[:, None, None, None] * dim * dim + rows[..., :, None] * dim + rows[..., None, :]
    flat = np.asarray(np.bincount(lin.ravel(), weights=terms.red.ravel(), minlength=b_n * dim * dim),
                      dtype=np.float64)
    out: FloatArray = flat.reshape(b_n, dim, dim) + np.diag(np.repeat(cal_w, 3))
    return out


def network_from_terms(terms: StationTerms, js: IntArray, n_s: int, cal_w: FloatArray) -> FloatArray:
    """Cov ξ_t (B, m, 6, 6) = N_ξξ⁻¹ + K_t Q_ss K_tᵀ, Q_ss the pseudo-inverse of
    :func:`reduced_matrix` (the datum: module docstring)."""
    q = _pinv_sym(reduced_matrix(terms, js, n_s, cal_w))
    rows = _slot_rows(js)
    q_slots = q[np.arange(js.shape[0])[:, None, None, None], rows[..., :, None], rows[..., None, :]]
    out: FloatArray = terms.n_inv + terms.k @ q_slots @ np.swapaxes(terms.k, -1, -2)
    return out


def network_cov6(centres: FloatArray, js: IntArray, valid: Any, cov: FloatArray,
                 calibration_mm: FloatArray | None) -> tuple[FloatArray, FloatArray]:
    """The bundle adjustment of B programs of m stations with n sphere slots (module docstring).

    ``js`` (B, m, n) sphere indices (any value where not ``valid``), ``cov`` (B, m, n, 3, 3)
    the readings' covariances (table frame). → (Cov ξ_t (B, m, 6, 6), c_t (B, m, 3))."""
    terms = station_terms(centres, js, valid, cov)
    js0 = np.where(np.asarray(valid, dtype=bool), js, 0)
    n_s = len(centres)
    return network_from_terms(terms, js0, n_s, _calibration_weights(calibration_mm, n_s)), terms.centroid


def nominal_cov6(centres: FloatArray, js: IntArray, valid: Any, cov: FloatArray,
                 calibration_mm: FloatArray | None, fit: Any) -> tuple[FloatArray, FloatArray, FloatArray,
                                                                       FloatArray]:
    """Every station fitted onto the calibrated nominals (module docstring), B programs of m stations.

    ``fit`` is :func:`lrplan.accuracy.registration._fit_operator`. → (Cov ξ (B, m, 6, 6), centroid
    (B, m, 3), condition (B, m), weights (B, m, n))."""
    b_n, m, n = js.shape
    cal = np.full(len(centres), np.inf) if calibration_mm is None or len(calibration_mm) == 0 else \
        np.asarray(calibration_mm, dtype=np.float64)
    var_cal = np.where(np.asarray(valid), cal[js] ** 2, 0.0)                       # (B, m, n)
    flat = (b_n * m, n)
    tot = cov.reshape(*flat, 3, 3) + var_cal.reshape(flat)[..., None, None] * np.eye(3)
    ok = np.asarray(valid).reshape(flat) & np.isfinite(var_cal.reshape(flat))
    w = np.where(ok, 1.0 / np.where(ok, np.einsum("kqii->kq", np.where(ok[..., None, None], tot, 0.0)) / 3,
                                    1.0), 0.0)
    cen, a_op, cond = fit(centres[js].reshape(*flat, 3), w)
    wsum = np.maximum(w.sum(1), 1e-300)[:, None]
    tau_op = (-w / wsum)[:, None, :, None] * np.eye(3)[None, :, None, :]
    gy = np.concatenate([np.swapaxes(a_op, 1, 2), tau_op], 1)  # (k, 6, n, 3)
    tot = np.where(ok[..., None, None], tot, 0.0)
    cov6 = np.einsum("kaqi,kqij,kbqj->kab", gy, tot, gy)
    bad = ~(np.asarray(valid).reshape(flat) <= ok).all(1)   # a measured sphere without calibration
    cond = np.where(bad, np.inf, cond)
    return (cov6.reshape(b_n, m, 6, 6), cen.reshape(b_n, m, 3), cond.reshape(b_n, m),
            w.reshape(b_n, m, n))


# ----------------------------------------------------------------------------- Monte Carlo

def _rodrigues(w: FloatArray) -> FloatArray:
    """exp([w]×) (..., 3, 3) of rotation vectors (..., 3)."""
    th = np.linalg.norm(w, axis=-1)[..., None, None]
    k = _skew(w)
    small = th < 1e-12
    ths = np.where(small, 1.0, th)
    a = np.where(small, 1.0, np.sin(ths) / ths)
    b = np.where(small, 0.5, (1 - np.cos(ths)) / ths**2)
    out: FloatArray = np.eye(3) + a * k + b * (k @ k)
    return out


def bundle_fit(readings: FloatArray, valid: Any, js: IntArray, centres: FloatArray, weights: FloatArray,
               c: FloatArray, calib_obs: FloatArray, calib_w: FloatArray,
               iterations: int = 4) -> tuple[FloatArray, FloatArray]:
    """The non-linear bundle adjustment of N samples of one program.

    ``readings`` (N, m, n, 3) sphere readings (table frame), ``weights`` (m, n, 3, 3) their
    W, ``c`` (m, 3) the stations' points, ``calib_obs`` (N, S, 3) the calibrated centres
    sampled, ``calib_w`` (S,) 1/σ² (0: free). The map of station t is x ↦ R_t (x − c_t) + c_t + τ_t.
    → (R (N, m, 3, 3), τ (N, m, 3)). The datum as :func:`network_cov6`: the sphere estimates
    keep Gᵀ(ŝ − s⁰) = 0 on the directions G the linearised network leaves free (KKT steps).

    Newton steps on the exact gradient (the residuals and Jacobians of every sample at its
    current estimate, rotations updated on SO(3)) with the normal matrix of the nominal
    geometry, the same for every sample (a chord method): its fixed point is the exact
    least-squares solution, as Gauss–Newton's, and each step shrinks the error by about the
    relative change of the Jacobian (≈ 1e-3 on the test cells), so four steps converge to
    rounding. The step operator is factored once for all samples."""
    n_smp, m, n, _ = readings.shape
    n_s = len(centres)
    v = np.asarray(valid, dtype=bool)
    e = (js[..., None] == np.arange(n_s)) & v[..., None]                          # (m, n, S)
    w = np.where(v[..., None, None], weights, 0.0)
    terms = _terms_of_weights(centres, js[None], v[None], w[None], c[None])
    mat = reduced_matrix(terms, np.where(v, js, 0)[None], n_s, calib_w)[0]       # (3S, 3S)
    lam, vec = np.linalg.eigh(mat)
    g_datum = vec[:, lam <= DATUM_RTOL * max(float(lam[-1]), 1e-300)]          # (3S, k): the datum's
    k_d, dim = g_datum.shape[1], 3 * n_s
    kkt = np.zeros((dim + k_d, dim + k_d))
    kkt[:dim, :dim], kkt[:dim, dim:], kkt[dim:, :dim] = mat, g_datum, g_datum.T
    step = np.linalg.inv(kkt)[:dim]                                              # (3S, 3S + k)
    n_inv, k = terms.n_inv[0], terms.k[0]                                        # (m, 6, 6), (m, 6, 3n)
    rot = np.broadcast_to(np.eye(3), (n_smp, m, 3, 3)).copy()
    tau = np.zeros((n_smp, m, 3))
    s0 = np.broadcast_to(centres, (n_smp, n_s, 3))
    s = np.where((calib_w > 0)[None, :, None], calib_obs, s0) if (calib_w > 0).any() else s0.copy()
    ef = e.astype(np.float64)
    onehot = ef.reshape(m * n, n_s).T                                            # (S, m n)
    vf = v[None, :, :, None]
    d = readings - c[None, :, None]
    w_flat = np.broadcast_to(w.reshape(m * n, 3, 3), (n_smp, m * n, 3, 3))
    for _ in range(iterations):
        vrel = d @ np.swapaxes(rot, -1, -2)                                      # R (y − c), (N, m, n, 3)
        res = vrel + (c + tau)[:, :, None] - np.where(vf, s[:, js], 0.0)
        wres = (w_flat @ res.reshape(n_smp, m * n, 3, 1)).reshape(n_smp, m, n, 3)
        g_x = np.concatenate([np.cross(vrel, wres).sum(2), wres.sum(2)], axis=-1)  # Jᵀ W r, J = [−[v]×, I]
        g_s = -(onehot @ wres.reshape(n_smp, m * n, 3)) + calib_w[None, :, None] * (s - calib_obs)
        # the stations eliminated: g_s − N_sξ N_ξξ⁻¹ g_ξ, with −N_sξ N_ξξ⁻¹ = (W A) N_ξξ⁻¹ = Kᵀ per slot
        kg = np.swapaxes(np.swapaxes(g_x, 0, 1) @ k, 0, 1)                       # (N, m, 3n)
        red_g = g_s + onehot @ kg.reshape(n_smp, m * n, 3)
        rhs = np.concatenate([-red_g.reshape(n_smp, dim), -(s - s0).reshape(n_smp, dim) @ g_datum], axis=1)
        ds = (rhs @ step.T).reshape(n_smp, n_s, 3)
        # the stations' steps: N_ξξ dξ = −(g_ξ + N_ξs ds) = −g_ξ + (W A)ᵀ ds per slot
        ds_slots = np.where(vf, ds[:, js], 0.0).reshape(n_smp, m, 3 * n)
        dxi = np.swapaxes(np.swapaxes(ds_slots, 0, 1) @ np.swapaxes(k, 1, 2)
                          - np.swapaxes(g_x, 0, 1) @ n_inv, 0, 1)                # n_inv symmetric
        rot = _rodrigues(dxi[..., :3]) @ rot
        tau = tau + dxi[..., 3:]
        s = s + ds
    return rot, tau


def check_strategy(strategy: str) -> None:
    if strategy not in ("chain", "nominal", "network"):
        raise CellError(f"unknown registration strategy {strategy!r}", where="accuracy.registration",
                        hint="use chain, nominal or network")
