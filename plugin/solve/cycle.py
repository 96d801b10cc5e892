"""The second objective: among the programs with the minimal station count m, the
shortest cycle time (travel + calibration + measuring), proven or with a valid bound.

Measuring time is the same for every program that covers the features to cover (each
is measured once: its points × time per point), so the search is over station sets X
of size m and their orders: cycle(X) = travel(X) + calibration(X) + measuring.

Lower bound, valid for every minimal program (``cycle_lower_bound_s``):

* calibration ≥ the optimum of min Σ_{i∈X} calibration_i over covering, N_s-feasible
  sets of size m (a HiGHS model with sphere-chain cuts, on the configurations that are
  not dominated with the *same* sphere set: replacing one by its dominator keeps the
  cover, the feasibility and the calibration);
* travel ≥ the axis sweeps forced by the features: a tour home → X → home reaches, for
  every feature, one configuration that sees it, so each axis sweeps at least from
  min(home, the nearest such position) to max(…) and back; a move takes the longer of
  its axis times. Also ≥ the round trip to the farthest feature's nearest station,
  ≥ an exact tour through one configuration for each of six remote features, and —
  while the gap is open, on ≤ 20,000 candidates — ≥ the shortest tour that obeys the
  N_s rule through up to 10 tracked features (:mod:`lrplan.solve.chainfloor`), on the
  candidates that can be a station of a minimal program (:mod:`lrplan.solve.coverrows`).

Upper bound: each candidate set is ordered exactly (Held-Karp, :mod:`lrplan.solve.sequence`),
then improved: for that order, each station may be replaced by a configuration that sees
every feature assigned to it and a superset of its spheres (so the order stays feasible
and covering); the best replacements are a shortest path through the layers of the
order (node cost = calibration). Order and replacements alternate until neither gains;
then (≤ ``MAX_SWAP_ROWS`` candidates) a station may be swapped for a row that sees the
features only it covers, the new set ordered exactly; all of it stops once the proven
bound is met. Once the N_s-rule tour bound has run (up to ``GUIDED_MAX_STATIONS``
stations, or ``GUIDED_LARGE_MAX_STATIONS`` while the gap is over ``GUIDED_LARGE_GAP``),
its shortest path guides one more candidate set or two
(:mod:`lrplan.solve.guided`: m stations of least calibration plus detour from that
path), improved the same way.

Small instances (≤ ``MAX_ENUM_ROWS`` configurations after pruning) are solved exactly:
every covering feasible set of size m, in order of a per-set lower bound, is ordered
until the bound of the next set reaches the best cycle. The phase ends when its work is
done or the bound is met, never after a share of the time limit; the time limit or
Ctrl-C stop it with the best program and the bound found so far.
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
from ..motion import GridTravel, Motion, pairwise_travel, theta_distance_deg
from .bits import bit_count, pack_rows, subset_or
from .chainfloor import (
    MAX_BLOCK_NODES,
    MAX_SPHERES,
    WORK_PER_NODE,
    Blocks,
    ChainFloor,
    chain_floor,
    work_limit,
)
from .chainfloor import MAX_NODES as MAX_CHAIN_NODES
from .coverrows import chain_rows, fewest_spheres, minimal_cover_rows
from .reduce import dominated_rows

log = logging.getLogger(__name__)


MAX_ENUM_ROWS = 16      # exact enumeration of the minimal sets up to 2^16 subsets
MAX_LAYER = 128         # replacement candidates per station (the nearest ones)
MAX_ROUNDS = 20         # order / replacement alternations per candidate set
MAX_SWAPS = 2           # rows tried (exactly re-ordered) per station in a re-ordered swap
# re-ordered swaps up to this many candidates (where the N_s-rule bound runs too): on the
# industrial cell (10,836) they would shorten the cycle by 0.34 % for ~0.3 s more solve
MAX_SWAP_ROWS = 2000
# the search's effort, counted in orders evaluated (a neighbourhood of the local search
# counts each of its orders): ≤ SEARCH_ORDERS_PER_M3 · m³ for m stations over the whole
# phase, a polish of one candidate set ≤ POLISH_ORDERS_PER_M3 · m³ of it (a few descents)
SEARCH_ORDERS_PER_M3 = 600
POLISH_ORDERS_PER_M3 = 30
SCREEN_EXACT_STATES = 12 << 12   # candidate sets of ≤ 12 stations are ordered exactly (Held-Karp)
# candidate sets along the tour bound's path (cycle._guided): up to GUIDED_MAX_STATIONS
# stations (Held-Karp's range, where the set it ends with is ordered exactly) always; up to
# GUIDED_LARGE_MAX_STATIONS only while the proven cycle gap is over GUIDED_LARGE_GAP: beyond
# Held-Karp's range each set costs a polish and the final one a full local search, 0.2-0.4 s
# on the family's 27-28-station nacelles for 1.5-2.5 s shorter cycles (gaps 0.35 and 0.92 %),
# where the 21-station rib bay of seed 2 goes 1365.75 -> 1340.25 s (gap 2.51 -> 0.65 %) and
# the 26-station nacelle of seed 0 1446.5 -> 1433.25 s (1.05 -> 0.14 %). The gap decides, a
# proven figure of the instance, never a clock. (Until 2026-12-22: 20 stations, no gap rule.)
GUIDED_MAX_STATIONS = 20
GUIDED_LARGE_MAX_STATIONS = 32
GUIDED_LARGE_GAP = 0.01
# the bound split by calibration runs a second tour bound, on fewer rows, with this many
# times the work of one (chainfloor.work_limit of its rows): on the fine rib bay 1 gives
# 136.725 s, 2 gives 138.825 s (the gap 2.05 % -> 1.88 %)
LEVEL_WORK_FACTOR = 2
_EPS = 1e-9


@dataclass
class Effort:
    """Work counted by the cycle search (orders evaluated), against its limit."""

    limit: int
    used: int = 0

    @classmethod
    def for_stations(cls, m: int) -> Effort:
        """The phase's effort for m stations: SEARCH_ORDERS_PER_M3 · m³ orders."""
        return cls(SEARCH_ORDERS_PER_M3 * max(1, m) ** 3)

    def spend(self, units: int) -> None:
        self.used += int(units)

    @property
    def left(self) -> int:
        return max(0, self.limit - self.used)

    @property
    def spent(self) -> bool:
        return self.used >= self.limit


class TimeUp(Exception):
    """The time limit passed inside a phase (the caller keeps what it has)."""


@dataclass
class Priced:
    """A station set in visiting order (original configuration indices), priced (s)."""

    stations: IntArray
    travel_s: float
    travel_lower_bound_s: float
    sequence_proven: bool
    calibration_s: float
    measuring_s: float

    @property
    def cycle_s(self) -> float:
        return self.travel_s + self.calibration_s + self.measuring_s


Orderer = Callable[..., Any]
Check = Callable[[], None]   # raises TimeUp (or KeyboardInterrupt) to stop the phase


@dataclass
class CycleResult:
    best: Priced
    lower_bound_s: float
    proven: bool
    stats: dict[str, Any] = field(default_factory=dict)
    timings_s: dict[str, float] = field(default_factory=dict)   # kept out of the stats


def price(stations: IntArray, spheres_rows: BoolArray, n_s: int, motion: Motion,
          orderer: Orderer, measuring_s: float, time_limit_s: float, upper_s: float = np.inf) -> Priced:
    """Order stations (original indices; ``spheres_rows`` their sphere rows), price them.
    ``upper_s``: the travel (s) of a feasible order of them known already, a hint for
    the orderer (the same order, less work: :func:`lrplan.solve.sequence.held_karp`)."""
    from ..errors import SolverError

    st = np.asarray(stations, dtype=np.int64)
    calib = float(np.asarray(spheres_rows, dtype=bool).sum()) * motion.time_per_sphere_s
    if st.size == 0:
        return Priced(st, 0.0, 0.0, True, 0.0, measuring_s)
    hint = {"upper_s": upper_s} if np.isfinite(upper_s) else {}
    tour = orderer(spheres_rows, motion.travel(st), n_s, time_limit_s=time_limit_s, **hint)
    if tour is None:
        raise SolverError("internal: a feasible station set has no order under the N_s rule",
                          hint="please report this with the cell")
    return Priced(st[np.asarray(tour.order, dtype=np.int64)], float(tour.travel_s),
                  float(tour.lower_bound_s), bool(tour.proven), calib, measuring_s)


def polish_price(stations: IntArray, spheres_rows: BoolArray, n_s: int, motion: Motion,
                 measuring_s: float) -> Priced | None:
    """Stations (original indices) priced as the cycle search prices a candidate set
    (:func:`_screen`): an exact order up to 12 stations, else a feasible order (the
    paper's Algorithm 2 rounds) polished by one bounded descent (POLISH_ORDERS_PER_M3 · m³
    orders). Not proven shortest beyond 12 stations: the search orders its best set
    fully at the end, so a set it replaces is never ordered twice. None when the set
    has no order under the N_s rule."""
    from .feasibility import feasible_order
    from .sequence import held_karp_states, order_stations, search

    st = np.asarray(stations, dtype=np.int64)
    sp = np.asarray(spheres_rows, dtype=bool)
    m = st.size
    calib = float(sp.sum()) * motion.time_per_sphere_s
    if held_karp_states(m) <= SCREEN_EXACT_STATES:
        tour = order_stations(sp, motion.travel(st), n_s, max_states=SCREEN_EXACT_STATES)
        if tour is None:
            return None
        return Priced(st[np.asarray(tour.order, dtype=np.int64)], float(tour.travel_s),
                      float(tour.lower_bound_s), bool(tour.proven), calib, measuring_s)
    start = feasible_order(sp, n_s)
    if start is None:
        return None
    found, _ = search(sp[start], motion.travel(st[start]), n_s, max_orders=POLISH_ORDERS_PER_M3 * m ** 3,
                      start=np.arange(m, dtype=np.int64), kicks=False)
    if found is None:
        return None
    order = np.asarray(start, dtype=np.int64)[found[0]]
    return Priced(st[order], float(found[1]), 0.0, False, calib, measuring_s)


# --------------------------------------------------------------------------- bounds

def travel_floor_s(cov: BoolArray, z_mm: FloatArray, theta_deg: FloatArray,
                   motion: Motion) -> float:
    """A lower bound (s) on the travel of any program covering every column of ``cov``.

    ``cov`` (n, F): the candidate configurations (positions ``z_mm``, ``theta_deg``) and
    the features to cover. Axis sweeps forced by the features, and the round trip to
    the feature whose nearest configuration is farthest (see the module text).
    """
    if cov.shape[1] == 0 or cov.shape[0] == 0:
        return 0.0
    bounds = [0.0]
    axes = [(z_mm, motion.home_z_mm, motion.speed_mm_s)]
    if not motion.continuous:
        axes.append((theta_deg, motion.home_theta_deg, motion.speed_deg_s))
    for pos, home, speed in axes:
        up = np.maximum(np.asarray(pos, dtype=np.float64), home)
        down = np.minimum(np.asarray(pos, dtype=np.float64), home)
        hi = float(_nearest_value(cov, up).max())
        lo = -float(_nearest_value(cov, -down).max())      # per column the highest, then least
        bounds.append(2.0 * (hi - lo) / speed)
    rt = round_trip_s(z_mm, theta_deg, motion)
    bounds.append(float(_nearest_value(cov, rt).max()))
    return max(bounds)


def _nearest_value(cov: BoolArray, value: FloatArray) -> FloatArray:
    """(F,): per column of ``cov`` (n, F), the least ``value`` (n,) of a row that sees it
    (every column seen by some row): the first seeing row in order of value (bool argmax)."""
    order = np.argsort(value, kind="stable")
    return np.asarray(value[order][np.argmax(cov[order], axis=0)], dtype=np.float64)


def _grouped(r: _Rows, max_nodes: int) -> tuple[FloatArray, FloatArray, FloatArray, IntArray]:
    """Positions for the tour bound: the rows, or (beyond ``max_nodes``) groups of rows at
    one θ and within one z bin, with the bin half-width (mm) that keeps distances below
    the true ones. Returns (z, θ, half-width per node, group of each row)."""
    if r.z.size <= max_nodes:
        return r.z, r.theta, np.zeros(r.z.size), np.arange(r.z.size, dtype=np.int64)
    span = float(r.z.max() - r.z.min()) or 1.0
    thetas, theta_of = np.unique(np.round(r.theta, 9), return_inverse=True)
    bins = max(1, max_nodes // max(1, thetas.size))
    width = span / bins
    zbin = np.minimum(((r.z - r.z.min()) / width).astype(np.int64), bins - 1)
    keys, group = np.unique(theta_of.reshape(-1) * bins + zbin, return_inverse=True)  # by (θ, bin)
    group = group.reshape(-1).astype(np.int64)
    zc = r.z.min() + (keys % bins + 0.5) * width
    return zc, thetas[keys // bins], np.full(keys.size, 0.5 * width), group


def _group_or(words: NDArray[np.uint64], group: IntArray, n_groups: int, n_bits: int) -> BoolArray:
    """(n_groups, n_bits) bool: the OR of the bit-packed rows of each group (all non-empty)."""
    order = np.argsort(group, kind="stable")
    starts = np.flatnonzero(np.r_[True, np.diff(group[order]) != 0])
    per = np.bitwise_or.reduceat(words[order], starts, axis=0)
    out = np.zeros((n_groups, n_bits), dtype=bool)
    out[group[order[starts]]] = np.unpackbits(per.view(np.uint8), axis=1, bitorder="little",
                                              count=n_bits).astype(bool)
    return out


def tour_floor_s(r: _Rows, k: int = 6, max_nodes: int = 400) -> float:
    """A lower bound (s) on the travel of any covering program: the shortest tour from
    home that visits, for each of k chosen features, one configuration seeing it.

    Exact over subsets of the k features (a DP over 2^k × nodes, min-plus on a distance
    matrix); beyond ``max_nodes`` configurations they are grouped (same θ, one z bin) and
    a group counts as seeing what any member sees, at the shortest distance any members
    have: both only lower the tour, so the bound stays valid for the real one.
    """
    mo = r.motion
    if r.cov.shape[1] == 0 or r.z.size == 0:
        return 0.0
    z, th, half, group = _grouped(r, max_nodes)
    n = z.size
    member = _group_or(r.cov_words, group, n, r.cov.shape[1])
    hz = np.concatenate([[mo.home_z_mm], z])
    ht = np.concatenate([[mo.home_theta_deg], th])
    hh = np.concatenate([[0.0], half])
    dz = np.maximum(np.abs(hz[:, None] - hz[None, :]) - hh[:, None] - hh[None, :], 0.0)
    dt = theta_distance_deg(ht[:, None], ht[None, :], mo.continuous)
    d = np.maximum(dt / mo.speed_deg_s, dz / mo.speed_mm_s)          # (n+1, n+1), 0 = home
    # the k features: the most remote first, then each farthest from those chosen
    remote = np.where(member, d[0, 1:][:, None], np.inf).min(axis=0)
    chosen = [int(np.argmax(remote))]
    near = np.full(n, np.inf)
    for _ in range(min(k, member.shape[1]) - 1):
        near = np.minimum(near, np.where(member[:, chosen[-1]][None, :], d[1:, 1:], np.inf).min(axis=1))
        score = np.where(member, near[:, None], np.inf).min(axis=0)
        score[chosen] = -np.inf
        chosen.append(int(np.argmax(score)))
    kk = len(chosen)
    mask = (member[:, chosen].astype(np.int64) << np.arange(kk)).sum(axis=1)  # (n,)
    full = (1 << kk) - 1
    phi = np.full((1 << kk, n), np.inf)
    phi[mask, np.arange(n)] = np.minimum(phi[mask, np.arange(n)], d[0, 1:])
    inner = d[1:, 1:]
    for cover in range(1, full):          # subsets in increasing order: successors are larger
        row = phi[cover]
        alive = np.isfinite(row)
        if not alive.any():
            continue
        reach = (row[alive][:, None] + inner[alive]).min(axis=0)        # (n,) arrive at w
        nxt = cover | mask
        w = np.flatnonzero(nxt != cover)       # one (subset, node) cell per node w: no .at
        phi[nxt[w], w] = np.minimum(phi[nxt[w], w], reach[w])
    return float(np.min(phi[full] + d[1:, 0]))


def round_trip_s(z_mm: FloatArray, theta_deg: FloatArray, motion: Motion) -> FloatArray:
    """d(h, c) + d(c, h) (s) for each configuration (no N × N matrix)."""
    dt = theta_distance_deg(np.asarray(theta_deg), np.full(len(theta_deg), motion.home_theta_deg),
                            motion.continuous)
    dz = np.abs(np.asarray(z_mm, dtype=np.float64) - motion.home_z_mm)
    return np.asarray(2.0 * np.maximum(dt / motion.speed_deg_s, dz / motion.speed_mm_s),
                      dtype=np.float64)


def calibration_floor(cov: BoolArray, sph: BoolArray, n_s: int, m: int, per_sphere_s: float,
                      time_limit_s: float) -> tuple[float, IntArray | None, dict[str, Any]]:
    """min Σ calibration over covering N_s-feasible sets of size m: (bound s, a set, stats).

    The set (rows of ``cov``) is None when the model found none in time; the bound is
    then the model's proven dual bound (0 when it has none). With few minimal sphere
    chains (:mod:`lrplan.solve.methods.spines`) one weighted set cover per chain
    (:func:`_spine_calibration`), else the chain-cut MIP.
    """
    from .methods.chains import ChainModel, solve_chains

    if per_sphere_s <= 0.0:
        return 0.0, None, {"calibration_model": "no calibration time"}
    # dominated with the same sphere set: same calibration, fewer features
    keep = ~dominated_rows(np.concatenate([cov, sph, ~sph], axis=1))
    rows = np.flatnonzero(keep)
    c, s = cov[rows], sph[rows]
    by_spine = _spine_calibration(c, s, n_s, m, time_limit_s)
    if by_spine is not None:
        spheres, sol, st = by_spine
        stats = {"calibration_model": st.pop("status"), "calibration_model_rows": int(rows.size), **st}
        return spheres * per_sphere_s, (None if sol is None else rows[sol]), stats
    calib = s.sum(axis=1) * per_sphere_s
    model = ChainModel(c, s, n_s, station_cost=calib, n_stations=m)
    status, sol, bound, st = solve_chains(c, s, n_s, time_limit_s=time_limit_s, model=model)
    if status == "interrupted":
        raise KeyboardInterrupt
    stats = {"calibration_model": status, "calibration_model_rows": int(rows.size), **st}
    lower = float(bound) if np.isfinite(bound) else 0.0
    if status == "optimal" and sol is not None:
        lower = float(calib[sol].sum())
    return max(0.0, lower), (None if sol is None else rows[sol]), stats


CALIBRATION_NODES_PER_ROW = 10     # branch-and-bound nodes per allowed row, per union's MIP
CALIBRATION_MIN_NODES = 200
CALIBRATION_MAX_SPINES = 64        # more minimal spines: the chain-cut MIP


def _spine_calibration(c: BoolArray, s: BoolArray, n_s: int, m: int, time_limit_s: float
                       ) -> tuple[int, IntArray | None, dict[str, Any]] | None:
    """The least number of spheres measured by a covering N_s-feasible set of at most m
    rows: (spheres, a set of exactly m rows or None, stats), or None when the minimal
    spines are more than CALIBRATION_MAX_SPINES (the chain-cut MIP then).

    A feasible set holds every type of one minimal spine P and otherwise only rows with
    ≥ N_s spheres inside U(P), and every such set is feasible (the spines module's text):
    so the least is, over the unions U of the covering spines, a set cover of the rows
    inside U weighted by the spheres each row sees, with Σ x ≤ m and one spine of union U
    chosen (a binary u_P each, Σ u_P = 1) whose types it must hold (:func:`_union_cover`).
    "At most m" relaxes "exactly m" (the bound stays valid, and equals it when m is the
    least feasible count); it also keeps the dominance pruning exact (a dominated row's
    stand-in may already be in the set). Each MIP is solved to within less than one sphere
    (so its bound, rounded up, is its optimum) with at most CALIBRATION_NODES_PER_ROW
    nodes per allowed row (at least CALIBRATION_MIN_NODES); one stopped there, or by the
    time limit, gives its proven dual bound instead, so the floor stays valid.
    """
    from .methods import Deadline, spines

    found = spines.covering_spines(c, s, n_s)
    if found is None or len(found[0]) > CALIBRATION_MAX_SPINES:
        return None
    sp, type_of, masks = found
    deadline = Deadline(time_limit_s)
    weight = s.sum(axis=1)
    usable = weight >= n_s
    groups: dict[int, list[tuple[int, ...]]] = {}
    for p in sp:
        groups.setdefault(p.union, []).append(p.types)
    stats: dict[str, Any] = {"spines": len(sp), "spine_unions": len(groups), "mip_nodes": 0,
                             "node_limited": 0}
    proved: list[int] = []
    best: tuple[int, IntArray] | None = None
    for union in sorted(groups):
        allowed = np.flatnonzero(usable & ((masks[type_of] & ~np.int64(union)) == 0))
        res = _union_cover(c, weight, type_of, allowed, groups[union], m, deadline.left())
        stats["mip_nodes"] += res.nodes
        if res.status == "interrupted":
            raise KeyboardInterrupt
        if res.status == "infeasible":
            continue
        stats["node_limited"] += int(res.status != "optimal")
        lower = max(0, int(np.ceil(res.bound - 1e-6))) if np.isfinite(res.bound) else 0
        proved.append(lower)
        if res.x is not None and res.status == "optimal" and (best is None or lower < best[0]):
            best = (lower, allowed[res.x[:allowed.size] > 0.5].astype(np.int64))
    stats["status"] = "optimal" if stats["node_limited"] == 0 else "node_limit"
    floor = min(proved) if proved else 0
    chosen = best[1] if best is not None and best[0] == floor and best[1].size == m else None
    return floor, (None if chosen is None else np.sort(chosen)), stats


def _union_cover(c: BoolArray, weight: IntArray, type_of: IntArray, allowed: IntArray,
                 spine_types: list[tuple[int, ...]], m: int, time_limit_s: float) -> Any:
    """min Σ weight x over the ``allowed`` rows: cover every feature, Σ x ≤ m, one spine
    chosen (u_P, Σ u = 1) and ≥ 1 row of each type τ of the chosen one
    (Σ_{i of τ} x_i ≥ Σ_{P ∋ τ} u_P): a HiGHS MIP within less than one unit, node-limited."""
    from .mip import INF, Mip

    n, q = allowed.size, len(spine_types)
    mip = Mip(np.concatenate([weight[allowed].astype(np.float64), np.zeros(q)]), np.zeros(n + q),
              np.ones(n + q), np.ones(n + q, dtype=bool))
    mip.add_bool_rows(np.ascontiguousarray(c[allowed].T), 1.0, INF)
    types = np.array(sorted({t for p in spine_types for t in p}), dtype=np.int64)
    has = type_of[allowed][None, :] == types[:, None]                         # (T, n)
    holds = np.array([[t in p for p in spine_types] for t in types.tolist()])  # (T, q), few
    mip.add_rows(np.zeros(types.size), np.full(types.size, INF), *_signed_csr(has, holds, n))
    mip.add_triplets(np.zeros(q, dtype=np.int64), n + np.arange(q), np.ones(q), 1, 1.0, 1.0)
    mip.add_triplets(np.zeros(n, dtype=np.int64), np.arange(n), np.ones(n), 1, -INF, float(m))
    mip.h.setOptionValue("mip_abs_gap", 1.0 - 1e-6)
    mip.h.setOptionValue("mip_max_nodes", max(CALIBRATION_MIN_NODES, CALIBRATION_NODES_PER_ROW * n))
    return mip.solve(time_limit_s)


def _signed_csr(plus: BoolArray, minus: BoolArray, offset: int
                ) -> tuple[NDArray[np.int32], NDArray[np.int32], FloatArray]:
    """CSR rows Σ_{plus} x_j − Σ_{minus} x_{offset+j} (each row: its plus then minus columns)."""
    from .mip import csr

    pr, pc = np.nonzero(plus)
    mr, mc = np.nonzero(minus)
    return csr(np.concatenate([pr, mr]), np.concatenate([pc, mc + offset]),
               np.concatenate([np.ones(pr.size), -np.ones(mr.size)]), plus.shape[0])


# --------------------------------------------------------------------------- improvement

@dataclass
class _Rows:
    """The candidate configurations of the cycle search (pruned rows), with positions."""

    cov: BoolArray          # (n, F) features to cover (implied ones dropped)
    sph: BoolArray          # (n, S)
    conf: IntArray          # (n,) original configuration index
    motion: Motion

    def __post_init__(self) -> None:
        self.cov_words = pack_rows(self.cov)
        self.sph_words = pack_rows(self.sph)
        self.calib = self.sph.sum(axis=1) * self.motion.time_per_sphere_s
        self.z = self.motion.z_mm[self.conf]
        self.theta = self.motion.theta_deg[self.conf]
        mo = self.motion
        self._travel = GridTravel(self.z, self.theta, speed_mm_s=mo.speed_mm_s,
                                  speed_deg_s=mo.speed_deg_s, continuous=mo.continuous)

    def rows_of(self, conf: IntArray) -> IntArray:
        """Rows of the original configurations ``conf`` (each one of ``self.conf``)."""
        sorter = np.argsort(self.conf, kind="stable")
        at = sorter[np.searchsorted(self.conf, conf, sorter=sorter)]
        if not np.array_equal(self.conf[at], conf):
            raise ValueError("rows_of: a configuration is not among the candidate rows")
        return at.astype(np.int64)

    def dist(self, a: IntArray, b: IntArray) -> FloatArray:
        """(|a|, |b|) travel (s) between rows (by lookup on a grid: the same floats)."""
        return self._travel(np.asarray(a, dtype=np.intp), np.asarray(b, dtype=np.intp))

    def floor_inputs(self, rows: IntArray) -> tuple[BoolArray, IntArray, FloatArray | Blocks, FloatArray]:
        """What :func:`~lrplan.solve.chainfloor.chain_floor` takes for ``rows``: their coverage,
        sphere masks, travel (an n × n matrix up to ``MAX_CHAIN_NODES`` rows, beyond that a
        block at a time: no n × n matrix) and travel from home."""
        d: FloatArray | Blocks = self.dist(rows, rows) if rows.size <= MAX_CHAIN_NODES else \
            (lambda a, b: self.dist(rows[a], rows[b]))
        return self.cov[rows], self.sph_words[rows, 0].astype(np.int64), d, self.home_dist(rows)

    def home_dist(self, a: IntArray) -> FloatArray:
        mo = self.motion
        return pairwise_travel(np.array([mo.home_z_mm]), np.array([mo.home_theta_deg]),
                               self.z[a], self.theta[a], speed_mm_s=mo.speed_mm_s,
                               speed_deg_s=mo.speed_deg_s, continuous=mo.continuous)[0]


def _replacements(r: _Rows, order: IntArray) -> list[IntArray]:
    """Per position of the order: rows that may replace its station (nearest first).

    Each feature is assigned to the first station of the order that sees it; a row j may
    replace station t when it sees every feature assigned to t and every sphere t sees.
    """
    ok_all = _contains(r.cov_words, pack_rows(_assigned(r, order))) & \
        _contains(r.sph_words, r.sph_words[order])                     # (m, n)
    out = []
    for t, st in enumerate(order):     # m ≤ a few dozen: vectorised over all rows inside
        cand = np.flatnonzero(ok_all[t])
        d = r.dist(np.array([st]), cand)[0]
        near = cand[np.argsort(d, kind="stable")[:MAX_LAYER]]
        out.append(near if st in near else np.concatenate([[st], near[:-1]]))
    return out


def _best_replacements(r: _Rows, layers: list[IntArray]) -> tuple[IntArray, float]:
    """Shortest home → one row per layer (in order) → home, node cost = calibration (s)."""
    cost = r.home_dist(layers[0]) + r.calib[layers[0]]
    back: list[IntArray] = []
    for a, b in zip(layers[:-1], layers[1:], strict=True):
        step = cost[:, None] + r.dist(a, b)
        arg = np.argmin(step, axis=0)
        back.append(arg)
        cost = step[arg, np.arange(b.size)] + r.calib[b]
    total = cost + r.home_dist(layers[-1])
    k = int(np.argmin(total))
    pick = [k]
    for arg in reversed(back):
        pick.append(int(arg[pick[-1]]))
    pick.reverse()
    chosen = np.array([layers[t][p] for t, p in enumerate(pick)], dtype=np.int64)
    return chosen, float(total[k])


def _contains(words: NDArray[np.uint64], need: NDArray[np.uint64]) -> BoolArray:
    """(k, n) bool: row j of ``words`` (n, W) contains need[t] (k, W), bit-packed."""
    ok = np.ones((need.shape[0], words.shape[0]), dtype=bool)
    for w in range(words.shape[1]):       # W words: a few; (k, n) at once each
        ok &= (need[:, w, None] & ~words[None, :, w]) == 0
    return ok


def _assigned(r: _Rows, order: IntArray) -> BoolArray:
    """(m, F): each feature assigned to the first station of the order that sees it."""
    cov = r.cov[order]
    first = np.argmax(cov, axis=0)
    assigned = np.zeros_like(cov)
    cols = np.arange(cov.shape[1])
    assigned[first, cols] = cov[first, cols]
    return assigned


def _path_dist(r: _Rows, nodes: IntArray, cand: IntArray) -> FloatArray:
    """(len(nodes), len(cand)) travel (s) from path nodes (−1 = home) to candidate rows."""
    out = np.empty((nodes.size, cand.size))
    home = nodes < 0
    if home.any():
        out[home] = r.home_dist(cand)[None, :]
    if (~home).any():
        out[~home] = r.dist(nodes[~home], cand)
    return out


def _best_move(r: _Rows, order: IntArray, n_s: int) -> tuple[IntArray, float] | None:
    """The best single move: take a station out and put in any row (any spheres) that sees
    the features assigned to it, at any position, keeping the N_s rule; the gain (s) in
    travel + calibration, or None when no move gains. Vectorised over rows × positions."""
    from .sequence import insertions_feasible

    m = order.size
    sees = _contains(r.cov_words, pack_rows(_assigned(r, order)))     # (m, n)
    # node k: 0 = home, k = order[k − 1]; travel from every node to every row, once
    to_rows = _path_dist(r, np.concatenate([[-1], order]), np.arange(r.z.size))   # (m+1, n)
    nodes_d = np.concatenate([np.concatenate([[0.0], to_rows[0, order]])[:, None],
                              to_rows[:, order]], axis=1)                        # (m+1, m+1)
    path = np.concatenate([[0], np.arange(1, m + 1), [0]])
    legs = nodes_d[path[:-1], path[1:]]
    total = float(legs.sum())
    best: tuple[float, IntArray] | None = None
    for t in range(m):      # each station taken out; every row and position at once
        ok = sees[t].copy()
        ok[order] = False
        cand = np.flatnonzero(ok)
        if cand.size == 0:
            continue
        rest = np.delete(order, t)
        nodes = np.delete(path, t + 1)                                        # home, rest, home
        base = total - legs[t] - legs[t + 1] + nodes_d[path[t], path[t + 2]]  # travel without t
        d = to_rows[:, cand][nodes]                                           # (m+1, C)
        insert = d[:-1] + d[1:] - nodes_d[nodes[:-1], nodes[1:]][:, None]     # (m, C)
        gain = total + r.calib[order[t]] - (base + insert + r.calib[cand][None, :])
        # the move of largest gain that keeps the rule (ties: the first in (position, row)
        # order); the rule for every position and row at once, no order built
        ok = (gain > _EPS * max(1.0, total)) & \
            insertions_feasible(r.sph_words[rest], r.sph_words[cand], n_s)
        if best is not None:             # only a larger gain replaces the best move so far
            ok &= gain > best[0]
        pos, c = np.nonzero(ok)
        if pos.size == 0:
            continue
        k = int(np.argmax(gain[pos, c]))
        p = int(pos[k])
        j = int(cand[c[k]])
        best = (float(gain[p, c[k]]), np.concatenate([rest[:p], [j], rest[p:]]).astype(np.int64))
    return None if best is None else (best[1], best[0])


def _screen(r: _Rows, rows: IntArray, n_s: int, measuring_s: float, effort: Effort
            ) -> tuple[Priced, IntArray] | None:
    """A candidate set priced by a polish of its order (``rows`` in a tentative order; an
    infeasible one is rebuilt): one bounded descent of the constrained local search, its
    orders charged to ``effort`` — or, up to 12 stations (``SCREEN_EXACT_STATES``), by
    Held-Karp, exactly. (Priced — a real, feasible order —, rows in visiting order), or
    None when the effort is spent."""
    from .sequence import held_karp_states, order_stations, search

    m = rows.size
    budget = min(effort.left, POLISH_ORDERS_PER_M3 * max(1, m) ** 3)
    if budget <= 0:
        return None
    sp = r.sph[rows]
    travel_m = r.motion.travel(r.conf[rows])
    calib = float(sp.sum()) * r.motion.time_per_sphere_s
    if held_karp_states(m) <= SCREEN_EXACT_STATES:      # exact is cheap: order exactly
        tour = order_stations(sp, travel_m, n_s, max_states=SCREEN_EXACT_STATES)
        effort.spend(1 << m)                            # its subsets, counted as orders
        if tour is None:
            return None
        ordered = rows[tour.order]
        return Priced(r.conf[ordered], float(tour.travel_s), float(tour.lower_bound_s), bool(tour.proven),
                      calib, measuring_s), ordered
    found, used = search(sp, travel_m, n_s, max_orders=budget,
                         start=np.arange(m, dtype=np.int64), kicks=False)
    effort.spend(max(1, used))
    if found is None:
        return None
    order, travel = found
    ordered = rows[order]
    return Priced(r.conf[ordered], float(travel), 0.0, False, calib, measuring_s), ordered


def _improve(r: _Rows, start: Priced, n_s: int, measuring_s: float, check: Check, effort: Effort,
             floor_s: float = 0.0, swaps: bool = True) -> tuple[Priced, IntArray]:
    """Alternate polished orders, best replacements and single moves, then re-ordered
    swaps, until none of them shortens the cycle, it meets ``floor_s`` (a proven bound:
    nothing can do better) or ``effort`` is spent; each step keeps the program feasible
    and covering. ``start``: a priced program (its stations in visiting order)."""
    best = start
    best_rows = r.rows_of(best.stations)
    for _ in range(MAX_ROUNDS):
        check()
        if best.cycle_s <= floor_s + _EPS * max(1.0, best.cycle_s) or effort.spent:
            break
        new, _ = _best_replacements(r, _replacements(r, best_rows))
        _, first = np.unique(new, return_index=True)
        new = new[np.sort(first)]           # a row chosen twice: fewer stations still cover
        for _move in range(4 * MAX_ROUNDS):  # moves on the fixed order, then re-order
            moved = _best_move(r, new, n_s)
            if moved is None:
                break
            new = moved[0]
        cand = None if np.array_equal(np.sort(new), np.sort(best_rows)) else \
            _screen(r, new, n_s, measuring_s, effort)
        if cand is not None and cand[0].cycle_s < best.cycle_s - _EPS * max(1.0, best.cycle_s):
            best, best_rows = cand
            continue
        if not swaps or r.z.size > MAX_SWAP_ROWS:
            break
        swapped = _reordered_swap(r, best_rows, n_s, measuring_s, best.cycle_s, check, effort)
        if swapped is None:
            break
        best, best_rows = swapped
    return best, best_rows


def _insert_feasibly(r: _Rows, rest: IntArray, j: int, n_s: int) -> IntArray | None:
    """``rest`` (an order) with row j at the position of least added travel that keeps the
    N_s rule, or None when no position does."""
    from .sequence import orders_feasible

    m = rest.size
    p, c = np.arange(m + 1)[:, None], np.arange(m + 1)[None, :]      # row p: j at position p
    padded = np.concatenate([np.asarray(rest, dtype=np.int64), [j]])
    orders = np.where(c < p, padded[np.minimum(c, m)], np.where(c == p, j, padded[c - 1]))
    ok = orders_feasible(orders, r.sph_words, n_s)
    if not ok.any():
        return None
    to_j = _path_dist(r, np.concatenate([[-1], rest, [-1]]), np.array([j]))[:, 0]   # (m+2,)
    if m:
        h = r.home_dist(rest)
        legs = np.concatenate([h[:1], np.diag(r.dist(rest[:-1], rest[1:])), h[-1:]])
    else:
        legs = np.zeros(1)
    extra = np.where(ok, to_j[:-1] + to_j[1:] - legs, np.inf)
    return orders[int(np.argmin(extra))]


def _reordered_swap(r: _Rows, order: IntArray, n_s: int, measuring_s: float,
                    cycle_s: float, check: Check, effort: Effort) -> tuple[Priced, IntArray] | None:
    """The best swap of one station for a row that sees the features only it covers, the
    new set re-ordered (the moves above keep the order; this one re-orders): per station
    the MAX_SWAPS rows of least insertion estimate (travel, rule ignored, plus
    calibration) are inserted where the rule allows and polished (:func:`_screen`).
    (Priced, rows in order) when one shortens the cycle."""
    m = order.size
    to_rows = _path_dist(r, np.concatenate([[-1], order]), np.arange(r.z.size))   # (m+1, n)
    nodes_d = np.concatenate([np.concatenate([[0.0], to_rows[0, order]])[:, None],
                              to_rows[:, order]], axis=1)                        # (m+1, m+1)
    path = np.concatenate([[0], np.arange(1, m + 1), [0]])
    seen = r.cov[order]
    only = seen & (seen.sum(axis=0) == 1)[None, :]             # features only t covers
    sees = _contains(r.cov_words, pack_rows(only))             # (m, n)
    sees[:, order] = False
    best: tuple[Priced, IntArray] | None = None
    for t in range(m):       # m stations × MAX_SWAPS polished orders
        cand = np.flatnonzero(sees[t])
        if cand.size == 0:
            continue
        nodes = np.delete(path, t + 1)
        d = to_rows[:, cand][nodes]
        est = (d[:-1] + d[1:] - nodes_d[nodes[:-1], nodes[1:]][:, None]).min(axis=0) + r.calib[cand]
        rest = np.delete(order, t)
        for j in cand[np.argsort(est, kind="stable")[:MAX_SWAPS]].tolist():
            x = _insert_feasibly(r, rest, j, n_s)
            if x is None:
                continue
            check()
            got = _screen(r, x, n_s, measuring_s, effort)
            if got is None:
                return best
            limit = cycle_s if best is None else best[0].cycle_s
            if got[0].cycle_s < limit - _EPS * max(1.0, limit):
                best = got
    return best


def _positions(conf: IntArray, ordered: IntArray) -> IntArray:
    """Positions in ``conf`` of the configurations ``ordered`` (both distinct)."""
    where = {int(c): k for k, c in enumerate(conf)}
    return np.array([where[int(c)] for c in ordered], dtype=np.int64)


# --------------------------------------------------------------------------- exact, small

def _subset_reduce(values: FloatArray, op: Any, empty: float) -> FloatArray:
    """(k,) → (2^k,): ``op`` (np.maximum, np.add) over the members of each subset mask."""
    out = np.full(1 << values.size, empty)
    for b in range(values.size):
        out[1 << b:1 << (b + 1)] = op(out[:1 << b], values[b])
    return out


def _minimal_sets(r: _Rows, n_s: int, m: int) -> tuple[IntArray, FloatArray]:
    """Every covering N_s-feasible set of size m (subset masks) and its cycle lower bound
    without measuring (calibration + its own axis sweeps and round trips), by bound."""
    from .methods.chains import type_set_feasibility

    n = r.cov.shape[0]
    masks = np.arange(1 << n, dtype=np.uint64)
    size = bit_count(masks)
    full = pack_rows(np.ones((1, r.cov.shape[1]), dtype=bool))[0]
    covered = (subset_or(r.cov_words) == full[None]).all(axis=1)
    types, type_of = np.unique(r.sph_words[:, 0], return_inverse=True)
    type_masks = (np.uint64(1) << type_of.reshape(-1).astype(np.uint64))[:, None]
    feasible = type_set_feasibility(types, n_s)[subset_or(type_masks)[:, 0].astype(np.int64)]
    valid = np.flatnonzero((size == m) & covered & feasible)
    mo = r.motion
    bound = _subset_reduce(r.calib.astype(np.float64), np.add, 0.0)
    floor = _subset_reduce(round_trip_s(r.z, r.theta, mo), np.maximum, 0.0)
    axes = [(r.z, mo.home_z_mm, mo.speed_mm_s)]
    if not mo.continuous:
        axes.append((r.theta, mo.home_theta_deg, mo.speed_deg_s))
    for pos, home, speed in axes:
        hi = _subset_reduce(np.maximum(pos - home, 0.0), np.maximum, 0.0)
        lo = _subset_reduce(np.maximum(home - pos, 0.0), np.maximum, 0.0)
        floor = np.maximum(floor, 2.0 * (hi + lo) / speed)
    lb = (bound + floor)[valid]
    order = np.argsort(lb, kind="stable")
    return valid[order].astype(np.int64), lb[order]


def _exact_small(r: _Rows, n_s: int, m: int, state: CycleResult, orderer: Orderer,
                 measuring_s: float, check: Check) -> None:
    """Branch and bound over all minimal sets of a small problem (updates ``state``).

    Sets come in order of their own lower bound; once the next bound reaches the best
    cycle (or no set is left) the best cycle is proven.
    """
    sets, lbs = _minimal_sets(r, n_s, m)
    bits = np.arange(r.cov.shape[0])
    for mask, lb in zip(sets.tolist(), lbs.tolist(), strict=True):
        best = state.best
        if lb + measuring_s >= best.cycle_s - _EPS * max(1.0, best.cycle_s):
            break
        check()
        state.lower_bound_s = max(state.lower_bound_s, lb + measuring_s)
        rows = np.flatnonzero((mask >> bits) & 1).astype(np.int64)
        cand = price(r.conf[rows], r.sph[rows], n_s, r.motion, orderer, measuring_s, np.inf)
        state.stats["station_sets_compared"] += 1
        if cand.cycle_s < best.cycle_s:
            state.best = cand
    state.lower_bound_s = state.best.cycle_s
    state.stats["enumerated_all_minimal_sets"] = True


# --------------------------------------------------------------------------- the phase

def shortest_cycle(cov: BoolArray, sph: BoolArray, conf: IntArray, n_s: int, motion: Motion,
                   state: CycleResult, measuring_s: float, orderer: Orderer,
                   check: Check, time_left: Callable[[], float], *, quick: bool = False) -> None:
    """The shortest cycle among the covering N_s-feasible station sets of size m.

    cov/sph: the rows ``conf`` (original indices) allowed to a program and the features
    to cover, implied ones dropped (:func:`lrplan.solve.reduce.implied_features`: covering the
    others covers them); ``state.best``: a priced minimal program (original indices, size m).
    ``state`` is updated as the search goes (best program, proven lower bound, stats),
    so a stop by ``check`` (TimeUp, KeyboardInterrupt) leaves it valid. ``quick``: no
    re-ordered swaps, no calibration model (its bound is m × the least calibration) and no
    N_s-rule tour bound (see :func:`lrplan.solve.flow.solve`).
    """
    m = len(state.best.stations)
    state.stats.setdefault("station_sets_compared", 1)
    if m == 0:
        state.lower_bound_s, state.proven = state.best.cycle_s, True
        return
    r = _Rows(cov, sph, conf, motion)
    state.stats.update({"candidate_configurations": int(r.conf.size),
                        "candidate_features": int(r.cov.shape[1])})
    travel_lb = max(travel_floor_s(r.cov, r.z, r.theta, motion), tour_floor_s(r))
    state.stats["travel_floor_s"] = travel_lb
    state.lower_bound_s = max(state.lower_bound_s, travel_lb + measuring_s)
    check()
    if quick:        # no calibration model either: a count-only caller needs no cycle bound
        calib_lb, calib_set, cstats = m * float(r.calib.min()), None, {"calibration_model": "quick"}
    else:
        calib_lb, calib_set, cstats = calibration_floor(r.cov, r.sph, n_s, m, motion.time_per_sphere_s,
                                                        max(0.05, time_left()))
    state.stats.update(cstats)
    state.stats["calibration_floor_s"] = calib_lb
    state.lower_bound_s = max(state.lower_bound_s, calib_lb + travel_lb + measuring_s)
    effort = Effort.for_stations(m)
    seeds: list[Priced | IntArray] = [state.best]
    if calib_set is not None and \
            not np.array_equal(np.sort(calib_set), np.sort(r.rows_of(state.best.stations))):
        seeds.append(np.asarray(calib_set, dtype=np.int64))
    for k, seed in enumerate(seeds):
        if _met(state):          # the bound is met: no seed can do better
            break
        check()
        start = seed if isinstance(seed, Priced) else _screen(r, seed, n_s, measuring_s, effort)
        if start is None:
            break
        start = start if isinstance(start, Priced) else start[0]
        cand, _ = _improve(r, start, n_s, measuring_s, check, effort, state.lower_bound_s, swaps=not quick)
        state.stats["station_sets_compared"] += int(k > 0)
        if cand.cycle_s < state.best.cycle_s - _EPS * max(1.0, state.best.cycle_s):
            state.best = cand
    state.stats.update({"search_orders": effort.used, "search_order_limit": effort.limit,
                        "search": "effort" if effort.spent else "done"})
    if not state.best.sequence_proven:
        check()
        _final_order(r, state, n_s, orderer)
    if not quick and not _met(state):
        known = [r.rows_of(state.best.stations)] + ([] if calib_set is None else [calib_set])
        skeleton = _chain_bound(r, n_s, state, measuring_s, calib_lb, check, known)
        if skeleton is not None and _guided_worth_it(state, m) and not _met(state):
            _guided(r, n_s, state, measuring_s, skeleton, check, effort, orderer, time_left)
    if r.conf.size <= MAX_ENUM_ROWS and r.sph.shape[1] <= 64 and not _met(state):
        _exact_small(r, n_s, m, state, orderer, measuring_s, check)
    state.lower_bound_s = min(state.lower_bound_s, state.best.cycle_s)
    state.proven = _met(state)


def _guided_worth_it(state: CycleResult, m: int) -> bool:
    """Whether the candidate sets along the tour bound's path are tried for a program of m
    stations: within Held-Karp's range always, up to GUIDED_LARGE_MAX_STATIONS while the
    proven gap (cycle − bound) / cycle is over GUIDED_LARGE_GAP."""
    if m <= GUIDED_MAX_STATIONS:
        return True
    best = state.best.cycle_s
    gap = (best - state.lower_bound_s) / best if best > 0 else 0.0
    return m <= GUIDED_LARGE_MAX_STATIONS and gap > GUIDED_LARGE_GAP


def _final_order(r: _Rows, state: CycleResult, n_s: int, orderer: Orderer) -> None:
    """The best set (found with polished orders) ordered by ``orderer`` (exact where
    Held-Karp is cheap, :func:`lrplan.solve.sequence.order_stations`): the shorter order
    is kept, with the orderer's bound on this set's travel."""
    b = state.best
    rows = r.rows_of(b.stations)
    again = price(b.stations, r.sph[rows], n_s, r.motion, orderer, b.measuring_s, np.inf, b.travel_s)
    if again.travel_s <= b.travel_s + _EPS * max(1.0, b.travel_s):
        state.best = again
    else:                      # keep the polished order; the bound holds for the set
        bound = min(again.travel_lower_bound_s, b.travel_s)
        state.best = Priced(b.stations, b.travel_s, bound, b.travel_s <= bound + _EPS * max(1.0, bound),
                            b.calibration_s, b.measuring_s)


def _chain_bound(r: _Rows, n_s: int, state: CycleResult, measuring_s: float, calib_lb: float,
                 check: Check, known: list[IntArray]) -> tuple[IntArray, IntArray] | None:
    """Raise the bound with the N_s-rule tour bound (:mod:`lrplan.solve.chainfloor`), run only
    while the gap is open, on the rows that can be a station of a minimal program
    (:mod:`lrplan.solve.coverrows`; ``known``: covering sets of m rows; where the plain set
    cover keeps every row, the test with the N_s rule); each bound it proves
    goes into ``state`` at once (a stop keeps it), its wall time into
    ``state.timings_s["chain_floor"]``. Returns the rows it ran on and its last shortest
    path (rows, in order: a skeleton for :func:`_guided`), or None."""
    t0 = time.perf_counter()
    state.stats.update({"chain_floor": "size", "chain_floor_s": 0.0})
    skeleton = None

    def proven(travel_s: float) -> None:
        state.stats["chain_floor_s"] = travel_s
        state.lower_bound_s = max(state.lower_bound_s, calib_lb + travel_s + measuring_s)

    try:
        if r.z.size <= MAX_BLOCK_NODES and r.sph.shape[1] <= MAX_SPHERES:
            state.stats["chain_floor"] = "stopped"       # until it ends by itself
            m = len(state.best.stations)
            # the tour bound starts on at most WORK_PER_NODE rows (chainfloor: beyond, one
            # state's expansion can pass its work limit), the split by calibration on
            # LEVEL_WORK_FACTOR × as many (where it can raise the bound with no tour bound
            # beside it): tests that cannot get there stop
            per = r.motion.time_per_sphere_s
            level = per > 0.0 and _split_can_raise(_level_spheres(calib_lb, per), per, 0.0, measuring_s,
                                                   state.lower_bound_s)
            useful = WORK_PER_NODE * (LEVEL_WORK_FACTOR if level else 1)
            can = minimal_cover_rows(r.cov, m, known, useful_rows=useful)
            keep, sphere_tests = can.keep, 0
            if can.dropped == 0:     # the plain set cover has room: the N_s rule decides the rows
                # (no split by calibration here: it runs only where the plain cover drops rows)
                ruled = chain_rows(r.cov, r.sph, n_s, m, can.keep, known, useful_rows=WORK_PER_NODE)
                keep, sphere_tests = ruled.keep, ruled.tests
            rows = np.flatnonzero(keep).astype(np.int64)
            state.stats.update({"chain_floor_rows": int(rows.size), "cover_row_tests": can.tests,
                                "chain_row_tests": sphere_tests})
            upper = state.best.cycle_s - measuring_s - calib_lb   # a travel that proves the best
            sub_cov, sub_sph, d, home = r.floor_inputs(rows)

            def floor(stop: Check, report: Callable[[float], None]) -> ChainFloor:
                return chain_floor(sub_cov, sub_sph, d, home, n_s, upper, stop, report)

            fewest = None
            if can.dropped > 0 and r.motion.time_per_sphere_s > 0.0:
                found, fewest = _floor_beside_fewest(r, state, measuring_s, calib_lb, can.keep, m, floor,
                                                     check, proven)
            else:
                found = floor(check, proven)
            state.stats.update({"chain_floor": found.stopped, "chain_floor_features": found.features,
                                "chain_floor_states": found.states})
            if found.path is not None and found.path.size:
                skeleton = rows, rows[found.path]
            # split by calibration where the plain set cover needs m rows too (elsewhere a
            # covering m-set has room, and the split raised no bound on the family), on
            # fine grids too (its travel then a block at a time, as above)
            if can.dropped > 0 and not _met(state):
                _level_bound(r, n_s, state, measuring_s, calib_lb, found.travel_s, can.keep, check, fewest)
    finally:
        state.timings_s["chain_floor"] = time.perf_counter() - t0
    return skeleton


def _level_spheres(calib_lb: float, per_sphere_s: float) -> int:
    """K: the fewest spheres a minimal program calibrates (the calibration model's bound)."""
    return int(np.ceil(calib_lb / per_sphere_s - 1e-9))


def _split_can_raise(k: int, per_sphere_s: float, travel_s: float, measuring_s: float,
                     lower_bound_s: float) -> bool:
    """Whether the bound split by calibration (:func:`_level_bound`) can raise ``lower_bound_s``:
    its value is at most the case with more than K spheres, (K + 1) spheres + the tour bound
    ``travel_s`` + measuring."""
    return (k + 1) * per_sphere_s + travel_s + measuring_s > lower_bound_s


def _floor_beside_fewest(r: _Rows, state: CycleResult, measuring_s: float, calib_lb: float,
                         keep: BoolArray, m: int,
                         floor: Callable[[Check, Callable[[float], None]], ChainFloor], check: Check,
                         proven: Callable[[float], None]) -> tuple[ChainFloor, tuple[FloatArray, int] | None]:
    """The tour bound (``floor(check, report)``) in a worker thread and, once its first
    programme has proven a bound that lets the bound split by calibration raise the bound
    (:func:`_level_bound`, which then runs for sure unless the best is met), that split's
    fewest-spheres MIPs (:func:`lrplan.solve.coverrows.fewest_spheres`) in this thread
    meanwhile: HiGHS releases the GIL while it waits, so the two share the 2 cores. Both
    are what they would be one after the other (neither reads the other's result): the
    same bounds, sooner. A stop (time limit, Ctrl-C) stops the worker at its next check.
    Returns (the tour bound's result, the MIPs' result or None)."""
    import threading

    per = r.motion.time_per_sphere_s
    k = _level_spheres(calib_lb, per)
    before = state.lower_bound_s
    first = threading.Event()
    stop = threading.Event()
    bounds: list[float] = []
    out: dict[str, Any] = {}

    def report(travel_s: float) -> None:
        proven(travel_s)
        bounds.append(travel_s)
        first.set()

    def stopped() -> None:
        if stop.is_set():
            raise TimeUp
        check()

    def work() -> None:
        try:
            out["found"] = floor(stopped, report)
        except BaseException as e:   # re-raised in the caller's thread
            out["error"] = e
        finally:
            first.set()

    worker = threading.Thread(target=work, name="lrplan-chain-floor", daemon=True)
    worker.start()
    fewest = None
    try:
        while not first.wait(0.1):
            pass
        # the tour bound only rises from its first value: this split is not skipped then
        if bounds and _split_can_raise(k, per, bounds[0], measuring_s, before):
            fewest = fewest_spheres(r.cov, r.sph.sum(axis=1), keep, m)
    except BaseException:
        stop.set()
        worker.join()
        raise
    worker.join()
    if "error" in out:
        raise out["error"]
    return out["found"], fewest


def _guided(r: _Rows, n_s: int, state: CycleResult, measuring_s: float,
            skeleton: tuple[IntArray, IntArray], check: Check, effort: Effort, orderer: Orderer,
            time_left: Callable[[], float]) -> None:
    """More candidate sets, chosen along the tour bound's shortest path
    (:mod:`lrplan.solve.guided`: m of the rows it ran on, least calibration + detour from
    that path, once per tie-break of ``guided.NEAR_WEIGHTS``), each ordered and improved
    like the others; the best is kept when it shortens the cycle."""
    from .guided import NEAR_WEIGHTS, guided_set, insertion_costs

    rows, path = skeleton
    m = len(state.best.stations)
    to_rows = _path_dist(r, np.concatenate([[-1], path, [-1]]), rows)        # (L + 2, |rows|)
    h = r.home_dist(path)
    inner = np.diag(r.dist(path[:-1], path[1:])) if path.size > 1 else np.zeros(0)
    detour = insertion_costs(to_rows, np.concatenate([h[:1], inner, h[-1:]]))
    near = to_rows[1:-1].min(axis=0)                   # to the path's nearest station
    tried = [np.sort(r.rows_of(state.best.stations))]
    found: list[float] = []
    for near_weight in NEAR_WEIGHTS:
        check()
        weight = r.calib[rows] + detour + near_weight * near
        chosen = guided_set(r.cov[rows], r.sph[rows], n_s, m, weight, max(0.05, time_left()), check)
        if chosen is None or any(np.array_equal(rows[chosen], t) for t in tried):
            continue
        tried.append(rows[chosen])
        got = _screen(r, rows[chosen], n_s, measuring_s, effort)
        if got is None:
            break
        cand, _ = _improve(r, got[0], n_s, measuring_s, check, effort, state.lower_bound_s)
        state.stats["station_sets_compared"] += 1
        found.append(cand.cycle_s)
        if cand.cycle_s < state.best.cycle_s - _EPS * max(1.0, state.best.cycle_s):
            state.best = cand
            if not cand.sequence_proven:
                check()
                _final_order(r, state, n_s, orderer)
        if _met(state):
            break
    state.stats["guided_cycles_s"] = found


def _level_bound(r: _Rows, n_s: int, state: CycleResult, measuring_s: float, calib_lb: float,
                 travel_s: float, keep: BoolArray, check: Check,
                 fewest_of: tuple[FloatArray, int] | None = None) -> None:
    """The bound split by calibration: a program's calibration is a whole number of spheres
    × the time per sphere, at least K of them (the calibration model's bound). A program
    with exactly K has only rows whose covering m-sets can see K spheres
    (:func:`lrplan.solve.coverrows.fewest_spheres`), so its travel is at least the tour
    bound on those rows; one with more pays another sphere. The bound is the lesser of the
    two cases (≥ calibration bound + tour bound, since K spheres cost ≥ ``calib_lb``)."""
    per = r.motion.time_per_sphere_s
    if per <= 0.0:
        return
    m = len(state.best.stations)
    k = _level_spheres(calib_lb, per)
    if not _split_can_raise(k, per, travel_s, measuring_s, state.lower_bound_s):
        # the industrial example: no tour bound, the time per sphere below the travel floor's
        state.stats["level_bound"] = "cannot raise"
        return
    # computed beside the tour bound (_floor_beside_fewest), or here
    fewest, tests = fewest_of if fewest_of is not None else fewest_spheres(r.cov, r.sph.sum(axis=1), keep, m)
    rows = np.flatnonzero(fewest <= k + 1e-9).astype(np.int64)
    state.stats.update({"level_spheres": k, "level_rows": int(rows.size), "level_tests": tests})
    if rows.size == 0:
        level = np.inf
    elif rows.size == int(keep.sum()):      # the same rows: the same tour bound
        level = travel_s
    else:
        check()
        upper = state.best.cycle_s - measuring_s - k * per
        found = chain_floor(*r.floor_inputs(rows), n_s, upper, check,
                            max_work=LEVEL_WORK_FACTOR * work_limit(rows.size))
        level = max(found.travel_s, travel_s)
        state.stats["level_chain_floor_s"] = found.travel_s
    bound = min(k * per + level, (k + 1) * per + travel_s) + measuring_s
    state.lower_bound_s = max(state.lower_bound_s, bound)


def _met(state: CycleResult) -> bool:
    """The best cycle meets the proven bound (and its own order is proven shortest)."""
    b = state.best
    return b.sequence_proven and b.cycle_s <= state.lower_bound_s + 1e-9 * max(1.0, b.cycle_s)
