"""First-order accuracy of a chain: the features' geometry and plane-fit Jacobians, the displacement
operator, the registration's U95 at the part's worst point, and :func:`linearised` (the figures of
:class:`Accuracy` by propagation).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..arrays import FloatArray, IntArray
from .chain import ILL_CONDITIONED, Accuracy, Chain, _skew
from .quantile import k2_worst, radius95
from .registration import _plan_registration, _Registration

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


def _registration_u95(chain: Chain, centroid: FloatArray, cov6: FloatArray,
                      broken: NDArray[np.bool_]) -> tuple[FloatArray, FloatArray]:
    """Per station (95 % radius, k = 2 worst-direction figure) (mm) of its transform's
    displacement at the part's worst feature point, both evaluated at every point
    (vectorised over points). The k = 2 figure 2 max_v |vᵀA(x)L| is convex in x, so its
    maximum over the points is at a vertex of their convex hull; no hull is computed for
    it (scipy.spatial's import cost a command ~0.3 s CPU): the covariances at every point
    are those of the radius, and the maximum over all points is the maximum over the
    hull's vertices (tests/test_accuracy.py compares the two)."""
    part = chain.points if len(chain.points) else chain.centres
    r95, k2 = np.zeros(len(cov6)), np.zeros(len(cov6))
    for t in range(len(cov6)):
        if broken[t]:
            r95[t] = k2[t] = np.inf
            continue
        a = _displacement_operator(part, centroid[t])
        cov = a @ cov6[t] @ np.swapaxes(a, 1, 2)
        worst = int(np.argmax(radius95(cov, exact=False)))  # the table, then the exact figure there
        r95[t] = float(radius95(cov[worst]))
        k2[t] = float(k2_worst(cov).max())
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
