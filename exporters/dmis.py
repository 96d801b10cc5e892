"""DMIS text program (``.dmi``): the stations as DMIS 5 statements (ANSI/DMIS 105, ISO 22093).

Shape (docs/formats.md, DMIS)::

    DMISMN/'…',05.2            first line
    UNITS/MM,ANGDEC  MODE/PROG,MAN
    $$ label map, laser sensor (vendor dialect: DMIS has no standard laser-radar SNSDEF)
    RT(TT)=ROTDEF/x,y,z,i,j,k  ROTSET/RT(TT),θ_home
    F(TS1)=FEAT/SPHERE,OUTER,CART,x,y,z,diam     tooling spheres (table frame, diameter)
    F(P1)=FEAT/POINT,CART,x,y,z,i,j,k            one per measured point (table frame)
    per station:
      ROTAB/RT(TT),ROTABS,<SHORT|CW|CCW>,θ         the table move
      TEXT/OPER,'TRACK Z=… MM' + $$ LRPLAN TRACK/ZABS,z   the track move (vendor extension)
      RECALL/D(MCS)
      MEAS/SPHERE,F(TSi),7 … PTMEAS/CART … ENDMES  the spheres (cell frame: near pole + 6 at 45°)
      F(RPk)=FEAT/PLANE,…  CONST/PLANE,F(RPk),BF,FA(…)   plane of the registration spheres
      D(STk)=LOCATE/FA(…),…  SAVE/D(STk)           best fit onto the ≥ N_s common spheres
      MEAS/POINT,F(Pj),1 PTMEAS/CART,… ENDMES  OUTPUT/FA(Pj)   points, part (table) frame
    ENDFIL                      last line

Labels are sanitized (uppercase A–Z, 0–9, _; ≤ 16 characters; unique; starting with a
letter); a ``$$ LABEL`` comment maps each to the original name (JSON-quoted). The file is
ASCII. Numbers are fixed-point, 6 decimals (mm, degrees), 9 for direction cosines.
LOCATE and ROTAB/ROTDEF follow DMIS 5.x as documented in docs/formats.md (marked unverified
there); the track move has no DMIS statement and is a vendor extension in a comment.
"""

from __future__ import annotations

import json
import logging
import math
import os
import re
import unicodedata
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
from lrplan.assembly.program import NominalFeature, Program, Station, for_output, program_inputs
from lrplan.errors import FormatError
from lrplan.files.io import write_text_atomic
from lrplan.model.cell import (
    CircleNominal,
    CylinderNominal,
    EdgePointNominal,
    LineNominal,
    PlaneNominal,
    PointNominal,
    SlotNominal,
)
from lrplan.model.kinematics import rotation_matrices
from lrplan.model.strategy import edge_circle_of, is_segment, measured_as, strategy_comments
from lrplan.visibility.onpart import RUNOUT_WITHOUT_DATUM, RUNOUTS

from . import Format, register_format
from .dmis_tol import (
    DATUM_FORMS,
    SIZE_FORMS,
    compound_datum,
    compound_statements,
    missing_datums,
    modifier_note,
    tol_statement,
)

log = logging.getLogger(__name__)

MAX_LABEL = 16
DMIS_VERSION = "05.2"
SPHERE_POINTS = 7  # near pole + 6 points 45° from it, as the visibility test aims


def _num(x: float, decimals: int = 3) -> str:
    x = float(x)
    if not math.isfinite(x):
        raise FormatError(f"DMIS needs finite numbers, got {x!r}", where="program")
    s = f"{x:.{decimals}f}".rstrip("0")
    if s.endswith("."):
        s += "0"
    return "0.0" if s in ("-0.0", "0.0") else s


def _uncertainty(x: float) -> str:
    """A predicted uncertainty for a comment: 6 decimals, "inf" (ill-conditioned), "n/a" (NaN)."""
    x = float(x)
    return "n/a" if math.isnan(x) else "inf" if math.isinf(x) else f"{x:.6f}"


def _nums(values: Iterable[float], decimals: int = 3) -> str:
    return ",".join(_num(v, decimals) for v in values)


def _text(s: str, limit: int = 60) -> str:
    """Text for a quoted DMIS string: ASCII, no quotes, no control characters."""
    ascii_ = unicodedata.normalize("NFKD", s).encode("ascii", "ignore").decode("ascii")
    ascii_ = re.sub(r"[^A-Za-z0-9 _.,:;()+\-=/]", " ", ascii_)
    return re.sub(r"\s+", " ", ascii_).strip()[:limit]


def _comment(s: str) -> str:
    """A name as an ASCII, one-line, unambiguous comment value (JSON string)."""
    return json.dumps(s, ensure_ascii=True)


def _label_comment(label: str, what: str, name: str) -> str:
    """``$$ LABEL F(label) = <what> "<name>"``: the map from a label back to its name. When
    it does not fit in one line, the name's spaces are escaped (\\u0020) so that it wraps
    as one token: the continuation lines, their "$$ " removed, concatenate back to it."""
    line = f"$$ LABEL F({label}) = {what} {_comment(name)}"
    if len(line) <= MAX_LINE:
        return line
    return f"$$ LABEL F({label}) = {what} " + _comment(name).replace(" ", "\\u0020")


class LabelAllocator:
    """Unique DMIS labels (uppercase alnum/_, ≤ 16 characters, starting with a letter)."""

    def __init__(self) -> None:
        self.used: set[str] = set()

    @staticmethod
    def sanitize(name: str, prefix: str) -> str:
        ascii_ = unicodedata.normalize("NFKD", name).encode("ascii", "ignore").decode("ascii")
        s = re.sub(r"[^A-Z0-9]+", "_", ascii_.upper()).strip("_")
        if not s or not s[0].isalpha():
            s = f"{prefix}_{s}" if s else prefix
        return s[:MAX_LABEL].rstrip("_") or prefix

    def allocate(self, name: str, prefix: str, suffix: str = "") -> str:
        base = self.sanitize(name, prefix)
        label = base[:MAX_LABEL - len(suffix)].rstrip("_") + suffix
        k = 1
        while label in self.used:
            k += 1
            tail = f"{suffix}_{k}"
            label = base[:MAX_LABEL - len(tail)].rstrip("_") + tail
        self.used.add(label)
        return label


def _unit(v: Sequence[float] | np.ndarray) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64)
    n = float(np.linalg.norm(a))
    return a / n if n > 0 else a


def sphere_probe_points(centre: np.ndarray, source: np.ndarray,
                        radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Points and outward normals on a sphere's visible cap: near pole + 6 at 45°, 60° apart (cell frame)."""
    u = _unit(source - centre)
    helper = np.array([0.0, 0.0, 1.0]) if abs(u[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = _unit(np.cross(u, helper))
    e2 = np.cross(u, e1)
    phi = np.radians(60.0 * np.arange(6))
    ring = (math.cos(math.radians(45.0)) * u[None, :]
            + math.sin(math.radians(45.0)) * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2))
    normals = np.vstack([u[None, :], ring])
    return centre + radius * normals, normals


MAX_LINE = 80  # characters per line; longer statements continue with "$" (RationalDMIS, VisualDMIS)
DMIS_SHAPE = {"point": "POINT", "edge_point": "POINT", "circle": "CIRCLE", "cylinder": "CYLNDR",
              "plane": "PLANE", "slot": "CPARLN", "sphere": "SPHERE", "line": "LINE"}


def wrap(statement: str) -> list[str]:
    """A statement as lines of ≤ 80 characters: break after commas, end each line but the
    last with "$" (the DMIS continuation); comments are split into several "$$" lines."""
    if len(statement) <= MAX_LINE:
        return [statement]
    if statement.startswith("$$"):
        words, lines, line = statement[2:].split(), [], "$$"
        for w in words:
            if len(line) + 1 + len(w) > MAX_LINE and line != "$$":
                lines.append(line)
                line = "$$"
            while len(line) + 1 + len(w) > MAX_LINE:  # a very long word: cut it
                cut = MAX_LINE - len(line) - 1
                lines.append(f"{line} {w[:cut]}")
                w, line = w[cut:], "$$"
            line += " " + w
        return lines + ([line] if line != "$$" else [])
    parts = statement.split(",")
    lines, line = [], parts[0]
    for i, part in enumerate(parts[1:], start=2):
        room = MAX_LINE if i == len(parts) else MAX_LINE - 2  # a broken line ends with ",$"
        if len(line) + 1 + len(part) > room:
            lines.append(line + ",$")
            line = part
        else:
            line += "," + part
    if len(line) > MAX_LINE:
        raise FormatError(f"a DMIS statement cannot be wrapped: {statement[:40]}…", where="program")
    return lines + [line]


class _Writer:
    """Collects statements and wraps them into lines."""

    def __init__(self) -> None:
        self.lines: list[str] = []

    def __call__(self, statement: str) -> None:
        self.lines.extend(wrap(statement))


def _header(emit: _Writer, program: Program) -> None:
    c = program.cell
    emit(f"DMISMN/'lrplan {_text(c.name, 40)}',{DMIS_VERSION}")
    emit(f"FILNAM/'{_text(c.name or 'lrplan program', 40)}',{DMIS_VERSION}")
    from .identity import run_identity

    emit(f"$$ lrplan run {run_identity(program)}")
    emit(f"$$ generated by lrplan from {_comment(c.source)}; units mm, degrees, s; "
         "features and spheres in the table (part) frame")
    emit(f"$$ status {program.status}, method {_comment(program.method)}, {program.n_stations} stations "
         f"(lower bound {program.station_lower_bound}, proven {str(program.stations_proven).lower()})")
    emit(f"$$ cycle {_num(program.cycle_s)} s = travel {_num(program.travel_s)} + calibration "
         f"{_num(program.calibration_s)} + measuring {_num(program.measuring_s)}")
    emit("UNITS/MM,ANGDEC")
    emit("MODE/PROG,MAN")


def _sensor(emit: _Writer, program: Program) -> None:
    """The laser radar as a fixed, zero-diameter sensor at its offset on the carriage (the
    public SNSDEF/PROBE form; DMIS has no public laser-radar sensor type), then SNSLCT."""
    c = program.cell
    emit("$$ laser radar: range " + _nums(c.sensor_range_mm) + " mm; azimuth "
         + _nums(c.sensor_azimuth_range_deg) + " deg; elevation " + _nums(c.sensor_elevation_range_deg)
         + " deg; modelled as a fixed zero-diameter sensor; PTMEAS vectors are the surface normals "
         "(the beam comes from the station's source, within the feature's incidence limit of them)")
    emit("S(LR)=SNSDEF/PROBE,FIXED,CART," + _nums(c.sensor_offset_mm) + ",1.0,0.0,0.0,0.0")
    emit("SNSLCT/S(LR)")
    emit("$$ track: origin " + _nums(c.track_origin_mm) + ", direction " + _nums(_unit(c.track_direction), 6)
         + ", z range " + _nums(c.track_z_range_mm) + " mm, speed " + _num(c.track_speed_mm_s) + " mm/s")
    emit("RT(TT)=ROTDEF/" + _nums(c.table_axis_point_mm) + "," + _nums(_unit(c.table_axis_direction), 6))
    emit(f"ROTSET/RT(TT),{_num(c.home_theta_deg)}")


def _feature_statement(label: str, f: NominalFeature, k: int | None) -> str:
    """The FEAT statement of a feature's nominal (``k``: one point of a points-only feature)."""
    if k is not None or f.nominal is None:
        p, n = f.points_mm[k or 0], _unit(f.normals[k or 0])
        return f"F({label})=FEAT/POINT,CART,{_nums(p)},{_nums(n, 6)}"
    g = f.nominal.to_nominal()
    side = "INNER" if getattr(g, "internal", False) else "OUTER"
    if isinstance(g, PointNominal | EdgePointNominal):
        return f"F({label})=FEAT/POINT,CART,{_nums(g.position_mm)},{_nums(_unit(g.normal), 6)}"
    if isinstance(g, CircleNominal):
        # measured on its wall at an edge: the circle at the hits' level (at most CIRCLE_WALL_OFFSET_MM off)
        level = (float(np.mean((np.asarray(f.points_mm) - g.centre_mm) @ g.axis)) if f.kind == "cylinder"
                 else 0.0)
        return (f"F({label})=FEAT/CIRCLE,{side},CART,{_nums(g.centre_mm + level * g.axis)},"
                f"{_nums(_unit(g.axis), 6)},{_num(g.diameter_mm)}")
    if isinstance(g, CylinderNominal) and measured_as(f.kind, g) == "arc":  # one level: a circle there
        return (f"F({label})=FEAT/CIRCLE,{side},CART,{_nums(g.axis_point_mm)},{_nums(_unit(g.direction), 6)},"
                f"{_num(g.diameter_mm)}")
    if isinstance(g, CylinderNominal) and measured_as(f.kind, g) == "edge circle":
        centre, axis = edge_circle_of(g, np.asarray(f.points_mm, dtype=np.float64))
        return (f"F({label})=FEAT/CIRCLE,{side},CART,{_nums(centre)},{_nums(axis, 6)},"
                f"{_num(g.diameter_mm)}")
    if isinstance(g, CylinderNominal):
        # DMIS's cylinder axis points out of a hole: QIF's points into the material
        axis = -_unit(g.direction) if g.internal else _unit(g.direction)
        length = f",{_num(g.length_mm)}" if g.length_mm > 0 else ""
        return (f"F({label})=FEAT/CYLNDR,{side},CART,{_nums(g.axis_point_mm)},{_nums(axis, 6)},"
                f"{_num(g.diameter_mm)}{length}")
    if isinstance(g, PlaneNominal):
        return f"F({label})=FEAT/PLANE,CART,{_nums(g.point_mm)},{_nums(_unit(g.normal), 6)}"
    if isinstance(g, LineNominal):  # bounded: its two ends, then the normal of the face it lies on
        end = g.start_mm + g.length_mm * _unit(g.direction)
        return f"F({label})=FEAT/LINE,BND,CART,{_nums(g.start_mm)},{_nums(end)},{_nums(_unit(g.normal), 6)}"
    if isinstance(g, SlotNominal):
        return (f"F({label})=FEAT/CPARLN,{side},ROUND,CART,{_nums(g.centre_mm)},{_nums(_unit(g.axis), 6)},"
                f"{_nums(_unit(g.length_direction), 6)},{_num(g.length_mm)},{_num(g.width_mm)}")
    return f"F({label})=FEAT/SPHERE,{side},CART,{_nums(g.centre_mm)},{_num(g.diameter_mm)}"


@dataclass
class _Labels:
    """The DMIS labels of everything the program names."""

    sphere: dict[tuple[str, int], str]  # (sphere, station) → F label of that measurement
    feature: dict[str, str]  # features with a nominal
    point: dict[tuple[str, int], str]  # points of points-only features
    tol: dict[int, str] = field(default_factory=dict)  # characteristic index → T label (those with a form)
    #: a datum on several features → the F label of its construction
    datum: dict[str, str] = field(default_factory=dict)
    #: feature name → the statements that establish the compound datums it is the last measured member of
    after: dict[str, list[str]] = field(default_factory=dict)


def _allocate(program: Program, labels: LabelAllocator) -> _Labels:
    out = _Labels({}, {}, {})
    for k, ch in enumerate(program.characteristics):  # names may repeat: by index
        out.tol[k] = labels.allocate(ch.name, "T")
    for st in program.stations:
        for sm in st.spheres:
            out.sphere[(sm.sphere, st.index)] = labels.allocate(sm.sphere, "S", f"_T{st.index}")
    for f in program.features:
        if f.nominal is not None:
            out.feature[f.name] = labels.allocate(f.name, "F")
            continue
        n = len(f.points_mm)
        for k in range(n):
            out.point[(f.name, k)] = labels.allocate(f.name, "P", "" if n == 1 else f"_{k + 1}")
    for d in program.datums:
        if len(d.features) > 1:
            out.datum[d.label] = labels.allocate(f"DATUM_{d.label}", "D")
    return out


def _compound_datums(emit: _Writer, program: Program, lab: _Labels) -> None:
    """The nominal of every datum on several features (a width's centre plane, a common plane
    or axis, a pattern: exporters/dmis_tol.py), or a named warning when DMIS cannot combine
    them; its construction and DATDEF follow its last member's measurement (``lab.after``)."""
    order = [fm.feature for st in program.stations for fm in st.features]
    what = {"PARPLN": "the centre plane of two opposite parallel planes (a width)",
            "PLANE": "one plane best fitted through its coplanar planes or targets",
            "AXIAL": "the common axis of its coaxial features", "PATERN": "the pattern of its features"}
    for d in program.datums:
        if d.label not in lab.datum:
            continue
        names = ", ".join(_comment(n) for n in d.features)
        cd = compound_datum(program, d)
        if not cd.form:
            emit(f"$$ WARNING DATUM_NOT_CONSTRUCTED: datum {d.label} on {names}: {cd.why}; "
                 "its tolerances are not evaluable here")
            continue
        missing = [n for n in d.features if n not in order or n not in lab.feature]
        if missing:
            emit(f"$$ NOT EVALUABLE: datum {d.label} on {names}: " + ", ".join(_comment(n) for n in missing)
                 + " not measured")
            continue
        label = lab.datum[d.label]
        members = [lab.feature[n] for n in d.features]
        define, establish = compound_statements(program, cd, label, members, _num)
        emit(_label_comment(label, "datum", d.label))
        emit(f"$$ datum {d.label} on {names}: {what[cd.form]}")
        for st in define:
            emit(st)
        last = max(d.features, key=order.index)
        lab.after.setdefault(last, []).extend(establish)


def _definitions(emit: _Writer, program: Program, lab: _Labels) -> None:
    """Every nominal (table frame): a sphere per (sphere, station) measurement, so that each
    station's actuals stay apart for the chained registration; then the part features."""
    spheres = {s.name: s for s in program.spheres}
    for (name, station), label in lab.sphere.items():
        emit(_label_comment(label, "sphere", name))
        emit(f"$$ sphere {_comment(name)} as measured at station {station}")
        s = spheres[name]
        emit(f"F({label})=FEAT/SPHERE,OUTER,CART,{_nums(s.center_mm)},{_num(2.0 * s.radius_mm)}")
    for f in program.features:
        if len(f.points_mm) != len(f.normals):
            raise FormatError(f"feature {f.name!r} has {len(f.points_mm)} points but "
                              f"{len(f.normals)} normals", where="program", hint="give one normal per point")
        src = f", source {_comment(f.source.file + '#' + f.source.id)}" if f.source.id else ""
        if f.name in lab.feature:
            shape = f.nominal.shape if f.nominal is not None else "points"
            emit(_label_comment(lab.feature[f.name], "feature", f.name))
            emit(f"$$ a {shape}, measured as {f.kind}{src}")
            g = None if f.nominal is None else f.nominal.to_nominal()
            for line in strategy_comments(f.kind, g):
                emit(f"$$ {line}")
            if isinstance(g, CylinderNominal) and is_segment(g) and g.arc_start is not None:
                emit(f"$$ SEGMENT ARC: from {_nums(_unit(g.arc_start), 6)} over {_num(g.arc_deg or 360.0)} "
                     f"deg, right-handed about {_nums(_unit(g.direction), 6)} "
                     f"through {_nums(g.axis_point_mm)}; "
                     "written as its cylinder (FEAT/CYLNDR), every hit inside the arc")
            emit(_feature_statement(lab.feature[f.name], f, None))
            continue
        for k in range(len(f.points_mm)):
            which = "" if len(f.points_mm) == 1 else f" point {k + 1}"
            emit(_label_comment(lab.point[(f.name, k)], "feature", f.name))
            emit(f"$$ {f.kind}{which}{src}")
            emit(_feature_statement(lab.point[(f.name, k)], f, k))


def to_lines(program: Program) -> list[str]:
    """The DMIS program as a list of lines (DMISMN first, ENDFIL last), each ≤ 80 characters.

    The program is written as :func:`lrplan.assembly.program.for_output` rounds it.
    """
    program = for_output(program)
    c = program.cell
    emit = _Writer()
    _header(emit, program)
    _sensor(emit, program)
    for st in program.stations:
        for sm in st.spheres:
            if sm.sphere not in {s.name for s in program.spheres}:
                raise FormatError(f"station {st.index} measures undefined sphere {sm.sphere!r}",
                                  where="program")
    lab = _allocate(program, LabelAllocator())
    _left_out(emit, program)
    _definitions(emit, program, lab)
    _compound_datums(emit, program, lab)
    _tolerances(emit, program, lab)
    features = {f.name: f for f in program.features}
    theta_now = c.home_theta_deg
    first_station: dict[str, int] = {}
    for st in program.stations:
        _station(emit, program, st, theta_now, lab, features, first_station)
        theta_now = st.theta_deg
    if not program.stations:
        emit("$$ no stations: nothing can be measured")
    else:
        emit("$$ back home")
        emit(_rotab(c.home_theta_deg, theta_now, c.table_continuous))
        emit(f"TEXT/OPER,'TRACK Z={_num(c.home_z_mm)} MM'")
    for u in program.unreached:
        emit(f"$$ UNREACHED {u.what.upper()} {_comment(u.name)}: {_comment(u.reason)}")
    emit("ENDFIL")
    return emit.lines


def _rotab(theta: float, theta_from: float, continuous: bool) -> str:
    # a bounded table must not wrap: turn the way that stays in range (positive θ is CCW)
    way = "SHORT" if continuous else ("CCW" if theta >= theta_from else "CW")
    return f"ROTAB/RT(TT),ROTABS,{way},{_num(theta)}"


def _station(emit: _Writer, program: Program, st: Station, theta_from: float, lab: _Labels,
             features: dict[str, NominalFeature], first_station: dict[str, int]) -> None:
    c = program.cell
    emit(f"$$ STATION {st.index}: z {_num(st.z_mm)} mm, theta {_num(st.theta_deg)} deg, travel "
         f"{_num(st.travel_s)} s, configuration {st.configuration}")
    emit(_rotab(st.theta_deg, theta_from, c.table_continuous))
    # the track has no DMIS statement: an operator (or vendor) instruction, see docs/formats.md
    emit(f"TEXT/OPER,'TRACK Z={_num(st.z_mm)} MM'")
    emit("RECALL/D(MCS)")
    _measure_spheres(emit, program, st, lab)
    registered = _register(emit, program, st, lab, first_station)
    for fm in st.features:
        f = features.get(fm.feature)
        if f is None:
            raise FormatError(f"station {st.index} measures undefined feature {fm.feature!r}",
                              where="program")
        emit(f"$$ feature {_comment(fm.feature)}: worst incidence {_num(fm.incidence_deg)} deg, "
             f"quality {_num(fm.quality)}")
        if not math.isnan(fm.u95_mm):  # the predicted accuracy (docs/accuracy.md says what each is)
            emit(f"$$ accuracy: u95 {_uncertainty(fm.u95_mm)} mm (95 pct radius of the 3-D error)")
            emit(f"$$ u_k2_worst {_uncertainty(fm.u_k2_worst_mm)} mm (k = 2, worst direction)"
                 + (f", budget {_uncertainty(fm.budget_mm)} mm (bounds u95)" if math.isfinite(fm.budget_mm)
                    else ""))
        pts = np.asarray(f.points_mm, dtype=np.float64).reshape(-1, 3)
        nrm = np.asarray(f.normals, dtype=np.float64).reshape(-1, 3)
        if not registered:  # machine frame: the table pose at this station
            rot = rotation_matrices(np.array([st.theta_deg]), np.asarray(c.table_axis_direction))[0]
            centre = np.asarray(c.table_axis_point_mm)
            pts, nrm = centre + (pts - centre) @ rot.T, nrm @ rot.T
        if f.name in lab.feature:
            assert f.nominal is not None
            g = f.nominal.to_nominal()
            circle = measured_as(f.kind, g) in ("edge circle", "arc")
            shape = "CIRCLE" if circle else DMIS_SHAPE[f.nominal.shape]
            _meas(emit, shape, lab.feature[f.name], pts, nrm, _tol_outputs(program, f.name, lab))
            for d in program.datums:
                if d.features == (f.name,):
                    emit(f"DATDEF/FA({lab.feature[f.name]}),DAT({d.label})")
            for stmt in lab.after.get(f.name, []):
                emit(stmt)
            continue
        for k in range(len(pts)):
            _meas(emit, "POINT", lab.point[(f.name, k)], pts[k:k + 1], nrm[k:k + 1])


def _tol_outputs(program: Program, feature: str, lab: _Labels) -> str:
    """",TA(t1),TA(t2)" for the characteristics on ``feature`` that have a DMIS form."""
    return "".join(f",TA({lab.tol[k]})" for k, ch in enumerate(program.characteristics)
                   if feature in ch.features and k in lab.tol)


def _meas(emit: _Writer, shape: str, label: str, pts: np.ndarray, nrm: np.ndarray, outputs: str = "") -> None:
    """MEAS … ENDMES with the planned hits and their surface normals, then OUTPUT (with the
    actual tolerances of the feature's characteristics)."""
    emit(f"MEAS/{shape},F({label}),{len(pts)}")
    for p, n in zip(pts, nrm, strict=True):
        emit(f"PTMEAS/CART,{_nums(p)},{_nums(_unit(n), 6)}")
    emit("ENDMES")
    emit(f"OUTPUT/FA({label}){outputs}")


def _left_out(emit: _Writer, program: Program) -> None:
    """Comments listing what the inputs hold that the program does not carry, and the
    derived points moved onto the part."""
    stats = {k: json.loads(v) for k, v in program.stats}
    items = stats.get("left_out") or []
    emit(f"$$ LEFT OUT: {len(items)} item(s) of the inputs lrplan cannot carry")
    for it in items:
        emit(f"$$ LEFT OUT {_text(str(it.get('what', '')), 30).upper()} {_comment(str(it.get('id', '')))}: "
             f"{_comment(str(it.get('reason', '')))}")
    for note in stats.get("moved_onto_part") or []:
        emit(f"$$ MOVED ONTO THE PART: {_comment(str(note))}")


def _tolerances(emit: _Writer, program: Program, lab: _Labels) -> None:
    """``T(..)=TOL/…`` of every characteristic carried (a comment when DMIS has no form
    here); a characteristic on an unreached feature is marked not evaluable."""
    unreached = {u.name for u in program.unreached if u.what == "feature"}
    for k, ch in enumerate(program.characteristics):
        label = lab.tol[k]
        missing = [n for n in ch.features if n in unreached]
        emit(f"$$ characteristic {_comment(ch.name)} ({ch.kind}) on "
             + ", ".join(_comment(n) for n in ch.features))
        if missing:
            emit("$$ NOT EVALUABLE: features " + ", ".join(_comment(n) for n in missing) + " unreached")
        stmt = tol_statement(program, ch, label, _num)
        if stmt is None:
            del lab.tol[k]
            no_datum = missing_datums(program, ch)
            if no_datum:
                emit("$$ NOT EVALUABLE: datum(s) " + ", ".join(no_datum) + " not established by the program")
            elif ch.kind in SIZE_FORMS and ch.tolerance.upper is None and ch.tolerance.lower is None:
                emit(f"$$ NO TOLERANCE: the source gives this {ch.kind} no limits (a basic or "
                     "reference size): nothing to evaluate")
            elif ch.kind in RUNOUTS and ch.datum_frame is None:
                emit(f"$$ WARNING {RUNOUT_WITHOUT_DATUM}: the source gives this {ch.kind} no datum "
                     "reference frame, and a runout is evaluated about a datum axis: NOT EVALUABLE "
                     "until the drawing's datum axis is added")
            elif ch.kind in DATUM_FORMS and ch.datum_frame is None:
                emit(f"$$ NO DMIS TOLERANCE FORM for {ch.kind} without a datum reference frame: "
                     "evaluate it from the QIF or program XML")
            else:
                emit(f"$$ NO DMIS TOLERANCE FORM for {ch.kind} here: evaluate it from the QIF "
                     "or program XML")
            continue
        emit(stmt)
        note = modifier_note(ch)
        if note:
            emit(f"$$ {note}")


def _measure_spheres(emit: _Writer, program: Program, st: Station, lab: _Labels) -> None:
    source = np.asarray(st.source_mm, dtype=np.float64)
    radius = {s.name: s.radius_mm for s in program.spheres}
    for sm in st.spheres:
        pts, nrm = sphere_probe_points(np.asarray(sm.beam.target_mm, dtype=np.float64), source,
                                       float(radius[sm.sphere]))
        emit(f"$$ sphere {_comment(sm.sphere)}{' (common)' if sm.common else ''}: beam azimuth "
             f"{_num(sm.beam.azimuth_deg)}, elevation {_num(sm.beam.elevation_deg)}, "
             f"range {_num(sm.beam.range_mm)} (cell frame)")
        emit(f"MEAS/SPHERE,F({lab.sphere[(sm.sphere, st.index)]}),{SPHERE_POINTS}")
        for p, n in zip(pts, nrm, strict=True):
            emit(f"PTMEAS/CART,{_nums(p)},{_nums(n, 6)}")
        emit("ENDMES")


def _register(emit: _Writer, program: Program, st: Station, lab: _Labels,
              first_station: dict[str, int]) -> bool:
    """The station's frame, chained as in the QIF: station 1 LOCATEs its sphere actuals
    onto their nominals; at station t ≥ 2 each common sphere's actual is made a datum and
    EQUATEd with the datum of the same sphere as measured at the first earlier station that
    measured it (DMIS 5.2 ties a new position's frame to features already measured), then
    LOCATEd. Every sphere measurement is a datum so later stations can refer to it."""
    c = program.cell
    reg = [sm.sphere for sm in st.spheres if sm.common] if st.index > 1 else [sm.sphere for sm in st.spheres]
    for sm in st.spheres:
        label = lab.sphere[(sm.sphere, st.index)]
        emit(f"DATDEF/FA({label}),DAT({label})")
    if not reg:
        emit(f"$$ station {st.index} measures no registration sphere: points in machine coordinates")
        for sm in st.spheres:
            first_station.setdefault(sm.sphere, st.index)
        return False
    what = "common spheres, onto their earlier actuals" if st.index > 1 else "spheres, onto their nominals"
    emit(f"$$ REGISTRATION station {st.index}: {len(reg)} {what} (N_s = {c.n_s})")
    emit(f"$$ registration triangle area {_num(st.registration_area_mm2)} mm2, "
         f"chain depth {int(st.registration_depth)}")
    if st.index > 1:
        for name in reg:
            earlier = lab.sphere[(name, first_station[name])]
            emit(f"EQUATE/DA({earlier}),DA({lab.sphere[(name, st.index)]})")
    for sm in st.spheres:
        first_station.setdefault(sm.sphere, st.index)
    emit(f"D(ST{st.index})=LOCATE/" + ",".join(f"FA({lab.sphere[(n, st.index)]})" for n in reg))
    emit(f"SAVE/D(ST{st.index})")
    return True


def dumps(program: Program) -> str:
    return "\n".join(to_lines(program)) + "\n"


def write(program: Program, path: str | os.PathLike[str]) -> None:
    """Write the DMIS program atomically (ASCII); never over the program's input."""
    text = dumps(program)
    write_text_atomic(path, text, inputs=program_inputs(program))
    log.info("wrote %s (%d stations)", path, program.n_stations)


register_format(Format("dmis", (".dmi",), write, None, "DMIS 5 program (laser radar as vendor dialect)"))
