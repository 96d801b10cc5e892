"""The measurement strategy per feature kind: the hits that determine a feature, where the
beam aims to get them, and the documented lesser way when the feature cannot be measured
as what it is (docs/model.md, "Measurement strategy", gives each rule with its source).

Two sets of points belong to a feature:

- the **targets** (``Feature.points_mm``): where the beam aims, on the part. Visibility and
  the on-part check test them; a feature is covered only where all its targets pass.
- the **hits** (:func:`hits`): the points that determine the feature, which the exports
  give as the feature's measure points and a fit of the declared type recovers. For most
  kinds they are the targets. For a laser-radar **edge scan** (kind ``hole`` or ``slot``:
  the beam scans the face beside the edge) the hits are the edge points, the targets'
  projections onto the nominal edge (circle or slot outline).

Rules (table frame, mm; Δ the feature's maximum incidence):

- circle on a face (a hole's or a boss's edge): an edge scan, ``rim_points`` hits evenly
  round the edge, targets ``rim_offset_mm`` beside it on the face (outside a hole, inside
  a boss), normal the face's; where no face lies beside it, hits on the wall at the circle
  (within ``CIRCLE_WALL_OFFSET_MM`` of its plane) when a wall arc fixes the diameter.
- cylinder (bore, pin or boss): ``cylinder_levels`` levels of ``level_points`` hits on the
  wall, over an arc a beam within Δ reaches (a bore's far wall through the opening, a
  pin's wall facing the beam), at least ``min_wall_arc_deg`` (60°) of arc: a least-squares
  diameter from a narrower arc moves many times a hit's error (±45°: ~5×, ±30°: ~11×,
  ±24°: ~20×; raise the option where the diameter tolerance is tight).
  When Δ gives a narrower arc, or a bore's reachable depth does not give
  ``min_level_span_mm`` between the levels (too deep or narrow for Δ), **the lesser way**:
  its edge circle at an opening or end (an edge scan), which gives position and diameter,
  not the axis direction or the form.
- cylindrical segment (a cylinder nominal with ``arc_deg`` < 360: from ``arc_start`` about
  its axis, right-handed, over ``arc_deg``): the same levels inside its arc (a 5 % margin
  at each end); an arc wider than a beam within Δ reaches (±(Δ − 10°), as on a pin) is
  measured over a window of that width inside it, the middle one first, then towards
  either end.
- line (an edge or a line on a face, with the ``normal`` of the face it is measured on):
  ``line_points`` (≥ 2) hits spread along it (10 % to 90 % of its length), an edge scan:
  targets ``rim_offset_mm`` beside it on the face (either side), the hits on the line;
  else on the line itself.
- datum target (kind ``datum_target``): as the standard defines the target (ASME Y14.5,
  datum targets): a point target its point, a line target a line's hits along it, an area
  target a plane's well-spread hits inside the area.
- plane: ``plane_points`` (≥ 3) well-spread, non-collinear hits inside its boundary.
- sphere: ``sphere_points`` (≥ 5) hits: the pole of a cap and a ring ``sphere_cap_deg``
  from it.
- slot: an edge scan with ``slot_end_points`` hits round each end and ``slot_side_points``
  along each side.
- point, edge point: the one point.

Each rule yields its candidates in order (the sides a wall can be reached from, both
openings of a bore, both senses of a circle's normal); the first whose targets all lie
on the part is taken (:func:`choose`), the lesser way last.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from ..arrays import FloatArray
from .shapes import (
    CircleNominal,
    CylinderNominal,
    EdgePointNominal,
    LineNominal,
    Nominal,
    PlaneNominal,
    PointNominal,
    SlotNominal,
    SphereNominal,
)

# keep(points, normals) → which candidate targets lie on the real surface (a mask)
SurfaceFilter = Callable[[FloatArray, FloatArray], np.ndarray]

#: the least hits that determine each declared type (also the test's bar)
MIN_HITS = {
    "circle": 3,
    "edge circle": 3,
    "plane": 3,
    "sphere": 5,
    "cylinder": 6,
    "slot": 6,
    "point": 1,
    "edge_point": 1,
    "line": 2,
    "arc": 3,
}
EDGE_SCAN_KINDS = ("hole", "slot", "line", "datum_target")


@dataclass(frozen=True)
class DerivationOptions:
    """How many hits, and where (see the module docstring); the counts are the defaults of
    the rules and may be raised, never below :data:`MIN_HITS`."""

    rim_points: int = 6
    rim_offset_mm: float = 1.0
    plane_points: int = 4
    wall_arc_deg: float = 90.0
    min_wall_arc_deg: float = 60.0
    cylinder_levels: int = 2
    level_points: int = 3
    min_level_span_mm: float = 2.0
    sphere_points: int = 5
    sphere_cap_deg: float = 30.0
    slot_end_points: int = 3
    slot_side_points: int = 2
    max_incidence_deg: float = 45.0
    line_points: int = 4


@dataclass(frozen=True)
class Derivation:
    """A hit pattern: ``kind`` (cell.FEATURE_KINDS), the beam targets and their normals, and
    ``measured_as`` ("" when the feature is measured as what it is; else the lesser
    measurement by name, e.g. "edge circle") with ``why``."""

    kind: str
    points: FloatArray
    normals: FloatArray
    measured_as: str = ""
    why: str = ""


def basis(axis: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Two unit vectors perpendicular to ``axis`` and each other."""
    ref = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(axis, ref)
    u /= np.linalg.norm(u)
    return u, np.cross(axis, u)


def level_side(axis: FloatArray) -> FloatArray:
    """The horizontal unit perpendicular to ``axis`` (+x for a vertical axis): the side a
    radar on a vertical track beside the table sees a wall from."""
    side = np.cross(axis, [0.0, 0.0, 1.0])
    if np.linalg.norm(side) < 1e-6:
        return np.array([1.0, 0.0, 0.0])
    return np.asarray(side / np.linalg.norm(side))


def ring(
    centre: FloatArray, axis: FloatArray, radius: float, angles: FloatArray, start: FloatArray | None = None
) -> tuple[FloatArray, FloatArray]:
    """Points on a circle about ``axis`` and their unit radial directions."""
    u, v = basis(axis)
    if start is not None:
        s = start - (start @ axis) * axis
        if np.linalg.norm(s) > 1e-9:
            u = s / np.linalg.norm(s)
            v = np.cross(axis, u)
    radial = np.cos(angles)[:, None] * u + np.sin(angles)[:, None] * v
    return centre + radius * radial, radial


def edge_circle(
    centre: FloatArray,
    normal: FloatArray,
    diameter: float,
    internal: bool,
    o: DerivationOptions,
    measured_as: str = "",
    why: str = "",
) -> Derivation:
    """An edge scan of a circle: targets on the face beside the edge (outside a hole,
    inside a boss), normal the face's."""
    n = max(o.rim_points, MIN_HITS["circle"])
    r = diameter / 2
    radius = r + o.rim_offset_mm if internal else max(r - o.rim_offset_mm, r / 2)
    pts, _ = ring(centre, normal, radius, 2 * np.pi * np.arange(n) / n)
    return Derivation("hole", pts, np.tile(normal, (n, 1)), measured_as, why)


def _circle(nom: CircleNominal, o: DerivationOptions) -> list[Derivation]:
    """An edge scan on either face (a QIF circle's Normal has no outward sense), else hits on
    the wall at the circle (a section of a bore or a boss): an arc of ``rim_points`` about
    each horizontal side, as far round as a bore's far wall can be reached."""
    out = [edge_circle(nom.centre_mm, s * nom.axis, nom.diameter_mm, nom.internal, o) for s in (1.0, -1.0)]
    side = level_side(nom.axis)
    sides = (side, -side, np.cross(nom.axis, side), -np.cross(nom.axis, side))
    # at the circle, else a section CIRCLE_WALL_OFFSET_MM from it (the circle is an edge);
    # either sense (a QIF definition need not say INTERNAL or EXTERNAL)
    for level, internal in (
        (0.0, nom.internal),
        (0.0, not nom.internal),
        (CIRCLE_WALL_OFFSET_MM, nom.internal),
        (-CIRCLE_WALL_OFFSET_MM, nom.internal),
        (CIRCLE_WALL_OFFSET_MM, not nom.internal),
        (-CIRCLE_WALL_OFFSET_MM, not nom.internal),
    ):
        half = bore_reach_mm(nom.diameter_mm, o)[1] if internal else pin_half_arc(o)
        if arc_too_narrow(half, o):
            continue
        for s in sides:
            pts, nrm = _wall(
                nom.centre_mm,
                nom.axis,
                s,
                nom.diameter_mm,
                np.array([level]),
                half,
                max(o.rim_points, MIN_HITS["circle"]),
                internal,
            )
            out.append(Derivation("cylinder", pts, nrm))  # wall hits of one level: a circle
    return out


#: how far from a circle's plane its wall hits may be when the circle is an edge (mm)
CIRCLE_WALL_OFFSET_MM = 0.4


def _levels(depth_mm: float, o: DerivationOptions) -> FloatArray | None:
    """The levels' depths over a reachable depth, or None when they would be too close."""
    k = max(o.cylinder_levels, 2)
    lo, hi = 0.15 * depth_mm, 0.85 * depth_mm
    if hi - lo < o.min_level_span_mm:
        return None
    return np.asarray(np.linspace(lo, hi, k))


def bore_reach_mm(diameter_mm: float, o: DerivationOptions) -> tuple[float, float]:
    """(reachable wall depth, arc half-angle in rad) of a bore for a beam at 90° − Δ/2 from
    its axis: hits at ±arc on the far wall keep a margin to Δ, and a ray to each enters
    through the opening (depth ≤ D cos(arc) cot(φ), with a 20 % margin)."""
    delta = np.radians(o.max_incidence_deg)
    phi = np.pi / 2 - delta / 2
    half = 0.9 * float(np.arccos(min(1.0, np.cos(delta) / np.sin(phi))))
    return 0.8 * diameter_mm * float(np.cos(half)) / float(np.tan(phi)), half


def pin_half_arc(o: DerivationOptions) -> float:
    """The half-arc (rad) of wall hits on a pin or boss: ``wall_arc_deg``, at most Δ − 10°
    either side of the beam (so every hit stays within Δ of it with a margin)."""
    return float(np.radians(min(o.wall_arc_deg / 2, o.max_incidence_deg - 10.0)))


def arc_too_narrow(half_rad: float, o: DerivationOptions) -> str:
    """Why a wall arc of ±half does not determine the diameter ("" when it does): a
    least-squares diameter from ±45° of arc moves ~5× a hit's error, ±30° ~11×, ±24° ~20×."""
    if 2 * np.degrees(half_rad) >= o.min_wall_arc_deg - 1e-9:
        return ""
    return (
        f"a beam within Δ {o.max_incidence_deg:g}° reaches ±{np.degrees(half_rad):.0f}° of its wall, "
        f"less than the {o.min_wall_arc_deg:g}° of arc that fixes its diameter"
    )


def _wall(
    opening: FloatArray,
    into: FloatArray,
    side: FloatArray,
    diameter: float,
    depths: FloatArray,
    half_arc: float,
    n: int,
    internal: bool,
) -> tuple[FloatArray, FloatArray]:
    """Hits on a cylinder's wall at ``depths`` below ``opening`` (along ``into``), over ±half_arc
    about ``side`` (external: the radial direction there; internal: the far wall seen from it)."""
    facing = side if not internal else -side
    ang = np.linspace(-half_arc, half_arc, n)
    pts, normals = [], []
    for h in depths:
        p, radial = ring(opening + h * into, into, diameter / 2, ang, facing)
        pts.append(p)
        normals.append(-radial if internal else radial)
    return np.concatenate(pts), np.concatenate(normals)


def _bore(nom: CylinderNominal, o: DerivationOptions) -> list[Derivation]:
    d, length = nom.direction, nom.length_mm
    openings = [(nom.axis_point_mm, d)] + ([(nom.axis_point_mm + length * d, -d)] if length > 0 else [])
    reach, half = bore_reach_mm(nom.diameter_mm, o)
    depth = min(reach, length) if length > 0 else reach
    narrow = arc_too_narrow(half, o)
    levels = None if narrow else _levels(depth, o)
    out: list[Derivation] = []
    n = max(o.level_points, -(-MIN_HITS["cylinder"] // max(o.cylinder_levels, 2)))
    if levels is not None:
        for start, into in openings:
            side = level_side(into)
            for s in (side, -side):
                pts, nrm = _wall(start, into, s, nom.diameter_mm, levels, half, n, True)
                out.append(Derivation("cylinder", pts, nrm))
    why = (
        (
            narrow
            or f"its wall is reachable to {reach:.1f} mm at Δ {o.max_incidence_deg:g}° "
            f"(Ø{nom.diameter_mm:g}), too little for two levels {o.min_level_span_mm:g} mm apart"
        )
        if levels is None
        else "no wall pattern lies on the part"
    )
    for start, into in openings:
        out.append(edge_circle(start, -into, nom.diameter_mm, True, o, "edge circle", why))
    return out


def _pin(nom: CylinderNominal, o: DerivationOptions) -> list[Derivation]:
    """Two levels on the wall of a pin or boss over its arc; when the arc a beam within Δ
    reaches is too narrow or the length unknown, the lesser way: the edge circle of an end."""
    d, length = nom.direction, nom.length_mm
    half = pin_half_arc(o)
    n = max(o.level_points, -(-MIN_HITS["cylinder"] // max(o.cylinder_levels, 2)))
    side = level_side(d)
    sides = [side, -side, np.cross(d, side), -np.cross(d, side)]
    why = arc_too_narrow(half, o) or ("" if length > 0 else "its length is unknown, so no two levels")
    out = []
    if not why:
        depths = np.linspace(0.25, 0.75, max(o.cylinder_levels, 2)) * length
        out = [
            Derivation(
                "cylinder", *_wall(nom.axis_point_mm, d, s, nom.diameter_mm, depths, half, n, nom.internal)
            )
            for s in sides
        ]
        why = "no wall pattern lies on the part"
    ends = [(nom.axis_point_mm, -d)] + ([(nom.axis_point_mm + length * d, d)] if length > 0 else [])
    return out + [
        edge_circle(c, outward, nom.diameter_mm, False, o, "edge circle", why) for c, outward in ends
    ]


def _sphere(nom: SphereNominal, o: DerivationOptions) -> list[Derivation]:
    n = max(o.sphere_points, MIN_HITS["sphere"])
    cap = np.radians(o.sphere_cap_deg)
    tilt = np.radians(30.0)  # caps facing a radar beside the table, a little from above
    axes = [
        np.array([np.cos(tilt) * np.cos(a), np.cos(tilt) * np.sin(a), np.sin(tilt)])
        for a in np.radians([0.0, 180.0, 90.0, 270.0])
    ] + [np.array([0.0, 0.0, 1.0])]
    out = []
    for k in axes:
        u, v = basis(k)
        ang = 2 * np.pi * np.arange(n - 1) / (n - 1)
        dirs = np.vstack(
            [k, np.cos(cap) * k + np.sin(cap) * (np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * v)]
        )
        sign = -1.0 if nom.internal else 1.0  # a socket: the far side, facing the opening
        out.append(Derivation("sphere", nom.centre_mm + sign * 0.5 * nom.diameter_mm * dirs, dirs))
    return out


def spread_inside(
    poly: FloatArray, origin: FloatArray, normal: FloatArray, count: int, keep: SurfaceFilter | None = None
) -> FloatArray:
    """``count`` well-spread points strictly inside a planar boundary polygon (3-D, mm),
    and accepted by ``keep`` when given (planes have holes their outer boundary does not show)."""
    from matplotlib.path import Path as MplPath

    u, v = basis(normal)
    uv = np.c_[(poly - origin) @ u, (poly - origin) @ v]
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    g = np.linspace(0.0, 1.0, 41)[1:-1]
    cand = lo + (hi - lo) * np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    path = MplPath(uv)
    # Keep a margin from the boundary: the candidate and its neighbours must be inside.
    margin = 0.05 * float(np.min(hi - lo))
    inside = path.contains_points(cand)
    for dd in ((margin, 0), (-margin, 0), (0, margin), (0, -margin)):
        inside &= path.contains_points(cand + np.array(dd))
    pts = cand[inside]
    if keep is not None and len(pts):
        on = keep(origin + pts[:, :1] * u + pts[:, 1:] * v, np.tile(normal, (len(pts), 1)))
        pts = pts[on] if on.any() else pts
    if len(pts) == 0:
        pts = uv.mean(axis=0, keepdims=True)
    # Farthest-point sampling, starting near the centroid.
    chosen = [int(np.argmin(np.linalg.norm(pts - pts.mean(axis=0), axis=1)))]
    dist = np.linalg.norm(pts - pts[chosen[0]], axis=1)
    while len(chosen) < min(count, len(pts)):
        k = int(np.argmax(dist))
        chosen.append(k)
        dist = np.minimum(dist, np.linalg.norm(pts - pts[k], axis=1))
    sel = pts[chosen]
    return np.asarray(origin + sel[:, :1] * u + sel[:, 1:] * v)


def _plane(nom: PlaneNominal, o: DerivationOptions, keep: SurfaceFilter | None) -> list[Derivation]:
    """Inside its boundary when known; else well spread round its point, as wide as the face
    allows (7 mm, then 3 mm, then 1.5 mm: the first pattern on the part is taken)."""
    count = max(o.plane_points, MIN_HITS["plane"])
    if nom.extent_mm is not None:
        pts = spread_inside(np.asarray(nom.extent_mm), nom.point_mm, nom.normal, count, keep)
        return [Derivation("plane", np.asarray(pts), np.tile(nom.normal, (len(pts), 1)))]
    u, v = basis(nom.normal)
    ang = 2 * np.pi * np.arange(count) / count
    ring_ = np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * v
    return [Derivation("plane", nom.point_mm + r * ring_, np.tile(nom.normal, (count, 1)))
            for r in (5.0 * np.sqrt(2), 3.0, 1.5)]


def slot_outline(nom: SlotNominal, offset_mm: float, o: DerivationOptions) -> FloatArray:
    """Points round a slot's outline grown by ``offset_mm``: ``slot_end_points`` over ±60°
    about each end's tip, ``slot_side_points`` along each straight side."""
    ld = nom.length_direction - (nom.length_direction @ nom.axis) * nom.axis
    ld = ld / np.linalg.norm(ld)
    wd = np.cross(nom.axis, ld)
    half_w = nom.width_mm / 2 + (offset_mm if nom.internal else -offset_mm)
    straight = max(nom.length_mm / 2 - nom.width_mm / 2, 0.0)
    ang = np.radians(np.linspace(-60.0, 60.0, max(o.slot_end_points, 1)))
    out = []
    for s in (1.0, -1.0):
        out += [
            nom.centre_mm + s * straight * ld + half_w * (s * np.cos(a) * ld + np.sin(a) * wd) for a in ang
        ]
    along = np.linspace(-0.6, 0.6, max(o.slot_side_points, 1)) * straight
    out += [nom.centre_mm + t * ld + s * half_w * wd for s in (1.0, -1.0) for t in along]
    return np.asarray(out)


def _slot(nom: SlotNominal, o: DerivationOptions) -> list[Derivation]:
    pts = slot_outline(nom, o.rim_offset_mm, o)
    return [Derivation("slot", pts, np.tile(s * nom.axis, (len(pts), 1))) for s in (1.0, -1.0)]


def candidates(nominal: Nominal, o: DerivationOptions, keep: SurfaceFilter | None = None) -> list[Derivation]:
    """Every hit pattern of ``nominal`` by the rules, in order of preference."""
    if isinstance(nominal, PointNominal | EdgePointNominal):
        kind = "surface_point" if isinstance(nominal, PointNominal) else "edge_point"
        return [
            Derivation(
                kind, nominal.position_mm[None].astype(np.float64), nominal.normal[None].astype(np.float64)
            )
        ]
    if isinstance(nominal, CircleNominal):
        return _circle(nominal, o)
    if isinstance(nominal, CylinderNominal) and is_segment(nominal):
        return _segment(nominal, o)
    if isinstance(nominal, CylinderNominal):
        return _bore(nominal, o) if nominal.internal else _pin(nominal, o)
    if isinstance(nominal, LineNominal):
        return _line(nominal, o)
    if isinstance(nominal, PlaneNominal):
        return _plane(nominal, o, keep)
    if isinstance(nominal, SlotNominal):
        return _slot(nominal, o)
    return _sphere(nominal, o)


def target_candidates(
    nominal: Nominal, o: DerivationOptions, keep: SurfaceFilter | None = None
) -> list[Derivation]:
    """A datum target's hit patterns (kind ``datum_target``): a point target's point, a line
    target's hits along its line, an area target's hits spread inside the area (its plane)."""
    return [replace(c, kind="datum_target") for c in candidates(nominal, o, keep)]


def choose(nominal: Nominal, o: DerivationOptions, keep: SurfaceFilter | None = None) -> Derivation | None:
    """The first candidate whose targets all lie on the part (all: without ``keep``); None
    when none does (the feature cannot be measured on this part by the rules)."""
    cands = candidates(nominal, o, keep)
    if keep is None:
        return cands[0]
    for c in cands:
        if bool(np.all(keep(c.points, c.normals))):
            return c
    return None


# ---------------------------------------------------------------------------
# What the exports give: the hits, and what a feature is measured as


def is_edge_scan(kind: str, nominal: Nominal | None) -> bool:
    """The feature's targets are on the face beside an edge (a hole or a slot's outline, a
    line); the hits are their projections onto it."""
    if isinstance(nominal, LineNominal):
        return kind in ("line", "datum_target")
    return kind in EDGE_SCAN_KINDS[:2] and isinstance(nominal, CircleNominal | CylinderNominal | SlotNominal)


#: what each lesser measurement determines (the exports say it beside its name)
LESSER = {
    "edge circle": "position and diameter at the opening, no axis direction or form",
    "arc": "one level of its arc, its length being unknown: position and diameter, no axis direction or form",
}


def measured_as(kind: str, nominal: Nominal | None) -> str:
    """The type the hits determine when it is not the nominal's own ("" when it is): a bore
    measured by an edge scan of an opening is its "edge circle"; a cylindrical segment of
    unknown length, measured on one level, its "arc"."""
    if isinstance(nominal, CylinderNominal) and kind == "hole":
        return "edge circle"
    if isinstance(nominal, CylinderNominal) and is_segment(nominal) and nominal.length_mm <= 0:
        return "arc"
    return ""


def hits(kind: str, nominal: Nominal | None, points: FloatArray) -> FloatArray:
    """The hits of a feature from its targets: for an edge scan, each target's projection
    onto the nominal edge (it keeps its height along the axis); else the targets."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if not is_edge_scan(kind, nominal):
        return p
    if isinstance(nominal, SlotNominal):
        return _onto_slot(nominal, p)
    if isinstance(nominal, LineNominal):
        d = nominal.direction / np.linalg.norm(nominal.direction)
        return np.asarray(nominal.start_mm + ((p - nominal.start_mm) @ d)[:, None] * d)
    assert isinstance(nominal, CircleNominal | CylinderNominal)
    if isinstance(nominal, CircleNominal):
        c, a = nominal.centre_mm, nominal.axis
    else:
        c, a = nominal.axis_point_mm, nominal.direction
    w = p - c
    axial = (w @ a)[:, None] * a
    radial = w - axial
    norm = np.linalg.norm(radial, axis=1, keepdims=True)
    return np.asarray(c + axial + 0.5 * nominal.diameter_mm * radial / np.maximum(norm, 1e-12))


def _onto_slot(nom: SlotNominal, p: FloatArray) -> FloatArray:
    ld = nom.length_direction - (nom.length_direction @ nom.axis) * nom.axis
    ld = ld / np.linalg.norm(ld)
    straight = max(nom.length_mm / 2 - nom.width_mm / 2, 0.0)
    w = p - nom.centre_mm
    axial = (w @ nom.axis)[:, None] * nom.axis
    seg = np.clip(w @ ld, -straight, straight)[:, None] * ld
    radial = w - axial - seg
    norm = np.linalg.norm(radial, axis=1, keepdims=True)
    return np.asarray(nom.centre_mm + axial + seg + 0.5 * nom.width_mm * radial / np.maximum(norm, 1e-12))


def is_segment(nom: CylinderNominal) -> bool:
    """A cylindrical segment: a cylinder swept over less than a full turn."""
    return nom.arc_start is not None and nom.arc_deg is not None and nom.arc_deg < 360.0 - 1e-9


def arc_angles(nom: CylinderNominal, points: FloatArray) -> FloatArray:
    """Each point's angle (deg, in [0, 360)) about a segment's axis from its ``arc_start``,
    right-handed about ``direction``: inside the segment when ≤ ``arc_deg``."""
    assert nom.arc_start is not None
    d = nom.direction / np.linalg.norm(nom.direction)
    u = nom.arc_start - (nom.arc_start @ d) * d
    u = u / np.linalg.norm(u)
    v = np.cross(d, u)
    w = np.asarray(points, dtype=np.float64).reshape(-1, 3) - nom.axis_point_mm
    return np.asarray(np.degrees(np.arctan2(w @ v, w @ u)) % 360.0)


def segment_windows(span_rad: float, o: DerivationOptions) -> list[tuple[float, float]]:
    """The sub-arcs (from, to; rad from the arc's start) a segment's hits may span: its whole
    arc less a 5 % margin at each end when a beam within Δ reaches all of it (±(Δ − 10°) about
    the beam, as on a pin's wall); else windows of that width inside it, the middle one first,
    then towards either end (every hit still inside the arc)."""
    m = 0.05 * span_rad
    usable = span_rad - 2 * m
    width = 2 * pin_half_arc(o)
    if usable <= width + 1e-9:
        return [(m, span_rad - m)]
    k = int(np.ceil(usable / width)) + 1
    starts = np.linspace(m, span_rad - m - width, k)
    order = np.argsort(np.abs(starts - (span_rad - width) / 2), kind="stable")
    return [(float(starts[i]), float(starts[i] + width)) for i in order]


def _segment(nom: CylinderNominal, o: DerivationOptions) -> list[Derivation]:
    """A cylindrical segment: hits inside its arc (:func:`segment_windows`), on two levels
    along it (one, named the lesser way, when its length is unknown)."""
    assert nom.arc_start is not None and nom.arc_deg is not None
    n = max(o.level_points, -(-MIN_HITS["cylinder"] // max(o.cylinder_levels, 2)))
    length = nom.length_mm
    depths = np.linspace(0.25, 0.75, max(o.cylinder_levels, 2)) * length if length > 0 else np.zeros(1)
    lesser = ("arc", "its length is unknown, so one level only") if length <= 0 else ("", "")
    out = []
    for lo, hi in segment_windows(float(np.radians(nom.arc_deg)), o):
        ang = np.linspace(lo, hi, n)
        pts, nrm = [], []
        for h in depths:
            p, radial = ring(nom.axis_point_mm + h * nom.direction, nom.direction, nom.diameter_mm / 2, ang,
                             nom.arc_start)
            pts.append(p)
            nrm.append(-radial if nom.internal else radial)
        out.append(Derivation("cylinder", np.concatenate(pts), np.concatenate(nrm), *lesser))
    return out


def _line(nom: LineNominal, o: DerivationOptions) -> list[Derivation]:
    """``line_points`` hits from 10 % to 90 % of the line; the targets ``rim_offset_mm`` beside
    it on its face (either side: an edge has material on one), then on the line itself."""
    d = nom.direction / np.linalg.norm(nom.direction)
    normal = nom.normal - (nom.normal @ d) * d
    normal = normal / np.linalg.norm(normal)
    n = max(o.line_points, MIN_HITS["line"])
    on = nom.start_mm + np.linspace(0.1, 0.9, n)[:, None] * nom.length_mm * d
    across = np.cross(normal, d)
    nrm = np.tile(normal, (n, 1))
    return [Derivation("line", on + s * o.rim_offset_mm * across, nrm) for s in (1.0, -1.0)] + [
        Derivation("line", on, nrm)]


def edge_circle_of(nominal: CylinderNominal, hits_mm: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(centre, outward axis) of the opening of a bore whose edge circle ``hits_mm`` are on."""
    d = nominal.direction
    depth = float(np.mean((np.asarray(hits_mm, dtype=np.float64).reshape(-1, 3) - nominal.axis_point_mm) @ d))
    far = nominal.length_mm > 0 and abs(depth - nominal.length_mm) < abs(depth)
    return nominal.axis_point_mm + depth * d, (d if far else -d)


def strategy_comments(kind: str, nominal: Nominal | None) -> list[str]:
    """What an export says about how a feature is measured (each a line of text)."""
    out = []
    if is_edge_scan(kind, nominal):
        out.append(
            "EDGE SCAN: the beam scans the face beside the edge; the hits are the edge points "
            "(laser radar practice, docs/model.md)"
        )
    lesser = measured_as(kind, nominal)
    if lesser:
        out.append(f"MEASURED AS ITS {lesser.upper()} (the lesser way: {LESSER[lesser]})")
    if kind == "datum_target":
        shape = getattr(nominal, "shape", "")
        what = {"point": "a point", "line": "a line", "plane": "an area"}.get(shape, "a")
        out.append(f"DATUM TARGET: {what} target of its datum, measured as ASME Y14.5 defines {what} target")
    if isinstance(nominal, CylinderNominal) and is_segment(nominal):
        out.append(f"CYLINDRICAL SEGMENT: {nominal.arc_deg:g} deg of arc about its axis from its arc "
                   "start; every hit lies inside it")
    if kind == "cylinder" and isinstance(nominal, CircleNominal):
        out.append("WALL HITS: the circle is measured on the wall at its edge")
    return out
