"""Monte Carlo accuracy of a chain: sampled readings, batched weighted Kabsch fits station after station
(chain and network), per-scan errors, sample covariances and the features' errors, and
:func:`monte_carlo`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..arrays import FloatArray, IntArray
from ..model.instrument import pattern_normals
from .chain import Accuracy, Chain
from .linearised import _feature_geometry, _FeatureGeometry, _finish
from .network import bundle_fit
from .registration import _padded, _plan_registration, _Registration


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


def _sample(rng: np.random.Generator, cov: FloatArray, n: int, dtype: type = np.float64,
            keep: IntArray | None = None) -> FloatArray:
    """n samples (n, k, 3) of zero-mean normal errors with covariances (k, 3, 3).

    ``dtype`` float32 serves the feature points' errors (µm-sized: 7 digits are plenty,
    and it halves the memory traffic); sphere centres stay float64 for the fits. ``keep``:
    only those of the k (n, len(keep), 3), the same values as in the full draw (every
    normal is drawn, so the generator's stream and what follows stay the same)."""
    z = rng.standard_normal((n, len(cov), 3), dtype=dtype)
    if keep is not None:
        cov, z = cov[keep], z[:, keep]
    # the principal square root V √Λ Vᵀ: unique, so the samples do not depend on which
    # eigenvectors LAPACK returns (their signs, a rotation within a repeated eigenvalue:
    # the CPU's BLAS kernel picks them; V √Λ alone gave other draws on another machine)
    lam, vec = np.linalg.eigh(cov)
    root = np.einsum("kij,kj,klj->kil", vec, np.sqrt(np.maximum(lam, 0.0)), vec).astype(dtype)
    return _apply(root[None], z)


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


def monte_carlo(chain: Chain, samples: int = 2000, seed: int = 0, per_scan: bool = False,
                features: NDArray[np.bool_] | None = None) -> Accuracy:
    """Sample every reading of the program (and the spheres' calibration errors) and run the
    actual non-linear fits of its strategy: the chain's sequential Kabsch fits, each
    station's Kabsch fit onto the calibrated nominals, or the bundle adjustment; sample
    covariances of the transforms and the features. ``per_scan``: every sphere reading is a
    simulated scan with its own random pattern and fit (:func:`_scan_errors`) instead of a
    Gaussian draw from the model's centre covariance (the model should then be ``random``).
    ``features`` (F,) bool: only those features' errors are formed (the others' figures NaN);
    every reading is still drawn, so theirs are the figures of the full run, sample for sample,
    and so are the stations'."""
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
            keep = None if features is None else np.flatnonzero(features[chain.owner[rows]])
            err = _sample(rng, chain.point_cov[t], n, np.float32, keep)
            if keep is not None:
                rows = rows[keep]
            if rows.size == 0:
                continue
            feats, pos, nrm = _feature_errors(chain, geo, rows, err, r, pb, qb)
            pos_cov[feats] = _sample_cov(pos)
            nrm_cov[feats] = _sample_cov(nrm)
    cov6 = _sample_cov(np.swapaxes(xi, 0, 1)) if chain.n_stations else np.zeros((0, 6, 6))
    if features is not None:
        pos_cov[~features] = np.nan
        nrm_cov[~features] = np.nan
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
