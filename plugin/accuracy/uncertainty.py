"""Predicted measurement uncertainty of a program: the registration chain, two ways.

Model (all in the part = table frame, mm). At station t the laser radar measures the
centres of its tooling spheres and its features' points, each with the noise of
:mod:`lrplan.model.instrument` at its range and incidence. Its transform to the part frame is
the weighted least-squares rigid fit (Kabsch/Umeyama, scalar weights) of its measured
sphere centres onto reference positions:

* station 1: onto the spheres' nominal centres (they define the part frame);
* station t ≥ 2: onto the best estimates so far of the spheres it shares with the
  earlier stations (the program's N_s rule). A sphere's best estimate is the weighted
  mean of its measured centres mapped by each earlier station's fitted transform.

Weights are fixed by the geometry (1 / the mean variance of the fit's residual), so
the estimator is one deterministic function of the instrument noise; the two paths
evaluate it:

* :func:`linearised`: first-order propagation. A station's transform error is a small
  rigid motion ξ = (ω, τ): a point x moves by ω × (x − c) + τ (c the weighted centroid
  of its registration spheres), with τ = −Σwg/Σw, ω = −H⁻¹ Σ w r × g, H = Σ w (|r|²I − rrᵀ),
  r = s − c and g the centre error minus the reference error. The sphere estimates are
  carried as a linear-Gaussian state (their weighted sums and joint covariance; a new
  station's readings are independent of it), which gives the exact covariances of the
  linear model; :func:`registrations` runs many programs at once (planning with a budget).
* :func:`monte_carlo`: samples every reading (N ≥ 1000), runs the batched weighted Kabsch
  fits (SVD) station after station, fits feature normals (plane fit), and takes sample
  covariances. Vectorised over samples, spheres and points.

Registration strategies (the cell's ``registration``): ``chain`` as above (station 1's
calibrated spheres referred to their calibrated centres with that uncertainty, the
calibration kept as one more estimate of each sphere); ``nominal`` and ``network`` in
:mod:`.network` (every station onto the calibrated centres; one bundle adjustment).

Outputs (:mod:`.quantile` defines the figures): per station the registration uncertainty
at the part — ``registration_u95_mm``, the 95 % radius of the transform's displacement at
the part's worst feature point, and ``registration_u_k2_worst_mm``, 2·√λ_max there — the
condition number of its registration geometry (λ_max/λ_min of H; ∞ for collinear spheres)
and its chain depth; per feature ``feature_u95_mm``, the 95 % radius of its position error
(mean of its points, mm), ``feature_u_k2_worst_mm`` (2·√λ_max), and the 95 % radius of its
normal direction's error (mrad; plane fit of its points when they span a plane, else the
nominal normal carried by the station's rotation).

The parts: :mod:`.chain` (:class:`Chain`, :class:`Accuracy`, :func:`build_chain`,
:func:`chain_of_program`), :mod:`.registration` (the linear-Gaussian registration state,
:func:`registrations`, :func:`chain_prefix_states`, :func:`chain_inserted`), :mod:`.linearised`
(:func:`linearised`), :mod:`.montecarlo` (:func:`monte_carlo`) and this module, the figures' uses
(:func:`relative_difference`, :func:`with_accuracy`, :func:`accuracy_stats`, :func:`u95_colour`);
every name stays importable from here.
"""

from __future__ import annotations

from dataclasses import fields, replace
from typing import Any

import numpy as np

from ..arrays import FloatArray
from ..model.cell import Cell
from ..model.instrument import K95
from .chain import ILL_CONDITIONED as ILL_CONDITIONED
from .chain import Accuracy as Accuracy
from .chain import Chain as Chain
from .chain import _depths as _depths
from .chain import _skew as _skew
from .chain import build_chain as build_chain
from .chain import chain_of_program as chain_of_program
from .linearised import _displacement_operator as _displacement_operator
from .linearised import _feature_geometry as _feature_geometry
from .linearised import _FeatureGeometry as _FeatureGeometry
from .linearised import _finish as _finish
from .linearised import _plane_jacobians as _plane_jacobians
from .linearised import _registration_u95 as _registration_u95
from .linearised import linearised as linearised
from .montecarlo import _apply as _apply
from .montecarlo import _feature_errors as _feature_errors
from .montecarlo import _kabsch as _kabsch
from .montecarlo import _mc_chain as _mc_chain
from .montecarlo import _mc_network as _mc_network
from .montecarlo import _sample as _sample
from .montecarlo import _sample_cov as _sample_cov
from .montecarlo import _scan_errors as _scan_errors
from .montecarlo import _smallest_eigenvector as _smallest_eigenvector
from .montecarlo import monte_carlo as monte_carlo
from .registration import STATE_CHUNK as STATE_CHUNK
from .registration import Registrations as Registrations
from .registration import _fit_operator as _fit_operator
from .registration import _initial_state as _initial_state
from .registration import _padded as _padded
from .registration import _plan_registration as _plan_registration
from .registration import _reading_cov as _reading_cov
from .registration import _Registration as _Registration
from .registration import _registrations as _registrations
from .registration import _registrations_other as _registrations_other
from .registration import _State as _State
from .registration import _station as _station
from .registration import chain_inserted as chain_inserted
from .registration import chain_prefix_states as chain_prefix_states
from .registration import registrations as registrations


def relative_difference(a: Accuracy, b: Accuracy) -> dict[str, float]:
    """Largest relative differences |a − b| / b of the stations' and features' U95 (finite ones)."""
    def rel(x: FloatArray, y: FloatArray) -> float:
        ok = np.isfinite(x) & np.isfinite(y) & (y > 0)
        return float(np.max(np.abs(x[ok] - y[ok]) / y[ok], initial=0.0))

    return {"stations": rel(a.registration_u95_mm, b.registration_u95_mm),
            "stations_k2": rel(a.registration_u_k2_worst_mm, b.registration_u_k2_worst_mm),
            "features": rel(a.feature_u95_mm, b.feature_u95_mm),
            "features_k2": rel(a.feature_u_k2_worst_mm, b.feature_u_k2_worst_mm),
            "normals": rel(a.feature_normal_u95_mrad, b.feature_normal_u95_mrad)}


def with_accuracy(program: Any, accuracy: Accuracy, feature_names: list[str],
                  budget_mm: FloatArray | None = None) -> Any:
    """The :class:`~lrplan.assembly.program.Program` with the predicted accuracy in its fields:
    each station's ``registration_uncertainty_mm`` (95 % radius) / ``registration_u_k2_worst_mm``
    / ``registration_condition``, each measured feature's ``u95_mm`` (95 % radius) /
    ``u_k2_worst_mm`` / ``normal_u95_mrad`` / ``budget_mm`` (cell order of
    ``feature_names``, as ``accuracy``; stations in visiting order)."""
    index = {n: k for k, n in enumerate(feature_names)}
    budget = np.full(len(feature_names), np.nan) if budget_mm is None else \
        np.where(np.isfinite(budget_mm), budget_mm, np.nan)
    stations = []
    for t, st in enumerate(program.stations):
        feats = tuple(replace(fm, u95_mm=float(accuracy.feature_u95_mm[index[fm.feature]]),
                              u_k2_worst_mm=float(accuracy.feature_u_k2_worst_mm[index[fm.feature]]),
                              normal_u95_mrad=float(accuracy.feature_normal_u95_mrad[index[fm.feature]]),
                              budget_mm=float(budget[index[fm.feature]]))
                      for fm in st.features)
        stations.append(replace(st, features=feats,
                                registration_uncertainty_mm=float(accuracy.registration_u95_mm[t]),
                                registration_u_k2_worst_mm=float(accuracy.registration_u_k2_worst_mm[t]),
                                registration_condition=float(accuracy.condition[t])))
    return replace(program, stations=tuple(stations))


def accuracy_stats(cell: Cell) -> dict[str, Any]:
    """What the program's accuracy figures mean and what they rest on, as typed stats: the
    figures' definitions, the registration strategy, the spheres' calibration (or that it
    is unknown), the instrument's standard uncertainties and the MPE rule, and which of
    them are lrplan's defaults."""
    from ..model.instrument import Instrument, Registration

    inst, reg = cell.instrument, cell.registration
    cal = reg.calibration_mm(cell.sphere_names) * 1e3
    d0 = Instrument()
    defaults = sorted(f.name for f in fields(Instrument) if getattr(inst, f.name) == getattr(d0, f.name))
    return {"accuracy_figures": {
        "u95_mm": "95 % radius of the 3-D position error: P(|e| <= u95) = 0.95 (linearised Gaussian)",
        "u_k2_worst_mm": "k = 2 expanded uncertainty along the worst direction, 2 sqrt(lambda_max); "
                         "not a 95 % radius",
        "registration_uncertainty_mm": "95 % radius of a station's transform displacement at the part's "
                                       "worst point",
        "budget_mm": "a bound on u95_mm"},
        "registration_strategy": reg.strategy,
        "registration_strategy_default": reg == Registration(),
        "sphere_calibration_um": [round(float(c), 6) if np.isfinite(c) else None for c in cal],
        "sphere_calibration": "declared" if np.isfinite(cal).any() else "unknown (spheres free)",
        "instrument_sigma": {k: round(v, 6) for k, v in inst.standard_uncertainties().items()},
        "instrument_mpe_rule": inst.mpe_rule,
        "instrument_sphere_pattern": inst.sphere_pattern,
        "instrument_defaults_used": defaults}


#: Colours (linear RGB) of the accuracy views: within budget, within 20 % of it, over
#: budget (or an ill-conditioned registration), not measured.
COLOUR_OK, COLOUR_NEAR, COLOUR_OVER, COLOUR_NONE = (0.1, 0.65, 0.2), (0.95, 0.7, 0.1), (0.85, 0.1, 0.1), \
    (0.5, 0.5, 0.5)


def u95_colour(u95_mm: float, budget_mm: float, scale_mm: float) -> tuple[float, float, float]:
    """A feature's colour from its U95: against its budget when it has one (green / amber
    from 80 % / red over), else on a green → red ramp up to ``scale_mm`` (the program's
    largest U95). Grey when not measured."""
    if not np.isfinite(u95_mm) and not (np.isinf(u95_mm) and u95_mm > 0):
        return COLOUR_NONE
    if np.isfinite(budget_mm) and budget_mm > 0:
        r = u95_mm / budget_mm
        return COLOUR_OK if r <= 0.8 else COLOUR_NEAR if r <= 1.0 else COLOUR_OVER
    r = float(np.clip(u95_mm / scale_mm, 0.0, 1.0)) if np.isfinite(u95_mm) and scale_mm > 0 else 1.0
    ok, over = np.array(COLOUR_OK), np.array(COLOUR_OVER)
    c = (1 - r) * ok + r * over
    return (round(float(c[0]), 4), round(float(c[1]), 4), round(float(c[2]), 4))


__all__ = ["ILL_CONDITIONED", "K95", "Accuracy", "Chain", "accuracy_stats", "build_chain", "chain_of_program",
           "linearised", "monte_carlo", "relative_difference", "u95_colour", "with_accuracy"]
