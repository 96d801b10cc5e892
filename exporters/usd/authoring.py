"""Authoring the plan into a layer (:func:`annotate`): the summary on the plan scope, one
Xform a station with its beams (cell and table frame) and markers, per-feature and
per-sphere ``inspection:plan:*`` overs (or prims under the scope), the predicted accuracy
and its colour, and the whole program in ``customLayerData``.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from lrplan.arrays import FloatArray
from lrplan.assembly.program import Beam, NominalFeature, Program, Station, for_output
from lrplan.errors import FormatError
from lrplan.exporters import json as program_json
from lrplan.exporters.identity import RUN_KEY, run_identity
from lrplan.files.usdschema import (
    FEATURE_NOMINAL_SHAPE,
    FEATURE_SOURCE_FILE,
    FEATURE_SOURCE_FORMAT,
    FEATURE_SOURCE_ID,
    NOMINAL_ATTRIBUTES,
    StageUnits,
)

from .frame import (
    _Frame,
    _to_table_frame,
    _unique_names,
    find_target_prims,
    plan_scope_path,
    station_prim_name,
)

log = logging.getLogger(__name__)

PROGRAM_KEY = "lrplan:program"
SUMMARY_KEY = "lrplan:summary"
BEAM_WIDTH_MM = 2.0
FEATURE_COLOR = (0.1, 0.6, 1.0)
RADAR_COLOR = (0.9, 0.1, 0.1)
#: half-size (mm) of the octahedra marking a station's radar and its measured points
RADAR_MARKER_MM = 60.0
FEATURE_MARKER_MM = 6.0
SPHERE_COLOR = (1.0, 0.55, 0.0)


def _station_beams(st: Station) -> tuple[list[str], list[Beam], list[bool]]:
    targets: list[str] = []
    beams: list[Beam] = []
    is_sphere: list[bool] = []
    for sm in st.spheres:
        targets.append(sm.sphere)
        beams.append(sm.beam)
        is_sphere.append(True)
    for fm in st.features:
        for b in fm.beams:
            targets.append(fm.feature)
            beams.append(b)
            is_sphere.append(False)
    return targets, beams, is_sphere


def _set(prim: Any, name: str, type_name: Any, value: Any) -> None:
    prim.CreateAttribute(name, type_name, custom=True).Set(value)


def _place(prim: Any, position: FloatArray) -> None:
    """A translate (stage units) in the parent's local space.

    Authored as plain attributes: a weaker layer may already hold the same op.
    """
    from pxr import Gf, Sdf, Vt

    prim.CreateAttribute("xformOp:translate", Sdf.ValueTypeNames.Double3).Set(
        Gf.Vec3d(*np.asarray(position, dtype=np.float64).tolist()))
    prim.CreateAttribute("xformOpOrder", Sdf.ValueTypeNames.TokenArray, variability=Sdf.VariabilityUniform
                         ).Set(Vt.TokenArray(["xformOp:translate"]))


def summary(program: Program) -> dict[str, Any]:
    """The figures a reader wants first (counts, s, relative gap)."""
    return {
        "stations": program.n_stations, "lowerBound": program.station_lower_bound,
        "gap": float(program.station_gap), "cycleSeconds": float(program.cycle_s),
        "travelSeconds": float(program.travel_s), "status": program.status,
        "method": program.method, "partial": bool(program.partial),
        "stationsProven": bool(program.stations_proven),
        "sequenceProven": bool(program.sequence_proven),
        "unreachedFeatures": sum(1 for u in program.unreached if u.what == "feature"),
        "minRegistrationAreaMm2": float(program.min_registration_area_mm2),
    }


def annotate(program: Program, stage: Any, layer: Any = None, *,
             feature_paths: Mapping[str, Any] | None = None,
             sphere_paths: Mapping[str, Any] | None = None, units: StageUnits | None = None) -> None:
    """Author ``program`` into ``layer`` (default: the stage's edit target) over ``stage``.

    Re-annotating replaces the previous plan scope in that layer. ``feature_paths`` /
    ``sphere_paths`` (name → prim path) override the automatic matching of targets to prims.
    Geometry is authored in the stage's units as the importer resolves them (``units``
    overrides them, as for :func:`lrplan.importers.usd.read_cell`).
    """
    from pxr import Gf, Sdf, Usd, UsdGeom

    program = for_output(program)  # the prims say what the stored program says (rounded)
    if layer is None:
        layer = stage.GetEditTarget().GetLayer()
    if not (stage.HasLocalLayer(layer) or layer == stage.GetSessionLayer()):
        raise FormatError("the layer to annotate is not in the stage's layer stack",
                          where=layer.identifier, hint="pass one of stage.GetLayerStack()")
    frame = _Frame.of_stage(stage, units)
    found_f, found_s = find_target_prims(stage)
    if feature_paths is not None:
        found_f = {k: Sdf.Path(str(v)) for k, v in feature_paths.items()}
    if sphere_paths is not None:
        found_s = {k: Sdf.Path(str(v)) for k, v in sphere_paths.items()}
    plan_path = plan_scope_path(stage)
    with Usd.EditContext(stage, Usd.EditTarget(layer)):
        parent = stage.GetPrimAtPath(plan_path.GetParentPath())
        if not parent or not parent.IsDefined():
            UsdGeom.Xform.Define(stage, plan_path.GetParentPath())
        if layer.GetPrimAtPath(plan_path):
            stage.RemovePrim(plan_path)  # only this layer's spec: a clean re-annotation
        scope = UsdGeom.Scope.Define(stage, plan_path).GetPrim()
        _author_summary(program, scope)
        _set(scope, "inspection:plan:cellToStage", Sdf.ValueTypeNames.Matrix4d,
             Gf.Matrix4d(frame.matrix.tolist()))
        # the plan's geometry in the scope's local space (its parents may be transformed)
        local = frame.under(np.array(UsdGeom.XformCache(Usd.TimeCode.Default()).GetLocalToWorldTransform(
            scope), dtype=np.float64))
        _set(scope, "inspection:plan:cellToScope", Sdf.ValueTypeNames.Matrix4d,
             Gf.Matrix4d(local.matrix.tolist()))
        for st in program.stations:
            _author_station(program, stage, plan_path.AppendChild(station_prim_name(st.index)),
                            st, local)
        _author_features(program, stage, plan_path, found_f, local)
        _author_spheres(program, stage, plan_path, found_s, local)
    data = dict(layer.customLayerData)
    data[SUMMARY_KEY] = summary(program)
    data[PROGRAM_KEY] = program_json.dumps(program, indent=None, exact=True).rstrip("\n")
    data[RUN_KEY] = run_identity(program)
    layer.customLayerData = data
    log.info("annotated %d stations into %s", program.n_stations, layer.identifier)


def _author_summary(program: Program, scope: Any) -> None:
    from pxr import Sdf, Vt

    T = Sdf.ValueTypeNames
    s = summary(program)
    _set(scope, "inspection:plan:cellName", T.String, program.cell.name)
    _set(scope, "inspection:plan:stationCount", T.Int, s["stations"])
    _set(scope, "inspection:plan:lowerBound", T.Int, s["lowerBound"])
    _set(scope, "inspection:plan:gap", T.Double, s["gap"])
    _set(scope, "inspection:plan:cycleSeconds", T.Double, s["cycleSeconds"])
    _set(scope, "inspection:plan:travelSeconds", T.Double, float(program.travel_s))
    _set(scope, "inspection:plan:calibrationSeconds", T.Double, float(program.calibration_s))
    _set(scope, "inspection:plan:measuringSeconds", T.Double, float(program.measuring_s))
    _set(scope, "inspection:plan:status", T.String, program.status)
    _set(scope, "inspection:plan:method", T.String, program.method)
    _set(scope, "inspection:plan:partial", T.Bool, s["partial"])
    _set(scope, "inspection:plan:stationsProven", T.Bool, s["stationsProven"])
    _set(scope, "inspection:plan:sequenceProven", T.Bool, s["sequenceProven"])
    _set(scope, "inspection:plan:minRegistrationAreaMm2", T.Double, s["minRegistrationAreaMm2"])
    _set(scope, "inspection:plan:unreachedNames", T.StringArray,
         Vt.StringArray([u.name for u in program.unreached]))
    _set(scope, "inspection:plan:unreachedKinds", T.StringArray,
         Vt.StringArray([u.what for u in program.unreached]))
    _set(scope, "inspection:plan:unreachedReasons", T.StringArray,
         Vt.StringArray([u.reason for u in program.unreached]))


def _curves(stage: Any, path: Any, p0: FloatArray, p1: FloatArray, targets: list[str],
            is_sphere: list[bool], frame: _Frame, origin: FloatArray) -> Any:
    """Linear curves p0 → p1 (cell frame, mm) under a prim at ``origin`` (``frame``'s units)."""
    from pxr import Sdf, UsdGeom, Vt

    curves = UsdGeom.BasisCurves.Define(stage, path)
    curves.CreateTypeAttr(UsdGeom.Tokens.linear)
    curves.CreateWrapAttr(UsdGeom.Tokens.nonperiodic)
    pts = np.empty((2 * len(p0), 3))
    pts[0::2], pts[1::2] = frame.points(p0) - origin, frame.points(p1) - origin
    curves.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
    curves.CreateCurveVertexCountsAttr(Vt.IntArray([2] * len(p0)))
    curves.CreateWidthsAttr(Vt.FloatArray([frame.length(BEAM_WIDTH_MM)]))
    curves.SetWidthsInterpolation(UsdGeom.Tokens.constant)
    if len(p0):
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        curves.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([lo, hi]).astype(np.float32)))
    colors = np.array([SPHERE_COLOR if s else FEATURE_COLOR for s in is_sphere],
                      dtype=np.float32).reshape(-1, 3)
    curves.CreateDisplayColorPrimvar(UsdGeom.Tokens.uniform).Set(Vt.Vec3fArray.FromNumpy(colors))
    # an attribute, not a primvar: DCC importers convert primvars and have no string type
    _set(curves.GetPrim(), "inspection:beamTargets", Sdf.ValueTypeNames.StringArray, Vt.StringArray(targets))
    return curves


def _author_station(program: Program, stage: Any, path: Any, st: Station, frame: _Frame) -> None:
    from pxr import Gf, Sdf, UsdGeom, Vt

    T = Sdf.ValueTypeNames
    xf = UsdGeom.Xform.Define(stage, path)
    origin = frame.points(np.array(st.source_mm))[0]
    _place(xf.GetPrim(), origin)
    prim = xf.GetPrim()
    _set(prim, "inspection:station:index", T.Int, st.index)
    _set(prim, "inspection:station:configuration", T.Int, st.configuration)
    _set(prim, "inspection:station:zMm", T.Double, float(st.z_mm))
    _set(prim, "inspection:station:thetaDeg", T.Double, float(st.theta_deg))
    _set(prim, "inspection:station:sourceMm", T.Double3, Gf.Vec3d(*st.source_mm))
    _set(prim, "inspection:station:travelSeconds", T.Double, float(st.travel_s))
    _set(prim, "inspection:station:calibrationSeconds", T.Double, float(st.calibration_s))
    _set(prim, "inspection:station:measuringSeconds", T.Double, float(st.measuring_s))
    _set(prim, "inspection:station:spheresMeasured", T.StringArray,
         Vt.StringArray([s.sphere for s in st.spheres]))
    _set(prim, "inspection:station:commonSpheres", T.StringArray, Vt.StringArray(list(st.common_spheres)))
    _set(prim, "inspection:station:features", T.StringArray,
         Vt.StringArray([f.feature for f in st.features]))
    _set(prim, "inspection:station:registrationAreaMm2", T.Double, float(st.registration_area_mm2))
    _set(prim, "inspection:station:registrationDepth", T.Int, int(st.registration_depth))
    targets, beams, is_sphere = _station_beams(st)
    src = np.tile(np.asarray(st.source_mm, dtype=np.float64), (len(beams), 1))
    tgt = np.array([b.target_mm for b in beams], dtype=np.float64).reshape(-1, 3)
    _curves(stage, path.AppendChild("Beams"), src, tgt, targets, is_sphere, frame, origin)
    src_table = _to_table_frame(program, src[:1], st.theta_deg)
    table = _curves(stage, path.AppendChild("BeamsTable"), _to_table_frame(program, src, st.theta_deg),
                    _to_table_frame(program, tgt, st.theta_deg), targets, is_sphere, frame, origin)
    _marker_mesh(stage, path.AppendChild("Radar"), src_table, frame, origin, RADAR_MARKER_MM, RADAR_COLOR)
    measured = [b.target_mm for fm in st.features for b in fm.beams]
    if measured:
        feats = _marker_mesh(stage, path.AppendChild("Features"),
                             _to_table_frame(program, np.array(measured), st.theta_deg), frame, origin,
                             FEATURE_MARKER_MM, FEATURE_COLOR)
        _set(feats.GetPrim(), "inspection:features", T.StringArray,
             Vt.StringArray([fm.feature for fm in st.features]))
    _set(table.GetPrim(), "inspection:frame", T.String, "table")
    beams_prim = stage.GetPrimAtPath(path.AppendChild("Beams"))
    _set(beams_prim, "inspection:frame", T.String, "cell")
    # renderable (DCC importers and renderers bring render-purpose curves), but not drawn by a
    # viewer's default purposes: over the part at θ = 0 the real beams would seem to miss it
    UsdGeom.Imageable(beams_prim).CreatePurposeAttr(UsdGeom.Tokens.render)


_OCTAHEDRON = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]],
                       dtype=np.float64)
_OCTAHEDRON_FACES = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5],
                              [0, 3, 5]], dtype=np.int32)


def _marker_mesh(stage: Any, path: Any, centres_mm: FloatArray, frame: _Frame, origin: FloatArray,
                 half_mm: float, colour: tuple[float, float, float]) -> Any:
    """One Mesh of octahedra (half-size ``half_mm``) at ``centres_mm`` (cell frame): a marker every
    importer renders (points and curves without width are not)."""
    from pxr import UsdGeom, Vt

    c = frame.points(np.asarray(centres_mm, dtype=np.float64).reshape(-1, 3)) - origin
    h = frame.length(half_mm)
    pts = (c[:, None, :] + h * _OCTAHEDRON[None]).reshape(-1, 3)
    faces = (_OCTAHEDRON_FACES[None] + 6 * np.arange(len(c), dtype=np.int32)[:, None, None]).reshape(-1)
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray([3] * (8 * len(c))))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(faces))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([pts.min(axis=0), pts.max(axis=0)]).astype(
        np.float32)))
    mesh.CreateDisplayColorPrimvar(UsdGeom.Tokens.constant).Set(Vt.Vec3fArray.FromNumpy(
        np.array([colour], dtype=np.float32)))
    return mesh


def _feature_assignments(program: Program) -> dict[str, list[tuple[int, Any]]]:
    out: dict[str, list[tuple[int, Any]]] = {}
    for st in program.stations:
        for fm in st.features:
            out.setdefault(fm.feature, []).append((st.index, fm))
    return out


def _author_features(program: Program, stage: Any, plan_path: Any, found: Mapping[str, Any],
                     frame: _Frame) -> None:
    from pxr import Sdf, UsdGeom, Vt

    T = Sdf.ValueTypeNames
    measured = _feature_assignments(program)
    u95_scale = max((fm.u95_mm for st in program.stations for fm in st.features if math.isfinite(fm.u95_mm)),
                    default=0.0)
    unreached = {u.name: u.reason for u in program.unreached if u.what == "feature"}
    local = [f for f in program.features if f.name not in found]
    local_names = dict(zip((f.name for f in local), _unique_names(f.name for f in local), strict=True))
    if local:
        UsdGeom.Scope.Define(stage, plan_path.AppendChild("Features"))
    for f in program.features:
        if f.name in found:
            prim = stage.OverridePrim(found[f.name])
        else:
            pts = UsdGeom.Points.Define(stage, plan_path.AppendChild("Features").AppendChild(
                local_names[f.name]))
            p = frame.points(np.array(f.points_mm, dtype=np.float64))  # table frame: over the part
            pts.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(p.astype(np.float32)))
            pts.CreateWidthsAttr(Vt.FloatArray([frame.length(4 * BEAM_WIDTH_MM)]))
            pts.SetWidthsInterpolation(UsdGeom.Tokens.constant)
            pts.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(
                np.stack([p.min(axis=0), p.max(axis=0)]).astype(np.float32)))
            prim = pts.GetPrim()
            _set(prim, "inspection:plan:kind", T.String, f.kind)
            _author_what_it_is(prim, f, frame)
        entries = measured.get(f.name, [])
        first = entries[0][1] if entries else None
        b0 = first.beams[0] if first is not None and first.beams else None
        nan = math.nan
        _set(prim, "inspection:plan:featureName", T.String, f.name)
        _set(prim, "inspection:plan:station", T.Int, entries[0][0] if entries else 0)
        _set(prim, "inspection:plan:stations", T.IntArray, Vt.IntArray([i for i, _ in entries]))
        _set(prim, "inspection:plan:incidenceDeg", T.Double, first.incidence_deg if first else nan)
        _set(prim, "inspection:plan:quality", T.Double, first.quality if first else nan)
        _set(prim, "inspection:plan:azimuthDeg", T.Double, b0.azimuth_deg if b0 else nan)
        _set(prim, "inspection:plan:elevationDeg", T.Double, b0.elevation_deg if b0 else nan)
        _set(prim, "inspection:plan:rangeMm", T.Double, b0.range_mm if b0 else nan)
        beams = first.beams if first is not None else ()
        _set(prim, "inspection:plan:beamAzimuthsDeg", T.DoubleArray,
             Vt.DoubleArray([b.azimuth_deg for b in beams]))
        _set(prim, "inspection:plan:beamElevationsDeg", T.DoubleArray,
             Vt.DoubleArray([b.elevation_deg for b in beams]))
        _set(prim, "inspection:plan:unreached", T.String, unreached.get(f.name, ""))
        _author_accuracy(prim, first, u95_scale)


def _author_accuracy(prim: Any, fm: Any, u95_scale_mm: float) -> None:
    """The predicted accuracy on a feature prim: ``inspection:plan:u95Mm`` (the 95 % radius of
    the 3-D position error) / ``uK2WorstMm`` (k = 2 along the worst direction, 2·√λ_max) /
    ``normalU95Mrad`` / ``budgetMm`` (the bound on u95Mm), each attribute documented so, and
    ``primvars:displayColor``, the colour a viewer shows (lrplan.accuracy.uncertainty.u95_colour:
    against the budget, or a ramp to the largest u95)."""
    from lrplan.accuracy.uncertainty import u95_colour
    from pxr import Gf, Sdf, UsdGeom, Vt

    T = Sdf.ValueTypeNames
    nan = math.nan
    u95, budget = (fm.u95_mm, fm.budget_mm) if fm is not None else (nan, nan)
    docs = {"inspection:plan:u95Mm":
            "predicted 95 % radius of the 3-D position error, P(|e| <= u95) = 0.95 (mm)",
            "inspection:plan:uK2WorstMm":
            "predicted k = 2 uncertainty along the worst direction, 2 sqrt(lambda_max) "
            "(mm; not a 95 % radius)",
            "inspection:plan:normalU95Mrad": "predicted 95 % radius of the normal direction's error (mrad)",
            "inspection:plan:budgetMm": "the feature's budget, a bound on u95Mm (mm)"}
    values = {"inspection:plan:u95Mm": u95,
              "inspection:plan:uK2WorstMm": fm.u_k2_worst_mm if fm is not None else nan,
              "inspection:plan:normalU95Mrad": fm.normal_u95_mrad if fm is not None else nan,
              "inspection:plan:budgetMm": budget}
    for name, value in values.items():
        attr = prim.CreateAttribute(name, T.Double, custom=True)
        attr.Set(value)
        attr.SetDocumentation(docs[name])
    colour = u95_colour(u95, budget, u95_scale_mm)
    pv = UsdGeom.PrimvarsAPI(prim).CreatePrimvar("displayColor", T.Color3fArray, UsdGeom.Tokens.constant)
    pv.Set(Vt.Vec3fArray([Gf.Vec3f(*colour)]))


def _author_what_it_is(prim: Any, f: NominalFeature, frame: _Frame) -> None:
    """A plan-scope feature prim carries the feature's nominal and source as a cell prim
    would (LrInspectionFeatureAPI attributes), in the stage's world space like its points."""
    from pxr import Gf, Sdf, Vt

    T = Sdf.ValueTypeNames
    if f.nominal is not None:
        prim.CreateAttribute(FEATURE_NOMINAL_SHAPE, T.Token, custom=True,
                             variability=Sdf.VariabilityUniform).Set(f.nominal.shape)
        lin = frame.matrix[:3, :3]
        for key, value in f.nominal.fields:
            name, how = NOMINAL_ATTRIBUTES[key]
            if how == "flag":
                _set(prim, name, T.Bool, bool(value))
            elif how == "length":
                _set(prim, name, T.Double, frame.length(float(value)))  # type: ignore[arg-type]
            elif how == "angle":
                _set(prim, name, T.Double, float(value))  # type: ignore[arg-type]
            elif how == "points":
                _set(prim, name, T.Point3dArray, Vt.Vec3dArray.FromNumpy(
                    np.ascontiguousarray(frame.points(np.array(value, dtype=np.float64)))))
            elif how == "point":
                _set(prim, name, T.Point3d, Gf.Vec3d(*frame.points(np.array(value, dtype=np.float64))[0]))
            else:
                mapping = lin if how == "direction" else np.linalg.inv(lin).T  # row vectors
                v = np.asarray(value, dtype=np.float64) @ mapping
                _set(prim, name, T.Vector3d, Gf.Vec3d(*(v / np.linalg.norm(v)).tolist()))
    if f.source.file or f.source.id or f.source.format:
        _set(prim, FEATURE_SOURCE_FILE, T.String, f.source.file)
        _set(prim, FEATURE_SOURCE_ID, T.String, f.source.id)
        _set(prim, FEATURE_SOURCE_FORMAT, T.String, f.source.format)


def _author_spheres(program: Program, stage: Any, plan_path: Any, found: Mapping[str, Any],
                    frame: _Frame) -> None:
    from pxr import Gf, Sdf, UsdGeom, Vt

    T = Sdf.ValueTypeNames
    unreached = {u.name: u.reason for u in program.unreached if u.what == "sphere"}
    local = [s for s in program.spheres if s.name not in found]
    local_names = dict(zip((s.name for s in local), _unique_names(s.name for s in local), strict=True))
    if local:
        UsdGeom.Scope.Define(stage, plan_path.AppendChild("Spheres"))
    for s in program.spheres:
        if s.name in found:
            prim = stage.OverridePrim(found[s.name])
        else:
            sph = UsdGeom.Sphere.Define(stage, plan_path.AppendChild("Spheres").AppendChild(
                local_names[s.name]))
            r = frame.length(s.radius_mm)
            sph.CreateRadiusAttr(r)
            sph.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(-r, -r, -r), Gf.Vec3f(r, r, r)]))
            prim = sph.GetPrim()
            _place(prim, frame.points(np.array(s.center_mm))[0])
        at = [st.index for st in program.stations for m in st.spheres if m.sphere == s.name]
        common = [st.index for st in program.stations for m in st.spheres
                  if m.sphere == s.name and m.common]
        _set(prim, "inspection:plan:sphereName", T.String, s.name)
        _set(prim, "inspection:plan:stations", T.IntArray, Vt.IntArray(at))
        _set(prim, "inspection:plan:commonAt", T.IntArray, Vt.IntArray(common))
        _set(prim, "inspection:plan:unreached", T.String, unreached.get(s.name, ""))
