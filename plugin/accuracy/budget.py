"""Planning with an accuracy budget: the fewest stations whose every feature meets its U95.

Design (what is proven and what is not):

1. **Relaxation.** A feature measured from configuration i has at least its floor there
   (:func:`floor_u95`: the instrument noise plus the station's own sphere readings, fully
   weighted, as the only registration error — a lower bound in every program, for every
   strategy). Pairs (i, k) whose floor exceeds k's target can never meet it: dropping them
   from the coverage matrix loses no budget-feasible program, so the solver's minimum on
   that matrix (a set cover with the N_s rule) is a proven lower bound on the budgeted
   minimum. Under ``chain`` the floor is not always reached; the first station's figure
   (:func:`first_station_registration`) is the witness that a feature can meet its target
   (:func:`_chain_witness`).
2. **Verification.** The program found is assessed (linearised chain, then Monte Carlo):
   each feature is assigned to the chosen station that gives it the smallest U95. If
   every feature meets its budget (both paths), the program is budget-feasible; when the
   relaxation's minimum was proven, so is this station count.
3. **Iteration.** Otherwise the pairs (station, feature) that failed *in this program's
   registration chain* are dropped (when only the Monte Carlo check failed, the failing
   features' own station pairs, so the round cannot repeat) and the solver runs again.
   This step is a heuristic: the same configuration might be registered better in another
   program, so the count found after an iteration is an upper bound; the lower bound stays
   the relaxation's, and the count is reported proven only when it reaches that bound.
   At most ``max_rounds`` rounds; planning stops after a round that does not improve the
   best program so far (fewer features over budget, then fewer stations), or when every
   feature is met with the bound's count. A round that meets every feature only with
   stations the repair inserted drops the pairs that failed in the solver's own program and
   re-solves, looking for a program of fewer stations (one that reaches the bound is proven).
4. **Repair.** Each round's program is repaired by greedy insertions (:func:`_repair`):
   the insertions are screened cheaply (:func:`_screen`), the best EXACT_PER_STEP
   evaluated exactly. The repair's effort over the whole plan is bounded in counted work:
   WORK_PER_PAIR × (covered configuration–feature pairs) (station, feature) evaluations
   (grows with the instance; no clock), after which the best program found is kept.

Features no configuration can measure within budget (by the relaxation) are measured
anyway, best effort, and reported with their best achievable u95 (the floor's minimum over
all configurations) and the u95 they get in the program. Features whose
pairs are all dropped by iterations are reported the same way, as "not met in the
programs tried" (not proven impossible).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from typing import Any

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
from ..solve.bits import pack_rows
from ..solve.flow import FEASIBLE, OPTIMAL, Solution
from ..solve.sequence import orders_feasible
from ..visibility.engine import Visibility
from .network import nominal_cov6
from .quantile import radius95
from .uncertainty import (
    Accuracy,
    Registrations,
    _displacement_operator,
    _fit_operator,
    build_chain,
    chain_inserted,
    chain_prefix_states,
    linearised,
    monte_carlo,
    registrations,
)

#: r95 / √λ_max ≥ this (all the variance on one axis: the 1-D 95 % point)
R95_MIN_FACTOR = 1.959963984540054
#: the tabulated radius (exact=False) is within 2e-5 relative: floors are lowered by this much
TABLE_SLACK = 1e-4

log = logging.getLogger(__name__)


#: Point-pairs evaluated at once by :func:`instrument_u95` (bounds the temporaries).
PAIR_CHUNK = 400_000

Solver = Callable[[BoolArray], Solution]


def _rotate(rot: FloatArray, v: FloatArray) -> FloatArray:
    """rot @ v row by row, (n, 3, 3) and (n, 3)."""
    out: FloatArray = np.einsum("nij,nj->ni", rot, v)
    return out


def _pair_point_covariances(cell: Cell, inst: Instrument, conf: Configurations, conf_of: IntArray,
                            rows: IntArray) -> FloatArray:
    """Noise covariance (mm², table frame) of point ``rows`` measured from configurations
    ``conf_of``: the beam's range, azimuth and elevation directions (found in the cell frame,
    where the sensor's axes are) rotated into the table frame, where the covariance is formed."""
    pts, nrm, _, _ = feature_points(cell)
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
    reg = registrations(centres, idx[:, None], cv[:, None], "chain", registration.calibration_mm(
        cell.sphere_names))
    out = reg.cov6[:, 0].copy()
    out[reg.broken[:, 0]] = np.inf
    return out, reg.centroid[:, 0]


def _pair_figures(cell: Cell, inst: Instrument, conf: Configurations, coverage: BoolArray,
                  regs: list[tuple[FloatArray, FloatArray]]) -> list[FloatArray]:
    """(N, F) per registration ``(cov6 (N, 6, 6), centroid (N, 3))`` the u95 (tabulated radius)
    of each covered feature measured from each configuration: the exact instrument noise of
    its points there (table frame) plus A·cov6·Aᵀ; +inf where not covered or the registration
    is. The noise is computed once for all. Vectorised over the pairs, in chunks."""
    pts, nrm, owner, _ = feature_points(cell)
    n_f = coverage.shape[1]
    counts = np.bincount(owner, minlength=n_f)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    mean = np.add.reduceat(pts, starts, axis=0) / counts[:, None] if len(pts) else np.zeros((0, 3))
    outs = [np.full(coverage.shape, np.inf, dtype=np.float64) for _ in regs]
    for pc, pf, pn, pair, first, rows in _pair_chunks(coverage, counts, starts):
        cov = _pair_point_covariances(cell, inst, conf, pc[pair], rows)
        noise = np.add.reduceat(cov, first, axis=0) / (pn.astype(np.float64) ** 2)[:, None, None]
        for out, (reg_cov, reg_c) in zip(outs, regs, strict=True):
            a = _displacement_operator(mean[pf], reg_c[pc])
            fin = np.asarray(np.isfinite(reg_cov[pc]).all(axis=(1, 2)), dtype=bool)
            reg_term: FloatArray = a @ np.where(fin[:, None, None], reg_cov[pc], 0.0) @ np.swapaxes(a, 1, 2)
            total = noise + reg_term
            out[pc, pf] = np.where(fin, radius95(total, exact=False), np.inf)
    return outs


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


@dataclass
class BudgetResult:
    """What :func:`plan_with_budget` found (indices of the cell's features)."""

    solution: Solution
    assignment_visibility: Visibility     # coverage narrowed to each feature's assigned station
    linearised: Accuracy
    monte_carlo: Accuracy
    budget_mm: FloatArray                 # (F,) +inf where none; bounds u95 (the 95 % radius)
    best_achievable_mm: FloatArray        # (F,) floor_u95 over all configurations (best registration)
    over_budget: dict[int, str]           # feature → why it is not within budget
    rounds: int
    relaxation_bound: int
    proven: bool
    stats: dict[str, Any] = field(default_factory=dict)
    target_mm: FloatArray = field(default_factory=lambda: np.zeros(0))  # (F,) budget · (1 − margin)

    def report(self, feature_names: list[str]) -> dict[str, Any]:
        """The budget's outcome as plain values (for the program's stats): the proof and,
        per feature not within its target, why, its best achievable u95 (over all
        configurations that see it, on the best registration) and the u95 it gets (mm)."""
        def num(x: float) -> float | None:
            return round(float(x), 6) if np.isfinite(x) else None

        return {**self.stats, "over_budget": [
            {"feature": feature_names[k], "reason": why, "budget_mm": num(self.budget_mm[k]),
             "best_achievable_u95_mm": num(self.best_achievable_mm[k]),
             "u95_mm": num(self.linearised.feature_u95_mm[k])}
            for k, why in self.over_budget.items()]}


@dataclass
class _NoiseCache:
    """Instrument-noise position covariance (table frame) of features measured from a
    configuration, computed once per configuration (planning evaluates many programs)."""

    cell: Cell
    inst: Instrument
    conf: Configurations
    store: dict[int, tuple[IntArray, FloatArray]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        pts, _, owner, _ = feature_points(self.cell)
        self.counts = np.bincount(owner, minlength=len(self.cell.features))
        self.starts = np.concatenate([[0], np.cumsum(self.counts)[:-1]]).astype(np.int64)
        self.mean = np.add.reduceat(pts, self.starts, axis=0) / self.counts[:, None] if len(pts) else pts

    def get(self, c: int, allowed_row: BoolArray) -> tuple[IntArray, FloatArray]:
        """(features allowed from c, their noise covariances (f, 3, 3))."""
        feats = np.flatnonzero(allowed_row)
        have = self.store.get(int(c))
        if have is None or not np.isin(feats, have[0]).all():
            have = (feats, self._compute(int(c), feats))
            self.store[int(c)] = have
        pos = np.searchsorted(have[0], feats)
        return feats, have[1][pos]

    def _compute(self, c: int, feats: IntArray) -> FloatArray:
        counts, starts = self.counts[feats], self.starts[feats]
        if feats.size == 0:
            return np.zeros((0, 3, 3))
        pair = np.repeat(np.arange(feats.size), counts)
        first = np.concatenate([[0], np.cumsum(counts)[:-1]])
        rows = starts[pair] + (np.arange(pair.size) - first[pair])
        cov = _pair_point_covariances(self.cell, self.inst, self.conf, np.full(pair.size, c), rows)
        sq = (counts.astype(np.float64) ** 2)[:, None, None]
        out: FloatArray = np.add.reduceat(cov, first, axis=0) / sq
        return out


def station_feature_u95(cell: Cell, inst: Instrument, conf: Configurations, order: IntArray,
                        allowed: BoolArray, reg: Accuracy, cache: _NoiseCache | None = None) -> FloatArray:
    """(m, F) linearised U95 (mm) of each feature if measured at station t of a program
    (instrument noise there + the station's registration, from ``reg``); +inf where not
    allowed or the station's registration is ill-conditioned."""
    out = np.full((len(order), allowed.shape[1]), np.inf)
    usable = np.flatnonzero(np.isfinite(reg.registration_u95_mm))
    st, f, u = _pair_u95(cache or _NoiseCache(cell, inst, conf), np.asarray(order)[usable],
                         reg.transform_cov[usable], reg.centroid_mm[usable], allowed)
    out[usable[st], f] = u
    return out


#: (feature, station) matrices evaluated at once by :func:`_pair_u95` (bounds the temporaries)
U95_CHUNK = 100_000


def _pair_u95(cache: _NoiseCache, conf_of: IntArray, cov6: FloatArray, centroid: FloatArray,
              allowed: BoolArray) -> tuple[IntArray, IntArray, FloatArray]:
    """Stations (P,) at configurations ``conf_of`` with transform covariances ``cov6`` (P, 6, 6)
    about ``centroid`` (P, 3): (station, feature, linearised U95 mm) of every pair allowed,
    all at once (instrument noise from the cache + the registration term A Σ Aᵀ)."""
    uniq, inv = np.unique(np.asarray(conf_of, dtype=np.int64), return_inverse=True)
    got = [cache.get(int(c), allowed[c]) for c in uniq]
    counts = np.array([len(f) for f, _ in got], dtype=np.int64)
    feats = np.concatenate([f for f, _ in got] or [np.zeros(0, dtype=np.int64)])
    noise = np.concatenate([x for _, x in got] or [np.zeros((0, 3, 3))])
    per = counts[inv]
    station = np.repeat(np.arange(len(conf_of)), per)
    rows = np.repeat((np.cumsum(counts) - counts)[inv], per) + np.arange(station.size) - \
        np.repeat(np.cumsum(per) - per, per)
    out = np.empty(station.size)
    for a0 in range(0, station.size, U95_CHUNK):
        st, rw = station[a0:a0 + U95_CHUNK], rows[a0:a0 + U95_CHUNK]
        a = _displacement_operator(cache.mean[feats[rw]], centroid[st])
        out[a0:a0 + U95_CHUNK] = radius95(noise[rw] + a @ cov6[st] @ np.swapaxes(a, 1, 2), exact=False)
    return station, feats[rows], out


def assess(cell: Cell, inst: Instrument, conf: Configurations, spheres: BoolArray, order: IntArray,
           feature_station: IntArray, samples: int, seed: int) -> tuple[Accuracy, Accuracy]:
    """Linearised and Monte Carlo accuracy of the stations ``order`` (configuration indices)
    measuring every seen sphere and the features assigned to them."""
    chain = build_chain(cell, inst, conf.z_mm[order], conf.theta_deg[order],
                        [np.flatnonzero(spheres[c]) for c in order], feature_station)
    return linearised(chain), monte_carlo(chain, samples, seed)


def _assign(u95: FloatArray) -> tuple[IntArray, FloatArray]:
    """Each feature's station of smallest U95 (−1 where none) and that U95."""
    if u95.shape[0] == 0:
        return np.full(u95.shape[1], -1, dtype=np.int64), np.full(u95.shape[1], np.inf)
    best = np.argmin(u95, axis=0)
    val = u95[best, np.arange(u95.shape[1])]
    return np.where(np.isfinite(val), best, -1).astype(np.int64), val


@dataclass
class _Problem:
    """The fixed data of one budgeted planning run."""

    cell: Cell
    inst: Instrument
    conf: Configurations
    vis: Visibility
    budget: FloatArray
    lower: FloatArray          # (N, F) instrument-only U95
    exempt: BoolArray          # (F,) features not held to their budget (proven impossible)
    cache: _NoiseCache
    masks: NDArray[np.uint64] = field(init=False)
    readings: dict[int, tuple[IntArray, FloatArray]] = field(default_factory=dict)

    work: int = 0              # (station, feature) pairs evaluated so far (the repair's effort)
    work_limit: int = 0

    def __post_init__(self) -> None:
        self.work_limit = WORK_PER_PAIR * int(self.vis.coverage.sum())
        self.masks = pack_rows(self.vis.spheres)  # spheres seen, as bit rows (N_s rule checks)
        self.centres = np.array([s.center_mm for s in self.cell.spheres], dtype=np.float64).reshape(-1, 3)
        self.seen = self.vis.coverage.any(axis=0)

    def sphere_readings(self, c: int) -> tuple[IntArray, FloatArray]:
        """The spheres configuration c measures and their centres' covariances (table frame), cached."""
        got = self.readings.get(c)
        if got is None:
            js = np.flatnonzero(self.vis.spheres[c])
            fs0 = np.full(self.vis.coverage.shape[1], -1, dtype=np.int64)
            conf = self.conf
            chain = build_chain(self.cell, self.inst, conf.z_mm[[c]], conf.theta_deg[[c]], [js], fs0)
            got = self.readings[c] = (js, chain.sphere_cov[0])
        return got

    def padded(self, confs: IntArray) -> tuple[IntArray, FloatArray]:
        """The spheres (..., n) (−1 padding) configurations ``confs`` (...) measure, and their
        covariances (..., n, 3, 3), n the most spheres any configuration sees."""
        uniq, inv = np.unique(confs, return_inverse=True)
        got = [self.sphere_readings(int(c)) for c in uniq]
        n = int(self.vis.spheres.sum(axis=1).max(initial=0))
        idx = np.full((len(uniq), n), -1, dtype=np.int64)
        cov = np.zeros((len(uniq), n, 3, 3))
        for u, (js, c) in enumerate(got):
            idx[u, :len(js)], cov[u, :len(js)] = js, c
        inv = inv.reshape(np.shape(confs))
        return idx[inv], cov[inv]

    def registrations(self, orders: IntArray, strategy: str | None = None) -> Registrations:
        """The registrations of the programs ``orders`` (B, m) (configuration indices), at once
        (the cell's strategy, or ``strategy``)."""
        reg = self.cell.registration
        return registrations(self.centres, *self.padded(orders), strategy or reg.strategy,
                             reg.calibration_mm(self.cell.sphere_names))

    def prefix_states(self, order: IntArray) -> list[Any]:
        """The chain's states before each station of ``order`` and after its last."""
        js, cov = self.padded(np.asarray(order, dtype=np.int64)[None])
        return chain_prefix_states(self.centres, js, cov, self.cell.registration.calibration_mm(
            self.cell.sphere_names))

    def u95(self, orders: IntArray, allowed: BoolArray, base: FloatArray | None = None,
            first: IntArray | None = None, strategy: str | None = None) -> FloatArray:
        """(B, m, F) linearised U95 (mm) of each feature if measured at station t of program b
        (instrument noise there + that station's registration); +inf where not allowed or the
        registration is ill-conditioned. Rows t < ``first[b]`` are a prefix shared with the
        program ``base`` (m', F) was computed for: a station's registration depends only on
        the stations before it, so they are copied, not recomputed."""
        b_n, m = orders.shape
        out = np.full((b_n, m, allowed.shape[1]), np.inf)
        start = np.zeros(b_n, dtype=np.int64) if first is None else np.asarray(first, dtype=np.int64)
        if base is not None:
            prefix = np.arange(m)[None, :] < start[:, None]
            bp, tp = np.nonzero(prefix)
            out[bp, tp] = base[tp]
        regs = self.registrations(orders, strategy)
        bi, ti = np.nonzero((np.arange(m)[None, :] >= start[:, None]) & ~regs.broken)
        st, f, u = _pair_u95(self.cache, orders[bi, ti], regs.cov6[bi, ti], regs.centroid[bi, ti], allowed)
        self.work += u.size
        out[bi[st], ti[st], f] = u
        return out

    def evaluate(self, order: IntArray, allowed: BoolArray) -> tuple[IntArray, FloatArray, FloatArray]:
        """Linearised: per feature its best station, that U95, and the (m, F) U95 matrix."""
        u95 = self.u95(np.asarray(order, dtype=np.int64)[None], allowed)[0]
        fs, best = _assign(u95)
        return fs, best, u95

    def failing(self, best: FloatArray) -> BoolArray:
        """Features (..., F) over budget that are held to it and seen at all."""
        out: BoolArray = (best > self.budget) & ~self.exempt & self.seen
        return out

    def score(self, best: FloatArray) -> tuple[IntArray, FloatArray]:
        """(failing features, their total excess over budget, mm) of best U95s (..., F)."""
        fail = self.failing(best)
        excess: FloatArray = np.where(fail, best - self.budget, 0.0).sum(axis=-1)
        return fail.sum(axis=-1), excess


#: candidate configurations screened per repair step: each failing feature's best few
#: (smallest floor among its allowed ones), the tightest features first, up to this many
SCREEN_CANDIDATES = 64
#: configurations per failing feature among the screened candidates
PER_FEATURE = 3
#: screened insertions evaluated exactly (every station, every feature) per repair step
EXACT_PER_STEP = 8
#: the repair's effort over a whole budgeted plan, in (station, feature) pair evaluations
#: (screening and exact), as a multiple of the covered (configuration, feature) pairs
WORK_PER_PAIR = 4


def _candidates(prob: _Problem, allowed: BoolArray, fail: BoolArray, order: IntArray) -> IntArray:
    """Configurations (not in ``order``) worth screening for insertion, in a fixed order:
    each failing feature's PER_FEATURE best ones by floor (the features closest to their
    floor first), the best for the failing features together, and the ones seeing the most
    spheres (registration); at most SCREEN_CANDIDATES."""
    low = np.where(allowed[:, fail], prob.lower[:, fail], np.inf)                    # (N, f)
    low[order] = np.inf
    k = min(PER_FEATURE, low.shape[0])
    own = np.argsort(low, axis=0, kind="stable")[:k]                                # (k, f)
    val = np.take_along_axis(low, own, axis=0)
    slack = val[0] / np.maximum(prob.budget[fail], 1e-300)     # floor / target: the tight ones first
    by_tight = np.argsort(slack, kind="stable")
    pick = own[:, by_tight].T.reshape(-1)[np.isfinite(val[:, by_tight].T.reshape(-1))]
    score = low.min(axis=1) if low.shape[1] else np.full(low.shape[0], np.inf)
    by_feature = np.argsort(score, kind="stable")[:PER_FEATURE * 2]
    spheres = np.where(np.isin(np.arange(len(prob.conf)), order), -1, prob.vis.spheres.sum(axis=1))
    by_spheres = np.argsort(-spheres, kind="stable")[:PER_FEATURE * 2]
    every = np.concatenate([pick, by_feature[np.isfinite(score[by_feature])],
                            by_spheres[spheres[by_spheres] > 0]])
    _, first = np.unique(every, return_index=True)
    return every[np.sort(first)][:SCREEN_CANDIDATES].astype(np.int64)


def _insertions(prob: _Problem, order: IntArray, cands: IntArray) -> tuple[IntArray, IntArray, IntArray]:
    """Every N_s-feasible program ``order`` with one of ``cands`` inserted (any position),
    in (candidate, position) order: the programs (K, m + 1), their candidate and position."""
    m = len(order)
    pos = np.arange(m + 1)
    t = np.arange(m + 1)
    src = np.where(t[None] < pos[:, None], t[None], t[None] - 1)                      # (m+1, m+1)
    base = np.concatenate([order, [0]])[np.where(src >= 0, src, m)]
    trials = np.where(t[None, None] == pos[None, :, None], cands[:, None, None], base[None])
    trials = trials.reshape(-1, m + 1).astype(np.int64)
    cand = np.repeat(cands, m + 1)
    at = np.tile(pos, len(cands))
    ok = orders_feasible(trials, prob.masks, prob.cell.n_s) if len(trials) else np.zeros(0, dtype=bool)
    return trials[ok], cand[ok], at[ok]


def _screen(prob: _Problem, order: IntArray, allowed: BoolArray,
            best: FloatArray) -> tuple[IntArray, IntArray]:
    """The EXACT_PER_STEP most promising insertions (programs, insertion positions), ranked
    by the failing features' count, then total excess, after the insertion: each candidate
    at its best position after the first, and the best few as a new first station. ``chain``: the
    inserted station's registration on the state its prefix leaves
    (:func:`~.uncertainty.chain_inserted`; the stations after it kept as they are), one
    batch for every (candidate, position); ``nominal`` / ``network``: the registration does
    not depend on the order, so one position per candidate (the last feasible) and the
    whole program's registration, on the failing features only."""
    fail = prob.failing(best)
    cands = _candidates(prob, allowed, fail, order)
    trials, cand, at = _insertions(prob, order, cands)
    if len(trials) == 0:
        return trials, at
    only = allowed & fail[None]
    if prob.cell.registration.strategy == "chain":
        states = prob.prefix_states(order)
        js, cov = prob.padded(cand)
        cov6, cen, broken = chain_inserted(prob.centres, states, at, js, cov)
        ok = np.flatnonzero(~broken)
        st, f, u = _pair_u95(prob.cache, cand[ok], cov6[ok], cen[ok], only)
        prob.work += u.size
        got = np.full((len(trials), only.shape[1]), np.inf)
        got[ok[st], f] = u
        new = np.minimum(best[None], got)
    else:
        last = np.flatnonzero(np.r_[cand[1:] != cand[:-1], True])
        trials, at, cand = trials[last], at[last], cand[last]
        new = prob.u95(trials, only).min(axis=1, initial=np.inf)
        new = np.where(fail[None], new, best[None])
    counts, excess = prob.score(new)
    rank = np.lexsort((np.arange(len(trials)), excess, counts))
    # a new first station re-roots the chain (every later one changes): screened apart, fewer kept
    head = rank[at[rank] == 0][:EXACT_PER_STEP // 4]
    rest = rank[at[rank] > 0]
    _, first = np.unique(cand[rest], return_index=True)
    rank = np.concatenate([rest[np.sort(first)][:EXACT_PER_STEP - len(head)], head])
    return trials[rank], at[rank]


def _moves(prob: _Problem, order: IntArray) -> tuple[IntArray, IntArray]:
    """``chain``: every N_s-feasible program ``order`` with one station moved to the front or
    second (the stations registered best: the first on its own readings, the second on the
    first's residuals), and the first position that changes."""
    m = len(order)
    if m < 2 or prob.cell.registration.strategy != "chain":
        return np.zeros((0, m), dtype=np.int64), np.zeros(0, dtype=np.int64)
    out, at = [], []
    for p in (0, 1):
        for j in range(p + 1, m):
            rest = np.delete(order, j)
            out.append(np.insert(rest, p, order[j]))
            at.append(p)
    trials, first = np.array(out, dtype=np.int64), np.array(at, dtype=np.int64)
    ok = orders_feasible(trials, prob.masks, prob.cell.n_s)
    return trials[ok], first[ok]


def _repair(prob: _Problem, order: IntArray, allowed: BoolArray, max_insertions: int = 8) -> IntArray:
    """Greedy insertions (up to ``max_insertions`` = 8 steps a round, stopping when none helps or
    the plan's work limit is spent): add the station (any configuration, at any position
    that keeps the N_s rule) that most lowers the failing features, then their total excess.
    Under ``chain``, before each insertion, a station moved to the front or second
    (:func:`_moves`) is kept instead when it alone leaves fewer failing (a step too).

    Each step screens the insertions cheaply (:func:`_screen`), then evaluates the best
    EXACT_PER_STEP exactly on every station and feature (:meth:`_Problem.u95`, the shared
    prefix copied); ties go to the first in screening order. Deterministic: no clock."""
    u95 = prob.evaluate(order, allowed)[2]
    best = u95.min(axis=0, initial=np.inf)
    for _ in range(max_insertions):  # steps: insertions, and the chain's moves between them
        count, excess = prob.score(best)
        if count == 0 or prob.work >= prob.work_limit:
            break
        moved, moved_at = _moves(prob, order)  # chain: re-rooted, no station added
        if len(moved):
            rows_m = prob.u95(moved, allowed, base=u95, first=moved_at)
            counts_m, excess_m = prob.score(rows_m.min(axis=1, initial=np.inf))
            j = int(np.lexsort((np.arange(len(moved)), excess_m, counts_m))[0])
            if counts_m[j] < count:  # fewer failing (excess alone would spend the steps)
                order, u95 = moved[j], rows_m[j]
                best = u95.min(axis=0, initial=np.inf)
                continue
        trials, at = _screen(prob, order, allowed, best)
        if len(trials) == 0:
            break
        rows = prob.u95(trials, allowed, base=u95, first=at)
        counts, excesses = prob.score(rows.min(axis=1, initial=np.inf))
        log.debug("repair step: %d failing (excess %.4f mm); best exact insertion %d", count, excess,
                  int(counts.min()))
        better = np.flatnonzero((counts < count) | ((counts == count) & (excesses < excess)))
        if better.size == 0:
            break
        pick = better[np.lexsort((better, excesses[better], counts[better]))[0]]
        order, u95 = trials[pick], rows[pick]
        best = u95.min(axis=0, initial=np.inf)
    return order


def plan_with_budget(cell: Cell, inst: Instrument, conf: Configurations, vis: Visibility,
                     budget_mm: FloatArray, solver: Solver, *, samples: int = 2000, seed: int = 0,
                     max_rounds: int = 5, verify_monte_carlo: bool = True,
                     margin: float | None = None) -> BudgetResult:
    """The fewest stations whose every feature meets ``budget_mm`` (F,) (module docstring).

    ``solver(coverage)`` returns a :class:`~lrplan.solve.flow.Solution` for a coverage matrix
    (the caller binds spheres, N_s, motion and options). Planning holds each feature to its
    target budget · (1 − ``margin``) (default the cell's ``budget_margin``): a feature meets
    it when its linearised u95 is within the target and (``verify_monte_carlo``) its Monte
    Carlo u95 within the budget."""
    budget = np.asarray(budget_mm, dtype=np.float64)
    m = cell.budget.budget_margin if margin is None else float(margin)
    target = budget * (1.0 - m)
    lower = floor_u95(cell, inst, conf, vis.coverage, vis.spheres, cell.registration)
    best_achievable = lower.min(axis=0, initial=np.inf)
    seen = vis.coverage.any(axis=0)
    impossible = seen & (best_achievable > target)
    allowed = vis.coverage & ((lower <= target[None]) | impossible[None])
    prob = _Problem(cell, inst, conf, vis, target, lower, impossible.copy(), _NoiseCache(cell, inst, conf))
    over: dict[int, str] = {int(k): _impossible_reason(float(best_achievable[k]), float(budget[k]), m)
                            for k in np.flatnonzero(impossible)}
    unshown, unshown_why, first_best = _chain_witness(prob, allowed, impossible)
    prob.exempt |= unshown  # not held to the target: no program is known to meet it (listed if over)
    bound, proven, rounds = 0, False, 0
    best_run: tuple[tuple[int, int], Solution, IntArray, IntArray, BoolArray, Any] | None = None
    while rounds < max_rounds:
        rounds += 1
        sol = solver(allowed)
        if rounds == 1:
            bound, proven = sol.station_lower_bound, sol.stations_proven
        order = _repair(prob, np.asarray(sol.stations, dtype=np.int64), allowed)
        fs, best, u95 = prob.evaluate(order, allowed)
        fail = prob.failing(best)
        assessed = None
        if verify_monte_carlo and not fail.any():
            assessed = assess(cell, inst, conf, vis.spheres, order, fs, samples, seed)
            mc = np.where(fs >= 0, assessed[1].feature_u95_mm, np.inf)
            fail = (mc > budget) & ~prob.exempt & prob.seen
        # the round's score counts every feature held to its target, exempted by a round or not
        held = prob.seen & ~impossible & ~unshown
        over_now = held & ((best > target) | (fail if assessed is not None else False))
        log.info("budget round %d: %d stations, %d features over budget", rounds, len(order),
                 int(over_now.sum()))
        key = (int(over_now.sum()), len(order))
        improved = best_run is None or key < best_run[0]
        if improved:
            best_run = (key, sol, order, fs, fail, assessed)
        if not improved or (not fail.any() and len(order) <= bound):  # no better, or proven: stop
            break
        if not fail.any():  # met with stations inserted: drop what failed before the repair, re-solve
            order = np.asarray(sol.stations, dtype=np.int64)
            u95 = prob.evaluate(order, allowed)[2]
            if not prob.failing(u95.min(axis=0, initial=np.inf)).any():
                break  # the solver's own program met it (its count is the solver's best)
        # drop the pairs that failed in this chain (heuristic step, module docstring), re-solve
        before = int(allowed.sum())
        for t, c in enumerate(order):
            allowed[c, (u95[t] > target) & ~impossible] = False
        if int(allowed.sum()) == before:  # over by Monte Carlo only: the same round would repeat
            mc_only = np.flatnonzero(fail & (fs >= 0))
            allowed[order[fs[mc_only]], mc_only] = False
        emptied = seen & ~allowed.any(axis=0)
        allowed[:, emptied] = vis.coverage[:, emptied]
        prob.exempt |= emptied
    assert best_run is not None
    _, sol, order, fs, fail, assessed = best_run
    if assessed is None:  # not verified in its round (it failed the linearised check)
        assessed = assess(cell, inst, conf, vis.spheres, order, fs, samples, seed)
    met = (np.where(fs >= 0, assessed[0].feature_u95_mm, np.inf) <= target) & \
        ((np.where(fs >= 0, assessed[1].feature_u95_mm, np.inf) <= budget) | (not verify_monte_carlo))
    # held to the target, or exempted by a round (its pairs all dropped), and over in the program kept
    fail = prob.seen & ~met & ~impossible & ~unshown
    notes = _not_met_notes(prob, order, allowed, fail, first_best)
    over.update({int(k): unshown_why[int(k)] for k in np.flatnonzero(unshown & ~met)})
    res = _result(prob, sol, order, fs, fail, over, best_achievable, rounds, bound, proven, assessed, notes)
    res.budget_mm = budget
    res.target_mm = target
    res.stats["budget_margin"] = m
    res.stats["budget_bounds"] = "u95_mm (the 95 % radius of each feature's 3-D position error)"
    res.stats["registration_strategy"] = cell.registration.strategy
    res.stats["budget_features_achievable"] = int((seen & ~impossible).sum())
    if cell.registration.strategy == "chain":  # achievable by the floor, no chain program known to meet
        res.stats["budget_features_without_chain_witness"] = int(unshown.sum())
    return res


def _chain_witness(prob: _Problem, allowed: BoolArray,
                   impossible: BoolArray) -> tuple[BoolArray, dict[int, str], FloatArray | None]:
    """``chain``: the features whose floor is within the target but whose u95 as measured by
    a first station (:func:`first_station_registration`, the same in every program) is over
    it at every configuration: no program is known to meet them under chain (a later
    station's own readings are weighted as at the first, and it inherits the earlier
    stations' errors). With, per feature, why, naming the ``network`` figure of one station
    at its best configuration when that meets the target; and every feature's best
    first-station u95 (+inf where none within its floor's pairs). Other strategies: none."""
    n_f = len(prob.budget)
    if prob.cell.registration.strategy != "chain":
        return np.zeros(n_f, dtype=bool), {}, None
    inst, conf, vis, cell = prob.inst, prob.conf, prob.vis, prob.cell
    pairs = allowed & ~impossible[None] & (prob.lower <= prob.budget[None])
    first = _pair_figures(cell, inst, conf, pairs, [first_station_registration(
        cell, inst, conf, vis.spheres, cell.registration, np.asarray(pairs.any(axis=1), dtype=bool))])[0]
    first_best = first.min(axis=0, initial=np.inf)
    unshown = prob.seen & ~impossible & (first_best > prob.budget)
    ks = np.flatnonzero(unshown)
    if ks.size == 0:
        return unshown, {}, first_best
    at = np.argmin(np.where(pairs[:, ks], prob.lower[:, ks], np.inf), axis=0)
    only = np.zeros_like(pairs)
    only[at, ks] = True
    net = prob.u95(at[:, None], only, strategy="network")[:, 0, ks] if ks.size else np.zeros((0, 0))
    why: dict[int, str] = {}
    for j, k in enumerate(ks):
        text = (f"under chain no program is known to meet it: its u95 measured by a first station "
                f"(registered on its own readings alone) is {first_best[k]:.4f} mm at best, over the "
                f"target {prob.budget[k]:.4f} mm; its floor on the best registration is "
                f"{prob.lower[at[j], k]:.4f} mm")
        if net[j, j] <= prob.budget[k]:
            text += (f"; network registration meets it (u95 {net[j, j]:.4f} mm with one station at its "
                     f"best configuration)")
        why[int(k)] = text
    return unshown, why, first_best


def _not_met_notes(prob: _Problem, order: IntArray, allowed: BoolArray, unmet: BoolArray,
                   first_best: FloatArray | None) -> dict[int, str]:
    """Per feature achievable by its floor but not met: what it gets under the declared
    strategy (``chain``: also ``first_best``, its best figure measured by a first station,
    the only one registered on its own readings alone) and which other strategy
    meets it in this same program (``network``; ``nominal`` when every sphere is calibrated)."""
    ks = np.flatnonzero(unmet)
    if ks.size == 0:
        return {}
    only = allowed & unmet[None]
    order = np.asarray(order, dtype=np.int64)
    lines: dict[int, list[str]] = {int(k): [] for k in ks}
    if first_best is not None:
        first = first_best
        for k in ks:
            if np.isfinite(first[k]):
                where = "within" if first[k] <= prob.budget[k] else "over"
                lines[int(k)].append(f"under chain its best u95 as the first station is {first[k]:.4f} mm, "
                                     f"{where} the target; later stations carry the earlier ones' errors")
    cal = prob.cell.registration.calibration_mm(prob.cell.sphere_names)
    others = [s for s in ("network", "nominal") if s != prob.cell.registration.strategy
              and (s != "nominal" or bool(np.isfinite(cal).all()))]
    for strategy in others:
        got = prob.u95(order[None], only, strategy=strategy)[0].min(axis=0, initial=np.inf)
        for k in ks:
            if got[k] <= prob.budget[k]:
                lines[int(k)].append(f"{strategy} registration meets it in this program "
                                     f"(u95 {got[k]:.4f} mm)")
    return {k: "; " + "; ".join(v) for k, v in lines.items() if v}


def _impossible_reason(best: float, budget: float, margin: float) -> str:
    """Why a feature cannot be planned within its target."""
    if best <= budget:
        return (f"within budget only without the {margin:.0%} margin: its best achievable u95 "
                f"(instrument noise plus the station's own sphere readings, on the best registration) "
                f"is over budget · (1 − margin)")
    return ("no configuration can measure it within budget, even on the best registration "
            "(instrument noise plus the station's own sphere readings)")


def _result(prob: _Problem, sol: Solution, order: IntArray, fs: IntArray, fail: BoolArray,
            over: dict[int, str], best_achievable: FloatArray, rounds: int, bound: int, proven: bool,
            assessed: tuple[Accuracy, Accuracy], notes: dict[int, str]) -> BudgetResult:
    """The chosen program as a Solution, its assessment (linearised, Monte Carlo) and the proof status."""
    vis = prob.vis
    lin, mc = assessed
    for k in np.flatnonzero(fail):
        over.setdefault(int(k), "not met in the programs tried (not proven impossible)"
                        + notes.get(int(k), ""))
    cov_assign = np.zeros_like(vis.coverage)
    meas = np.flatnonzero(fs >= 0)
    cov_assign[order[fs[meas]], meas] = True
    cov_assign[:, fs < 0] = vis.coverage[:, fs < 0]  # unmeasured: keep why (unseen, unreachable)
    met = not any(r.startswith("not met") for r in over.values())
    budget_proven = bool(met and proven and len(order) <= bound)
    stats = {"budget_rounds": rounds, "budget_relaxation_bound": int(bound),
             "budget_features_over": len(over), "budget_proven": budget_proven}
    if not np.array_equal(order, sol.stations):  # stations inserted: its order is not the solver's
        sol.sequence_proven = False
        sol.travel_lower_bound_s = 0.0
    sol.stations = order
    sol.station_lower_bound = int(min(bound, len(order)))
    sol.stations_proven = budget_proven
    if sol.status == OPTIMAL and not budget_proven:
        sol.status = FEASIBLE  # the budget search ran to its end; the count is not proven minimal
    sol.stats = {**sol.stats, "budget": stats}
    return BudgetResult(sol, replace(vis, coverage=cov_assign), lin, mc, prob.budget, best_achievable,
                        dict(sorted(over.items())), rounds, int(bound), budget_proven, stats)
