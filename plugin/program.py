"""The measurement program: ordered stations with their sphere and feature measurements.

A :class:`Program` is made of plain Python values (str, float, int, tuples) so it
compares with ``==``, serialises losslessly and reads back from every exporter that
has a reader. Units: mm, degrees, seconds. Station positions are in the cell frame;
nominal features and spheres are in the table frame (θ = 0).
"""

from __future__ import annotations

from dataclasses import dataclass, field

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class NominalFeature:
    """A feature's nominal definition (table frame)."""

    name: str
    kind: str
    points_mm: tuple[Vec3, ...]
    normals: tuple[Vec3, ...]
    max_incidence_deg: float


@dataclass(frozen=True)
class NominalSphere:
    """A tooling sphere's nominal definition (table frame)."""

    name: str
    center_mm: Vec3
    radius_mm: float


@dataclass(frozen=True)
class Beam:
    """One beam from the source to a target at a station (cell frame).

    target_mm: the aimed point in the cell frame at this station; azimuth/elevation in
    the sensor frame (degrees); range_mm the source-target distance; incidence_deg the
    angle between the surface normal and the reversed beam (NaN for spheres' centres).
    """

    target_mm: Vec3
    azimuth_deg: float
    elevation_deg: float
    range_mm: float
    incidence_deg: float


@dataclass(frozen=True)
class SphereMeasurement:
    """A tooling sphere measured at a station; ``common``: it was measured before (registration)."""

    sphere: str
    common: bool
    beam: Beam


@dataclass(frozen=True)
class FeatureMeasurement:
    """A feature measured at a station: one beam per point; incidence_deg is the worst point's."""

    feature: str
    incidence_deg: float
    quality: float
    beams: tuple[Beam, ...]


@dataclass(frozen=True)
class Station:
    """One station of the program, in visiting order (``index`` 1-based)."""

    index: int
    configuration: int
    z_mm: float
    theta_deg: float
    source_mm: Vec3
    spheres: tuple[SphereMeasurement, ...]
    features: tuple[FeatureMeasurement, ...]
    travel_s: float
    calibration_s: float
    measuring_s: float

    @property
    def common_spheres(self) -> tuple[str, ...]:
        return tuple(s.sphere for s in self.spheres if s.common)


@dataclass(frozen=True)
class Unreached:
    """A feature or sphere the program cannot measure, with the reason."""

    name: str
    what: str  # "feature" or "sphere"
    reason: str


@dataclass(frozen=True)
class CellInfo:
    """What an exporter needs to know of the cell besides the targets (mm, degrees, s)."""

    name: str
    source: str
    n_s: int
    home_z_mm: float
    home_theta_deg: float
    table_axis_point_mm: Vec3
    table_axis_direction: Vec3
    table_theta_range_deg: tuple[float, float]
    table_continuous: bool
    table_speed_deg_s: float
    track_origin_mm: Vec3
    track_direction: Vec3
    track_z_range_mm: tuple[float, float]
    track_speed_mm_s: float
    sensor_offset_mm: Vec3
    sensor_range_mm: tuple[float, float]
    sensor_azimuth_range_deg: tuple[float, float]
    sensor_elevation_range_deg: tuple[float, float]
    time_per_sphere_s: float
    time_per_point_s: float


@dataclass(frozen=True)
class Program:
    """An ordered laser-radar measurement program and the proof that comes with it.

    status: "optimal" (station count proven minimal), "time_limit", "interrupted",
    "empty"; ``partial`` is True when some feature cannot be measured (see ``unreached``).
    """

    cell: CellInfo
    features: tuple[NominalFeature, ...]
    spheres: tuple[NominalSphere, ...]
    stations: tuple[Station, ...]
    unreached: tuple[Unreached, ...]
    status: str
    method: str
    station_lower_bound: int
    stations_proven: bool
    sequence_proven: bool
    travel_s: float
    travel_lower_bound_s: float
    calibration_s: float
    measuring_s: float
    cycle_s: float
    quality: float
    stats: tuple[tuple[str, str], ...] = field(default=())

    @property
    def n_stations(self) -> int:
        return len(self.stations)

    @property
    def partial(self) -> bool:
        return any(u.what == "feature" for u in self.unreached)

    @property
    def station_gap(self) -> float:
        n = self.n_stations
        return 0.0 if n == 0 else max(0.0, (n - self.station_lower_bound) / n)
