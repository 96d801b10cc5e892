"""The two figures of a 3-D Gaussian error e ~ N(0, Σ): its 95 % radius and its k = 2 worst direction.

* :func:`radius95` — the radius r with P(|e| ≤ r) = 0.95: the 95th percentile of the
  length of the position error. |e|² = Σ λᵢ zᵢ² (λᵢ the eigenvalues of Σ, zᵢ standard
  normal) is a weighted sum of χ²₁ variables; its distribution is computed, not
  approximated by the isotropic χ²₃. Writing z = ρ·ω (ρ² ~ χ²₃, ω uniform on the unit
  sphere, independent), P(|e|² ≤ x) = E_ω[F₃(x / q(ω))] with q(ω) = Σ λᵢ ωᵢ² and F₃ the χ²₃
  distribution function: a smooth integral over the sphere, taken by Gauss–Legendre
  quadrature over one octant (the integrand is even in every ωᵢ), and the 95 % root found
  by Newton's method (the derivative is the same integral of the χ²₃ density). The radius
  lies between 1.960·√λ_max (all the variance on one axis) and 2.796·√λ_max (isotropic,
  √χ²₃(0.95)): r95 / (2·√λ_max) ∈ [0.980, 1.398].
* :func:`k2_worst` — 2·√λ_max, the expanded uncertainty (k = 2) along the worst direction.
  It is *not* a 95 % radius: the probability of |e| ≤ 2·√λ_max is 95.4 % in 1-D, 86.5 % for
  an isotropic 2-D error and 73.9 % for an isotropic 3-D error.

Speed: the figure depends on Σ only through √λ_max and the two ratios λ₂/λ_max, λ₃/λ_max,
so a table of r95/√λ_max over the ratios (65 × 65, bilinear interpolation, relative error
< 2·10⁻⁵; eigenvalues in closed form; :func:`compute_table` computes it, ~0.3 s CPU, so it is
read from the package's ``data/r95_table.npy``, written by ``python -m lrplan.accuracy.quantile
--write-table`` and checked against :func:`compute_table` by the tests) serves the
planner's millions of candidate pairs (``exact=False``); ``exact=True`` (what programs report) polishes the
tabulated value by two Newton steps of the quadrature, to ~1e-9 (the quadrature's own
error, 16 × 16 nodes: < 1e-7 relative even for ratios of 10⁻⁶).
"""

from __future__ import annotations

import argparse
import functools
import io
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..arrays import FloatArray

#: the coverage probability of the radius
P95 = 0.95
#: Gauss–Legendre nodes per octant axis (μ = cos polar angle, azimuth)
NODES = 16
#: ratio grid of the table (λ₂/λ_max and λ₃/λ_max each on TABLE_N points in [0, 1])
TABLE_N = 65
#: the table as :func:`compute_table` gives it (float64, .npy)
TABLE_FILE = Path(__file__).resolve().parents[1] / "data" / "r95_table.npy"


@functools.cache
def _octant() -> tuple[FloatArray, FloatArray]:
    """Directions ω² (K, 3) on the positive octant and their weights (K,), summing to 1."""
    x, w = np.polynomial.legendre.leggauss(NODES)
    mu, wmu = 0.5 * (x + 1.0), 0.5 * w                     # μ ∈ [0, 1]
    phi, wphi = 0.25 * np.pi * (x + 1.0), 0.25 * np.pi * w  # φ ∈ [0, π/2]
    m, p = np.meshgrid(mu, phi, indexing="ij")
    s2 = 1.0 - m**2
    om2 = np.stack([s2 * np.cos(p) ** 2, s2 * np.sin(p) ** 2, m**2], axis=-1).reshape(-1, 3)
    weight = (wmu[:, None] * wphi[None, :]).reshape(-1) / (0.5 * np.pi)
    return om2, weight


#: Cephes' rational approximations of erf (|x| ≤ 1: x·T(x²)/U(x²)) and of erfc (1 < |x| < 8:
#: e^(−x²)·P(x)/Q(x)), as in scipy.special.erf (ndtr.c, S. L. Moshier); U and Q's leading 1 implied
_ERF_T = (9.60497373987051638749e0, 9.00260197203842689217e1, 2.23200534594684319226e3,
          7.00332514112805075473e3, 5.55923013010394962768e4)
_ERF_U = (3.35617141647503099647e1, 5.21357949780152679795e2, 4.59432382970980127987e3,
          2.26290000613890934246e4, 4.92673942608635921086e4)
_ERFC_P = (2.46196981473530512524e-10, 5.64189564831068821977e-1, 7.46321056442269912687e0,
           4.86371970985681366614e1, 1.96520832956077098242e2, 5.26445194995477358631e2,
           9.34528527171957607540e2, 1.02755188689515710272e3, 5.57535335369399327526e2)
_ERFC_Q = (1.32281951154744992508e1, 8.67072140885989742329e1, 3.54937778887819891062e2,
           9.75708501743205489753e2, 1.82390916687909736289e3, 2.24633760818710981792e3,
           1.65666309194161350182e3, 5.57535340817727675546e2)


def _horner(x: FloatArray, coefficients: tuple[float, ...], monic: bool = False) -> FloatArray:
    """Σ c_k x^(n−k) by Horner's rule (``monic``: a leading 1 before the coefficients)."""
    out = x + coefficients[0] if monic else np.full_like(x, coefficients[0])
    for c in coefficients[1:]:
        out *= x
        out += c
    return out


def erf(x: FloatArray) -> FloatArray:
    """The error function, elementwise: scipy.special.erf's algorithm (Cephes), the same
    operations in the same order, in numpy (bit for bit scipy's values where numpy's exp is
    the C library's; tests/test_accuracy_figures.py). Importing scipy.special costs a command
    ~0.2 s CPU for this one function."""
    x = np.asarray(x, dtype=np.float64)
    a = np.abs(x)
    out = np.ones_like(a)                                   # |x| ≥ 8: erfc < 1e-29, 1 − erfc is 1
    near = a <= 1.0
    z = a[near] * a[near]
    out[near] = a[near] * _horner(z, _ERF_T) / _horner(z, _ERF_U, monic=True)
    mid = ~near & (a < 8.0)                                 # NaN is neither
    m = a[mid]
    out[mid] = 1.0 - (np.exp(-m * m) * _horner(m, _ERFC_P)) / _horner(m, _ERFC_Q, monic=True)
    out[np.isnan(a)] = np.nan
    signed: FloatArray = np.copysign(out, x)                # erf(−x) = −erf(x), as Cephes computes it
    return signed


def _chi2_3_cdf(y: FloatArray) -> FloatArray:
    """F₃(y) = erf(√(y/2)) − √(2y/π)·e^(−y/2), the χ²₃ distribution function in closed form."""
    h = np.sqrt(0.5 * np.maximum(y, 0.0))
    out: FloatArray = erf(h) - (2.0 / np.sqrt(np.pi)) * h * np.exp(-h * h)
    return out


def _chi2_3_pdf(y: FloatArray) -> FloatArray:
    out: FloatArray = np.sqrt(np.maximum(y, 0.0) / (2.0 * np.pi)) * np.exp(-0.5 * y)
    return out


def _newton(lam: FloatArray, x: FloatArray, steps: int) -> FloatArray:
    """Newton steps on P(Σ λᵢ zᵢ² ≤ x) = P95 for normalised eigenvalues lam (n, 3), λ_max = 1."""
    om2, wt = _octant()
    q = np.maximum(lam @ om2.T, 1e-300)                      # (n, K)
    lo, hi = 3.841458820694124, 7.814727903251178            # χ²₁(0.95), χ²₃(0.95): the bracket
    for _ in range(steps):
        y = x[:, None] / q
        cdf = _chi2_3_cdf(y) @ wt
        pdf = (_chi2_3_pdf(y) / q) @ wt
        x = np.clip(x - (cdf - P95) / np.maximum(pdf, 1e-300), lo, hi)
    return x


def _start(lam: FloatArray) -> FloatArray:
    """Patnaik's two-moment start: Σ λᵢ zᵢ² ≈ c·χ²_ν, c = Σλ²/Σλ, ν = (Σλ)²/Σλ², with the
    Wilson–Hilferty quantile of χ²_ν (within a few % of the root)."""
    s1, s2 = lam.sum(axis=1), (lam**2).sum(axis=1)
    nu = s1**2 / s2
    q = nu * (1.0 - 2.0 / (9.0 * nu) + 1.6448536269514722 * np.sqrt(2.0 / (9.0 * nu))) ** 3
    out: FloatArray = np.clip(s2 / s1 * q, 3.841458820694124, 7.814727903251178)
    return out


@functools.cache
def _table() -> FloatArray:
    """The table of :func:`compute_table`, read from ``TABLE_FILE`` (computed when the file
    is missing or not a finite float64 table of TABLE_N × TABLE_N)."""
    try:
        table = np.load(TABLE_FILE, allow_pickle=False)
    except (OSError, ValueError):
        return compute_table()
    if table.shape != (TABLE_N, TABLE_N) or table.dtype != np.float64 or not np.isfinite(table).all():
        return compute_table()
    out: FloatArray = table
    return out


def compute_table() -> FloatArray:
    """r95/√λ_max on the grid (a, b) ∈ [0, 1]², a = λ₂/λ_max, b = λ₃/λ_max (symmetric: the
    half a ≥ b is computed, then mirrored)."""
    g = np.linspace(0.0, 1.0, TABLE_N)
    i, j = np.tril_indices(TABLE_N)
    lam = np.stack([np.ones(i.size), g[i], g[j]], axis=1)
    out = np.zeros((TABLE_N, TABLE_N))
    out[i, j] = np.sqrt(_newton(lam, _start(lam), 4))
    out[j, i] = out[i, j]
    return out


def eigvalsh3(a: FloatArray) -> FloatArray:
    """Eigenvalues, ascending (..., 3), of symmetric 3 × 3 matrices (..., 3, 3) in closed form
    (the trigonometric solution of the characteristic cubic, O. K. Smith, CACM 4(4), 1961):
    elementwise numpy, about 2.5× faster than LAPACK's per-matrix calls; absolute error
    ~1e-13 of the largest eigenvalue."""
    a11, a22, a33 = a[..., 0, 0], a[..., 1, 1], a[..., 2, 2]
    a12, a13, a23 = a[..., 0, 1], a[..., 0, 2], a[..., 1, 2]
    q = (a11 + a22 + a33) / 3.0
    b11, b22, b33 = a11 - q, a22 - q, a33 - q
    p = np.sqrt((b11 * b11 + b22 * b22 + b33 * b33 + 2.0 * (a12 * a12 + a13 * a13 + a23 * a23)) / 6.0)
    det = b11 * (b22 * b33 - a23 * a23) - a12 * (a12 * b33 - a23 * a13) + a13 * (a12 * a23 - b22 * a13)
    ps = np.where(p > 0, p, 1.0)
    phi = np.arccos(np.clip(det / (2.0 * ps**3), -1.0, 1.0)) / 3.0
    top = q + 2.0 * p * np.cos(phi)
    low = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    out: FloatArray = np.stack([low, 3.0 * q - top - low, top], axis=-1)
    return out


def _ratios(cov: FloatArray, closed_form: bool = False) -> tuple[FloatArray, FloatArray]:
    """√λ_max (...) and the eigenvalue ratios (..., 2) of covariances (..., 3, 3)."""
    lam = np.maximum(eigvalsh3(cov) if closed_form else np.linalg.eigvalsh(cov), 0.0)
    top = lam[..., 2]
    safe = np.where(top > 0, top, 1.0)
    return np.sqrt(top), np.stack([lam[..., 1] / safe, lam[..., 0] / safe], axis=-1)


def _interpolate(ab: FloatArray) -> FloatArray:
    t = _table()
    h = TABLE_N - 1
    u = np.clip(ab * h, 0.0, h - 1e-9)
    i, j = u[..., 0].astype(np.int64), u[..., 1].astype(np.int64)
    fa, fb = u[..., 0] - i, u[..., 1] - j
    out: FloatArray = ((1 - fa) * (1 - fb) * t[i, j] + fa * (1 - fb) * t[i + 1, j]
                       + (1 - fa) * fb * t[i, j + 1] + fa * fb * t[i + 1, j + 1])
    return out


def radius95(cov: FloatArray, exact: bool = True) -> FloatArray:
    """The 95 % radius of e ~ N(0, Σ) for covariances (..., 3, 3) (√ of their unit: mm² → mm).

    NaN stays NaN (via the eigenvalues); a zero covariance gives 0."""
    c = np.asarray(cov, dtype=np.float64)
    finite: NDArray[np.bool_] = np.asarray(np.isfinite(c).all(axis=(-1, -2)))
    c = np.where(finite[..., None, None], c, 0.0)
    root, ab = _ratios(c, closed_form=not exact)
    factor = _interpolate(ab)
    if exact and factor.size:
        flat = ab.reshape(-1, 2)
        lam = np.concatenate([np.ones((len(flat), 1)), flat], axis=1)
        factor = np.sqrt(_newton(lam, factor.reshape(-1) ** 2, 2)).reshape(factor.shape)
    out: FloatArray = np.where(finite, root * factor, np.nan)
    return out


def k2_worst(cov: FloatArray) -> FloatArray:
    """2·√λ_max of covariances (..., 3, 3): the k = 2 expanded uncertainty along the worst direction."""
    c = np.asarray(cov, dtype=np.float64)
    finite: NDArray[np.bool_] = np.asarray(np.isfinite(c).all(axis=(-1, -2)))
    lam = np.linalg.eigvalsh(np.where(finite[..., None, None], c, 0.0))[..., -1]
    out: FloatArray = np.where(finite, 2.0 * np.sqrt(np.maximum(lam, 0.0)), np.nan)
    return out


def coverage_of_radius(cov: FloatArray, r: FloatArray) -> FloatArray:
    """P(|e| ≤ r) for e ~ N(0, Σ), covariances (n, 3, 3), radii (n,) (the quadrature above)."""
    lam = np.maximum(np.linalg.eigvalsh(np.asarray(cov, dtype=np.float64)), 0.0)
    om2, wt = _octant()
    q = np.maximum(lam[:, ::-1] @ om2.T, 1e-300)
    out: FloatArray = _chi2_3_cdf((np.asarray(r, dtype=np.float64) ** 2)[:, None] / q) @ wt
    return out


def main(argv: list[str] | None = None) -> None:
    """``python -m lrplan.accuracy.quantile --write-table``: write ``TABLE_FILE`` again."""
    ap = argparse.ArgumentParser(description=main.__doc__)
    ap.add_argument("--write-table", action="store_true",
                    help=f"write {TABLE_FILE.name} from compute_table()")
    if ap.parse_args(argv).write_table:
        from ..files.io import write_bytes_atomic

        buf = io.BytesIO()
        np.save(buf, compute_table(), allow_pickle=False)
        write_bytes_atomic(TABLE_FILE, buf.getvalue())


__all__ = ["P95", "coverage_of_radius", "k2_worst", "radius95"]

if __name__ == "__main__":
    main()
