"""Checking a cell: :func:`validate_cell` and :func:`require_features`.

Every setting, feature, sphere, mesh and requirement of a cell is checked here, in the
order the errors are reported; a :class:`~lrplan.errors.CellError` names the first
offending item (``Item``), what is wrong and what to do. Directions are normalised in
place. The checks read a cell through :class:`CellLike` (a
:class:`~lrplan.model.cell.Cell` is one), so that ``Cell.from_arrays`` can check the cell
it builds.
"""

from __future__ import annotations

from dataclasses import fields
from typing import Protocol, TypeVar

import numpy as np
from numpy.typing import ArrayLike

from ..arrays import FloatArray
from ..errors import CellError, Item
from .instrument import (
    Budget,
    Instrument,
    Registration,
    validate_budget,
    validate_instrument,
    validate_registration,
)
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
from .requirements import Characteristic, Datum, DatumReferenceFrame
from .shapes import (
    ANGLE_FIELDS,
    DIRECTION_FIELDS,
    NOMINAL_POINT_TOLERANCE_MM,
    SCALAR_FIELDS,
    SIZE_FIELDS,
    CylinderNominal,
    LineNominal,
    Nominal,
    nominal_deviation_mm,
)


class CellLike(Protocol):
    """What the checks read and normalise of a cell (:class:`lrplan.model.cell.Cell`)."""

    name: str
    turntable: Turntable
    track: Track
    sensor: Sensor
    features: list[Feature]
    spheres: list[ToolingSphere]
    meshes: list[MeshPart]
    n_s: int
    home_z_mm: float
    home_theta_deg: float
    sampling: Sampling
    visibility: VisibilityOptions
    source: str
    characteristics: list[Characteristic]
    datums: list[Datum]
    datum_frames: list[DatumReferenceFrame]
    instrument: Instrument
    budget: Budget
    registration: Registration

    @property
    def feature_names(self) -> list[str]: ...

    @property
    def sphere_names(self) -> list[str]: ...

    @property
    def n_triangles(self) -> int: ...


C = TypeVar("C", bound=CellLike)


def _vec3(value: object, what: str) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.shape != (3,):
        raise CellError(f"expected 3 numbers, got {arr.size}", where=what)
    return arr


def _where(cell: CellLike, item: Item | str) -> str:
    return f"{cell.source}: {item}" if cell.source else str(item)


def _error(cell: CellLike, item: Item | str, message: str, hint: str | None = None) -> CellError:
    """A CellError about ``item`` (a cell setting's label, or a named item) of ``cell``."""
    it = item if isinstance(item, Item) else Item("key", item)
    return CellError(message, where=_where(cell, it), hint=hint, item=it)


#: No coordinate, length or range in a cell exceeds this (1000 km): larger finite values
#: overflow squared distances and float32 ray casting, and are always a mistake.
MAX_LENGTH_MM = 1e9


def _bounded(values: object, what: Item | str, cell: CellLike) -> None:
    v = np.asarray(values, dtype=np.float64)
    if v.size and np.all(np.isfinite(v)) and float(np.abs(v).max()) > MAX_LENGTH_MM:
        raise _error(cell, what, f"{float(np.abs(v).max()):.3g} mm is beyond the {MAX_LENGTH_MM:.0e} mm "
                     "any cell can span", hint="check the value and its units")


def _positive(value: float, what: str, cell: CellLike) -> None:
    if not (np.isfinite(value) and value > 0):
        raise _error(cell, what, f"must be a positive number, got {value!r}")


def _unit(vec: FloatArray, what: str, cell: CellLike) -> FloatArray:
    v = np.asarray(vec, dtype=np.float64)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise _error(cell, what, f"must be 3 finite numbers, got {v.tolist()!r}")
    u, n = _directions(v[None, :])
    if n[0] < 1e-12:
        raise _error(cell, what, "is a zero vector; give a direction")
    return u[0]


def _directions(rows: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Unit vectors of finite (n, 3) rows and their lengths. Each row is scaled by its
    largest component first, so a huge finite vector (1e300) gives its direction, not an
    overflowed length and a zero vector; a zero row stays zero with length 0."""
    scale = np.abs(rows).max(axis=1, initial=0.0)
    safe = np.where(scale > 0.0, scale, 1.0)[:, None]
    norm = np.linalg.norm(rows / safe, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        unit = np.where(norm[:, None] > 0.0, rows / safe / norm[:, None], 0.0)
    with np.errstate(over="ignore"):
        return unit, scale * norm


def validate_cell(cell: C) -> C:
    """Check a cell and normalise its directions in place; return it.

    Raises :class:`CellError` naming the first offending item.
    """
    _validate_machine(cell)
    seen: dict[str, str] = {}
    _validate_features(cell, seen)
    _validate_spheres_and_meshes(cell, seen)
    _validate_characteristics(cell)
    validate_instrument(cell.instrument, _where(cell, "accuracy.instrument"))
    validate_budget(cell.budget, cell.feature_names, _where(cell, "accuracy"))
    validate_registration(cell.registration, cell.sphere_names, _where(cell, "accuracy.registration"))
    return cell


def require_features(cell: C) -> C:
    """The cell has something to inspect, or a CellError saying how to give it (what
    ``check`` and ``plan`` need; a cell of geometry alone is still a valid :class:`Cell`)."""
    if not cell.features:
        raise _error(cell, "features", "the cell has no features to inspect",
                     hint="add features (a features file: QIF, CSV, YAML; prims with LrInspectionFeatureAPI "
                          "in USD; Cell.from_arrays(features=...) in code) before check or plan")
    return cell


def _validate_machine(cell: CellLike) -> None:
    """The turntable, track, sensor, sampling, visibility options and home."""
    tt, tr, se = cell.turntable, cell.track, cell.sensor
    tt.axis_direction = _unit(tt.axis_direction, "turntable.axis_direction", cell)
    tt.axis_point_mm = _vec3(tt.axis_point_mm, _where(cell, "turntable.axis_point_mm"))
    tr.direction = _unit(tr.direction, "track.direction", cell)
    tr.origin_mm = _vec3(tr.origin_mm, _where(cell, "track.origin_mm"))
    se.offset_mm = _vec3(se.offset_mm, _where(cell, "sensor.offset_mm"))
    if not np.all(np.isfinite(tt.axis_point_mm)):
        raise _error(cell, "turntable.axis_point_mm", "must be finite")
    for name, lo, hi in (
        ("turntable.theta range", tt.theta_min_deg, tt.theta_max_deg),
        ("track.z range", tr.z_min_mm, tr.z_max_mm),
        ("sensor range", se.range_min_mm, se.range_max_mm),
        ("sensor azimuth limits", se.azimuth_min_deg, se.azimuth_max_deg),
        ("sensor elevation limits", se.elevation_min_deg, se.elevation_max_deg),
    ):
        if not (np.isfinite(lo) and np.isfinite(hi)) or hi < lo:
            raise _error(cell, name, f"is inverted or not finite: [{lo}, {hi}]",
                         hint="give the minimum first")
    for what, lengths in (("turntable.axis_point_mm", tt.axis_point_mm), ("track.origin_mm", tr.origin_mm),
                          ("sensor.offset_mm", se.offset_mm), ("track.z range", [tr.z_min_mm, tr.z_max_mm]),
                          ("sensor range", [se.range_min_mm, se.range_max_mm])):
        _bounded(lengths, what, cell)
    if tt.theta_max_deg - tt.theta_min_deg > 360.0 + 1e-9:
        raise _error(cell, "turntable.theta range", "spans more than 360°")
    if se.range_min_mm < 0:
        raise _error(cell, "sensor range", "minimum range is negative")
    _positive(tt.speed_deg_s, "turntable.speed_deg_s", cell)
    _positive(tr.speed_mm_s, "track.speed_mm_s", cell)
    for what, t in (
        ("sensor.time_per_sphere_s", se.time_per_sphere_s),
        ("sensor.time_per_point_s", se.time_per_point_s),
    ):
        if not (np.isfinite(t) and t >= 0):
            raise _error(cell, what, f"must be ≥ 0, got {t!r}")
    if se.frame is not None:
        fr = np.asarray(se.frame, dtype=np.float64)
        if fr.shape != (3, 3) or not np.allclose(fr @ fr.T, np.eye(3), atol=1e-6):
            raise _error(cell, "sensor.frame", "must be a 3×3 orthonormal matrix (rows = sensor axes)")
        se.frame = fr
    if not (isinstance(cell.n_s, int | np.integer) and cell.n_s >= 1):
        raise _error(cell, "n_s", f"must be a positive integer, got {cell.n_s!r}")
    sm = cell.sampling
    if sm.n_z is None:
        _positive(sm.z_step_mm, "sampling.z_step_mm", cell)
    elif sm.n_z < 1:
        raise _error(cell, "sampling.n_z", "must be ≥ 1")
    if sm.n_theta is None:
        _positive(sm.theta_step_deg, "sampling.theta_step_deg", cell)
    elif sm.n_theta < 1:
        raise _error(cell, "sampling.n_theta", "must be ≥ 1")
    _positive(sm.finest_z_mm, "sampling.finest_z_mm", cell)
    _positive(sm.finest_theta_deg, "sampling.finest_theta_deg", cell)
    vo = cell.visibility
    if not (vo.target_tolerance_mm >= 0):
        raise _error(cell, "visibility.target_tolerance_mm", "must be ≥ 0")
    if not (0 <= vo.sphere_ray_angle_deg < 90):
        raise _error(cell, "visibility.sphere_ray_angle_deg", "must be in [0°, 90°)")

    if not (tr.z_min_mm <= cell.home_z_mm <= tr.z_max_mm):
        raise _error(cell, "home", f"home z {cell.home_z_mm} mm is outside the track range "
                     f"[{tr.z_min_mm}, {tr.z_max_mm}]")
    if not (tt.theta_min_deg <= cell.home_theta_deg <= tt.theta_max_deg):
        raise _error(cell, "home", f"home θ {cell.home_theta_deg}° is outside the table range "
                     f"[{tt.theta_min_deg}, {tt.theta_max_deg}]")

def _rows3(values: ArrayLike) -> FloatArray:
    return np.asarray(values, dtype=np.float64).reshape(-1, 3) if np.size(values) else np.zeros((0, 3))


def _feature_label(f: Feature, i: int) -> Item:
    return Item("feature", f.name if f.name and isinstance(f.name, str) else i)


def _check_feature_numbers(cell: CellLike, f: Feature, i: int, pts: FloatArray, nrm: FloatArray) -> None:
    """One feature's numeric checks, in the order their errors are reported."""
    label = _feature_label(f, i)
    if not np.all(np.isfinite(pts)):
        raise _error(cell, label, "has a non-finite point")
    if not np.all(np.isfinite(nrm)):
        raise _error(cell, label, "has a non-finite normal")
    _bounded(pts, label, cell)
    if np.any(_directions(nrm)[1] < 1e-9):
        raise _error(cell, label, "has a zero normal", hint="give the outward surface normal")
    d = f.max_incidence_deg
    if not (np.isfinite(d) and 0.0 < d < 90.0):
        raise _error(cell, label, f"maximum incidence angle Δ = {d!r}° is outside (0°, 90°)")


def _feature_shapes(cell: CellLike, seen: dict[str, str]) -> list[tuple[FloatArray, FloatArray]]:
    """Names, kinds and point/normal counts; the features' points and normals as (n, 3) arrays.
    A structural error at feature i is raised after the numeric checks of features < i, so
    the first offending feature is reported whatever is wrong with it."""
    rows: list[tuple[FloatArray, FloatArray]] = []
    for i, f in enumerate(cell.features):
        label = _feature_label(f, i)
        problem: tuple[Item, str, str | None] | None = None
        if not f.name or not isinstance(f.name, str):
            problem = (label, "has no name", "every feature needs a unique name")
        elif f.name in seen:
            problem = (Item("feature", f.name, occurrence=1), "duplicate name", "names must be unique")
        elif f.kind not in FEATURE_KINDS:
            problem = (label, f"unknown type {f.kind!r}", f"use one of {', '.join(FEATURE_KINDS)}")
        pts, nrm = _rows3(f.points_mm), _rows3(f.normals)
        if problem is None and len(pts) == 0:
            problem = (label, "has no points", None)
        elif problem is None and nrm.shape != pts.shape:
            problem = (label, f"has {len(pts)} points but {len(nrm)} normals", None)
        if problem is not None:
            _unit_normals(cell, rows)
            raise _error(cell, *problem)
        seen[f.name] = "feature"
        rows.append((pts, nrm))
    return rows


def _unit_normals(cell: CellLike, rows: list[tuple[FloatArray, FloatArray]]) -> FloatArray:
    """The numeric checks of the first ``len(rows)`` features, on all their points at once
    (one by one only to name the first bad feature); their normals made unit, stacked."""
    if not rows:
        return np.zeros((0, 3))
    points = np.concatenate([p for p, _ in rows])
    normals = np.concatenate([n for _, n in rows])
    with np.errstate(invalid="ignore"):  # non-finite normals are reported below
        unit, lengths = _directions(normals)
    deltas = np.array([f.max_incidence_deg for f in cell.features[:len(rows)]], dtype=np.float64)
    with np.errstate(invalid="ignore"):
        fine = (bool(np.isfinite(points).all()) and bool(np.isfinite(normals).all())
                and float(np.abs(points).max(initial=0.0)) <= MAX_LENGTH_MM and bool((lengths >= 1e-9).all())
                and bool(((deltas > 0.0) & (deltas < 90.0)).all()))
    if not fine:
        for i, (p, n) in enumerate(rows):
            _check_feature_numbers(cell, cell.features[i], i, p, n)
    return unit


def _validate_features(cell: CellLike, seen: dict[str, str]) -> None:
    rows = _feature_shapes(cell, seen)
    if not rows:
        return
    unit = _unit_normals(cell, rows)
    ends = np.cumsum([len(p) for p, _ in rows])[:-1]
    for i, (f, (pts, _), nrm) in enumerate(zip(cell.features, rows, np.split(unit, ends), strict=True)):
        f.points_mm = pts
        f.normals = nrm
        if f.nominal is not None:
            _validate_nominal_points(cell, f, _feature_label(f, i))


def _validate_nominal_points(cell: CellLike, f: Feature, label: Item) -> None:
    assert f.nominal is not None
    _validate_nominal(f.nominal, cell, label)
    dev = nominal_deviation_mm(f.nominal, f.points_mm)
    worst = int(np.argmax(dev))
    if dev[worst] > NOMINAL_POINT_TOLERANCE_MM:
        pts = f.points_mm
        raise CellError(
            f"point {worst + 1} {np.round(pts[worst], 3).tolist()} is {dev[worst]:.3f} mm off its "
            f"{f.nominal.shape} nominal (tolerance {NOMINAL_POINT_TOLERANCE_MM} mm)",
            where=_where(cell, label),
            hint="the points contradict the nominal geometry: fix one of them, or omit the points "
                 "to derive them from the nominal")


def _validate_spheres_and_meshes(cell: CellLike, seen: dict[str, str]) -> None:
    for i, s in enumerate(cell.spheres):
        label = Item("tooling sphere", s.name if s.name and isinstance(s.name, str) else i)
        if not s.name:
            raise _error(cell, label, "has no name")
        if s.name in seen:
            raise _error(cell, Item("tooling sphere", s.name, occurrence=1),
                         f"duplicate name (also a {seen[s.name]})")
        seen[s.name] = "tooling sphere"
        c = np.asarray(s.center_mm, dtype=np.float64).reshape(-1)
        if c.shape != (3,) or not np.all(np.isfinite(c)):
            raise _error(cell, label, "centre must be 3 finite numbers")
        s.center_mm = c
        if not (np.isfinite(s.radius_mm) and s.radius_mm > 0):
            raise _error(cell, label, f"radius must be positive, got {s.radius_mm!r}")
        _bounded([*c, s.radius_mm], label, cell)
    if len(cell.spheres) < cell.n_s:
        raise _error(cell, "spheres", f"has {len(cell.spheres)} tooling spheres but the "
                     f"{cell.n_s}-sphere rule needs at least {cell.n_s}")
    if not cell.meshes or cell.n_triangles == 0:
        raise _error(cell, "meshes", "the cell has no geometry (no triangles)",
                     hint="add the workpiece and fixture meshes")
    for m in cell.meshes:
        v = np.asarray(m.vertices_mm, dtype=np.float64)
        fc = np.asarray(m.faces, dtype=np.int64)
        if v.ndim != 2 or v.shape[1] != 3 or fc.ndim != 2 or fc.shape[1] != 3:
            raise _error(cell, Item("mesh", m.name), "vertices must be (V,3) and faces (F,3)")
        if not np.all(np.isfinite(v)):
            raise _error(cell, Item("mesh", m.name), "has non-finite vertices")
        _bounded(v, Item("mesh", m.name), cell)
        if fc.size and (fc.min() < 0 or fc.max() >= len(v)):
            raise _error(cell, Item("mesh", m.name), "has face indices out of range")
        m.vertices_mm, m.faces = v, fc


def _across(nominal: Nominal, name: str, axis: FloatArray, where: str) -> None:
    """Make the unit vector field ``name`` perpendicular to ``axis`` (it must not lie along it)."""
    v = np.asarray(getattr(nominal, name), dtype=np.float64)
    w = v - float(v @ axis) * axis
    if float(np.linalg.norm(w)) < 0.1:  # within ~6° of the axis
        raise CellError(f"{name} lies along the axis (it must be across it)", where=where,
                        hint="give a direction perpendicular to the line or axis")
    setattr(nominal, name, w / np.linalg.norm(w))


def _validate_shape(nominal: Nominal, where: str) -> None:
    """A line's length and face normal, a segment's arc: what the fields alone do not check."""
    if isinstance(nominal, LineNominal):
        if not nominal.length_mm > 0:
            raise CellError(f"a line's length_mm must be positive, got {nominal.length_mm!r}", where=where)
        _across(nominal, "normal", nominal.direction, where)
    if isinstance(nominal, CylinderNominal) and (nominal.arc_start is None) != (nominal.arc_deg is None):
        raise CellError("a cylindrical segment needs both arc_start and arc_deg", where=where,
                        hint="give both (a segment) or neither (a full cylinder)")
    if isinstance(nominal, CylinderNominal) and nominal.arc_start is not None:
        _across(nominal, "arc_start", nominal.direction, where)


def _validate_nominal(nominal: Nominal, cell: CellLike, label: Item | str) -> None:
    """Finite vectors, unit directions (normalised in place), positive sizes, a line's face
    normal and a segment's arc start across its axis."""
    where = _where(cell, f"{label} nominal")
    for fl in fields(nominal):
        v = getattr(nominal, fl.name)
        if v is None or fl.name == "internal":
            continue
        if fl.name in DIRECTION_FIELDS:
            setattr(nominal, fl.name, _unit(v, f"{label} nominal {fl.name}", cell))
        elif fl.name == "extent_mm":
            poly = np.asarray(v, dtype=np.float64)
            if poly.ndim != 2 or poly.shape[1] != 3 or len(poly) < 3 or not np.all(np.isfinite(poly)):
                raise CellError("extent must be a polygon of ≥ 3 finite points (K, 3)", where=where)
            setattr(nominal, fl.name, poly)
        elif fl.name in ANGLE_FIELDS:
            x = float(v)
            if not 0.0 < x <= 360.0:
                raise CellError(f"{fl.name} must be an arc of more than 0 and at most 360 degrees, got {v!r}",
                                where=where)
            setattr(nominal, fl.name, x)
        elif fl.name not in SCALAR_FIELDS:
            setattr(nominal, fl.name, _vec3(v, f"{where} {fl.name}"))
            if not np.all(np.isfinite(getattr(nominal, fl.name))):
                raise CellError(f"{fl.name} must be finite", where=where)
        else:
            x = float(v)
            if not np.isfinite(x) or (fl.name in SIZE_FIELDS and x <= 0) or x < 0:
                raise CellError(f"{fl.name} must be a {'positive' if fl.name in SIZE_FIELDS else '≥ 0'} "
                                f"number, got {v!r}", where=where)
            setattr(nominal, fl.name, x)
    _validate_shape(nominal, where)


def _validate_characteristics(cell: CellLike) -> None:
    """Every characteristic, datum and frame names things that exist."""
    names = set(cell.feature_names)
    labels = set()
    for d in cell.datums:
        missing = [n for n in d.features if n not in names]
        if missing:
            raise CellError(f"names missing feature(s) {', '.join(map(repr, missing))}",
                            where=_where(cell, f"datum {d.label!r}"),
                            hint="every datum must be on a feature of the cell")
        labels.add(d.label)
    frames = set()
    for fr in cell.datum_frames:
        missing = [r.datum for r in fr.datums if r.datum not in labels]
        if missing:
            raise CellError(f"refers to undefined datum(s) {', '.join(map(repr, missing))}",
                            where=_where(cell, f"datum reference frame {fr.id!r}"))
        frames.add(fr.id)
    for ch in cell.characteristics:
        where = _where(cell, f"characteristic {ch.name!r}")
        missing = [n for n in ch.features if n not in names]
        if missing or not ch.features:
            raise CellError(f"names missing feature(s) {', '.join(map(repr, missing))}" if missing
                            else "applies to no feature", where=where,
                            hint="every characteristic must apply to features of the cell")
        if ch.datum_frame is not None and ch.datum_frame not in frames:
            raise CellError(f"refers to undefined datum reference frame {ch.datum_frame!r}", where=where)
        if ch.tolerance.unit not in ("mm", "deg"):
            raise CellError(f"tolerance unit {ch.tolerance.unit!r} is not mm or deg", where=where)
