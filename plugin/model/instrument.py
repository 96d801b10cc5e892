"""The laser radar's noise model, the registration settings and the accuracy budget of a cell.

Units are in the names: µm, µm/m, µrad, degrees. The model works in *standard*
uncertainties (1σ, k = 1); what lrplan reports from them is defined in
:mod:`lrplan.accuracy.quantile` (the 95 % radius ``u95`` and the k = 2 worst-direction
figure ``u_k2_worst``) and docs/accuracy.md.

**The instrument as a datasheet gives it.** Makers state maximum permissible errors (MPE)
in the form A + B·L (ISO 10360-10:2021, which also covers laser-radar systems; ASME
B89.4.19): for the distance (along the beam) and for the transverse error (across it).
lrplan turns an MPE into a standard uncertainty by ``mpe_rule``:

* ``rectangular`` (default): σ = MPE/√3 — the error is only known to lie within ±MPE, so
  it is taken as uniformly distributed over that interval (JCGM 100:2008, the GUM, 4.3.7;
  the usual reading of a manufacturer's specification, e.g. Fluke Calibration, "Basics of
  measurement uncertainty", and the GUM's own example of a specification limit);
* ``normal_k2``: σ = MPE/2 — the MPE read as an expanded uncertainty with k = 2. Less
  conservative (MPE/2 < MPE/√3); Leica's manual says typical results are half the MPE.

Default figures (no tighter than any published figure found): distance MPE ±(10 µm +
2.5 µm/m), transverse MPE ±(15 µm + 6 µm/m). The transverse term and the distance constant
are a laser tracker's ISO 10360-10 MPEs (Leica Absolute Tracker user manual, "Laser Tracker
Subsystem Specifications": ADM ±10 µm + 0.3 µm/m, transverse ±15 µm + 6 µm/m); the distance
growth 2.5 µm/m is the figure remembered for Nikon's Laser Radar (not verified: no
laser-radar datasheet was found), looser than the tracker's 0.3 µm/m. With the rectangular
rule: σ_range = 5.77 µm + 1.44 µm/m, σ_transverse = 8.66 µm + 3.46 µm/m (each transverse
direction). Replace them by your instrument's datasheet or calibration certificate.

A term given as a standard uncertainty replaces the one derived from the MPE:
``range_um`` / ``range_um_per_m`` (σ of the range), ``transverse_um`` (σ of the constant
transverse term), ``azimuth_urad`` / ``elevation_urad`` (σ of the head angles, which
replace the transverse per-metre term: azimuth R·cos β·σ_α, elevation R·σ_β). Unset
(None): from the MPE.

A measured point at range R (m) and incidence δ has, in its beam frame (range
direction, azimuth direction, elevation direction):

    σ_range(R, δ) = (a + b·R) / cos(δ)^p                    (µm)
    σ_azimuth     = t + R · (cos β · σ_α  or  B_t/f)         (µm)
    σ_elevation   = t + R · (σ_β or B_t/f)                   (µm)

with β the beam elevation and f the rule's divisor. The incidence model (documented,
not from a datasheet): the beam's footprint on the surface grows as 1/cos δ, so the
range reading degrades by 1/cos(δ)^p (p = ``incidence_exponent``, default 1), for δ ∈ [0°,
Δ] only (Δ < 90°).

**Sphere centres.** A tooling sphere's centre is fitted (radius known) to the
``points_per_sphere`` points of a scan of the cap of half-angle ``sphere_cap_deg`` that
faces the beam. Linearising the fit, δc = M⁻¹ Σ uᵢuᵢᵀεᵢ, M = Σ uᵢuᵢᵀ (uᵢ surface normals,
εᵢ point errors), so Cov(δc) = M⁻¹ [Σ uᵢuᵢᵀ (uᵢᵀDᵢuᵢ)] M⁻¹ — the real fit geometry of the
pattern (``sphere_pattern``):

* ``spiral`` (default): the n points on a Fibonacci spiral over the cap (equal solid angle
  per point, the centre included as the first) — the fit of that pattern exactly;
* ``even``: the limit of a pattern spread uniformly in solid angle (closed-form moments
  E[μᵏ] = (1 − cᵏ⁺¹)/((k + 1)(1 − c)), μ = cos φ, c = cos(cap)); the model of earlier
  versions, slightly optimistic for a finite pattern;
* ``random``: the points placed at random (uniform in solid angle) anew at every scan:
  the expected covariance E[M⁻¹KM⁻¹] over the patterns (a seeded average over
  PATTERN_DRAWS patterns: larger than the even limit, by Jensen's inequality).

Point errors are taken as independent (random): systematic instrument errors (scale,
encoder cyclic errors) are not averaged out in reality and are not modelled.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from ..arrays import FloatArray
from ..errors import CellError

#: Coverage factor of the worst-direction figure u_k2_worst = K95 · √λ_max (k = 2).
K95 = 2.0
#: divisor of an MPE per rule: σ = MPE / divisor
MPE_RULES: dict[str, float] = {"rectangular": math.sqrt(3.0), "normal_k2": 2.0}
#: sphere scan patterns (module docstring)
SPHERE_PATTERNS = ("spiral", "even", "random")
#: patterns averaged for the ``random`` sphere pattern (seeded: deterministic)
PATTERN_DRAWS = 20_000


@dataclass
class Instrument:
    """Laser-radar noise model: datasheet MPEs and optional standard uncertainties (module docstring)."""

    distance_mpe_um: float = 10.0          # A of the distance MPE A + B·L (µm)
    distance_mpe_um_per_m: float = 2.5     # B of the distance MPE (µm per m)
    transverse_mpe_um: float = 15.0        # A of the transverse MPE (µm)
    transverse_mpe_um_per_m: float = 6.0   # B of the transverse MPE (µm per m)
    mpe_rule: str = "rectangular"          # MPE → σ: "rectangular" (/√3) or "normal_k2" (/2)
    range_um: float | None = None          # σ: constant range term (µm); None: from the MPE
    range_um_per_m: float | None = None    # σ: range term growing with range (µm per m)
    transverse_um: float | None = None     # σ: constant transverse term (µm, each direction)
    azimuth_urad: float | None = None      # σ_α: head azimuth angle (µrad)
    elevation_urad: float | None = None    # σ_β: head elevation angle (µrad)
    incidence_exponent: float = 1.0        # p in 1/cos(δ)^p on the range term
    points_per_sphere: int = 25            # points fitted per tooling-sphere measurement
    sphere_cap_deg: float = 45.0           # half-angle of the scanned cap, from the beam axis
    sphere_pattern: str = "spiral"         # "spiral", "even" or "random" (module docstring)

    def _sigma(self, given: float | None, mpe: float) -> float:
        return float(given) if given is not None else mpe / MPE_RULES[self.mpe_rule]

    @property
    def sigma_range_um(self) -> float:
        return self._sigma(self.range_um, self.distance_mpe_um)

    @property
    def sigma_range_um_per_m(self) -> float:
        return self._sigma(self.range_um_per_m, self.distance_mpe_um_per_m)

    @property
    def sigma_transverse_um(self) -> float:
        return self._sigma(self.transverse_um, self.transverse_mpe_um)

    @property
    def sigma_azimuth_um_per_m(self) -> float:
        """σ per metre of range along the azimuth direction (× cos β when given as σ_α)."""
        return self._sigma(self.azimuth_urad, self.transverse_mpe_um_per_m)

    @property
    def sigma_elevation_um_per_m(self) -> float:
        return self._sigma(self.elevation_urad, self.transverse_mpe_um_per_m)

    def standard_uncertainties(self) -> dict[str, float]:
        """The 1σ terms the model uses (µm, µm/m), for the stats and the docs."""
        return {"range_um": self.sigma_range_um, "range_um_per_m": self.sigma_range_um_per_m,
                "transverse_um": self.sigma_transverse_um,
                "azimuth_um_per_m": self.sigma_azimuth_um_per_m,
                "elevation_um_per_m": self.sigma_elevation_um_per_m}


# ---- registration settings (strategy, sphere calibration); kept here to move into the settings table
#: registration strategies: "chain" (each station on the estimates of the spheres measured
#: before), "nominal" (every station on the calibrated nominals), "network" (one bundle
#: adjustment of all stations and spheres)
STRATEGIES = ("chain", "nominal", "network")


@dataclass
class Registration:
    """How the stations are registered and what is known of the spheres.

    ``sphere_calibration_um``: the standard uncertainty (1σ, each axis, µm) of every
    sphere's calibrated centre; ``sphere_calibration_by_name_um`` per sphere (wins). A
    sphere with neither is *uncalibrated*: its position is unknown (free), its nominal only
    names the frame. ``nominal`` needs every measured sphere calibrated."""

    strategy: str = "chain"
    sphere_calibration_um: float | None = None
    sphere_calibration_by_name_um: dict[str, float] = field(default_factory=dict)

    def calibration_mm(self, sphere_names: list[str]) -> FloatArray:
        """Per sphere (cell order) its calibration σ (mm); +inf where uncalibrated."""
        out = np.full(len(sphere_names), np.inf)
        for j, name in enumerate(sphere_names):
            v = self.sphere_calibration_by_name_um.get(name, self.sphere_calibration_um)
            if v is not None:
                out[j] = float(v) * 1e-3
        return out


def validate_registration(reg: Registration, sphere_names: list[str],
                          where: str = "accuracy.registration") -> Registration:
    """Check the registration settings; raise :class:`CellError` naming the bad key."""
    if reg.strategy not in STRATEGIES:
        raise CellError(f"strategy must be one of {', '.join(STRATEGIES)}, got {reg.strategy!r}", where=where)
    if reg.sphere_calibration_um is not None:
        reg.sphere_calibration_um = _check_number(reg.sphere_calibration_um, "sphere_calibration_um", where)
    names = set(sphere_names)
    for name, v in reg.sphere_calibration_by_name_um.items():
        if name not in names:
            raise CellError(f"names sphere {name!r}, which the cell does not have",
                            where=f"{where}: spheres", hint="check the sphere name")
        reg.sphere_calibration_by_name_um[name] = _check_number(v, f"the calibration of sphere {name!r}",
                                                                where)
    if reg.strategy == "nominal" and not np.isfinite(reg.calibration_mm(sphere_names)).all():
        raise CellError("the nominal strategy registers every station on the spheres' calibrated "
                        "centres, but some spheres have no calibration", where=where,
                        hint="give sphere_calibration_um (all spheres) or spheres: {name: µm}, "
                             "or use strategy chain or network")
    return reg


def registration_from_mapping(data: Mapping[str, Any] | None, sphere_names: list[str],
                              where: str = "accuracy.registration") -> Registration:
    """The cell file's ``accuracy.registration`` block → :class:`Registration`, checked::

        registration:
          strategy: network            # chain (default) | nominal | network
          sphere_calibration_um: 5     # 1σ per axis of every sphere's calibrated centre
          spheres: {S1: 3}             # per sphere, wins
    """
    d = dict(data or {})
    extra = sorted(set(d) - {"strategy", "sphere_calibration_um", "spheres"})
    if extra:
        raise CellError(f"unknown key {extra[0]!r}", where=where,
                        hint="use sphere_calibration_um, spheres, strategy")
    per = d.get("spheres") or {}
    if not isinstance(per, Mapping):
        raise CellError("must be a mapping sphere name → µm", where=f"{where}.spheres")
    reg = Registration(str(d.get("strategy", "chain")), d.get("sphere_calibration_um"), dict(per))
    return validate_registration(reg, sphere_names, where)


def registration_to_mapping(reg: Registration) -> dict[str, Any]:
    """The inverse of :func:`registration_from_mapping`."""
    out: dict[str, Any] = {"strategy": reg.strategy}
    if reg.sphere_calibration_um is not None:
        out["sphere_calibration_um"] = reg.sphere_calibration_um
    if reg.sphere_calibration_by_name_um:
        out["spheres"] = dict(reg.sphere_calibration_by_name_um)
    return out
# ---- end of the registration settings


@dataclass
class Budget:
    """Accuracy budget: the largest ``u95`` of each feature's position (mm) — the 95 % radius
    of its 3-D position error (:mod:`lrplan.accuracy.quantile`), not the k = 2 worst-direction
    figure. ``margin``: planning holds each feature to budget · (1 − margin), so that an
    independent check (another Monte Carlo, another fit) does not find a met feature over.

    ``max_uncertainty_mm`` applies to every feature without its own entry in
    ``feature_max_uncertainty_mm`` (feature name → mm). With ``from_tolerances`` a feature
    that carries a length tolerance (its characteristics' tightest span T, mm: a geometric
    tolerance's zone size, a size tolerance's upper − lower) gets U95 ≤ T / (2·TUR), TUR =
    ``test_uncertainty_ratio`` (4:1 by default): the test uncertainty ratio as ANSI/NCSL
    Z540.3 defines it, span over twice the expanded uncertainty. Nothing set: no budget
    (plan as usual, uncertainties reported). ``samples``: Monte Carlo samples of the
    verification (≥ 1000); ``seed`` its generator. ``completion_stations``: under
    ``network``, the most stations the completion may append to the solver's program to
    meet features still over (None: no limit but the plan's work limit —
    :func:`lrplan.accuracy.network_budget.network_complete`).
    """

    max_uncertainty_mm: float | None = None
    feature_max_uncertainty_mm: dict[str, float] = field(default_factory=dict)
    from_tolerances: bool = False
    test_uncertainty_ratio: float = 4.0
    samples: int = 2000
    seed: int = 0
    budget_margin: float = 0.03
    completion_stations: int | None = None

    @property
    def active(self) -> bool:
        return self.max_uncertainty_mm is not None or bool(self.feature_max_uncertainty_mm) \
            or self.from_tolerances


def _check_number(value: Any, what: str, where: str, *, minimum: float = 0.0,
                  strict: bool = False, maximum: float | None = None) -> float:
    ok = isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool)
    v = float(value) if ok else math.nan
    bad = not math.isfinite(v) or (v <= minimum if strict else v < minimum) or \
        (maximum is not None and v >= maximum)
    if bad:
        rel = ">" if strict else "≥"
        rng = f"{rel} {minimum:g}" + (f" and < {maximum:g}" if maximum is not None else "")
        raise CellError(f"{what} must be a number {rng}, got {value!r}", where=where)
    return v


#: How each numeric Instrument figure is bounded, in JSON Schema's words (``minimum``,
#: ``exclusiveMinimum``, ``exclusiveMaximum``): the one home of these limits. The checks
#: below apply them and the settings table (lrplan.model.settings) gives them to the
#: JSON Schema; the table sits above the cell model, so it takes them from here.
INSTRUMENT_LIMITS: dict[str, dict[str, float]] = {
    "distance_mpe_um": {"minimum": 0}, "distance_mpe_um_per_m": {"minimum": 0},
    "transverse_mpe_um": {"minimum": 0}, "transverse_mpe_um_per_m": {"minimum": 0},
    "range_um": {"minimum": 0}, "range_um_per_m": {"minimum": 0}, "transverse_um": {"minimum": 0},
    "azimuth_urad": {"minimum": 0}, "elevation_urad": {"minimum": 0},
    "incidence_exponent": {"minimum": 0}, "points_per_sphere": {"minimum": 4},  # a sphere fit needs 4
    "sphere_cap_deg": {"exclusiveMinimum": 0, "exclusiveMaximum": 90},
}
#: the figures that may be unset (None: derived from the MPE)
OPTIONAL_SIGMAS = ("range_um", "range_um_per_m", "transverse_um", "azimuth_urad", "elevation_urad")
#: the string-valued figures and their choices
INSTRUMENT_CHOICES: dict[str, tuple[str, ...]] = {"mpe_rule": tuple(MPE_RULES),
                                                  "sphere_pattern": SPHERE_PATTERNS}


def check_instrument_value(name: str, value: Any, where: str) -> Any:
    """One checked :class:`Instrument` figure (``name`` a field), or a CellError at ``where``."""
    if name in INSTRUMENT_CHOICES:
        if value not in INSTRUMENT_CHOICES[name]:
            raise CellError(f"{name} must be one of {', '.join(INSTRUMENT_CHOICES[name])}, got {value!r}",
                            where=where)
        return str(value)
    if name in OPTIONAL_SIGMAS and value is None:
        return None
    if name == "points_per_sphere":
        least = int(INSTRUMENT_LIMITS[name]["minimum"])
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < least:
            raise CellError(f"points_per_sphere must be an integer ≥ {least} (a sphere fit needs 4 points), "
                            f"got {value!r}", where=where)
        return int(value)
    limits = INSTRUMENT_LIMITS[name]
    assert "maximum" not in limits, "an inclusive maximum is not checked: give exclusiveMaximum"
    strict = "exclusiveMinimum" in limits
    minimum = float(limits["exclusiveMinimum" if strict else "minimum"])
    return _check_number(value, name, where, minimum=minimum, strict=strict,
                         maximum=limits.get("exclusiveMaximum"))


def validate_instrument(inst: Instrument, where: str = "instrument") -> Instrument:
    """Check an instrument model; raise :class:`CellError` naming the bad key."""
    for f in fields(Instrument):
        setattr(inst, f.name, check_instrument_value(f.name, getattr(inst, f.name), where))
    if not instrument_nonzero(inst):
        raise CellError("the range and transverse uncertainties cannot all be zero", where=where,
                        hint="give the instrument's datasheet MPEs or standard uncertainties (1σ)")
    return inst


def instrument_nonzero(inst: Instrument) -> bool:
    """Whether the model has some range and some transverse noise (a fit needs both)."""
    return inst.sigma_range_um + inst.sigma_range_um_per_m > 0 and \
        inst.sigma_transverse_um + inst.sigma_azimuth_um_per_m + inst.sigma_elevation_um_per_m > 0


def check_budget_value(name: str, value: Any, where: str) -> Any:
    """One checked :class:`Budget` scalar (``name`` a field), or a CellError at ``where``.

    ``max_uncertainty_mm`` and ``test_uncertainty_ratio``: numbers > 0 (the budget may be
    None: none); ``from_tolerances``: a bool; ``samples``: an integer ≥ 1000; ``seed`` and
    ``completion_stations`` (None: the default rule): integers ≥ 0.
    """
    if name == "max_uncertainty_mm":
        return None if value is None else _check_number(value, name, where, strict=True)
    if name == "budget_margin":
        return _check_number(value, name, where, maximum=0.5)
    if name == "test_uncertainty_ratio":
        return _check_number(value, name, where, strict=True)
    if name == "completion_stations" and value is None:
        return None
    if name == "from_tolerances":
        if not isinstance(value, bool | np.bool_):
            raise CellError(f"from_tolerances must be true or false, got {value!r}", where=where)
        return bool(value)
    least = 1000 if name == "samples" else 0
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < least:
        raise CellError(f"{name} must be an integer ≥ {least}, got {value!r}", where=where)
    return int(value)


def validate_budget(budget: Budget, feature_names: list[str], where: str = "budget") -> Budget:
    """Check a budget against the cell's feature names."""
    for name in ("max_uncertainty_mm", "test_uncertainty_ratio", "from_tolerances", "samples", "seed",
                 "budget_margin", "completion_stations"):
        setattr(budget, name, check_budget_value(name, getattr(budget, name), where))
    names = set(feature_names)
    for name, mm in budget.feature_max_uncertainty_mm.items():
        if name not in names:
            raise CellError(f"names feature {name!r}, which the cell does not have",
                            where=f"{where}: feature_max_uncertainty_mm", hint="check the feature name")
        budget.feature_max_uncertainty_mm[name] = _check_number(
            mm, f"the budget of feature {name!r}", where, strict=True)
    return budget


def budgets_mm(budget: Budget, feature_names: list[str],
               tolerances_mm: list[float | None] | None = None) -> FloatArray:
    """Per feature (cell order) the U95 budget (mm); +inf where none applies.

    Priority: the feature's own entry, then (``from_tolerances``) its tolerance span
    T / (2·TUR), then the global budget.
    """
    out = np.full(len(feature_names), np.inf)
    for k, name in enumerate(feature_names):
        tol = tolerances_mm[k] if tolerances_mm is not None and budget.from_tolerances else None
        if name in budget.feature_max_uncertainty_mm:
            out[k] = budget.feature_max_uncertainty_mm[name]
        elif tol is not None and math.isfinite(tol) and tol > 0:
            out[k] = tol / (2.0 * budget.test_uncertainty_ratio)
        elif budget.max_uncertainty_mm is not None:
            out[k] = budget.max_uncertainty_mm
    return out


# ----------------------------------------------------------------------------- from a mapping

def _from_mapping(cls: type, data: Mapping[str, Any], where: str) -> Any:
    known = {f.name for f in fields(cls)}
    extra = sorted(set(data) - known)
    if extra:
        raise CellError(f"unknown key {extra[0]!r}", where=where, hint=f"use {', '.join(sorted(known))}")
    return cls(**dict(data))


def accuracy_from_mapping(data: Mapping[str, Any] | None, feature_names: list[str],
                          where: str = "accuracy", length_scale: float = 1.0) -> tuple[Instrument, Budget]:
    """The cell file's optional ``accuracy`` block → (Instrument, Budget), checked.

    The instrument figures are in the units their keys name (µm, µm/m, µrad); the budgets
    are lengths in the file's ``units``: ``length_scale`` converts them to mm.

    ::

        accuracy:
          instrument: {distance_mpe_um: 10, distance_mpe_um_per_m: 2.5, transverse_mpe_um: 15,
                       transverse_mpe_um_per_m: 6, mpe_rule: rectangular, incidence_exponent: 1,
                       points_per_sphere: 25, sphere_cap_deg: 45, sphere_pattern: spiral}
          registration: {strategy: network, sphere_calibration_um: 5}  # registration_from_mapping
          max_uncertainty_mm: 0.05                # u95 (95 % radius) budget of every feature
          budget_margin: 0.03                     # plan to budget · (1 − margin)
          feature_max_uncertainty_mm: {H1: 0.02}  # per feature, wins over the global one
          from_tolerances: true                   # budget = tolerance span / (2 · ratio)
          test_uncertainty_ratio: 4               # where a feature has a length tolerance
          samples: 2000                           # Monte Carlo verification
          completion_stations: 10                 # network: stations the completion may add
    """
    data = dict(data or {})
    data.pop("registration", None)  # read by registration_from_mapping (it needs the spheres)
    inst_data = data.pop("instrument", None) or {}
    if not isinstance(inst_data, Mapping):
        raise CellError("must be a mapping of instrument figures", where=f"{where}.instrument")
    inst = validate_instrument(_from_mapping(Instrument, inst_data, f"{where}.instrument"),
                               f"{where}.instrument")
    budget = _from_mapping(Budget, data, where)
    if not isinstance(budget.feature_max_uncertainty_mm, Mapping):
        raise CellError("must be a mapping feature name → mm", where=f"{where}.feature_max_uncertainty_mm")
    budget.feature_max_uncertainty_mm = dict(budget.feature_max_uncertainty_mm)
    budget = validate_budget(budget, feature_names, where)
    if length_scale != 1.0:
        if budget.max_uncertainty_mm is not None:
            budget.max_uncertainty_mm *= length_scale
        budget.feature_max_uncertainty_mm = {k: v * length_scale for k, v in
                                             budget.feature_max_uncertainty_mm.items()}
    return inst, budget


def accuracy_to_mapping(inst: Instrument, budget: Budget) -> dict[str, Any]:
    """The inverse of :func:`accuracy_from_mapping` (plain values, for writing a cell file)."""
    out: dict[str, Any] = {"instrument": {f.name: getattr(inst, f.name) for f in fields(Instrument)
                                          if getattr(inst, f.name) is not None}}
    for f in fields(Budget):
        v = getattr(budget, f.name)
        out[f.name] = dict(v) if isinstance(v, dict) else v
    for name in ("max_uncertainty_mm", "completion_stations"):  # unset: left out
        if out[name] is None:
            del out[name]
    return out


# ----------------------------------------------------------------------------- noise of one reading

def range_sigma_mm(inst: Instrument, range_mm: FloatArray,
                   incidence_deg: FloatArray | float = 0.0) -> FloatArray:
    """σ of the range reading (mm) at range (mm) and incidence (degrees)."""
    r_m = np.asarray(range_mm, dtype=np.float64) * 1e-3
    cos_d = np.cos(np.radians(np.asarray(incidence_deg, dtype=np.float64)))
    sigma0 = (inst.sigma_range_um + inst.sigma_range_um_per_m * r_m) * 1e-3
    out: FloatArray = sigma0 / np.power(cos_d, inst.incidence_exponent)
    return out


def lateral_sigmas_mm(inst: Instrument, range_mm: FloatArray,
                      cos_elevation: FloatArray | float) -> tuple[FloatArray, FloatArray]:
    """σ (mm) across the beam, along the azimuth and the elevation directions (module docstring)."""
    r_m = np.asarray(range_mm, dtype=np.float64) * 1e-3
    az_per_m = inst.sigma_azimuth_um_per_m * (np.asarray(cos_elevation, dtype=np.float64)
                                              if inst.azimuth_urad is not None else 1.0)
    t = inst.sigma_transverse_um
    return (t + az_per_m * r_m) * 1e-3, (t + inst.sigma_elevation_um_per_m * r_m) * 1e-3


def beam_frames(directions: FloatArray,
                sensor_frame: FloatArray | None) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Unit range, azimuth and elevation directions (cell frame) of beams (..., 3) and cos β.

    In sensor coordinates d = (x, y, z) (unit), h = √(x² + y²) = cos β: the azimuth
    direction is (−y, x, 0)/h and the elevation direction (−z·x/h, −z·y/h, h).
    """
    d = np.asarray(directions, dtype=np.float64)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    fr = None if sensor_frame is None else np.asarray(sensor_frame, dtype=np.float64)
    ds = d if fr is None else d @ fr.T  # in sensor coordinates
    x, y, z = ds[..., 0], ds[..., 1], ds[..., 2]
    h = np.hypot(x, y)
    vertical = h < 1e-12  # straight up/down: any horizontal pair of axes
    hs = np.where(vertical, 1.0, h)
    xs, ys = np.where(vertical, 1.0, x), np.where(vertical, 0.0, y)
    e_az = np.stack([-ys / hs, xs / hs, np.zeros_like(h)], axis=-1)
    e_el = np.stack([-z * xs / hs, -z * ys / hs, h], axis=-1)
    if fr is not None:
        e_az, e_el = e_az @ fr, e_el @ fr
    return d, e_az, e_el, h


def _covariance(u: FloatArray, e_az: FloatArray, e_el: FloatArray,
                var_r: FloatArray, var_az: FloatArray, var_el: FloatArray) -> FloatArray:
    out: FloatArray = (var_r[..., None, None] * u[..., :, None] * u[..., None, :]
                       + var_az[..., None, None] * e_az[..., :, None] * e_az[..., None, :]
                       + var_el[..., None, None] * e_el[..., :, None] * e_el[..., None, :])
    return out


def point_covariances_mm2(inst: Instrument, directions: FloatArray, range_mm: FloatArray,
                          incidence_deg: FloatArray, sensor_frame: FloatArray | None = None) -> FloatArray:
    """Covariance (mm², cell frame) of measured points: beams (..., 3) → (..., 3, 3)."""
    u, e_az, e_el, cos_el = beam_frames(directions, sensor_frame)
    r = np.asarray(range_mm, dtype=np.float64)
    sr = range_sigma_mm(inst, r, incidence_deg)
    s_az, s_el = lateral_sigmas_mm(inst, r, cos_el)
    return _covariance(u, e_az, e_el, sr**2, s_az**2, s_el**2)


def _cap_moment(k: float, c: float) -> float:
    """E[μᵏ] for μ = cos φ, φ uniform in solid angle on the cap cos φ ≥ c (0 < c < 1)."""
    if abs(k + 1.0) < 1e-12:
        return -math.log(c) / (1.0 - c)
    return (1.0 - c ** (k + 1.0)) / ((k + 1.0) * (1.0 - c))


def _even_tensors(n: int, cap_deg: float, p: float) -> FloatArray:
    """The ``even`` pattern's T_c (closed-form cap moments, module docstring)."""
    c = math.cos(math.radians(cap_deg))

    def m(k: float) -> float:
        return _cap_moment(k, c)

    s4 = m(0) - 2 * m(2) + m(4)                      # E[sin⁴φ]
    s2c2_r = m(2 - 2 * p) - m(4 - 2 * p)             # E[sin²φ cos²φ · cos^-2p φ]
    c4_r = m(4 - 2 * p)                              # E[cos⁴φ · cos^-2p φ]
    s2c2 = m(2) - m(4)                               # E[sin²φ cos²φ]
    z, lat = n * m(2) ** 2, n * (0.5 * (m(0) - m(2))) ** 2
    t = np.zeros((3, 3, 3))
    t[0] = np.diag([c4_r / z, s2c2_r / 2 / lat, s2c2_r / 2 / lat])
    t[1] = np.diag([s2c2 / 2 / z, 3 * s4 / 8 / lat, s4 / 8 / lat])
    t[2] = np.diag([s2c2 / 2 / z, s4 / 8 / lat, 3 * s4 / 8 / lat])
    return t


def pattern_normals(pattern: str, n: int, cap_deg: float, draws: int = 1, seed: int = 0) -> FloatArray:
    """Surface normals (draws, n, 3) of scan patterns in the beam frame (axis 0 towards the
    instrument): ``spiral`` the Fibonacci spiral (equal solid angle per point, the first at
    the pole), ``random`` uniform in solid angle (``draws`` patterns, seeded)."""
    c = math.cos(math.radians(cap_deg))
    if pattern == "spiral":
        mu = (1.0 - (1.0 - c) * np.arange(n) / max(n - 1, 1))[None]
        psi = (np.pi * (3.0 - math.sqrt(5.0)) * np.arange(n))[None]
    else:
        rng = np.random.default_rng(seed)
        mu = 1.0 - (1.0 - c) * rng.random((draws, n))
        psi = 2 * np.pi * rng.random((draws, n))
    sn = np.sqrt(np.maximum(1.0 - mu**2, 0.0))
    out: FloatArray = np.stack([mu, sn * np.cos(psi), sn * np.sin(psi)], axis=-1)
    return out


def pattern_tensors_of(normals: FloatArray, p: float) -> FloatArray:
    """T_c (3, 3, 3) of patterns (draws, n, 3): the mean over the draws of M⁻¹K_cM⁻¹,
    K_c = Σ uᵢuᵢᵀ g_c(uᵢ), g_range = cos²φ/cos^2p φ, g_az = u₁², g_el = u₂² (module docstring)."""
    u = normals
    m_inv = np.linalg.inv(np.einsum("dni,dnj->dij", u, u))
    mu = np.clip(u[..., 0], 1e-12, 1.0)
    g = np.stack([mu**2 / mu ** (2 * p), u[..., 1] ** 2, u[..., 2] ** 2], axis=0)        # (3, draws, n)
    k = np.einsum("cdn,dni,dnj->cdij", g, u, u)
    out: FloatArray = (m_inv[None] @ k @ m_inv[None]).mean(axis=1)
    return out


@functools.cache
def _pattern_tensors(pattern: str, n: int, cap_deg: float, p: float) -> FloatArray:
    if pattern == "even":
        return _even_tensors(n, cap_deg, p)
    normals = pattern_normals(pattern, n, cap_deg, PATTERN_DRAWS if pattern == "random" else 1)
    return pattern_tensors_of(normals, p)


def sphere_pattern_tensors(inst: Instrument) -> FloatArray:
    """(3, 3, 3): the centre covariance of one sphere scan, in the beam frame (range,
    azimuth, elevation), is Σ_c var_c · T_c with var_c the point variance of the range (at
    normal incidence), azimuth and elevation terms at the sphere's range."""
    return _pattern_tensors(inst.sphere_pattern, int(inst.points_per_sphere), float(inst.sphere_cap_deg),
                            float(inst.incidence_exponent)).copy()


def sphere_covariances_mm2(inst: Instrument, directions: FloatArray, range_mm: FloatArray,
                           sensor_frame: FloatArray | None = None) -> FloatArray:
    """Covariance (mm², cell frame) of fitted sphere centres: beams (..., 3) → (..., 3, 3)."""
    u, e_az, e_el, cos_el = beam_frames(directions, sensor_frame)
    r = np.asarray(range_mm, dtype=np.float64)
    var_r = range_sigma_mm(inst, r, 0.0) ** 2
    s_az, s_el = lateral_sigmas_mm(inst, r, cos_el)
    t = sphere_pattern_tensors(inst)
    local = (var_r[..., None, None] * t[0] + (s_az**2)[..., None, None] * t[1]
             + (s_el**2)[..., None, None] * t[2])
    frame = np.stack([u, e_az, e_el], axis=-2)                  # (..., 3, 3): rows are the beam axes
    out: FloatArray = np.swapaxes(frame, -1, -2) @ local @ frame
    return out


def u95_mm(cov: FloatArray) -> FloatArray:
    """The k = 2 worst-direction figure K95 · √λ_max of covariances (..., 3, 3) (mm² → mm);
    kept for the callers of earlier versions: it is ``u_k2_worst``, not the 95 % radius
    (:func:`lrplan.accuracy.quantile.radius95`)."""
    lam = np.linalg.eigvalsh(cov)[..., -1]
    out: FloatArray = K95 * np.sqrt(np.maximum(lam, 0.0))
    return out
