"""Measured points derived from a feature's nominal geometry (the documented rules).

When an input gives a feature's nominal but no points (QIF feature nominals, CSV/YAML
features with nominal columns/keys), lrplan measures it by the strategy of
:mod:`lrplan.model.strategy` (docs/model.md, "Measurement strategy"): hits that determine
the feature — an edge scan round a hole, two levels on a cylinder's wall, a cap on a
sphere, well-spread points inside a plane, both ends and sides of a slot — or, when the
feature cannot be measured as what it is, the documented lesser way, named.
"""

from __future__ import annotations

from ..arrays import FloatArray
from .shapes import Nominal
from .strategy import (
    Derivation,
    DerivationOptions,
    SurfaceFilter,
    basis,
    candidates,
    choose,
    ring,
    spread_inside,
)

__all__ = ["Derivation", "DerivationOptions", "SurfaceFilter", "basis", "derive", "derive_points", "ring",
           "spread_inside"]


def derive(nominal: Nominal, options: DerivationOptions | None = None,
           keep: SurfaceFilter | None = None) -> Derivation:
    """The hit pattern measuring ``nominal``: the first by the rules whose targets all pass
    ``keep`` (on the part), else the first (the caller reports it off the part)."""
    o = options or DerivationOptions()
    chosen = choose(nominal, o, keep)
    return chosen if chosen is not None else candidates(nominal, o, keep)[0]


def derive_points(nominal: Nominal, options: DerivationOptions | None = None,
                  keep: SurfaceFilter | None = None) -> tuple[str, FloatArray, FloatArray]:
    """(kind, targets (P, 3), unit normals (P, 3)) measuring ``nominal`` by the rules."""
    d = derive(nominal, options, keep)
    return d.kind, d.points, d.normals
