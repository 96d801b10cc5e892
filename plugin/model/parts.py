"""The parts of a cell: its machine, what it inspects, what it holds.

The turntable, vertical track and laser radar (:class:`Turntable`, :class:`Track`,
:class:`Sensor`); the features to inspect (:class:`Feature`, :data:`FEATURE_KINDS`), the
tooling spheres and meshes; the sampling and visibility options. Plain dataclasses over
numpy arrays, gathered by :class:`lrplan.model.cell.Cell` and checked by
:func:`lrplan.model.validation.validate_cell`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..arrays import FloatArray, IntArray
from .requirements import FeatureSource
from .shapes import Nominal

FEATURE_KINDS = ("surface_point", "hole", "cylinder", "plane", "slot", "edge_point", "sphere", "line",
                 "datum_target")


@dataclass
class Turntable:
    """Rotary table: rotation about ``axis_direction`` through ``axis_point_mm``.

    θ is positive counter-clockwise about ``axis_direction`` (right-hand rule).
    """

    axis_point_mm: FloatArray = field(default_factory=lambda: np.zeros(3))
    axis_direction: FloatArray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    theta_min_deg: float = -180.0
    theta_max_deg: float = 180.0
    continuous: bool = False
    speed_deg_s: float = 10.0


@dataclass
class Track:
    """Vertical linear axis carrying the radar: carriage at ``origin_mm + z * direction``."""

    origin_mm: FloatArray = field(default_factory=lambda: np.array([3000.0, 0.0, 0.0]))
    direction: FloatArray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    z_min_mm: float = 0.0
    z_max_mm: float = 3000.0
    speed_mm_s: float = 100.0


@dataclass
class Sensor:
    """The laser radar head on the carriage.

    ``offset_mm`` is the beam source relative to the carriage point (cell frame).
    Azimuth α = atan2(d_y, d_x) and elevation β = asin(d_z/|d|) of the beam direction
    d, in the cell frame, or in ``frame`` (3×3, rows = sensor x, y, z axes expressed
    in the cell frame) when one is declared.
    """

    offset_mm: FloatArray = field(default_factory=lambda: np.zeros(3))
    range_min_mm: float = 500.0
    range_max_mm: float = 30000.0
    azimuth_min_deg: float = -180.0
    azimuth_max_deg: float = 180.0
    elevation_min_deg: float = -45.0
    elevation_max_deg: float = 45.0
    time_per_sphere_s: float = 10.0
    time_per_point_s: float = 1.0
    frame: FloatArray | None = None


@dataclass
class Feature:
    """A feature to inspect: one or more measured points, each with a unit normal.

    Points and normals are in the table frame (mm). ``max_incidence_deg`` is Δ: the
    largest allowed angle between the normal and the direction to the beam source.
    A multi-point feature (hole, plane, slot) is covered only if all points pass.
    ``nominal`` is what the feature is (its shape and nominal geometry, table frame;
    None when only the points are known) and ``source`` where it came from.
    """

    name: str
    kind: str
    points_mm: FloatArray  # (P, 3)
    normals: FloatArray  # (P, 3)
    max_incidence_deg: float = 45.0
    nominal: Nominal | None = None
    source: FeatureSource = field(default_factory=FeatureSource)
    #: the points were derived by lrplan from ``nominal`` (lrplan.model.strategy), not given:
    #: off the part they are re-derived, where given points are an error
    derived: bool = False


@dataclass
class ToolingSphere:
    """A precision tooling sphere on the fixture (centre in the table frame, mm)."""

    name: str
    center_mm: FloatArray
    radius_mm: float = 19.05


@dataclass
class MeshPart:
    """A triangle mesh: rotating (on the table, table frame) or static (cell frame)."""

    name: str
    vertices_mm: FloatArray  # (V, 3)
    faces: IntArray  # (F, 3)
    rotating: bool = True

    @property
    def n_triangles(self) -> int:
        return int(self.faces.shape[0])


@dataclass
class Sampling:
    """Uniform sampling of the configuration space (z, θ).

    Either steps (default 10 mm and 10°) or sample counts per axis (the paper's
    "samples per axis"); counts win when given. With ``adaptive`` that grid is the coarse
    start of adaptive sampling, refined down to ``finest_z_mm`` × ``finest_theta_deg``.
    """

    z_step_mm: float = 10.0
    theta_step_deg: float = 10.0
    n_z: int | None = None
    n_theta: int | None = None
    adaptive: bool = False
    finest_z_mm: float = 1.0
    finest_theta_deg: float = 0.5


@dataclass
class VisibilityOptions:
    """Tolerances and robustness knobs of the visibility tests (docs/model.md defaults)."""

    target_tolerance_mm: float = 0.1
    sphere_rays: int = 6
    sphere_ray_angle_deg: float = 45.0
    robust: bool = False
    robust_rays: int = 4
    robust_radius_mm: float = 1.0
    #: a given target off the part is an error (lrplan.visibility.onpart); False only warns, for
    #: synthetic cells whose points are not on their meshes (derived points are placed either way)
    points_on_part: bool = True
