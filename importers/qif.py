"""Features to inspect from a QIF 3.0 document (MBD feature nominals).

Each supported feature nominal becomes a feature with its nominal geometry (mm, table
frame = the part frame): Point, EdgePoint, Circle, Cylinder, CylindricalSegment,
ElongatedCircle (a slot), Plane and Sphere. A nominal with a PointList is measured at
those points (checked against the nominal); otherwise its hits are derived by the
measurement strategy of :mod:`lrplan.model.strategy` (docs/model.md): an edge scan round
a circle, two levels on a cylinder's wall (a bore too deep for Δ: its edge circle, the
lesser way, named), hits inside a cylindrical segment's arc, well-spread plane hits, a
cap of five on a sphere, both ends and sides of a slot. With the part's surface the first
pattern whose targets lie on the part is taken (:mod:`lrplan.visibility.onpart`).

Other nominal types (lines, cones, tori, opposite planes, non-shape features) are
skipped with a logged warning; :func:`read_report` lists them.
Parsing is safe: no entity expansion, no network, no huge trees.
"""

from __future__ import annotations

import copy
import logging
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from lrplan.errors import FormatError
from lrplan.model.cell import (
    NOMINAL_POINT_TOLERANCE_MM,
    Characteristic,
    CircleNominal,
    CylinderNominal,
    Datum,
    DatumReference,
    DatumReferenceFrame,
    EdgePointNominal,
    Feature,
    FeatureSource,
    FloatArray,
    LineNominal,
    Nominal,
    PlaneNominal,
    PointNominal,
    SlotNominal,
    SphereNominal,
    Tolerance,
    nominal_deviation_mm,
    source_file,
)
from lrplan.model.nominals import DerivationOptions, derive_points
from lrplan.model.strategy import candidates, choose, ring, target_candidates
from lrplan.visibility.onpart import face_normals_near, keep_filter

from . import Format, register_format

log = logging.getLogger(__name__)

QIF_NS = "http://qifstandards.org/xsd/qif3"
_NS = {"q": QIF_NS}
LINEAR_FACTORS_TO_MM = {"mm": 1.0, "millimeter": 1.0, "millimetre": 1.0, "inch": 25.4, "in": 25.4,
                        "m": 1000.0, "meter": 1000.0, "metre": 1000.0, "cm": 10.0, "foot": 304.8, "ft": 304.8}


@dataclass
class QifReport:
    """What was read and what was skipped (nominal type → count)."""

    features: list[Feature]
    skipped: dict[str, int] = field(default_factory=dict)
    off_surface: list[str] = field(default_factory=list)
    unit: str = "mm"
    scale_to_mm: float = 1.0
    characteristics: list[Characteristic] = field(default_factory=list)
    datums: list[Datum] = field(default_factory=list)
    datum_frames: list[DatumReferenceFrame] = field(default_factory=list)
    skipped_ids: dict[str, str] = field(default_factory=dict)  # QIF id → nominal type of skipped features
    dropped: list[str] = field(default_factory=list)  # characteristics/datums left out, each with why
    skip_reasons: dict[str, str] = field(default_factory=dict)  # QIF id → why a supported type was skipped
    qpid: str = ""  # the document's QPId
    id_max: int = 0  # its largest id (idMax, or the largest @id found)


def _parse(path: str | os.PathLike[str]) -> Any:
    from lxml import etree

    parser = etree.XMLParser(resolve_entities=False, no_network=True, huge_tree=False,
                             load_dtd=False, dtd_validation=False)
    try:
        tree = etree.parse(str(path), parser)
    except etree.XMLSyntaxError as exc:
        raise FormatError(f"not a well-formed XML document ({exc.msg})", where=str(path)) from None
    except OSError as exc:
        raise FormatError(f"cannot read the file ({exc})", where=str(path)) from None
    if tree.docinfo.internalDTD is not None and tree.docinfo.internalDTD.iterentities():
        raise FormatError("the document declares XML entities; lrplan does not expand them",
                          where=str(path), hint="remove the DOCTYPE")
    root = tree.getroot()
    if etree.QName(root).namespace != QIF_NS or etree.QName(root).localname != "QIFDocument":
        raise FormatError(f"not a QIF 3 document (root element {root.tag})", where=str(path))
    return root


def parse_numbers(text: str | None, where: str, count: int | None = None, multiple: int = 1) -> FloatArray:
    """The finite decimal numbers of a QIF list (``count`` of them, or a multiple of ``multiple``).

    Anything else (empty, ``0x10``, ``nan``, a PolyLine of 7 numbers) is a FormatError
    naming ``where`` and quoting the text.
    """
    words = (text or "").split()
    want = f"{count}" if count is not None else f"a multiple of {multiple}" if multiple > 1 else "finite"
    shown = _short_text(" ".join(words))
    try:
        values = np.array([float(t) for t in words], dtype=np.float64)
    except ValueError:
        raise FormatError(f"expected {want} numbers, got {shown!r}", where=where) from None
    size_ok = values.size == count if count is not None else values.size > 0 and values.size % multiple == 0
    if not size_ok or not np.all(np.isfinite(values)):
        raise FormatError(f"expected {want} finite numbers, got {values.size}: {shown!r}", where=where)
    return values


def parse_number(text: str | None, where: str) -> float:
    """One finite decimal number of a QIF element, or a FormatError naming ``where``."""
    return float(parse_numbers(text, where, count=1)[0])


def _short_text(text: str, limit: int = 60) -> str:
    return text if len(text) <= limit else text[: limit - 1] + "…"


def _numbers(el: Any, count: int, where: str) -> FloatArray:
    return parse_numbers(el.text if el is not None else None, where, count)


def _linear_scale(root: Any, where: str = "") -> tuple[str, float]:
    unit = root.find("q:FileUnits/q:PrimaryUnits/q:LinearUnit", _NS)
    if unit is None:
        return "mm", 1.0
    name = (unit.findtext("q:UnitName", namespaces=_NS) or "mm").strip()
    factor = unit.findtext("q:UnitConversion/q:Factor", namespaces=_NS)
    if factor is not None:  # the factor converts to the SI unit, the metre
        at = f"{where}: LinearUnit/UnitConversion/Factor" if where else "LinearUnit/UnitConversion/Factor"
        value = parse_number(factor, at)
        if value <= 0:
            raise FormatError(f"must be positive, got {value!r}", where=at)
        return name, value * 1000.0
    if name.lower() not in LINEAR_FACTORS_TO_MM:
        raise FormatError(f"unknown linear unit {name!r} without a conversion factor")
    return name, LINEAR_FACTORS_TO_MM[name.lower()]


def on_surface(surface: Any, points: FloatArray, normals: FloatArray, tol_mm: float = 0.1) -> np.ndarray:
    """Which points lie on ``surface`` (a trimesh) with the given outward normal
    (:func:`lrplan.visibility.onpart.probe_points`: the planner's own on-part test)."""
    from lrplan.visibility.onpart import probe_points

    return np.asarray(probe_points(surface, points, normals, tol_mm).ok)


@dataclass
class _Ctx:
    """One document being read: where it is, its unit scale, its definitions."""

    path: str
    file: str  # the source file name as outputs show it (never absolute)
    scale: float
    defs: dict[str, Any]
    point_sets: dict[str, tuple[FloatArray, FloatArray | None]]
    options: DerivationOptions
    surface: Any = None
    deg_per_angle: float = 180.0 / np.pi  # the document's angles (Sweep) in degrees per unit

    def vec(self, nom: Any, xpath: str, where: str, required: bool = True) -> Any:
        el = nom.find(xpath, _NS)
        if el is None:
            if required:
                raise FormatError(f"missing {xpath.replace('q:', '')}", where=where)
            return None
        return _numbers(el, 3, f"{where} {xpath.replace('q:', '')}")

    def unit_vec(self, nom: Any, xpath: str, where: str, required: bool = True) -> Any:
        v = self.vec(nom, xpath, where, required)
        if v is None:
            return None
        n = float(np.linalg.norm(v))
        if n < 1e-12:
            raise FormatError(f"zero {xpath.replace('q:', '')}", where=where, hint="give a unit vector")
        return v / n

    def point(self, nom: Any, xpath: str, where: str) -> FloatArray:
        return np.asarray(self.vec(nom, xpath, where) * self.scale)

    def size(self, d: Any, tag: str, where: str, required: bool = True) -> float | None:
        """A length of the feature definition, in mm; a size must be positive."""
        txt = d.findtext(f"q:{tag}", namespaces=_NS) if d is not None else None
        if txt is None:
            if required:
                raise FormatError(f"its feature definition has no {tag}", where=where)
            return None
        value = parse_number(txt, f"{where} {tag}") * self.scale
        if value <= 0:
            raise FormatError(f"{tag} must be a positive length, got {txt.strip()!r}", where=where,
                              hint="fix the feature definition")
        return value


def _nominal(ctx: _Ctx, tag: str, nom: Any, d: Any, where: str) -> Nominal | None:
    """The nominal geometry of a supported QIF feature nominal (None: not supported)."""
    internal = (d.findtext("q:InternalExternal", namespaces=_NS) if d is not None else None) != "EXTERNAL"
    if tag == "PointFeatureNominal":
        return PointNominal(ctx.point(nom, "q:Location", where), ctx.unit_vec(nom, "q:Normal", where))
    if tag == "EdgePointFeatureNominal":
        return EdgePointNominal(ctx.point(nom, "q:Location", where), ctx.unit_vec(nom, "q:Normal", where),
                                ctx.unit_vec(nom, "q:AdjacentNormal", where, required=False))
    if tag in ("CylinderFeatureNominal", "CylindricalSegmentFeatureNominal"):
        axis = ctx.unit_vec(nom, "q:Axis/q:Direction", where)
        start, arc = _sweep(ctx, nom, axis, where) if tag.startswith("CylindricalSegment") else (None, None)
        return CylinderNominal(ctx.point(nom, "q:Axis/q:AxisPoint", where), axis,
                               ctx.size(d, "Diameter", where) or 0.0,
                               ctx.size(d, "Length", where, required=False) or 0.0, internal, start, arc)
    if tag == "CircleFeatureNominal":
        return CircleNominal(ctx.point(nom, "q:Location", where), ctx.unit_vec(nom, "q:Normal", where),
                             ctx.size(d, "Diameter", where) or 0.0, internal)
    if tag == "ElongatedCircleFeatureNominal":
        return SlotNominal(ctx.point(nom, "q:CenterLine/q:StartPoint", where),
                           ctx.unit_vec(nom, "q:Normal", where),
                           ctx.unit_vec(nom, "q:CenterLine/q:Vector", where),
                           ctx.size(d, "Diameter", where) or 0.0, ctx.size(d, "Length", where) or 0.0,
                           internal)
    if tag == "PlaneFeatureNominal":
        poly_el = nom.find("q:PolyLine", _NS)
        poly = None
        if poly_el is not None and poly_el.text:
            poly = parse_numbers(poly_el.text, f"{where} PolyLine", multiple=3).reshape(-1, 3) * ctx.scale
        return PlaneNominal(ctx.point(nom, "q:Location", where), ctx.unit_vec(nom, "q:Normal", where), poly)
    if tag == "SphereFeatureNominal":
        return SphereNominal(ctx.point(nom, "q:Location", where), ctx.size(d, "Diameter", where) or 0.0,
                             internal)
    return None


def _sweep(ctx: _Ctx, nom: Any, axis: FloatArray, where: str) -> tuple[FloatArray | None, float | None]:
    """(the arc's start direction, its sweep in degrees) of a cylindrical segment: QIF's
    Sweep gives DirBeg and the DomainAngle limits from it about the axis (right-handed);
    the start is DirBeg turned by the first limit. A full turn is a cylinder (None, None)."""
    begin = ctx.unit_vec(nom, "q:Sweep/q:DirBeg", where)
    dom = _numbers(nom.find("q:Sweep/q:DomainAngle", _NS), 2, f"{where} Sweep/DomainAngle")
    dom = dom * ctx.deg_per_angle
    arc = float(dom[1] - dom[0])
    if not 0.0 < arc <= 360.0 + 1e-9:
        raise FormatError(f"its Sweep DomainAngle {dom[0]:g}..{dom[1]:g} deg is not an arc", where=where,
                          hint="give the start and end angles, the end above the start, at most a turn apart")
    if arc >= 360.0 - 1e-9:
        return None, None
    begin = begin - (begin @ axis) * axis
    if float(np.linalg.norm(begin)) < 1e-9:
        raise FormatError("its Sweep DirBeg lies along the axis", where=where,
                          hint="give a direction across it")
    start, _ = ring(np.zeros(3), axis, 1.0, np.radians([dom[0]]), begin / np.linalg.norm(begin))
    return start[0], arc


#: a line's face: its normal within this of perpendicular to the line (deg)
LINE_FACE_DEG = 5.0


def _faces_of_line(ctx: _Ctx, start: FloatArray, d: FloatArray, length: float,
                   given: list[FloatArray]) -> list[FloatArray]:
    """The normals of the faces a line may be measured on: those the file gives (its own
    Normal, the face a datum target names) when the line lies in them, then the part's
    faces along it (lrplan.visibility.onpart.face_normals_near)."""
    sin = np.sin(np.radians(LINE_FACE_DEG))
    out = [g for g in given if abs(float(g @ d)) <= sin]
    mid = start + 0.5 * length * d
    for n in face_normals_near(ctx.surface, mid, d):
        if all(float(n @ m) < np.cos(np.radians(LINE_FACE_DEG)) for m in out):
            out.append(n)
    return out


def _pick(ctx: _Ctx, noms: list[Nominal], target: bool = False) -> Nominal:
    """The first nominal (of one feature's candidate faces) a pattern of which lies on the part."""
    keep = _keep(ctx)
    pick = target_candidates if target else candidates
    for nominal in noms:
        if keep is None or any(bool(np.all(keep(c.points, c.normals))) for c in pick(nominal, ctx.options)):
            return nominal
    return noms[0]


def _line_feature(ctx: _Ctx, nom: Any, where: str) -> tuple[LineNominal | None, str]:
    """A QIF line nominal (Location, Direction, Length, Normal?) measured on a face it lies on:
    its Normal, else a face of the part along it; (None, why) when neither is known."""
    start, d = ctx.point(nom, "q:Location", where), ctx.unit_vec(nom, "q:Direction", where)
    txt = nom.findtext("q:Length", namespaces=_NS)
    length = parse_number(txt, f"{where} Length") * ctx.scale if txt is not None else 0.0
    if length <= 0:
        return None, "its length is unknown, so its hits cannot be spread along it"
    given = ctx.unit_vec(nom, "q:Normal", where, required=False)
    faces = _faces_of_line(ctx, start, d, length, [] if given is None else [given])
    if not faces:
        return None, ("the file gives no Normal and no face of the part lies along it (import it with its "
                      "part, lrplan import-step, to find the face)" if ctx.surface is None else
                      "no face of the part lies along it")
    return _pick(ctx, [LineNominal(start, d, length, n) for n in faces]), ""  # type: ignore[return-value]


def _keep(ctx: _Ctx) -> Any:
    return keep_filter(ctx.surface)


def _points(ctx: _Ctx, tag: str, nom: Any, nominal: Nominal,
            where: str) -> tuple[str, FloatArray, FloatArray, bool]:
    """The measured points: the nominal's own PointList when it has one, else the strategy's
    (lrplan.model.strategy), the first pattern on the part surface when one is given;
    the last item says whether lrplan derived them."""
    given = _listed_points(ctx, nom, nominal, where)
    if given is not None:
        return (*given, False)
    keep = _keep(ctx)
    chosen = choose(nominal, ctx.options, keep)
    if chosen is None:  # nothing on the part: the first pattern, reported off the surface
        kind, pts, nrm = derive_points(nominal, ctx.options)
        return kind, pts, nrm, True
    if chosen.measured_as:
        log.info("%s: measured as its %s (%s)", where, chosen.measured_as, chosen.why)
    return chosen.kind, chosen.points, chosen.normals, True


def _listed_points(ctx: _Ctx, nom: Any, nominal: Nominal,
                   where: str) -> tuple[str, FloatArray, FloatArray] | None:
    """Points the QIF gives for the feature (PointList → NominalPointSets), checked against the nominal."""
    refs = [el.text.strip() for el in nom.iterfind("q:PointList/*", _NS) if el.text]
    if not refs:
        return None
    missing = [r for r in refs if r not in ctx.point_sets]
    if missing:
        raise FormatError(f"PointList names missing NominalPointSet id(s) {', '.join(missing)}", where=where)
    pts = np.concatenate([ctx.point_sets[r][0] for r in refs]) * ctx.scale
    kind, _, derived_nrm = derive_points(nominal, ctx.options)
    normals = [ctx.point_sets[r][1] for r in refs]
    nrm = (np.concatenate(normals) if all(n is not None for n in normals)  # type: ignore[arg-type]
           else np.tile(derived_nrm[0], (len(pts), 1)))
    dev = nominal_deviation_mm(nominal, pts)
    worst = int(np.argmax(dev))
    if dev[worst] > NOMINAL_POINT_TOLERANCE_MM:
        raise FormatError(f"its measure point {worst + 1} is {dev[worst]:.3f} mm off its "
                          f"{nominal.shape} nominal (tolerance {NOMINAL_POINT_TOLERANCE_MM} mm)", where=where,
                          hint="the points contradict the nominal geometry: fix the points or the nominal")
    return kind, pts, nrm / np.linalg.norm(nrm, axis=1, keepdims=True)


def _point_sets(root: Any, path: str) -> dict[str, tuple[FloatArray, FloatArray | None]]:
    """NominalPointSets: id → (points (P, 3) in file units, normals or None)."""
    out: dict[str, tuple[FloatArray, FloatArray | None]] = {}
    for ps in root.iterfind("q:Features/q:NominalPointSets/q:NominalPointSet", _NS):
        where = f"{path}: NominalPointSet id={ps.get('id', '?')}"
        mps = ps.findall("q:MeasurePoint", _NS)
        pts = np.array([_numbers(mp.find("q:Point", _NS), 3, where) for mp in mps]).reshape(-1, 3)
        nrm = [mp.find("q:Normal", _NS) for mp in mps]
        normals = (np.array([_numbers(n, 3, where) for n in nrm]).reshape(-1, 3)
                   if nrm and all(n is not None for n in nrm) else None)
        out[ps.get("id", "")] = (pts, normals)
    return out


def _opposite_planes(ctx: _Ctx, nom: Any, d: Any, where: str) -> list[PlaneNominal]:
    """The two faces of an OppositeParallelPlanes nominal (a width): its CenterPlane moved
    ± Width/2 along its normal; outward normals for an external one (a tab), facing the
    centre for an internal one (a slot)."""
    centre = ctx.point(nom, "q:CenterPlane/q:Point", where)
    n = ctx.unit_vec(nom, "q:CenterPlane/q:Normal", where)
    half = (ctx.size(d, "Width", where) or 0.0) / 2
    internal = (d.findtext("q:InternalExternal", namespaces=_NS) if d is not None else None) == "INTERNAL"
    # the faces' extent when the definition gives it: Length along LengthVector, Depth across
    along = ctx.unit_vec(nom, "q:LengthVector", where, required=False)
    length, depth = ctx.size(d, "Length", where, required=False), ctx.size(d, "Depth", where, required=False)
    extent = None
    if along is not None and length and depth:
        along = along - (along @ n) * n
        along = along / np.linalg.norm(along)
        across = np.cross(n, along)
        corners = [(a, b) for a, b in ((1, 1), (-1, 1), (-1, -1), (1, -1))]
        extent = np.array([a * length / 2 * along + b * depth / 2 * across for a, b in corners])
    return [PlaneNominal(centre + s * half * n, (-s if internal else s) * n,
                         None if extent is None else centre + s * half * n + extent) for s in (1.0, -1.0)]


def _features(ctx: _Ctx, root: Any, report: QifReport, max_incidence_deg: float) -> dict[str, list[str]]:
    """Read the feature nominals into ``report``; return QIF nominal id → feature names (two
    for opposite parallel planes, one face each)."""
    from lxml import etree

    names: dict[str, list[str]] = {}
    used: dict[str, int] = {}
    for nom in root.iterfind("q:Features/q:FeatureNominals/*", _NS):
        if not isinstance(nom.tag, str):
            continue
        tag, nid = etree.QName(nom).localname, nom.get("id", "?")
        where = f"{ctx.path}: {tag} id={nid}"
        d = ctx.defs.get(nom.findtext("q:FeatureDefinitionId", namespaces=_NS) or "")
        base = ((nom.findtext("q:Name", namespaces=_NS) or "").strip()
                or f"{tag.replace('FeatureNominal', '')}_{nid}")
        if tag == "OppositeParallelPlanesFeatureNominal":
            faces = _opposite_planes(ctx, nom, d, where)  # the first face keeps the source id
            parts: list[tuple[Nominal, str, str]] = [
                (pl, f"{base} side {k + 1}", nid if k == 0 else f"{nid}/2") for k, pl in enumerate(faces)]
        elif tag == "LineFeatureNominal":
            line, why = _line_feature(ctx, nom, where)
            if line is None:
                report.skipped[tag] = report.skipped.get(tag, 0) + 1
                report.skipped_ids[nid], report.skip_reasons[nid] = tag, why
                log.warning("%s: left out: %s", where, why)
                continue
            parts = [(line, base, nid)]
        else:
            nominal = _nominal(ctx, tag, nom, d, where)
            if nominal is None:
                report.skipped[tag] = report.skipped.get(tag, 0) + 1
                report.skipped_ids[nid] = tag
                continue
            parts = [(nominal, base, nid)]
        for nominal, label, source_id in parts:
            as_tag = "PlaneFeatureNominal" if len(parts) > 1 else tag
            kind, pts, nrm, derived = _points(ctx, as_tag, nom, nominal, where)
            used[label] = used.get(label, 0) + 1
            name = label if used[label] == 1 else f"{label}_{used[label]}"
            feature = Feature(name, kind, np.asarray(pts, dtype=np.float64),
                              np.asarray(nrm, dtype=np.float64), float(max_incidence_deg), nominal,
                              FeatureSource(ctx.file, source_id, "qif"), derived)
            off = ctx.surface is not None and not on_surface(ctx.surface, feature.points_mm,
                                                             feature.normals).all()
            if off:
                report.off_surface.append(name)
            report.features.append(feature)
            names.setdefault(nid, []).append(name)
    return names


def _angular_factor(root: Any, path: str) -> float:
    """Degrees per unit of the document's PMI angles (QIF's default is the radian-based SI)."""
    unit = root.find("q:FileUnits/q:PrimaryUnits/q:PMIAngularUnit", _NS)
    if unit is None:
        unit = root.find("q:FileUnits/q:PrimaryUnits/q:AngularUnit", _NS)
    name = "degree" if unit is None else (unit.findtext("q:UnitName", namespaces=_NS) or "").strip().lower()
    if name in ("degree", "deg", "degrees"):
        return 1.0
    if name in ("radian", "rad", "radians"):
        return 180.0 / np.pi
    raise FormatError(f"unknown angular unit {name!r}", where=path, hint="use degree or radian")


def _id_max(root: Any) -> int:
    """The document's largest id: its idMax, or the largest @id when that is smaller."""
    ids = [int(v) for v in root.xpath("//@id") if str(v).isdigit()]
    declared = root.get("idMax", "")
    return max([*ids, int(declared) if declared.isdigit() else 0], default=0)


def _geometry_angle(root: Any) -> float:
    """Degrees per unit of the document's geometry angles (AngularUnit; radians by default)."""
    unit = root.find("q:FileUnits/q:PrimaryUnits/q:AngularUnit", _NS)
    name = "radian" if unit is None else (unit.findtext("q:UnitName", namespaces=_NS) or "").strip().lower()
    return 1.0 if name in ("degree", "deg", "degrees") else 180.0 / np.pi


_MISSING_HINT = "every FeatureNominalIds Id must be a feature nominal of the file"


def _unsupported(ids: list[str], report: QifReport) -> str:
    return "on unsupported feature(s) " + ", ".join(f"{report.skipped_ids[i]} id={i}" for i in ids)


def _ids(el: Any, xpath: str) -> list[str]:
    return [(i.text or "").strip() for i in el.iterfind(f"{xpath}/q:Id", _NS)]


def _xml(el: Any) -> str:
    from lxml import etree

    return str(etree.tostring(el, encoding="unicode", with_tail=False))


def _drop(report: QifReport, path: str, what: str, why: str) -> None:
    report.dropped.append(f"{what}: {why}")
    log.warning("%s: %s left out: %s", path, what, why)


def _feature_names(ids: list[str], names: dict[str, list[str]],
                   report: QifReport) -> tuple[list[str], list[str]]:
    """(feature names, ids of skipped unsupported features); raises for an id the file lacks."""
    skipped = [i for i in ids if i in report.skipped_ids]
    unknown = [i for i in ids if i not in names and i not in report.skipped_ids]
    if unknown:
        raise KeyError(", ".join(unknown))
    return [n for i in ids if i in names for n in names[i]], skipped


def _target_normals(ctx: _Ctx, feature: Any, point: FloatArray, along: FloatArray | None,
                    where: str) -> list[FloatArray]:
    """A point or line target's candidate normals: the face it names (its Normal), then the
    part's faces there."""
    given = ctx.unit_vec(feature, "q:Normal", where, required=False) if feature is not None else None
    hints = [] if given is None else [given]
    if along is not None:
        return _faces_of_line(ctx, point, along, 0.0, hints)
    out = hints
    for n in face_normals_near(ctx.surface, point):
        if all(float(n @ m) < np.cos(np.radians(LINE_FACE_DEG)) for m in out):
            out.append(n)
    return out


def _rectangle(ctx: _Ctx, rect: Any, where: str) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(centre, unit normal, corners (4, 3)) of a QIF Rectangle (CornerPoint, Length along
    LengthDirection, Width along WidthDirection)."""
    corner = ctx.point(rect, "q:CornerPoint", where)
    ld, wd = ctx.unit_vec(rect, "q:LengthDirection", where), ctx.unit_vec(rect, "q:WidthDirection", where)
    length = parse_number(rect.findtext("q:Length", namespaces=_NS), f"{where} Length") * ctx.scale
    width = parse_number(rect.findtext("q:Width", namespaces=_NS), f"{where} Width") * ctx.scale
    corners = np.array([corner, corner + length * ld, corner + length * ld + width * wd, corner + width * wd])
    n = np.cross(wd, ld)
    return corners.mean(axis=0), n / np.linalg.norm(n), corners


def _target_nominals(ctx: _Ctx, zone: Any, feature: Any, where: str) -> tuple[list[Nominal], str]:
    """A datum target's candidate nominals (point, line or area; its faces in order), or why none."""
    from lxml import etree

    if zone is None:
        tag = etree.QName(feature).localname if feature is not None else "nothing"
        if tag == "PointFeatureNominal":
            p = ctx.point(feature, "q:Location", where)
            noms: list[Nominal] = [PointNominal(p, n) for n in _target_normals(ctx, feature, p, None, where)]
            return noms, "no face at it"
        return [], f"it has no target zone and names a {tag}: lrplan reads point, line and area targets"
    ztag = etree.QName(zone).localname
    if ztag == "FeatureZonePoint" and zone.find("q:Point", _NS) is not None:
        p = ctx.point(zone, "q:Point", where)
        return [PointNominal(p, n) for n in _target_normals(ctx, feature, p, None, where)], "no face there"
    if ztag == "FeatureZoneCurveLine":
        a, b = ctx.point(zone, "q:Line/q:StartPoint", where), ctx.point(zone, "q:Line/q:EndPoint", where)
        length = float(np.linalg.norm(b - a))
        if length <= 0:
            return [], "its target line has no length"
        d = (b - a) / length
        given = ctx.unit_vec(feature, "q:Normal", where, required=False) if feature is not None else None
        faces = _faces_of_line(ctx, a, d, length, [] if given is None else [given])
        return [LineNominal(a, d, length, n) for n in faces], "no face of the part lies along its line"
    if ztag == "FeatureZoneAreaRectangular":
        centre, n, corners = _rectangle(ctx, zone.find("q:Rectangle", _NS), where)
        return [PlaneNominal(centre, s * n, corners) for s in (1.0, -1.0)], ""
    if ztag == "FeatureZoneAreaCircular":
        centre = ctx.point(zone, "q:Circle/q:CenterPoint", where)
        n = ctx.unit_vec(zone, "q:Circle/q:Normal", where)
        r = parse_number(zone.findtext("q:Circle/q:Diameter", namespaces=_NS), f"{where} Diameter")
        r *= ctx.scale / 2
        pts, _ = ring(centre, n, r, 2 * np.pi * np.arange(24) / 24)
        return [PlaneNominal(centre, s * n, pts) for s in (1.0, -1.0)], ""
    return [], f"its target zone is a {ztag}, which lrplan does not read"


def _datum_targets(ctx: _Ctx, root: Any, report: QifReport, max_incidence_deg: float) -> dict[str, str]:
    """Datum targets as features to measure (kind ``datum_target``, named "datum target
    <label>"): point, line and area targets measured as the standard defines them; returns
    DatumTarget id → feature name. One lrplan cannot read is left out, with why."""
    by_id = {el.get("id"): el for el in root.iterfind("q:Features/q:FeatureNominals/*", _NS)}
    by_id |= {el.get("id"): el for el in root.iterfind("q:FeatureZones/*", _NS)}
    out: dict[str, str] = {}
    for dt in root.iterfind("q:DatumTargetDefinitions/q:DatumTarget", _NS):
        tid, label = dt.get("id", "?"), (dt.findtext("q:DatumTargetLabel", namespaces=_NS) or "").strip()
        where = f"{ctx.path}: DatumTarget {label} id={tid}"
        feature = by_id.get((dt.findtext("q:FeatureNominalId", namespaces=_NS) or "").strip())
        zone = by_id.get((dt.findtext("q:TargetZoneId", namespaces=_NS) or "").strip())
        noms, why = _target_nominals(ctx, zone, feature, where)
        if not noms:
            _drop(report, ctx.path, f"datum target {label!r} (DatumTarget id={tid})", why)
            continue
        nominal = _pick(ctx, noms, target=True)
        cands = target_candidates(nominal, ctx.options)
        keep = _keep(ctx)
        d = next((c for c in cands if keep is None or bool(np.all(keep(c.points, c.normals)))), cands[0])
        feature_ = Feature(f"datum target {label}", "datum_target", d.points, d.normals,
                           float(max_incidence_deg), nominal, FeatureSource(ctx.file, tid, "qif"), True)
        if ctx.surface is not None and not on_surface(ctx.surface, d.points, d.normals).all():
            report.off_surface.append(feature_.name)
        report.features.append(feature_)
        out[tid] = feature_.name
    return out


def _datums(ctx: _Ctx, root: Any, names: dict[str, list[str]], report: QifReport,
            targets: dict[str, str]) -> dict[str, str]:
    """Datums on supported features or on datum targets; returns datum definition id → label."""
    labels: dict[str, str] = {}
    for dd in root.iterfind("q:DatumDefinitions/q:DatumDefinition", _NS):
        did, label = dd.get("id", "?"), (dd.findtext("q:DatumLabel", namespaces=_NS) or "").strip()
        what = f"datum {label!r} (DatumDefinition id={did})"
        if dd.find("q:FeatureNominalIds", _NS) is None:
            ids = _ids(dd, "q:DatumTargetIds")
            lost = [i for i in ids if i not in targets]
            if not ids or lost:
                _drop(report, ctx.path, what, "on no datum target" if not ids
                      else f"its datum target(s) id={', '.join(lost)} were left out")
                continue
            report.datums.append(Datum(label, tuple(targets[i] for i in ids), did))
            labels[did] = label
            continue
        try:
            feats, skipped = _feature_names(_ids(dd, "q:FeatureNominalIds"), names, report)
        except KeyError as exc:
            raise FormatError(f"{what} names missing feature nominal id(s) {exc.args[0]}", where=ctx.path,
                              hint=_MISSING_HINT) from None
        if skipped:
            _drop(report, ctx.path, what, _unsupported(skipped, report))
            continue
        report.datums.append(Datum(label, tuple(feats), did))
        labels[did] = label
    return labels


def _datum_frames(ctx: _Ctx, root: Any, labels: dict[str, str], report: QifReport) -> set[str]:
    frames: set[str] = set()
    for fr in root.iterfind("q:DatumReferenceFrames/q:DatumReferenceFrame", _NS):
        fid = fr.get("id", "?")
        refs: list[DatumReference] = []
        for datum in fr.iterfind("q:Datums/q:Datum", _NS):
            sd = datum.find("q:SimpleDatum", _NS)
            did = sd.findtext("q:DatumDefinitionId", namespaces=_NS) if sd is not None else None
            if did is None or did.strip() not in labels:
                refs = []
                break
            refs.append(DatumReference(labels[did.strip()],
                                       (datum.findtext("q:Precedence/q:PrecedenceEnum", namespaces=_NS)
                                        or "PRIMARY").strip(),
                                       (sd.findtext("q:MaterialModifier", namespaces=_NS) or "NONE").strip()))
        if not refs:
            _drop(report, ctx.path, f"datum reference frame id={fid}",
                  "a datum in it is compound or was left out")
            continue
        report.datum_frames.append(DatumReferenceFrame(fid, tuple(refs)))
        frames.add(fid)
    return frames


def _standard(root: Any) -> str:
    """The characteristics' formal standard as "ORGANIZATION designator" (e.g. "ASME Y14.5 2009")."""
    sid = (root.findtext("q:Characteristics/q:FormalStandardId", namespaces=_NS) or "").strip()
    for st in root.iterfind("q:StandardsDefinitions/q:Standard", _NS):
        if st.get("id") == sid:
            org = "".join(t.strip() for t in st.find("q:Organization", _NS).itertext()) \
                if st.find("q:Organization", _NS) is not None else ""
            return f"{org} {(st.findtext('q:Designator', namespaces=_NS) or '').strip()}".strip()
    return ""


def _linear_units(root: Any) -> tuple[dict[str, float], float]:
    """Every linear unit the document names (UnitName → mm per unit) and the PMI default
    (PMILinearUnit, else the primary LinearUnit) in mm per unit."""
    units = {k: v for k, v in LINEAR_FACTORS_TO_MM.items()}
    for el in root.iterfind("q:FileUnits//q:LinearUnit", _NS):
        name, factor = el.findtext("q:UnitName", namespaces=_NS), el.findtext("q:UnitConversion/q:Factor",
                                                                              namespaces=_NS)
        if name and factor:
            units[name.strip()] = float(factor) * 1000.0
    pmi = root.find("q:FileUnits/q:PrimaryUnits/q:PMILinearUnit", _NS)
    if pmi is None:
        pmi = root.find("q:FileUnits/q:PrimaryUnits/q:LinearUnit", _NS)
    name = (pmi.findtext("q:UnitName", namespaces=_NS) or "mm").strip() if pmi is not None else "mm"
    if name not in units:
        raise FormatError(f"unknown PMI linear unit {name!r} without a conversion factor")
    return units, units[name]


# the values of a characteristic that are lengths unless the characteristic is an angle
_VALUE_TAGS = ("ToleranceValue", "MaxValue", "MinValue", "TargetValue")


def _in_mm(el: Any, units: dict[str, float], default: float, angular: bool, what: str) -> None:
    """Rewrite a characteristic element's linear values in mm (``linearUnit="mm"``), so the
    carried QIF text agrees with the document lrplan writes (its length unit is mm)."""
    from lxml import etree

    for v in el.iter():
        if not isinstance(v.tag, str):
            continue
        unit = v.get("linearUnit")
        if unit is None and (angular or etree.QName(v).localname not in _VALUE_TAGS or v.get("angularUnit")):
            continue
        factor = default if unit is None else units.get(unit)
        if factor is None:
            raise FormatError(f"{what}: unknown linear unit {unit!r}", where="characteristic values")
        value = parse_number(v.text, f"{what} {etree.QName(v).localname}") * factor
        v.text = repr(round(value, 9))
        v.set("linearUnit", "mm")
        places = v.get("decimalPlaces")
        if places is not None and places.isdigit() and factor > 1:  # the stated resolution, in mm
            v.set("decimalPlaces", str(max(0, int(places) - int(np.floor(np.log10(factor))))))


def _tolerance(d: Any, deg: float, path: str) -> Tolerance:
    """The tolerance of a definition whose linear values are in mm already (:func:`_in_mm`)
    (``path``: the file, for errors)."""
    def num(xpath: str) -> float | None:
        el = d.find(xpath, _NS)
        if el is None or el.text is None:
            return None
        tag = str(d.tag).rsplit("}", 1)[-1]
        where = f"{tag} id={d.get('id', '?')} {xpath.replace('q:', '')}"
        return parse_number(el.text, where) * (1.0 if el.get("linearUnit") else deg)

    angular = "Angle" in d.tag or "Angular" in d.tag
    limit = (d.findtext("q:Tolerance/q:DefinedAsLimit", namespaces=_NS) or "").strip() == "true"
    modifier = (d.findtext("q:MaterialCondition", namespaces=_NS) or "NONE").strip()
    if modifier not in MATERIAL_CONDITIONS:
        tag = str(d.tag).rsplit("}", 1)[-1]
        raise FormatError(f"{tag} id={d.get('id', '?')} has MaterialCondition {modifier!r}", where=path,
                          hint=f"QIF 3 allows {', '.join(sorted(MATERIAL_CONDITIONS))}")
    return Tolerance(num("q:ToleranceValue"), num("q:Tolerance/q:MaxValue"), num("q:Tolerance/q:MinValue"),
                     "deg" if angular else "mm", limit, "" if modifier == "NONE" else modifier)


#: QIF 3's MaterialModifierEnumType (QIFLibrary/IntermediatesPMI.xsd)
MATERIAL_CONDITIONS = frozenset({"REGARDLESS", "LEAST", "MAXIMUM", "LEAST_RPR", "MAXIMUM_RPR", "NONE"})


def read_characteristics(ctx: _Ctx, root: Any, names: dict[str, list[str]], report: QifReport) -> None:
    """Characteristics (definitions + nominals), datums and DRFs on the features read.

    A characteristic on an unsupported feature (a cone, a line …), on feature zones or on
    a datum frame left out is dropped with a named warning (``report.dropped``); one that
    names a feature nominal or a definition the file does not have is an error.
    """
    from lxml import etree

    targets = _datum_targets(ctx, root, report, float(ctx.options.max_incidence_deg))
    labels = _datums(ctx, root, names, report, targets)
    frames = _datum_frames(ctx, root, labels, report)
    deg = _angular_factor(root, ctx.path)
    standard = _standard(root)
    units, pmi_mm = _linear_units(root)
    defs = {d.get("id"): d for d in root.iterfind("q:Characteristics/q:CharacteristicDefinitions/*", _NS)}
    for cn in root.iterfind("q:Characteristics/q:CharacteristicNominals/*", _NS):
        if not isinstance(cn.tag, str):
            continue
        kind, cid = etree.QName(cn).localname.removesuffix("CharacteristicNominal"), cn.get("id", "?")
        name = (cn.findtext("q:Name", namespaces=_NS) or "").strip() or f"{kind}_{cid}"
        what = f"characteristic {name!r} ({kind} id={cid})"
        def_id = (cn.findtext("q:CharacteristicDefinitionId", namespaces=_NS) or "").strip()
        if def_id not in defs:
            raise FormatError(f"{what} names missing characteristic definition id {def_id!r}", where=ctx.path)
        try:
            feats, skipped = _feature_names(_ids(cn, "q:FeatureNominalIds"), names, report)
        except KeyError as exc:
            raise FormatError(f"{what} names missing feature nominal id(s) {exc.args[0]}", where=ctx.path,
                              hint=_MISSING_HINT) from None
        d = defs[def_id]
        drf = (d.findtext("q:DatumReferenceFrameId", namespaces=_NS) or "").strip() or None
        zones = cn.find("q:FeatureZoneIds", _NS) is not None
        why = (_unsupported(skipped, report) if skipped else "applies to no feature" if not feats
               else "on feature zones, which lrplan does not read" if zones
               else f"its datum reference frame id={drf} was left out" if drf and drf not in frames else "")
        if why:
            _drop(report, ctx.path, what, why)
            continue
        angular = "Angle" in kind or "Angular" in kind
        d, cn = copy.deepcopy(d), copy.deepcopy(cn)
        _in_mm(d, units, pmi_mm, angular, what)
        _in_mm(cn, units, pmi_mm, angular, what)
        target = cn.find("q:TargetValue", _NS)
        report.characteristics.append(Characteristic(
            name, kind, tuple(feats), _tolerance(d, deg, ctx.path),
            None if target is None or target.text is None else parse_number(
                target.text, f"{ctx.path}: characteristic id={cid} TargetValue") * (
                1.0 if target.get("linearUnit") else deg),
            drf, FeatureSource(ctx.file, cid, "qif"), def_id, standard, _xml(d), _xml(cn)))


def read_report(path: str | os.PathLike[str], *, max_incidence_deg: float = 45.0, rim_points: int = 6,
                rim_offset_mm: float = 1.0, plane_points: int = 4, wall_arc_deg: float = 90.0,
                surface: Any = None, relative_to: str | os.PathLike[str] | None = None,
                strategy: DerivationOptions | None = None) -> QifReport:
    """Read a QIF 3.0 document's feature nominals as lrplan features, its characteristics,
    datums and datum reference frames, with what was skipped and why.

    ``strategy`` sets every count of the measurement strategy (the other keywords set a few
    of them, for compatibility). With ``surface`` (the tessellated part, a trimesh in mm)
    the targets are checked against it: the first pattern of the strategy on the part is
    taken (plane points among those on the face, the other side of a wall, the other
    opening of a bore, the lesser way), and features that still have points off the
    surface are reported in ``off_surface``. The features'
    source file is given relative to ``relative_to``'s folder when under it, else as
    the file's name (never absolute).
    """
    root = _parse(path)
    unit, scale = _linear_scale(root, str(path))
    ctx = _Ctx(str(path), source_file(path, relative_to), scale,
               {d.get("id"): d for d in root.iterfind("q:Features/q:FeatureDefinitions/*", _NS)},
               _point_sets(root, str(path)),
               strategy or DerivationOptions(rim_points, rim_offset_mm, plane_points, wall_arc_deg,
                                             max_incidence_deg=float(max_incidence_deg)),
               surface, _geometry_angle(root))
    report = QifReport([], unit=unit, scale_to_mm=scale,
                       qpid=(root.findtext("q:QPId", namespaces=_NS) or "").strip(), id_max=_id_max(root))
    if root.find("q:Features/q:FeatureNominals", _NS) is None:
        log.warning("%s: no FeatureNominals", path)
        return report
    names = _features(ctx, root, report, max_incidence_deg)
    read_characteristics(ctx, root, names, report)
    if report.off_surface:
        log.warning("%s: %d features have points off the part surface: %s", path, len(report.off_surface),
                    ", ".join(report.off_surface[:10]))
    for tag, n_skip in report.skipped.items():
        log.warning("%s: skipped %d %s (not a measurable point set for lrplan)", path, n_skip, tag)
    return report


def read_features(path: str | os.PathLike[str], **options: Any) -> list[Feature]:
    """The features of a QIF 3.0 document, in mm (see the module docstring for the conventions)."""
    return read_report(path, **options).features


register_format(Format("qif", (".qif",), read_features=read_features))
