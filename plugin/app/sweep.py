"""Trade-off studies (the paper's Figures 7 and 8): stations and computing time against
samples per axis and against the incidence tolerance Δ.

Rows that reach different features measure different work, so each row also gives the
stations needed for the features that *every* row reaches (``stations_common``, with
its own proof), and its coverage (share of the cell's features it reaches): the paper's
figures keep the feature set fixed. ``seconds`` is the row's real computing time (no
phase runs for a fixed share of the time limit).

:func:`plan_row` plans one (Δ, samples) pair and :func:`common_stations` re-solves a
row's matrices for a feature subset: both module-level and picklable, so rows can be
computed anywhere (threads, processes, a cluster) and joined by :func:`finish_rows`.

No clock decides a row: each plan and each re-solve reads its time limit from ``clock``
(default the planning default, ``lrplan.app.pipeline.PLAN_DEFAULTS["clock"]``), so a
host or a test that gives a clock gets the same statuses on any machine.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..model.cell import Cell

RowProgress = Callable[[int, int], None]
Clock = Callable[[], float]


def with_delta(cell: Cell, delta_deg: float) -> Cell:
    """A copy of the cell with every feature's Δ set to ``delta_deg`` (degrees)."""
    out = copy.copy(cell)
    out.features = [copy.copy(f) for f in cell.features]
    for f in out.features:
        f.max_incidence_deg = float(delta_deg)
    return out


@dataclass
class PlannedRow:
    """One sweep row: its figures (``row``) and what re-solving for a subset needs."""

    row: dict[str, Any]
    covered: tuple[str, ...]           # names of the features the row's program measures
    coverage: NDArray[np.bool_]        # (N, F) of the row's configurations
    spheres: NDArray[np.bool_]         # (N, S)
    motion: Any                        # lrplan.motion.Motion of the row
    feature_names: tuple[str, ...]     # the F columns
    n_s: int


def plan_row(cell: Cell, delta_deg: float | None, samples_per_axis: int | None, *,
             time_limit_s: float = 300.0, method: str | None = None,
             engine: str = "auto", adaptive: bool = False, clock: Clock | None = None) -> PlannedRow:
    """Plan the cell at Δ = ``delta_deg`` (None: the cell's own) and ``samples_per_axis``
    (None: the cell's sampling; with ``adaptive`` the coarse start of adaptive sampling).
    Row keys: delta_deg, samples_per_axis, adaptive, configurations, stations, bound,
    proven, status, cycle_s, cycle_lower_bound_s, cycle_time_proven, visibility_s, solve_s,
    seconds (this row's wall time), unreached, coverage."""
    from ..model.kinematics import motion_of
    from .pipeline import PLAN_DEFAULTS, run

    c = cell if delta_deg is None else with_delta(cell, delta_deg)
    t0 = time.perf_counter()
    r = run(c, n_z=samples_per_axis, n_theta=samples_per_axis, time_limit_s=time_limit_s,
            method=method, engine=engine, adaptive=adaptive, clock=clock or PLAN_DEFAULTS["clock"])
    seconds = time.perf_counter() - t0
    p = r.program
    names = tuple(f.name for f in c.features)
    covered = tuple(names[k] for k in np.flatnonzero(r.solution.covered))
    row = {
        "delta_deg": delta_deg, "samples_per_axis": samples_per_axis, "adaptive": adaptive,
        "configurations": len(r.configurations), "stations": p.n_stations,
        "bound": p.station_lower_bound, "proven": p.stations_proven, "status": p.status,
        "cycle_s": p.cycle_s, "cycle_lower_bound_s": p.cycle_lower_bound_s,
        "cycle_time_proven": p.cycle_time_proven,
        "visibility_s": r.timings["visibility_s"], "solve_s": r.timings["solve_s"],
        "seconds": seconds, "unreached": sum(1 for u in p.unreached if u.what == "feature"),
        "coverage": len(covered) / max(1, len(names)),
    }
    return PlannedRow(row, covered, r.visibility.coverage, r.visibility.spheres,
                      motion_of(c, r.configurations), names, int(c.n_s))


def common_stations(planned: PlannedRow, features: Sequence[str], *,
                    time_limit_s: float = 300.0, method: str | None = None,
                    clock: Clock | None = None) -> dict[str, Any]:
    """The fewest stations (and its proof) for the row's configurations to measure exactly
    ``features`` (names): stations_common, bound_common, proven_common, common_s. The
    time limit is read from ``clock`` (default: the planning default's)."""
    from dataclasses import replace

    from ..solve.flow import solve
    from .pipeline import PLAN_DEFAULTS

    cols = np.array([planned.feature_names.index(n) for n in features], dtype=np.int64)
    motion = planned.motion
    if motion.points_per_feature is not None:
        motion = replace(motion, points_per_feature=np.asarray(motion.points_per_feature)[cols])
    t0 = time.perf_counter()
    kwargs: dict[str, Any] = {"time_limit_s": time_limit_s, "clock": clock or PLAN_DEFAULTS["clock"]}
    if method:
        kwargs["method"] = method
    sol = solve(planned.coverage[:, cols], planned.spheres, planned.n_s, motion, **kwargs)
    return {"stations_common": sol.n_stations, "bound_common": sol.station_lower_bound,
            "proven_common": sol.stations_proven, "common_s": time.perf_counter() - t0}


def finish_rows(planned: Sequence[PlannedRow], *, time_limit_s: float = 300.0,
                method: str | None = None, clock: Clock | None = None) -> list[dict[str, Any]]:
    """The rows with the common-feature columns: features every row reaches
    (``common_features``), and each row's stations for exactly those."""
    if not planned:
        return []
    common = set(planned[0].covered).intersection(*(p.covered for p in planned[1:]))
    ordered = [n for n in planned[0].feature_names if n in common]
    rows = []
    for p in planned:
        extra = common_stations(p, ordered, time_limit_s=time_limit_s, method=method, clock=clock)
        rows.append({**p.row, "common_features": len(ordered), **extra})
    return rows


def row_settings(deltas_deg: Iterable[float | None], samples_per_axis: Iterable[int | None],
                 adaptive: bool = False) -> list[tuple[float | None, int | None, bool]]:
    """The (Δ, samples per axis, adaptive) of each sweep row: every pair, then with
    ``adaptive`` one row per Δ started from the coarsest samples per axis given."""
    samples = list(samples_per_axis)
    deltas = list(deltas_deg)
    rows = [(d, n, False) for d in deltas for n in samples]
    if adaptive:
        coarse = min((n for n in samples if n is not None), default=None)
        rows += [(d, coarse, True) for d in deltas]
    return rows


def sweep(cell: Cell, *, deltas_deg: Iterable[float | None] = (None,),
          samples_per_axis: Iterable[int | None] = (None,), time_limit_s: float = 300.0,
          method: str | None = None, engine: str = "auto",
          progress: RowProgress | None = None, adaptive: bool = False,
          clock: Clock | None = None) -> list[dict[str, Any]]:
    """Plan the cell for every (Δ, samples per axis) pair; one row of figures each.

    ``None`` keeps the cell's own Δ / sampling. With ``adaptive`` each Δ gets one more
    row: adaptive sampling started from the coarsest samples per axis given (``adaptive``
    True in the row). ``progress(done, total)`` after each row (then once more after the
    common-feature pass). ``clock``: what every time limit is read from (see the module).
    Rows: see :func:`plan_row`, plus common_features, stations_common, bound_common,
    proven_common, common_s.
    """
    pairs = row_settings(deltas_deg, samples_per_axis, adaptive)
    planned = []
    for k, (d, n, a) in enumerate(pairs):
        planned.append(plan_row(cell, d, n, time_limit_s=time_limit_s, method=method,
                                engine=engine, adaptive=a, clock=clock))
        if progress:
            progress(k + 1, len(pairs) + 1)
    rows = finish_rows(planned, time_limit_s=time_limit_s, method=method, clock=clock)
    if progress:
        progress(len(pairs) + 1, len(pairs) + 1)
    return rows
