"""The Monte Carlo's draws do not depend on the eigenvectors LAPACK returns.

A covariance has many square roots (V √Λ for any eigenbasis V: signs, a rotation within a
repeated eigenvalue), and which eigenbasis LAPACK returns depends on the CPU's BLAS kernel:
with V √Λ the same seed gave other samples on another machine (a budgeted plan of the demo
kept another program there). The draws use the principal square root, which is unique.
"""

from __future__ import annotations

import numpy as np
import pytest
from lrplan.accuracy.montecarlo import _sample
from scipy.linalg import sqrtm


def _covariances(rng: np.random.Generator, k: int) -> np.ndarray:
    a = rng.normal(size=(k, 3, 3))
    cov = a @ np.swapaxes(a, 1, 2) * 1e-6
    cov[0] = 4e-6 * np.eye(3)                                  # one repeated eigenvalue: any basis
    cov[1] = np.diag([1e-6, 1e-6, 9e-6])                       # a repeated pair
    return cov


def test_the_draws_are_the_principal_root_times_the_normals() -> None:
    rng = np.random.default_rng(3)
    cov = _covariances(rng, 12)
    got = _sample(np.random.default_rng(7), cov, 50)
    z = np.random.default_rng(7).standard_normal((50, len(cov), 3))
    root = np.stack([np.real(sqrtm(c)) for c in cov])        # an independent principal root
    want = np.einsum("kij,nkj->nki", root, z)
    assert np.allclose(got, want, rtol=1e-9, atol=1e-15)


def test_another_eigenbasis_gives_the_same_draws(monkeypatch: pytest.MonkeyPatch) -> None:
    """eigh's vectors flipped and rotated within the repeated eigenvalues, as another kernel
    may return them: the same samples (to rounding)."""
    rng = np.random.default_rng(5)
    cov = _covariances(rng, 6)
    first = _sample(np.random.default_rng(1), cov, 20, keep=np.array([0, 1, 3, 5]))
    eigh = np.linalg.eigh

    def other_basis(c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lam, vec = eigh(c)
        vec = vec * np.array([-1.0, 1.0, -1.0])              # signs
        t = 0.7                                               # a rotation of the first two
        rot = np.array([[np.cos(t), -np.sin(t), 0.0], [np.sin(t), np.cos(t), 0.0], [0.0, 0.0, 1.0]])
        same = np.isclose(lam[:, 0], lam[:, 1], rtol=1e-9)
        vec[same] = vec[same] @ rot
        return lam, vec

    monkeypatch.setattr(np.linalg, "eigh", other_basis)
    second = _sample(np.random.default_rng(1), cov, 20, keep=np.array([0, 1, 3, 5]))
    assert np.allclose(first, second, rtol=1e-12, atol=1e-18)
