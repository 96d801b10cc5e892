"""The QIF document's header and ids: the QPId, the ids of every element assigned before writing, external
references to the QIF sources, the left-out comments, the stations' coordinate systems, the measurement
resources (turntable + track, the laser radar) and the product.
"""

from __future__ import annotations

import json
import re
import uuid
from dataclasses import dataclass, field

import numpy as np
from lrplan.assembly.program import Program
from lrplan.errors import FormatError
from lrplan.exporters.json import dumps as json_dumps
from lrplan.model.kinematics import rotation_matrices
from lxml import etree

from .base import LRPLAN_QIF_NAMESPACE, _Builder, _unit, _v, fmt


def qpid(program: Program) -> str:
    """Deterministic QPId of a program (uuid5 of its lossless JSON)."""
    return str(uuid.uuid5(LRPLAN_QIF_NAMESPACE, json_dumps(program, indent=None)))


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
