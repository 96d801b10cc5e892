"""The program XML (``.lrp.xml``, ``.xml``): a DMIS-like, lossless program for metrology software.

Namespace ``urn:lrplan:program:1``; schema ``lrplan/schemas/program.xsd``. Order: Units
(mm, degree, s), Cell (turntable, track, sensor), Spheres and Features (nominals, table
frame), Stations in visiting order (Move z/θ/travel time, Registration with the spheres
measured — the ≥ N_s common ones ``common="true"`` — its ``triangleArea`` (mm²) and chain
``depth`` (optional, default 0; see lrplan.assembly.program.registration_geometry), its predicted
``uncertainty`` (the 95 % radius of its transform's displacement at the part's worst
point, mm), ``uncertaintyK2Worst`` (k = 2 along the worst direction there, mm) and
``condition`` (optional, NaN when absent), and Measurements with one Beam per point and
each feature's predicted ``u95`` (the 95 % radius of its 3-D position error, mm),
``uK2Worst`` (2·√λ_max, k = 2 along its worst direction, mm), ``normalU95`` (95 % radius,
mrad) and ``budget`` (a bound on ``u95``, mm; optional, NaN when absent)), Totals, Proof
(status, method, bounds, gap, stats) and Unreached items.

Floats are written with ``repr`` (exact round trip); NaN as ``NaN``, ±∞ as ``INF``/``-INF``
(xs:double), read back as :data:`math.nan` (see lrplan.exporters.json on NaN equality).
Reading uses a safe parser (no entities, no network, no DTD) and validates against the XSD.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
from collections.abc import Iterable
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

from lrplan.assembly.program import (
    Beam,
    CellInfo,
    FeatureMeasurement,
    NominalFeature,
    NominalGeometry,
    NominalSphere,
    Program,
    SphereMeasurement,
    Station,
    Unreached,
    Vec3,
    for_output,
    program_inputs,
)
from lrplan.errors import FormatError
from lrplan.files.io import atomic_path
from lrplan.model.cell import (
    NOMINAL_TYPES,
    Characteristic,
    Datum,
    DatumReference,
    DatumReferenceFrame,
    FeatureSource,
    Tolerance,
)
from lxml import etree

from . import Format, register_format
from .json import check_references, nominal_key

log = logging.getLogger(__name__)

NS = "urn:lrplan:program:1"
_Q = f"{{{NS}}}"
XML_VERSION = "1"


def fmt_double(x: float) -> str:
    """Exact xs:double text of a float (repr; NaN, INF, -INF)."""
    x = float(x)
    if math.isnan(x):
        return "NaN"
    if math.isinf(x):
        return "INF" if x > 0 else "-INF"
    return repr(x)


def parse_double(text: str, where: str) -> float:
    """Inverse of :func:`fmt_double`; NaN is always :data:`math.nan`."""
    t = text.strip()
    if t == "NaN":
        return math.nan
    if t in ("INF", "+INF"):
        return math.inf
    if t == "-INF":
        return -math.inf
    try:
        return float(t)
    except ValueError:
        raise FormatError(f"not a number: {text!r}", where=where) from None


def _vec(v: Iterable[float]) -> str:
    return " ".join(fmt_double(x) for x in v)


def _bool(b: bool) -> str:
    return "true" if b else "false"


def _sub(parent: etree._Element, tag: str, **attrs: str) -> etree._Element:
    return etree.SubElement(parent, _Q + tag, {k: v for k, v in attrs.items()})


def _range(parent: etree._Element, tag: str, r: tuple[float, float]) -> None:
    _sub(parent, tag, min=fmt_double(r[0]), max=fmt_double(r[1]))


def _beam(parent: etree._Element, b: Beam) -> None:
    _sub(parent, "Beam", targetCell=_vec(b.target_mm), azimuth=fmt_double(b.azimuth_deg),
         elevation=fmt_double(b.elevation_deg), range=fmt_double(b.range_mm),
         incidence=fmt_double(b.incidence_deg))


def _camel(key: str) -> str:
    """``centre_table_mm`` → ``centreTable``: the JSON key of a nominal field as an attribute."""
    head, *rest = key.removesuffix("_mm").split("_")
    return head + "".join(w.capitalize() for w in rest)


def _nominal(parent: etree._Element, g: NominalGeometry) -> None:
    """``<Nominal shape=…>``: vectors and sizes as attributes (frame in the name), a plane's
    extent as ``Vertex`` children (table frame)."""
    attrs = {"shape": g.shape}
    extent: tuple[Vec3, ...] = ()
    for k, v in g.fields:
        if k == "extent_mm":
            extent = v  # type: ignore[assignment]
        elif isinstance(v, bool):
            attrs[_camel(nominal_key(k))] = _bool(v)
        elif isinstance(v, tuple):
            attrs[_camel(nominal_key(k))] = _vec(v)  # type: ignore[arg-type]
        else:
            attrs[_camel(nominal_key(k))] = fmt_double(v)
    el = _sub(parent, "Nominal", **attrs)
    for p in extent:
        _sub(el, "Vertex", locationTable=_vec(p))


def _read_nominal(r: _Reader, el: etree._Element) -> NominalGeometry:
    shape = el.get("shape", "")
    cls = NOMINAL_TYPES.get(shape)
    if cls is None:
        raise FormatError(f"unknown nominal shape {shape!r}", where=r.at(el))
    items: list[tuple[str, Any]] = []
    for f in dataclasses.fields(cls):
        attr = _camel(nominal_key(f.name))
        if f.name == "extent_mm":
            vertices = [r.v3(v, "locationTable") for v in el.iterfind(_Q + "Vertex")]
            if vertices:
                items.append((f.name, tuple(vertices)))
        elif el.get(attr) is None:
            continue
        elif f.name == "internal":
            items.append((f.name, r.b(el, attr)))
        elif f.name in ("diameter_mm", "width_mm", "length_mm", "arc_deg"):
            items.append((f.name, r.d(el, attr)))
        else:
            items.append((f.name, r.v3(el, attr)))
    return NominalGeometry(shape, tuple(items))


def _stat(parent: etree._Element, value: Any, name: str | None = None) -> None:
    """A typed ``<Stat>``: type number/boolean/string/null with @value, or array/object with
    ``Stat`` children (an object's children are named)."""
    attrs = {} if name is None else {"name": name}
    if isinstance(value, bool):
        _sub(parent, "Stat", **attrs, type="boolean", value=_bool(value))
    elif isinstance(value, int | float):
        _sub(parent, "Stat", **attrs, type="number", value=json.dumps(value))
    elif isinstance(value, str):
        _sub(parent, "Stat", **attrs, type="string", value=value)
    elif value is None:
        _sub(parent, "Stat", **attrs, type="null")
    elif isinstance(value, list):
        el = _sub(parent, "Stat", **attrs, type="array")
        for v in value:
            _stat(el, v)
    else:
        el = _sub(parent, "Stat", **attrs, type="object")
        for k, v in value.items():
            _stat(el, v, str(k))


def _read_stat(r: _Reader, el: etree._Element) -> Any:
    kind, text = el.get("type"), el.get("value", "")
    if kind == "boolean":
        return text == "true"
    if kind == "number":
        try:
            return json.loads(text)
        except json.JSONDecodeError:
            raise FormatError(f"stat value {text!r} is not a number", where=r.at(el)) from None
    if kind == "string":
        return text
    if kind == "array":
        return [_read_stat(r, c) for c in el.iterfind(_Q + "Stat")]
    if kind == "object":
        return {c.get("name", ""): _read_stat(r, c) for c in el.iterfind(_Q + "Stat")}
    return None


def _opt(x: float | None) -> dict[str, str]:
    return {} if x is None else {"v": fmt_double(x)}


def _characteristics(root: etree._Element, program: Program) -> None:
    """Characteristics (as read, QIF text kept), datums and datum reference frames."""
    if not (program.characteristics or program.datums or program.datum_frames):
        return
    chars = _sub(root, "Characteristics")
    for ch in program.characteristics:
        attrs = {"name": ch.name, "kind": ch.kind, "definitionId": ch.definition_id, "standard": ch.standard}
        if ch.target is not None:
            attrs["target"] = fmt_double(ch.target)
        if ch.datum_frame is not None:
            attrs["datumFrame"] = ch.datum_frame
        el = _sub(chars, "Characteristic", **attrs)
        for name in ch.features:
            _sub(el, "FeatureRef", name=name)
        t = ch.tolerance
        tol = {k: fmt_double(v) for k, v in (("value", t.value), ("upper", t.upper), ("lower", t.lower))
               if v is not None}
        if t.material_condition:
            tol["materialCondition"] = t.material_condition
        _sub(el, "Tolerance", unit=t.unit, definedAsLimit=_bool(t.defined_as_limit), **tol)
        _sub(el, "Source", file=ch.source.file, id=ch.source.id, format=ch.source.format)
        _sub(el, "QifDefinition").text = ch.qif_definition
        _sub(el, "QifNominal").text = ch.qif_nominal
    for d in program.datums:
        el = _sub(chars, "Datum", label=d.label, id=d.id)
        for name in d.features:
            _sub(el, "FeatureRef", name=name)
    for fr in program.datum_frames:
        el = _sub(chars, "DatumFrame", id=fr.id)
        for ref in fr.datums:
            _sub(el, "DatumRef", datum=ref.datum, precedence=ref.precedence,
                 materialModifier=ref.material_modifier)


def _refs(el: etree._Element) -> tuple[str, ...]:
    return tuple(f.get("name", "") for f in el.iterfind(_Q + "FeatureRef"))


def _read_characteristics(r: _Reader, root: etree._Element) -> dict[str, Any]:
    chars = root.find(_Q + "Characteristics")
    if chars is None:
        return {}
    out: list[Characteristic] = []
    for el in chars.iterfind(_Q + "Characteristic"):
        t, src = _one(el, "Tolerance"), _one(el, "Source")
        value, upper, lower = (None if t.get(k) is None else r.d(t, k) for k in ("value", "upper", "lower"))
        tol = Tolerance(value, upper, lower, t.get("unit", "mm"), r.b(t, "definedAsLimit"))
        out.append(Characteristic(
            el.get("name", ""), el.get("kind", ""), _refs(el),
            tol, None if el.get("target") is None else r.d(el, "target"), el.get("datumFrame"),
            FeatureSource(src.get("file", ""), src.get("id", ""), src.get("format", "")),
            el.get("definitionId", ""), el.get("standard", ""),
            _one(el, "QifDefinition").text or "", _one(el, "QifNominal").text or ""))
    datums = tuple(Datum(d.get("label", ""), _refs(d), d.get("id", "")) for d in chars.iterfind(_Q + "Datum"))
    frames = tuple(DatumReferenceFrame(fr.get("id", ""), tuple(
        DatumReference(x.get("datum", ""), x.get("precedence", ""), x.get("materialModifier", ""))
        for x in fr.iterfind(_Q + "DatumRef"))) for fr in chars.iterfind(_Q + "DatumFrame"))
    return {"characteristics": tuple(out), "datums": datums, "datum_frames": frames}


def to_element(program: Program) -> etree._Element:
    """The program as an lxml element tree (root ``Program``), as
    :func:`lrplan.assembly.program.for_output` rounds it (0.001 mm, 0.001°, 0.01 s)."""
    program = for_output(program)
    c = program.cell
    from .identity import run_identity

    root = etree.Element(_Q + "Program", {"version": XML_VERSION, "run": run_identity(program)},
                         nsmap={None: NS})
    _sub(root, "Units", length="mm", angle="degree", time="s")
    cell = _sub(root, "Cell", name=c.name, source=c.source, requiredCommonSpheres=str(int(c.n_s)))
    _sub(cell, "Home", z=fmt_double(c.home_z_mm), theta=fmt_double(c.home_theta_deg))
    tt = _sub(cell, "Turntable", axisPointCell=_vec(c.table_axis_point_mm),
              axisDirectionCell=_vec(c.table_axis_direction), continuous=_bool(c.table_continuous),
              speed=fmt_double(c.table_speed_deg_s))
    _range(tt, "ThetaRange", c.table_theta_range_deg)
    tr = _sub(cell, "Track", originCell=_vec(c.track_origin_mm), directionCell=_vec(c.track_direction),
              speed=fmt_double(c.track_speed_mm_s))
    _range(tr, "ZRange", c.track_z_range_mm)
    se = _sub(cell, "Sensor", kind="laser_radar", offsetCell=_vec(c.sensor_offset_mm),
              timePerSphere=fmt_double(c.time_per_sphere_s), timePerPoint=fmt_double(c.time_per_point_s))
    _range(se, "RangeLimits", c.sensor_range_mm)
    _range(se, "AzimuthLimits", c.sensor_azimuth_range_deg)
    _range(se, "ElevationLimits", c.sensor_elevation_range_deg)

    spheres = _sub(root, "Spheres")
    for s in program.spheres:
        _sub(spheres, "Sphere", name=s.name, centerTable=_vec(s.center_mm), radius=fmt_double(s.radius_mm))
    features = _sub(root, "Features")
    for f in program.features:
        fe = _sub(features, "Feature", name=f.name, kind=f.kind, maxIncidence=fmt_double(f.max_incidence_deg))
        if len(f.points_mm) != len(f.normals):
            raise FormatError(f"feature {f.name!r} has {len(f.points_mm)} points but "
                              f"{len(f.normals)} normals", where="program", hint="give one normal per point")
        for p, n in zip(f.points_mm, f.normals, strict=True):
            _sub(fe, "Point", locationTable=_vec(p), normalTable=_vec(n))
        if f.nominal is not None:
            _nominal(fe, f.nominal)
        if f.source.file or f.source.id or f.source.format:
            _sub(fe, "Source", file=f.source.file, id=f.source.id, format=f.source.format)

    stations = _sub(root, "Stations")
    for st in program.stations:
        se = _sub(stations, "Station", index=str(int(st.index)), configuration=str(int(st.configuration)))
        move = _sub(se, "Move", z=fmt_double(st.z_mm), theta=fmt_double(st.theta_deg),
                    travelTime=fmt_double(st.travel_s), sourceCell=_vec(st.source_mm))
        if st.off_grid:  # adaptive sampling: not a node of the coarse grid (absent: false)
            move.set("offGrid", "true")
        reg = _sub(se, "Registration", calibrationTime=fmt_double(st.calibration_s),
                   commonSpheres=str(len(st.common_spheres)),
                   triangleArea=fmt_double(st.registration_area_mm2), depth=str(int(st.registration_depth)),
                   uncertainty=fmt_double(st.registration_uncertainty_mm),
                   condition=fmt_double(st.registration_condition),
                   uncertaintyK2Worst=fmt_double(st.registration_u_k2_worst_mm))
        for sm in st.spheres:
            _beam(_sub(reg, "SphereMeasurement", sphere=sm.sphere, common=_bool(sm.common)), sm.beam)
        meas = _sub(se, "Measurements", measuringTime=fmt_double(st.measuring_s))
        for fm in st.features:
            fe = _sub(meas, "FeatureMeasurement", feature=fm.feature, incidence=fmt_double(fm.incidence_deg),
                      quality=fmt_double(fm.quality), u95=fmt_double(fm.u95_mm),
                      normalU95=fmt_double(fm.normal_u95_mrad), budget=fmt_double(fm.budget_mm),
                      uK2Worst=fmt_double(fm.u_k2_worst_mm))
            for b in fm.beams:
                _beam(fe, b)

    _sub(root, "Totals", stations=str(program.n_stations), travel=fmt_double(program.travel_s),
         calibration=fmt_double(program.calibration_s), measuring=fmt_double(program.measuring_s),
         cycle=fmt_double(program.cycle_s), quality=fmt_double(program.quality))
    proof = _sub(root, "Proof", status=program.status, method=program.method,
                 stationLowerBound=str(int(program.station_lower_bound)),
                 stationsProven=_bool(program.stations_proven), stationGap=fmt_double(program.station_gap),
                 sequenceProven=_bool(program.sequence_proven),
                 travelLowerBound=fmt_double(program.travel_lower_bound_s),
                 cycleLowerBound=fmt_double(program.cycle_lower_bound_s),
                 cycleTimeProven=_bool(program.cycle_time_proven),
                 cycleGap=fmt_double(program.cycle_gap))
    for k, v in program.stats:
        _stat(proof, json.loads(v), name=str(k))
    unr = _sub(root, "Unreached", partial=_bool(program.partial))
    for u in program.unreached:
        if u.what not in ("feature", "sphere"):
            raise FormatError(f"unreached item {u.name!r} has kind {u.what!r}", where="program",
                              hint="use 'feature' or 'sphere'")
        _sub(unr, u.what.capitalize(), name=u.name, reason=u.reason)
    _characteristics(root, program)
    return root


def dumps(program: Program) -> bytes:
    """The program XML document as UTF-8 bytes."""
    try:
        root = to_element(program)
    except ValueError as exc:  # lxml refuses control characters in names/reasons
        raise FormatError(f"a name or reason cannot be written to XML: {exc}", where="program",
                          hint="remove control characters from names") from None
    validate(root, "program")  # e.g. an empty name or an unknown status: say so before writing
    data: bytes = etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True)
    return data


def write(program: Program, path: str | os.PathLike[str]) -> None:
    """Write the program XML atomically; never over the program's input."""
    check_references(program, "program")
    with atomic_path(path, inputs=program_inputs(program)) as tmp:
        tmp.write_bytes(dumps(program))
    log.info("wrote %s (%d stations)", path, program.n_stations)


def safe_parser() -> etree.XMLParser:
    """An lxml parser that expands no entities, loads no DTD and never touches the network."""
    return etree.XMLParser(resolve_entities=False, no_network=True, load_dtd=False, dtd_validation=False,
                           huge_tree=False, remove_comments=True, remove_pis=True)


def parse_safely(data: bytes, where: str) -> etree._ElementTree:
    """Parse XML bytes, refusing any DOCTYPE (entity-expansion and external-entity attacks)."""
    try:
        root = etree.fromstring(data, safe_parser())
    except etree.XMLSyntaxError as exc:
        raise FormatError(f"not well-formed XML: {exc}", where=where) from None
    tree = root.getroottree()
    if tree.docinfo.doctype or tree.docinfo.internalDTD is not None:
        raise FormatError("documents with a DOCTYPE/DTD are refused (entity expansion risk)", where=where,
                          hint="remove the <!DOCTYPE …> declaration")
    return tree


@cache
def schema() -> etree.XMLSchema:
    """The program XSD (lrplan/schemas/program.xsd)."""
    src = resources.files("lrplan.schemas").joinpath("program.xsd").read_bytes()
    return etree.XMLSchema(etree.fromstring(src, safe_parser()))


def validate(tree: etree._ElementTree | etree._Element, where: str) -> None:
    """Validate against program.xsd; FormatError names the first failing line."""
    s = schema()
    if not s.validate(tree):
        err = s.error_log[0] if len(s.error_log) else None
        msg = "invalid" if err is None else f"line {err.line}: {err.message}" if err.line else err.message
        raise FormatError(f"does not match the program schema: {msg}", where=where,
                          hint=f"{len(s.error_log)} error(s); see lrplan/schemas/program.xsd")


class _Reader:
    def __init__(self, where: str):
        self.where = where

    def at(self, el: etree._Element) -> str:
        return f"{self.where}:{el.sourceline}"

    def d(self, el: etree._Element, key: str, default: float | None = None) -> float:
        """The double @key; ``default`` when given and the (optional) attribute is absent."""
        text = el.get(key)
        if text is None and default is not None:
            return default
        return parse_double(text or "", f"{self.at(el)} @{key}")

    def v3(self, el: etree._Element, key: str) -> Vec3:
        parts = el.get(key, "").split()
        if len(parts) != 3:
            raise FormatError(f"@{key} needs 3 numbers", where=self.at(el))
        x, y, z = (parse_double(p, f"{self.at(el)} @{key}") for p in parts)
        return (x, y, z)

    def rng(self, el: etree._Element) -> tuple[float, float]:
        return (self.d(el, "min"), self.d(el, "max"))

    @staticmethod
    def b(el: etree._Element, key: str) -> bool:
        return el.get(key) in ("true", "1")

    def beam(self, el: etree._Element) -> Beam:
        return Beam(target_mm=self.v3(el, "targetCell"), azimuth_deg=self.d(el, "azimuth"),
                    elevation_deg=self.d(el, "elevation"), range_mm=self.d(el, "range"),
                    incidence_deg=self.d(el, "incidence"))


def _one(parent: etree._Element, tag: str) -> etree._Element:
    el = parent.find(_Q + tag)
    assert el is not None  # guaranteed by the XSD validation before
    return el


def from_element(root: etree._Element, where: str) -> Program:
    """Build the Program from a validated ``Program`` element."""
    r = _Reader(where)
    cell = _one(root, "Cell")
    home, tt, tr, se = (_one(cell, t) for t in ("Home", "Turntable", "Track", "Sensor"))
    info = CellInfo(
        name=cell.get("name", ""), source=cell.get("source", ""),
        n_s=int(cell.get("requiredCommonSpheres", "0")),
        home_z_mm=r.d(home, "z"), home_theta_deg=r.d(home, "theta"),
        table_axis_point_mm=r.v3(tt, "axisPointCell"), table_axis_direction=r.v3(tt, "axisDirectionCell"),
        table_theta_range_deg=r.rng(_one(tt, "ThetaRange")), table_continuous=r.b(tt, "continuous"),
        table_speed_deg_s=r.d(tt, "speed"),
        track_origin_mm=r.v3(tr, "originCell"), track_direction=r.v3(tr, "directionCell"),
        track_z_range_mm=r.rng(_one(tr, "ZRange")), track_speed_mm_s=r.d(tr, "speed"),
        sensor_offset_mm=r.v3(se, "offsetCell"), sensor_range_mm=r.rng(_one(se, "RangeLimits")),
        sensor_azimuth_range_deg=r.rng(_one(se, "AzimuthLimits")),
        sensor_elevation_range_deg=r.rng(_one(se, "ElevationLimits")),
        time_per_sphere_s=r.d(se, "timePerSphere"), time_per_point_s=r.d(se, "timePerPoint"),
    )
    spheres = tuple(NominalSphere(name=s.get("name", ""), center_mm=r.v3(s, "centerTable"),
                                  radius_mm=r.d(s, "radius"))
                    for s in _one(root, "Spheres").iterfind(_Q + "Sphere"))
    features = []
    for f in _one(root, "Features").iterfind(_Q + "Feature"):
        pts = list(f.iterfind(_Q + "Point"))
        nominal, src = f.find(_Q + "Nominal"), f.find(_Q + "Source")
        source = (FeatureSource() if src is None else
                  FeatureSource(src.get("file", ""), src.get("id", ""), src.get("format", "")))
        features.append(NominalFeature(name=f.get("name", ""), kind=f.get("kind", ""),
                                       points_mm=tuple(r.v3(p, "locationTable") for p in pts),
                                       normals=tuple(r.v3(p, "normalTable") for p in pts),
                                       max_incidence_deg=r.d(f, "maxIncidence"),
                                       nominal=None if nominal is None else _read_nominal(r, nominal),
                                       source=source))
    stations = []
    for st in _one(root, "Stations").iterfind(_Q + "Station"):
        move, reg, meas = _one(st, "Move"), _one(st, "Registration"), _one(st, "Measurements")
        sph = tuple(SphereMeasurement(sphere=sm.get("sphere", ""), common=r.b(sm, "common"),
                                      beam=r.beam(_one(sm, "Beam")))
                    for sm in reg.iterfind(_Q + "SphereMeasurement"))
        fms = tuple(FeatureMeasurement(feature=fm.get("feature", ""), incidence_deg=r.d(fm, "incidence"),
                                       quality=r.d(fm, "quality"),
                                       beams=tuple(r.beam(b) for b in fm.iterfind(_Q + "Beam")),
                                       u95_mm=r.d(fm, "u95", math.nan),
                                       normal_u95_mrad=r.d(fm, "normalU95", math.nan),
                                       budget_mm=r.d(fm, "budget", math.nan),
                                       u_k2_worst_mm=r.d(fm, "uK2Worst", math.nan))
                    for fm in meas.iterfind(_Q + "FeatureMeasurement"))
        stations.append(Station(index=int(st.get("index", "0")),
                                configuration=int(st.get("configuration", "0")),
                                z_mm=r.d(move, "z"), theta_deg=r.d(move, "theta"),
                                source_mm=r.v3(move, "sourceCell"), spheres=sph, features=fms,
                                travel_s=r.d(move, "travelTime"), calibration_s=r.d(reg, "calibrationTime"),
                                measuring_s=r.d(meas, "measuringTime"),
                                registration_area_mm2=r.d(reg, "triangleArea", 0.0),
                                registration_depth=int(reg.get("depth", "0")),
                                registration_uncertainty_mm=r.d(reg, "uncertainty", math.nan),
                                registration_condition=r.d(reg, "condition", math.nan),
                                off_grid=r.b(move, "offGrid"),
                                registration_u_k2_worst_mm=r.d(reg, "uncertaintyK2Worst", math.nan)))
    totals, proof = _one(root, "Totals"), _one(root, "Proof")
    unreached = tuple(Unreached(name=u.get("name", ""), what=etree.QName(u).localname.lower(),
                                reason=u.get("reason", ""))
                      for u in _one(root, "Unreached") if isinstance(u.tag, str))
    return Program(
        cell=info, features=tuple(features), spheres=spheres, stations=tuple(stations), unreached=unreached,
        status=proof.get("status", ""), method=proof.get("method", ""),
        station_lower_bound=int(proof.get("stationLowerBound", "0")),
        stations_proven=r.b(proof, "stationsProven"), sequence_proven=r.b(proof, "sequenceProven"),
        travel_s=r.d(totals, "travel"), travel_lower_bound_s=r.d(proof, "travelLowerBound"),
        calibration_s=r.d(totals, "calibration"), measuring_s=r.d(totals, "measuring"),
        cycle_s=r.d(totals, "cycle"), quality=r.d(totals, "quality"),
        stats=tuple(sorted((s.get("name", ""), json.dumps(_read_stat(r, s), sort_keys=True,
                                                           ensure_ascii=False))
                           for s in proof.iterfind(_Q + "Stat"))),
        **_read_characteristics(r, root),
        cycle_lower_bound_s=r.d(proof, "cycleLowerBound", 0.0),
        cycle_time_proven=r.b(proof, "cycleTimeProven"),
    )


def loads(data: bytes, where: str = "program") -> Program:
    """Parse (safely), validate and read a program XML document."""
    tree = parse_safely(data, where)
    root = tree.getroot()
    if root.tag != _Q + "Program":
        raise FormatError(f"not an lrplan program XML (root element {root.tag!r})", where=where,
                          hint=f"expected <Program xmlns=\"{NS}\">")
    validate(tree, where)
    return from_element(root, where)


def read(path: str | os.PathLike[str]) -> Program:
    """Read a program XML file written by :func:`write`."""
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        raise FormatError("file not found", where=str(path)) from None
    return loads(data, str(path))


register_format(Format("xml", (".lrp.xml", ".xml"), write, read,
                       "lrplan program XML (DMIS-like, lossless; schema program.xsd)"))
