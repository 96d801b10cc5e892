"""The DMIS tolerance statements of a program's characteristics: ``T(label)=TOL/…`` for each
characteristic carried, the part datums' ``DATDEF/FA(..),DAT(..)`` and the feature
outputs ``OUTPUT/FA(..),TA(..)`` (docs/formats.md, DMIS, gives each form and its source).

The forms DIAM, FLAT, POS and PERP (with the tolerance's own material condition after the
zone, the datum list and its material modifiers), DATDEF and OUTPUT/FA,TA follow the QIF
consortium's public QIF→DMIS demo (qif-community, ``bindings/Python/demoQIFin.py``); the
others follow the DMIS 5.x tolerance words as
recalled and are marked unverified in docs/formats.md. A characteristic with no form here
(an angle, a distance between features) is named in a comment, never dropped in silence.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from lrplan.assembly.program import NominalFeature, Program
from lrplan.model.cell import (
    Characteristic,
    CircleNominal,
    CylinderNominal,
    Datum,
    LineNominal,
    PlaneNominal,
    PointNominal,
)
from lrplan.visibility.onpart import RUNOUTS

#: QIF characteristic kind → DMIS tolerance word, and how its values are written
#: (a sphere's diameter is a diameter: DMIS's TOL/DIAM is not bound to a feature type)
SIZE_FORMS = {"Diameter": "DIAM", "SphericalDiameter": "DIAM", "Radius": "RAD", "SphericalRadius": "RAD",
              "Width": "WIDTH"}
ZONE_FORMS = {"Flatness": "FLAT", "Straightness": "STRGHT", "Circularity": "CIRLTY", "Cylindricity": "CYLCTY"}
DATUM_FORMS = {
    "Perpendicularity": "PERP",
    "Parallelism": "PARLEL",
    "Angularity": "ANGLR",
    "CircularRunout": "CRNOUT",
    "TotalRunout": "TRNOUT",
    "Concentricity": "CONCEN",
    "Coaxiality": "COAXL",
    "Symmetry": "SYM",
}
PROFILE_FORMS = {"SurfaceProfile": "PROFS", "LineProfile": "PROFL", "SurfaceProfileNonUniform": "PROFS"}
MODIFIERS = {"MAXIMUM": "MMC", "LEAST": "LMC", "REGARDLESS": "RFS"}


#: how close two directions must be to count as parallel (coaxial, coplanar, opposite planes)
PARALLEL_DEG = 0.5
#: how far apart two axes or planes may be and still count as one (mm)
COINCIDENT_MM = 0.01


@dataclass(frozen=True)
class CompoundDatum:
    """How DMIS establishes a datum that spans several features: ``form`` "PARPLN" (the
    centre plane of two opposite parallel planes, a width), "PLANE" (one plane best fitted
    through coplanar planes), "AXIAL" (a common axis of coaxial cylinders or circles),
    "PATERN" (a pattern of features of size); "" when none fits, ``why`` says so."""

    datum: str
    features: tuple[str, ...]
    form: str
    why: str = ""


def _unit(v: object) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64)
    return a / float(np.linalg.norm(a))


def _parallel(a: np.ndarray, b: np.ndarray) -> float:
    """cos of the angle between two directions (signed)."""
    return float(_unit(a) @ _unit(b))


def _axis(f: NominalFeature) -> tuple[np.ndarray, np.ndarray] | None:
    """(point, unit direction) of a feature of size's axis (a cylinder or circle), else None."""
    g = f.nominal.to_nominal() if f.nominal is not None else None
    if isinstance(g, CylinderNominal):
        return np.asarray(g.axis_point_mm, dtype=np.float64), _unit(g.direction)
    if isinstance(g, CircleNominal):
        return np.asarray(g.centre_mm, dtype=np.float64), _unit(g.axis)
    return None


def _planes(feats: list[NominalFeature]) -> list[PlaneNominal] | None:
    gs = [f.nominal.to_nominal() if f.nominal is not None else None for f in feats]
    return [g for g in gs if isinstance(g, PlaneNominal)] if all(isinstance(g, PlaneNominal) for g in gs) \
        else None


def _target_plane(feats: list[NominalFeature]) -> tuple[np.ndarray, np.ndarray] | None:
    """(centroid, unit normal facing the features' normals) of datum targets (lines and
    points) lying in one plane; None when they are not all lines and points or not coplanar."""
    gs = [f.nominal.to_nominal() if f.nominal is not None else None for f in feats]
    pts, normals = [], []
    for g in gs:
        if isinstance(g, LineNominal):
            pts += [g.start_mm, g.start_mm + g.length_mm * _unit(g.direction)]
            normals.append(_unit(g.normal))
        elif isinstance(g, PointNominal):
            pts.append(g.position_mm)
            normals.append(_unit(g.normal))
        else:
            return None
    p = np.asarray(pts, dtype=np.float64)
    if len(p) < 3:
        return None
    c = p.mean(axis=0)
    _, sv, vt = np.linalg.svd(p - c)
    if sv[1] <= COINCIDENT_MM or sv[2] > COINCIDENT_MM:
        return None
    n = vt[2] if float(vt[2] @ np.sum(normals, axis=0)) >= 0 else -vt[2]
    return c, n


def compound_datum(program: Program, datum: Datum) -> CompoundDatum:
    """The DMIS construction of a datum on several features (docs/formats.md, DMIS datums)."""
    by_name = {f.name: f for f in program.features}
    feats = [by_name[n] for n in datum.features if n in by_name]
    if len(feats) != len(datum.features):
        return CompoundDatum(datum.label, datum.features, "", "a feature of it is not in the program")
    cos_tol = float(np.cos(np.radians(PARALLEL_DEG)))
    planes = _planes(feats)
    if planes is not None:
        n0, p0 = _unit(planes[0].normal), np.asarray(planes[0].point_mm, dtype=np.float64)
        if len(planes) == 2 and _parallel(n0, planes[1].normal) <= -cos_tol:
            return CompoundDatum(datum.label, datum.features, "PARPLN")
        if all(_parallel(n0, g.normal) >= cos_tol and abs(float((g.point_mm - p0) @ n0)) <= COINCIDENT_MM
               for g in planes):
            return CompoundDatum(datum.label, datum.features, "PLANE")
        return CompoundDatum(datum.label, datum.features, "", "its planes are neither opposite nor coplanar")
    if all(f.kind == "datum_target" for f in feats):
        if _target_plane(feats) is not None:
            return CompoundDatum(datum.label, datum.features, "PLANE")
        return CompoundDatum(datum.label, datum.features, "",
                             "its targets do not lie in one plane (a datum feature simulator such as a "
                             "V-block touches them), which lrplan does not construct in DMIS")
    found = [_axis(f) for f in feats]
    axes = [a for a in found if a is not None]
    if len(axes) != len(found):
        return CompoundDatum(datum.label, datum.features, "",
                             "it mixes features of size with other features")
    p0, d0 = axes[0]
    coaxial = all(abs(_parallel(d0, d)) >= cos_tol
                  and float(np.linalg.norm((p - p0) - ((p - p0) @ d0) * d0)) <= COINCIDENT_MM
                  for p, d in axes)
    return CompoundDatum(datum.label, datum.features, "AXIAL" if coaxial else "PATERN")


def compound_statements(program: Program, cd: CompoundDatum, label: str, members: list[str],
                        num: Callable[..., str]) -> tuple[list[str], list[str]]:
    """(the nominal definition, the statements after the last member is measured: the
    construction and the DATDEF) of a compound datum; ``members`` are the members' F labels."""
    refs = ",".join(f"F({m})" for m in members)
    actuals = ",".join(f"FA({m})" for m in members)
    datdef = f"DATDEF/FA({label}),DAT({cd.datum})"
    if cd.form in ("AXIAL", "PATERN"):  # defined by its members: nothing to construct
        kind = "COMPOUND,AXIAL" if cd.form == "AXIAL" else "PATERN"
        return [f"F({label})=FEAT/{kind},{refs}"], [datdef]
    by_name = {f.name: f for f in program.features}
    feats = [by_name[n] for n in cd.features]
    planes = _planes(feats)
    on_targets = _target_plane(feats) if planes is None else None
    if on_targets is not None:
        pts, n0 = on_targets[0][None], on_targets[1]
    else:
        assert planes is not None
        pts = np.array([g.point_mm for g in planes], dtype=np.float64)
        n0 = _unit(planes[0].normal)
    vec = ",".join(num(float(v), 6) for v in n0)
    if cd.form == "PLANE":
        centre = ",".join(num(float(v)) for v in pts.mean(axis=0))
        return ([f"F({label})=FEAT/PLANE,CART,{centre},{vec}"],
                [f"CONST/PLANE,F({label}),BF,{actuals}", datdef])
    gap = float((pts[1] - pts[0]) @ n0)  # > 0: the first side's outward normal faces the other: a slot
    side = "INNER" if gap > 0 else "OUTER"
    mid = ",".join(num(float(v)) for v in pts[0] + 0.5 * gap * n0)
    return ([f"F({label})=FEAT/PARPLN,{side},CART,{mid},{vec},{num(abs(gap))}"],
            [f"CONST/PARPLN,F({label}),BF,{actuals}", datdef])


def _constructible(program: Program, d: Datum) -> bool:
    return len(d.features) == 1 or bool(compound_datum(program, d).form)


def defined_datums(program: Program) -> set[str]:
    """The part datums the program DATDEFs: those whose features a station measures all of,
    on one feature or on several that DMIS can combine (:func:`compound_datum`)."""
    measured = {fm.feature for st in program.stations for fm in st.features}
    return {d.label for d in program.datums if set(d.features) <= measured and _constructible(program, d)}


def missing_datums(program: Program, ch: Characteristic) -> list[str]:
    """The datums of the characteristic's frame the program does not establish."""
    frame = next((f for f in program.datum_frames if f.id == ch.datum_frame), None)
    have = defined_datums(program)
    return [] if frame is None else [r.datum for r in frame.datums if r.datum not in have]


def zone_modifier(ch: Characteristic) -> str:
    """ ",MMC" / ",LMC" / ",RFS" after a position's or an orientation's zone when the
    tolerance carries its own material condition (the demo writes it there), "" when none;
    a reciprocity requirement (MAXIMUM_RPR, LEAST_RPR) is written as its MMC / LMC and
    :func:`modifier_note` says what is not carried."""
    word = MODIFIERS.get(ch.tolerance.material_condition.removesuffix("_RPR"))
    return f",{word}" if word else ""


def modifier_note(ch: Characteristic) -> str | None:
    """A comment's text when the DMIS statement does not carry all of the tolerance's own
    material condition (a reciprocity requirement; a modifier on a form tolerance), else None."""
    mc = ch.tolerance.material_condition
    if not mc:
        return None
    if ch.kind in ZONE_FORMS:
        return (f"the {ch.kind} tolerance's material condition {mc} is not carried in DMIS here: "
                "evaluate it from the QIF or program XML")
    if mc.endswith("_RPR") and (ch.kind == "Position" or ch.kind in DATUM_FORMS):
        return (f"the reciprocity requirement of {mc} is not carried in DMIS here (written as "
                f"{MODIFIERS[mc.removesuffix('_RPR')]}): evaluate it from the QIF or program XML")
    return None


def datum_list(program: Program, ch: Characteristic) -> str:
    """ ",DAT(A),DAT(B),MMC,…" for the characteristic's datum reference frame (precedence
    order; the demo's material-modifier words), "" without one."""
    if ch.datum_frame is None:
        return ""
    frame = next((f for f in program.datum_frames if f.id == ch.datum_frame), None)
    if frame is None:
        return ""
    order = {"PRIMARY": 0, "SECONDARY": 1, "TERTIARY": 2}
    out = ""
    for ref in sorted(frame.datums, key=lambda r: order.get(r.precedence, 3)):
        out += f",DAT({ref.datum})" + (
            f",{MODIFIERS[ref.material_modifier]}" if ref.material_modifier in MODIFIERS else ""
        )
    return out


def _size_limits(ch: Characteristic) -> tuple[float, float] | None:
    """(lower, upper) deviations from the target (DMIS wants both; a limit becomes a
    deviation from the target, as the demo does)."""
    t = ch.tolerance
    lo, hi = t.lower, t.upper
    if lo is None and hi is None:
        return None
    lo, hi = lo or 0.0, hi or 0.0
    if t.defined_as_limit:
        target = ch.target if ch.target is not None else (lo + hi) / 2
        lo, hi = lo - target, hi - target
    return lo, hi


def tol_statement(
    program: Program, ch: Characteristic, label: str, num: Callable[[float], str]
) -> str | None:
    """``T(label)=TOL/…`` of one characteristic, or None when DMIS has no form for it here
    (or a datum of its frame is not established by the program)."""
    t = ch.tolerance
    if missing_datums(program, ch) or (ch.kind in RUNOUTS and ch.datum_frame is None):
        return None
    if ch.kind in SIZE_FORMS:
        limits = _size_limits(ch)
        return (
            None
            if limits is None
            else f"T({label})=TOL/{SIZE_FORMS[ch.kind]},{num(limits[0])},{num(limits[1])}"
        )
    if t.value is None:
        return None
    zone = num(t.value)
    if ch.kind in ZONE_FORMS:
        return f"T({label})=TOL/{ZONE_FORMS[ch.kind]},{zone}"
    if ch.kind == "Position":
        return f"T({label})=TOL/POS,3D,{zone}{zone_modifier(ch)}{datum_list(program, ch)}"
    if ch.kind in DATUM_FORMS:
        datums = datum_list(program, ch)
        return f"T({label})=TOL/{DATUM_FORMS[ch.kind]},{zone}{zone_modifier(ch)}{datums}" if datums else None
    if ch.kind in PROFILE_FORMS:  # a uniform zone: half outside, half inside the nominal surface
        half = num(t.value / 2)
        return f"T({label})=TOL/{PROFILE_FORMS[ch.kind]},-{half},{half}{datum_list(program, ch)}".replace(
            "--", "-"
        )
    return None
