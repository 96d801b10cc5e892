"""Visibility of features and tooling spheres from every sampled configuration.

Implements MODEL.md: f1 (no occlusion), f2 (incidence ≤ Δ), instrument limits
(range, head azimuth/elevation), s1 (sphere seen, plus the hemisphere rays) and the
optional robust mode. The result is a :class:`Visibility`: boolean matrices
configurations × features and configurations × spheres, and what failed where.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from .kinematics import Configurations

# Status codes in Visibility.feature_status / sphere_status (the first failing test wins,
# tested in this order: range, head limit, angle, occlusion).
VISIBLE, RANGE, HEAD_LIMIT, ANGLE, OCCLUDED = 0, 1, 2, 3, 4
REASONS = {VISIBLE: "visible", RANGE: "out of range", HEAD_LIMIT: "outside head limits",
           ANGLE: "incidence angle too large", OCCLUDED: "occluded"}


@dataclass
class Visibility:
    """What each configuration sees.

    coverage:      (N, F) bool, feature k covered from configuration i (all its points pass)
    spheres:       (N, S) bool, sphere j seen from configuration i (s1 incl. hemisphere rays)
    incidence_deg: (N, F) float32, the worst (largest) incidence angle over the feature's
                   points; NaN where a point faces away
    feature_status:(N, F) uint8, the status code of the feature (worst point): 0 = visible
    sphere_status: (N, S) uint8
    """

    configurations: Configurations
    coverage: NDArray[np.bool_]
    spheres: NDArray[np.bool_]
    incidence_deg: NDArray[np.float32]
    feature_status: NDArray[np.uint8]
    sphere_status: NDArray[np.uint8]
    stats: dict[str, float | int | str] = field(default_factory=dict)

    def unseen_reason(self, status_column: NDArray[np.uint8]) -> str:
        """Why a target that no configuration sees is not seen: the most permissive failure."""
        codes = np.unique(status_column)
        # A target blocked only by occlusion somewhere passed range, head and angle there.
        for code in (OCCLUDED, ANGLE, HEAD_LIMIT, RANGE):
            if code in codes:
                return REASONS[code]
        return REASONS[VISIBLE]

    def unseen_features(self) -> dict[int, str]:
        """Feature index → reason, for features no configuration covers."""
        never = np.flatnonzero(~self.coverage.any(axis=0))
        return {int(k): self.unseen_reason(self.feature_status[:, k]) for k in never}

    def unseen_spheres(self) -> dict[int, str]:
        never = np.flatnonzero(~self.spheres.any(axis=0))
        return {int(j): self.unseen_reason(self.sphere_status[:, j]) for j in never}
