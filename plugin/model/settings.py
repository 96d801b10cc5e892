"""Every cell setting in one table: its field, YAML key, USD attribute, unit, default and doc.

One row a setting (:data:`SETTINGS`). A row names the dataclass field that holds it
(``group`` is the :class:`~lrplan.model.cell.Cell` attribute holding the dataclass, ""
for the cell itself; the default is that field's default, written once, there), the key
in a YAML cell file (dots between levels; ``[0]``/``[1]`` for the ends of a
``[minimum, maximum]`` pair), the attribute on the USD cell prim (LrInspectionCellAPI),
the kind of unit (:data:`UNITS`: how the number is scaled by a file's units and typed in
each format), the doc line, and the JSON Schema limits.

From the table come the settings parts of ``schemas/cell.schema.json``, the cell API's
settings in ``schemas/usd/schema.usda`` and, through USD's own usdGenSchema,
``schemas/usd/generatedSchema.usda`` and ``plugInfo.json``::

    python -m lrplan.model.settings --write-schemas   # after adding or changing a row
    python -m lrplan.model.settings --check           # exit 1 when a file differs

The YAML and USD readers and writers read and write the settings from the table
(lrplan.importers.yaml_cell, lrplan.importers.usd, lrplan.exporters.usdcell; the YAML
``accuracy`` block through :func:`lrplan.model.instrument.accuracy_from_mapping`, over the
same dataclass fields), and tests/test_settings.py checks each of them key by key.

A new setting is written in two places, then generated: its dataclass field (with its
default) and one row here; then ``--write-schemas``. A value with limits checks them
where the cell is validated (:func:`lrplan.model.cell.validate_cell`, and for the
instrument figures the limits' one home, :data:`lrplan.model.instrument.INSTRUMENT_LIMITS`,
which their rows take); the YAML file's limits come from the row, and tests/test_settings.py
checks the accuracy checks enforce them.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
import subprocess
import sys
import tempfile
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .cell import Cell, Sampling, Sensor, Track, Turntable, VisibilityOptions
from .instrument import INSTRUMENT_CHOICES, INSTRUMENT_LIMITS, Budget, Instrument, Registration


@dataclass(frozen=True)
class Unit:
    """How a kind of value is written: USD type, JSON Schema type, and whether a file's
    length unit scales it (YAML ``units``, USD stage units)."""

    usd_type: str
    json: Mapping[str, Any]
    scaled: bool
    text: str          # the unit as a person reads it ("" when none)
    symbol: str = ""   # after a default value: "mm", "deg", "um"


UNITS: dict[str, Unit] = {
    "length": Unit("double", {"type": "number"}, True, "mm", "mm"),
    "speed": Unit("double", {"type": "number"}, True, "mm/s", "mm/s"),
    "point": Unit("point3d", {"$ref": "#/$defs/vec3"}, True, "mm", "mm"),
    "offset": Unit("vector3d", {"$ref": "#/$defs/vec3"}, True, "mm", "mm"),
    "direction": Unit("vector3d", {"$ref": "#/$defs/direction"}, False, ""),
    "frame": Unit("matrix3d", {"type": "array", "minItems": 3, "maxItems": 3, "items": {
        "type": "array", "minItems": 3, "maxItems": 3, "items": {"type": "number"}}}, False, ""),
    "angle": Unit("double", {"type": "number"}, False, "degrees", "deg"),
    "angular_speed": Unit("double", {"type": "number"}, False, "degrees per second", "deg/s"),
    "time": Unit("double", {"type": "number"}, False, "seconds", "s"),
    "count": Unit("int", {"type": "integer"}, False, ""),
    "flag": Unit("bool", {"type": "boolean"}, False, ""),
    "number": Unit("double", {"type": "number"}, False, ""),
    "um": Unit("double", {"type": "number"}, False, "micrometres whatever the length unit", "um"),
    "um_per_m": Unit("double", {"type": "number"}, False, "micrometres per metre whatever the length unit",
                     "um/m"),
    "urad": Unit("double", {"type": "number"}, False, "microradians", "urad"),
    "text": Unit("string", {"type": "string"}, False, ""),   # one of the row's ``enum`` limit
}

#: the dataclass behind each group (the Cell attribute holding it)
GROUPS: dict[str, type] = {
    "": Cell, "turntable": Turntable, "track": Track, "sensor": Sensor, "sampling": Sampling,
    "visibility": VisibilityOptions, "instrument": Instrument, "budget": Budget,
    "registration": Registration,
}


@dataclass(frozen=True)
class Setting:
    group: str
    field: str
    yaml: str
    usd: str
    unit: str
    doc: str
    limits: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def default(self) -> Any:
        """The dataclass field's default (None: optional, unset)."""
        f = {x.name: x for x in dataclasses.fields(GROUPS[self.group])}[self.field]
        if f.default is not dataclasses.MISSING:
            return f.default
        assert f.default_factory is not dataclasses.MISSING, self
        return f.default_factory()

    @property
    def yaml_path(self) -> tuple[str, ...]:
        """The YAML keys down to the value (without the pair index)."""
        return tuple(self.yaml.split("[")[0].split("."))

    @property
    def pair_index(self) -> int | None:
        """0 or 1 for an end of a ``[minimum, maximum]`` pair, else None."""
        m = re.search(r"\[(\d)\]$", self.yaml)
        return int(m.group(1)) if m else None

    def value(self, cell: Cell) -> Any:
        """The setting's value in ``cell`` (mm, degrees, seconds)."""
        return getattr(getattr(cell, self.group) if self.group else cell, self.field)


def _s(group: str, name: str, yaml: str, usd: str, unit: str, doc: str, **limits: Any) -> Setting:
    return Setting(group, name, yaml, f"inspection:{usd}", unit, doc, limits)


# ---------------------------------------------------------------------------------------
# The table. Keep one row a setting, grouped as the YAML file groups them; add a row
# beside its group's rows (a new group: a GROUPS entry too).
SETTINGS: tuple[Setting, ...] = (
    _s("turntable", "axis_point_mm", "turntable.axis_point_mm", "turntable:axisPoint", "point",
       "A point on the table axis"),
    _s("turntable", "axis_direction", "turntable.axis_direction", "turntable:axisDirection", "direction",
       "Table axis direction; theta is counter-clockwise about it (right-hand rule)"),
    _s("turntable", "theta_min_deg", "turntable.theta_range_deg[0]", "turntable:thetaMinDeg", "angle",
       "Lowest table angle"),
    _s("turntable", "theta_max_deg", "turntable.theta_range_deg[1]", "turntable:thetaMaxDeg", "angle",
       "Highest table angle"),
    _s("turntable", "continuous", "turntable.continuous", "turntable:continuous", "flag",
       "True when the table may turn the shorter way round"),
    _s("turntable", "speed_deg_s", "turntable.speed_deg_s", "turntable:speedDegPerS", "angular_speed",
       "Table speed", exclusiveMinimum=0),
    _s("track", "origin_mm", "track.origin_mm", "track:origin", "point", "Carriage point at z = 0"),
    _s("track", "direction", "track.direction", "track:direction", "direction",
       "Direction of the vertical track"),
    _s("track", "z_min_mm", "track.z_range_mm[0]", "track:zMin", "length", "Lowest carriage position"),
    _s("track", "z_max_mm", "track.z_range_mm[1]", "track:zMax", "length", "Highest carriage position"),
    _s("track", "speed_mm_s", "track.speed_mm_s", "track:speed", "speed", "Track speed", exclusiveMinimum=0),
    _s("sensor", "offset_mm", "sensor.offset_mm", "sensor:offset", "offset",
       "Beam source relative to the carriage point"),
    _s("sensor", "range_min_mm", "sensor.range_mm[0]", "sensor:rangeMin", "length",
       "Minimum measuring range"),
    _s("sensor", "range_max_mm", "sensor.range_mm[1]", "sensor:rangeMax", "length",
       "Maximum measuring range"),
    _s("sensor", "azimuth_min_deg", "sensor.azimuth_deg[0]", "sensor:azimuthMinDeg", "angle",
       "Lowest head azimuth"),
    _s("sensor", "azimuth_max_deg", "sensor.azimuth_deg[1]", "sensor:azimuthMaxDeg", "angle",
       "Highest head azimuth"),
    _s("sensor", "elevation_min_deg", "sensor.elevation_deg[0]", "sensor:elevationMinDeg", "angle",
       "Lowest head elevation"),
    _s("sensor", "elevation_max_deg", "sensor.elevation_deg[1]", "sensor:elevationMaxDeg", "angle",
       "Highest head elevation"),
    _s("sensor", "time_per_sphere_s", "sensor.time_per_sphere_s", "sensor:timePerSphereS", "time",
       "Time to measure one tooling sphere", minimum=0),
    _s("sensor", "time_per_point_s", "sensor.time_per_point_s", "sensor:timePerPointS", "time",
       "Time to measure one feature point", minimum=0),
    _s("sensor", "frame", "sensor.frame", "sensor:frame", "frame",
       "Sensor frame: rows are the sensor x, y, z axes in the cell frame (orthonormal)"),
    _s("", "n_s", "n_s", "registrationSphereCount", "count",
       "N_s: spheres a station must share with those measured before (3-sphere rule)", minimum=1,
       maximum=1000),
    _s("", "home_z_mm", "home.z_mm", "home:z", "length", "Home carriage position"),
    _s("", "home_theta_deg", "home.theta_deg", "home:thetaDeg", "angle", "Home table angle"),
    _s("sampling", "z_step_mm", "sampling.z_step_mm", "sampling:zStep", "length", "Sampling step of z",
       exclusiveMinimum=0),
    _s("sampling", "theta_step_deg", "sampling.theta_step_deg", "sampling:thetaStepDeg", "angle",
       "Sampling step of theta", exclusiveMinimum=0),
    _s("sampling", "n_z", "sampling.n_z", "sampling:zCount", "count",
       "Number of z samples; wins over the z step", minimum=1, maximum=100000),
    _s("sampling", "n_theta", "sampling.n_theta", "sampling:thetaCount", "count",
       "Number of theta samples; wins over the theta step", minimum=1, maximum=100000),
    _s("sampling", "adaptive", "sampling.adaptive", "sampling:adaptive", "flag",
       "Adaptive sampling: the step (or count) grid is the coarse start, refined where coverage "
       "changes down to the finest steps"),
    _s("sampling", "finest_z_mm", "sampling.finest_z_mm", "sampling:finestZ", "length",
       "Finest z step of adaptive sampling", exclusiveMinimum=0),
    _s("sampling", "finest_theta_deg", "sampling.finest_theta_deg", "sampling:finestThetaDeg", "angle",
       "Finest theta step of adaptive sampling", exclusiveMinimum=0),
    _s("visibility", "target_tolerance_mm", "visibility.target_tolerance_mm", "visibility:targetTolerance",
       "length", "A hit this close to the target end of a ray is the target's own surface", minimum=0),
    _s("visibility", "sphere_rays", "visibility.sphere_rays", "visibility:sphereRays", "count",
       "Extra rays to points on a tooling sphere's visible hemisphere", minimum=0, maximum=1000),
    _s("visibility", "sphere_ray_angle_deg", "visibility.sphere_ray_angle_deg",
       "visibility:sphereRayAngleDeg", "angle",
       "Angle at the sphere centre from the near pole to the extra ray targets", minimum=0,
       exclusiveMaximum=90),
    _s("visibility", "robust", "visibility.robust", "visibility:robust", "flag",
       "Also test jittered rays around each nominal ray"),
    _s("visibility", "robust_rays", "visibility.robust_rays", "visibility:robustRays", "count",
       "Number of jittered rays", minimum=1, maximum=1000),
    _s("visibility", "robust_radius_mm", "visibility.robust_radius_mm", "visibility:robustRadius", "length",
       "Jitter radius at the target", minimum=0),
    _s("visibility", "points_on_part", "visibility.points_on_part", "visibility:pointsOnPart", "flag",
       "A given target off the part is an error; false only warns (synthetic cells)"),
    _s("instrument", "distance_mpe_um", "accuracy.instrument.distance_mpe_um", "instrument:distanceMpeUm",
       "um", "Laser-radar datasheet: the constant term A of the distance MPE A + B*L (ISO 10360-10 form)",
       **INSTRUMENT_LIMITS["distance_mpe_um"]),
    _s("instrument", "distance_mpe_um_per_m", "accuracy.instrument.distance_mpe_um_per_m",
       "instrument:distanceMpeUmPerM", "um_per_m", "The term B of the distance MPE, per metre of range",
       **INSTRUMENT_LIMITS["distance_mpe_um_per_m"]),
    _s("instrument", "transverse_mpe_um", "accuracy.instrument.transverse_mpe_um",
       "instrument:transverseMpeUm", "um", "The constant term of the transverse MPE (across the beam)",
       **INSTRUMENT_LIMITS["transverse_mpe_um"]),
    _s("instrument", "transverse_mpe_um_per_m", "accuracy.instrument.transverse_mpe_um_per_m",
       "instrument:transverseMpeUmPerM", "um_per_m", "The transverse MPE per metre of range",
       **INSTRUMENT_LIMITS["transverse_mpe_um_per_m"]),
    _s("instrument", "mpe_rule", "accuracy.instrument.mpe_rule", "instrument:mpeRule", "text",
       "MPE to standard uncertainty: rectangular (sigma = MPE/sqrt 3, GUM 4.3.7) or normal_k2 "
       "(sigma = MPE/2)",
       enum=list(INSTRUMENT_CHOICES["mpe_rule"])),
    _s("instrument", "range_um", "accuracy.instrument.range_um", "instrument:rangeUm", "um",
       "Range standard uncertainty (1 sigma), constant term; replaces the one from the distance MPE",
       **INSTRUMENT_LIMITS["range_um"]),
    _s("instrument", "range_um_per_m", "accuracy.instrument.range_um_per_m", "instrument:rangeUmPerM",
       "um_per_m", "Range standard uncertainty per metre of range; replaces the one from the distance MPE",
       **INSTRUMENT_LIMITS["range_um_per_m"]),
    _s("instrument", "transverse_um", "accuracy.instrument.transverse_um", "instrument:transverseUm", "um",
       "Transverse standard uncertainty, constant term (each direction); replaces the MPE's",
       **INSTRUMENT_LIMITS["transverse_um"]),
    _s("instrument", "azimuth_urad", "accuracy.instrument.azimuth_urad", "instrument:azimuthUrad", "urad",
       "Standard uncertainty of the head's azimuth angle; replaces the transverse per-metre term along "
       "azimuth", **INSTRUMENT_LIMITS["azimuth_urad"]),
    _s("instrument", "elevation_urad", "accuracy.instrument.elevation_urad", "instrument:elevationUrad",
       "urad", "Standard uncertainty of the head's elevation angle; replaces the transverse per-metre term "
       "along elevation", **INSTRUMENT_LIMITS["elevation_urad"]),
    _s("instrument", "incidence_exponent", "accuracy.instrument.incidence_exponent",
       "instrument:incidenceExponent", "number",
       "Incidence model: the range term grows as 1/cos(delta)^p at incidence delta (p >= 0; 0 turns it off)",
       **INSTRUMENT_LIMITS["incidence_exponent"]),
    _s("instrument", "points_per_sphere", "accuracy.instrument.points_per_sphere",
       "instrument:pointsPerSphere", "count",
       "Sphere-centre model: points fitted per tooling-sphere measurement; the centre's variance "
       "falls as 1/n", **INSTRUMENT_LIMITS["points_per_sphere"]),
    _s("instrument", "sphere_cap_deg", "accuracy.instrument.sphere_cap_deg", "instrument:sphereCapDeg",
       "angle", "Sphere-centre model: half-angle of the scanned cap facing the beam",
       **INSTRUMENT_LIMITS["sphere_cap_deg"]),
    _s("instrument", "sphere_pattern", "accuracy.instrument.sphere_pattern", "instrument:spherePattern",
       "text",
       "Sphere scan pattern: spiral (Fibonacci points), even (the uniform limit) or random (new random "
       "points every scan)", enum=list(INSTRUMENT_CHOICES["sphere_pattern"])),
    _s("budget", "max_uncertainty_mm", "accuracy.max_uncertainty_mm", "budget:maxUncertainty", "length",
       "Accuracy budget of every feature without its own: the largest u95, the 95 % radius of a "
       "feature's 3-D position error", exclusiveMinimum=0),
    _s("budget", "from_tolerances", "accuracy.from_tolerances", "budget:fromTolerances", "flag",
       "Budget a feature with a length tolerance at u95 <= span / (2 * test uncertainty ratio)"),
    _s("budget", "test_uncertainty_ratio", "accuracy.test_uncertainty_ratio", "budget:testUncertaintyRatio",
       "number", "Test uncertainty ratio of budgets from tolerances (ANSI/NCSL Z540.3: tolerance span over "
       "twice the expanded uncertainty)", exclusiveMinimum=0),
    _s("budget", "samples", "accuracy.samples", "budget:samples", "count",
       "Monte Carlo samples of the budget's verification", minimum=1000),
    _s("budget", "seed", "accuracy.seed", "budget:seed", "count",
       "Seed of the Monte Carlo verification's random generator", minimum=0),
    _s("budget", "budget_margin", "accuracy.budget_margin", "budget:margin", "number",
       "Planning holds each feature to budget * (1 - margin), so an independent check does not find a "
       "met feature over", minimum=0, exclusiveMaximum=0.5),
    _s("budget", "completion_stations", "accuracy.completion_stations", "budget:completionStations", "count",
       "Under network registration, the stations the budget's completion may append to the solver's "
       "program for features still over; unset: no limit but the plan's work limit", minimum=0),
    _s("registration", "strategy", "accuracy.registration.strategy", "registration:strategy", "text",
       "Registration: chain (each station on the estimates of the spheres measured before), nominal "
       "(every station on the calibrated sphere centres) or network (one bundle adjustment of all "
       "stations and spheres)", enum=["chain", "nominal", "network"]),
    _s("registration", "sphere_calibration_um", "accuracy.registration.sphere_calibration_um",
       "registration:sphereCalibrationUm", "um",
       "Standard uncertainty (1 sigma, each axis) of every tooling sphere's calibrated centre; unset: "
       "uncalibrated, the spheres are free (per sphere: the YAML key accuracy.registration.spheres)",
       minimum=0),
)


def by_usd() -> dict[str, Setting]:
    return {s.usd: s for s in SETTINGS}


def by_yaml() -> dict[str, Setting]:
    return {s.yaml: s for s in SETTINGS}


#: settings written only together, when one of them is not its default (lrplan's
#: defaults stay implicit): the instrument model, the budget, adaptive sampling
WRITTEN_TOGETHER: tuple[frozenset[tuple[str, str]], ...] = (
    frozenset((s.group, s.field) for s in SETTINGS if s.group == "instrument"),
    frozenset((s.group, s.field) for s in SETTINGS if s.group == "budget"),
    frozenset((s.group, s.field) for s in SETTINGS if s.group == "registration"),
    frozenset({("sampling", "adaptive"), ("sampling", "finest_z_mm"), ("sampling", "finest_theta_deg")}),
)


def _is_default(s: Setting, value: Any) -> bool:
    d = s.default
    if d is None or value is None:
        return d is value
    return bool(np.array_equal(np.asarray(value), np.asarray(d)))


def written(cell: Cell, groups: tuple[str, ...] | None = None) -> list[tuple[Setting, Any]]:
    """The settings a cell file states, in table order, with their values (mm, degrees, s):
    every one that is set (an optional setting left unset is left out), except a
    :data:`WRITTEN_TOGETHER` set whose settings are all their defaults."""
    values = [(s, s.value(cell)) for s in SETTINGS if groups is None or s.group in groups]
    quiet = {key for keys in WRITTEN_TOGETHER
             if all(_is_default(s, v) for s, v in values if (s.group, s.field) in keys) for key in keys}
    return [(s, v) for s, v in values if v is not None and (s.group, s.field) not in quiet]


def yaml_mapping(cell: Cell, groups: tuple[str, ...]) -> dict[str, Any]:
    """The cell file's mapping of the settings in ``groups`` (mm; pairs as [minimum, maximum])."""
    out: dict[str, Any] = {}
    for s, value in written(cell, groups):
        node = out
        *parents, key = s.yaml_path
        for p in parents:
            node = node.setdefault(p, {})
        plain = plain_value(s, value)
        if s.pair_index is None:
            node[key] = plain
        else:
            node.setdefault(key, [None, None])[s.pair_index] = plain
    return out


def plain_value(s: Setting, value: Any) -> Any:
    """A setting's value as YAML and JSON write it: bool, int, float or nested lists of floats."""
    kind = UNITS[s.unit]
    if kind.usd_type == "string":
        return str(value)
    if kind.usd_type == "bool":
        return bool(value)
    if kind.usd_type == "int":
        return int(value)
    if isinstance(value, np.ndarray):
        return np.asarray(value, dtype=np.float64).tolist()
    return float(value)


# ------------------------------------------------------------------------------- docs


def _number(x: Any) -> str:
    return f"{float(x):g}"


def default_text(s: Setting) -> str:
    """The default as a person reads it ("none" for an optional setting)."""
    d = s.default
    if d is None:
        return "none"
    if isinstance(d, bool):
        return "true" if d else "false"
    unit = UNITS[s.unit]
    if isinstance(d, np.ndarray):
        text = "(" + ", ".join(_number(x) for x in d.reshape(-1)) + ")"
    else:
        text = _number(d) if isinstance(d, float) else str(d)
    return f"{text} {unit.symbol}" if unit.symbol else text


_LIMITS = {"minimum": ">=", "exclusiveMinimum": ">", "maximum": "<=", "exclusiveMaximum": "<"}


def limits_text(s: Setting) -> str:
    """The JSON Schema limits as a person reads them ("> 0 and < 90"; "" when none)."""
    return " and ".join(f"one of {', '.join(v)}" if k == "enum" else f"{_LIMITS[k]} {_number(v)}"
                        for k, v in s.limits.items())


def usd_doc(s: Setting) -> str:
    unit = UNITS[s.unit]
    where = {"length": "stage units (the cell's length unit, inspection:metersPerUnit)",
             "speed": "stage units per second", "point": "stage units",
             "offset": "stage units"}.get(s.unit, unit.text)
    shown = f"{s.doc}" + (f", {where}" if where else "") + "."
    limits = f" Must be {limits_text(s)}." if s.limits else ""
    return f"{shown}{limits} Unauthored: {default_text(s)}."


def _yaml_where(s: Setting) -> str:
    unit = UNITS[s.unit]
    return {"length": "the file's length units", "speed": "the file's length units per second",
            "point": "the file's length units", "offset": "the file's length units"}.get(s.unit, unit.text)


def yaml_doc(s: Setting) -> str:
    where = _yaml_where(s)
    return f"{s.doc}" + (f" ({where})" if where else "") + f"; default {default_text(s)}"


# ------------------------------------------------------------------------ JSON Schema


def _json_property(rows: list[Setting]) -> dict[str, Any]:
    if len(rows) == 2:     # a [minimum, maximum] pair
        lo, hi = sorted(rows, key=lambda r: r.pair_index or 0)
        text = f"[minimum, maximum]: {lo.doc.lower()} and {hi.doc.lower()} ({_yaml_where(lo)}); " \
               f"default [{default_text(lo)}, {default_text(hi)}]"
        return {"$ref": "#/$defs/range", "description": text}
    (row,) = rows
    return {**UNITS[row.unit].json, **row.limits, "description": yaml_doc(row)}


def json_properties() -> dict[tuple[str, ...], dict[str, Any]]:
    """YAML path → its JSON Schema property, for every key the table defines."""
    grouped: dict[tuple[str, ...], list[Setting]] = {}
    for s in SETTINGS:
        grouped.setdefault(s.yaml_path, []).append(s)
    return {path: _json_property(rows) for path, rows in grouped.items()}


def cell_schema(committed: Mapping[str, Any]) -> dict[str, Any]:
    """The cell JSON Schema with every setting's property from the table (the rest as committed)."""
    out: dict[str, Any] = json.loads(json.dumps(committed))
    for path, prop in json_properties().items():
        node = out
        for key in path[:-1]:
            node = node["properties"].setdefault(key, {"type": "object", "additionalProperties": False,
                                                       "properties": {}})
        node["properties"][path[-1]] = prop
    return out


# ------------------------------------------------------------------------------ USD

BEGIN = "    # ---- the cell's settings: from lrplan.model.settings, do not edit here\n"
END = "    # ---- end of the cell's settings\n"


def _usd_literal(s: Setting) -> str:
    d, unit = s.default, UNITS[s.unit]
    if d is None or unit.scaled:
        return ""
    if unit.usd_type == "string":
        return f' = "{d}"'
    if isinstance(d, bool):
        return " = 1" if d else " = 0"
    if isinstance(d, np.ndarray):
        return " = (" + ", ".join(_number(x) for x in d.reshape(-1)) + ")"
    return f" = {_number(d) if isinstance(d, float) else d}"


def usd_block() -> str:
    """The settings attributes of LrInspectionCellAPI, as schema.usda writes them."""
    lines = [BEGIN]
    for s in SETTINGS:
        doc = usd_doc(s).replace("\\", "\\\\").replace('"', '\\"')
        head = f"    {UNITS[s.unit].usd_type} {s.usd}{_usd_literal(s)} ("
        lines.append(f"{head}\n        doc = \"{doc}\"\n    )\n")
    lines.append(END)
    return "".join(lines)


def schema_usda(committed: str) -> str:
    """schema.usda with its settings block from the table."""
    a, b = committed.index(BEGIN), committed.index(END) + len(END)
    return committed[:a] + usd_block() + committed[b:]


def generated_files(schema_text: str) -> dict[str, str]:
    """generatedSchema.usda and plugInfo.json as USD's usdGenSchema makes them from schema.usda
    (its plugInfo placeholders filled for a codeless, in-place schema)."""
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "schema.usda").write_text(schema_text, encoding="utf-8")
        subprocess.run([sys.executable, "-m", "pxr.Usd.usdGenSchema", "schema.usda", "."], cwd=tmp,
                       check=True, capture_output=True)
        gen = (Path(tmp) / "generatedSchema.usda").read_text(encoding="utf-8")
        info = (Path(tmp) / "plugInfo.json").read_text(encoding="utf-8")
    info = info.replace('"@PLUG_INFO_LIBRARY_PATH@"', '""').replace('"@PLUG_INFO_RESOURCE_PATH@"', '"."') \
        .replace('"@PLUG_INFO_ROOT@"', '"."')
    return {"usd/generatedSchema.usda": gen, "usd/plugInfo.json": info}


# ------------------------------------------------------------------------- the files


def schema_folder() -> Path:
    return Path(str(resources.files("lrplan.schemas")))


def expected_files(folder: Path) -> Iterator[tuple[Path, str]]:
    """(path, text) of every schema file the table drives, as it should be."""
    js = folder / "cell.schema.json"
    schema = cell_schema(json.loads(js.read_text(encoding="utf-8")))
    yield js, json.dumps(schema, indent=2, ensure_ascii=False) + "\n"
    usda = folder / "usd" / "schema.usda"
    text = schema_usda(usda.read_text(encoding="utf-8"))
    yield usda, text
    for name, content in generated_files(text).items():
        yield folder / name, content


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m lrplan.model.settings",
                                description="write or check the schema files the settings table drives")
    p.add_argument("--write-schemas", action="store_true", help="rewrite the files that differ")
    p.add_argument("--check", action="store_true", help="exit 1 when a file differs")
    p.add_argument("--folder", type=Path, default=None, help="the schemas folder (default: lrplan.schemas)")
    args = p.parse_args(argv)
    folder = args.folder or schema_folder()
    differ = []
    for path, text in expected_files(folder):
        if path.read_text(encoding="utf-8") != text:
            differ.append(path)
            if args.write_schemas:
                path.write_text(text, encoding="utf-8")
    for path in differ:
        print(f"{'wrote' if args.write_schemas else 'differs:'} {path}")
    return 1 if differ and not args.write_schemas else 0


if __name__ == "__main__":
    raise SystemExit(main())
