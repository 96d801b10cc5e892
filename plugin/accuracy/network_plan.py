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

import logging
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from ..arrays import BoolArray, FloatArray, IntArray
from ..model.cell import Cell
from ..model.instrument import Instrument
from ..model.kinematics import Configurations
from ..solve.sequence import orders_feasible
from .budget_floor import TABLE_SLACK, _pair_figures, configuration_sphere_covariances
from .chain import ILL_CONDITIONED
from .network import (
    StationTerms,
    _calibration_weights,
    _pinv_sym,
    network_from_terms,
    reduced_matrix,
    station_terms,
)
from .registration import Registrations, _fit_operator

if TYPE_CHECKING:
    from .budget_assess import _Problem

log = logging.getLogger(__name__)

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


#: candidates kept after the first completion step (the best by the first step's score)
COMPLETION_POOL = 128
#: candidates evaluated at once by :func:`network_complete` (bounds the temporaries)
CANDIDATE_CHUNK = 512


class _Screen:
    """Every configuration's network terms at once, from the vectorised sphere covariances
    (:func:`~.budget_floor.configuration_sphere_covariances`): what :func:`network_complete`
    screens candidates with (equal to the cached terms up to rounding)."""

    def __init__(self, prob: _Problem) -> None:
        cell, seen = prob.cell, prob.vis.spheres
        cov = configuration_sphere_covariances(cell, prob.inst, prob.conf, seen)
        n = int(seen.sum(axis=1).max(initial=0))
        order = np.argsort(~seen, axis=1, kind="stable")[:, :n]               # the seen spheres first
        self.valid = np.take_along_axis(seen, order, axis=1)
        self.js = np.where(self.valid, order, 0)
        cv = np.take_along_axis(cov, order[..., None, None], axis=1)
        t = station_terms(prob.centres, self.js[None], self.valid[None], cv[None])
        self.n_inv, self.k, self.red, self.centroid = t.n_inv[0], t.k[0], t.red[0], t.centroid[0]
        w_s = np.where(self.valid, 1.0 / np.maximum(np.einsum("pqii->pq", cv) / 3, 1e-300), 0.0)
        cond = _fit_operator(prob.centres[self.js], w_s)[2]
        self.broken = ~np.isfinite(cond) | (cond > ILL_CONDITIONED)
        cal = cell.registration.calibration_mm(cell.sphere_names)
        self.cal_w = _calibration_weights(cal, len(prob.centres))


def _with_candidates(prob: _Problem, screen: _Screen, order: IntArray, cands: IntArray, feats: BoolArray,
                     allowed: BoolArray) -> FloatArray:
    """(B, F) the best u95 of the features ``feats`` (+inf elsewhere) in the program ``order``
    with one of ``cands`` (B,) added: N_red plus the candidate's cached block, one batched
    3S × 3S pseudo-inverse, then Cov ξ_t = N_ξξ⁻¹ + K_t Q K_tᵀ at the stations (and the
    candidate) that may measure them (``allowed`` pairs). Counted in the plan's work."""
    from .budget_assess import _pair_u95

    net = screen
    n_s = len(prob.centres)
    dim = 3 * n_s
    terms = StationTerms(net.n_inv[order][None], net.k[order][None], net.red[order][None],
                         net.centroid[order][None])
    m0 = reduced_matrix(terms, net.js[order][None], n_s, net.cal_w)             # (1, 3S, 3S)
    rows_c = (3 * net.js[cands][..., None] + np.arange(3)).reshape(len(cands), -1)   # (B, 3n)
    lin = np.arange(len(cands))[:, None, None] * dim * dim + rows_c[:, :, None] * dim + rows_c[:, None, :]
    add = np.bincount(lin.ravel(), weights=net.red[cands].ravel(), minlength=len(cands) * dim * dim)
    q = _pinv_sym(m0 + add.reshape(len(cands), dim, dim))                        # (B, 3S, 3S)
    stations = order[np.flatnonzero(allowed[order][:, feats].any(axis=1))]     # may measure them
    confs = np.concatenate([np.broadcast_to(stations, (len(cands), len(stations))), cands[:, None]], 1)
    rows = (3 * net.js[confs][..., None] + np.arange(3)).reshape(*confs.shape, -1)   # (B, m', 3n)
    qs = q[np.arange(len(cands))[:, None, None, None], rows[..., :, None], rows[..., None, :]]
    kk = net.k[confs]
    cov6 = net.n_inv[confs] + kk @ qs @ np.swapaxes(kk, -1, -2)                  # (B, m', 6, 6)
    only = allowed & feats[None]
    bi, ti = np.nonzero(~net.broken[confs])
    st, f, u = _pair_u95(prob.cache, confs[bi, ti], cov6[bi, ti], net.centroid[confs][bi, ti], only)
    prob.work += u.size
    out = np.full((len(cands), len(feats)), np.inf)
    np.minimum.at(out, (bi[st], f), u)
    return out


def network_complete(prob: _Problem, order: IntArray, allowed: BoolArray) -> IntArray:
    """``network``: stations appended greedily while features held to their target fail — each
    step the candidate (a configuration whose spheres the program already measures, so the
    datum stays, that keeps the N_s rule) leaving the fewest failing, then the least excess.
    Adding a station never raises a figure under the network (module docstring), so only the
    failing features are evaluated (:func:`_with_candidates`), in chunks of CANDIDATE_CHUNK;
    the first step screens every candidate, later ones the COMPLETION_POOL best of it. Stops
    when none fails, no candidate improves, or the plan's work limit is spent (counted work,
    no clock); the program is then evaluated in full once."""
    order = np.asarray(order, dtype=np.int64)
    best = prob.u95(order[None], allowed)[0].min(axis=0, initial=np.inf)
    fail = prob.failing(best)
    if not fail.any():
        return order
    measured = np.asarray(prob.vis.spheres[order].any(axis=0), dtype=bool)
    pool = np.flatnonzero(~(prob.vis.spheres & ~measured[None]).any(axis=1))
    pool = pool[~np.isin(pool, order)]
    screen = _Screen(prob)
    first = True
    while fail.any() and prob.work < prob.work_limit:
        count, excess = prob.score(best)
        trials = np.concatenate([np.broadcast_to(order, (len(pool), len(order))), pool[:, None]], axis=1)
        cands = pool[orders_feasible(trials, prob.masks, prob.cell.n_s)] if len(pool) else pool
        if len(cands) == 0:
            break
        got = np.concatenate([_with_candidates(prob, screen, order, cands[a:a + CANDIDATE_CHUNK], fail,
                                               allowed) for a in range(0, len(cands), CANDIDATE_CHUNK)])
        got = np.where(fail[None], np.minimum(best[None], got), best[None])
        counts, excesses = prob.score(got)
        rank = np.lexsort((cands, excesses, counts))
        j = rank[0]
        if not (counts[j] < count or excesses[j] < excess):
            break
        order, best = np.append(order, cands[j]), got[j]
        fail = prob.failing(best)
        pool = cands[rank[1:COMPLETION_POOL + 1]] if first else cands[cands != cands[j]]
        first = False
        log.debug("network completion: %d stations, %d failing", len(order), int(fail.sum()))
    return order
