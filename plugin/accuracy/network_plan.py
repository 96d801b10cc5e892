"""Planning with ``network`` registration: the stations' network terms computed once per
configuration (:class:`NetworkCache`); the network's bound and completion use it
(:mod:`.network_budget`).

**Incremental evaluation.** A program's network is the sum of its stations' blocks of the
reduced normal matrix N_red (3S × 3S) and one pseudo-inverse (:func:`.network.network_from_terms`);
each block, N_ξξ⁻¹ and K_t depend on the station alone. The cache keeps them per
configuration, so a candidate program (a station inserted, removed or swapped) costs the sum
of its cached blocks, one batched 3S × 3S eigendecomposition and K_t Q K_tᵀ per station —
the same arithmetic as the full solve, in the same order (the figures agree to rounding;
tests/test_network_plan.py holds them within 1e-12 relative). With S spheres the reduced
system is tiny (18 × 18 for six), so the exact re-solve costs no more than a Woodbury
update of rank 3 n_t − 6 would, and it keeps the datum exact when a station adds a sphere.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..arrays import BoolArray, FloatArray, IntArray
from .chain import ILL_CONDITIONED
from .network import StationTerms, _calibration_weights, network_from_terms, station_terms
from .registration import Registrations, _fit_operator

#: programs × stations × slot entries gathered at once by :meth:`NetworkCache.registrations`
GATHER_CHUNK = 2_000_000


class NetworkCache:
    """Each configuration's network terms, computed on first use (``padded(confs)`` gives the
    spheres (P, n) (−1 padding) and their covariances (P, n, 3, 3) of configurations ``confs``)."""

    def __init__(self, centres: FloatArray, padded: Callable[[IntArray], tuple[IntArray, FloatArray]],
                 calibration_mm: FloatArray | None, n_conf: int) -> None:
        self.centres = centres
        self.padded = padded
        self.cal_w = _calibration_weights(calibration_mm, len(centres))
        self.slot = np.full(n_conf, -1, dtype=np.int64)
        self.parts: list[tuple[IntArray, BoolArray, StationTerms, FloatArray, FloatArray]] = []
        self.js: IntArray = np.zeros((0, 0), dtype=np.int64)

    def _ensure(self, confs: IntArray) -> None:
        new = np.unique(confs[self.slot[confs] < 0])
        if new.size == 0:
            return
        js, cov = self.padded(new)
        valid = js >= 0
        js0 = np.where(valid, js, 0)
        terms = station_terms(self.centres, js0[None], valid[None], cov[None])
        w_s = np.where(valid, 1.0 / np.maximum(np.einsum("pqii->pq", cov) / 3, 1e-300), 0.0)
        cond = _fit_operator(self.centres[js0], w_s)[2]
        self.slot[new] = sum(len(p[0]) for p in self.parts) + np.arange(len(new))
        self.parts.append((js0, valid, terms, cond, w_s))
        self.js = np.concatenate([p[0] for p in self.parts])
        self.valid = np.concatenate([p[1] for p in self.parts])
        self.n_inv = np.concatenate([p[2].n_inv[0] for p in self.parts])
        self.k = np.concatenate([p[2].k[0] for p in self.parts])
        self.red = np.concatenate([p[2].red[0] for p in self.parts])
        self.centroid = np.concatenate([p[2].centroid[0] for p in self.parts])
        self.cond = np.concatenate([p[3] for p in self.parts])
        self.w_s = np.concatenate([p[4] for p in self.parts])

    def registrations(self, orders: IntArray) -> Registrations:
        """The network registrations of the programs ``orders`` (B, m) (configuration indices),
        in the form of :func:`lrplan.accuracy.registration.registrations`."""
        orders = np.asarray(orders, dtype=np.int64)
        self._ensure(orders.reshape(-1))
        b_n, m = orders.shape
        slots = self.slot[orders]
        per = max(1, m * self.red.shape[-1] ** 2)
        step = max(1, GATHER_CHUNK // per)
        cov6 = np.concatenate([network_from_terms(
            StationTerms(self.n_inv[s], self.k[s], self.red[s], self.centroid[s]), self.js[s],
            len(self.centres), self.cal_w) for s in (slots[a:a + step] for a in range(0, b_n, step))]
            or [np.zeros((0, m, 6, 6))])
        cond = self.cond[slots]
        valid = self.valid[slots]
        w_s = self.w_s[slots]
        return Registrations(cov6, self.centroid[slots], cond, ~np.isfinite(cond) | (cond > ILL_CONDITIONED),
                             valid.copy(), w_s, np.where(valid, w_s, 0.0))
