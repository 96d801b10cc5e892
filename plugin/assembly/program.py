"""The measurement program: ordered stations with their sphere and feature measurements.

A :class:`Program` is made of plain Python values (str, float, int, tuples) so it
compares with ``==``, serialises losslessly and reads back from every exporter that
has a reader. Units: mm, degrees, seconds. Station positions are in the cell frame;
nominal features and spheres are in the table frame (θ = 0).
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
import weakref
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..arrays import FloatArray, IntArray
from ..model.cell import (
    Cell,
    Characteristic,
    Datum,
    DatumReferenceFrame,
    FeatureSource,
    Nominal,
    feature_points,
    nominal_fields,
    nominal_from_fields,
)
from ..model.kinematics import beam_angles, beam_sources, motion_of, rotation_matrices, table_to_cell
from ..solve.flow import Solution, gap
from ..visibility.engine import Visibility
from .inputs import cell_inputs

Vec3 = tuple[float, float, float]


NominalValue = float | bool | Vec3 | tuple[Vec3, ...]


@dataclass(frozen=True)
class NominalGeometry:
    """What a feature is: its ``shape`` and nominal fields by name, exactly as the
    :mod:`lrplan.model.cell` nominal of that shape has them (table frame, mm; vectors as
    3-tuples, a plane's extent as a tuple of them; unset fields left out)."""

    shape: str
    fields: tuple[tuple[str, NominalValue], ...]

    @classmethod
    def of(cls, nominal: Nominal) -> NominalGeometry:
        items: list[tuple[str, NominalValue]] = []
        for key, value in nominal_fields(nominal).items():
            if key == "shape" or value is None:
                continue
            if isinstance(value, list):
                value = _vec(value) if value and not isinstance(value[0], list) else _vecs(value)
            items.append((key, value))  # type: ignore[arg-type]
        return cls(nominal.shape, tuple(items))

    def to_nominal(self) -> Nominal:
        """The typed :mod:`lrplan.model.cell` nominal (numpy arrays), for exporters to compute with."""
        return nominal_from_fields({"shape": self.shape, **dict(self.fields)}, where=f"{self.shape} nominal")


@dataclass(frozen=True)
class NominalFeature:
    """A feature's nominal definition (table frame): its hits (the points that determine it;
    for an edge scan, kind "hole"/"slot", the edge points beside which the beams aim) and
    normals, what it is (``nominal``, None when only points are known) and where it came from."""

    name: str
    kind: str
    points_mm: tuple[Vec3, ...]
    normals: tuple[Vec3, ...]
    max_incidence_deg: float
    nominal: NominalGeometry | None = None
    source: FeatureSource = FeatureSource()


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
    angle between the surface normal and the reversed beam (0 for a tooling sphere: the
    beam aimed at the centre meets the sphere's surface at normal incidence).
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
    """A feature measured at a station: one beam per point; incidence_deg is the worst point's.

    Predicted accuracy (:mod:`lrplan.accuracy.uncertainty`, linearised; NaN when not assessed;
    ∞ when the station's registration is ill-conditioned): ``u95_mm`` the 95 % radius of the
    feature's 3-D position error (P(|e| ≤ u95) = 0.95), ``u_k2_worst_mm`` the k = 2 expanded
    uncertainty along its worst direction (2·√λ_max: not a 95 % radius),
    ``normal_u95_mrad`` the 95 % radius of its normal's direction error; ``budget_mm`` its
    budget, a bound on ``u95_mm`` (NaN: none).
    """

    feature: str
    incidence_deg: float
    quality: float
    beams: tuple[Beam, ...]
    u95_mm: float = math.nan
    normal_u95_mrad: float = math.nan
    budget_mm: float = math.nan
    u_k2_worst_mm: float = math.nan


@dataclass(frozen=True)
class Station:
    """One station of the program, in visiting order (``index`` 1-based).

    Registration quality (see :func:`registration_geometry`): ``registration_area_mm2``
    is the largest triangle area (mm², table frame, nominal centres) over the triples of
    the spheres this station registers on (station 1: all it measures; later: the common
    ones), ~0 for nearly collinear spheres; ``registration_depth`` is the number of
    re-registrations between this station's frame and station 1's (0 at station 1).
    Predicted (:mod:`lrplan.accuracy.uncertainty`; NaN when not assessed): ``registration_uncertainty_mm``,
    the 95 % radius of its transform's displacement at the part's worst point (∞:
    ill-conditioned), ``registration_u_k2_worst_mm`` the k = 2 worst-direction figure there, and
    ``registration_condition``, λ_max/λ_min of its registration geometry (∞: collinear).
    ``off_grid``: the station is not a node of the coarse grid (adaptive sampling found it).
    """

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
    registration_area_mm2: float = 0.0
    registration_depth: int = 0
    registration_uncertainty_mm: float = math.nan
    registration_condition: float = math.nan
    off_grid: bool = False
    registration_u_k2_worst_mm: float = math.nan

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
    """What an exporter needs to know of the cell besides the targets (mm, degrees, s).

    ``inputs``: every file the cell was read from (its meshes, feature and sphere files,
    USD layers), so that no exporter replaces one; held in memory only (outputs carry no
    paths: :func:`for_output` drops it, the formats never write it).
    """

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
    inputs: tuple[str, ...] = field(default=(), compare=False, metadata={"output": False})


@dataclass(frozen=True)
class Program:
    """An ordered laser-radar measurement program and the proof that comes with it.

    status: "optimal" (station count proven minimal), "time_limit", "interrupted",
    "empty"; ``partial`` is True when some feature cannot be measured (see ``unreached``).
    cycle_lower_bound_s: proven lower bound on the cycle time of every program with the
    minimal station count; ``cycle_time_proven``: this program's cycle meets it.
    measuring_s is points measured × time per point, as the solver prices it.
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
    stats: tuple[tuple[str, str], ...] = field(default=())  # (name, value as JSON text), see stat_items
    characteristics: tuple[Characteristic, ...] = ()
    datums: tuple[Datum, ...] = ()
    datum_frames: tuple[DatumReferenceFrame, ...] = ()
    cycle_lower_bound_s: float = 0.0
    cycle_time_proven: bool = False

    @property
    def n_stations(self) -> int:
        return len(self.stations)

    @property
    def cycle_gap(self) -> float:
        """Relative gap (cycle − bound) / cycle on the cycle time; 0 when proven."""
        return gap(self.cycle_s, self.cycle_lower_bound_s, self.cycle_time_proven)

    @property
    def partial(self) -> bool:
        return any(u.what == "feature" for u in self.unreached)

    @property
    def station_gap(self) -> float:
        """Relative gap (n − bound) / n on the station count; 0 when proven."""
        return gap(self.n_stations, self.station_lower_bound)

    @property
    def min_registration_area_mm2(self) -> float:
        """The worst station's registration triangle area (mm²); 0 without stations."""
        return min((st.registration_area_mm2 for st in self.stations), default=0.0)


def program_inputs(program: Program) -> list[str]:
    """Every file the program's cell was read from (:attr:`lrplan.assembly.program.CellInfo.inputs`,
    and its source): no exporter may replace one."""
    return [f for f in dict.fromkeys((program.cell.source, *program.cell.inputs)) if f]


# ---------------------------------------------------------------------------
# Registration geometry


def registration_geometry(centres_mm: ArrayLike,
                          measured: Sequence[Sequence[int]]) -> tuple[list[float], list[int]]:
    """Per station (visiting order): registration triangle area (mm²) and chain depth.

    ``centres_mm``: (S, 3) nominal sphere centres, table frame; ``measured[t]``: indices
    of the spheres measured at station t+1. Station t registers on R_t: station 1 on all
    it measures (they set up the frame), station t ≥ 2 on the common spheres (measured
    at an earlier station). The area is max over triples {a, b, c} ⊆ R_t of
    ½·|(b − a) × (c − a)|, 0 when |R_t| < 3. With first(j) the first station measuring
    sphere j, the depth is d_1 = 0 and d_t = 1 + min over j ∈ R_t of d_first(j): the
    fewest re-registrations linking the frame of station t to station 1's through the
    spheres it is registered on. A later station with no common sphere cannot be
    registered and starts its own frame: d_t = 0.
    """
    centres = np.asarray(centres_mm, dtype=np.float64).reshape(-1, 3)
    n_spheres, m = len(centres), len(measured)
    if m == 0:
        return [], []
    member = np.zeros((m, n_spheres), dtype=bool)
    for t, idx in enumerate(measured):
        member[t, np.asarray(list(idx), dtype=np.int64)] = True
    seen_before = np.zeros_like(member)
    seen_before[1:] = np.logical_or.accumulate(member[:-1], axis=0)
    registers = member & seen_before
    registers[0] = member[0]
    # every triple of the spheres any station registers on, areas from one cross product
    used = np.flatnonzero(registers.any(axis=0))
    triples = np.array(list(itertools.combinations(used.tolist(), 3)), dtype=np.int64).reshape(-1, 3)
    a, b, c = (centres[triples[:, k]] for k in range(3))
    tri_area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    valid = registers[:, triples].all(axis=2)  # (stations, triples)
    areas = np.where(valid, tri_area[None, :], 0.0).max(axis=1, initial=0.0)
    first = np.where(member.any(axis=0), np.argmax(member, axis=0), -1)
    depths: list[int] = []
    for t in range(m):  # sequential by definition: a station's depth needs the earlier ones
        stations_of = first[registers[t]]
        depths.append(0 if t == 0 or stations_of.size == 0 else 1 + min(depths[s] for s in stations_of))
    return [float(x) for x in areas], depths


# ---------------------------------------------------------------------------
# Assembly: Cell + Visibility + Solution → Program


def _vec(v: object) -> Vec3:
    a = [float(x) for x in v]  # type: ignore[attr-defined]
    return (a[0], a[1], a[2])


def _vecs(a: object) -> tuple[Vec3, ...]:
    """Rows of 3 numbers as 3-tuples of floats (an (n, 3) array's rows in one ``tolist``)."""
    if isinstance(a, np.ndarray) and a.ndim == 2 and a.shape[1] == 3:
        return tuple(map(tuple, a.astype(np.float64, copy=False).tolist()))
    return tuple(_vec(row) for row in a)  # type: ignore[attr-defined]


def quality_of(incidence_deg: float) -> float:
    """Measurement quality of a beam from its incidence angle: cos δ (1 = head-on)."""
    import math

    return math.cos(math.radians(incidence_deg))


def explain_unreached(reasons: dict[int, str], visibility: Visibility) -> dict[int, str]:
    """Feature index → reason, with the failing test added for features no configuration covers."""
    why_unseen = visibility.unseen_features()
    return {k: f"{r}: {why_unseen[k]}" if k in why_unseen else r for k, r in reasons.items()}


def cell_info(cell: Cell) -> CellInfo:

    tt, tr, se = cell.turntable, cell.track, cell.sensor
    return CellInfo(
        name=cell.name, source=cell.source, n_s=int(cell.n_s),
        home_z_mm=float(cell.home_z_mm), home_theta_deg=float(cell.home_theta_deg),
        table_axis_point_mm=_vec(tt.axis_point_mm), table_axis_direction=_vec(tt.axis_direction),
        table_theta_range_deg=(float(tt.theta_min_deg), float(tt.theta_max_deg)),
        table_continuous=bool(tt.continuous), table_speed_deg_s=float(tt.speed_deg_s),
        track_origin_mm=_vec(tr.origin_mm), track_direction=_vec(tr.direction),
        track_z_range_mm=(float(tr.z_min_mm), float(tr.z_max_mm)), track_speed_mm_s=float(tr.speed_mm_s),
        sensor_offset_mm=_vec(se.offset_mm), sensor_range_mm=(float(se.range_min_mm), float(se.range_max_mm)),
        sensor_azimuth_range_deg=(float(se.azimuth_min_deg), float(se.azimuth_max_deg)),
        sensor_elevation_range_deg=(float(se.elevation_min_deg), float(se.elevation_max_deg)),
        time_per_sphere_s=float(se.time_per_sphere_s), time_per_point_s=float(se.time_per_point_s),
        inputs=tuple(cell_inputs(cell)),
    )


def _feature_measurements(cell: Cell, points: tuple[FloatArray, FloatArray, IntArray], feats: IntArray,
                          theta_deg: float, src: FloatArray) -> tuple[list[FeatureMeasurement], int]:
    """The measurements of features ``feats`` (ascending) from the source ``src`` at table
    angle θ, one beam per point (cell frame), and the number of points measured.
    ``points``: the cell's points, normals and their features (:func:`feature_points`)."""
    pts, nrm, owner = points
    sel = np.isin(owner, feats)
    p_cell = table_to_cell(pts[sel], np.array([theta_deg]), cell.turntable)[0]
    n_cell = (rotation_matrices(np.array([theta_deg]), cell.turntable.axis_direction)[0] @ nrm[sel].T).T
    faz, fel, frg = beam_angles(cell, src, p_cell)
    to_src = (src - p_cell) / np.maximum(frg, 1e-300)[:, None]
    pinc = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", n_cell, to_src), -1.0, 1.0)))
    # the selected points are in feature order (the cell's points are): one block per feature
    bounds = np.searchsorted(owner[sel], feats).tolist() + [int(sel.sum())]
    worst = np.maximum.reduceat(pinc, bounds[:-1]).tolist() if len(feats) else []
    beams = [Beam((x, y, z), a, e, r, i) for (x, y, z), a, e, r, i
             in zip(p_cell.tolist(), faz.tolist(), fel.tolist(), frg.tolist(), pinc.tolist(), strict=True)]
    measurements = [FeatureMeasurement(cell.features[k].name, w, quality_of(w), tuple(beams[lo:hi]))
                    for k, w, lo, hi in zip(feats.tolist(), worst, bounds[:-1], bounds[1:], strict=True)]
    return measurements, int(sel.sum())


def nominal_features(cell: Cell) -> tuple[NominalFeature, ...]:
    """The cell's features as the Program holds them (table frame): their **hits**, the
    points that determine the feature (lrplan.model.strategy.hits: an edge scan's edge
    points; otherwise the targets themselves), with the nominal and the source. The
    beams of a station aim at the targets."""
    from ..model.strategy import hits

    return tuple(NominalFeature(f.name, f.kind, _vecs(hits(f.kind, f.nominal, f.points_mm)), _vecs(f.normals),
                                float(f.max_incidence_deg),
                                None if f.nominal is None else NominalGeometry.of(f.nominal), f.source)
                 for f in cell.features)


def assemble(cell: Cell, visibility: Visibility, solution: Solution,
             off_grid: ArrayLike | None = None) -> Program:
    """Build the Program from the solver's ordered stations.

    ``off_grid`` (N,) bool marks the configurations that are not on the coarse grid
    (adaptive sampling); their stations get ``Station.off_grid``.

    At each station all seen spheres are measured (the ones measured before are marked
    common); each covered feature is measured at the chosen station that sees it at the
    smallest (worst-point) incidence angle.
    """
    conf = visibility.configurations
    order = np.asarray(solution.stations, dtype=np.int64)
    m = len(order)
    motion = motion_of(cell, conf)
    travel = motion.travel(order)  # home = node 0
    legs = travel[np.arange(m), np.arange(1, m + 1)]  # leg into each station, from home or the previous one
    back = float(travel[m, 0]) if m else 0.0

    # Feature assignment: the chosen station with the smallest incidence among those covering it.
    if m:
        inc = np.where(visibility.coverage[order], visibility.incidence_deg[order].astype(np.float64), np.inf)
        best = np.argmin(inc, axis=0)
        covered = np.isfinite(inc[best, np.arange(inc.shape[1])])
    else:
        best = np.zeros(len(cell.features), dtype=np.int64)
        covered = np.zeros(len(cell.features), dtype=bool)

    sphere_centres = np.array([s.center_mm for s in cell.spheres], dtype=np.float64).reshape(-1, 3)
    reg_area, reg_depth = registration_geometry(
        sphere_centres, [np.flatnonzero(visibility.spheres[c]).tolist() for c in order])
    stations: list[Station] = []
    seen_before = np.zeros(len(cell.spheres), dtype=bool)
    points = feature_points(cell)[:3]
    for t, c in enumerate(order):
        z, th = float(conf.z_mm[c]), float(conf.theta_deg[c])
        src = beam_sources(cell, np.array([z]))[0]
        measured = np.flatnonzero(visibility.spheres[c])
        centres = table_to_cell(sphere_centres[measured], np.array([th]), cell.turntable)[0]
        az, el, rg = beam_angles(cell, src, centres)
        spheres = tuple(
            SphereMeasurement(cell.spheres[j].name, bool(seen_before[j]),
                              Beam(_vec(centres[q]), float(az[q]), float(el[q]), float(rg[q]), 0.0))
            for q, j in enumerate(measured)
        )
        seen_before[measured] = True
        measurements, n_points = _feature_measurements(cell, points, np.flatnonzero(covered & (best == t)),
                                                       th, src)
        stations.append(Station(
            index=t + 1, configuration=int(c), z_mm=z, theta_deg=th, source_mm=_vec(src),
            spheres=spheres, features=tuple(measurements), travel_s=float(legs[t]),
            calibration_s=float(len(measured) * cell.sensor.time_per_sphere_s),
            measuring_s=float(n_points * cell.sensor.time_per_point_s),
            registration_area_mm2=reg_area[t], registration_depth=reg_depth[t],
            off_grid=bool(off_grid is not None and np.asarray(off_grid)[c]),
        ))

    unreached = [Unreached(cell.features[k].name, "feature", reason)
                 for k, reason in sorted(explain_unreached(solution.unreachable, visibility).items())]
    unreached += [Unreached(cell.spheres[j].name, "sphere", reason)
                  for j, reason in sorted(visibility.unseen_spheres().items())]
    travel_s = float(legs.sum()) + back
    calibration_s = float(sum(s.calibration_s for s in stations))
    measuring_s = float(sum(s.measuring_s for s in stations))
    stats = stat_items({**visibility.stats, **solution.stats})
    return Program(
        cell=cell_info(cell),
        features=nominal_features(cell),
        spheres=tuple(NominalSphere(s.name, _vec(s.center_mm), float(s.radius_mm)) for s in cell.spheres),
        stations=tuple(stations),
        unreached=tuple(unreached),
        status=solution.status,
        method=solution.method,
        station_lower_bound=int(solution.station_lower_bound),
        stations_proven=bool(solution.stations_proven),
        sequence_proven=bool(solution.sequence_proven),
        travel_s=travel_s,
        travel_lower_bound_s=float(solution.travel_lower_bound_s),
        calibration_s=calibration_s,
        measuring_s=measuring_s,
        cycle_s=travel_s + calibration_s + measuring_s,
        quality=float(sum(fm.quality for s in stations for fm in s.features)),
        stats=stats,
        characteristics=tuple(cell.characteristics),
        datums=tuple(cell.datums),
        datum_frames=tuple(cell.datum_frames),
        cycle_lower_bound_s=float(min(solution.cycle_lower_bound_s,
                                      travel_s + calibration_s + measuring_s)),
        cycle_time_proven=bool(solution.cycle_time_proven),
    )


def check_program(program: Program) -> list[str]:
    """Independent checks of a program's invariants; returns the problems found (empty = ok).

    The N_s rule with the union of all spheres measured so far, every feature measured
    at most once, the stations' registration area/depth matching their spheres, and the
    totals adding up.
    """
    problems: list[str] = []
    n_s = program.cell.n_s
    so_far: set[str] = set()
    measured: set[str] = set()
    for st in program.stations:
        names = {s.sphere for s in st.spheres}
        common = names & so_far
        need = n_s if st.index > 1 else 0
        if st.index == 1 and len(names) < n_s:
            problems.append(f"station 1 measures {len(names)} spheres, fewer than N_s = {n_s}")
        if st.index > 1 and len(common) < need:
            problems.append(f"station {st.index} shares {len(common)} spheres with the earlier ones, "
                            f"fewer than N_s = {n_s}")
        if {s.sphere for s in st.spheres if s.common} != common:
            problems.append(f"station {st.index}: common spheres marked wrongly")
        so_far |= names
        for fm in st.features:
            if fm.feature in measured:
                problems.append(f"feature {fm.feature!r} measured twice")
            measured.add(fm.feature)
    index = {s.name: j for j, s in enumerate(program.spheres)}
    if all(sm.sphere in index for st in program.stations for sm in st.spheres):
        areas, depths = registration_geometry(
            [s.center_mm for s in program.spheres],
            [[index[sm.sphere] for sm in st.spheres] for st in program.stations])
        for st, area, depth in zip(program.stations, areas, depths, strict=True):
            # written programs hold centres to 0.001 mm (for_output): allow what that moves an area
            slack = 1e-9 * max(1.0, area) + 4 * 10.0 ** -PRECISION_MM * math.sqrt(max(area, 0.0))
            if abs(st.registration_area_mm2 - area) > slack or st.registration_depth != depth:
                problems.append(f"station {st.index}: registration area/depth {st.registration_area_mm2}/"
                                f"{st.registration_depth}, the spheres give {area}/{depth}")
    else:
        problems.append("a station measures a sphere that is not defined")
    total = program.travel_s + program.calibration_s + program.measuring_s
    # each total is rounded to 0.01 s in written programs: the sum may be off by 1.5 of that
    if abs(total - program.cycle_s) > 1e-6 * max(1.0, total) + 1.5 * 10.0 ** -PRECISION_S:
        problems.append("cycle time is not travel + calibration + measuring")
    return problems


# ---------------------------------------------------------------------------
# What the text outputs write: rounded numbers, no wall-clock stats, no absolute paths

# Precision of the numbers in text outputs, by the unit the field name ends with
PRECISION_MM = 3  # 0.001 mm (also mm² areas)
PRECISION_DEG = 3  # 0.001°
PRECISION_S = 2  # 0.01 s
PRECISION_UNITLESS = 9  # unit vectors (normals, directions) and qualities
PRECISION_UNCERTAINTY_MM = 6  # predicted uncertainties and budgets (µm-sized): 0.001 µm
# stats that measure this run, not the program: its wall clock (``seconds…``, ``…_seconds``,
# ``…per_second``, ``timings_s``, ``alternatives_s``), the process state (a scene cache hit),
# and how far a time-budgeted search got before its budget ran out (the cycle-time search's
# ``alternatives`` and ``enumerated`` counts). Never written, so outputs are reproducible.
WALL_CLOCK_STATS = ("timings_s", "alternatives_s", "scene_from_cache", "alternatives", "enumerated")


def run_dependent(key: str) -> bool:
    """Whether a stat measures this run rather than the program (see WALL_CLOCK_STATS)."""
    return (key in WALL_CLOCK_STATS or key.startswith("seconds") or key.endswith("_seconds")
            or key.endswith("per_second"))


@functools.cache
def _decimals(name: str) -> int:
    if name.startswith(("u95_", "budget_", "registration_uncertainty_", "u_k2_", "registration_u_k2_")):
        return PRECISION_UNCERTAINTY_MM
    if name.endswith(("_deg_s", "_mm_s")):  # speeds: the precision of their length/angle
        return PRECISION_MM
    if name.endswith("_s"):
        return PRECISION_S
    if name.endswith("_deg") or "_deg_" in name:
        return PRECISION_DEG
    if name.endswith(("_mm", "_mm2")) or "_mm_" in name:
        return PRECISION_MM
    return PRECISION_UNITLESS


def _round_value(value: object, decimals: int) -> object:
    t = type(value)
    if t is float:  # the common cases first, by exact type (bool and int are never rounded)
        if math.isfinite(value):  # type: ignore[arg-type]
            r = round(value, decimals)  # type: ignore[call-overload]
            return 0.0 if r == 0 else r  # no "-0.0"
        return value
    if t is tuple:
        if value and all(type(v) is float for v in value):  # type: ignore[attr-defined]  # a vector
            return tuple([(0.0 if (r := round(v, decimals)) == 0 else r) if math.isfinite(v) else v
                          for v in value])  # type: ignore[attr-defined]
        return tuple([_round_value(v, decimals) for v in value])  # type: ignore[attr-defined]
    if t is str or t is int or t is bool or value is None:
        return value
    if isinstance(value, tuple):
        return tuple(_round_value(v, decimals) for v in value)
    if isinstance(value, bool) or isinstance(value, int | str):
        return value
    if isinstance(value, float):  # a float subclass (numpy float64)
        r = round(value, decimals) if math.isfinite(value) else value
        return 0.0 if r == 0 else r
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return _round_dataclass(value)
    return value


@functools.cache
def _rounding_of(cls: Any) -> tuple[tuple[tuple[str, int], ...], bool]:
    """A dataclass's fields with their decimals, and whether it is built positionally from
    them (every field an init field, no ``__post_init__``: what :func:`dataclasses.replace`
    would do, without its per-call field inspection)."""
    fields = dataclasses.fields(cls)
    positional = all(f.init for f in fields) and not hasattr(cls, "__post_init__")
    return tuple((f.name, _decimals(f.name)) for f in fields), positional


def _round_dataclass(obj: Any) -> Any:
    if isinstance(obj, Characteristic | Datum | DatumReferenceFrame | FeatureSource):
        return obj  # input values, kept exactly as given
    if isinstance(obj, NominalGeometry):
        return NominalGeometry(obj.shape, tuple((k, _round_value(v, _decimals(k)))  # type: ignore[misc]
                                                for k, v in obj.fields))
    fields, positional = _rounding_of(obj.__class__)
    if positional:
        return type(obj)(*[_round_value(getattr(obj, name), d) for name, d in fields])
    changes = {name: _round_value(getattr(obj, name), d) for name, d in fields}
    return dataclasses.replace(obj, **changes)


def stat_items(stats: dict[str, object]) -> tuple[tuple[str, str], ...]:
    """Stats as Program holds them: sorted (name, value as canonical JSON text), typed values
    (numbers, booleans, strings, lists, nested objects), wall-clock figures left out."""
    import json

    def plain(v: object) -> object:
        if isinstance(v, dict):
            return {str(k): plain(x) for k, x in v.items() if not run_dependent(str(k))}
        if isinstance(v, list | tuple):
            return [plain(x) for x in v]
        if isinstance(v, np.ndarray):
            return plain(v.tolist())
        if isinstance(v, np.generic):
            return plain(v.item())
        if isinstance(v, float) and not np.isfinite(v):
            return None if np.isnan(v) else ("Infinity" if v > 0 else "-Infinity")
        return v

    return tuple(sorted((str(k), json.dumps(plain(v), sort_keys=True, ensure_ascii=False, allow_nan=False))
                        for k, v in stats.items() if not run_dependent(str(k))))


def for_output(program: Program) -> Program:
    """The program as the text exporters write it: lengths to 0.001 mm (predicted
    uncertainties and budgets, ``u95_*``/``budget_*``/``registration_uncertainty_*``, to
    0.000001 mm), angles to 0.001°,
    times to 0.01 s, unit vectors and qualities to 1e-9 (by field name suffix:
    ``_mm``, ``_deg``, ``_s``); the characteristics as read; the cell source as a file
    name, never an absolute path. Idempotent, so a reader gives back exactly this."""
    from ..model.cell import source_file

    cached = _OUTPUT_CACHE.get(id(program))
    if cached is not None and cached[0]() is program:
        return cached[1]
    out = _round_dataclass(program)
    source = source_file(program.cell.source) if program.cell.source else ""
    info = dataclasses.replace(out.cell, source=source, inputs=())
    rounded = dataclasses.replace(out, cell=info)
    # each exporter of one `plan -o A -o B` asks for the same program: round it once
    # (Program is frozen; the weak reference tells a reused id from the same program)
    # and the rounded program is its own rounding (idempotent): an exporter that hashes the
    # program it has rounded (the run identity) does not round it again
    _OUTPUT_CACHE.clear()
    for key in (program, rounded):
        _OUTPUT_CACHE[id(key)] = (weakref.ref(key, lambda _: _OUTPUT_CACHE.clear()), rounded)
    return rounded


_OUTPUT_CACHE: dict[int, tuple[weakref.ref[Program], Program]] = {}
