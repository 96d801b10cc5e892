"""The lrInspect USD schema: its names, its registration, the cell prim and the stage units.

The one home of everything the USD importer (:mod:`lrplan.importers.usd`) and the USD
writers (:mod:`lrplan.exporters.usd`, :mod:`lrplan.exporters.usdcell`) share about the
schema, so that reader and writers cannot drift apart.

The schema files live in ``lrplan/schemas/usd`` (plugInfo.json, generatedSchema.usda).
USD reads plugin schemas once, when the schema registry is first used, so
:func:`register` must run before the host opens its first stage; ``import lrplan`` does
it. A host may instead point ``PXR_PLUGINPATH_NAME`` at :func:`schema_dir`. Without the
schema, stages carrying the same ``inspection:`` attributes still import (read by name).

Units (:func:`resolve_units`): lrplan plans in the units the author meant, never in
USD's fallbacks. The cell prim may declare them (``inspection:metersPerUnit``,
``inspection:upAxis``); otherwise the stage's root layer must author ``metersPerUnit``
and ``upAxis`` and every other layer of the stage that authors them must agree.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from ..errors import FormatError

logger = logging.getLogger(__name__)

PLUGIN_NAME = "lrInspect"
FEATURE_API = "LrInspectionFeatureAPI"
SPHERE_API = "LrToolingSphereAPI"
CELL_API = "LrInspectionCellAPI"
API_SCHEMAS = (FEATURE_API, SPHERE_API, CELL_API)

#: the cell prim's relationship to the prim under which geometry rotates
TURNTABLE_REL = "inspection:turntable"
#: the units the cell prim declares (win over the stage metadata, see resolve_units)
CELL_METERS_PER_UNIT = "inspection:metersPerUnit"
CELL_UP_AXIS = "inspection:upAxis"
#: double-precision copy of a mesh's points (points is float32 by the UsdGeom schema)
MESH_POINTS_DOUBLE = "inspection:meshPoints"
#: feature attributes (LrInspectionFeatureAPI)
FEATURE_NAME = "inspection:name"
FEATURE_TYPE = "inspection:type"
FEATURE_POINTS = "inspection:points"
FEATURE_NORMALS = "inspection:normals"
FEATURE_MAX_INCIDENCE = "inspection:maxIncidenceDeg"
#: what the feature is: its nominal shape and, per field of that shape's
#: lrplan.model.cell nominal, an attribute and how it maps into the cell frame: "point" (stage
#: units, local space), "normal" (inverse transpose), "direction", "points" (point3d[]),
#: "length" (stage units), "angle" (degrees, as is), "flag" (bool)
FEATURE_NOMINAL_SHAPE = "inspection:nominal:shape"
NOMINAL_ATTRIBUTES: dict[str, tuple[str, str]] = {
    "position_mm": ("inspection:nominal:position", "point"),
    "normal": ("inspection:nominal:normal", "normal"),
    "edge_normal": ("inspection:nominal:edgeNormal", "normal"),
    "centre_mm": ("inspection:nominal:centre", "point"),
    "axis": ("inspection:nominal:axis", "direction"),
    "axis_point_mm": ("inspection:nominal:axisPoint", "point"),
    "direction": ("inspection:nominal:direction", "direction"),
    "length_direction": ("inspection:nominal:lengthDirection", "direction"),
    "point_mm": ("inspection:nominal:point", "point"),
    "start_mm": ("inspection:nominal:start", "point"),
    "arc_start": ("inspection:nominal:arcStart", "direction"),
    "arc_deg": ("inspection:nominal:arcDeg", "angle"),
    "extent_mm": ("inspection:nominal:extent", "points"),
    "diameter_mm": ("inspection:nominal:diameter", "length"),
    "width_mm": ("inspection:nominal:width", "length"),
    "length_mm": ("inspection:nominal:length", "length"),
    "internal": ("inspection:nominal:internal", "flag"),
}
#: where the feature came from (QIF id, USD prim path, CSV/YAML name); unauthored: this prim
FEATURE_SOURCE_FILE = "inspection:source:file"
FEATURE_SOURCE_ID = "inspection:source:id"
FEATURE_SOURCE_FORMAT = "inspection:source:format"
FEATURE_DERIVED = "inspection:derived"  # lrplan derived the points from the nominal (bool)
#: a feature's own accuracy budget: U95 in stage units
FEATURE_BUDGET = "inspection:budget:maxUncertainty"
#: the cell prim's settings (turntable, track, sensor, sampling, visibility, instrument, budget):
#: their attribute names are in the settings table, lrplan.model.settings.SETTINGS
#: attributes that mark a feature prim when the schema is not applied
FEATURE_MARKERS = (FEATURE_POINTS, FEATURE_NORMALS, FEATURE_MAX_INCIDENCE)
#: tooling sphere name (LrToolingSphereAPI)
SPHERE_NAME = "inspection:sphereName"
#: the scope lrplan.exporters.usd writes the plan into (not part of the cell)
PLAN_SCOPE = "InspectionPlan"
#: file names USD opens as stages
USD_EXTENSIONS = (".usd", ".usda", ".usdc", ".usdz")
#: the ones lrplan writes (a .usdz package is read only)
USD_WRITABLE_EXTENSIONS = (".usda", ".usdc", ".usd")

_registered: bool | None = None


def schema_dir() -> Path:
    """Folder holding plugInfo.json and generatedSchema.usda."""
    return Path(str(resources.files("lrplan.schemas").joinpath("usd")))


def register() -> bool:
    """Register the schema plugin with USD (idempotent); return whether it is usable.

    Returns False when the files are missing, or USD's schema registry was already built
    without the plugin (a stage was opened before ``import lrplan``).
    """
    global _registered
    if _registered is not None:
        return _registered
    from pxr import Plug

    folder = schema_dir()
    if not (folder / "plugInfo.json").is_file():
        logger.warning("USD schema files missing in %s; USD stages are read by attribute name", folder)
        _registered = False
        return False
    reg = Plug.Registry()
    if reg.GetPluginWithName(PLUGIN_NAME) is None:  # not already found via PXR_PLUGINPATH_NAME
        reg.RegisterPlugins(str(folder))
    _registered = schema_available()
    if not _registered:
        logger.warning(
            "the lrInspect USD schema could not be registered (was a Usd.Stage opened before "
            "'import lrplan'?); stages are still read by attribute name, set "
            "PXR_PLUGINPATH_NAME=%s before starting the host to get the schema", folder)
    return _registered


def schema_available() -> bool:
    """True when USD knows the lrInspect API schemas (``prim.ApplyAPI`` works)."""
    from pxr import Plug, Usd

    if Plug.Registry().GetPluginWithName(PLUGIN_NAME) is None:
        return False
    sr = Usd.SchemaRegistry()
    return all(sr.FindAppliedAPIPrimDefinition(name) is not None for name in API_SCHEMAS)


# ---------------------------------------------------------------- prims


def applied_schemas(prim: Any) -> list[str]:
    """The API schemas applied to ``prim``, registered or not.

    ``prim.GetAppliedSchemas()`` drops schemas USD does not know (the plugin not
    registered); the prim type info keeps them.
    """
    return [str(t) for t in prim.GetPrimTypeInfo().GetAppliedAPISchemas()]


def has_authored(prim: Any, name: str) -> bool:
    attr = prim.GetAttribute(name)
    return bool(attr) and bool(attr.HasAuthoredValue())


def is_cell_prim(prim: Any) -> bool:
    """The prim carries LrInspectionCellAPI or an authored turntable relationship."""
    if CELL_API in applied_schemas(prim):
        return True
    rel = prim.GetRelationship(TURNTABLE_REL)
    return bool(rel) and bool(rel.HasAuthoredTargets())


def is_feature_prim(prim: Any) -> bool:
    return FEATURE_API in applied_schemas(prim) or prim.HasAttribute(FEATURE_POINTS)


def stage_prims(stage: Any, *, instance_proxies: bool = True) -> Iterator[Any]:
    """All prims of the stage except the subtree of a written plan (beams and markers)."""
    from pxr import Usd

    predicate = Usd.PrimDefaultPredicate
    if instance_proxies:
        predicate = Usd.TraverseInstanceProxies(predicate)
    it = iter(Usd.PrimRange(stage.GetPseudoRoot(), predicate))
    for prim in it:
        if prim.GetName() == PLAN_SCOPE and prim.GetTypeName() == "Scope":
            it.PruneChildren()
            continue
        yield prim


def find_cell_prim(stage: Any, where: str) -> Any | None:
    """The cell prim: the default prim if it is one, else the only prim that is; None if none.

    Several cell prims are a FormatError (``where`` names the stage).
    """
    default = stage.GetDefaultPrim()
    if default and is_cell_prim(default):
        return default
    found = [p for p in stage_prims(stage) if is_cell_prim(p)]
    if len(found) > 1:
        raise FormatError(f"several prims carry {CELL_API}: "
                          f"{', '.join(str(p.GetPath()) for p in found[:5])}",
                          where=where, hint="keep it on the cell's root prim only")
    return found[0] if found else None


# ---------------------------------------------------------------- units


@dataclass(frozen=True)
class StageUnits:
    """The units a cell stage's numbers are in: metres per stage unit and the up axis."""

    meters_per_unit: float
    up_axis: str  # "Y" or "Z"

    def __post_init__(self) -> None:
        if not (isinstance(self.meters_per_unit, int | float) and not isinstance(self.meters_per_unit, bool)
                and math.isfinite(self.meters_per_unit) and self.meters_per_unit > 0):
            raise FormatError(f"metersPerUnit must be a positive number, got {self.meters_per_unit!r}",
                              hint="e.g. 0.001 for millimetres, 1 for metres")
        if self.up_axis not in ("Y", "Z"):
            raise FormatError(f"upAxis must be 'Y' or 'Z', got {self.up_axis!r}")

    @property
    def mm_per_unit(self) -> float:
        return self.meters_per_unit * 1000.0


#: lrplan's own units (mm, Z up): what its writers author
MILLIMETRES_Z_UP = StageUnits(0.001, "Z")

_KEYS = {"metersPerUnit": CELL_METERS_PER_UNIT, "upAxis": CELL_UP_AXIS}


def same_units(a: Any, b: Any, key: str = "metersPerUnit") -> bool:
    """Equal stage metadata: metersPerUnit within USD's relative tolerance
    (``UsdGeom.LinearUnitsAre``: a float32 0.0010000000474974513 is millimetres), else exactly."""
    if key != "metersPerUnit" or isinstance(a, bool) or isinstance(b, bool):
        return bool(a == b)
    if not (isinstance(a, int | float) and isinstance(b, int | float)):
        return bool(a == b)
    from pxr import UsdGeom

    return bool(UsdGeom.LinearUnitsAre(float(a), float(b)))


def named_length_unit(meters_per_unit: float) -> float:
    """The UsdGeom.LinearUnits value ``meters_per_unit`` is (within USD's tolerance), else itself:
    a DCC's float32 millimetres (0.0010000000474974513) plan as exactly 0.001."""
    from pxr import UsdGeom

    for name in ("millimeters", "centimeters", "meters", "inches", "feet", "decimeters", "micrometers",
                 "kilometers", "yards"):
        unit = float(getattr(UsdGeom.LinearUnits, name))
        if unit != meters_per_unit and UsdGeom.LinearUnitsAre(meters_per_unit, unit):
            logger.info("metersPerUnit %r taken as %s (%r)", meters_per_unit, name, unit)
            return unit
    return meters_per_unit


def _layer_name(layer: Any) -> str:
    return str(layer.realPath or layer.identifier)


def _authored_by_layers(stage: Any, key: str) -> list[tuple[str, Any]]:
    """(layer, value) for every layer used by the stage that authors ``key``, the root first."""
    root, session = stage.GetRootLayer(), stage.GetSessionLayer()
    out: list[tuple[str, Any]] = []
    for layer in [session, root, *(x for x in stage.GetUsedLayers() if x not in (root, session))]:
        if layer is not None and layer.pseudoRoot.HasInfo(key):
            out.append((_layer_name(layer), layer.pseudoRoot.GetInfo(key)))
    return out


def _declared(cell_prim: Any | None, key: str, where: str) -> Any | None:
    if cell_prim is None or not has_authored(cell_prim, _KEYS[key]):
        return None
    value = cell_prim.GetAttribute(_KEYS[key]).Get()
    what = f"{where}: {cell_prim.GetPath()}.{_KEYS[key]}"
    if key == "metersPerUnit":
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise FormatError(f"must be a double, got {value!r}", where=what)
        return float(value)
    if not isinstance(value, str):
        raise FormatError(f"must be a token 'Y' or 'Z', got {value!r}", where=what)
    return str(value)


def _fix_hint(key: str, value: Any) -> str:
    shown = repr(value) if isinstance(value, str) else f"{value:g}"
    return (f"author {key} = {shown} on the root layer (UsdGeom.SetStage"
            f"{'MetersPerUnit' if key == 'metersPerUnit' else 'UpAxis'}), or declare "
            f"{_KEYS[key]} on the cell prim, or give the units explicitly (lrplan.plan_stage(units=...), "
            f"a YAML mesh entry's units:)")


def _resolve_one(stage: Any, cell_prim: Any | None, key: str, where: str) -> Any:
    declared = _declared(cell_prim, key, where)
    authored = _authored_by_layers(stage, key)
    root = _layer_name(stage.GetRootLayer())
    if declared is not None:
        others = [(layer, v) for layer, v in authored if not same_units(v, declared, key)]
        if others:
            logger.info("%s: the cell prim declares %s = %r; %s say otherwise (ignored)", where,
                        _KEYS[key], declared, ", ".join(f"{layer} ({v!r})" for layer, v in others[:3]))
        return declared
    if any(not same_units(v, authored[0][1], key) for _, v in authored[1:]):
        said = "; ".join(f"{layer} says {key} = {v!r}" for layer, v in authored[:4])
        raise FormatError(f"the layers of this stage disagree on {key}: {said}", where=where,
                          hint=_fix_hint(key, authored[-1][1]))
    if not authored:
        raise FormatError(f"no layer authors {key} and the cell prim declares no {_KEYS[key]}: "
                          f"lrplan does not guess units (USD would assume "
                          f"{'0.01, centimetres' if key == 'metersPerUnit' else 'Y up'})",
                          where=where, hint=_fix_hint(key, 0.001 if key == "metersPerUnit" else "Z"))
    own = [x for x in (stage.GetRootLayer(), stage.GetSessionLayer()) if x is not None]
    if not any(x.pseudoRoot.HasInfo(key) for x in own):
        layer, value = authored[0]
        raise FormatError(f"the root layer {root} authors no {key}, so USD uses its fallback for the "
                          f"whole stage, while {layer} says {key} = {value!r}", where=where,
                          hint=_fix_hint(key, value))
    return authored[0][1]


def resolve_units(stage: Any, cell_prim: Any | None, where: str, *,
                  override: StageUnits | None = None, meters_per_unit: float | None = None) -> StageUnits:
    """The units of a cell stage, or a FormatError saying which layer says what.

    In order: ``override`` (the caller knows); the cell prim's declared
    ``inspection:metersPerUnit`` / ``inspection:upAxis``; the stage metadata when the
    root layer authors it and no other layer (sublayer, reference, payload) disagrees.
    Anything else (unauthored on the root layer, layers that disagree) is an error:
    USD's fallbacks (cm, Y up) are never taken for the author's intent. metersPerUnit values
    agree within USD's relative tolerance (:func:`same_units`), and a value that is a named
    unit within it is that unit (:func:`named_length_unit`: float32 millimetres are 0.001).
    ``meters_per_unit`` overrides the length unit only (the up axis is resolved).
    """
    if override is not None:
        if not isinstance(override, StageUnits):
            raise FormatError(f"units must be a lrplan.StageUnits, got {type(override).__name__}",
                              where=where, hint="e.g. lrplan.StageUnits(meters_per_unit=0.001, up_axis='Z')")
        return override
    mpu = meters_per_unit if meters_per_unit is not None else _resolve_one(
        stage, cell_prim, "metersPerUnit", where)
    if isinstance(mpu, int | float) and not isinstance(mpu, bool) and math.isfinite(mpu) and mpu > 0:
        mpu = named_length_unit(float(mpu))
    up = _resolve_one(stage, cell_prim, "upAxis", where)
    try:
        return StageUnits(float(mpu), str(up))
    except FormatError as exc:
        raise FormatError(str(exc), where=where) from None


# ---------------------------------------------------------------- the files a stage reads


def source_files(stage: Any) -> list[str]:
    """Every file the stage reads: root layer, sublayers, references and payloads (absolute)."""
    out = []
    for layer in stage.GetUsedLayers():
        if layer.realPath and not layer.anonymous:
            out.append(str(Path(layer.realPath).resolve()))
    return sorted(set(out))


def composition_problems(stage: Any) -> list[str]:
    """Sublayers, references and payloads that could not be read (missing, remote, cyclic).

    Sites under a written plan scope are left out: they are not part of the cell.
    """
    problems = []
    for err in stage.GetCompositionErrors():
        kind = type(err).__name__.removeprefix("Error")
        site = str(getattr(err, "rootSite", ""))
        prim_path = site.rsplit("<", 1)[-1].rstrip(">") if "<" in site else ""
        if f"/{PLAN_SCOPE}" in prim_path:
            continue
        if kind in ("InvalidSublayerPath", "SublayerCycle"):
            problems.extend(_sublayer_problems(stage) or [f"a sublayer problem ({kind})"])
        elif kind in ("InvalidAssetPath", "MutedAssetPath", "InvalidExternalTargetPath"):
            problems.append(f"{prim_path}: {_arc_description(stage, prim_path)}")
        else:
            problems.append(f"{prim_path or '/'}: composition error {kind}")
    return sorted(set(problems))


def _sublayer_problems(stage: Any) -> list[str]:

    problems: list[str] = []

    def walk(layer: Any, chain: tuple[str, ...]) -> None:
        for sub in layer.subLayerPaths:
            shown = f"sublayer @{sub}@ of {_layer_name(layer)}"
            if "://" in sub:
                problems.append(f"{shown} is remote (lrplan reads local files only)")
                continue
            path = layer.ComputeAbsolutePath(sub)
            if path in chain:
                problems.append(f"{shown} is a cycle (it leads back to a layer above it)")
                continue
            found = _try_open(path)
            if found is None:
                problems.append(f"{shown} is missing or unreadable ({path})")
            else:
                walk(found, (*chain, path))

    root = stage.GetRootLayer()
    walk(root, (str(root.realPath or root.identifier),))
    return problems


def _try_open(path: str) -> Any | None:
    """The layer at ``path``, or None when it is missing or USD cannot parse it."""
    from pxr import Sdf, Tf

    if not Path(path).is_file():
        return None
    try:
        return Sdf.Layer.FindOrOpen(path)
    except (Tf.ErrorException, UnicodeDecodeError):
        return None


def _arc_description(stage: Any, prim_path: str) -> str:
    """Which reference/payload assets of the prim cannot be opened."""

    prim = stage.GetPrimAtPath(prim_path) if prim_path else None
    bad: list[str] = []
    for spec in (prim.GetPrimStack() if prim else []):
        items: Iterable[Any] = [*spec.referenceList.GetAddedOrExplicitItems(),
                                *spec.payloadList.GetAddedOrExplicitItems()]
        for item in items:
            asset = str(item.assetPath)
            if not asset:
                continue
            path = spec.layer.ComputeAbsolutePath(asset)
            if "://" in asset or _try_open(path) is None:
                bad.append(f"@{asset}@")
    return (f"references or payloads {', '.join(sorted(set(bad)))} cannot be opened" if bad
            else "a reference or payload cannot be opened")


def check_composition(stage: Any, where: str) -> None:
    """FormatError when a sublayer, reference or payload is missing, remote or cyclic."""
    problems = composition_problems(stage)
    if problems:
        more = f" and {len(problems) - 4} more" if len(problems) > 4 else ""
        raise FormatError("the stage cannot be composed completely, so the cell's prims or units may "
                          "be missing: " + "; ".join(problems[:4]) + more, where=where,
                          hint="fix or remove those layer paths (relative paths are relative to the "
                               "layer that names them)")
