"""Predicted accuracy: the instrument model, the registration chain (both paths), budgets."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from _brute import order_ok
from cells import simple_cell
from lrplan.accuracy.budget import instrument_u95, plan_with_budget, station_feature_u95
from lrplan.accuracy.quantile import radius95
from lrplan.accuracy.uncertainty import ILL_CONDITIONED, Chain, build_chain, linearised, monte_carlo
from lrplan.errors import CellError
from lrplan.model.cell import validate_cell
from lrplan.model.instrument import (
    Budget,
    Instrument,
    accuracy_from_mapping,
    budgets_mm,
    point_covariances_mm2,
    sphere_covariances_mm2,
    validate_instrument,
)
from lrplan.model.kinematics import grid, motion_of
from lrplan.solve.flow import solve
from lrplan.visibility.engine import compute_visibility


def _chain(centres: np.ndarray, stations: list[list[int]], sigma_mm: float,
           feature_at: int, point: tuple[float, float, float] = (100.0, 50.0, 20.0),
           point_sigma_mm: float = 0.0) -> Chain:
    """A hand-built chain: isotropic sphere noise σ, one single-point feature at one station."""
    c = np.asarray(centres, dtype=np.float64)
    m = len(stations)
    pts = np.array([point], dtype=np.float64)
    return Chain(
        centres=c, points=pts, normals=np.array([[0.0, 0.0, 1.0]]), owner=np.zeros(1, dtype=np.int64),
        spheres=[np.array(s, dtype=np.int64) for s in stations],
        sphere_cov=[np.repeat((sigma_mm**2 * np.eye(3))[None], len(s), axis=0) for s in stations],
        station_points=[np.array([0] if t == feature_at else [], dtype=np.int64) for t in range(m)],
        point_cov=[np.repeat((point_sigma_mm**2 * np.eye(3))[None], 1 if t == feature_at else 0, axis=0)
                   for t in range(m)],
        feature_station=np.array([feature_at], dtype=np.int64),
        depth=np.array([0] + [1] * (m - 1), dtype=np.int64),
    )


def _equilateral(rho: float, z: float = 0.0, phase: float = 0.0) -> np.ndarray:
    a = np.radians([phase, phase + 120.0, phase + 240.0])
    return np.c_[rho * np.cos(a), rho * np.sin(a), np.full(3, z)]


# ----------------------------------------------------------------------------- analytic cases

def test_equilateral_three_spheres_give_the_known_transform_covariance() -> None:
    # fit onto the nominals, isotropic noise σ: τ = −mean e → Cov τ = σ²/3 I; ω = −H⁻¹ Σ r × e
    # → Cov ω = σ² H⁻¹ with H = diag(3ρ²/2, 3ρ²/2, 3ρ²) for the triangle in the xy plane
    rho, sigma = 500.0, 0.01
    chain = _chain(_equilateral(rho), [[0, 1, 2]], sigma, feature_at=0)
    lin = linearised(chain)
    expected = np.zeros((6, 6))
    expected[:3, :3] = sigma**2 * np.diag([2 / (3 * rho**2), 2 / (3 * rho**2), 1 / (3 * rho**2)])
    expected[3:, 3:] = sigma**2 / 3 * np.eye(3)
    assert np.allclose(lin.transform_cov[0], expected, rtol=1e-9, atol=1e-18)
    assert lin.condition[0] == pytest.approx(2.0)
    assert not lin.ill_conditioned[0]
    # a feature point at x: Cov = A Σξ Aᵀ; its worst direction is known in closed form
    x = np.array([100.0, 50.0, 20.0])
    skew = np.array([[0, -x[2], x[1]], [x[2], 0, -x[0]], [-x[1], x[0], 0]])
    a = np.c_[-skew, np.eye(3)]
    k2 = 2 * math.sqrt(np.linalg.eigvalsh(a @ expected @ a.T)[-1])
    want = float(radius95(a @ expected @ a.T))
    assert lin.feature_u_k2_worst_mm[0] == pytest.approx(k2, rel=1e-9)
    assert lin.feature_u95_mm[0] == pytest.approx(want, rel=1e-9)
    assert 0.98 * k2 <= want <= 1.398 * k2  # the radius is between the 1-D and the isotropic 3-D case
    mc = monte_carlo(chain, samples=4000, seed=1)
    assert np.allclose(np.diag(mc.transform_cov[0]), np.diag(expected), rtol=0.08)
    assert mc.feature_u95_mm[0] == pytest.approx(want, rel=0.05)


def test_collinear_spheres_are_flagged_ill_conditioned() -> None:
    line = np.array([[0.0, 0.0, 0.0], [300.0, 0.0, 0.0], [700.0, 0.0, 0.0]])
    lin = linearised(_chain(line, [[0, 1, 2]], 0.01, feature_at=0))
    assert lin.ill_conditioned[0] and lin.condition[0] > ILL_CONDITIONED
    assert math.isinf(lin.registration_u95_mm[0]) and math.isinf(lin.feature_u95_mm[0])
    # nearly collinear: flagged too, a well spread triangle is not
    near = line + np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0]])
    assert linearised(_chain(near, [[0, 1, 2]], 0.01, feature_at=0)).ill_conditioned[0]
    assert not linearised(_chain(_equilateral(300.0), [[0, 1, 2]], 0.01, feature_at=0)).ill_conditioned[0]


def test_deeper_chain_never_lowers_u95() -> None:
    rng = np.random.default_rng(3)
    for _ in range(5):
        # the same last station (spheres D, E, F and the feature), reached through 1, 2, 3 re-registrations
        groups = [rng.uniform(-800, 800, (3, 3)) for _ in range(4)]
        centres = np.concatenate(groups)  # A B C | D E F | G H I | J K L
        final = [3, 4, 5]
        chains = [
            [[0, 1, 2, 3, 4, 5], final],
            [[0, 1, 2, 6, 7, 8], [6, 7, 8, 3, 4, 5], final],
            [[0, 1, 2, 9, 10, 11], [9, 10, 11, 6, 7, 8], [6, 7, 8, 3, 4, 5], final],
        ]
        u = [linearised(_chain(centres, st, 0.01, feature_at=len(st) - 1, point_sigma_mm=0.005))
             for st in chains]
        u95 = [a.feature_u95_mm[0] for a in u]
        reg = [a.registration_u95_mm[-1] for a in u]
        assert u95[0] <= u95[1] <= u95[2]
        assert reg[0] <= reg[1] <= reg[2]


def test_monte_carlo_and_linearised_agree_on_every_station() -> None:
    cell = validate_cell(simple_cell())
    conf = grid(cell)
    vis = compute_visibility(cell, conf)
    order = np.array([0, 3, 6, 9], dtype=np.int64)  # θ = 0°, 90°, 180°, 270° at z = 0
    assert order_ok(vis.spheres, tuple(order), cell.n_s)
    fs = np.argmax(vis.coverage[order], axis=0)
    chain = build_chain(cell, Instrument(), conf.z_mm[order], conf.theta_deg[order],
                        [np.flatnonzero(vis.spheres[c]) for c in order], fs)
    lin, mc = linearised(chain), monte_carlo(chain, samples=3000, seed=0)
    rel = np.abs(mc.registration_u95_mm - lin.registration_u95_mm) / lin.registration_u95_mm
    assert rel.max() < 0.05, rel
    assert np.all(np.abs(mc.feature_u95_mm - lin.feature_u95_mm) / lin.feature_u95_mm < 0.05)
    assert list(lin.depth) == [0, 1, 1, 1]


# ----------------------------------------------------------------------------- the instrument

def test_instrument_model_units_and_scaling() -> None:
    inst = Instrument(range_um=10.0, range_um_per_m=2.0, azimuth_urad=3.0, elevation_urad=4.0,
                      transverse_um=0.0, incidence_exponent=1.0, sphere_pattern="even")
    # beam along +x at 5 m: range σ = 10 + 2·5 = 20 µm, azimuth lateral 5 m · 3 µrad = 15 µm (y),
    # elevation 20 µm (z); at 60° incidence the range term doubles (1/cos)
    beam = np.array([[5000.0, 0.0, 0.0]])
    cov = point_covariances_mm2(inst, beam, np.array([5000.0]), np.array([60.0]))
    assert np.allclose(np.diag(cov[0]), [0.040**2, 0.015**2, 0.020**2])
    # the datasheet form: σ = MPE/√3 (rectangular) or MPE/2 (normal_k2), transverse in both directions
    mpe = Instrument(distance_mpe_um=10.0, distance_mpe_um_per_m=2.0, transverse_mpe_um=15.0,
                     transverse_mpe_um_per_m=6.0)
    cov = point_covariances_mm2(mpe, beam, np.array([5000.0]), np.array([0.0]))
    s3 = math.sqrt(3.0)
    assert np.allclose(np.sqrt(np.diag(cov[0])), np.array([20.0, 45.0, 45.0]) / s3 * 1e-3)
    k2 = point_covariances_mm2(Instrument(**{**mpe.__dict__, "mpe_rule": "normal_k2"}), beam,
                               np.array([5000.0]), np.array([0.0]))
    assert np.allclose(np.sqrt(np.diag(k2[0])), np.array([20.0, 45.0, 45.0]) / 2 * 1e-3)
    two = np.array([[5000.0, 0.0, 0.0], [10000.0, 0.0, 0.0]])
    sph = np.sqrt(np.diagonal(sphere_covariances_mm2(inst, two, np.array([5000.0, 10000.0])),
                              axis1=1, axis2=2))
    assert np.all(np.diff(sph, axis=0) > 0)
    more = Instrument(**{**inst.__dict__, "points_per_sphere": 4 * inst.points_per_sphere})
    sph4 = np.sqrt(np.diag(sphere_covariances_mm2(more, two[:1], np.array([5000.0]))[0]))
    assert np.allclose(sph4, sph[0] / 2)  # σ ∝ 1/√n (the even pattern's closed form)


@pytest.mark.parametrize(("key", "value"), [("range_um", -1.0), ("azimuth_urad", float("nan")),
                                            ("points_per_sphere", 2), ("sphere_cap_deg", 95.0),
                                            ("range_um", "five")])
def test_bad_instrument_values_are_clear_errors(key: str, value: object) -> None:
    with pytest.raises(CellError, match=key):
        validate_instrument(Instrument(**{key: value}))  # type: ignore[arg-type]


def test_accuracy_block_parses_and_names_bad_keys() -> None:
    inst, budget = accuracy_from_mapping(
        {"instrument": {"range_um": 8}, "max_uncertainty_mm": 0.05,
         "feature_max_uncertainty_mm": {"P1": 0.02}}, ["P0", "P1", "P2"])
    assert inst.range_um == 8 and budget.active
    assert list(budgets_mm(budget, ["P0", "P1", "P2"], [None, None, 0.08])) == [0.05, 0.02, 0.05]
    budget.from_tolerances = True  # span 0.08 mm at 4:1 → U95 ≤ 0.08 / 8
    assert list(budgets_mm(budget, ["P0", "P1", "P2"], [None, None, 0.08])) == [0.05, 0.02, 0.01]
    with pytest.raises(CellError, match="range_mm"):
        accuracy_from_mapping({"instrument": {"range_mm": 8}}, [])
    with pytest.raises(CellError, match="'Q9'"):
        accuracy_from_mapping({"feature_max_uncertainty_mm": {"Q9": 0.1}}, ["P0"])
    with pytest.raises(CellError, match="max_uncertainty_mm"):
        accuracy_from_mapping({"max_uncertainty_mm": 0}, [])
    assert not Budget().active


# ----------------------------------------------------------------------------- planning with a budget

@pytest.fixture(scope="module")
def small() -> tuple:
    cell = simple_cell()
    cell.features = [cell.features[0], cell.features[2]]  # two opposite faces: programs of 2–3 stations
    cell = validate_cell(cell)
    conf = grid(cell, n_z=1, n_theta=8)
    vis = compute_visibility(cell, conf)
    motion = motion_of(cell, conf)
    return cell, conf, vis, motion


def _solver(vis, cell, motion):  # type: ignore[no-untyped-def]
    return lambda cov: solve(cov, vis.spheres, cell.n_s, motion, time_limit_s=20)


def test_budget_every_feature_within_by_monte_carlo(small: tuple) -> None:
    cell, conf, vis, motion = small
    inst = Instrument()
    from lrplan.accuracy.budget import floor_u95

    lower = floor_u95(cell, inst, conf, vis.coverage, vis.spheres, cell.registration)
    floor = float(np.min(lower))
    budget = np.full(len(cell.features), 1.15 * floor)
    res = plan_with_budget(cell, inst, conf, vis, budget, _solver(vis, cell, motion))
    within = [k for k in range(len(budget)) if k not in res.over_budget]
    assert within, "the budget should be reachable for some feature"
    assert np.all(res.monte_carlo.feature_u95_mm[within] <= budget[within])
    assert np.all(res.linearised.feature_u95_mm[within] <= budget[within] * (1 - cell.budget.budget_margin))
    for k, why in res.over_budget.items():
        assert res.best_achievable_mm[k] > 0 and why


def _all_programs(cell, inst, conf, vis, m_max: int) -> list[tuple[int, np.ndarray]]:  # type: ignore[no-untyped-def]
    """Every N_s-feasible ordered program of ≤ m_max stations (all seen spheres measured) with
    each feature's smallest linearised U95 over its stations (features at their best station)."""
    out = []
    fs0 = np.full(len(cell.features), -1, dtype=np.int64)
    for m in range(1, m_max + 1):
        for order in itertools.permutations(range(len(conf)), m):
            if not order_ok(vis.spheres, order, cell.n_s):
                continue
            o = np.array(order, dtype=np.int64)
            reg = linearised(build_chain(cell, inst, conf.z_mm[o], conf.theta_deg[o],
                                         [np.flatnonzero(vis.spheres[c]) for c in o], fs0))
            out.append((m, station_feature_u95(cell, inst, conf, o, vis.coverage, reg).min(axis=0)))
    return out


def _brute_min(programs: list[tuple[int, np.ndarray]], budget: np.ndarray) -> int | None:
    return min((m for m, u in programs if np.all(u <= budget)), default=None)


def test_brute_force_finds_the_budgeted_minimum(small: tuple) -> None:
    # sphere-noise dominated: a third station can improve the shared spheres' estimates
    cell, conf, vis, motion = small
    inst = Instrument(points_per_sphere=4, azimuth_urad=20.0, elevation_urad=20.0, transverse_um=0.0)
    programs = _all_programs(cell, inst, conf, vis, 3)
    best = {m: min(float(u.max()) for mm, u in programs if mm == m) for m in (1, 2, 3) if
            any(mm == m for mm, _ in programs)}
    assert 3 in best and best[3] < best[2]
    found = set()
    for b in (0.5 * (best[3] + best[2]), 1.001 * best[2], 1.5 * best[2]):
        budget = np.full(len(cell.features), b)
        brute = _brute_min(programs, budget)
        res = plan_with_budget(cell, inst, conf, vis, budget, _solver(vis, cell, motion),
                               verify_monte_carlo=False, margin=0.0)
        assert not res.over_budget
        assert len(res.solution.stations) == brute, (b, brute, res.solution.stations, res.rounds)
        assert np.all(res.linearised.feature_u95_mm <= budget)
        found.add(brute)
    assert found == {2, 3}


def test_instrument_bound_is_a_lower_bound(small: tuple) -> None:
    cell, conf, vis, _ = small
    inst = Instrument()
    lower = instrument_u95(cell, inst, conf, vis.coverage)
    from lrplan.accuracy.budget import _NoiseCache, floor_u95

    floor = floor_u95(cell, inst, conf, vis.coverage, vis.spheres, cell.registration)
    cache = _NoiseCache(cell, inst, conf)
    for c in np.flatnonzero(vis.coverage.any(axis=1)):
        feats, cov = cache.get(int(c), vis.coverage[c])
        exact = radius95(cov)  # the instrument alone, no registration
        assert np.all(lower[c, feats] <= exact * (1 + 1e-12))
        assert np.all(floor[c, feats] >= exact * (1 - 1e-4))  # the floor adds the station's own readings
    assert np.all(np.isinf(lower[~vis.coverage])) and np.all(np.isinf(floor[~vis.coverage]))


def test_cell_file_accuracy_block_round_trip(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from lrplan.importers.yaml_cell import read_cell, write_cell

    cell = validate_cell(simple_cell())
    cell.instrument = Instrument(range_um=7.0, azimuth_urad=2.0)
    cell.budget = Budget(max_uncertainty_mm=0.05, feature_max_uncertainty_mm={"P1": 0.03})
    path = write_cell(cell, tmp_path)
    back = read_cell(path)
    assert back.instrument == cell.instrument and back.budget == cell.budget
    text = path.read_text().replace("range_um: 7.0", "range_um: -7.0")
    path.write_text(text)
    with pytest.raises(Exception, match="range_um"):
        read_cell(path)


def test_plan_reports_uncertainties_and_meets_a_budget() -> None:
    from lrplan.app.pipeline import run

    cell = simple_cell()
    cell.sampling.n_z, cell.sampling.n_theta = 1, 8
    free = run(cell, time_limit_s=20)
    assert free.accuracy is not None and free.budget is None
    measured = np.isfinite(free.accuracy.feature_u95_mm)
    assert measured.any() and np.all(free.accuracy.feature_u95_mm[measured] > 0)
    tight = float(np.nanmin(free.accuracy.feature_u95_mm)) * 1.05
    planned = run(simple_cell(sampling=cell.sampling), time_limit_s=20, max_uncertainty_mm=tight)
    assert planned.budget is not None
    within = [k for k in range(len(cell.features)) if k not in planned.budget.over_budget]
    assert np.all(planned.budget.monte_carlo.feature_u95_mm[within] <= tight)
    # which noise model the figures rest on is a stat of every program
    model = {k: v for k, v in free.program.stats}["instrument_model"]
    assert "not a verified datasheet figure" in model
    declared = simple_cell(sampling=cell.sampling)
    declared.instrument = Instrument(range_um=8.0)
    assert {k: v for k, v in run(declared, time_limit_s=20).program.stats}["instrument_model"] == \
        '"declared by the cell"'


def test_registration_k2_is_its_maximum_over_the_points_convex_hull() -> None:
    """The worst-direction figure of each station's registration, taken over every feature
    point, is bit for bit its maximum over the vertices of the points' convex hull
    (scipy's Qhull, here only): the figure is convex in the point, so no hull is needed.
    The demo cell: 635 points on a curved skin, frames and stringers, 61 hull vertices."""
    from lrplan.accuracy.chain import chain_of_program
    from lrplan.accuracy.linearised import _displacement_operator
    from lrplan.accuracy.quantile import k2_worst
    from lrplan.app.example import example_cell
    from lrplan.app.pipeline import run
    from scipy.spatial import ConvexHull

    cell = example_cell()
    planned = run(cell, time_limit_s=60)
    chain = chain_of_program(cell, cell.instrument, planned.program)
    acc = linearised(chain)
    hull = chain.points[ConvexHull(chain.points).vertices]
    assert 4 <= len(hull) < len(chain.points) / 5
    for t in range(planned.program.n_stations):
        a = _displacement_operator(hull, acc.centroid_mm[t])
        at_hull = k2_worst(a @ acc.transform_cov[t] @ np.swapaxes(a, 1, 2)).max()
        assert acc.registration_u_k2_worst_mm[t] == at_hull, t


def test_every_output_carries_the_predicted_accuracy(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import json as _json

    from lrplan import exporters
    from lrplan.app.pipeline import run
    from lrplan.exporters import json as program_json
    from lrplan.exporters import xml as program_xml
    from lrplan.exporters.figures import is_png

    cell = simple_cell()
    cell.sampling.n_z, cell.sampling.n_theta = 1, 8
    planned = run(cell, time_limit_s=20, max_uncertainty_mm=0.05)
    prog = planned.program
    assert all(np.isfinite(st.registration_uncertainty_mm) for st in prog.stations)
    assert all(fm.u95_mm <= fm.budget_mm == 0.05 for st in prog.stations for fm in st.features)
    d = _json.loads(program_json.dumps(prog))
    assert all("registration_uncertainty_mm" in st for st in d["stations"])
    assert all(isinstance(fm["u95_mm"], float) for st in d["stations"] for fm in st["features"])
    # both figures, each under its own name: the 95 % radius and the k = 2 worst direction
    assert all(0.98 * fm["u_k2_worst_mm"] <= fm["u95_mm"] <= 1.398 * fm["u_k2_worst_mm"]
               for st in d["stations"] for fm in st["features"])
    assert all(isinstance(st["registration_u_k2_worst_mm"], float) for st in d["stations"])
    stats = dict(prog.stats)
    assert "95 % radius" in stats["accuracy_figures"] and "not a 95 % radius" in stats["accuracy_figures"]
    assert _json.loads(stats["registration_strategy"]) == "chain"
    assert _json.loads(stats["sphere_calibration"]) == "unknown (spheres free)"
    assert "budget_margin" in _json.loads(stats["budget"])
    program_json.validate(d)
    xml_path = tmp_path / "p.lrp.xml"
    exporters.write(prog, xml_path)
    back = program_xml.read(xml_path)
    from lrplan.assembly.program import for_output

    assert [st.registration_uncertainty_mm for st in back.stations] == \
        [st.registration_uncertainty_mm for st in for_output(prog).stations]
    assert all(fm.u95_mm == round(fm.u95_mm, 6) for st in back.stations for fm in st.features)
    assert [fm.u_k2_worst_mm for st in back.stations for fm in st.features] == \
        [fm.u_k2_worst_mm for st in for_output(prog).stations for fm in st.features]
    assert 'uK2Worst="' in xml_path.read_text()
    dmis = tmp_path / "p.dmi"
    exporters.write(prog, dmis)
    assert "mm (95 pct radius of the 3-D error)" in dmis.read_text()
    assert "mm (k = 2, worst direction), budget 0.05" in dmis.read_text()
    qif_path = tmp_path / "p.qif"
    exporters.write(prog, qif_path)
    assert "u95Mm" in qif_path.read_text() and "registrationUncertaintyMm" in qif_path.read_text()
    assert "uK2WorstMm" in qif_path.read_text() and "registrationUK2WorstMm" in qif_path.read_text()
    png = tmp_path / "p.png"
    exporters.write(prog, png)
    assert is_png(png.read_bytes())
    from lrplan.exporters import usd as usd_export
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageMetersPerUnit(stage, 0.001)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    stage.DefinePrim("/Cell", "Xform")
    stage.SetDefaultPrim(stage.GetPrimAtPath("/Cell"))
    usd_export.annotate(prog, stage)
    prims = [p for p in stage.Traverse() if p.HasAttribute("inspection:plan:u95Mm")]
    assert len(prims) == len(cell.features)
    assert all("95 % radius" in p.GetAttribute("inspection:plan:u95Mm").GetDocumentation() for p in prims)
    assert all(p.HasAttribute("inspection:plan:uK2WorstMm") for p in prims)
    colours = {tuple(UsdGeom.PrimvarsAPI(p).GetPrimvar("displayColor").Get()[0]) for p in prims}
    assert colours


def test_network_budget_meets_every_achievable_feature(small: tuple) -> None:
    """Stations chosen for the network: every feature whose best achievable u95 is within its
    target ends within it (linearised, and Monte Carlo within the budget); the others are
    listed with that figure."""
    from lrplan.accuracy.budget import floor_u95
    from lrplan.model.instrument import Registration

    cell, conf, vis, motion = small
    cell.registration = Registration("network", None)
    try:
        inst = Instrument()
        floor = floor_u95(cell, inst, conf, vis.coverage, vis.spheres, cell.registration).min(axis=0)
        budget = np.full(len(cell.features), float(np.max(floor)) * 1.04)
        res = plan_with_budget(cell, inst, conf, vis, budget, _solver(vis, cell, motion))
        achievable = floor <= res.target_mm
        assert achievable.any()
        assert np.all(res.linearised.feature_u95_mm[achievable] <= res.target_mm[achievable])
        assert np.all(res.monte_carlo.feature_u95_mm[achievable] <= budget[achievable])
        assert res.stats["registration_strategy"] == "network"
        for k in np.flatnonzero(~achievable):
            assert k in res.over_budget and res.best_achievable_mm[k] > res.target_mm[k]
    finally:
        cell.registration = Registration()


def test_budgets_from_tolerances_with_the_test_uncertainty_ratio() -> None:
    from lrplan.accuracy.budget import tolerance_spans_mm
    from lrplan.model.cell import Characteristic, Tolerance

    cell = simple_cell()
    cell.characteristics = [
        Characteristic("pos0", "Position", ("P0",), Tolerance(value=0.2)),
        Characteristic("size1", "Diameter", ("P1", "P0"), Tolerance(upper=0.05, lower=-0.05)),
        Characteristic("ang", "Angle", ("P2",), Tolerance(value=1.0, unit="deg")),
    ]
    cell = validate_cell(cell)
    spans = tolerance_spans_mm(cell)
    assert spans == [pytest.approx(0.1), pytest.approx(0.1), None, None]
    cell.budget = Budget(from_tolerances=True, test_uncertainty_ratio=4.0, max_uncertainty_mm=0.5)
    assert budgets_mm(cell.budget, cell.feature_names, spans) == pytest.approx([0.0125, 0.0125, 0.5, 0.5])
