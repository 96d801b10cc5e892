"""Trade-off studies (the paper's Figures 7 and 8): stations and computing time against
samples per axis and against the incidence tolerance Δ."""

from __future__ import annotations

import copy
import time
from collections.abc import Iterable
from typing import Any

from .cell import Cell


def with_delta(cell: Cell, delta_deg: float) -> Cell:
    """A copy of the cell with every feature's Δ set to ``delta_deg`` (degrees)."""
    out = copy.copy(cell)
    out.features = [copy.copy(f) for f in cell.features]
    for f in out.features:
        f.max_incidence_deg = float(delta_deg)
    return out


def sweep(cell: Cell, *, deltas_deg: Iterable[float | None] = (None,),
          samples_per_axis: Iterable[int | None] = (None,), time_limit_s: float = 300.0,
          method: str | None = None, engine: str = "auto") -> list[dict[str, Any]]:
    """Plan the cell for every (Δ, samples per axis) pair; one row of figures each.

    ``None`` keeps the cell's own Δ / sampling. Rows: delta_deg, samples_per_axis,
    configurations, stations, bound, proven, cycle_s, visibility_s, solve_s, seconds.
    """
    from .pipeline import run

    rows: list[dict[str, Any]] = []
    for delta in deltas_deg:
        c = cell if delta is None else with_delta(cell, delta)
        for n in samples_per_axis:
            t0 = time.perf_counter()
            r = run(c, n_z=n, n_theta=n, time_limit_s=time_limit_s, method=method, engine=engine)
            p = r.program
            rows.append({
                "delta_deg": delta, "samples_per_axis": n, "configurations": len(r.configurations),
                "stations": p.n_stations, "bound": p.station_lower_bound, "proven": p.stations_proven,
                "status": p.status, "cycle_s": p.cycle_s, "visibility_s": r.timings["visibility_s"],
                "solve_s": r.timings["solve_s"], "seconds": time.perf_counter() - t0,
                "unreached": sum(1 for u in p.unreached if u.what == "feature"),
            })
    return rows
