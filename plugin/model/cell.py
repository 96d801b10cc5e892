"""The cell model: turntable, vertical track, laser radar, geometry, features, spheres.

Units everywhere inside lrplan: millimetres and degrees, seconds.
Frames: rotating things (features, tooling spheres, meshes on the table) are given in
the *table frame*, i.e. the cell frame at θ = 0; static things in the cell frame.
All dataclasses are plain containers over numpy arrays; :func:`validate_cell` checks
them and raises :class:`~lrplan.errors.CellError` naming the offending item.

Here: :class:`Cell`, which gathers them, and :func:`feature_points`. Every name of the
cell model is importable from here; each lives in its own module: the parts
(:mod:`.parts`: Turntable, Track, Sensor, Feature, ToolingSphere, MeshPart, Sampling,
VisibilityOptions), the nominal geometry (:mod:`.shapes`), the requirements and feature
sources (:mod:`.requirements`) and the checks (:mod:`.validation`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..arrays import FloatArray, IntArray
from ..errors import CellError
from .instrument import Budget, Instrument, Registration  # registration settings (accuracy)
from .parts import (
    FEATURE_KINDS,
    Feature,
    MeshPart,
    Sampling,
    Sensor,
    ToolingSphere,
    Track,
    Turntable,
    VisibilityOptions,
)
from .requirements import (
    REQUIREMENTS_ATTR,
    Characteristic,
    Datum,
    DatumReference,
    DatumReferenceFrame,
    FeatureSource,
    Tolerance,
    left_out_from_json,
    qif_sources_from_json,
    requirements_from_json,
    requirements_to_json,
    source_file,
)
from .shapes import (
    NOMINAL_POINT_TOLERANCE_MM,
    NOMINAL_SHAPES,
    NOMINAL_TYPES,
    CircleNominal,
    CylinderNominal,
    EdgePointNominal,
    LineNominal,
    Nominal,
    PlaneNominal,
    PointNominal,
    SlotNominal,
    SphereNominal,
    nominal_deviation_mm,
    nominal_fields,
    nominal_from_fields,
    transform_nominal,
)
from .validation import MAX_LENGTH_MM, require_features, validate_cell

__all__ = [
    "FEATURE_KINDS", "MAX_LENGTH_MM", "NOMINAL_POINT_TOLERANCE_MM", "NOMINAL_SHAPES", "NOMINAL_TYPES",
    "REQUIREMENTS_ATTR", "Budget", "Cell", "CellError", "Characteristic", "CircleNominal",
    "CylinderNominal", "Datum", "DatumReference", "DatumReferenceFrame", "EdgePointNominal", "Feature",
    "FeatureSource", "FloatArray", "Instrument", "IntArray", "LineNominal", "MeshPart", "Nominal",
    "PlaneNominal", "PointNominal", "Registration", "Sampling", "Sensor", "SlotNominal",
    "SphereNominal", "Tolerance", "ToolingSphere", "Track", "Turntable", "VisibilityOptions",
    "feature_points", "left_out_from_json", "nominal_deviation_mm", "nominal_fields",
    "nominal_from_fields", "qif_sources_from_json", "require_features", "requirements_from_json",
    "requirements_to_json", "source_file", "transform_nominal", "validate_cell",
]


@dataclass
class Cell:
    """Everything the planner needs to know about one inspection cell."""

    name: str
    turntable: Turntable
    track: Track
    sensor: Sensor
    features: list[Feature]
    spheres: list[ToolingSphere]
    meshes: list[MeshPart]
    n_s: int = 3
    home_z_mm: float = 0.0
    home_theta_deg: float = 0.0
    sampling: Sampling = field(default_factory=Sampling)
    visibility: VisibilityOptions = field(default_factory=VisibilityOptions)
    source: str = ""
    #: The other files the cell was read from (meshes, feature and sphere files; for USD
    #: its layers and references): inputs, never overwritten (see lrplan.assembly.inputs.cell_inputs).
    inputs: list[str] = field(default_factory=list)
    characteristics: list[Characteristic] = field(default_factory=list)
    datums: list[Datum] = field(default_factory=list)
    datum_frames: list[DatumReferenceFrame] = field(default_factory=list)
    instrument: Instrument = field(default_factory=Instrument)  # noise model (lrplan.model.instrument)
    budget: Budget = field(default_factory=Budget)              # accuracy budget (u95 = 95 % radius, mm)
    # ---- registration settings (strategy, sphere calibration: lrplan.model.instrument.Registration)
    registration: Registration = field(default_factory=Registration)
    # ---- end of the registration settings
    #: what the inputs hold that lrplan cannot carry: (what, id or name, reason), e.g.
    #: ("characteristic", "Position_12 (id=12)", "on unsupported feature(s) …"); every output lists them
    left_out: list[tuple[str, str, str]] = field(default_factory=list)
    #: the QIF documents the features came from: (file name, QPId, largest id), so a QIF
    #: output references them and numbers its new elements above their ids
    qif_sources: list[tuple[str, str, int]] = field(default_factory=list)

    @classmethod
    def from_arrays(cls, *, meshes: list[MeshPart], spheres: list[ToolingSphere], features: list[Feature],
                    name: str = "cell", turntable: Turntable | None = None, track: Track | None = None,
                    sensor: Sensor | None = None, n_s: int = 3, sampling: Sampling | None = None,
                    **settings: Any) -> Cell:
        """A checked cell from a host's meshes, spheres and features (build them with
        :mod:`lrplan.model.build`, ``lrplan.build``: ``mesh``, ``sphere``, ``sphere_from_points``,
        ``feature``); the machine defaults to :class:`Turntable`, :class:`Track`, :class:`Sensor`;
        ``settings``: the other fields (home_z_mm, visibility, instrument, budget …)."""
        cell = cls(name=name, turntable=turntable or Turntable(), track=track or Track(),
                   sensor=sensor or Sensor(), features=list(features), spheres=list(spheres),
                   meshes=list(meshes), n_s=n_s, sampling=sampling or Sampling(), **settings)
        return validate_cell(cell)

    @property
    def feature_names(self) -> list[str]:
        return [f.name for f in self.features]

    @property
    def sphere_names(self) -> list[str]:
        return [s.name for s in self.spheres]

    @property
    def n_triangles(self) -> int:
        return sum(m.n_triangles for m in self.meshes)

    def summary(self) -> dict[str, object]:
        kinds: dict[str, int] = {}
        for f in self.features:
            kinds[f.kind] = kinds.get(f.kind, 0) + 1
        return {
            "name": self.name,
            "features": len(self.features),
            "feature_kinds": kinds,
            "points": int(sum(len(f.points_mm) for f in self.features)),
            "spheres": len(self.spheres),
            "meshes": len(self.meshes),
            "triangles_rotating": sum(m.n_triangles for m in self.meshes if m.rotating),
            "triangles_static": sum(m.n_triangles for m in self.meshes if not m.rotating),
            "n_s": self.n_s,
            "z_range_mm": [self.track.z_min_mm, self.track.z_max_mm],
            "theta_range_deg": [self.turntable.theta_min_deg, self.turntable.theta_max_deg],
        }


def feature_points(cell: Cell) -> tuple[FloatArray, FloatArray, IntArray, FloatArray]:
    """All measured points flattened: (points (P,3), normals (P,3), feature index (P,), Δ (P,))."""
    if not cell.features:
        z = np.zeros((0, 3))
        return z, z.copy(), np.zeros(0, dtype=np.int64), np.zeros(0)
    pts = np.concatenate([f.points_mm for f in cell.features]).astype(np.float64)
    nrm = np.concatenate([f.normals for f in cell.features]).astype(np.float64)
    owner = np.repeat(np.arange(len(cell.features)), [len(f.points_mm) for f in cell.features])
    delta = np.array([f.max_incidence_deg for f in cell.features])[owner]
    return pts, nrm, owner.astype(np.int64), delta
