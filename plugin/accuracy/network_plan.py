"""Planning with ``network`` registration: the stations' network terms computed once per
configuration (:class:`NetworkCache`), and a lower bound on every (configuration, feature)
pair's u95 under the network tighter than the floor (:func:`network_floor`).

**Incremental evaluation.** A program's network is the sum of its stations' blocks of the
reduced normal matrix N_red (3S × 3S) and one pseudo-inverse (:func:`.network.network_from_terms`);
each block, N_ξξ⁻¹ and K_t depend on the station alone. The cache keeps them per
configuration, so a candidate program (a station inserted, removed or swapped) costs the sum
of its cached blocks, one batched 3S × 3S eigendecomposition and K_t Q K_tᵀ per station —
the same arithmetic as the full solve, in the same order (the figures agree to rounding;
tests/test_network_plan.py holds them within 1e-12 relative). With S spheres the reduced
system is tiny (18 × 18 for six), so the exact re-solve costs no more than a Woodbury
update of rank 3 n_t − 6 would, and it keeps the datum exact when a station adds a sphere.

**The network bound.** Adding a station to a program adds a positive semi-definite block to
N_red (a Schur complement of its normal matrix), so for programs measuring the same sphere
set U — whose datum (the null space of N_red: the rigid motions the calibrated spheres of U
leave free) is the same — Q_ss = N_red⁺ only decreases (for matrices of equal range,
A ≼ B ⇒ B⁺ ≼ A⁺), and with it every station's Cov ξ_t = N_ξξ⁻¹ + K_t Q_ss K_tᵀ and every
feature's 95 % radius (monotone in the Loewner order). So the network of *every*
configuration whose spheres lie in U bounds the figure of a station there in any program
measuring U; the bound of a pair is the least over the sphere sets U a program containing
the configuration can measure (unions of the configurations' sphere sets, containing its
own). For U the set every configuration's spheres lie in (usually all of them) the bound is
reached, by the program of every configuration. Assumed: the program's network has the
datum defect of U (every station registers on spheres spanning 3-D; what the N_s rule and
the registration's condition check give); checked against every program of a small cell
(tests/test_network_plan.py). Configurations with more than MAX_SUPERSETS such sets keep the
floor (no tightening), and so do cells with more than MAX_SPHERES spheres.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..arrays import BoolArray, FloatArray, IntArray
from ..model.cell import Cell
from ..model.instrument import Instrument
from ..model.kinematics import Configurations
from .budget_floor import TABLE_SLACK, _pair_figures, configuration_sphere_covariances
from .chain import ILL_CONDITIONED
from .network import StationTerms, _calibration_weights, _pinv_sym, network_from_terms, station_terms
from .registration import Registrations, _fit_operator

#: sphere sets a configuration's pairs are bounded over (more: the floor is kept)
MAX_SUPERSETS = 16
#: cells with more spheres keep the floor (the sphere sets are bit masks of one int64)
MAX_SPHERES = 30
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


def _closure(keys: IntArray) -> IntArray:
    """The distinct unions of the sphere sets ``keys`` (bit masks), sorted."""
    out = np.unique(keys)
    while True:
        more = np.unique(np.concatenate([out, np.bitwise_or.outer(out, out).ravel()]))
        if len(more) == len(out):
            return out
        out = more


def network_bounds(cell: Cell, inst: Instrument, conf: Configurations, seen: BoolArray,
                   pairs: BoolArray) -> tuple[list[tuple[FloatArray, FloatArray]], BoolArray]:
    """The registrations the network bound of every configuration is the least over: a list
    (one per superset rank) of (Cov ξ (N, 6, 6), c (N, 3)), +inf where a configuration has no
    sphere set of that rank or no pair in ``pairs``; and (N,) the configurations bounded
    (the others keep the floor). Module docstring."""
    centres = np.array([s.center_mm for s in cell.spheres], dtype=np.float64).reshape(-1, 3)
    n_c, n_s = seen.shape
    none = np.zeros(n_c, dtype=bool)
    if n_s > MAX_SPHERES or n_c == 0:
        return [], none
    cov = configuration_sphere_covariances(cell, inst, conf, seen)             # (N, S, 3, 3)
    n = int(seen.sum(axis=1).max(initial=0))
    order = np.argsort(~seen, axis=1, kind="stable")[:, :n]                   # the seen spheres first
    valid = np.take_along_axis(seen, order, axis=1)
    js = np.where(valid, order, 0)
    cv = np.take_along_axis(cov, order[..., None, None], axis=1)
    terms = station_terms(centres, js[None], valid[None], cv[None])
    keys = (seen.astype(np.int64) << np.arange(n_s, dtype=np.int64)).sum(axis=1)
    groups, grp = np.unique(keys, return_inverse=True)
    dim = 3 * n_s
    rows = (3 * js[..., None] + np.arange(3)).reshape(n_c, 3 * n)
    lin = grp.reshape(-1)[:, None, None] * dim * dim + rows[:, :, None] * dim + rows[:, None, :]
    m_v = np.bincount(lin.ravel(), weights=terms.red[0].ravel(), minlength=len(groups) * dim * dim)
    m_v = m_v.reshape(len(groups), dim, dim)                                   # per sphere set V: Σ blocks
    sets = _closure(groups)
    within = (groups[None, :] & ~sets[:, None]) == 0                          # (U, V): V ⊆ U
    m_u = np.einsum("ug,gij->uij", within.astype(np.float64), m_v) + np.diag(np.repeat(
        _calibration_weights(cell.registration.calibration_mm(cell.sphere_names), n_s), 3))
    q_u = _pinv_sym(m_u)                                                        # (U, 3S, 3S)
    sup = (keys[:, None] & ~sets[None, :]) == 0                                # (N, U): U ⊇ V_c
    ok = pairs.any(axis=1) & (sup.sum(axis=1) <= MAX_SUPERSETS)
    rank = np.cumsum(sup, axis=1) - 1
    out = []
    for r in range(int(np.where(ok, sup.sum(axis=1), 0).max(initial=0))):   # ≤ MAX_SUPERSETS ranks
        has = ok & (sup & (rank == r)).any(axis=1)
        u_of = np.argmax(sup & (rank == r), axis=1)
        cov6 = np.full((n_c, 6, 6), np.inf)
        ci = np.flatnonzero(has)
        q = q_u[u_of[ci][:, None, None], rows[ci][:, :, None], rows[ci][:, None, :]]
        kc = terms.k[0, ci]
        cov6[ci] = terms.n_inv[0, ci] + kc @ q @ np.swapaxes(kc, -1, -2)
        out.append((cov6, terms.centroid[0]))
    return out, ok


def network_floor(cell: Cell, inst: Instrument, conf: Configurations, seen: BoolArray, pairs: BoolArray,
                  floor: FloatArray, target: FloatArray) -> FloatArray:
    """(N, F) the floor raised, on ``pairs``, to the network bound (module docstring): the
    least u95 over the sphere sets a program can measure, lowered by TABLE_SLACK for the
    tabulated radius; the features whose best bound would then be within the target but their
    exact best (``exact`` radius, 1e-6 slack) is over it get the exact figures, so that a
    feature the network cannot meet is told apart however close it is."""
    regs, ok = network_bounds(cell, inst, conf, seen, pairs)
    if not regs:
        return floor
    sel = pairs & ok[:, None]
    figs = np.min(_pair_figures(cell, inst, conf, sel, regs), axis=0)
    out = np.where(sel, np.maximum(floor, figs * (1.0 - TABLE_SLACK)), floor)
    best_tab = np.where(sel, figs, np.inf).min(axis=0, initial=np.inf)
    close = (best_tab * (1.0 - TABLE_SLACK) <= target) & (best_tab * (1.0 + TABLE_SLACK) > target)
    if close.any():
        near = sel & close[None]
        exact = np.min(_pair_figures(cell, inst, conf, near, regs, exact=True), axis=0)
        out = np.where(near, np.maximum(floor, exact * (1.0 - 1e-6)), out)
    return out
