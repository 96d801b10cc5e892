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
  Cov ξ_t = N_ξξ⁻¹ + K_t Q_ss K_tᵀ, K_t = N_ξξ⁻¹ N_ξs. Batched over programs (B) and stations;
  no loop over features or programs.

Monte Carlo (:func:`monte_carlo_transforms`): samples the readings (and calibration
errors), runs the *non-linear* estimators — per-station weighted Kabsch fits (nominal), or
a Gauss–Newton bundle adjustment with rotations updated on SO(3) (network, 3 iterations,
the same datum) — and returns each sample's fitted transforms.
"""

from __future__ import annotations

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


def network_cov6(centres: FloatArray, js: IntArray, valid: Any, cov: FloatArray,
                 calibration_mm: FloatArray | None) -> tuple[FloatArray, FloatArray]:
    """The bundle adjustment of B programs of m stations with n sphere slots (module docstring).

    ``js`` (B, m, n) sphere indices (any value where not ``valid``), ``cov`` (B, m, n, 3, 3)
    the readings' covariances (table frame). → (Cov ξ_t (B, m, 6, 6), c_t (B, m, 3))."""
    b_n, m, n = js.shape
    n_s = len(centres)
    c = station_centroids(centres, js, valid)
    a = _design(centres[js], c[:, :, None])                                     # (B, m, n, 3, 6)
    v = np.asarray(valid, dtype=bool)
    safe = np.where(v[..., None, None], cov, np.eye(3))
    w = np.where(v[..., None, None], np.linalg.inv(safe), 0.0)                   # (B, m, n, 3, 3)
    wa = w @ a
    n_xx = np.einsum("zmqka,zmqkc->zmac", a, wa)                                 # (B, m, 6, 6)
    n_xx_inv = _pinv_sym(n_xx, 1e-12)
    e = ((js[..., None] == np.arange(n_s)) & v[..., None]).astype(np.float64)   # (B, m, n, S)
    n_ss = np.einsum("zmqs,zmqij->zsij", e, w)                                    # (B, S, 3, 3)
    n_ss = n_ss + _calibration_weights(calibration_mm, n_s)[None, :, None, None] * np.eye(3)
    # Schur complement: Σ_t (W A)_q N_ξξ⁻¹ (W A)_rᵀ scattered to spheres (j_q, j_r)
    k = np.einsum("zmqia,zmac->zmqic", wa, n_xx_inv)                             # (B, m, n, 3, 6)
    inner = np.einsum("zmqic,zmrjc->zmqirj", k, wa)                              # (B, m, n, 3, n, 3)
    red = -np.einsum("zmqs,zmqirj,zmrt->zsitj", e, inner, e, optimize=True)
    idx = np.arange(n_s)
    red[:, idx, :, idx, :] += np.moveaxis(n_ss, 0, 1)
    q_ss = _pinv_sym(red.reshape(b_n, 3 * n_s, 3 * n_s)).reshape(b_n, n_s, 3, n_s, 3)
    q_slots = np.einsum("zmqs,zsitj,zmrt->zmqirj", e, q_ss, e, optimize=True)     # (B, m, n, 3, n, 3)
    # ξ_t = N_ξξ⁻¹ Σ_q (W A)_qᵀ (δs_q − y_q): the sphere part K_t = N_ξξ⁻¹ Σ_q (W A)_qᵀ
    kt = np.einsum("zmac,zmqic->zmaqi", n_xx_inv, wa)                            # (B, m, 6, n, 3)
    cov6 = n_xx_inv + np.einsum("zmaqi,zmqirj,zmcrj->zmac", kt, q_slots, kt, optimize=True)
    return cov6, c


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
               iterations: int = 3) -> tuple[FloatArray, FloatArray]:
    """The non-linear bundle adjustment of N samples of one program.

    ``readings`` (N, m, n, 3) sphere readings (table frame), ``weights`` (m, n, 3, 3) their
    W, ``c`` (m, 3) the stations' points, ``calib_obs`` (N, S, 3) the calibrated centres
    sampled, ``calib_w`` (S,) 1/σ² (0: free). The map of station t is x ↦ R_t (x − c_t) + c_t + τ_t.
    → (R (N, m, 3, 3), τ (N, m, 3)). The datum as :func:`network_cov6`: the sphere estimates
    keep Gᵀ(ŝ − s⁰) = 0 on the directions G the linearised network leaves free (KKT steps)."""
    n_smp, m, n, _ = readings.shape
    n_s = len(centres)
    v = np.asarray(valid, dtype=bool)
    e = ((js[..., None] == np.arange(n_s)) & v[..., None]).astype(np.float64)    # (m, n, S)
    w = np.where(v[..., None, None], weights, 0.0)
    rot = np.broadcast_to(np.eye(3), (n_smp, m, 3, 3)).copy()
    tau = np.zeros((n_smp, m, 3))
    s0 = np.broadcast_to(centres, (n_smp, n_s, 3))
    s = s0.copy()
    if (calib_w > 0).any():
        s = np.where((calib_w > 0)[None, :, None], calib_obs, s)
    idx = np.arange(n_s)
    g_datum = _datum_directions(centres, js, v, w, c, calib_w)             # (3S, k)
    k_d = g_datum.shape[1]
    for _ in range(iterations):
        vrel = np.einsum("smij,smnj->smni", rot, readings - c[None, :, None])    # R (y − c)
        res = vrel + (c + np.zeros_like(tau))[:, :, None] + tau[:, :, None] - np.einsum("mnk,skj->smnj", e, s)
        jac = np.zeros((n_smp, m, n, 3, 6))
        jac[..., :3] = -_skew(vrel)
        jac[..., 3:] = np.eye(3)
        wj = w[None] @ jac                                                          # (N, m, n, 3, 6)
        n_xx = np.einsum("smnka,smnkb->smab", jac, wj)
        g_x = np.einsum("smnka,smnk->sma", wj, res)
        n_xx_inv = _pinv_sym(n_xx, 1e-12)
        # sphere part: ∂res/∂s = −I (per slot)
        wres = np.einsum("mnij,smnj->smni", w, res)
        g_s = -np.einsum("mnk,smni->ski", e, wres) + calib_w[None, :, None] * (s - calib_obs)
        n_ss = np.einsum("mnk,mnij->kij", e, w) + calib_w[:, None, None] * np.eye(3)
        # reduce onto the spheres: N_sx = −(W J)ᵀ per slot
        k = np.einsum("smnia,smab->smnib", wj, n_xx_inv)
        inner = np.einsum("smqib,smrjb->smqirj", k, wj)
        red = -np.einsum("mqk,smqirj,mrl->skilj", e, inner, e, optimize=True)
        red[:, idx, :, idx, :] += n_ss[:, None]
        # g_s' = g_s − N_sx N_xx⁻¹ g_x, N_sx = −(W J)ᵀ e: + e (W J) N_xx⁻¹ g_x
        red_g = (g_s + np.einsum("mqk,smqia,sma->ski", e, k, g_x)).reshape(n_smp, -1)
        # the datum: Gᵀ(s + ds − s0) = 0 on the directions the observations leave free (KKT)
        kkt = np.zeros((n_smp, 3 * n_s + k_d, 3 * n_s + k_d))
        kkt[:, :3 * n_s, :3 * n_s] = red.reshape(n_smp, 3 * n_s, 3 * n_s)
        kkt[:, :3 * n_s, 3 * n_s:] = g_datum
        kkt[:, 3 * n_s:, :3 * n_s] = g_datum.T
        rhs = np.concatenate([-red_g, -(s - s0).reshape(n_smp, -1) @ g_datum], axis=1)
        ds = np.linalg.solve(kkt, rhs[..., None])[:, :3 * n_s, 0].reshape(n_smp, n_s, 3)
        # station steps: N_xx dξ = −(g_x + N_xs ds), N_xs ds = −Σ_q (W J)_qᵀ ds_{j_q}
        ds_slots = np.einsum("mnk,ski->smni", e, ds)
        dxi = -np.einsum("smab,smb->sma", n_xx_inv, g_x - np.einsum("smnia,smni->sma", wj, ds_slots))
        rot = _rodrigues(dxi[..., :3]) @ rot
        tau = tau + dxi[..., 3:]
        s = s + ds
    return rot, tau


def _datum_directions(centres: FloatArray, js: IntArray, valid: Any, w: FloatArray, c: FloatArray,
                      calib_w: FloatArray) -> FloatArray:
    """Orthonormal basis (3S, k) of the sphere-parameter directions the linearised network at
    the nominals leaves undetermined (the datum defect: rigid motions not fixed by the
    calibrated spheres, and spheres nobody measures) — the null space :func:`network_cov6`'s
    pseudo-inverse removes, so both paths use one datum."""
    n_s = len(centres)
    # the reduced normal matrix of network_cov6 at the nominals, via its covariance path
    a = _design(centres[js], c[:, None])[None]
    wv = np.where(np.asarray(valid)[None, ..., None, None], w[None], 0.0)
    wa = wv @ a
    n_xx_inv = _pinv_sym(np.einsum("zmqka,zmqkc->zmac", a, wa), 1e-12)
    e = ((js[..., None] == np.arange(n_s)) & np.asarray(valid)[..., None]).astype(np.float64)[None]
    inner = np.einsum("zmqic,zmrjc->zmqirj", np.einsum("zmqia,zmac->zmqic", wa, n_xx_inv), wa)
    red = -np.einsum("zmqs,zmqirj,zmrt->zsitj", e, inner, e, optimize=True)
    n_ss = np.einsum("zmqs,zmqij->zsij", e, wv) + calib_w[None, :, None, None] * np.eye(3)
    red[:, np.arange(n_s), :, np.arange(n_s), :] += np.moveaxis(n_ss, 0, 1)
    lam, vec = np.linalg.eigh(red.reshape(3 * n_s, 3 * n_s))
    free = lam <= DATUM_RTOL * max(float(lam[-1]), 1e-300)
    out: FloatArray = vec[:, free]
    return out


def check_strategy(strategy: str) -> None:
    if strategy not in ("chain", "nominal", "network"):
        raise CellError(f"unknown registration strategy {strategy!r}", where="accuracy.registration",
                        hint="use chain, nominal or network")
