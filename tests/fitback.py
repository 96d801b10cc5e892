"""The fit-back check: read a program's QIF, DMIS or program-XML output as a controller
would — each feature's declared type, its nominal and the hits the file gives — and fit
the declared type through the hits (lrplan.model.fit). The fit must recover the nominal
within 0.01 mm (centre, diameter, width, length) and 0.1° (axis, normal), with at least
the hits the strategy asks for (lrplan.model.strategy.MIN_HITS).

A cylindrical segment ("cylinder segment": QIF CylindricalSegment with its Sweep, the program
XML's cylinder with arcStartTable/arcDeg, DMIS's CYLNDR with its "SEGMENT ARC" comment) fits as
a cylinder whose hits all lie inside its arc; a line (QIF Line, XML shape line, DMIS LINE) fits
as a line along its nominal, its hits within its length and spread over at least half of it.

Declared types: QIF the feature nominal's element (a ``measuredAs`` attribute names the
lesser measurement, e.g. a bore's "edge circle"), DMIS the MEAS statement and its FEAT
nominal, program XML the nominal's shape with the feature kind (kind "hole" on a
cylinder nominal: its edge circle). A circle measured on its wall at an edge may lie up to
CIRCLE_WALL_OFFSET_MM from the circle's plane (docs/model.md).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np
from dmis_grammar import statements
from lrplan.model.fit import fit_circle, fit_cylinder, fit_line, fit_plane, fit_slot, fit_sphere
from lrplan.model.strategy import CIRCLE_WALL_OFFSET_MM, MIN_HITS
from lxml import etree

POSITION_MM = 0.01
ANGLE_DEG = 0.1


@dataclass
class Declared:
    """One feature as a file declares it: ``kind`` of fit ("circle", "edge circle", "wall
    circle", "cylinder", "cylinder segment", "line", "plane", "sphere", "slot", "point"), the
    nominal's numbers by name
    (mm, unit vectors) and the hits (P, 3)."""

    name: str
    kind: str
    nominal: dict[str, np.ndarray | float] = field(default_factory=dict)
    hits: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    return float(np.degrees(np.arccos(min(1.0, abs(float(a @ b))))))


def _off_axis(p: np.ndarray, point: np.ndarray, d: np.ndarray) -> tuple[float, float]:
    """(distance of p from the line point + t·d, its position t along it)."""
    d = d / np.linalg.norm(d)
    w = p - point
    t = float(w @ d)
    return float(np.linalg.norm(w - t * d)), t


def problems(f: Declared) -> list[str]:
    """What is wrong with a declared feature's hits (empty: the fit recovers the nominal)."""
    n = f.nominal
    need = MIN_HITS.get(f.kind.replace("wall ", "").replace(" segment", ""), 1)
    if len(f.hits) < need:
        return [f"{f.name}: {len(f.hits)} hits for a {f.kind}, at least {need} needed"]
    out: list[str] = []

    def near(what: str, value: float, limit: float) -> None:
        if not value <= limit:
            out.append(f"{f.name} ({f.kind}): {what} off by {value:.4f} (limit {limit})")

    try:
        if f.kind == "point":
            near("position", float(np.linalg.norm(f.hits[0] - n["position"])), POSITION_MM)
        elif f.kind == "plane":
            fit = fit_plane(f.hits)
            near("normal °", _angle(fit.direction, n["normal"]), ANGLE_DEG)  # type: ignore[arg-type]
            near("plane offset", abs(float((fit.centre - n["point"]) @ n["normal"])), POSITION_MM)
        elif f.kind == "sphere":
            fit = fit_sphere(f.hits)
            near("centre", float(np.linalg.norm(fit.centre - n["centre"])), POSITION_MM)
            near("diameter", abs(fit.diameter - float(n["diameter"])), POSITION_MM)  # type: ignore[arg-type]
        elif f.kind in ("cylinder", "cylinder segment"):
            fit = fit_cylinder(f.hits, n["direction"])  # type: ignore[arg-type]
            near("axis °", _angle(fit.direction, n["direction"]), ANGLE_DEG)  # type: ignore[arg-type]
            near("axis offset", _off_axis(fit.centre, n["point"], n["direction"])[0], POSITION_MM)  # type: ignore[arg-type]
            near("diameter", abs(fit.diameter - float(n["diameter"])), POSITION_MM)  # type: ignore[arg-type]
            if f.kind == "cylinder segment":
                outside = float(np.max(_arc_angles(f.hits, n)) - float(n["arc_deg"]))  # type: ignore[arg-type]
                near("hit outside the arc by (deg)", max(outside, 0.0), 1e-6)
        elif f.kind == "line":
            fit = fit_line(f.hits)
            d = n["direction"] / np.linalg.norm(n["direction"])  # type: ignore[operator]
            near("direction °", _angle(fit.direction, d), ANGLE_DEG)  # type: ignore[arg-type]
            near("offset", _off_axis(fit.centre, n["start"], d)[0], POSITION_MM)  # type: ignore[arg-type]
            along = (f.hits - n["start"]) @ d
            length = float(n["length"])  # type: ignore[arg-type]
            beyond = max(float(-along.min()), float(along.max()) - length, 0.0)
            near("hit beyond its ends by", beyond, POSITION_MM)
            near("spread short of half its length by", max(0.0, 0.5 - float(np.ptp(along)) / length), 0.0)
        elif f.kind == "arc":  # a cylindrical segment of unknown length on one level: its arc, as a circle
            fit = fit_circle(f.hits)
            near("axis °", _angle(fit.direction, n["direction"]), ANGLE_DEG)  # type: ignore[arg-type]
            radial, along = _off_axis(fit.centre, n["point"], n["direction"])  # type: ignore[arg-type]
            near("centre across the axis", radial, POSITION_MM)
            near("centre along the axis", abs(along), POSITION_MM)
            near("diameter", abs(fit.diameter - float(n["diameter"])), POSITION_MM)  # type: ignore[arg-type]
            outside = float(np.max(_arc_angles(f.hits, n)) - float(n["arc_deg"]))  # type: ignore[arg-type]
            near("hit outside the arc by (deg)", max(outside, 0.0), 1e-6)
        elif f.kind in ("circle", "edge circle", "wall circle"):
            fit = fit_circle(f.hits)
            near("axis °", _angle(fit.direction, n["axis"]), ANGLE_DEG)  # type: ignore[arg-type]
            radial, along = _off_axis(fit.centre, n["centre"], n["axis"])  # type: ignore[arg-type]
            near("centre across the axis", radial, POSITION_MM)
            length = float(n.get("length", 0.0))  # type: ignore[arg-type]
            levels = [0.0, length] if f.kind == "edge circle" and length > 0 else [0.0]
            slack = CIRCLE_WALL_OFFSET_MM if f.kind == "wall circle" else 0.0
            near("centre along the axis", min(abs(along - lv) for lv in levels), POSITION_MM + slack)
            near("diameter", abs(fit.diameter - float(n["diameter"])), POSITION_MM)  # type: ignore[arg-type]
        elif f.kind == "slot":
            fit = fit_slot(f.hits, n["axis"], n["length_direction"])  # type: ignore[arg-type]
            near("centre", float(np.linalg.norm(fit.centre - n["centre"])), POSITION_MM)
            near("width", abs(fit.diameter - float(n["width"])), POSITION_MM)  # type: ignore[arg-type]
            near("length", abs(fit.length - float(n["length"])), POSITION_MM)  # type: ignore[arg-type]
        else:
            out.append(f"{f.name}: unknown declared type {f.kind!r}")
    except ValueError as exc:
        out.append(f"{f.name} ({f.kind}): the hits do not determine it ({exc})")
    return out


def _arc_angles(hits: np.ndarray, n: dict[str, np.ndarray | float]) -> np.ndarray:
    """Each hit's angle (deg, [0, 360)) about the axis from the arc's start, right-handed."""
    d = np.asarray(n["direction"]) / np.linalg.norm(n["direction"])
    u = np.asarray(n["arc_start"]) - (np.asarray(n["arc_start"]) @ d) * d
    u = u / np.linalg.norm(u)
    v = np.cross(d, u)
    w = hits - np.asarray(n["point"])
    return np.degrees(np.arctan2(w @ v, w @ u)) % 360.0


# --------------------------------------------------------------------------- QIF

_Q = "{http://qifstandards.org/xsd/qif3}"


def _v(el: etree._Element | None) -> np.ndarray:
    assert el is not None and el.text
    return np.array([float(x) for x in el.text.split()])


def from_qif(data: bytes) -> list[Declared]:
    root = etree.fromstring(data)
    defs = {d.get("id"): d for d in root.iterfind(f"{_Q}Features/{_Q}FeatureDefinitions/*")}
    sets = {
        s.get("id"): np.array([_v(mp.find(f"{_Q}Point")) for mp in s.iterfind(f"{_Q}MeasurePoint")])
        for s in root.iterfind(f"{_Q}Features/{_Q}NominalPointSets/{_Q}NominalPointSet")
    }
    out = []
    for nom in root.iterfind(f"{_Q}Features/{_Q}FeatureNominals/*"):
        tag = etree.QName(nom).localname.removesuffix("FeatureNominal")
        ref = nom.findtext(f"{_Q}PointList/{_Q}WholePointSetId")
        name = nom.findtext(f"{_Q}Name") or ""
        d = defs.get(nom.findtext(f"{_Q}FeatureDefinitionId"))
        size = {
            t: float(d.findtext(f"{_Q}{t}"))
            for t in ("Diameter", "Length")
            if d is not None and d.findtext(f"{_Q}{t}") is not None
        }
        attrs = {a.get("name"): a.get("value") for a in nom.iterfind(f"{_Q}Attributes/*")}
        if tag == "Point":
            hits = _v(nom.find(f"{_Q}Location"))[None] if ref is None else sets[ref]
            if attrs.get("toolingSphere") is None:
                out.append(Declared(name, "point", {"position": _v(nom.find(f"{_Q}Location"))}, hits))
            continue
        if ref is None:
            continue  # a tooling sphere
        hits = sets[ref]
        kind = attrs.get("featureKind", "")
        if tag == "CylindricalSegment":
            axis = {
                "point": _v(nom.find(f"{_Q}Axis/{_Q}AxisPoint")),
                "direction": _v(nom.find(f"{_Q}Axis/{_Q}Direction")),
                "diameter": size["Diameter"],
                "arc_start": _v(nom.find(f"{_Q}Sweep/{_Q}DirBeg")),
            }
            lo, hi = (float(x) for x in (nom.findtext(f"{_Q}Sweep/{_Q}DomainAngle") or "").split())
            assert lo == 0.0, "lrplan writes the sweep from its start"
            axis["arc_deg"] = hi
            arc = (attrs.get("measuredAs") or "").startswith("arc")  # the lesser way: one level
            out.append(Declared(name, "arc" if arc else "cylinder segment", axis, hits))
        elif tag == "Line":
            out.append(Declared(name, "line", {"start": _v(nom.find(f"{_Q}Location")),
                                               "direction": _v(nom.find(f"{_Q}Direction")),
                                               "length": float(nom.findtext(f"{_Q}Length") or 0)}, hits))
        elif tag == "Cylinder":
            axis = {
                "point": _v(nom.find(f"{_Q}Axis/{_Q}AxisPoint")),
                "direction": _v(nom.find(f"{_Q}Axis/{_Q}Direction")),
                "diameter": size["Diameter"],
                "length": size.get("Length", 0.0),
            }
            if (attrs.get("measuredAs") or "").startswith("edge circle"):
                out.append(
                    Declared(
                        name,
                        "edge circle",
                        {
                            "centre": axis["point"],
                            "axis": axis["direction"],
                            "diameter": axis["diameter"],
                            "length": axis["length"],
                        },
                        hits,
                    )
                )
            else:
                out.append(Declared(name, "cylinder", axis, hits))
        elif tag == "Circle":
            out.append(
                Declared(
                    name,
                    "wall circle" if kind == "cylinder" else "circle",
                    {
                        "centre": _v(nom.find(f"{_Q}Location")),
                        "axis": _v(nom.find(f"{_Q}Normal")),
                        "diameter": size["Diameter"],
                    },
                    hits,
                )
            )
        elif tag == "Plane":
            out.append(
                Declared(
                    name,
                    "plane",
                    {"point": _v(nom.find(f"{_Q}Location")), "normal": _v(nom.find(f"{_Q}Normal"))},
                    hits,
                )
            )
        elif tag == "Sphere":
            out.append(
                Declared(
                    name,
                    "sphere",
                    {"centre": _v(nom.find(f"{_Q}Location")), "diameter": size["Diameter"]},
                    hits,
                )
            )
        elif tag == "ElongatedCircle":
            out.append(
                Declared(
                    name,
                    "slot",
                    {
                        "centre": _v(nom.find(f"{_Q}CenterLine/{_Q}StartPoint")),
                        "length_direction": _v(nom.find(f"{_Q}CenterLine/{_Q}Vector")),
                        "axis": _v(nom.find(f"{_Q}Normal")),
                        "width": size["Diameter"],
                        "length": size["Length"],
                    },
                    hits,
                )
            )
        else:
            out.append(Declared(name, f"unknown {tag}", {}, hits))
    return out


# --------------------------------------------------------------------------- program XML

_X = "{urn:lrplan:program:1}"


def _xv(el: etree._Element, key: str) -> np.ndarray:
    return np.array([float(x) for x in (el.get(key) or "").split()])


def from_xml(data: bytes) -> list[Declared]:
    root = etree.fromstring(data)
    ns = etree.QName(root).namespace
    q = "{" + ns + "}" if ns else ""
    out = []
    for fe in root.iterfind(f"{q}Features/{q}Feature"):
        name, kind = fe.get("name", ""), fe.get("kind", "")
        hits = np.array([_xv(p, "locationTable") for p in fe.iterfind(f"{q}Point")]).reshape(-1, 3)
        nom = fe.find(f"{q}Nominal")
        if nom is None:
            out += [
                Declared(f"{name}#{k + 1}", "point", {"position": h}, h[None]) for k, h in enumerate(hits)
            ]
            continue
        shape = nom.get("shape")
        g = {
            k: (_xv(nom, k) if " " in (nom.get(k) or "") else float(nom.get(k, "0")))
            for k in nom.keys()
            if k not in ("shape", "internal")
        }
        if shape in ("point", "edge_point"):
            out.append(Declared(name, "point", {"position": g["positionTable"]}, hits))
        elif shape == "cylinder" and kind == "hole":
            out.append(
                Declared(
                    name,
                    "edge circle",
                    {
                        "centre": g["axisPointTable"],
                        "axis": g["directionTable"],
                        "diameter": g["diameter"],
                        "length": g.get("length", 0.0),
                    },
                    hits,
                )
            )
        elif shape == "cylinder":
            axis = {"point": g["axisPointTable"], "direction": g["directionTable"], "diameter": g["diameter"]}
            if "arcDeg" in g:
                axis |= {"arc_start": g["arcStartTable"], "arc_deg": g["arcDeg"]}
            kind = "cylinder segment" if "arcDeg" in g else "cylinder"
            if kind == "cylinder segment" and float(g.get("length", 0.0)) <= 0:  # type: ignore[arg-type]
                kind = "arc"  # a segment of unknown length, measured on one level (the lesser way)
            out.append(Declared(name, kind, axis, hits))
        elif shape == "line":
            out.append(Declared(name, "line", {"start": g["startTable"], "direction": g["directionTable"],
                                               "length": g["length"]}, hits))
        elif shape == "circle":
            out.append(
                Declared(
                    name,
                    "wall circle" if kind == "cylinder" else "circle",
                    {"centre": g["centreTable"], "axis": g["axisTable"], "diameter": g["diameter"]},
                    hits,
                )
            )
        elif shape == "plane":
            out.append(Declared(name, "plane", {"point": g["pointTable"], "normal": g["normalTable"]}, hits))
        elif shape == "sphere":
            out.append(
                Declared(name, "sphere", {"centre": g["centreTable"], "diameter": g["diameter"]}, hits)
            )
        elif shape == "slot":
            out.append(
                Declared(
                    name,
                    "slot",
                    {
                        "centre": g["centreTable"],
                        "axis": g["axisTable"],
                        "length_direction": g["lengthDirectionTable"],
                        "width": g["width"],
                        "length": g["length"],
                    },
                    hits,
                )
            )
    return out


# --------------------------------------------------------------------------- DMIS

_NUM = r"-?\d+(?:\.\d+)?"


def from_dmis(text: str) -> list[Declared]:
    """Every measured feature of a DMIS program (spheres and points-only features as points)."""
    feats: dict[str, tuple[str, list[float]]] = {}
    out = []
    current: Declared | None = None
    hits: list[list[float]] = []
    spheres = set(re.findall(r"^\$\$ LABEL F\(([A-Z0-9_]+)\) = sphere ", text, flags=re.M))
    arcs = _dmis_arcs(text)
    for st in statements(text[:-1].split("\n")):
        m = re.match(r"^F\(([A-Z0-9_]+)\)=FEAT/([A-Z]+),(.*)$", st)
        if m:
            words = m.group(3).split(",")
            feats[m.group(1)] = (m.group(2), [float(w) for w in words if re.fullmatch(_NUM, w)])
            continue
        m = re.match(r"^MEAS/([A-Z]+),F\(([A-Z0-9_]+)\),(\d+)$", st)
        if m:
            shape, label = m.group(1), m.group(2)
            feat, v = feats[label]
            current = (
                Declared(label, "tooling sphere")
                if label in spheres
                else _dmis_declared(label, shape, feat, v, arcs.get(label))
            )
            hits = []
            continue
        if st.startswith("PTMEAS/CART,") and current is not None:
            hits.append([float(x) for x in st.split(",")[1:4]])
            continue
        if st == "ENDMES" and current is not None:
            current.hits = np.array(hits)
            if current.kind != "tooling sphere":
                out.append(current)
            current = None
    return out


_ARC = re.compile(rf"SEGMENT ARC: from ({_NUM}),({_NUM}),({_NUM}) over ({_NUM}) deg, right-handed about "
                  rf"({_NUM}),({_NUM}),({_NUM}) ")


def _dmis_arcs(text: str) -> dict[str, dict[str, np.ndarray | float]]:
    """The "SEGMENT ARC" comment of each cylindrical segment (its comment lines joined), by label."""
    out: dict[str, dict[str, np.ndarray | float]] = {}
    label, comment = "", ""
    for line in text.split("\n") + [""]:
        if line.startswith("$$ "):
            m = re.match(r"^\$\$ LABEL F\(([A-Z0-9_]+)\) = feature ", line)
            if m:
                label, comment = m.group(1), ""
                continue
            comment = (comment + " " + line[3:]).strip()
            continue
        m = _ARC.search(comment)
        if m and label:
            x = [float(g) for g in m.groups()]
            out[label] = {"arc_start": np.array(x[:3]), "arc_deg": x[3], "arc_axis": np.array(x[4:7])}
        comment = ""
    return out


def _dmis_declared(label: str, shape: str, feat: str, v: list[float],
                   arc: dict[str, np.ndarray | float] | None = None) -> Declared:
    a = np.array
    if shape == "POINT":
        return Declared(label, "point", {"position": a(v[:3])})
    if shape == "PLANE":
        return Declared(label, "plane", {"point": a(v[:3]), "normal": a(v[3:6])})
    if shape == "CIRCLE":
        return Declared(label, "circle", {"centre": a(v[:3]), "axis": a(v[3:6]), "diameter": v[6]})
    if shape == "CIRCLE" and arc is not None:  # a segment of unknown length: one level of its arc
        return Declared(label, "arc", {"point": a(v[:3]), "direction": arc["arc_axis"], "diameter": v[6],
                                       "arc_start": arc["arc_start"], "arc_deg": arc["arc_deg"]})
    if shape == "CYLNDR" and arc is not None:  # the arc is right-handed about the nominal's own axis
        return Declared(label, "cylinder segment", {"point": a(v[:3]), "direction": arc["arc_axis"],
                                                    "diameter": v[6], "arc_start": arc["arc_start"],
                                                    "arc_deg": arc["arc_deg"]})
    if shape == "CYLNDR":
        return Declared(label, "cylinder", {"point": a(v[:3]), "direction": a(v[3:6]), "diameter": v[6]})
    if shape == "LINE":
        start, end = a(v[:3]), a(v[3:6])
        return Declared(label, "line", {"start": start, "direction": end - start,
                                        "length": float(np.linalg.norm(end - start))})
    if shape == "SPHERE":
        return Declared(label, "sphere", {"centre": a(v[:3]), "diameter": v[3]})
    if shape == "CPARLN":
        return Declared(
            label,
            "slot",
            {
                "centre": a(v[:3]),
                "axis": a(v[3:6]),
                "length_direction": a(v[6:9]),
                "length": v[9],
                "width": v[10],
            },
        )
    return Declared(label, f"unknown {shape}")
