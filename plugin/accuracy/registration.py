"""The stations' registrations, linearised: the weighted rigid-fit operator, the linear-Gaussian state of
the sphere estimates carried station after station (``chain``), many programs at once
(:func:`registrations`, chain prefixes and insertions for planning with a budget), the other strategies
through :mod:`.network`, and one chain's registration.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..arrays import FloatArray, IntArray
from .chain import ILL_CONDITIONED, Chain, _skew
from .network import check_strategy, network_cov6, nominal_cov6

# ----------------------------------------------------------------------------- registration plan

@dataclass
class _Registration:
    """What both paths share: the fixed weights and geometry of every fit."""

    reg: list[IntArray]              # per station: positions (into spheres[t]) registered on
    weights: list[FloatArray]        # per station: Kabsch weight of each registration sphere
    centroid: FloatArray             # (m, 3) weighted centroid of the registration spheres
    condition: FloatArray            # (m,)
    est_weights: list[FloatArray]    # per station: weight of each measured sphere's estimate
    broken: NDArray[np.bool_]        # (m,) ill-conditioned here or upstream
    cov6: FloatArray                 # (m, 6, 6) linearised covariance of (ω, τ)


@dataclass
class Registrations:
    """The registration of B chains of m stations with n sphere slots (:func:`registrations`).

    Per chain and station: ``cov6`` (B, m, 6, 6) the linearised covariance of the
    transform error (ω rad, τ mm), ``centroid`` (B, m, 3) the point τ refers to,
    ``condition`` (B, m), ``broken`` (B, m) ill-conditioned here or upstream; per slot
    ``registered`` (B, m, n) in the fit, ``weights`` its Kabsch weight (0 if not),
    ``est_weights`` the weight of the sphere estimate it gives (0 for padding)."""

    cov6: FloatArray
    centroid: FloatArray
    condition: FloatArray
    broken: NDArray[np.bool_]
    registered: NDArray[np.bool_]
    weights: FloatArray
    est_weights: FloatArray


def _fit_operator(s: FloatArray, w: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """B weighted fits at once: centres s (B, n, 3), weights w (B, n) (0 = not in the fit) →
    centroid c (B, 3), Ω-operator rows A (B, n, 3, 3) with ω = Σ A_j g_j (τ = −Σ w g / Σ w),
    condition λmax/λmin of H = Σ w (|r|²I − rrᵀ), r = s − c (∞ when degenerate or empty).
    H⁻¹ is the pseudo-inverse (eigenvalues ≤ 1e-15 of the largest dropped, as np.linalg.pinv)."""
    wsum = w.sum(1)
    c = np.einsum("bn,bni->bi", w, s) / np.where(wsum > 0, wsum, 1.0)[:, None]
    r = s - c[:, None]
    rr = np.einsum("bni,bni->bn", r, r)
    h = np.einsum("bn,bnij->bij", w, rr[..., None, None] * np.eye(3) - r[..., :, None] * r[..., None, :])
    lam, vec = np.linalg.eigh(h)
    top = lam[:, -1:]
    cond = np.where(lam[:, 0] > 1e-12 * np.maximum(top[:, 0], 1e-300),
                    top[:, 0] / np.where(lam[:, 0] > 0, lam[:, 0], 1.0), np.inf)
    inv = np.where(lam > 1e-15 * np.maximum(top, 1e-300), 1.0 / np.where(lam != 0, lam, 1.0), 0.0)
    hinv = (vec * inv[:, None, :]) @ np.swapaxes(vec, 1, 2)
    a = -w[..., None, None] * (hinv[:, None] @ _skew(r))
    return c, a, cond


@dataclass
class _State:
    """The sphere estimates of B chains so far, as a linear-Gaussian state: X (B, S, 3) the
    weighted sums Σ w·estimate per sphere (best estimate X_j / Σw_j), P (B, S, 3, S, 3) their
    joint covariance. New readings are independent of X, so P is all the past needs."""

    p: FloatArray
    sum_w: FloatArray                 # (B, S)
    known: NDArray[np.bool_]          # (B, S) measured at an earlier station
    bad: NDArray[np.bool_]            # (B, S) estimated through an ill-conditioned station

    def cov_of(self, gx: FloatArray) -> FloatArray:
        """Covariance of G·X for G (B, k, S, 3) → (B, k, k)."""
        b, k, n_s, _ = gx.shape
        g2 = gx.reshape(b, k, 3 * n_s)
        out: FloatArray = g2 @ self.p.reshape(b, 3 * n_s, 3 * n_s) @ np.swapaxes(g2, 1, 2)
        return out


def _reading_cov(gy: FloatArray, cov: FloatArray, products: bool = False) -> FloatArray:
    """Covariance of Σ_q G_q y_q for independent readings y_q: G (..., k, n, 3), cov (B, n, 3, 3).
    With ``products`` (G (B, k, n, 3)): (G D) Gᵀ as one batched matrix product over the 3n
    readings' coordinates (the same sums as the three-operand contraction, in another order:
    equal to ~1e-15 relative, several times faster)."""
    if not products or gy.ndim != 4:
        out: FloatArray = np.einsum("b...kqi,bqij,b...lqj->b...kl", gy, cov, gy)
        return out
    b_n, k, n, _ = gy.shape
    gd = np.einsum("bkqi,bqij->bkqj", gy, cov).reshape(b_n, k, 3 * n)
    prod: FloatArray = gd @ np.swapaxes(gy.reshape(b_n, k, 3 * n), 1, 2)
    return prod


def _station(st: _State, centres: FloatArray, t: int | IntArray, jt: IntArray, ok: NDArray[np.bool_],
             cov: FloatArray, update: bool = True, products: bool = False) -> tuple[Any, ...]:
    """One station of B chains (at position ``t``, per chain or for all): its fit and
    transform covariance, then (``update``) the state update; without it the estimate
    weights returned are zero and ``st`` is left as it was. ``products``: the covariances'
    contractions as batched matrix products (planning: the same figures to ~1e-15
    relative, in another summation order); without it the three-operand contractions
    (the assessment's figures, as they were).

    Every quantity is linear in (the station's readings y, the state X): the transform
    ξ = [ω; τ] = Gʸ y + Gˣ X, each sphere's new estimate y_q − [r_q]×ω + τ = Eʸ y + Eˣ X;
    covariances are Gʸ D Gʸᵀ + Gˣ P Gˣᵀ with D the readings' (block-diagonal) covariance.
    """
    b_n, n = jt.shape
    n_s = len(centres)
    rows, eye = np.arange(b_n)[:, None], np.eye(3)
    has_ref = ok & st.known[rows, jt]                 # fitted to its best estimate (t > 0)
    reg = np.where((np.broadcast_to(np.asarray(t), (b_n,)) == 0)[:, None], ok, has_ref)
    sw = np.where(has_ref, st.sum_w[rows, jt], 1.0)
    p_jj = st.p[rows, jt, :, jt]                                              # (B, n, 3, 3)
    ref_var = np.where(has_ref, np.einsum("bqii->bq", p_jj) / (3 * sw**2), 0.0)
    w = np.where(reg, 1.0 / np.where(reg, np.einsum("bqii->bq", cov) / 3 + ref_var, 1.0), 0.0)
    c, a, cond = _fit_operator(centres[jt], w)
    wsum = np.maximum(w.sum(1), 1e-300)[:, None]
    gy = np.concatenate([np.swapaxes(a, 1, 2), (-w / wsum)[:, None, :, None] * eye[None, :, None, :]], 1)
    gx = np.zeros((b_n, 6, n_s, 3))
    if has_ref.any():  # referred to the estimates (at station 1: the calibrated spheres)
        bi, qi = np.nonzero(has_ref)
        gx[bi, :3, jt[bi, qi]] = -a[bi, qi] / sw[bi, qi, None, None]
        gx[bi, 3:, jt[bi, qi]] = (w[bi, qi] / (wsum[bi, 0] * sw[bi, qi]))[:, None, None] * eye
    cov6 = _reading_cov(gy, cov, products) + st.cov_of(gx)
    broken = (st.bad[rows, jt] & reg).any(1) | ~np.isfinite(cond) | (cond > ILL_CONDITIONED)
    if not update:
        return cov6, c, cond, broken, reg, w, np.zeros_like(w)
    # every sphere measured here gets a new estimate: reading + ω × (s − c) + τ
    k = _skew(centres[jt] - c[:, None])                                       # (B, n, 3, 3)
    ey = np.zeros((b_n, n, 3, n, 3))
    ey[:, np.arange(n), :, np.arange(n), :] = eye
    ey += -np.einsum("bqij,bjpk->bqipk", k, gy[:, :3]) + gy[:, None, 3:]
    ex = -np.einsum("bqij,bjsk->bqisk", k, gx[:, :3]) + gx[:, None, 3:]       # (B, n, 3, S, 3)
    ex2 = ex.reshape(b_n, n, 3, 3 * n_s)
    if products:  # the diagonals of Eʸ D Eʸᵀ and Eˣ P Eˣᵀ, each one product then a row-wise dot
        ed = np.einsum("bqipk,bpkl->bqipl", ey, cov)
        exp = (ex2.reshape(b_n, 3 * n, 3 * n_s) @ st.p.reshape(b_n, 3 * n_s, 3 * n_s)).reshape(ex2.shape)
        var = (np.einsum("bqipl,bqipl->bq", ed, ey) + np.einsum("bqia,bqia->bq", exp, ex2)) / 3
    else:
        var = (np.einsum("bqipk,bpkl,bqipl->bq", ey, cov, ey)
               + np.einsum("bqia,bac,bqic->bq", ex2, st.p.reshape(b_n, 3 * n_s, 3 * n_s), ex2)) / 3
    ew = np.where(ok, 1.0 / np.maximum(var, 1e-300), 0.0)
    # X_j += ew_q · estimate_q: X' = M X + N y, P' = M P Mᵀ + N D Nᵀ
    bi, qi = np.nonzero(ok)
    ji = jt[bi, qi]
    m_op = np.broadcast_to(np.eye(3 * n_s).reshape(n_s, 3, n_s, 3), (b_n, n_s, 3, n_s, 3)).copy()
    m_op[bi, ji] += ew[bi, qi, None, None, None] * ex[bi, qi]
    n_op = np.zeros((b_n, n_s, 3, n, 3))
    n_op[bi, ji] = ew[bi, qi, None, None, None] * ey[bi, qi]
    m2 = m_op.reshape(b_n, 3 * n_s, 3 * n_s)
    p2 = m2 @ st.p.reshape(b_n, 3 * n_s, 3 * n_s) @ np.swapaxes(m2, 1, 2)
    st.p = (p2 + _reading_cov(n_op.reshape(b_n, 3 * n_s, n, 3), cov, products)).reshape(st.p.shape)
    st.sum_w[bi, ji] += ew[bi, qi]
    st.bad[bi, ji] |= broken[bi]
    st.known[bi, ji] = True
    return cov6, c, cond, broken, reg, w, ew


#: state entries (programs × (3S)²) propagated at once by :func:`registrations` (bounds memory)
STATE_CHUNK = 2_000_000


def registrations(centres: FloatArray, spheres: IntArray, sphere_cov: FloatArray, strategy: str = "chain",
                  calibration_mm: FloatArray | None = None, products: bool = False) -> Registrations:
    """The registration of B programs of m stations at once (vectorised over programs).

    ``spheres`` (B, m, n): each station's measured sphere indices, −1 padding (no sphere
    twice in one station); ``sphere_cov`` (B, m, n, 3, 3) their table-frame covariances;
    ``calibration_mm`` (S,) each sphere's calibration σ (inf or absent: uncalibrated).
    ``chain``: station 1 is fitted to the nominals (its calibrated spheres to their
    calibrated centres with that uncertainty), every later one to the best estimates so far
    of the spheres it shares (module docstring); weights 1 / mean variance, fixed by
    geometry. ``nominal`` and ``network``: :mod:`.network`. Programs go in chunks whose
    state covariances hold ≤ STATE_CHUNK numbers. ``products``: ``chain``'s contractions as
    batched matrix products (:func:`_station`; planning's figures).
    """
    check_strategy(strategy)
    step = max(1, STATE_CHUNK // max(1, (3 * len(centres)) ** 2))
    if strategy != "chain":
        step = max(1, STATE_CHUNK // max(1, spheres.shape[1] * spheres.shape[2] ** 2 * 9 + 1))

    def one(sp: IntArray, cv: FloatArray) -> Registrations:
        if strategy == "chain":
            return _registrations(centres, sp, cv, calibration_mm, products)
        return _registrations_other(centres, sp, cv, strategy, calibration_mm)

    parts = [one(spheres[a:a + step], sphere_cov[a:a + step])
             for a in range(0, len(spheres), step)] or [one(spheres, sphere_cov)]
    return Registrations(*(np.concatenate([getattr(p, f.name) for p in parts])
                           for f in fields(Registrations)))


def _initial_state(b_n: int, n_s: int, calibration_mm: FloatArray | None) -> _State:
    """The state before station 1: the calibrated spheres known, each its calibrated centre
    with weight 1/σ² (X_j = w·κ_j, P_jj = w²σ² I), the others unknown."""
    st = _State(np.zeros((b_n, n_s, 3, n_s, 3)), np.zeros((b_n, n_s)), np.zeros((b_n, n_s), dtype=bool),
                np.zeros((b_n, n_s), dtype=bool))
    if calibration_mm is not None and len(calibration_mm):
        sig = np.maximum(np.asarray(calibration_mm, dtype=np.float64), 1e-6)
        known = np.isfinite(sig)
        w0 = np.where(known, 1.0 / sig**2, 0.0)
        st.sum_w[:] = w0
        st.known[:] = known
        j = np.flatnonzero(known)
        st.p[:, j, :, j, :] = w0[j, None, None, None] * np.eye(3)  # w²σ² = w
    return st


def _registrations(centres: FloatArray, spheres: IntArray, sphere_cov: FloatArray,
                   calibration_mm: FloatArray | None = None, products: bool = False) -> Registrations:
    b_n, m, n = spheres.shape
    n_s = len(centres)
    valid = spheres >= 0
    js = np.where(valid, spheres, 0)
    cov = np.where(valid[..., None, None], sphere_cov, 0.0)
    st = _initial_state(b_n, n_s, calibration_mm)
    per = [_station(st, centres, t, js[:, t], valid[:, t], cov[:, t], products=products) for t in range(m)]

    def stacked(i: int, shape: tuple[int, ...]) -> Any:
        return np.stack([x[i] for x in per], axis=1) if per else np.zeros((b_n, 0, *shape))

    return Registrations(stacked(0, (6, 6)), stacked(1, (3,)), stacked(2, ()), stacked(3, ()).astype(bool),
                         stacked(4, (n,)).astype(bool), stacked(5, (n,)), stacked(6, (n,)))


def chain_prefix_states(centres: FloatArray, spheres: IntArray, sphere_cov: FloatArray,
                        calibration_mm: FloatArray | None = None) -> list[_State]:
    """The chain's sphere-estimate state before each of its stations and after the last
    (m + 1 states) for one program (``spheres`` (1, m, n), ``sphere_cov`` (1, m, n, 3, 3)):
    what a station inserted at position p is registered on (planning: ``products``, :func:`_station`)."""
    _, m, _ = spheres.shape
    valid = spheres >= 0
    js = np.where(valid, spheres, 0)
    cov = np.where(valid[..., None, None], sphere_cov, 0.0)
    st = _initial_state(1, len(centres), calibration_mm)
    out = [_State(st.p.copy(), st.sum_w.copy(), st.known.copy(), st.bad.copy())]
    for t in range(m):
        _station(st, centres, t, js[:, t], valid[:, t], cov[:, t], products=True)
        out.append(_State(st.p.copy(), st.sum_w.copy(), st.known.copy(), st.bad.copy()))
    return out


def chain_inserted(centres: FloatArray, states: list[_State], at: IntArray, spheres: IntArray,
                   sphere_cov: FloatArray, products: bool = True
                   ) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """The registration (cov6 (B, 6, 6), centroid (B, 3), broken (B,)) of B stations, each
    inserted at position ``at[b]`` of the program whose :func:`chain_prefix_states` are
    ``states``, measuring ``spheres`` (B, n) (−1 padding) with covariances (B, n, 3, 3). The
    stations after it are not recomputed (screening; the exact figure is :func:`registrations`).
    ``products``: :func:`_station`'s (planning's) form."""
    pick = [states[int(a)] for a in at]
    st = _State(np.concatenate([x.p for x in pick]), np.concatenate([x.sum_w for x in pick]),
                np.concatenate([x.known for x in pick]), np.concatenate([x.bad for x in pick]))
    valid = spheres >= 0
    cov6, c, _cond, broken, *_ = _station(st, centres, np.asarray(at), np.where(valid, spheres, 0), valid,
                                          np.where(valid[..., None, None], sphere_cov, 0.0), update=False,
                                          products=products)
    return cov6, c, broken


def first_stations(centres: FloatArray, spheres: IntArray, sphere_cov: FloatArray,
                   calibration_mm: FloatArray | None = None
                   ) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """The ``chain`` registration (cov6 (B, 6, 6), centroid (B, 3), broken (B,)) of B first
    stations measuring ``spheres`` (B, n) (−1 padding), covariances (B, n, 3, 3): each fitted
    on its own readings and the calibrated spheres (:func:`chain_inserted` at position 0 of
    the empty program)."""
    return chain_inserted(centres, [_initial_state(1, len(centres), calibration_mm)],
                          np.zeros(len(spheres), dtype=np.int64), spheres, sphere_cov, products=False)


def _take(st: _State, rows: IntArray) -> _State:
    return _State(st.p[rows], st.sum_w[rows], st.known[rows], st.bad[rows])


def chain_continued(centres: FloatArray, states: list[_State], start: IntArray, spheres: IntArray,
                    sphere_cov: FloatArray, after: list[_State] | None = None) -> Registrations:
    """The ``chain`` registrations of B programs of m stations that share their first
    ``start[b]`` stations with the program whose :func:`chain_prefix_states` are ``states``:
    program b is propagated from ``states[start[b]]`` on, its stations t ≥ start[b] only (a
    station's registration depends only on the stations before it; exactly what
    :func:`registrations` gives them). Rows t < start[b] are not computed (cov6 +inf,
    broken): the caller has them from the shared program. ``after`` (a list) receives the m
    states (batch B) after each station: with ``states[0]``, program b's own prefix states
    (:func:`kept_prefix_states`). Planning's form (``products``, :func:`_station`)."""
    b_n, m, n = spheres.shape
    start = np.asarray(start, dtype=np.int64)
    valid = spheres >= 0
    js = np.where(valid, spheres, 0)
    cov = np.where(valid[..., None, None], sphere_cov, 0.0)
    n_s = len(centres)
    st = _State(np.empty((b_n, n_s, 3, n_s, 3)), np.empty((b_n, n_s)), np.empty((b_n, n_s), dtype=bool),
                np.empty((b_n, n_s), dtype=bool))
    for b, a in enumerate(start):
        src = states[int(a)]
        st.p[b], st.sum_w[b], st.known[b], st.bad[b] = src.p[0], src.sum_w[0], src.known[0], src.bad[0]
    out = Registrations(np.full((b_n, m, 6, 6), np.inf), np.zeros((b_n, m, 3)), np.full((b_n, m), np.inf),
                        np.ones((b_n, m), dtype=bool), np.zeros((b_n, m, n), dtype=bool),
                        np.zeros((b_n, m, n)), np.zeros((b_n, m, n)))
    for t in range(m):
        rows = np.flatnonzero(start <= t)
        if rows.size:
            sub = _take(st, rows)
            got = _station(sub, centres, t, js[rows, t], valid[rows, t], cov[rows, t], products=True)
            st.p[rows], st.sum_w[rows], st.known[rows], st.bad[rows] = sub.p, sub.sum_w, sub.known, sub.bad
            for name, x in zip(("cov6", "centroid", "condition", "broken", "registered", "weights",
                                "est_weights"), got, strict=True):
                getattr(out, name)[rows, t] = x
        if after is not None:  # the shared prefix's states where program b has not started
            snap = _take(st, np.arange(b_n))
            shared = np.flatnonzero(start > t)
            if shared.size:
                base = states[t + 1]
                snap.p[shared], snap.sum_w[shared], snap.known[shared], snap.bad[shared] = \
                    base.p[0], base.sum_w[0], base.known[0], base.bad[0]
            after.append(snap)
    return out


def kept_prefix_states(states: list[_State], after: list[_State], b: int) -> list[_State]:
    """Program b's :func:`chain_prefix_states` from what :func:`chain_continued` kept."""
    return [states[0]] + [_take(x, np.array([b])) for x in after]


def _registrations_other(centres: FloatArray, spheres: IntArray, sphere_cov: FloatArray, strategy: str,
                         calibration_mm: FloatArray | None) -> Registrations:
    """``nominal`` or ``network`` (:mod:`.network`), in the :class:`Registrations` form (the
    Kabsch weights are the nominal fit's; for the network the scalar weights only serve the
    condition number)."""
    b_n, m, n = spheres.shape
    valid = spheres >= 0
    js = np.where(valid, spheres, 0)
    cov = np.where(valid[..., None, None], sphere_cov, np.eye(3) * 0.0)
    w_s = np.where(valid, 1.0 / np.maximum(np.einsum("bmqii->bmq", cov) / 3, 1e-300), 0.0)
    _c, _a, cond = _fit_operator(centres[js].reshape(b_n * m, n, 3), w_s.reshape(b_n * m, n))
    cond = cond.reshape(b_n, m)
    if strategy == "nominal":
        cov6, centroid, cond_n, w = nominal_cov6(centres, js, valid, cov, calibration_mm, _fit_operator)
        cond = np.where(np.isfinite(cond_n), cond, np.inf)
    else:
        cov6, centroid = network_cov6(centres, js, valid, cov, calibration_mm)
        w = w_s
    broken = ~np.isfinite(cond) | (cond > ILL_CONDITIONED)
    return Registrations(cov6, centroid, cond, broken, valid.copy(), w, np.where(valid, w_s, 0.0))


def _padded(spheres: list[IntArray], sphere_cov: list[FloatArray]) -> tuple[IntArray, FloatArray]:
    """One chain's stations as (1, m, n) sphere slots (−1 padding) and their covariances."""
    n = max([len(js) for js in spheres], default=0)
    idx = np.full((1, len(spheres), n), -1, dtype=np.int64)
    cov = np.zeros((1, len(spheres), n, 3, 3))
    for t, (js, c) in enumerate(zip(spheres, sphere_cov, strict=True)):
        idx[0, t, :len(js)], cov[0, t, :len(js)] = js, c
    return idx, cov


def _plan_registration(chain: Chain) -> _Registration:
    """The registration of one chain (:func:`registrations` with B = 1), per station."""
    r = registrations(chain.centres, *_padded(chain.spheres, chain.sphere_cov), chain.strategy,
                      chain.calibration_mm)
    sizes = [len(js) for js in chain.spheres]
    reg = [r.registered[0, t, :k] for t, k in enumerate(sizes)]
    return _Registration([np.flatnonzero(x) for x in reg], [r.weights[0, t, :k][x] for t, (k, x) in
                                                            enumerate(zip(sizes, reg, strict=True))],
                         r.centroid[0], r.condition[0],
                         [r.est_weights[0, t, :k] for t, k in enumerate(sizes)], r.broken[0], r.cov6[0])
