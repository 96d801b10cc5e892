"""A feature's nominal geometry, by shape: what the feature *is* (table frame, mm).

``kind`` (:data:`~lrplan.model.parts.FEATURE_KINDS`) says how lrplan measures a feature
(its points); the nominal says what the feature is, so a controller can evaluate a
diameter or a flatness. Here: the dataclasses :class:`PointNominal` … :class:`SphereNominal`
(directions unit length), their one mapping to and from the text formats
(:func:`nominal_fields`, :func:`nominal_from_fields`), placing them
(:func:`transform_nominal`) and how far measured points lie off them
(:func:`nominal_deviation_mm`). The points derived from a nominal are
:mod:`lrplan.model.nominals`' (and :mod:`lrplan.model.strategy`'s).
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import ClassVar

import numpy as np

from ..arrays import FloatArray
from ..errors import CellError


@dataclass
class PointNominal:
    """A surface point: ``position_mm`` on the surface, outward unit ``normal``."""

    position_mm: FloatArray
    normal: FloatArray
    shape: ClassVar[str] = "point"


@dataclass
class EdgePointNominal:
    """A point on an edge: ``position_mm``, the face's outward ``normal`` and, when
    known, the unit ``edge_normal`` of the adjacent face (the direction the edge is
    approached from)."""

    position_mm: FloatArray
    normal: FloatArray
    edge_normal: FloatArray | None = None
    shape: ClassVar[str] = "edge_point"


@dataclass
class CircleNominal:
    """A circle (a hole's or a boss's edge): ``centre_mm``, unit ``axis`` normal to the
    circle's plane, ``diameter_mm``; ``internal`` True for a hole (INNER), False for a
    boss (OUTER)."""

    centre_mm: FloatArray
    axis: FloatArray
    diameter_mm: float
    internal: bool = True
    shape: ClassVar[str] = "circle"


@dataclass
class CylinderNominal:
    """A cylinder: ``axis_point_mm`` (one end of the axis), unit ``direction`` along the
    axis (QIF: into the material for a hole), ``diameter_mm``, ``length_mm`` along
    ``direction`` from ``axis_point_mm`` (0 when unknown); ``internal`` for a bore. A
    cylindrical segment (QIF CylindricalSegment) also has its arc: from the unit
    ``arc_start`` (across the axis) right-handed about ``direction`` over ``arc_deg``
    (0 < arc_deg < 360; both None for a full cylinder)."""

    axis_point_mm: FloatArray
    direction: FloatArray
    diameter_mm: float
    length_mm: float = 0.0
    internal: bool = True
    arc_start: FloatArray | None = None
    arc_deg: float | None = None
    shape: ClassVar[str] = "cylinder"


@dataclass
class LineNominal:
    """A straight line (an edge, or a line on a face): ``start_mm``, unit ``direction``,
    ``length_mm`` (> 0) from the start, and the outward unit ``normal`` of the face it is
    measured on (perpendicular to the line)."""

    start_mm: FloatArray
    direction: FloatArray
    length_mm: float
    normal: FloatArray
    shape: ClassVar[str] = "line"


@dataclass
class PlaneNominal:
    """A plane: ``point_mm`` on it, outward unit ``normal``, and its ``extent_mm``, the
    boundary polygon (K, 3) in the plane when known (None: unbounded/unknown)."""

    point_mm: FloatArray
    normal: FloatArray
    extent_mm: FloatArray | None = None
    shape: ClassVar[str] = "plane"


@dataclass
class SlotNominal:
    """A slot (two half circles joined by parallel sides): ``centre_mm``, unit ``axis``
    normal to the slot's face (as for a circle), unit ``length_direction`` along the
    slot, ``width_mm`` across it and ``length_mm`` end to end; ``internal`` for a slot
    cut into the part."""

    centre_mm: FloatArray
    axis: FloatArray
    length_direction: FloatArray
    width_mm: float
    length_mm: float
    internal: bool = True
    shape: ClassVar[str] = "slot"


@dataclass
class SphereNominal:
    """A sphere: ``centre_mm`` and ``diameter_mm``; ``internal`` for a spherical socket."""

    centre_mm: FloatArray
    diameter_mm: float
    internal: bool = False
    shape: ClassVar[str] = "sphere"


Nominal = (PointNominal | EdgePointNominal | CircleNominal | CylinderNominal | PlaneNominal
           | SlotNominal | SphereNominal | LineNominal)
NOMINAL_TYPES: dict[str, type] = {t.shape: t for t in (
    PointNominal, EdgePointNominal, CircleNominal, CylinderNominal, PlaneNominal, SlotNominal, SphereNominal,
    LineNominal)}
NOMINAL_SHAPES = tuple(NOMINAL_TYPES)
# the vector fields of each shape that are directions (normalised by validate_cell)
DIRECTION_FIELDS = ("normal", "edge_normal", "axis", "direction", "length_direction", "arc_start")
# the size fields that must be positive (length_mm may be 0 = unknown); all scalar fields
SIZE_FIELDS = ("diameter_mm", "width_mm")
SCALAR_FIELDS = ("diameter_mm", "width_mm", "length_mm")
# angles (degrees): numbers that a placement does not scale
ANGLE_FIELDS = ("arc_deg",)


def _number(value: object, where: str) -> float:
    try:
        return float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise CellError(f"expected a number, got {value!r}", where=where) from None


def nominal_fields(nominal: Nominal) -> dict[str, object]:
    """The nominal's fields by name (arrays as lists of floats, None kept), plus ``shape``.

    The one mapping used by the text formats (YAML, JSON, XML, USD attributes).
    """
    out: dict[str, object] = {"shape": nominal.shape}
    for f in fields(nominal):
        v = getattr(nominal, f.name)
        out[f.name] = None if v is None else (np.asarray(v, dtype=np.float64).tolist()
                                              if isinstance(v, np.ndarray | list | tuple) else v)
    return out


def nominal_from_fields(values: dict[str, object], where: str = "nominal") -> Nominal:
    """Build a nominal from :func:`nominal_fields`' mapping; raises CellError naming ``where``."""
    shape = values.get("shape")
    cls = NOMINAL_TYPES.get(str(shape))
    if cls is None:
        raise CellError(f"unknown nominal shape {shape!r}", where=where,
                        hint=f"use one of {', '.join(NOMINAL_SHAPES)}")
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(values) - names - {"shape"})
    if unknown:
        raise CellError(f"unknown key(s) {', '.join(unknown)} for a {shape} nominal", where=where,
                        hint=f"a {shape} nominal has {', '.join(sorted(names))}")
    kwargs: dict[str, object] = {}
    for f in fields(cls):
        if f.name not in values:
            continue
        v = values[f.name]
        if f.name == "internal":
            kwargs[f.name] = bool(v)
        elif f.name in SCALAR_FIELDS or f.name in ANGLE_FIELDS:
            angle = f.name in ANGLE_FIELDS
            kwargs[f.name] = None if v is None and angle else _number(v, f"{where} {f.name}")
        else:
            kwargs[f.name] = None if v is None else np.asarray(v, dtype=np.float64)
    try:
        return cls(**kwargs)
    except TypeError as exc:
        raise CellError(f"incomplete {shape} nominal ({exc})", where=where) from None


# Points given with a nominal must lie on it within this distance (mm).
NOMINAL_POINT_TOLERANCE_MM = 0.5


def nominal_deviation_mm(nominal: Nominal, points_mm: FloatArray) -> FloatArray:
    """How far each measured point (P, 3; table frame, mm) is from where the nominal
    puts measured points (the documented derivation rules, see plugin/model/nominals.py):

    - point/edge point: the distance to the position;
    - circle, slot: the distance to the face plane (rim points lie on the face);
    - cylinder: the smaller of the distance to the wall (within its length) and the
      distance to either end face outside a bore or inside a pin (edge-scan targets);
    - plane: the distance to the plane; sphere: the distance to the sphere;
    - line: the distance to its face's plane, and beyond its ends.
    """
    p = np.asarray(points_mm, dtype=np.float64).reshape(-1, 3)
    if isinstance(nominal, PointNominal | EdgePointNominal):
        return np.asarray(np.linalg.norm(p - nominal.position_mm, axis=1))
    if isinstance(nominal, CircleNominal | SlotNominal):
        return np.asarray(np.abs((p - nominal.centre_mm) @ nominal.axis))
    if isinstance(nominal, PlaneNominal):
        return np.asarray(np.abs((p - nominal.point_mm) @ nominal.normal))
    if isinstance(nominal, SphereNominal):
        return np.asarray(np.abs(np.linalg.norm(p - nominal.centre_mm, axis=1) - nominal.diameter_mm / 2))
    if isinstance(nominal, LineNominal):  # on its face (edge-scan targets lie beside it), within its ends
        along = (p - nominal.start_mm) @ nominal.direction
        beyond = np.maximum(0.0, -along) + np.maximum(0.0, along - nominal.length_mm)
        return np.asarray(np.hypot(np.abs((p - nominal.start_mm) @ nominal.normal), beyond))
    d = p - nominal.axis_point_mm
    axial = d @ nominal.direction
    radial = np.linalg.norm(d - axial[:, None] * nominal.direction, axis=1)
    r, length = nominal.diameter_mm / 2, nominal.length_mm
    beyond = np.maximum(0.0, -axial) + (np.maximum(0.0, axial - length) if length > 0 else 0.0)
    wall = np.hypot(np.abs(radial - r), beyond)
    end_face = np.minimum(np.abs(axial), np.abs(axial - length) if length > 0 else np.inf)
    # beside an opening: outside a bore's radius, inside a pin's (edge-scan targets)
    across = np.maximum(0.0, r - radial) if nominal.internal else np.maximum(0.0, radial - r)
    face = np.hypot(end_face, across)
    return np.asarray(np.minimum(wall, face))


def transform_nominal(nominal: Nominal, rotation: FloatArray, translation_mm: FloatArray,
                      scale: float = 1.0) -> Nominal:
    """The nominal after ``x → scale·R x + t`` (R a 3×3 rotation): positions move, directions
    turn, sizes scale. The one home for placing nominals (STEP placement, USD units/axes)."""
    r = np.asarray(rotation, dtype=np.float64)
    t = np.asarray(translation_mm, dtype=np.float64).reshape(3)
    changes: dict[str, object] = {}
    for fl in fields(nominal):
        v = getattr(nominal, fl.name)
        if v is None or fl.name == "internal":
            continue
        if fl.name in ANGLE_FIELDS:
            continue
        if fl.name in DIRECTION_FIELDS:
            changes[fl.name] = r @ np.asarray(v, dtype=np.float64)
        elif fl.name in SCALAR_FIELDS:
            changes[fl.name] = float(v) * scale
        else:  # positions and the extent polygon
            changes[fl.name] = scale * np.asarray(v, dtype=np.float64) @ r.T + t
    return replace(nominal, **changes)  # type: ignore[arg-type]
