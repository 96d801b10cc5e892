"""Assessing a budgeted program: :class:`BudgetResult`, the per-configuration instrument-noise cache,
each feature's U95 at each station of a program, the linearised and Monte Carlo assessment, each
feature's best station, and the fixed data of one planning run (:class:`_Problem`,
with the repair's work limit WORK_PER_PAIR).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..arrays import BoolArray, FloatArray, IntArray
from ..model.cell import Cell, feature_points
from ..model.instrument import Instrument
from ..model.kinematics import Configurations
from ..solve.bits import pack_rows
from ..solve.flow import Solution
from ..visibility.engine import Visibility
from .budget_floor import configuration_sphere_covariances, pair_noise, radius95_blocks, registration_terms
from .chain import Accuracy, build_chain
from .linearised import linearised
from .montecarlo import monte_carlo
from .network_plan import NetworkCache
from .registration import Registrations, chain_continued, chain_prefix_states, registrations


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
    #: (N, F) the pairs ever asked for (rows asked are subsets of its rows): a configuration's
    #: noise is computed once for every feature it covers; None: for the features asked
    coverage: BoolArray | None = None

    def __post_init__(self) -> None:
        pts, _, owner, _ = feature_points(self.cell)
        self.counts = np.bincount(owner, minlength=len(self.cell.features))
        self.starts = np.concatenate([[0], np.cumsum(self.counts)[:-1]]).astype(np.int64)
        self.mean = np.add.reduceat(pts, self.starts, axis=0) / self.counts[:, None] if len(pts) else pts

    def get(self, c: int, allowed_row: BoolArray) -> tuple[IntArray, FloatArray]:
        """(features allowed from c, their noise covariances (f, 3, 3))."""
        feats = np.flatnonzero(allowed_row)
        have = self.store.get(int(c))
        if self.coverage is not None:
            if have is None:
                every = np.flatnonzero(self.coverage[int(c)])
                have = self.store[int(c)] = (every, self._compute(int(c), every))
            return feats, have[1][np.searchsorted(have[0], feats)]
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
        return pair_noise(self.cell, self.inst, self.conf, np.full(pair.size, c), rows, first, counts)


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
              allowed: BoolArray, mask: BoolArray | None = None) -> tuple[IntArray, IntArray, FloatArray]:
    """Stations (P,) at configurations ``conf_of`` with transform covariances ``cov6`` (P, 6, 6)
    about ``centroid`` (P, 3): (station, feature, linearised U95 mm) of every pair allowed
    (and, with ``mask`` (F,), of those features only: ``allowed & mask[None]`` formed on the
    stations' rows alone), all at once (instrument noise from the cache + the registration
    term A Σ Aᵀ)."""
    uniq, inv = np.unique(np.asarray(conf_of, dtype=np.int64), return_inverse=True)
    asked = allowed[uniq] if mask is None else allowed[uniq] & mask[None]
    got = [cache.get(int(c), asked[u]) for u, c in enumerate(uniq)]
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
        reg = registration_terms(cache.mean[feats[rw]] - centroid[st], cov6, st)
        out[a0:a0 + U95_CHUNK] = radius95_blocks(noise[rw] + reg)
    return station, feats[rows], out


def assess(cell: Cell, inst: Instrument, conf: Configurations, spheres: BoolArray, order: IntArray,
           feature_station: IntArray, samples: int, seed: int,
           target: FloatArray | None = None) -> tuple[Accuracy, Accuracy]:
    """Linearised and Monte Carlo accuracy of the stations ``order`` (configuration indices)
    measuring every seen sphere and the features assigned to them. With ``target`` (F,),
    the Monte Carlo forms the errors of the features whose linearised u95 is within it only
    (a feature over it is not met whatever the Monte Carlo gives; its Monte Carlo figure is
    NaN): the figures it forms are those of the full run (:func:`~.montecarlo.monte_carlo`)."""
    chain = build_chain(cell, inst, conf.z_mm[order], conf.theta_deg[order],
                        [np.flatnonzero(spheres[c]) for c in order], feature_station)
    lin = linearised(chain)
    verify = None if target is None else np.asarray(lin.feature_u95_mm <= target, dtype=bool)
    return lin, monte_carlo(chain, samples, seed, features=verify)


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

    network: NetworkCache | None = None   # the network's per-configuration terms, on first use
    screen: Any = None         # the network completion's terms of every configuration, on first use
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
        new = np.array([c for c in uniq if int(c) not in self.readings], dtype=np.int64)
        if new.size:  # the configurations not seen yet, all at once
            sub = Configurations(self.conf.z_mm[new], self.conf.theta_deg[new], len(new), 1)
            covs = configuration_sphere_covariances(self.cell, self.inst, sub, self.vis.spheres[new])
            for i, c in enumerate(new):
                js = np.flatnonzero(self.vis.spheres[c])
                self.readings[int(c)] = (js, covs[i, js])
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
        (the cell's strategy, or ``strategy``; ``network`` from the stations' cached terms)."""
        reg = self.cell.registration
        if (strategy or reg.strategy) == "network":
            if self.network is None:
                cal = reg.calibration_mm(self.cell.sphere_names)
                self.network = NetworkCache(self.centres, self.padded, cal, len(self.conf))
            return self.network.registrations(orders)
        return registrations(self.centres, *self.padded(orders), strategy or reg.strategy,
                             reg.calibration_mm(self.cell.sphere_names), products=True)

    def prefix_states(self, order: IntArray) -> list[Any]:
        """The chain's states before each station of ``order`` and after its last."""
        js, cov = self.padded(np.asarray(order, dtype=np.int64)[None])
        return chain_prefix_states(self.centres, js, cov, self.cell.registration.calibration_mm(
            self.cell.sphere_names))

    def u95(self, orders: IntArray, allowed: BoolArray, base: FloatArray | None = None,
            first: IntArray | None = None, strategy: str | None = None,
            states: list[Any] | None = None, after: list[Any] | None = None,
            mask: BoolArray | None = None) -> FloatArray:
        """(B, m, F) linearised U95 (mm) of each feature if measured at station t of program b
        (instrument noise there + that station's registration); +inf where not allowed or the
        registration is ill-conditioned. Rows t < ``first[b]`` are a prefix shared with the
        program ``base`` (m', F) was computed for: a station's registration depends only on
        the stations before it, so they are copied, not recomputed; with that program's
        :meth:`prefix_states` (``chain``), neither are their registrations (the chain is
        propagated from the state the shared prefix leaves), and ``after`` (a list)
        receives the states after each station (:func:`~.registration.kept_prefix_states`).
        ``mask`` (F,): the features evaluated (``allowed & mask[None]``; the others +inf)."""
        b_n, m = orders.shape
        out = np.full((b_n, m, allowed.shape[1]), np.inf)
        start = np.zeros(b_n, dtype=np.int64) if first is None else np.asarray(first, dtype=np.int64)
        if base is not None:
            prefix = np.arange(m)[None, :] < start[:, None]
            bp, tp = np.nonzero(prefix)
            out[bp, tp] = base[tp]
        chain = (strategy or self.cell.registration.strategy) == "chain"
        if states is not None and first is not None and chain:
            regs = chain_continued(self.centres, states, start, *self.padded(orders), after=after)
        else:
            regs = self.registrations(orders, strategy)
        bi, ti = np.nonzero((np.arange(m)[None, :] >= start[:, None]) & ~regs.broken)
        st, f, u = _pair_u95(self.cache, orders[bi, ti], regs.cov6[bi, ti], regs.centroid[bi, ti], allowed,
                             mask)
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
#: the repair's effort over a whole budgeted plan, in (station, feature) pair evaluations
#: (screening and exact), as a multiple of the covered (configuration, feature) pairs
WORK_PER_PAIR = 4
