"""The budget's floor: a lower bound on each (configuration, feature) pair's U95 in every program
(instrument noise of the feature's points plus the station's own sphere readings as the only
registration error), the first station's registration (the chain's witness) and the features'
tolerance spans.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
from numpy.typing import NDArray

from ..arrays import BoolArray, FloatArray, IntArray
from ..model.cell import Cell, feature_points
from ..model.instrument import (
    Instrument,
    Registration,
    beam_frames,
    lateral_sigmas_mm,
    range_sigma_mm,
    sphere_covariances_mm2,
)
from ..model.kinematics import Configurations, beam_sources, rotation_matrices
from .linearised import _displacement_operator
from .network import nominal_cov6
from .quantile import radius95
from .registration import _fit_operator, first_stations

#: r95 / √λ_max ≥ this (all the variance on one axis: the 1-D 95 % point)
R95_MIN_FACTOR = 1.959963984540054
#: the tabulated radius (exact=False) is within 2e-5 relative: floors are lowered by this much
TABLE_SLACK = 1e-4


#: Point-pairs evaluated at once by :func:`instrument_u95` (bounds the temporaries).
PAIR_CHUNK = 100_000


def _rotate(rot: FloatArray, v: FloatArray) -> FloatArray:
    """rot @ v row by row, (n, 3, 3) and (n, 3)."""
    out: FloatArray = np.einsum("nij,nj->ni", rot, v)
    return out


def _pair_point_covariances(cell: Cell, inst: Instrument, conf: Configurations, conf_of: IntArray,
                            rows: IntArray) -> FloatArray:
    """Noise covariance (mm², table frame) of point ``rows`` measured from configurations
    ``conf_of``: the beam's range, azimuth and elevation directions (found in the cell frame,
    where the sensor's axes are) rotated into the table frame, where the covariance is formed."""
    pts, nrm = _points_normals(cell)
    tt = cell.turntable
    used, which = np.unique(conf_of, return_inverse=True)
    which = which.reshape(-1)
    rot = rotation_matrices(conf.theta_deg[used], tt.axis_direction)[which]
    d = pts[rows] - _sources_in_table(cell, conf, used)[which]
    rng = np.linalg.norm(d, axis=1)
    cos_inc = np.clip(-np.einsum("ij,ij->i", nrm[rows], d) / np.maximum(rng, 1e-300), -1.0, 1.0)
    _, e_az, e_el, cos_el = beam_frames(_rotate(rot, d), cell.sensor.frame)
    rt = np.swapaxes(rot, 1, 2)
    sr = range_sigma_mm(inst, rng, np.degrees(np.arccos(np.abs(cos_inc))))
    s_az, s_el = lateral_sigmas_mm(inst, rng, cos_el)
    u = d / np.maximum(rng, 1e-300)[:, None]
    e_az, e_el = _rotate(rt, e_az), _rotate(rt, e_el)
    out: FloatArray = ((sr**2)[:, None, None] * u[:, :, None] * u[:, None, :]
                       + (s_az**2)[:, None, None] * e_az[:, :, None] * e_az[:, None, :]
                       + (s_el**2)[:, None, None] * e_el[:, :, None] * e_el[:, None, :])
    return out


def _isotropic_transverse(inst: Instrument) -> bool:
    """The transverse σ is the same along the azimuth and the elevation directions (no σ_α
    given, equal per-metre terms): the noise is then σ_t² I + (σ_r² − σ_t²) u uᵀ."""
    return inst.azimuth_urad is None and inst.sigma_azimuth_um_per_m == inst.sigma_elevation_um_per_m


#: the 6 entries (i, j), i ≤ j, of a symmetric 3 × 3 matrix, and each entry's place among them
_UPPER = np.array([(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)])
_SYM = np.array([[0, 1, 2], [1, 3, 4], [2, 4, 5]])


def pair_noise(cell: Cell, inst: Instrument, conf: Configurations, conf_of: IntArray, rows: IntArray,
               first: IntArray, counts: IntArray) -> FloatArray:
    """(n, 3, 3) instrument-noise covariance (table frame, mm²) of n features' positions (the
    mean of their points): point rows ``rows`` measured from configurations ``conf_of``, the
    pairs' rows starting at ``first`` (``counts`` each). With an isotropic transverse σ the
    point covariance σ_t² I + (σ_r² − σ_t²) u uᵀ is summed as 6 scalars per point in the
    table frame (u the beam there; no rotation to the sensor frame); otherwise through
    :func:`_pair_point_covariances`."""
    sq = (np.asarray(counts, dtype=np.float64) ** 2)[:, None, None]
    if not _isotropic_transverse(inst):
        cov = _pair_point_covariances(cell, inst, conf, conf_of, rows)
        out: FloatArray = np.add.reduceat(cov, first, axis=0) / sq
        return out
    pts, nrm = _points_normals(cell)
    used, which = np.unique(conf_of, return_inverse=True)
    d = pts[rows] - _sources_in_table(cell, conf, used)[which.reshape(-1)]
    rng = np.sqrt(np.einsum("ij,ij->i", d, d))
    u = d / np.maximum(rng, 1e-300)[:, None]
    cos_inc = np.clip(np.abs(np.einsum("ij,ij->i", nrm[rows], u)), 0.0, 1.0)
    var_r = range_sigma_mm(inst, rng, np.degrees(np.arccos(cos_inc))) ** 2
    var_t = lateral_sigmas_mm(inst, rng, 1.0)[1] ** 2
    w = var_r - var_t
    terms = np.empty((len(rows), 7))
    terms[:, :6] = w[:, None] * u[:, _UPPER[:, 0]] * u[:, _UPPER[:, 1]]
    terms[:, 6] = var_t
    sums = np.add.reduceat(terms, first, axis=0)
    out = sums[:, _SYM]
    out[:, [0, 1, 2], [0, 1, 2]] += sums[:, 6:7]
    out /= sq
    return out


def _points_normals(cell: Cell) -> tuple[FloatArray, FloatArray]:
    """The cell's feature points and normals (:func:`feature_points`), kept on the cell's
    features list (planning asks for them in every chunk)."""
    key = id(cell.features)
    got = _POINTS.get(key)
    if got is None or got[0] is not cell.features:
        pts, nrm, _, _ = feature_points(cell)
        got = _POINTS[key] = (cell.features, pts, nrm)
        while len(_POINTS) > 4:
            _POINTS.pop(next(iter(_POINTS)))
    return got[1], got[2]


_POINTS: dict[int, tuple[object, FloatArray, FloatArray]] = {}


def _sources_in_table(cell: Cell, conf: Configurations, which: IntArray | None = None) -> FloatArray:
    """Beam source of every configuration (or of configurations ``which``) in the table frame (n, 3)."""
    tt = cell.turntable
    idx = np.arange(len(conf)) if which is None else np.asarray(which)
    thetas, inv = np.unique(conf.theta_deg[idx], return_inverse=True)
    rot = rotation_matrices(thetas, tt.axis_direction)[inv.reshape(-1)]
    rel = beam_sources(cell, conf.z_mm[idx]) - tt.axis_point_mm
    out: FloatArray = tt.axis_point_mm + np.einsum("nji,nj->ni", rot, rel)
    return out


def _pair_chunks(coverage: BoolArray, counts: IntArray, starts: IntArray
                 ) -> Iterator[tuple[IntArray, IntArray, IntArray, IntArray, IntArray, IntArray]]:
    """The covered (configuration, feature) pairs in chunks of about PAIR_CHUNK points:
    per chunk the pairs' configurations, features and point counts, then per point row its
    pair, each pair's first row, and the row's index into :func:`feature_points`."""
    ci, fk = np.nonzero(coverage)
    per = counts[fk]
    bounds = np.searchsorted(np.cumsum(per), np.arange(0, per.sum() + PAIR_CHUNK, PAIR_CHUNK))
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        if b <= a:
            continue
        pc, pf, pn = ci[a:b], fk[a:b], per[a:b]
        pair = np.repeat(np.arange(b - a), pn)
        first = np.concatenate([[0], np.cumsum(pn)[:-1]])
        rows = starts[pf][pair] + (np.arange(pair.size) - first[pair])
        yield pc, pf, pn, pair, first, rows


def instrument_u95(cell: Cell, inst: Instrument, conf: Configurations, coverage: BoolArray) -> FloatArray:
    """(N, F) lower bound (mm) on the u95 (95 % radius) of each covered feature's position
    from any program measuring it from that configuration; +inf where not covered. Cheap
    and loose (one direction only); :func:`floor_u95` is the one planning uses.

    The feature's position covariance is M = (1/P²) Σ Σᵢ (its P points' noise) plus a
    positive semi-definite registration term, and λ_max(M) ≥ uᵀMu for any unit u. With u
    the beam towards the feature's first point, uᵀΣᵢu ≥ σ_range,ᵢ² (u·uᵢ)² (the range term
    along uᵢ; the lateral terms dropped), and for one point λ_max ≥ max(σ_range², (R σ_β)²)
    (the azimuth term dropped: it needs the elevation in the sensor frame). Scalars per
    point only: no 3×3 matrices, which keeps this cheap over millions of pairs; with the
    range term dominant and the beams to one feature parallel within milliradians, the
    bound is within a fraction of a per cent of the exact instrument-only U95.
    """
    pts, nrm, owner, _ = feature_points(cell)
    n_f = coverage.shape[1]
    counts = np.bincount(owner, minlength=n_f)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    src = _sources_in_table(cell, conf)
    out = np.full(coverage.shape, np.inf, dtype=np.float64)
    for pc, pf, pn, pair, first, rows in _pair_chunks(coverage, counts, starts):
        d = pts[rows] - src[pc[pair]]
        rng = np.linalg.norm(d, axis=1)
        unit = d / rng[:, None]
        cos_inc = np.abs(np.einsum("ij,ij->i", nrm[rows], unit))
        var_r = range_sigma_mm(inst, rng, np.degrees(np.arccos(np.clip(cos_inc, 0.0, 1.0)))) ** 2
        along = np.einsum("ij,ij->i", unit, unit[first][pair])
        m = np.add.reduceat(var_r * along**2, first) / pn.astype(np.float64) ** 2
        lateral = lateral_sigmas_mm(inst, rng[first], 1.0)[1] ** 2
        m = np.where(pn == 1, np.maximum(m, lateral), m)
        out[pc, pf] = R95_MIN_FACTOR * np.sqrt(m)  # u95 ≥ 1.96·√λ_max ≥ 1.96·√(uᵀMu)
    return out


def configuration_sphere_covariances(cell: Cell, inst: Instrument, conf: Configurations,
                                     seen: BoolArray) -> FloatArray:
    """(N, S, 3, 3) the fitted centre covariance (table frame) of every sphere seen from every
    configuration (zero where not seen), all at once."""
    centres = np.array([s.center_mm for s in cell.spheres], dtype=np.float64).reshape(-1, 3)
    ci, sj = np.nonzero(seen)
    out = np.zeros(seen.shape + (3, 3))
    if ci.size == 0:
        return out
    tt = cell.turntable
    thetas, which = np.unique(conf.theta_deg[ci], return_inverse=True)
    rot = rotation_matrices(thetas, tt.axis_direction)[which.reshape(-1)]
    x = tt.axis_point_mm + _rotate(rot, centres[sj] - tt.axis_point_mm)
    d = x - beam_sources(cell, conf.z_mm[ci])
    cov = sphere_covariances_mm2(inst, d, np.linalg.norm(d, axis=1), cell.sensor.frame)
    out[ci, sj] = np.swapaxes(rot, 1, 2) @ cov @ rot
    return out


def registration_floor(cell: Cell, inst: Instrument, conf: Configurations, seen: BoolArray,
                       registration: Registration) -> tuple[FloatArray, FloatArray]:
    """Per configuration the smallest transform covariance any program can give a station
    there (6 × 6, about the point c (N, 3)): with the spheres' true positions known, the
    station's own sphere readings are all its error, Cov ξ ≥ N_ξξ⁻¹, N_ξξ = Σ_j AⱼᵀDⱼ⁻¹Aⱼ over
    every sphere it sees (Gauss–Markov: the chain's fit, the nominal fit and the network
    all add positive semi-definite terms to it). For ``nominal`` the station's registration
    does not depend on the program: its exact covariance is returned instead."""
    centres = np.array([s.center_mm for s in cell.spheres], dtype=np.float64).reshape(-1, 3)
    cov = configuration_sphere_covariances(cell, inst, conf, seen)           # (N, S, 3, 3)
    n_s = len(centres)
    js = np.broadcast_to(np.arange(n_s), seen.shape)[:, None, :]
    valid = seen[:, None, :]
    if registration.strategy == "nominal":
        cov6, c, cond, _ = nominal_cov6(centres, js, valid, cov[:, None],
                                        registration.calibration_mm(cell.sphere_names), _fit_operator)
        bad = ~np.isfinite(cond[:, 0])
        cov6 = cov6[:, 0]
        cov6[bad] = np.inf
        return cov6, c[:, 0]
    cnt = np.maximum(seen.sum(1), 1)
    c = (seen[..., None] * centres[None]).sum(1) / cnt[:, None]
    a = _displacement_operator(np.broadcast_to(centres, seen.shape + (3,)), c[:, None])   # (N, S, 3, 6)
    w = np.where(seen[..., None, None], np.linalg.inv(np.where(seen[..., None, None], cov, np.eye(3))), 0.0)
    n_xx = np.einsum("nsia,nsij,nsjb->nab", a, w, a)
    lam = np.linalg.eigvalsh(n_xx)
    singular = lam[:, 0] <= 1e-12 * np.maximum(lam[:, -1], 1e-300)
    out = np.linalg.inv(np.where(singular[:, None, None], np.eye(6), n_xx))
    out[singular] = np.inf
    return out, c


def first_station_registration(cell: Cell, inst: Instrument, conf: Configurations, seen: BoolArray,
                               registration: Registration, rows: NDArray[np.bool_] | None = None
                               ) -> tuple[FloatArray, FloatArray]:
    """Per configuration (or only where ``rows``; +inf elsewhere) the ``chain`` registration
    (6 × 6 transform covariance about the point (N, 3)) of a first station there: fitted on
    its own readings (and the calibrated spheres), so the same in every program (+inf where
    ill-conditioned)."""
    n_c = len(seen)
    if rows is not None:
        cov6, c = np.full((n_c, 6, 6), np.inf), np.zeros((n_c, 3))
        if rows.any():
            sub = np.flatnonzero(rows)
            cov6[sub], c[sub] = first_station_registration(
                cell, inst, Configurations(conf.z_mm[sub], conf.theta_deg[sub], len(sub), 1), seen[sub],
                registration)
        return cov6, c
    centres = np.array([s.center_mm for s in cell.spheres], dtype=np.float64).reshape(-1, 3)
    cov = configuration_sphere_covariances(cell, inst, conf, seen)           # (N, S, 3, 3)
    n = int(seen.sum(axis=1).max(initial=0))
    order = np.argsort(~seen, axis=1, kind="stable")[:, :n]                   # the seen spheres first
    valid = np.take_along_axis(seen, order, axis=1)
    idx = np.where(valid, order, -1)
    cv = np.take_along_axis(cov, order[..., None, None], axis=1)
    out, centroid, broken = first_stations(centres, idx, cv, registration.calibration_mm(cell.sphere_names))
    out[broken] = np.inf
    return out, centroid


def _cross(d: tuple[FloatArray, FloatArray, FloatArray], v: tuple[FloatArray, FloatArray, FloatArray]
           ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """d × v, vectors given by their components."""
    return d[1] * v[2] - d[2] * v[1], d[2] * v[0] - d[0] * v[2], d[0] * v[1] - d[1] * v[0]


#: points per block of :func:`registration_terms` (its ~80 elementwise temporaries stay in cache)
TERMS_BLOCK = 8192


def registration_terms(d: FloatArray, cov6: FloatArray, which: IntArray) -> FloatArray:
    """(n, 3, 3) A Σ Aᵀ of n points at offsets ``d`` (n, 3) from their registration's point,
    Σ = ``cov6[which]`` (6 × 6 about that point), A = [−[d]×, I] (the displacement operator):
    S Σ_ωω Sᵀ − S Σ_ωτ − (S Σ_ωτ)ᵀ + Σ_ττ with S v = d × v, entry by entry over blocks of
    TERMS_BLOCK points (the figure of the (3 × 6)(6 × 6)(6 × 3) products, within rounding,
    without gathering a 6 × 6 block per point)."""
    comp = np.ascontiguousarray(np.asarray(cov6, dtype=np.float64).reshape(len(cov6), 36).T)  # (36, N)
    out = np.empty((len(d), 3, 3))
    for a in range(0, len(d), TERMS_BLOCK):
        _terms_block(d[a:a + TERMS_BLOCK], comp[:, which[a:a + TERMS_BLOCK]], out[a:a + TERMS_BLOCK])
    return out


def _terms_block(d: FloatArray, comp: FloatArray, out: FloatArray) -> None:
    """:func:`registration_terms` of one block, Σ's 36 entries per point ``comp`` (36, n), into ``out``."""
    dd = (d[:, 0], d[:, 1], d[:, 2])
    s_rr = [_cross(dd, (comp[j], comp[6 + j], comp[12 + j])) for j in range(3)]     # columns of S Σ_ωω
    s_rt = [_cross(dd, (comp[3 + j], comp[9 + j], comp[15 + j])) for j in range(3)]  # of S Σ_ωτ
    for j in range(3):
        col = _cross(dd, (s_rr[0][j], s_rr[1][j], s_rr[2][j]))   # column j of S Σ_ωω Sᵀ
        for i in range(j, 3):
            out[:, i, j] = col[i] - s_rt[j][i] - s_rt[i][j] + comp[6 * (3 + i) + 3 + j]
            out[:, j, i] = out[:, i, j]


def radius95_blocks(cov: FloatArray, exact: bool = False) -> FloatArray:
    """:func:`~.quantile.radius95` of covariances (n, 3, 3) in blocks of TERMS_BLOCK (its
    elementwise temporaries stay in cache; the same figures)."""
    if len(cov) <= TERMS_BLOCK:
        return radius95(cov, exact=exact)
    return np.concatenate([radius95(cov[a:a + TERMS_BLOCK], exact=exact)
                           for a in range(0, len(cov), TERMS_BLOCK)])


def _pair_figures(cell: Cell, inst: Instrument, conf: Configurations, coverage: BoolArray,
                  regs: list[tuple[FloatArray, FloatArray]], exact: bool = False) -> list[FloatArray]:
    """(N, F) per registration ``(cov6 (N, 6, 6), centroid (N, 3))`` the u95 (tabulated radius)
    of each covered feature measured from each configuration: the exact instrument noise of
    its points there (table frame) plus A·cov6·Aᵀ; +inf where not covered or the registration
    is (``exact``: the polished radius). The noise is computed once for all. Vectorised over
    the pairs, in chunks (:func:`pair_values`, scattered)."""
    ci, fk, vals = pair_values(cell, inst, conf, coverage, regs, exact=exact)
    outs = []
    for v in vals:
        out = np.full(coverage.shape, np.inf, dtype=np.float64)
        out[ci, fk] = v
        outs.append(out)
    return outs


def pair_values(cell: Cell, inst: Instrument, conf: Configurations, coverage: BoolArray,
                regs: list[tuple[FloatArray, FloatArray]], exact: bool = False
                ) -> tuple[IntArray, IntArray, list[FloatArray]]:
    """:func:`_pair_figures` on the covered pairs only: their configurations and features (P,)
    (``np.nonzero(coverage)``'s order) and per registration their u95 (P,) (+inf where the
    registration is), without an (N, F) array per registration."""
    pts, nrm, owner, _ = feature_points(cell)
    n_f = coverage.shape[1]
    counts = np.bincount(owner, minlength=n_f)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    mean = np.add.reduceat(pts, starts, axis=0) / counts[:, None] if len(pts) else np.zeros((0, 3))
    ci, fk = np.nonzero(coverage)
    vals = [np.full(len(ci), np.inf, dtype=np.float64) for _ in regs]
    finite = [np.asarray(np.isfinite(c).all(axis=(1, 2)), dtype=bool) for c, _ in regs]
    regs = [(np.where(fin[:, None, None], c, 0.0), x) for (c, x), fin in zip(regs, finite, strict=True)]
    at = 0
    for pc, pf, pn, pair, first, rows in _pair_chunks(coverage, counts, starts):
        noise = pair_noise(cell, inst, conf, pc[pair], rows, first, pn)
        for val, (reg_cov, reg_c), fin in zip(vals, regs, finite, strict=True):
            k = np.flatnonzero(fin[pc])  # the pairs this registration has (the others stay +inf)
            c, f = (pc, pf) if len(k) == len(pc) else (pc[k], pf[k])
            total = (noise if len(k) == len(pc) else noise[k]) + registration_terms(
                mean[f] - reg_c[c], reg_cov, c)
            val[at + k] = radius95_blocks(total, exact=exact)
        at += len(pc)
    return ci, fk, vals


def floor_u95(cell: Cell, inst: Instrument, conf: Configurations, coverage: BoolArray, seen: BoolArray,
              registration: Registration) -> FloatArray:
    """(N, F) the best u95 (95 % radius, mm) each covered feature can have when measured from
    each configuration, on the best registration (:func:`registration_floor`): the exact
    instrument noise of its points there (table frame) plus A·Cov ξ_min·Aᵀ; +inf where not
    covered. A lower bound on the figure in any program (exact for ``nominal``); lowered by
    TABLE_SLACK for the tabulated radius."""
    reg = registration_floor(cell, inst, conf, seen, registration)
    out = _pair_figures(cell, inst, conf, coverage, [reg])[0]
    out *= 1.0 - TABLE_SLACK
    return out


def tolerance_spans_mm(cell: Cell) -> list[float | None]:
    """Per feature the tightest span (mm) of the length tolerances of its characteristics:
    a geometric tolerance's zone size, a size tolerance's upper − lower; None without one."""
    out: dict[str, float] = {}
    for ch in cell.characteristics:
        tol = ch.tolerance
        if tol.unit != "mm":
            continue
        span = tol.value if tol.value is not None else \
            (tol.upper - tol.lower if tol.upper is not None and tol.lower is not None else None)
        if span is None or not span > 0:
            continue
        for name in ch.features:
            out[name] = min(out.get(name, np.inf), float(span))
    return [out.get(f.name) for f in cell.features]
