"""The strategy's next pattern for a derived feature no configuration sees.

A feature whose hits lrplan derived from its nominal (``Feature.derived``) is first
measured by the strategy's first pattern on the part (lrplan.model.strategy.choose). When
no configuration of the grid covers it — every hit of a pattern must pass from one
configuration — the next patterns on the part are tried in the strategy's order (another
side of the wall, the other opening, then the documented lesser way, its edge circle),
all unseen features at once, each round one visibility pass over just those features.
The first pattern some configuration covers is kept and said so by name; a feature no
pattern reaches stays as it was (reported unreached, with the first pattern's reason).
"""

from __future__ import annotations

import copy
import dataclasses
import logging
from typing import Any

import numpy as np

from ..model.cell import Cell
from ..model.kinematics import Configurations
from ..model.strategy import Derivation, DerivationOptions, candidates, target_candidates
from .engine import Visibility, compute_visibility
from .onpart import keep_filter, surface_of

log = logging.getLogger(__name__)

#: at most this many patterns are tried per feature (each round is one visibility pass)
MAX_ROUNDS = 8


def _remaining(cell: Cell, k: int, keep: Any) -> list[Derivation]:
    """The feature's patterns on the part after the one it has, in the strategy's order."""
    f = cell.features[k]
    assert f.nominal is not None
    pick = target_candidates if f.kind == "datum_target" else candidates  # a datum target stays one
    cands = pick(f.nominal, DerivationOptions(max_incidence_deg=float(f.max_incidence_deg)), keep)
    on = [c for c in cands if keep is None or bool(np.all(keep(c.points, c.normals)))]
    same = [
        i
        for i, c in enumerate(on)
        if c.points.shape == f.points_mm.shape and np.allclose(c.points, f.points_mm, atol=1e-9)
    ]
    return on[same[0] + 1 :] if same else on


def try_next_patterns(cell: Cell, conf: Configurations, vis: Visibility, engine: Any = "auto") -> list[str]:
    """Re-derive the unseen derived features of ``cell`` in place (and ``vis``'s columns);
    return the notes saying which feature is now measured how."""
    unseen = [
        k
        for k in np.flatnonzero(~vis.coverage.any(axis=0))
        if cell.features[k].derived and cell.features[k].nominal is not None
    ]
    if not unseen:
        return []
    keep = keep_filter(surface_of(cell.meshes), float(cell.visibility.target_tolerance_mm))
    queue = {int(k): _remaining(cell, int(k), keep) for k in unseen}
    notes: list[str] = []
    for _ in range(MAX_ROUNDS):
        trial = {k: q.pop(0) for k, q in queue.items() if q}
        if not trial:
            break
        sub = copy.copy(cell)
        sub.characteristics, sub.datums, sub.datum_frames = [], [], []  # on features not in ``sub``
        sub.features = [
            dataclasses.replace(cell.features[k], kind=d.kind, points_mm=d.points, normals=d.normals)
            for k, d in trial.items()
        ]
        sub_vis = compute_visibility(sub, conf, engine=engine)
        for col, (k, d) in enumerate(trial.items()):
            if not sub_vis.coverage[:, col].any():
                continue
            f = cell.features[k]
            f.kind, f.points_mm, f.normals = d.kind, d.points, d.normals
            for name in ("coverage", "incidence_deg", "feature_status"):
                getattr(vis, name)[:, k] = getattr(sub_vis, name)[:, col]
            how = f"its {d.measured_as}, the lesser way ({d.why})" if d.measured_as else "another hit pattern"
            notes.append(f"feature {f.name!r}: not seen as first derived; measured by {how}")
            del queue[k]
    for note in notes:
        log.warning("%s: %s", cell.source or cell.name, note)
    return notes
