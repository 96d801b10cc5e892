"""Budgets under ``network`` registration: a lower bound on every (configuration, feature) pair's
u95 under the network, tighter than the floor (:func:`network_floor`), and the completion of a
program by stations that only tighten the network (:func:`network_complete`).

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

import numpy as np

from ..arrays import BoolArray, FloatArray, IntArray
from ..model.cell import Cell
from ..model.instrument import Instrument
from ..model.kinematics import Configurations
from ..solve.sequence import orders_feasible
from .budget_assess import _pair_u95, _Problem
from .budget_floor import TABLE_SLACK, configuration_sphere_covariances, pair_values
from .chain import ILL_CONDITIONED
from .network import DATUM_RTOL, StationTerms, _calibration_weights, _pinv_sym, reduced_matrix, station_terms
from .registration import _fit_operator

log = logging.getLogger(__name__)

#: sphere sets a configuration's pairs are bounded over (more: the floor is kept)
MAX_SUPERSETS = 16
#: cells with more spheres keep the floor (the sphere sets are bit masks of one int64)
MAX_SPHERES = 30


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
    # on the selected pairs only (their least figure over the sphere sets), no (N, F) array a rank
    ci, fk, vals = pair_values(cell, inst, conf, sel, regs)
    figs = np.minimum.reduce(vals)
    out = floor.copy()
    out[ci, fk] = np.maximum(floor[ci, fk], figs * (1.0 - TABLE_SLACK))
    best_tab = np.full(floor.shape[1], np.inf)
    np.minimum.at(best_tab, fk, figs)
    close = (best_tab * (1.0 - TABLE_SLACK) <= target) & (best_tab * (1.0 + TABLE_SLACK) > target)
    if close.any():
        near = sel & close[None]
        cn, fn, exact = pair_values(cell, inst, conf, near, regs, exact=True)
        out[cn, fn] = np.maximum(floor[cn, fn], np.minimum.reduce(exact) * (1.0 - 1e-6))
    return out


#: candidates kept after the first completion step (the best by the first step's score)
COMPLETION_POOL = 128
#: completion steps between screenings of every candidate (the others screen the pool)
COMPLETION_REFRESH = 8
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
        # K_t placed on the spheres' unknowns: E_t (3S, 6), K_t Q[slots] K_tᵀ = E_tᵀ Q E_t
        n_c, n_s = len(self.js), len(prob.centres)
        self.n_s = n_s
        onehot = ((self.js[..., None] == np.arange(n_s)) & self.valid[..., None]).astype(np.float64)
        self.e = np.einsum("cis,caik->cska", onehot, self.k.reshape(n_c, 6, n, 3)).reshape(n_c, 3 * n_s, 6)
        # each configuration's block on the spheres' unknowns (3S, 3S)
        dim = 3 * n_s
        rows = (3 * self.js[..., None] + np.arange(3)).reshape(n_c, -1)
        lin = np.arange(n_c)[:, None, None] * dim * dim + rows[:, :, None] * dim + rows[:, None, :]
        self.block = np.bincount(lin.ravel(), weights=self.red.ravel(),
                                 minlength=n_c * dim * dim).reshape(n_c, dim, dim)
        self._base: tuple[bytes, FloatArray, FloatArray, FloatArray] | None = None

    def base(self, order: IntArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The program's N_red (1, 3S, 3S) and its eigendecomposition, kept for the last
        program asked (a completion step asks once per candidate chunk)."""
        key = np.asarray(order, dtype=np.int64).tobytes()
        if self._base is None or self._base[0] != key:
            terms = StationTerms(self.n_inv[order][None], self.k[order][None], self.red[order][None],
                                 self.centroid[order][None])
            m0 = reduced_matrix(terms, self.js[order][None], self.n_s, self.cal_w)
            lam, vec = np.linalg.eigh(m0[0])
            self._base = (key, m0, lam, vec)
        return self._base[1], self._base[2], self._base[3]


class _Reduced:
    """A completion's terms on the complement of its program's datum (the null space Z of
    N_red, the same for every program measuring the same spheres): V (3S, r) an orthonormal
    basis of it, every configuration's block Vᵀ B_c V (N, r, r) and Vᵀ E_c (N, r, 6). For a
    candidate adding no sphere Q = V (Vᵀ N_red V)⁻¹ Vᵀ, so E_tᵀ Q E_t is an r × r system."""

    def __init__(self, screen: _Screen, order: IntArray) -> None:
        _, lam, vec = screen.base(order)             # N_red's eigendecomposition (kept by the screen)
        self.v = vec[:, lam > DATUM_RTOL * max(float(lam[-1]), 1e-300)]         # (3S, r)
        n_c, dim, _ = screen.block.shape
        r = self.v.shape[1]
        bv = (screen.block.reshape(n_c * dim, dim) @ self.v).reshape(n_c, dim, r)
        self.block = (np.swapaxes(bv, 1, 2).reshape(n_c * r, dim) @ self.v).reshape(n_c, r, r)
        self.e = np.swapaxes((np.swapaxes(screen.e, 1, 2).reshape(n_c * 6, dim) @ self.v)
                             .reshape(n_c, 6, r), 1, 2)                        # (N, r, 6)
        # the same with the configurations on the last axis (r, r, N), (r, 6, N)
        self.block_last = np.ascontiguousarray(np.moveaxis(self.block, 0, -1))
        self.e_last = np.ascontiguousarray(np.moveaxis(self.e, 0, -1))


def _cholesky_gram(a: FloatArray, rhs: FloatArray) -> FloatArray:
    """(B, t, 6, 6) the blocks Xᵀ a⁻¹ X of the column blocks X of ``rhs`` (B, d, t, 6), ``a``
    (B, d, d) symmetric positive definite: Y = L⁻¹ rhs (a = L Lᵀ, the Cholesky factor and the
    forward substitution column by column), then Yᵀ Y per block; vectorised over the batch,
    which runs along the last axis (contiguous), with no per-matrix LAPACK call
    (:func:`_cholesky_gram_last`)."""
    return _cholesky_gram_last(np.ascontiguousarray(np.moveaxis(a, 0, -1)),
                               np.ascontiguousarray(np.moveaxis(rhs, 0, -1)))


#: the 21 entries (k, l), k ≤ l, of a symmetric 6 × 6 block
_KU, _LU = np.triu_indices(6)


def _cholesky_gram_last(at: FloatArray, yt: FloatArray) -> FloatArray:
    """:func:`_cholesky_gram` with the batch on the last axis: ``at`` (d, d, B) and ``yt``
    (d, t, 6, B), both contiguous and overwritten (the factor, Y = L⁻¹ X); (B, t, 6, 6). The
    Gram blocks Yᵀ Y are formed on their 21 upper entries and mirrored (the same products
    and sums, bit for bit)."""
    dim, n_t, _, b_n = yt.shape
    for j in range(dim):
        d = np.sqrt(at[j, j])
        col = at[j + 1:, j] / d                                                  # L[j+1:, j]
        yt[j] /= d
        yt[j + 1:] -= col[:, None, None, :] * yt[j][None]
        at[j + 1:, j + 1:] -= col[:, None, :] * col[None, :, :]
    up = np.zeros((n_t, len(_KU), b_n))
    for i in range(dim):
        up += yt[i][:, _KU] * yt[i][:, _LU]
    out = np.empty((n_t, 6, 6, b_n))
    out[:, _KU, _LU] = up
    out[:, _LU, _KU] = up
    return np.moveaxis(out, -1, 0)


def _with_candidates(prob: _Problem, screen: _Screen, order: IntArray, cands: IntArray, feats: BoolArray,
                     allowed: BoolArray, reduced: _Reduced | None = None) -> FloatArray:
    """(B, f) the best u95 of the features ``feats`` (their f columns, in order) in the
    program ``order`` with one of ``cands`` (B,) added: N_red plus the candidate's block, then Cov ξ_t =
    N_ξξ⁻¹ + K_t Q K_tᵀ at the stations (and the candidate) that may measure them (``allowed``
    pairs), as E_tᵀ Q E_t with K_t placed on the spheres' unknowns (``_Screen.e``), through
    a Cholesky factor of N_red + α Z Zᵀ vectorised over the candidates (a pseudo-inverse where
    the candidate adds a sphere); with ``reduced`` (the program's datum's complement,
    :class:`_Reduced`) an r × r system instead, r = 3S less the datum's dimension. Counted in
    the plan's work."""
    net = screen
    n_s = len(prob.centres)
    dim = 3 * n_s
    # a candidate adding no sphere has a block vanishing on the base's datum directions Z, so
    # Q = (N_red + α Z Zᵀ)⁻¹ − Z Zᵀ / α (α the largest eigenvalue: rounding in Z stays small),
    # a Cholesky factor instead of an eigendecomposition per candidate
    m0, lam, vec = net.base(order)
    alpha = max(float(lam[-1]), 1e-300)
    z = vec[:, lam <= DATUM_RTOL * alpha]
    stations = order[np.flatnonzero(allowed[order][:, feats].any(axis=1))]     # may measure them
    b_n, m_s = len(cands), len(stations)
    confs = np.concatenate([np.broadcast_to(stations, (b_n, m_s)), cands[:, None]], 1)
    # E_tᵀ Q E_t = (L⁻¹E_t)ᵀ(L⁻¹E_t) − (ZᵀE_t)ᵀ(ZᵀE_t)/α, every station and the candidate at once
    def blocks(e: FloatArray) -> FloatArray:  # (B, r, m'', 6): the stations' E_t, then the candidate's
        r = e.shape[1]
        st = np.broadcast_to(np.moveaxis(e[stations], 0, 1).reshape(1, r, 6 * m_s), (b_n, r, 6 * m_s))
        out: FloatArray = np.concatenate([st, e[cands]], axis=2).reshape(b_n, r, m_s + 1, 6)
        return out

    measured = np.asarray(prob.vis.spheres[order].any(axis=0), dtype=bool)
    adds = np.flatnonzero((prob.vis.spheres[cands] & ~measured[None]).any(axis=1))
    if reduced is not None and adds.size == 0:  # on the datum's complement: (Vᵀ N_red V)⁻¹
        # built with the candidates on the last axis (what the factorisation runs along)
        r = reduced.v.shape[1]
        at = reduced.block_last[:, :, cands] + (reduced.v.T @ m0[0] @ reduced.v)[:, :, None]
        yt = np.empty((r, m_s + 1, 6, b_n))
        yt[:, :m_s] = np.moveaxis(reduced.e[stations], 0, 1)[..., None]
        yt[:, m_s] = reduced.e_last[:, :, cands]
        reg = _cholesky_gram_last(at, yt)
    else:
        e_all = blocks(net.e)
        regular = net.block[cands] + (m0[0] + alpha * (z @ z.T))              # (B, 3S, 3S)
        regular[adds] = np.eye(dim)                                              # apart, below
        w = np.einsum("ik,bita->btka", z, e_all)                                 # Zᵀ E_t (B, m'', k, 6)
        reg = _cholesky_gram(regular, e_all) - np.swapaxes(w, -1, -2) @ w / alpha
    if adds.size:  # a sphere the program did not measure: another datum, the pseudo-inverse
        q = _pinv_sym(m0 + net.block[cands[adds]])
        ea = blocks(net.e)[adds]
        reg[adds] = np.einsum("bita,bij,bjtc->btac", ea, q, ea)
    cov6 = net.n_inv[confs] + reg
    use = ~net.broken[confs]
    use[:, -1] &= allowed[cands][:, feats].any(axis=1)                          # the candidate's own pairs
    bi, ti = np.nonzero(use)
    st, f, u = _pair_u95(prob.cache, confs[bi, ti], cov6[bi, ti], net.centroid[confs][bi, ti], allowed, feats)
    prob.work += u.size
    out = np.full((len(cands), int(feats.sum())), np.inf)
    np.minimum.at(out, (bi[st], (np.cumsum(feats) - 1)[f]), u)
    return out


def _scores(prob: _Problem, got: FloatArray, cols: IntArray) -> tuple[IntArray, FloatArray]:
    """:meth:`_Problem.score` of programs whose best u95 are ``got`` (B, f) on the failing
    features ``cols`` (f,) and the program's elsewhere (within their target, or not held):
    the same figures, the excess summed over every feature as there (bit for bit), a block
    of CANDIDATE_CHUNK programs at a time in one reused (rows, F) buffer (zero off ``cols``)."""
    over = got > prob.budget[cols][None]                                        # held: they fail now
    diff = np.where(over, got - prob.budget[cols][None], 0.0)
    out = np.empty(len(got))
    buf = np.zeros((min(len(got), CANDIDATE_CHUNK), len(prob.budget)))
    for a in range(0, len(got), CANDIDATE_CHUNK):
        part = diff[a:a + CANDIDATE_CHUNK]
        rows = buf[:len(part)]
        rows[:, cols] = part
        out[a:a + len(part)] = rows.sum(axis=-1)
    return over.sum(axis=-1), out


def network_complete(prob: _Problem, order: IntArray, allowed: BoolArray,
                     max_added: int | None = None) -> IntArray:
    """``network``: stations appended greedily while features held to their target fail — each
    step the candidate (a configuration whose spheres the program already measures, so the
    datum stays, that keeps the N_s rule) leaving the fewest failing, then the least excess.
    Adding a station never raises a figure under the network (module docstring), so only the
    failing features are evaluated (:func:`_with_candidates`), in chunks of CANDIDATE_CHUNK;
    every COMPLETION_REFRESH-th step screens every candidate, the others the COMPLETION_POOL
    best of the last such screening. Stops
    when none fails, no candidate improves, ``max_added`` stations were appended (None: no
    limit), or the plan's work limit is spent (counted work, no clock); the stations appended
    after the last one that met a feature are dropped again (they only lowered an excess)."""
    order = np.asarray(order, dtype=np.int64)
    best = prob.u95(order[None], allowed)[0].min(axis=0, initial=np.inf)
    fail = prob.failing(best)
    if not fail.any():
        return order
    measured = np.asarray(prob.vis.spheres[order].any(axis=0), dtype=bool)
    pool = np.flatnonzero(~(prob.vis.spheres & ~measured[None]).any(axis=1))
    pool = pool[~np.isin(pool, order)]
    if prob.screen is None:  # every configuration's terms, once for the plan
        prob.screen = _Screen(prob)
    screen = prob.screen
    reduced = _Reduced(screen, order)  # the datum stays: the pool adds no sphere
    every, step = pool, 0
    start, kept = len(order), len(order)
    limit = np.inf if max_added is None else start + max_added
    while fail.any() and prob.work < prob.work_limit and len(order) < limit:
        count, excess = prob.score(best)
        full = step % COMPLETION_REFRESH == 0                                     # every candidate again
        pool = every if full else pool
        trials = np.concatenate([np.broadcast_to(order, (len(pool), len(order))), pool[:, None]], axis=1)
        cands = pool[orders_feasible(trials, prob.masks, prob.cell.n_s)] if len(pool) else pool
        if len(cands) == 0:
            break
        cols = np.flatnonzero(fail)
        got = np.concatenate([_with_candidates(prob, screen, order, cands[a:a + CANDIDATE_CHUNK], fail,
                                               allowed, reduced=reduced)
                              for a in range(0, len(cands), CANDIDATE_CHUNK)])
        got = np.minimum(best[cols][None], got)                                 # the failing features
        counts, excesses = _scores(prob, got, cols)
        rank = np.lexsort((cands, excesses, counts))
        j = rank[0]
        if not (counts[j] < count or excesses[j] < excess):
            break
        order, best = np.append(order, cands[j]), best.copy()
        best[cols] = got[j]
        if counts[j] < count:
            kept = len(order)
        fail = prob.failing(best)
        every = every[every != cands[j]]
        pool = cands[rank[1:COMPLETION_POOL + 1]] if full else cands[cands != cands[j]]
        step += 1
        log.debug("network completion: %d stations, %d failing", len(order), int(fail.sum()))
    if kept < len(order):
        order = order[:kept]
    if kept > start or fail.any():
        log.info("network completion: %d stations appended%s", kept - start,
                 "" if not fail.any() else f" (limit {max_added}); features still over are listed")
    return order
