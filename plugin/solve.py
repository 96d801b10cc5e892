"""The flow of the paper's Figure 3: prune, bound, exact solve, sequence.

The solver layer sees only matrices (coverage, spheres), the configurations' (z, θ)
and the cell's speeds and times (:class:`~lrplan.kinematics.Motion`): no geometry.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

# Solution.status values
OPTIMAL = "optimal"            # station count proven minimal (gap 0)
TIME_LIMIT = "time_limit"      # stopped by the time limit: best program with its gap
INTERRUPTED = "interrupted"    # stopped by Ctrl-C: best program with its gap
EMPTY = "empty"                # nothing coverable at all


@dataclass
class Solution:
    """The solver's answer, in the indices of the coverage matrix it was given.

    stations:            configuration indices in visiting order (home → … → home)
    station_lower_bound: proven lower bound on the number of stations
    stations_proven:     the station count is proven minimal
    sequence_proven:     the visiting order is proven the shortest for this station set
    covered:             (F,) features the program covers
    unreachable:         feature index → reason, for every feature the program cannot cover:
                         "seen by no configuration" or "seen only from configurations that no
                         sphere chain can reach"
    partial:             some feature is unreachable
    """

    stations: IntArray
    status: str
    station_lower_bound: int
    stations_proven: bool
    travel_time_s: float
    travel_lower_bound_s: float
    sequence_proven: bool
    cycle_time_s: float
    covered: BoolArray
    unreachable: dict[int, str]
    method: str
    stats: dict[str, object] = field(default_factory=dict)

    @property
    def n_stations(self) -> int:
        return int(len(self.stations))

    @property
    def partial(self) -> bool:
        return bool(self.unreachable)

    @property
    def station_gap(self) -> float:
        """Relative gap (n − bound) / n on the station count; 0 when proven."""
        n = self.n_stations
        return 0.0 if n == 0 else max(0.0, (n - self.station_lower_bound) / n)
