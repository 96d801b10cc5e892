"""QIF features: the feature definitions, nominals (shapes and points, unreached ones kept with their
reason) and the feature items measured at each station.
"""

from __future__ import annotations

import numpy as np
from lrplan.assembly.program import Beam, NominalFeature, Program
from lrplan.model.cell import (
    CircleNominal,
    CylinderNominal,
    EdgePointNominal,
    LineNominal,
    PlaneNominal,
    PointNominal,
    SlotNominal,
    SphereNominal,
)
from lrplan.model.strategy import LESSER, is_edge_scan, is_segment, measured_as
from lxml import etree

from .base import _Builder, _finite_attributes, _unit, _v, fmt, qif_family
from .header import _Ids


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
