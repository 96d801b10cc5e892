"""Adaptive sampling of the configuration space (z, θ): fine where it pays, coarse elsewhere.

Starts from a coarse uniform grid and adds configurations in rounds, each followed by a
re-solve (station count only; the cycle time is optimised once, on the final set):

* **the ranges' ends** (the first round, alone; :func:`range_ends`): the track's ends at
  every θ of the coarse θ step / ``range_end_division``, and on a limited table the θ
  limits at every z of the coarse z step / that — stations gather at the ends, where the
  coarse grid's last row may stop short and a stencil reaches only from a centre near them;
* **station lines** (:func:`station_lines`): the turntable swept at each station's height,
  at the coarse θ step / ``station_line_division``, each height once;
* **stencil**: the 8 neighbours at half the local spacing of every chosen station, of
  every configuration that covers a *hard* feature (one that at most ``hard_count``
  chain-reachable configurations cover) but is not chain-reachable, and of every maximal
  configuration (no other sees a superset of its features and spheres) down to
  ``maximal_depth`` levels below the coarse step;
* **windows**: for every hard feature, configurations inside its visibility window,
  worked out per θ (finest θ step) as z-intervals from its points, normals, Δ, the range
  and elevation limits (:func:`lrplan.visibility.windows.feature_windows`: each test is a quadratic
  in z along the source's line, so the window at one θ is a union of intervals), and for
  every pair of stations inside the joint window of the features only those two cover
  (a configuration there could replace both); the candidates are then tested exactly
  (occlusion included) by :func:`lrplan.visibility.engine.compute_visibility`;
* **sphere boundaries**: where a configuration covering a hard feature (or a chosen
  station) and its neighbour at its spacing see different spheres, the midpoint — the
  3-sphere rule switches on between them.

Every configuration is inside the axes' ranges (clipped on a limited table, wrapped on a
continuous full-circle one) and no spacing goes below the declared finest resolution
(default 1 mm × 0.5°).

**The lattice bound** (:mod:`lrplan.sampling.lattice`): a lower bound on the station count over
the whole declared finest lattice, not only the configurations sampled — features that no
lattice configuration can see two of need a station each. From the analytic windows
always (cheap; weak where occlusion separates features), and, with ``certify``, from the
exact visibility of every lattice configuration where the windows of features no sampled
configuration sees together meet (tried when there are as many such features as
stations). The 3-sphere rule only adds constraints, so a bound on pure coverage stays
valid under it.

Rounds stop when

* the count equals the lattice bound (for programs reaching the features reached) and
  every unreached feature has no window on the lattice: no program over the finest
  lattice reaches more features, or the same with fewer stations — *proven minimal over
  the finest lattice* (checked after the coarse solve and after every re-solve; the stop
  is immediate), or
* nothing new can be generated (every refinement is at the finest resolution or already
  sampled), or
* ``patience`` rounds in a row lowered neither the unreached features nor the station
  count, with the count equal to the set-cover lower bound of the enlarged set. This one
  is a heuristic over the lattice: the lattice bound and the gap to it are reported
  (``adaptive_lattice_lower_bound``, ``adaptive_proven_over_lattice``), or
* the counted work is done: ``max_rounds`` rounds, or the configuration budget (12 × the
  coarse grid's configurations, at least 2,048, over all rounds).

No clock sizes a round: each re-solve runs to its own end (its effort is counted), and the
user's time limit is only the outer stop (checked between rounds; the re-solves get what
is left of it), so the same inputs give the same configurations on any machine.

A round none of whose new configurations is *maximal* (each one's (features, spheres)
pair is contained in an existing configuration's) provably leaves the optimum unchanged
(:func:`adds_new_combination`) and is not re-solved.

Visibility is computed once per configuration, exactly at its own (z, θ); nothing is
interpolated. Units: mm, degrees, seconds.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..arrays import BoolArray, FloatArray, IntArray
from ..model.cell import Cell, Sampling
from ..model.kinematics import Configurations, motion_of
from ..solve.feasibility import reachable_configurations
from ..solve.flow import TIME_LIMIT, Solution, solve
from ..solve.reduce import dominated_rows
from ..visibility.engine import Visibility, VisibilityEngine
from ..visibility.windows import WindowRuns, group_hull_runs, window_candidates, window_thetas
from .lattice import (
    Counterexamples,
    Lattice,
    LatticeBound,
    certify,
    finest_lattice,
    sampled_witnesses,
)

log = logging.getLogger(__name__)


# Where a configuration came from (AdaptiveResult.origin); a round takes its candidates in
# descending order of these codes (certificate first, stencil last) when the budget binds.
COARSE, STENCIL, STATION_LINE, WINDOW, SPHERE_BOUNDARY, RANGE_END, CERTIFICATE = 0, 1, 2, 3, 4, 5, 6
ORIGINS = {COARSE: "coarse grid", STENCIL: "stencil", WINDOW: "visibility window",
           SPHERE_BOUNDARY: "sphere boundary", CERTIFICATE: "lattice certificate", RANGE_END: "range ends",
           STATION_LINE: "station line"}
# Coordinates are compared after rounding to 0.001 mm / 0.001°.
_KEY_SCALE = 1000.0


@dataclass(frozen=True)
class AdaptiveOptions:
    """Knobs of adaptive sampling.

    finest_z_mm / finest_theta_deg: the declared finest resolution (no spacing below it).
    hard_count: a feature covered by at most this many chain-reachable configurations is
    hard (its window is searched). window_entries: θ samples of a hard feature's window
    tried on its first search (doubled on each later one, up to ``max_window_attempts``
    searches with 1, 2, 4, … z positions per θ). patience: non-improving rounds before
    stopping (see the module docstring). maximal_depth: a maximal configuration that
    is not a station is a stencil centre while its spacing on some axis is at least
    2^(1 − maximal_depth) of the coarse step (so its stencils go that many levels down; the
    stations' and the hard features' ones go to the finest resolution). certify: also try
    the exact lattice bound (:func:`lrplan.sampling.lattice.certify`; costs the exact visibility of
    the lattice configurations where the witnesses' windows meet — about 1.2 million on
    the industrial example), at most ``certify_attempts`` times.

    The rounds' work is counted, never timed: at most ``max_rounds`` rounds, and at most
    :meth:`configuration_budget` new configurations over all of them (a round that would
    pass it takes its candidates in the generators' order — certificate, sphere boundary,
    window, station line, stencil — up to the budget, and is the last).
    range_end_division / station_line_division: the ranges' ends and the station lines are
    sampled at the coarse step / this (rounded to the finest step; 0: not at all).
    """

    finest_z_mm: float = 1.0
    finest_theta_deg: float = 0.5
    hard_count: int = 3
    window_entries: int = 8
    max_window_attempts: int = 3
    patience: int = 3
    max_rounds: int = 12
    maximal_depth: int = 4
    certify: bool = False
    certify_attempts: int = 3
    configurations_per_coarse: float = 12.0
    min_configurations: int = 2048
    range_end_division: int = 8
    station_line_division: int = 8

    def configuration_budget(self, coarse: int) -> int:
        """The configurations the rounds may add over the ``coarse`` grid's: that many
        times ``configurations_per_coarse`` (16 would be as many as a grid at a quarter of
        its step on both axes), at least ``min_configurations``."""
        return max(int(self.min_configurations), int(np.ceil(self.configurations_per_coarse * coarse)))

    @classmethod
    def of(cls, sampling: Sampling, certify: bool = False) -> AdaptiveOptions:
        """The options a cell declares (its finest resolution), the rest default."""
        return cls(finest_z_mm=float(sampling.finest_z_mm), finest_theta_deg=float(sampling.finest_theta_deg),
                   certify=certify)


@dataclass
class RoundStats:
    """One round: configurations added by origin, the re-solve's result (``count_proven``:
    its station count proven minimal on the configurations so far, else it stopped at its
    share of the time limit with ``bound`` below), its time (s)."""

    round: int
    added: dict[str, int]
    configurations: int
    stations: int
    unreached: int
    bound: int
    new_combinations: int
    seconds: float
    lattice_bound: int = 0
    unreached_features: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    count_proven: bool = False


@dataclass
class AdaptiveResult:
    """The adaptive configuration set with its exact visibility.

    coarse: (N,) bool, the configuration is a node of the coarse grid; origin: (N,) uint8
    (COARSE, STENCIL, WINDOW, SPHERE_BOUNDARY); stop_reason: why the rounds ended.
    """

    configurations: Configurations
    visibility: Visibility
    coarse: BoolArray
    origin: NDArray[np.uint8]
    lattice: Lattice
    rounds: list[RoundStats] = field(default_factory=list)
    stop_reason: str = ""
    certified: LatticeBound | None = None  # the exact bound, when certify proved one
    certify_tries: int = 0  # exact certificates tried (each casts lattice configurations)
    configuration_budget: int = 0  # the configurations the rounds could add (AdaptiveOptions)

    def stats(self, final: Solution | None = None) -> dict[str, object]:
        """Typed stats; the lattice bound against ``final`` (the plan's solution on this set;
        default: the last round's)."""
        last = self.rounds[-1]
        n, unreached = ((final.n_stations, _unreached(final)) if final is not None
                        else (last.stations, last.unreached_features))
        bound = self.lattice.bound(unreached)
        exact = self.certified
        if exact is not None and exact.holds_for(unreached) and exact.stations > bound.stations:
            bound = exact
        return {"adaptive_rounds": len(self.rounds), "adaptive_stop": self.stop_reason,
                "adaptive_configurations": len(self.configurations),
                "adaptive_off_grid_configurations": int((~self.coarse).sum()),
                "adaptive_lattice": self.lattice.label,
                "adaptive_lattice_lower_bound": bound.stations,
                "adaptive_lattice_gap": n - bound.stations,
                "adaptive_proven_over_lattice": bound.proves(n, unreached),
                "adaptive_lattice_witnesses": [self.lattice.feature_names[k] for k in bound.witnesses],
                "adaptive_lattice_unreachable": len(bound.unseen),
                "adaptive_lattice_exact_configurations": bound.cast,
                "adaptive_lattice_certify_tries": self.certify_tries,
                "adaptive_configuration_budget": self.configuration_budget,
                # per round, labelled (no timings: outputs are deterministic)
                "adaptive_history": [{"round": r.round, "configurations": r.configurations,
                                      "stations": r.stations, "unreached": r.unreached,
                                      "set_cover_bound": r.bound, "count_proven": r.count_proven,
                                      "lattice_bound": r.lattice_bound} for r in self.rounds]}


# ---------------------------------------------------------------------------------------
# Ranges and keys


def _full_circle(cell: Cell) -> bool:
    tt = cell.turntable
    return tt.theta_max_deg - tt.theta_min_deg >= 360.0 - 1e-9


def in_ranges(cell: Cell, z_mm: FloatArray, theta_deg: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Configurations moved into the axes' ranges: z clipped to the track; θ wrapped onto
    [θ_min, θ_min + 360°) on a continuous full-circle table, else clipped to its range."""
    tt, tr = cell.turntable, cell.track
    z = np.clip(np.asarray(z_mm, dtype=np.float64), tr.z_min_mm, tr.z_max_mm)
    t = np.asarray(theta_deg, dtype=np.float64)
    if tt.continuous and _full_circle(cell):
        t = tt.theta_min_deg + np.mod(t - tt.theta_min_deg, 360.0)
        t = np.where(t >= tt.theta_min_deg + 360.0, tt.theta_min_deg, t)  # mod rounding at the top
    else:
        t = np.clip(t, tt.theta_min_deg, tt.theta_max_deg)
    return z, t


def on_lattice(cell: Cell, z_mm: FloatArray, theta_deg: FloatArray, finest_z_mm: float,
               finest_theta_deg: float) -> tuple[FloatArray, FloatArray]:
    """Configurations rounded to the finest lattice (z_min + i·finest_z, θ_min + j·finest_θ),
    then moved into the ranges (:func:`in_ranges`)."""
    z0, t0 = cell.track.z_min_mm, cell.turntable.theta_min_deg
    z = z0 + np.round((np.asarray(z_mm) - z0) / finest_z_mm) * finest_z_mm
    t = t0 + np.round((np.asarray(theta_deg) - t0) / finest_theta_deg) * finest_theta_deg
    return in_ranges(cell, z, t)


def _keys(z_mm: FloatArray, theta_deg: FloatArray) -> IntArray:
    """One int64 per configuration, equal for configurations within 0.001 mm and 0.001°."""
    zk = np.round(np.asarray(z_mm) * _KEY_SCALE).astype(np.int64)
    tk = np.round((np.asarray(theta_deg) + 1000.0) * _KEY_SCALE).astype(np.int64)
    return zk * (1 << 22) + tk


def _fresh(keys_old: IntArray, z: FloatArray, t: FloatArray) -> IntArray:
    """Indices of (z, t) not in ``keys_old`` and not repeated (first occurrence kept)."""
    k = _keys(z, t)
    _, first = np.unique(k, return_index=True)
    first = np.sort(first)
    return first[~np.isin(k[first], keys_old)]


# ---------------------------------------------------------------------------------------
# Refinement generators (pure functions of arrays)


def _line_step(coarse: float, division: int, finest: float) -> float:
    """``coarse`` / ``division`` rounded to a multiple of ``finest`` (at least ``finest``)."""
    return finest * max(1.0, float(np.round(coarse / division / finest)))


def range_ends(cell: Cell, coarse_step: tuple[float, float], division: int, finest_z_mm: float,
               finest_theta_deg: float) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """The ends of the axes' ranges sampled densely: the track's ends z_min and z_max at
    every θ of ``coarse θ step / division`` (rounded to the finest step), and on a limited
    table θ_min and θ_max at every z of ``coarse z step / division``.

    Stations gather at the ends of the ranges (the track's top sees down into the part,
    its bottom up under it), where the coarse grid's last row may stop short of z_max and a
    stencil reaches only at half its centre's spacing. These lines are 1-D, so cheap.
    Returns z, θ and their spacing (z, θ): the line's step along it, the coarse step across.
    Ranges are applied by the caller (:func:`on_lattice`).
    """
    tt, tr = cell.turntable, cell.track
    cz, ct = coarse_step
    step_t = _line_step(ct, division, finest_theta_deg)
    thetas = window_thetas(cell, step_t)
    z_ends = np.unique([tr.z_min_mm, tr.z_max_mm])
    z = np.repeat(z_ends, len(thetas))
    t = np.tile(thetas, len(z_ends))
    sz, st = np.full(len(z), cz), np.full(len(z), step_t)
    if not _full_circle(cell):
        step_z = _line_step(cz, division, finest_z_mm)
        n = int(np.floor((tr.z_max_mm - tr.z_min_mm) / step_z + 1e-9)) + 1
        zs = np.unique(np.append(tr.z_min_mm + step_z * np.arange(n), tr.z_max_mm))
        t_ends = np.unique([tt.theta_min_deg, tt.theta_max_deg])
        z = np.concatenate([z, np.tile(zs, len(t_ends))])
        t = np.concatenate([t, np.repeat(t_ends, len(zs))])
        sz = np.concatenate([sz, np.full(len(zs) * len(t_ends), step_z)])
        st = np.concatenate([st, np.full(len(zs) * len(t_ends), ct)])
    return z, t, sz, st


def stencil(z_mm: FloatArray, theta_deg: FloatArray, spacing_z_mm: FloatArray,
            spacing_theta_deg: FloatArray, finest_z_mm: float, finest_theta_deg: float
            ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """The 8 neighbours at half the local spacing (never below the finest resolution).

    Returns z, θ and the children's spacing (z, θ); parents already at the finest
    resolution on both axes have no children. Ranges are not applied here.
    """
    hz = np.maximum(0.5 * np.asarray(spacing_z_mm), finest_z_mm)
    ht = np.maximum(0.5 * np.asarray(spacing_theta_deg), finest_theta_deg)
    live = (np.asarray(spacing_z_mm) > finest_z_mm + 1e-9) | (np.asarray(spacing_theta_deg)
                                                              > finest_theta_deg + 1e-9)
    dz, dt = np.meshgrid([-1.0, 0.0, 1.0], [-1.0, 0.0, 1.0], indexing="ij")
    ring = (dz != 0) | (dt != 0)
    dz, dt = dz[ring], dt[ring]
    z = (np.asarray(z_mm)[live, None] + hz[live, None] * dz[None, :]).ravel()
    t = (np.asarray(theta_deg)[live, None] + ht[live, None] * dt[None, :]).ravel()
    return z, t, np.repeat(hz[live], len(dz)), np.repeat(ht[live], len(dt))


def sphere_boundary(cell: Cell, z_mm: FloatArray, theta_deg: FloatArray, spacing_z_mm: FloatArray,
                    spacing_theta_deg: FloatArray, spheres: BoolArray, focus: IntArray,
                    finest_z_mm: float, finest_theta_deg: float
                    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Midpoints between each focus configuration and its axis neighbours (at its spacing)
    that see a different set of spheres. Returns z, θ and their spacing (z, θ)."""
    keys = _keys(z_mm, theta_deg)
    order = np.argsort(keys)
    f = np.asarray(focus, dtype=np.int64)
    hz, ht = spacing_z_mm[f], spacing_theta_deg[f]
    steps = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    zn = (z_mm[f, None] + hz[:, None] * steps[None, :, 0]).ravel()
    tn = (theta_deg[f, None] + ht[:, None] * steps[None, :, 1]).ravel()
    zn, tn = on_lattice(cell, zn, tn, finest_z_mm, finest_theta_deg)
    kn = _keys(zn, tn)
    pos = np.clip(np.searchsorted(keys, kn, sorter=order), 0, max(0, len(keys) - 1))
    nb = order[pos] if len(keys) else np.zeros(0, dtype=np.int64)
    src = np.repeat(f, 4)
    found = (keys[nb] == kn) & (nb != src)
    differs = found & np.any(spheres[nb] != spheres[src], axis=1)
    along_z = np.tile(steps[:, 0] != 0, len(f))
    half = np.where(along_z, 0.5 * np.repeat(hz, 4), 0.5 * np.repeat(ht, 4))
    wide = half >= np.where(along_z, finest_z_mm, finest_theta_deg) - 1e-9
    sel = np.flatnonzero(differs & wide)
    s = src[sel]
    # the midpoint of the two (unwrapped) coordinates: parent + half step
    zm = z_mm[s] + np.where(along_z[sel], np.sign(zn[sel] - z_mm[s]) * half[sel], 0.0)
    step_t = (np.tile(steps[:, 1], len(f)))[sel]
    tm = theta_deg[s] + np.where(along_z[sel], 0.0, step_t * half[sel])
    sz = np.where(along_z[sel], np.maximum(half[sel], finest_z_mm), spacing_z_mm[s])
    st = np.where(along_z[sel], spacing_theta_deg[s], np.maximum(half[sel], finest_theta_deg))
    return zm, tm, sz, st


# ---------------------------------------------------------------------------------------
# Dominance: can the new configurations lower the optimum at all?


def adds_new_combination(old_rows: BoolArray, new_rows: BoolArray) -> BoolArray:
    """(n_new,) bool: new rows (features ∪ spheres) that are maximal in old ∪ new.

    If none is, every new configuration's pair (F, S) is contained in an existing one's,
    and replacing it keeps any program feasible and covering: the optimum over the
    enlarged set equals the old one. Identical rows count as old (old rows come first).
    """
    if len(new_rows) == 0:
        return np.zeros(0, dtype=bool)
    rows = np.concatenate([old_rows, new_rows]) if len(old_rows) else new_rows
    return ~dominated_rows(rows)[len(old_rows):]


def merge_visibility(a: Visibility, b: Visibility) -> Visibility:
    """The visibility of a's configurations followed by b's (both computed exactly)."""
    conf = Configurations(np.concatenate([a.configurations.z_mm, b.configurations.z_mm]),
                          np.concatenate([a.configurations.theta_deg, b.configurations.theta_deg]), 0, 0)
    stats: dict[str, float | int | str] = dict(a.stats)
    for key, value in b.stats.items():
        old = stats.get(key)
        if isinstance(value, int | float) and isinstance(old, int | float) and key not in (
                "features", "points", "spheres", "triangles", "triangles_rotating", "triangles_static",
                "rays_per_second", "scene_from_cache"):
            stats[key] = old + value
        else:
            stats.setdefault(key, value)
    return Visibility(conf, np.concatenate([a.coverage, b.coverage]), np.concatenate([a.spheres, b.spheres]),
                      np.concatenate([a.incidence_deg, b.incidence_deg]),
                      np.concatenate([a.feature_status, b.feature_status]),
                      np.concatenate([a.sphere_status, b.sphere_status]), stats)


# ---------------------------------------------------------------------------------------
# The rounds


@dataclass
class _Samples:
    """The configurations so far: coordinates, local spacing, origin, exact visibility,
    and what the window searches have done (features' windows are computed once)."""

    cell: Cell
    vis: Visibility
    spacing_z: FloatArray
    spacing_t: FloatArray
    origin: NDArray[np.uint8]
    maximal: BoolArray  # rows that no other row dominates
    runs: WindowRuns  # every feature's window on the finest θ samples (computed once)
    lattice: Lattice
    coarse_step: tuple[float, float]  # the coarse grid's step (mm, degrees)
    attempts: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))  # per feature
    merge_attempts: dict[tuple[int, int], int] = field(default_factory=dict)  # per station pair
    swept_heights: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))  # station lines
    ends_sampled: bool = False  # the ranges' ends (range_ends), proposed once, in the first round

    @property
    def z(self) -> FloatArray:
        return self.vis.configurations.z_mm

    @property
    def t(self) -> FloatArray:
        return self.vis.configurations.theta_deg

    def rows(self, vis: Visibility, idx: IntArray | None = None) -> BoolArray:
        """(features ∪ spheres) rows (of configurations ``idx``, default all); configurations
        seeing < N_s spheres are never stations."""
        cov, sph = (vis.coverage, vis.spheres) if idx is None else (vis.coverage[idx], vis.spheres[idx])
        rows = np.concatenate([cov, sph], axis=1)
        rows[sph.sum(axis=1) < self.cell.n_s] = False
        return rows

    def add(self, vis: Visibility, spacing_z: FloatArray, spacing_t: FloatArray,
            origin: NDArray[np.uint8]) -> int:
        """Append configurations; returns how many of them are maximal (new combinations).

        One dominance pass over the maximal rows so far and the new rows gives both: a row
        a strict superset dominates is dominated by a maximal one too (the top of its
        chain), so the maximal rows of that union are the maximal rows of all."""
        old = np.flatnonzero(self.maximal)
        new_rows = self.rows(vis)
        both = np.concatenate([self.rows(self.vis, old), new_rows])
        keep = ~dominated_rows(both) if len(both) else np.zeros(0, dtype=bool)
        self.maximal[:] = False
        self.maximal[old[keep[:len(old)]]] = True
        self.maximal = np.concatenate([self.maximal, keep[len(old):]])
        self.vis = merge_visibility(self.vis, vis)
        self.spacing_z = np.concatenate([self.spacing_z, spacing_z])
        self.spacing_t = np.concatenate([self.spacing_t, spacing_t])
        self.origin = np.concatenate([self.origin, origin])
        return int(keep[len(old):].sum())

    def windows_of(self, features: IntArray) -> WindowRuns:
        """The analytic windows of these features."""
        return self.runs.select(np.isin(self.runs.group, np.asarray(features, dtype=np.int64)))


def _hard_features(s: _Samples, hard_count: int) -> tuple[BoolArray, BoolArray]:
    """(hard features (F,), chain-reachable configurations (N,))."""
    reach = reachable_configurations(s.vis.spheres, s.cell.n_s)
    count = s.vis.coverage[reach].sum(axis=0)
    return count <= hard_count, reach


def _hard_window_candidates(s: _Samples, hard: BoolArray, opt: AdaptiveOptions
                            ) -> tuple[FloatArray, FloatArray]:
    """Configurations in the windows of the hard features not searched to the end yet."""
    search = np.flatnonzero(hard & (s.attempts < opt.max_window_attempts))
    z, t = window_candidates(s.windows_of(search), s.attempts, opt.window_entries,
                             s.cell.track.z_min_mm, opt.finest_z_mm)
    s.attempts[search] += 1
    return z, t


def _merge_candidates(s: _Samples, stations: IntArray, opt: AdaptiveOptions
                      ) -> tuple[FloatArray, FloatArray]:
    """Configurations that could replace two stations at once: in the joint window of the
    features only those two cover (each pair of stations, searched up to
    ``max_window_attempts`` times)."""
    st = np.sort(np.asarray(stations, dtype=np.int64))
    if len(st) < 2:
        return np.zeros(0), np.zeros(0)
    cov = s.vis.coverage[st]
    private = cov & (cov.sum(axis=0) == 1)[None, :]  # (m, F): features only station i covers
    i, j = np.triu_indices(len(st), k=1)
    pair_keys = [(int(st[a]), int(st[b])) for a, b in zip(i, j, strict=True)]
    tries = np.array([s.merge_attempts.get(k, 0) for k in pair_keys], dtype=np.int64)
    live = np.flatnonzero(tries < opt.max_window_attempts)
    if len(live) == 0:
        return np.zeros(0), np.zeros(0)
    groups = private[i[live]] | private[j[live]]  # (pairs, F)
    runs = group_hull_runs(s.lattice.hull, groups)
    z, t = window_candidates(runs, tries[live], opt.window_entries, s.cell.track.z_min_mm, opt.finest_z_mm)
    for k in live:
        s.merge_attempts[pair_keys[k]] = int(tries[k]) + 1
    return z, t


def station_lines(cell: Cell, heights_mm: FloatArray, coarse_theta_deg: float, division: int,
                  finest_theta_deg: float) -> tuple[FloatArray, FloatArray]:
    """The turntable swept at each height: every θ of ``coarse θ step / division`` (rounded
    to the finest step) from θ_min, at each z of ``heights_mm``. Returns z, θ.

    A station's height is one from which the radar looks into the part past the fixture and
    the frames; a minimal program's other stations often share it at another θ, beyond the
    reach of any stencil (on the family's door the 13-station program was found on the line
    of a 14-station program's station, 66° round the table from it). The lines share their
    θ samples, so a round's lines are cast as a few z on each of those θ."""
    thetas = window_thetas(cell, _line_step(coarse_theta_deg, division, finest_theta_deg))
    z = np.repeat(np.asarray(heights_mm, dtype=np.float64), len(thetas))
    return z, np.tile(thetas, len(heights_mm))


def _new_station_lines(s: _Samples, stations: IntArray, opt: AdaptiveOptions
                       ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """:func:`station_lines` at the stations' heights not swept yet (each height once).
    Spacing: a quarter of the coarse z step across the line, its θ step along it."""
    heights = np.unique(s.z[stations]) if opt.station_line_division > 0 else np.zeros(0)
    keys = np.round(heights * _KEY_SCALE).astype(np.int64)
    fresh = ~np.isin(keys, s.swept_heights)
    s.swept_heights = np.union1d(s.swept_heights, keys)
    cz, ct = s.coarse_step
    z, t = station_lines(s.cell, heights[fresh], ct, max(opt.station_line_division, 1), opt.finest_theta_deg)
    step_t = _line_step(ct, max(opt.station_line_division, 1), opt.finest_theta_deg)
    return z, t, np.full(len(z), max(opt.finest_z_mm, 0.25 * cz)), np.full(len(z), step_t)


def _range_end_round(s: _Samples, opt: AdaptiveOptions, found: tuple[FloatArray, FloatArray]
                     ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, NDArray[np.uint8]]:
    """The first round's configurations: what a refuted certificate ``found``, and the
    ranges' ends (:func:`range_ends`), not sampled yet."""
    cz, ct = s.coarse_step
    z, t, sz, st = range_ends(s.cell, s.coarse_step, opt.range_end_division, opt.finest_z_mm,
                              opt.finest_theta_deg) if opt.range_end_division > 0 else (np.zeros(0),) * 4
    n = len(found[0])
    z, t = on_lattice(s.cell, np.concatenate([found[0], z]), np.concatenate([found[1], t]), opt.finest_z_mm,
                      opt.finest_theta_deg)
    sz = np.concatenate([np.full(n, max(opt.finest_z_mm, 0.25 * cz)), sz])
    st = np.concatenate([np.full(n, max(opt.finest_theta_deg, 0.25 * ct)), st])
    origin = np.concatenate([np.full(n, CERTIFICATE, dtype=np.uint8), np.full(len(z) - n, RANGE_END,
                                                                               dtype=np.uint8)])
    new = _fresh(_keys(s.z, s.t), z, t)
    return z[new], t[new], sz[new], st[new], origin[new]


def _propose(s: _Samples, stations: IntArray, opt: AdaptiveOptions,
             found: tuple[FloatArray, FloatArray] = (np.zeros(0), np.zeros(0))
             ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, NDArray[np.uint8]]:
    """One round's new configurations (in range, not yet sampled): z, θ, spacing z/θ, origin;
    ``found``: lattice configurations refuted certificates found (each sees two witnesses)."""
    cell = s.cell
    if not s.ends_sampled:  # the first round: the ranges' ends alone
        s.ends_sampled = True
        first = _range_end_round(s, opt, found)
        if len(first[0]):
            return first
    stations = np.asarray(stations, dtype=np.int64)
    hard, reach = _hard_features(s, opt.hard_count)
    covers_hard = s.vis.coverage[:, hard].any(axis=1)
    cz, ct = s.coarse_step
    scale = 2.0 ** (1 - opt.maximal_depth) - 1e-9
    shallow = (s.spacing_z >= scale * cz) | (s.spacing_t >= scale * ct)
    centre = np.union1d(stations, np.flatnonzero((covers_hard & ~reach) | (s.maximal & shallow)))
    zs, ts, szs, sts = stencil(s.z[centre], s.t[centre], s.spacing_z[centre], s.spacing_t[centre],
                               opt.finest_z_mm, opt.finest_theta_deg)
    focus = np.union1d(stations, np.flatnonzero(covers_hard))
    zb, tb, szb, stb = sphere_boundary(cell, s.z, s.t, s.spacing_z, s.spacing_t, s.vis.spheres, focus,
                                       opt.finest_z_mm, opt.finest_theta_deg)
    # the refined centres go one level finer next time
    s.spacing_z[centre] = np.maximum(0.5 * s.spacing_z[centre], opt.finest_z_mm)
    s.spacing_t[centre] = np.maximum(0.5 * s.spacing_t[centre], opt.finest_theta_deg)
    zh, th = _hard_window_candidates(s, hard, opt)
    zm, tm = _merge_candidates(s, stations, opt)
    zl, tl, szl, stl = _new_station_lines(s, stations, opt)
    n_w = len(found[0]) + len(zh) + len(zm)  # certificate and window candidates: 1/4 coarse step
    szw = np.full(n_w, max(opt.finest_z_mm, 0.25 * cz))
    stw = np.full(n_w, max(opt.finest_theta_deg, 0.25 * ct))
    # a point several generators propose is credited to the first: certificate, boundary,
    # window, station line, stencil
    parts = [(found[0], found[1], szw[:len(found[0])], stw[:len(found[0])], CERTIFICATE),
             (zb, tb, szb, stb, SPHERE_BOUNDARY),
             (np.concatenate([zh, zm]), np.concatenate([th, tm]), szw[len(found[0]):], stw[len(found[0]):],
              WINDOW),
             (zl, tl, szl, stl, STATION_LINE),
             (zs, ts, szs, sts, STENCIL)]
    z, t, sz, st = (np.concatenate([part[k] for part in parts]) for k in range(4))
    origin = np.concatenate([np.full(len(part[0]), part[4], dtype=np.uint8) for part in parts])
    z, t = on_lattice(cell, z, t, opt.finest_z_mm, opt.finest_theta_deg)
    new = _fresh(_keys(s.z, s.t), z, t)
    return z[new], t[new], sz[new], st[new], origin[new]


def _count_solve(s: _Samples, method: str | None, limit: _Limit) -> Solution:
    """The fewest stations on the current set (no cycle-time search: that is done once).

    Only the maximal configurations are given to the solver: a dominated one can be
    replaced by one that dominates it in any program, so the optimum is the same.
    Returns the solution in the indices of all configurations. The solve runs to its own
    end (its effort is counted); only the user's time limit, what is left of it, stops it.
    """
    keep = np.flatnonzero(s.maximal)
    kwargs: dict[str, Any] = {"time_limit_s": limit.left(), "clock": limit.clock}
    if method:
        kwargs["method"] = method
    conf = s.vis.configurations.subset(keep)
    # a minimal program steers the refinement; the shortest cycle is searched once, at the end
    sol = solve(s.vis.coverage[keep], s.vis.spheres[keep], s.cell.n_s, motion_of(s.cell, conf),
                count_only=True, **kwargs)
    sol.stations = keep[sol.stations]
    return sol


@dataclass
class _Limit:
    """The user's time limit over the rounds (an outer safety stop, read from ``clock``:
    no round is sized by it)."""

    clock: Callable[[], float]
    end: float

    def left(self) -> float:
        return max(0.0, self.end - self.clock())

    def passed(self, sol: Solution) -> bool:
        return sol.status == TIME_LIMIT or self.left() <= 0.0


def coarse_spacing(cell: Cell, conf: Configurations) -> tuple[float, float]:
    """The grid's step on each axis (mm, degrees), from its distinct values (range if one)."""
    out = []
    for values, lo, hi in ((conf.z_mm, cell.track.z_min_mm, cell.track.z_max_mm),
                           (conf.theta_deg, cell.turntable.theta_min_deg, cell.turntable.theta_max_deg)):
        u = np.unique(values)
        out.append(float(np.min(np.diff(u))) if len(u) > 1 else max(hi - lo, 1e-9))
    return out[0], out[1]


Progress = Callable[[int, int], None]


def refine(cell: Cell, coarse: Configurations, *, options: AdaptiveOptions | None = None,
           method: str | None = None, time_limit_s: float = 300.0, engine: str | VisibilityEngine = "auto",
           progress: Progress | None = None, clock: Callable[[], float] = time.perf_counter
           ) -> AdaptiveResult:
    """Adaptive sampling from the ``coarse`` grid (see the module docstring).

    Returns the configuration set with its exact visibility; the caller solves it (with the
    cycle-time search) as it would a uniform grid. The rounds' work is counted
    (:class:`AdaptiveOptions`: rounds, configurations), so the same inputs give the same
    set on any machine; ``time_limit_s`` (read from ``clock``) is only the user's outer
    stop, checked between rounds and passed to each re-solve as what is left of it.
    ``progress(round, max_rounds)``. ``engine``: a ray engine's name, or a
    :class:`VisibilityEngine` of ``cell`` (every round casts with its scenes).
    """
    opt = options or AdaptiveOptions()
    limit = _Limit(clock, clock() + float(time_limit_s))
    t0 = time.perf_counter()
    eng = VisibilityEngine.of(cell, engine)
    runs, lattice = finest_lattice(cell, opt.finest_z_mm, opt.finest_theta_deg)
    hz, ht = coarse_spacing(cell, coarse)
    n, f = len(coarse), len(cell.features)
    vis = eng.compute(coarse)
    s = _Samples(cell, vis, np.full(n, hz), np.full(n, ht), np.full(n, COARSE, dtype=np.uint8),
                 np.zeros(n, dtype=bool), runs, lattice, (hz, ht), np.zeros(f, dtype=np.int64))
    s.maximal = ~dominated_rows(s.rows(vis))
    sol = _count_solve(s, method, limit)
    bounds = _Prover(lattice, opt, eng.engine)
    rounds = [_round_stats(0, {ORIGINS[COARSE]: n}, len(s.origin), sol, bounds, int(s.maximal.sum()), t0)]
    best = (len(sol.unreachable), sol.n_stations)
    budget = opt.configuration_budget(n)
    stale, reason = 0, f"{opt.max_rounds} rounds"
    for r in range(1, opt.max_rounds + 1):
        proof = bounds.proof(s, sol)
        if proof is not None:
            reason = lattice.proven_reason(proof)
            break
        if limit.passed(sol):
            reason = "time limit (the rounds stopped; the configurations so far are planned)"
            break
        t_round = time.perf_counter()
        z, t, sz, st, origin = _propose(s, sol.stations, opt, bounds.take_found())
        if len(z) == 0:
            reason = "finest resolution reached: nothing left to refine or search"
            break
        left = budget - (len(s.origin) - n)
        z, t, sz, st, origin = z[:left], t[:left], sz[:left], st[:left], origin[:left]
        fresh = s.add(eng.compute(Configurations(z, t, 0, 0)), sz, st, origin)
        added = {ORIGINS[k]: int((origin == k).sum()) for k in ORIGINS if k != COARSE}
        if fresh:  # else the optimum is provably unchanged: no re-solve
            sol = _count_solve(s, method, limit)
        score = (len(sol.unreachable), sol.n_stations)
        stale = 0 if score < best else stale + 1
        best = min(best, score)
        rounds.append(_round_stats(r, added, len(s.origin), sol, bounds, fresh, t_round))
        log.info("adaptive round %d: +%d configurations (%s), %d maximal new; %d stations, %d unreached, "
                 "bound %d, lattice bound %d", r, len(z), added, fresh, sol.n_stations, score[0],
                 sol.station_lower_bound, rounds[-1].lattice_bound)
        if progress:
            progress(r, opt.max_rounds)
        if score == (0, 1):
            reason = "one station reaches every feature: no program is shorter"
            break
        if stale >= opt.patience and sol.n_stations == sol.station_lower_bound:
            reason = _stale_reason(rounds[-stale:], lattice)
            break
        if len(s.origin) - n >= budget:
            reason = (f"configuration budget spent ({budget} configurations beyond the coarse grid's {n}: "
                      f"{opt.configurations_per_coarse:g} × it, at least {opt.min_configurations})")
            break
    else:
        proof = bounds.proof(s, sol)
        reason = reason if proof is None else lattice.proven_reason(proof)
    return AdaptiveResult(s.vis.configurations, s.vis, s.origin == COARSE, s.origin, lattice, rounds, reason,
                          bounds.certified, bounds.attempts, budget)


def _unreached(sol: Solution) -> IntArray:
    """The features the solution cannot cover, sorted indices."""
    return np.asarray(sorted(sol.unreachable), dtype=np.int64)


class _Prover:
    """The lattice bound per set of reached features (the window bound recomputed only when
    that set changes), and the exact one on request (``certify``)."""

    def __init__(self, lattice: Lattice, opt: AdaptiveOptions, engine: str) -> None:
        self.lattice, self.opt, self.engine = lattice, opt, engine
        self.key: bytes | None = None
        self.value: LatticeBound | None = None
        self.certified: LatticeBound | None = None
        self.attempts = 0
        n = lattice.graph.shape[0]
        self.seen_together = np.zeros((n, n), dtype=bool)  # witness pairs a certificate found
        self.found_z, self.found_t = np.zeros(0), np.zeros(0)  # where: next round's candidates

    def take_found(self) -> tuple[FloatArray, FloatArray]:
        """The configurations refuted certificates found (once)."""
        out = self.found_z, self.found_t
        self.found_z, self.found_t = np.zeros(0), np.zeros(0)
        return out

    def of(self, sol: Solution) -> LatticeBound:
        """The best bound known for programs reaching what ``sol`` reaches."""
        unreached = _unreached(sol)
        if self.value is None or self.key != unreached.tobytes():
            self.key, self.value = unreached.tobytes(), self.lattice.bound(unreached)
        exact = self.certified
        if exact is not None and exact.holds_for(unreached) and exact.stations > self.value.stations:
            return exact
        return self.value

    def proof(self, s: _Samples, sol: Solution) -> LatticeBound | None:
        """A bound that proves ``sol``'s count minimal over the lattice, or None."""
        unreached = _unreached(sol)
        bound = self.of(sol)
        if bound.proves(sol.n_stations, unreached):
            return bound
        if not self.opt.certify or self.attempts >= self.opt.certify_attempts or not bool(
                np.isin(unreached, bound.unseen).all()):
            return None
        rows = s.rows(s.vis, np.flatnonzero(s.maximal))[:, :len(s.cell.features)].astype(np.float32)
        covisible = (rows.T @ rows > 0) | self.seen_together  # stations see N_s spheres: rows() knows
        witnesses = sampled_witnesses(self.lattice, covisible, self.lattice.reached(unreached))
        if len(witnesses) < sol.n_stations:  # no proof possible with these samples
            return None
        self.attempts += 1
        exact = certify(s.cell, self.lattice, witnesses, self.engine)
        if isinstance(exact, Counterexamples):
            for u, v in exact.pairs:
                self.seen_together[u, v] = self.seen_together[v, u] = True
            self.found_z = np.concatenate([self.found_z, exact.z_mm])
            self.found_t = np.concatenate([self.found_t, exact.theta_deg])
            return None
        self.certified = exact
        return exact if exact.proves(sol.n_stations, unreached) else None


def _round_stats(r: int, added: dict[str, int], n: int, sol: Solution, bounds: _Prover, fresh: int,
                 t_start: float) -> RoundStats:
    return RoundStats(r, added, n, sol.n_stations, len(sol.unreachable), sol.station_lower_bound, fresh,
                      time.perf_counter() - t_start, bounds.of(sol).stations,
                      _unreached(sol), bool(sol.stations_proven))


def _stale_reason(last: list[RoundStats], lattice: Lattice) -> str:
    """Why the rounds stopped after ``last`` lowered nothing: what the bounds show."""
    none_new = sum(1 for r in last if r.new_combinations == 0)
    end = last[-1]
    return (f"{len(last)} rounds lowered neither the count nor the unreached features ({none_new} of them "
            "added no configuration outside the dominated ones); the count equals the set-cover bound of "
            f"every configuration tried; over the finest lattice ({lattice.label}) the bound is "
            f"{end.lattice_bound} (gap {end.stations - end.lattice_bound}): not proven minimal there")


# ---------------------------------------------------------------------------------------
# After the final solve


def recheck_stations(cell: Cell, vis: Visibility, stations: IntArray, engine: str | VisibilityEngine = "auto"
                     ) -> tuple[Visibility, int]:
    """Visibility recomputed at the stations alone, exactly at their own (z, θ) (``engine``
    as in :func:`refine`).

    Returns the visibility with those rows replaced by the fresh ones, and how many rows
    differed (0: the program stands as solved; else the caller re-solves).
    """
    idx = np.asarray(stations, dtype=np.int64)
    if len(idx) == 0:
        return vis, 0
    eng = VisibilityEngine.of(cell, engine)
    fresh = eng.compute(vis.configurations.subset(idx))
    differs = np.any(fresh.coverage != vis.coverage[idx], axis=1) | np.any(
        fresh.spheres != vis.spheres[idx], axis=1)
    if not differs.any():
        return vis, 0
    log.warning("adaptive: %d station(s) see differently when recomputed alone; re-solving",
                int(differs.sum()))
    out = Visibility(vis.configurations, vis.coverage.copy(), vis.spheres.copy(), vis.incidence_deg.copy(),
                     vis.feature_status.copy(), vis.sphere_status.copy(), dict(vis.stats))
    rows = idx[differs]
    for name in ("coverage", "spheres", "incidence_deg", "feature_status", "sphere_status"):
        getattr(out, name)[rows] = getattr(fresh, name)[differs]
    return out, int(differs.sum())
