"""QIF 3.0 measurement plan (``.qif``): features, laser radar, per-station best fits, ordered plan.

Structure (QIF 3.0.0, namespace http://qifstandards.org/xsd/qif3; see docs/formats.md, QIF):

- FileUnits: mm and degrees.
- CoordinateSystems: one per station — NominalTransform = the table pose R(θ) about the
  table axis (table frame → cell frame), AlignmentOperations/BestFit on the ACTUAL sphere
  FeatureItems measured at that station (the ≥ N_s common ones are the registration).
- MeasurementResources: the turntable + track as a Fixture with attributes (QIF has no
  turntable for a laser radar), the sensor as MeasurementDevices/LaserRadar.
- Product: one Part listing every feature nominal.
- Features: a PointFeatureDefinition per feature with one PointFeatureNominal per point
  ("name" or "name#k"), a SphereFeatureDefinition (Diameter = 2 R) and SphereFeatureNominal
  per tooling sphere, and FeatureItems: one PointFeatureItem per measured point and one
  SphereFeatureItem per (station, sphere) measurement. Unreached items keep their nominal
  with an AttributeStr "unreached" = reason and get no item.
- Plan: an OrderedPlanRoot, per station an OrderedActionGroup (SETUP_USAGE_GROUP) whose
  TextInstruction carries the move (AttributeD1 turntableAngleDeg / verticalAxisMm /
  travelTimeS) and the registration (AttributeI1 commonSpheres / registrationDepth,
  AttributeD1 registrationAreaMm2, and the predicted registrationUncertaintyMm (the 95 %
  radius of the transform's displacement at the part's worst point) /
  registrationUK2WorstMm (k = 2 along the worst direction there) / registrationCondition
  when finite; feature items carry u95Mm (the 95 % radius of the 3-D position error) /
  uK2WorstMm (2·√λ_max, k = 2 along the worst direction) / normalU95Mrad / budgetMm (the
  bound on u95Mm) likewise: QIF's attributes are its place for such figures); step 1
  MeasureSpecifiedFeatures on the sphere items, step 2 on the point items.

What the XSD does not check is checked by :func:`check_document` before writing: every
@n equals its child count, idMax ≥ every id, Normal/direction vectors are unit length, and
every FeatureItemIds/PreferredResourceIds Id names an existing element of the right kind.
QPId is a uuid5 of the program's JSON, so the same program always gives the same file.
"""

from __future__ import annotations

import json
import logging
import math
import os
import re
import uuid
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from lrplan.assembly.program import Beam, NominalFeature, Program, Vec3, for_output, program_inputs
from lrplan.errors import FormatError
from lrplan.files.io import atomic_path
from lrplan.model.cell import (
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
from lrplan.model.kinematics import rotation_matrices
from lrplan.model.strategy import LESSER, is_edge_scan, is_segment, measured_as
from lxml import etree

from . import Format, register_format
from .json import dumps as json_dumps

log = logging.getLogger(__name__)

QIF_NS = "http://qifstandards.org/xsd/qif3"
XSD_NS = "http://www.w3.org/2001/XMLSchema"
XMLDSIG_NS = "http://www.w3.org/2000/09/xmldsig#"
_Q = f"{{{QIF_NS}}}"
# a fixed namespace for uuid5 so that QPIds are reproducible across runs and machines
LRPLAN_QIF_NAMESPACE = uuid.UUID("6f1c2a4e-9b57-5d1e-8a3c-2e0b7c4d9f10")
UNIT_TOLERANCE = 1e-9


def _finite_attributes(pairs: tuple[tuple[str, float], ...]) -> list[tuple[str, str, str]]:
    """AttributeD1 triples of the finite values only (predicted accuracy: NaN = not assessed,
    ∞ = ill-conditioned registration, which QIF's xs:double attributes would not carry)."""
    return [("AttributeD1", name, fmt(v)) for name, v in pairs if math.isfinite(v)]


def fmt(x: float) -> str:
    """Exact text of a finite double (repr)."""
    x = float(x)
    if not math.isfinite(x):
        raise FormatError(f"QIF needs finite numbers, got {x!r}", where="program",
                          hint="the program holds a NaN or infinite coordinate")
    return repr(x)


def _v(values: Iterable[float]) -> str:
    return " ".join(fmt(x) for x in values)


def _unit(v: Sequence[float] | np.ndarray, what: str) -> Vec3:
    n = math.sqrt(sum(float(x) * float(x) for x in v))
    if not math.isfinite(n) or n == 0.0:
        raise FormatError(f"{what} has a zero or invalid direction {tuple(v)!r}", where="program",
                          hint="give a non-zero unit vector")
    return (float(v[0]) / n, float(v[1]) / n, float(v[2]) / n)


def qpid(program: Program) -> str:
    """Deterministic QPId of a program (uuid5 of its lossless JSON)."""
    return str(uuid.uuid5(LRPLAN_QIF_NAMESPACE, json_dumps(program, indent=None)))


class _Builder:
    """Assigns ids and builds elements; ids start at 1 and are unique in the document."""

    def __init__(self) -> None:
        self.last_id = 0

    def new_id(self) -> int:
        self.last_id += 1
        return self.last_id

    @staticmethod
    def sub(parent: etree._Element, tag: str, text: str | None = None, **attrs: str) -> etree._Element:
        el = etree.SubElement(parent, _Q + tag, attrs)
        if text is not None:
            el.text = text
        return el

    def listed(self, parent: etree._Element, tag: str, n: int) -> etree._Element:
        return self.sub(parent, tag, n=str(n))

    def ids(self, parent: etree._Element, tag: str, ids: Sequence[int]) -> etree._Element:
        el = self.listed(parent, tag, len(ids))
        for i in ids:
            self.sub(el, "Id", str(i))
        return el

    def attributes(self, parent: etree._Element, items: Sequence[tuple[str, str, str]]) -> None:
        """Attributes n=… with (element, name, value) triples, e.g. ("AttributeD1", "x", "1.0")."""
        el = self.listed(parent, "Attributes", len(items))
        for tag, name, value in items:
            self.sub(el, tag, name=name, value=value)


def _units(b: _Builder, root: etree._Element) -> None:
    pu = b.sub(b.sub(root, "FileUnits"), "PrimaryUnits")
    ang = b.sub(pu, "AngularUnit")
    b.sub(ang, "SIUnitName", "radian")
    b.sub(ang, "UnitName", "degree")
    b.sub(b.sub(ang, "UnitConversion"), "Factor", repr(math.pi / 180.0))
    lin = b.sub(pu, "LinearUnit")
    b.sub(lin, "SIUnitName", "meter")
    b.sub(lin, "UnitName", "mm")
    b.sub(b.sub(lin, "UnitConversion"), "Factor", "0.001")


# QIF element family of each nominal shape (…FeatureDefinition/Nominal/Item)
QIF_SHAPE = {"point": "PointFeature", "edge_point": "EdgePointFeature", "circle": "CircleFeature",
             "cylinder": "CylinderFeature", "plane": "PlaneFeature", "slot": "ElongatedCircleFeature",
             "sphere": "SphereFeature", "line": "LineFeature"}


def qif_family(nominal: Nominal) -> str:
    """The QIF element family of a nominal: its shape's, a cylinder swept over less than a
    turn being a CylindricalSegmentFeature (with its Sweep)."""
    if isinstance(nominal, CylinderNominal) and is_segment(nominal):
        return "CylindricalSegmentFeature"
    return QIF_SHAPE[nominal.shape]


@dataclass
class _Ids:
    """Every id of the document, decided before any element is built: the input's ids
    (feature nominals, characteristics, datums, frames) are kept, new ones come after them."""

    b: _Builder
    laser: int = 0
    fixture: int = 0
    method: int = 0
    part: int = 0
    tooling: int = 0
    standard: int = 0
    feature_def: dict[str, int] = field(default_factory=dict)
    feature_nom: dict[str, int] = field(default_factory=dict)  # shape features
    point_set: dict[str, int] = field(default_factory=dict)  # shape features' planned points
    point_nom: dict[tuple[str, int], int] = field(default_factory=dict)  # points-only features
    sphere_def: dict[str, int] = field(default_factory=dict)
    sphere_nom: dict[str, int] = field(default_factory=dict)
    sphere_items: list[list[tuple[int, str]]] = field(default_factory=list)  # per station
    feature_items: list[list[tuple[int, str, int]]] = field(default_factory=list)  # (id, feature, k | -1)
    cs: list[int] = field(default_factory=list)
    kept: dict[str, int] = field(default_factory=dict)  # "what:input id" → id in this document

    def keep(self, what: str, source_id: str, taken: set[int]) -> None:
        if source_id.isdigit() and int(source_id) not in taken:
            self.kept[f"{what}:{source_id}"] = int(source_id)
            taken.add(int(source_id))

    def of(self, what: str, source_id: str) -> int:
        key = f"{what}:{source_id}"
        if key not in self.kept:
            self.kept[key] = self.b.new_id()
        return self.kept[key]


def _assign_ids(b: _Builder, program: Program) -> _Ids:
    ids = _Ids(b)
    taken: set[int] = set()
    for f in program.features:  # a datum target's source id is its DatumTarget's, kept for that
        if f.nominal is not None and f.source.format == "qif":
            ids.keep("target" if f.kind == "datum_target" else "feature", f.source.id, taken)
    for ch in program.characteristics:
        ids.keep("characteristic", ch.source.id, taken)
        ids.keep("definition", ch.definition_id, taken)
    for d in program.datums:
        ids.keep("datum", d.id, taken)
    for fr in program.datum_frames:
        ids.keep("frame", fr.id, taken)
    sources = _qif_sources(program)
    # new elements take ids above every source document's ids (none reuses a dropped one's)
    b.last_id = max([*taken, *(int(str(s.get("id_max", 0))) for s in sources)], default=0)
    ids.laser, ids.fixture, ids.method, ids.part, ids.tooling, ids.standard = (b.new_id() for _ in range(6))
    for f in program.features:
        if len(f.points_mm) != len(f.normals):
            raise FormatError(f"feature {f.name!r} has {len(f.points_mm)} points but "
                              f"{len(f.normals)} normals", where="program", hint="give one normal per point")
        ids.feature_def[f.name] = b.new_id()
        if f.nominal is not None:
            key = (f.source.id if f"feature:{f.source.id}" in ids.kept and f.source.format == "qif"
                   and f.kind != "datum_target" else f.name)
            ids.feature_nom[f.name] = ids.of("feature", key)
            ids.point_set[f.name] = b.new_id()
        else:
            for k in range(len(f.points_mm)):
                ids.point_nom[(f.name, k)] = b.new_id()
    for s in program.spheres:
        ids.sphere_def[s.name], ids.sphere_nom[s.name] = b.new_id(), b.new_id()
    _assign_item_ids(ids, program)
    for ch in program.characteristics:
        ids.of("definition", ch.definition_id)
        ids.of("characteristic", ch.source.id)
    for d in program.datums:
        ids.of("datum", d.id)
    for f in program.features:
        if f.kind == "datum_target":
            ids.of("target", f.source.id or f.name)
    for fr in program.datum_frames:
        ids.of("frame", fr.id)
    return ids


def _assign_item_ids(ids: _Ids, program: Program) -> None:
    b = ids.b
    by_name = {f.name: f for f in program.features}
    spheres = set(ids.sphere_nom)
    for st in program.stations:
        ids.sphere_items.append([])
        for sm in st.spheres:
            if sm.sphere not in spheres:
                raise FormatError(f"station {st.index} measures undefined sphere {sm.sphere!r}",
                                  where="program")
            ids.sphere_items[-1].append((b.new_id(), sm.sphere))
        ids.feature_items.append([])
        for fm in st.features:
            f = by_name.get(fm.feature)
            if f is None:
                raise FormatError(f"station {st.index} measures undefined feature {fm.feature!r}",
                                  where="program")
            ks = [-1] if f.nominal is not None else list(range(len(f.points_mm)))
            ids.feature_items[-1].extend((b.new_id(), fm.feature, k) for k in ks)
    ids.cs = [b.new_id() for _ in program.stations]


def to_element(program: Program) -> etree._Element:
    """The QIF document of a program (validates against the QIF 3.0 XSD set).

    The program is written as :func:`lrplan.assembly.program.for_output` rounds it, so the same
    program always gives the same bytes.
    """
    program = for_output(program)
    c = program.cell
    b = _Builder()
    ids = _assign_ids(b, program)
    root = etree.Element(_Q + "QIFDocument", {"versionQIF": "3.0.0", "idMax": "0"}, nsmap={None: QIF_NS})
    b.sub(root, "QPId", qpid(program))
    header = b.sub(root, "Header")
    app = b.sub(header, "Application")
    b.sub(app, "Name", "lrplan")
    b.sub(app, "Organization", "lrplan (open source)")
    b.sub(header, "Description",
          f"Laser-radar measurement program for cell {c.name!r}: {program.n_stations} stations, "
          f"status {program.status}, cycle {program.cycle_s!r} s")
    _left_out_comments(header, program)
    _external_references(b, root, program)
    if program.characteristics:
        _standards(b, root, program, ids)
    _units(b, root)
    if program.datums or any(f.kind == "datum_target" for f in program.features):
        _datum_definitions(b, root, program, ids)
    if program.stations:
        _coordinate_systems(b, root, program, ids)
    if program.datum_frames:
        _datum_frames(b, root, program, ids)
    _resources(b, root, program, ids)
    if program.features or program.spheres:
        _product(b, root, program, ids)
        _features(b, root, program, ids)
    if program.characteristics:
        _characteristics(b, root, program, ids)
    if program.stations:
        _plan(b, root, program, ids)
    root.set("idMax", str(b.last_id))
    return root


def _qif_sources(program: Program) -> list[dict[str, object]]:
    stats = {k: json.loads(v) for k, v in program.stats}
    return [s for s in stats.get("qif_sources") or [] if isinstance(s, dict)]


def _external_references(b: _Builder, root: etree._Element, program: Program) -> None:
    """ExternalQIFReferences: the QIF documents the features, characteristics and datums came from."""
    from urllib.parse import quote

    sources = [s for s in _qif_sources(program) if _UUID.fullmatch(str(s.get("qpid", "")))]
    if not sources:
        return
    refs = b.listed(root, "ExternalQIFReferences", len(sources))
    for s in sources:
        doc = b.sub(refs, "ExternalQIFDocument", id=str(b.new_id()))
        b.sub(doc, "QPId", str(s["qpid"]))
        b.sub(doc, "URI", quote(str(s.get("file", "")), safe="/._-"))
        b.sub(doc, "Description", "the MBD document the features, characteristics and datums come from")


_UUID = re.compile(r"[0-9a-fA-F]{8}-[0-9a-fA-F]{4}-[0-9a-fA-F]{4}-[0-9a-fA-F]{4}-[0-9a-fA-F]{12}")


def _comment_text(text: str) -> str:
    """Text an XML comment may hold (no "--", not ending in "-")."""
    return text.replace("--", "- -").rstrip("-") + (" " if text.endswith("-") else "")


def _left_out_comments(header: etree._Element, program: Program) -> None:
    """XML comments in the Header listing what the inputs hold that lrplan does not carry,
    and the derived points it moved onto the part (QIF has no element for either)."""
    stats = {k: json.loads(v) for k, v in program.stats}
    items = stats.get("left_out") or []
    header.append(etree.Comment(_comment_text(f" lrplan left out {len(items)} item(s) of the inputs it "
                                              "cannot carry ")))
    for it in items:
        header.append(etree.Comment(_comment_text(f" left out {it.get('what', '')} {it.get('id', '')}: "
                                                  f"{it.get('reason', '')} ")))
    for note in stats.get("moved_onto_part") or []:
        header.append(etree.Comment(_comment_text(f" moved onto the part: {note} ")))


def _coordinate_systems(b: _Builder, root: etree._Element, program: Program, ids: _Ids) -> None:
    """One CoordinateSystem per station: NominalTransform = the table pose R(θ) about the
    table axis (table frame → cell frame); the best fit that registers the station.

    Station 1 is fitted to the spheres' nominals (BaseFeatures: its sphere nominals,
    NOMINAL); station t ≥ 2 to the common spheres *as measured at earlier stations*
    (BaseFeatures: for each common sphere, its item at the first station that measured
    it, ACTUAL) — the registration chain the program relies on.
    """
    c = program.cell
    css = b.sub(root, "CoordinateSystems")
    defs = b.listed(css, "CoordinateSystemDefinitions", len(program.stations))
    first_item: dict[str, int] = {}
    rotations = rotation_matrices(np.array([st.theta_deg for st in program.stations]),
                                  np.array(_unit(c.table_axis_direction, "the table axis")))
    for st, cs_id, items, rot in zip(program.stations, ids.cs, ids.sphere_items, rotations, strict=True):
        cs = b.sub(defs, "CoordinateSystem", id=str(cs_id))
        b.sub(cs, "Name", f"station {st.index} (z={st.z_mm!r} mm, theta={st.theta_deg!r} deg)")
        p = np.array(c.table_axis_point_mm)
        nt = b.sub(cs, "NominalTransform")
        rot_el = b.sub(nt, "Rotation")
        # the rotation's columns are the table frame's axes in the cell frame
        for tag, col in zip(("XDirection", "YDirection", "ZDirection"), rot.T, strict=True):
            b.sub(rot_el, tag, _v(_unit(col, "a station rotation")))
        b.sub(nt, "Origin", _v(p - rot @ p))
        if st.index == 1:
            base = [("NOMINAL", ids.sphere_nom[name]) for _, name in items]
        else:
            base = [("ACTUAL", first_item[name]) for _, name in items if name in first_item]
        for item_id, name in items:
            first_item.setdefault(name, item_id)
        if not base:
            continue
        ops = b.listed(cs, "AlignmentOperations", 1)
        bf = b.listed(ops, "BestFit", len(base))  # n = number of base features
        b.sub(bf, "SequenceNumber", "1")
        dof = b.listed(bf, "DegreesOfFreedom", 6)
        for d in ("U", "V", "W", "X", "Y", "Z"):
            b.sub(dof, "DegreeOfFreedom", d)
        for seq, (component, feature_id) in enumerate(base, start=1):
            bfe = b.sub(bf, "BaseFeature")
            b.sub(bfe, "ReferencedComponent", component)
            b.sub(bfe, "FeatureId", str(feature_id))
            b.sub(bfe, "SequenceNumber", str(seq))


def _resources(b: _Builder, root: etree._Element, program: Program, ids: _Ids) -> None:
    """The turntable/track fixture and the laser radar."""
    c = program.cell
    res = b.sub(root, "MeasurementResources")
    fixtures = b.listed(res, "Fixtures", 1)
    fx = b.sub(fixtures, "Fixture", id=str(ids.fixture))
    b.sub(fx, "Name", "turntable and vertical track")
    b.sub(fx, "Description", "Turntable (theta, degrees, about the axis) carrying the part and the tooling "
                             "spheres; vertical track (z, mm) carrying the laser radar.")
    b.attributes(fx, [
        ("AttributeD3", "tableAxisPointMm", _v(c.table_axis_point_mm)),
        ("AttributeD3", "tableAxisDirection", _v(_unit(c.table_axis_direction, "the table axis"))),
        ("AttributeD2", "tableThetaRangeDeg", _v(c.table_theta_range_deg)),
        ("AttributeBool", "tableContinuous", "true" if c.table_continuous else "false"),
        ("AttributeD1", "tableSpeedDegPerS", fmt(c.table_speed_deg_s)),
        ("AttributeD3", "trackOriginMm", _v(c.track_origin_mm)),
        ("AttributeD3", "trackDirection", _v(_unit(c.track_direction, "the track direction"))),
        ("AttributeD2", "trackZRangeMm", _v(c.track_z_range_mm)),
        ("AttributeD1", "trackSpeedMmPerS", fmt(c.track_speed_mm_s)),
        ("AttributeD1", "homeZMm", fmt(c.home_z_mm)),
        ("AttributeD1", "homeThetaDeg", fmt(c.home_theta_deg)),
        ("AttributeI1", "requiredCommonSpheres", str(int(c.n_s))),
    ])
    devices = b.listed(res, "MeasurementDevices", 1)
    lr = b.sub(devices, "LaserRadar", id=str(ids.laser))
    b.sub(lr, "Name", "laser radar")
    b.sub(lr, "Description", f"laser radar on the vertical track of cell {c.name!r}")
    b.attributes(lr, [
        ("AttributeD3", "sensorOffsetMm", _v(c.sensor_offset_mm)),
        ("AttributeD2", "azimuthRangeDeg", _v(c.sensor_azimuth_range_deg)),
        ("AttributeD2", "elevationRangeDeg", _v(c.sensor_elevation_range_deg)),
        ("AttributeD1", "timePerSphereS", fmt(c.time_per_sphere_s)),
        ("AttributeD1", "timePerPointS", fmt(c.time_per_point_s)),
    ])
    b.sub(lr, "MaxMeasurementRange", fmt(c.sensor_range_mm[1]))
    b.sub(lr, "MinMeasurementRange", fmt(c.sensor_range_mm[0]))


def _product(b: _Builder, root: etree._Element, program: Program, ids: _Ids) -> None:
    """Two parts: the workpiece with its features (the root part) and, apart from it, the
    tooling spheres on the turntable fixture."""
    part_noms = [ids.feature_nom[f.name] for f in program.features if f.name in ids.feature_nom]
    part_noms += list(ids.point_nom.values())
    parts = [(ids.part, program.cell.name or "part", part_noms),
             (ids.tooling, "tooling spheres (turntable fixture)", list(ids.sphere_nom.values()))]
    parts = [p for p in parts if p[2]]
    prod = b.sub(root, "Product")
    ps = b.listed(prod, "PartSet", len(parts))
    for part_id, name, noms in parts:
        part = b.sub(ps, "Part", id=str(part_id))
        b.sub(b.sub(part, "Header"), "Name", name)
        b.ids(part, "FeatureNominalIds", noms)
    b.sub(b.sub(prod, "RootPart"), "Id", str(parts[0][0]))


def _features(b: _Builder, root: etree._Element, program: Program, ids: _Ids) -> None:
    feats = b.sub(root, "Features")
    fdefs = b.listed(feats, "FeatureDefinitions", len(ids.feature_def) + len(ids.sphere_def))
    for f in program.features:
        _feature_definition(b, fdefs, f, ids.feature_def[f.name])
    for s in program.spheres:
        sd = b.sub(fdefs, "SphereFeatureDefinition", id=str(ids.sphere_def[s.name]))
        b.sub(sd, "InternalExternal", "EXTERNAL")
        b.sub(sd, "Diameter", fmt(2.0 * s.radius_mm))
    unreached = {(u.what, u.name): u.reason for u in program.unreached}
    n_noms = len(ids.feature_nom) + len(ids.point_nom) + len(ids.sphere_nom)
    fnoms = b.listed(feats, "FeatureNominals", n_noms)
    for f in program.features:
        if f.nominal is not None:
            _shape_nominal(b, fnoms, f, ids, unreached.get(("feature", f.name)))
        else:
            _point_nominals(b, fnoms, f, ids, unreached.get(("feature", f.name)))
    for s in program.spheres:
        sn = b.sub(fnoms, "SphereFeatureNominal", id=str(ids.sphere_nom[s.name]))
        attrs = [("AttributeBool", "toolingSphere", "true")]
        if ("sphere", s.name) in unreached:
            attrs.append(("AttributeStr", "unreached", unreached[("sphere", s.name)]))
        b.attributes(sn, attrs)
        b.sub(sn, "Name", s.name)
        b.sub(sn, "FeatureDefinitionId", str(ids.sphere_def[s.name]))
        b.sub(sn, "Location", _v(s.center_mm))
    n_items = sum(len(x) for x in ids.sphere_items) + sum(len(x) for x in ids.feature_items)
    if n_items:
        _feature_items(b, b.listed(feats, "FeatureItems", n_items), program, ids)
    shaped = [f for f in program.features if f.nominal is not None]
    if shaped:
        sets = b.listed(feats, "NominalPointSets", len(shaped))
        for f in shaped:
            ps = b.sub(sets, "NominalPointSet", id=str(ids.point_set[f.name]), n=str(len(f.points_mm)))
            for k, (p, n) in enumerate(zip(f.points_mm, f.normals, strict=True)):
                mp = b.sub(ps, "MeasurePoint", id=str(b.new_id()))
                b.sub(mp, "Point", _v(p))
                b.sub(mp, "Normal", _v(_unit(n, f"the normal of feature {f.name!r} point {k + 1}")))


def _feature_definition(b: _Builder, parent: etree._Element, f: NominalFeature, def_id: int) -> None:
    if f.nominal is None:
        b.sub(parent, "PointFeatureDefinition", id=str(def_id))
        return
    nominal = f.nominal.to_nominal()
    d = b.sub(parent, qif_family(nominal) + "Definition", id=str(def_id))
    if isinstance(nominal, CircleNominal | CylinderNominal | SphereNominal | SlotNominal):
        b.sub(d, "InternalExternal", "INTERNAL" if nominal.internal else "EXTERNAL")
    elif isinstance(nominal, EdgePointNominal):
        b.sub(d, "InternalExternal", "NOT_APPLICABLE")  # lrplan does not know the edge's side
    if isinstance(nominal, SlotNominal):
        b.sub(d, "Diameter", fmt(nominal.width_mm))
        b.sub(d, "Length", fmt(nominal.length_mm))
    elif isinstance(nominal, CircleNominal | CylinderNominal | SphereNominal):
        b.sub(d, "Diameter", fmt(nominal.diameter_mm))
    if isinstance(nominal, CylinderNominal) and nominal.length_mm > 0:
        b.sub(d, "Length", fmt(nominal.length_mm))


def _nominal_attributes(f: NominalFeature, unreached: str | None) -> list[tuple[str, str, str]]:
    attrs = [("AttributeStr", "featureKind", f.kind),
             ("AttributeD1", "maxIncidenceDeg", fmt(f.max_incidence_deg))]
    nominal = None if f.nominal is None else f.nominal.to_nominal()
    if is_edge_scan(f.kind, nominal):  # the PointList holds the edge hits, not the beam targets
        attrs.append(("AttributeStr", "measurementStrategy",
                      "laser-radar edge scan: the beam scans the face beside the edge; "
                      "the points are the edge"))
    lesser = measured_as(f.kind, nominal)
    if lesser:
        attrs.append(("AttributeStr", "measuredAs",
                      f"{lesser} (the lesser way: {LESSER[lesser]})"))
    if f.source.file:
        attrs.append(("AttributeStr", "sourceFile", f.source.file))
    if f.source.id:
        attrs.append(("AttributeStr", "sourceId", f.source.id))
    if unreached is not None:
        attrs.append(("AttributeStr", "unreached", unreached))
    return attrs


def _shape_nominal(b: _Builder, parent: etree._Element, f: NominalFeature, ids: _Ids,
                   unreached: str | None) -> None:
    """A feature's shape nominal with its geometry, and its planned points as its PointList."""
    assert f.nominal is not None
    nominal = f.nominal.to_nominal()
    el = b.sub(parent, qif_family(nominal) + "Nominal", id=str(ids.feature_nom[f.name]))
    b.attributes(el, _nominal_attributes(f, unreached))
    b.sub(el, "Name", f.name)
    b.sub(el, "FeatureDefinitionId", str(ids.feature_def[f.name]))
    b.sub(b.listed(el, "PointList", 1), "WholePointSetId", str(ids.point_set[f.name]))
    what = f"feature {f.name!r}"
    if isinstance(nominal, PointNominal | EdgePointNominal):
        b.sub(el, "Location", _v(nominal.position_mm))
        b.sub(el, "Normal", _v(_unit(nominal.normal, what)))
        if isinstance(nominal, EdgePointNominal) and nominal.edge_normal is not None:
            b.sub(el, "AdjacentNormal", _v(_unit(nominal.edge_normal, what)))
    elif isinstance(nominal, CircleNominal):
        b.sub(el, "Location", _v(nominal.centre_mm))
        b.sub(el, "Normal", _v(_unit(nominal.axis, what)))
    elif isinstance(nominal, CylinderNominal):
        axis = b.sub(el, "Axis")
        b.sub(axis, "AxisPoint", _v(nominal.axis_point_mm))
        b.sub(axis, "Direction", _v(_unit(nominal.direction, what)))
        if is_segment(nominal):  # DirBeg at the arc's start, the arc from 0 (degrees, FileUnits)
            assert nominal.arc_start is not None and nominal.arc_deg is not None
            sweep = b.sub(el, "Sweep")
            b.sub(sweep, "DirBeg", _v(_unit(nominal.arc_start, what)))
            b.sub(sweep, "DomainAngle", f"0 {fmt(nominal.arc_deg)}")
    elif isinstance(nominal, LineNominal):
        b.sub(el, "Location", _v(nominal.start_mm))
        b.sub(el, "Direction", _v(_unit(nominal.direction, what)))
        b.sub(el, "Length", fmt(nominal.length_mm))
        b.sub(el, "Normal", _v(_unit(nominal.normal, what)))
    elif isinstance(nominal, PlaneNominal):
        b.sub(el, "Location", _v(nominal.point_mm))
        b.sub(el, "Normal", _v(_unit(nominal.normal, what)))
        if nominal.extent_mm is not None:
            poly = np.asarray(nominal.extent_mm)
            b.sub(el, "PolyLine", _v(poly.ravel()), count=str(len(poly)))
    elif isinstance(nominal, SlotNominal):
        line = b.sub(el, "CenterLine")
        b.sub(line, "StartPoint", _v(nominal.centre_mm))
        b.sub(line, "Vector", _v(_unit(nominal.length_direction, what)))
        b.sub(el, "Normal", _v(_unit(nominal.axis, what)))
    else:
        b.sub(el, "Location", _v(nominal.centre_mm))


def _point_nominals(b: _Builder, parent: etree._Element, f: NominalFeature, ids: _Ids,
                    unreached: str | None) -> None:
    """A feature known by its points only: one PointFeatureNominal per point ("name#k")."""
    for k, (p, n) in enumerate(zip(f.points_mm, f.normals, strict=True)):
        pn = b.sub(parent, "PointFeatureNominal", id=str(ids.point_nom[(f.name, k)]))
        b.attributes(pn, _nominal_attributes(f, unreached))
        b.sub(pn, "Name", _point_name(f.name, k, len(f.points_mm)))
        b.sub(pn, "FeatureDefinitionId", str(ids.feature_def[f.name]))
        b.sub(pn, "Location", _v(p))
        b.sub(pn, "Normal", _v(_unit(n, f"the normal of feature {f.name!r} point {k + 1}")))


def _beam_attributes(bm: Beam, incidence: bool = True) -> list[tuple[str, str, str]]:
    attrs = [("AttributeD1", "beamAzimuthDeg", fmt(bm.azimuth_deg)),
             ("AttributeD1", "beamElevationDeg", fmt(bm.elevation_deg)),
             ("AttributeD1", "beamRangeMm", fmt(bm.range_mm))]
    return attrs + ([("AttributeD1", "incidenceDeg", fmt(bm.incidence_deg))] if incidence else [])


def _feature_items(b: _Builder, fitems: etree._Element, program: Program, ids: _Ids) -> None:
    """Per station: a SphereFeatureItem per sphere measured, a shape item per feature (a
    PointFeatureItem per point for points-only features), each tied to the station's CS."""
    by_name = {f.name: f for f in program.features}
    for st, cs_id, s_items, f_items in zip(program.stations, ids.cs, ids.sphere_items, ids.feature_items,
                                           strict=True):
        commons = set(st.common_spheres)
        beams = {sm.sphere: sm.beam for sm in st.spheres}
        for item_id, name in s_items:
            it = b.sub(fitems, "SphereFeatureItem", id=str(item_id))
            b.attributes(it, [("AttributeI1", "station", str(st.index)),
                              ("AttributeBool", "commonSphere", "true" if name in commons else "false"),
                              *_beam_attributes(beams[name], incidence=False)])
            b.sub(it, "FeatureNominalId", str(ids.sphere_nom[name]))
            b.sub(it, "FeatureName", f"{name}@station{st.index}")
            b.sub(it, "CoordinateSystemId", str(cs_id))
            b.sub(b.sub(it, "DeterminationMode"), "Checked")
        measured = {fm.feature: fm for fm in st.features}
        for item_id, name, k in f_items:
            fm, f = measured[name], by_name[name]
            attrs = [("AttributeI1", "station", str(st.index)), ("AttributeD1", "quality", fmt(fm.quality))]
            attrs += _finite_attributes((("u95Mm", fm.u95_mm), ("uK2WorstMm", fm.u_k2_worst_mm),
                                         ("normalU95Mrad", fm.normal_u95_mrad), ("budgetMm", fm.budget_mm)))
            if k >= 0:
                family, nom_id = "PointFeature", ids.point_nom[(name, k)]
                attrs += _beam_attributes(fm.beams[k]) if k < len(fm.beams) else []
                label = _point_name(name, k, len(f.points_mm))
            else:
                assert f.nominal is not None
                family, nom_id, label = qif_family(f.nominal.to_nominal()), ids.feature_nom[name], name
                attrs.append(("AttributeD1", "worstIncidenceDeg", fmt(fm.incidence_deg)))
            it = b.sub(fitems, family + "Item", id=str(item_id))
            b.attributes(it, attrs)
            b.sub(it, "FeatureNominalId", str(nom_id))
            b.sub(it, "FeatureName", label)
            b.sub(it, "CoordinateSystemId", str(cs_id))
            b.sub(b.sub(it, "DeterminationMode"), "Checked")


def _point_name(feature: str, k: int, n_points: int) -> str:
    return feature if n_points == 1 else f"{feature}#{k + 1}"


STANDARDS_ORGANIZATIONS = ("AIAG", "ANSI", "ASAM", "ASME", "AWS", "BSI", "DIN", "DOD", "EASC", "GOST",
                           "IEC", "ISO", "JIS", "NIST", "SAC")


def _standards(b: _Builder, root: etree._Element, program: Program, ids: _Ids) -> None:
    """The characteristics' standard (e.g. "ASME Y14.5 2009", as the input QIF gives it)."""
    standard = next((ch.standard for ch in program.characteristics if ch.standard), "ASME Y14.5")
    org, _, designator = standard.partition(" ")
    defs = b.listed(root, "StandardsDefinitions", 1)
    st = b.sub(defs, "Standard", id=str(ids.standard))
    orgs = b.sub(st, "Organization")
    if org in STANDARDS_ORGANIZATIONS:
        b.sub(orgs, "StandardsOrganizationEnum", org)
    else:
        b.sub(orgs, "OtherStandardsOrganization", org)
    b.sub(st, "Designator", designator or standard)


def target_label(feature: str) -> str:
    """A datum target's label from its feature's name ("datum target A1" → "A1")."""
    return feature.removeprefix("datum target ")


def _datum_definitions(b: _Builder, root: etree._Element, program: Program, ids: _Ids) -> None:
    """The datums: on their features, or on datum targets (DatumTargetIds, then the targets'
    DatumTargetDefinitions, each on its feature nominal)."""
    noms = _nominal_ids_by_name(program, ids)
    by_name = {f.name: f for f in program.features}
    targets = [f for f in program.features if f.kind == "datum_target"]

    def target_id(name: str) -> int:
        f = by_name[name]
        return ids.of("target", f.source.id or f.name)

    defs = b.listed(root, "DatumDefinitions", len(program.datums)) if program.datums else None
    for d in program.datums:
        assert defs is not None
        dd = b.sub(defs, "DatumDefinition", id=str(ids.of("datum", d.id)))
        b.sub(dd, "DatumLabel", d.label)
        if d.features and all(by_name[n].kind == "datum_target" for n in d.features if n in by_name):
            b.ids(dd, "DatumTargetIds", [target_id(n) for n in d.features])
        else:
            b.ids(dd, "FeatureNominalIds", [i for name in d.features for i in noms[name]])
    if targets:
        tdefs = b.listed(root, "DatumTargetDefinitions", len(targets))
        for f in targets:
            dt = b.sub(tdefs, "DatumTarget", id=str(target_id(f.name)))
            b.sub(dt, "DatumTargetLabel", target_label(f.name))
            b.sub(dt, "FeatureNominalId", str(noms[f.name][0]))


def _datum_frames(b: _Builder, root: etree._Element, program: Program, ids: _Ids) -> None:
    by_label = {d.label: ids.of("datum", d.id) for d in program.datums}
    frames = b.listed(root, "DatumReferenceFrames", len(program.datum_frames))
    for fr in program.datum_frames:
        el = b.sub(frames, "DatumReferenceFrame", id=str(ids.of("frame", fr.id)))
        datums = b.listed(el, "Datums", len(fr.datums))
        for ref in fr.datums:
            datum = b.sub(datums, "Datum")
            sd = b.sub(datum, "SimpleDatum")
            b.sub(sd, "DatumDefinitionId", str(by_label[ref.datum]))
            b.sub(sd, "MaterialModifier", ref.material_modifier)
            b.sub(sd, "ReferencedComponent", "NOMINAL")
            b.sub(b.sub(datum, "Precedence"), "PrecedenceEnum", ref.precedence)


def _nominal_ids_by_name(program: Program, ids: _Ids) -> dict[str, list[int]]:
    out: dict[str, list[int]] = {}
    for f in program.features:
        out[f.name] = ([ids.feature_nom[f.name]] if f.name in ids.feature_nom
                       else [ids.point_nom[(f.name, k)] for k in range(len(f.points_mm))])
    return out


def _verbatim(xml: str, what: str) -> etree._Element:
    parser = etree.XMLParser(resolve_entities=False, no_network=True, load_dtd=False)
    try:
        el = etree.fromstring(xml.encode("utf-8"), parser)
    except etree.XMLSyntaxError as exc:
        raise FormatError(f"{what}: its QIF text is not well-formed ({exc.msg})", where="program") from None
    if etree.QName(el).namespace != QIF_NS:
        raise FormatError(f"{what}: its QIF text is not a QIF 3 element", where="program")
    return el


def _characteristics(b: _Builder, root: etree._Element, program: Program, ids: _Ids) -> None:
    """The input's characteristics carried through: definitions and nominals as read (ids
    kept, references re-pointed at this document's elements), and one item per
    characteristic on the feature items that measure its features."""
    carried = [ch for ch in program.characteristics if ch.qif_definition and ch.qif_nominal]
    for ch in program.characteristics:
        if ch not in carried:
            log.warning("QIF: characteristic %r has no QIF definition to carry and is left out", ch.name)
    if not carried:
        return
    noms = _nominal_ids_by_name(program, ids)
    items_of: dict[str, list[int]] = {}
    for f_items in ids.feature_items:
        for item_id, name, _k in f_items:
            items_of.setdefault(name, []).append(item_id)
    chars = b.sub(root, "Characteristics")
    b.sub(chars, "FormalStandardId", str(ids.standard))
    defs = b.listed(chars, "CharacteristicDefinitions", len({ch.definition_id for ch in carried}))
    seen: set[str] = set()
    for ch in carried:
        if ch.definition_id in seen:
            continue
        seen.add(ch.definition_id)
        d = _verbatim(ch.qif_definition, f"characteristic {ch.name!r}")
        d.set("id", str(ids.of("definition", ch.definition_id)))
        frame = d.find(_Q + "DatumReferenceFrameId")
        if frame is not None and ch.datum_frame is not None:
            frame.text = str(ids.of("frame", ch.datum_frame))
        defs.append(d)
    cnoms = b.listed(chars, "CharacteristicNominals", len(carried))
    unreached = {u.name for u in program.unreached if u.what == "feature"}
    for ch in carried:
        missing = [name for name in ch.features if name in unreached]
        if missing:
            cnoms.append(etree.Comment(_comment_text(f" {ch.name}: not evaluable: features "
                                                     f"{', '.join(missing)} "
                                                     "unreached ")))
        n = _verbatim(ch.qif_nominal, f"characteristic {ch.name!r}")
        n.set("id", str(ids.of("characteristic", ch.source.id)))
        ref = n.find(_Q + "CharacteristicDefinitionId")
        if ref is not None:
            ref.text = str(ids.of("definition", ch.definition_id))
        fids = n.find(_Q + "FeatureNominalIds")
        if fids is not None:
            for child in list(fids):
                fids.remove(child)
            targets = [i for name in ch.features for i in noms[name]]
            fids.set("n", str(len(targets)))
            for i in targets:
                b.sub(fids, "Id", str(i))
        cnoms.append(n)
    measured = [ch for ch in carried if any(items_of.get(name) for name in ch.features)]
    if measured:
        citems = b.listed(chars, "CharacteristicItems", len(measured))
        for ch in measured:
            item = b.sub(citems, f"{ch.kind}CharacteristicItem", id=str(b.new_id()))
            b.sub(item, "Name", ch.name)
            b.ids(item, "FeatureItemIds", [i for name in ch.features for i in items_of.get(name, [])])
            b.sub(item, "CharacteristicNominalId", str(ids.of("characteristic", ch.source.id)))


def _plan(b: _Builder, root: etree._Element, program: Program, ids: _Ids) -> None:
    if not any(ids.sphere_items) and not any(ids.feature_items):
        return  # a plan needs at least one measuring step
    plan = b.sub(root, "Plan")
    instr_ids = [b.new_id() for _ in program.stations]
    wis = b.listed(plan, "WorkInstructions", len(program.stations))
    for st, wid in zip(program.stations, instr_ids, strict=True):
        ti = b.sub(wis, "TextInstruction", id=str(wid))
        b.attributes(ti, [("AttributeI1", "station", str(st.index)),
                          ("AttributeD1", "turntableAngleDeg", fmt(st.theta_deg)),
                          ("AttributeD1", "verticalAxisMm", fmt(st.z_mm)),
                          ("AttributeD1", "travelTimeS", fmt(st.travel_s)),
                          ("AttributeI1", "commonSpheres", str(len(st.common_spheres))),
                          ("AttributeD1", "registrationAreaMm2", fmt(st.registration_area_mm2)),
                          ("AttributeI1", "registrationDepth", str(int(st.registration_depth))),
                          *_finite_attributes((("registrationUncertaintyMm", st.registration_uncertainty_mm),
                                               ("registrationUK2WorstMm", st.registration_u_k2_worst_mm),
                                               ("registrationCondition", st.registration_condition)))])
        b.sub(ti, "TextInstruction",
              f"Station {st.index}: turn the table to {st.theta_deg!r} deg and move the laser radar to "
              f"z = {st.z_mm!r} mm; measure the tooling spheres and register "
              f"({len(st.common_spheres)} common), then measure the features.")
    methods = b.listed(plan, "ActionMethods", 1)
    m = b.sub(methods, "LaserRadarMeasureFeatureMethod", id=str(ids.method))
    b.ids(m, "ChosenResourceIds", [ids.laser])
    busy = []
    for st, wid, s_items, f_items in zip(program.stations, instr_ids, ids.sphere_items, ids.feature_items,
                                         strict=True):
        groups = [g for g in ([i for i, _ in s_items], [i for i, _, _ in f_items]) if g]
        if groups:
            busy.append((st, wid, groups))
    if len(busy) < len(program.stations):
        # QIF Steps need ≥ 1 element; a station that measures nothing has nothing to plan
        log.warning("QIF plan: %d station(s) measure nothing and are left out of the plan",
                    len(program.stations) - len(busy))
    plan_root = b.sub(plan, "OrderedPlanRoot")
    steps = b.listed(plan_root, "Steps", len(busy))
    for seq, (st, wid, groups) in enumerate(busy, start=1):
        npe = b.sub(steps, "NumberedPlanElement")
        b.sub(npe, "SequenceNumber", str(seq))
        grp = b.sub(npe, "OrderedActionGroup")
        b.ids(grp, "WorkInstructionIds", [wid])
        b.attributes(grp, [("AttributeI1", "station", str(st.index))])
        b.sub(b.sub(grp, "MeasureActionGroupFunction"), "MeasureActionGroupFunctionEnum", "SETUP_USAGE_GROUP")
        gsteps = b.listed(grp, "Steps", len(groups))
        for k, group in enumerate(groups, start=1):
            e = b.sub(gsteps, "NumberedPlanElement")
            b.sub(e, "SequenceNumber", str(k))
            msf = b.sub(e, "MeasureSpecifiedFeatures")
            b.sub(msf, "PreferredActionMethodId", str(ids.method))
            b.ids(msf, "PreferredResourceIds", [ids.laser])
            b.ids(msf, "FeatureItemIds", group)

# wrappers whose @n counts one kind of child only (others count all their children)
_COUNTED_CHILD = {"BestFit": "BaseFeature"}


def check_document(root: etree._Element) -> list[str]:
    """What the QIF XSD does not check: @n counts, idMax, unit vectors, plan references.

    Returns the problems found (empty when the document is right).
    """
    problems: list[str] = []
    ids: dict[int, str] = {}
    for el in root.iter():
        if not isinstance(el.tag, str):
            continue
        n = el.get("n")
        if n is not None:
            counted = _COUNTED_CHILD.get(etree.QName(el).localname)
            count = sum(1 for ch in el if isinstance(ch.tag, str)
                        and (counted is None or etree.QName(ch).localname == counted))
            if int(n) != count:
                problems.append(f"line {el.sourceline}: {etree.QName(el).localname} n={n} holds {count}")
        i = el.get("id")
        if i is not None:
            ids[int(i)] = etree.QName(el).localname
    id_max = int(root.get("idMax", "0"))
    if ids and id_max < max(ids):
        problems.append(f"idMax {id_max} < largest id {max(ids)}")
    unit_tags = ("Normal", "XDirection", "YDirection", "ZDirection")
    for tag in unit_tags:
        for el in root.iter(_Q + tag):
            v = [float(x) for x in (el.text or "").split()]
            if abs(math.sqrt(sum(x * x for x in v)) - 1.0) > UNIT_TOLERANCE:
                problems.append(f"line {el.sourceline}: {tag} {el.text!r} is not unit length")
    for el in root.iter(_Q + "FeatureItemIds"):
        for ref in el.iter(_Q + "Id"):
            kind = ids.get(int(ref.text or "0"), "")
            if not kind.endswith("FeatureItem"):
                problems.append(f"line {ref.sourceline}: FeatureItemIds Id {ref.text} is not a feature item")
    for el in root.iter(_Q + "PreferredResourceIds", _Q + "ChosenResourceIds"):
        for ref in el.iter(_Q + "Id"):
            if ids.get(int(ref.text or "0")) != "LaserRadar":
                problems.append(f"line {ref.sourceline}: resource Id {ref.text} is not the LaserRadar")
    return problems


def dumps(program: Program) -> bytes:
    """The QIF document as UTF-8 bytes; raises if :func:`check_document` finds a problem (a bug)."""
    try:
        root = to_element(program)
    except ValueError as exc:  # lxml refuses control characters in names
        raise FormatError(f"a name cannot be written to QIF: {exc}", where="program",
                          hint="remove control characters from names") from None
    problems = check_document(root)
    if problems:
        raise AssertionError("QIF exporter produced an inconsistent document: " + "; ".join(problems[:5]))
    from .identity import run_identity

    tree = etree.ElementTree(root)  # the run identity: a comment before the root element
    root.addprevious(etree.Comment(f" lrplan run {run_identity(program)} "))
    data: bytes = etree.tostring(tree, xml_declaration=True, encoding="UTF-8", pretty_print=True)
    return data


def write(program: Program, path: str | os.PathLike[str]) -> None:
    """Write the QIF 3.0 plan atomically; never over the program's input."""
    data = dumps(program)
    with atomic_path(path, inputs=program_inputs(program)) as tmp:
        tmp.write_bytes(data)
    log.info("wrote %s (%d stations)", path, program.n_stations)


def load_schema(xsd_dir: str | os.PathLike[str]) -> etree.XMLSchema:
    """The official QIF 3.0 schema set under ``xsd_dir`` (QIFApplications/, QIFLibrary/), offline.

    The xmldsig import's URL is mapped to QIFLibrary/xmldsig-core-schema.xsd (see
    docs/formats.md, QIF); the QIF files themselves are used unchanged.
    """
    base = Path(xsd_dir)
    doc_path = base / "QIFApplications" / "QIFDocument.xsd"
    local = base / "QIFLibrary" / "xmldsig-core-schema.xsd"
    if not doc_path.exists() or not local.exists():
        raise FormatError("the QIF 3.0 schema set is incomplete", where=str(base),
                          hint="expected QIFApplications/QIFDocument.xsd and "
                               "QIFLibrary/xmldsig-core-schema.xsd")
    parser = etree.XMLParser(resolve_entities=False, no_network=True)
    doc = etree.parse(str(doc_path), parser)
    for imp in doc.getroot().iter(f"{{{XSD_NS}}}import"):
        if imp.get("namespace") == XMLDSIG_NS:
            imp.set("schemaLocation", "../QIFLibrary/xmldsig-core-schema.xsd")
    return etree.XMLSchema(doc)


register_format(Format("qif", (".qif",), write, None,
                       "QIF 3.0 measurement plan (features, laser radar, plan)"))
