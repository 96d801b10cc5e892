"""Adaptive sampling (lrplan.sampling.adaptive) and the analytic visibility windows
(lrplan.visibility.windows)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from cells import simple_cell
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from lrplan.app.pipeline import run
from lrplan.assembly.program import check_program
from lrplan.errors import LrplanError
from lrplan.model.cell import Cell, Feature, Sampling, Sensor, ToolingSphere, validate_cell
from lrplan.model.kinematics import Configurations, grid
from lrplan.sampling.adaptive import AdaptiveOptions, in_ranges, on_lattice, recheck_stations, refine, stencil
from lrplan.visibility.engine import ANGLE, HEAD_LIMIT, RANGE, compute_visibility
from lrplan.visibility.windows import feature_windows, window_thetas


def frozen() -> float:
    """A clock that never moves: the time limit never passes, so what a test asserts
    (statuses, proofs, counts) cannot depend on the machine's speed or load."""
    return 0.0


def _point(angle_deg: float, height: float, delta: float, name: str, radius: float = 250.0) -> Feature:
    a = np.radians(angle_deg)
    return Feature(name, "surface_point", np.array([[radius * np.cos(a), radius * np.sin(a), height]]),
                   np.array([[np.cos(a), np.sin(a), 0.0]]), delta)


def _spheres(angles: tuple[float, ...] = (-40.0, 0.0, 40.0)) -> list[ToolingSphere]:
    r = np.radians(np.asarray(angles))
    return [ToolingSphere(f"TS{j}", np.array([600 * np.cos(a), 600 * np.sin(a), 50.0]), 19.05)
            for j, a in enumerate(r)]


def narrow_cell() -> Cell:
    """Two points whose windows (Δ = 15°, normals 20° apart) overlap only in θ ≈ −15…−5°:
    narrower than the coarse 30° step, so the coarse grid needs two stations."""
    feats = [_point(0.0, 300.0, 15.0, "N0"), _point(20.0, 300.0, 15.0, "N1")]
    return validate_cell(simple_cell(features=feats, spheres=_spheres(),
                                     sampling=Sampling(z_step_mm=250.0, theta_step_deg=30.0)))


def _inside_ranges(cell: Cell, conf: Configurations) -> bool:
    tt, tr = cell.turntable, cell.track
    top = tt.theta_min_deg + 360.0 if tt.continuous else tt.theta_max_deg
    z_ok = (conf.z_mm >= tr.z_min_mm) & (conf.z_mm <= tr.z_max_mm)
    t_ok = (conf.theta_deg >= tt.theta_min_deg) & (conf.theta_deg <= top)
    if tt.continuous:
        t_ok &= conf.theta_deg < top
    return bool(np.all(z_ok & t_ok))


def test_narrow_window_found_by_adaptive_not_by_the_coarse_grid() -> None:
    cell = narrow_cell()
    coarse = run(cell, time_limit_s=20, clock=frozen)
    assert coarse.program.n_stations == 2 and not coarse.program.partial
    adaptive = run(cell, time_limit_s=20, adaptive=True, clock=frozen)
    p = adaptive.program
    assert p.n_stations == 1 and not p.partial and p.stations_proven
    assert p.stations[0].off_grid
    assert {fm.feature for fm in p.stations[0].features} == {"N0", "N1"}
    # each round labelled: its count proven on the configurations so far (bound met)
    history = adaptive.solution.stats["adaptive_history"]
    assert isinstance(history, list) and [h["round"] for h in history] == list(range(len(history)))
    assert all(h["count_proven"] and h["stations"] == h["set_cover_bound"] for h in history)
    assert history[0]["stations"] == 2 and history[-1]["stations"] == 1
    assert check_program(p) == []
    # the station's visibility, recomputed alone at its own (z, θ), is what was solved on
    _, changed = recheck_stations(cell, adaptive.visibility, adaptive.solution.stations)
    assert changed == 0
    assert -16.0 <= p.stations[0].theta_deg <= -4.0  # the joint window, far from any 30° node
    # on the declared finest lattice (1 mm × 0.5°)
    assert p.stations[0].z_mm == round(p.stations[0].z_mm) and 2 * p.stations[0].theta_deg == round(
        2 * p.stations[0].theta_deg)


def _window_cell() -> Cell:
    """Range, elevation and incidence all bind; a 4-point feature tests the intersection."""
    hole_n = np.array([[np.cos(a), np.sin(a), 0.3] for a in np.radians([-25.0, -5.0, 10.0, 30.0])])
    hole = Feature("H", "hole", np.array([[260.0, 10.0 * k, 350.0] for k in range(4)]),
                   hole_n / np.linalg.norm(hole_n, axis=1)[:, None], 40.0)
    cell = simple_cell(features=[_point(0.0, 300.0, 15.0, "A"), _point(35.0, 120.0, 25.0, "B"), hole],
                       spheres=_spheres(),
                       sensor=Sensor(range_min_mm=100.0, range_max_mm=2950.0, elevation_min_deg=-12.0,
                                     elevation_max_deg=8.0))
    return validate_cell(cell)


def test_windows_agree_with_the_exact_tests() -> None:
    """Inside a window ⇔ the exact visibility passes range, head and angle (occlusion aside)."""
    cell = _window_cell()
    thetas = window_thetas(cell, 2.0)
    z = np.linspace(0.0, 1000.0, 401)
    zz, tt = np.meshgrid(z, thetas, indexing="ij")
    conf = Configurations(zz.ravel(), tt.ravel(), len(z), len(thetas))
    vis = compute_visibility(cell, conf, engine="numpy")
    passes = ~np.isin(vis.feature_status, [RANGE, HEAD_LIMIT, ANGLE])  # (N, F)
    runs = feature_windows(cell, np.arange(3), thetas)
    for k in range(3):
        r = runs.select(runs.group == k)
        inside = np.zeros(len(zz.ravel()), dtype=bool)
        near_edge = np.zeros_like(inside)
        for t, lo, hi in zip(r.theta_deg, r.z_lo_mm, r.z_hi_mm, strict=True):
            at = tt.ravel() == t
            inside |= at & (zz.ravel() >= lo) & (zz.ravel() <= hi)
            near_edge |= at & ((np.abs(zz.ravel() - lo) < 0.5) | (np.abs(zz.ravel() - hi) < 0.5))
        agree = (inside == passes[:, k]) | near_edge
        assert agree.all(), (k, int((~agree).sum()))
        assert 0 < passes[:, k].sum() < len(passes)  # the test is not vacuous


@pytest.mark.parametrize("continuous", [False, True])
def test_refinement_stays_inside_the_ranges(continuous: bool) -> None:
    cell = _ends_cell(continuous)
    res = refine(cell, grid(cell), options=AdaptiveOptions(patience=2), clock=frozen)
    assert len(res.configurations) > len(grid(cell))
    assert _inside_ranges(cell, res.configurations)
    off = res.configurations.subset(np.flatnonzero(~res.coarse))
    tt, tr = cell.turntable, cell.track
    at_end = np.isin(off.theta_deg, [tt.theta_min_deg, tt.theta_max_deg]) | np.isin(off.z_mm, [tr.z_min_mm,
                                                                                                tr.z_max_mm])
    assert at_end.any()  # refinement did reach the ends (and was held there)
    # and the raw stencil of range-end points does leave them before in_ranges
    tr = cell.track
    z, t, _, _ = stencil(np.array([tr.z_max_mm]), np.array([cell.turntable.theta_max_deg]), np.array([200.0]),
                         np.array([40.0]), 1.0, 0.5)
    assert (z > tr.z_max_mm).any()
    zc, tc = in_ranges(cell, z, t)
    assert _inside_ranges(cell, Configurations(zc, tc, 0, 0))


def _ends_cell(continuous: bool = True) -> Cell:
    """Features seen only at the ends of the axes, so stencils reach past them (and a pair
    whose windows meet off the coarse grid, so the count starts above the lattice bound)."""
    cell = simple_cell(features=[_point(178.0, 480.0, 30.0, "E0"), _point(-178.0, 20.0, 30.0, "E1"),
                                 _point(110.0, 300.0, 15.0, "N0"), _point(130.0, 300.0, 15.0, "N1")],
                       spheres=_spheres((0.0, 90.0, 180.0, 270.0)),
                       sampling=Sampling(z_step_mm=200.0, theta_step_deg=40.0))
    cell.turntable.continuous = continuous
    if not continuous:
        cell.turntable.theta_min_deg, cell.turntable.theta_max_deg = -150.0, 170.0
    return validate_cell(cell)


def test_rounds_are_counted_not_timed(monkeypatch: pytest.MonkeyPatch) -> None:
    """Two runs, and a run on a machine 1,000 × slower (every clock refine and its solves
    read runs 1,000 × fast), give the same configurations, rounds and stop; each round's
    re-solve gets all that is left of the user's limit, never a share of it."""
    import time

    import lrplan.sampling.adaptive as adaptive

    cell = _ends_cell()
    opt = AdaptiveOptions(patience=2)
    a, b = (refine(cell, grid(cell), options=opt, time_limit_s=1e7) for _ in range(2))
    real = time.perf_counter
    t0 = real()

    def slow() -> float:
        return t0 + 1000.0 * (real() - t0)

    given: list[float] = []
    solve = adaptive.solve

    def recording(*args: object, **kwargs: float) -> object:
        given.append(kwargs["time_limit_s"])
        return solve(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(time, "perf_counter", slow)
    c = refine(cell, grid(cell), options=opt, time_limit_s=1e7, clock=slow)
    monkeypatch.undo()
    monkeypatch.setattr(adaptive, "solve", recording)
    refine(cell, grid(cell), options=opt, time_limit_s=100.0, clock=frozen)
    assert len(a.rounds) > 2 and a.stop_reason
    for other in (b, c):
        assert np.array_equal(other.configurations.z_mm, a.configurations.z_mm)
        assert np.array_equal(other.configurations.theta_deg, a.configurations.theta_deg)
        assert np.array_equal(other.origin, a.origin)
        assert other.stop_reason == a.stop_reason
        assert other.stats() == a.stats()
    assert len(given) == len([r for r in a.rounds if r.round == 0 or r.new_combinations]) and \
        set(given) == {100.0}


def test_the_rounds_stop_when_their_configuration_budget_is_spent() -> None:
    """A budget below what the rounds would cast: they add exactly that many, the last round
    taking its candidates in the generators' order, and say why they stopped."""
    cell = _ends_cell()
    n = len(grid(cell))
    opt = AdaptiveOptions(patience=5, configurations_per_coarse=1.0, min_configurations=n // 2)
    assert opt.configuration_budget(n) == n
    free = refine(cell, grid(cell), options=AdaptiveOptions(patience=5), clock=frozen)
    assert len(free.configurations) > 2 * n  # without the budget the rounds cast more
    res = refine(cell, grid(cell), options=opt, clock=frozen)
    assert len(res.configurations) == 2 * n and res.stats()["adaptive_configuration_budget"] == n
    assert res.stop_reason.startswith(f"configuration budget spent ({n} configurations")
    last = res.origin[res.rounds[-2].configurations:]
    assert len(last) and np.all(np.diff(last.astype(int)) <= 0)  # certificate, boundary, window, stencil
    # the same candidates as without the budget, up to it
    assert np.array_equal(res.configurations.z_mm, free.configurations.z_mm[:2 * n])


@settings(max_examples=40, deadline=None)
@given(z=st.lists(st.floats(-5000, 5000), min_size=1, max_size=20),
       t=st.lists(st.floats(-1000, 1000), min_size=1, max_size=20), continuous=st.booleans(),
       lo=st.floats(-180, 0), span=st.floats(10, 360))
def test_in_ranges_and_lattice_property(z: list[float], t: list[float], continuous: bool, lo: float,
                                        span: float) -> None:
    cell = simple_cell()
    if continuous:
        lo, span = -180.0, 360.0
    cell.turntable.continuous = continuous
    cell.turntable.theta_min_deg, cell.turntable.theta_max_deg = lo, lo + span
    n = min(len(z), len(t))
    zz, tt = on_lattice(cell, np.array(z[:n]), np.array(t[:n]), 1.0, 0.5)
    assert _inside_ranges(cell, Configurations(zz, tt, 0, 0))


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(angles=st.lists(st.floats(-180, 180), min_size=2, max_size=5),
       heights=st.lists(st.floats(150, 480), min_size=5, max_size=5),
       deltas=st.lists(st.floats(8, 40), min_size=5, max_size=5),
       steps=st.sampled_from([(250.0, 30.0), (500.0, 45.0), (1000.0, 60.0)]))
def test_adaptive_never_worse_than_its_coarse_grid(angles: list[float], heights: list[float],
                                                   deltas: list[float], steps: tuple[float, float]) -> None:
    feats = [_point(a, heights[i], deltas[i], f"F{i}") for i, a in enumerate(angles)]
    cell = validate_cell(simple_cell(features=feats, spheres=_spheres((0.0, 90.0, 180.0, 270.0)),
                                     sampling=Sampling(z_step_mm=steps[0], theta_step_deg=steps[1])))
    coarse = run(cell, time_limit_s=10, clock=frozen).program
    adaptive = run(cell, time_limit_s=10, adaptive=True, clock=frozen)
    p = adaptive.program
    missed_coarse = {u.name for u in coarse.unreached if u.what == "feature"}
    missed = {u.name for u in p.unreached if u.what == "feature"}
    assert missed <= missed_coarse
    if missed == missed_coarse:
        assert p.n_stations <= coarse.n_stations
    assert check_program(p) == []
    assert _inside_ranges(cell, adaptive.configurations)
    # the coarse grid is part of the adaptive set, flagged as such
    assert np.array_equal(adaptive.configurations.z_mm[:len(grid(cell))], grid(cell).z_mm)
    assert all(not s.off_grid for s in p.stations if s.configuration < len(grid(cell)))


def test_cell_file_declares_adaptive_sampling_and_plan_marks_off_grid_stations(tmp_path: Path) -> None:
    """sampling: {adaptive: true, finest_*} reads, writes back, and drives ``lrplan plan``."""
    from lrplan.app.cli import main
    from lrplan.importers import yaml_cell

    cell = narrow_cell()
    cell.sampling.adaptive, cell.sampling.finest_z_mm, cell.sampling.finest_theta_deg = True, 2.0, 1.0
    path = yaml_cell.write_cell(cell, tmp_path / "c")
    back = yaml_cell.read_cell(path)
    sm = back.sampling
    assert (sm.adaptive, sm.finest_z_mm, sm.finest_theta_deg) == (True, 2.0, 1.0)
    text = path.read_text().replace("finest_theta_deg: 1.0", "finest_theta_deg: -1")
    bad = tmp_path / "c" / "bad.yaml"
    bad.write_text(text)
    with pytest.raises(LrplanError, match="finest_theta_deg"):
        yaml_cell.read_cell(bad)
    out = tmp_path / "p.json"
    assert main(["plan", str(path), "-o", str(out), "--json", "-q"]) == 0
    doc = json.loads(out.read_text())
    assert len(doc["stations"]) == 1 and doc["stations"][0]["off_grid"] is True
    again = tmp_path / "p2.json"
    assert main(["plan", str(path), "-o", str(again), "-q"]) == 0
    # deterministic (the stats carry solver timings, so they are left out)
    assert {k: v for k, v in json.loads(again.read_text()).items() if k != "stats"} == {
        k: v for k, v in doc.items() if k != "stats"}
    # the uniform plan of the same cell: two stations, none off the grid
    plain = tmp_path / "c" / "plain.yaml"
    plain.write_text(path.read_text().replace("adaptive: true", "adaptive: false"))
    assert main(["plan", str(plain), "-o", str(tmp_path / "q.json"), "-q"]) == 0
    doc = json.loads((tmp_path / "q.json").read_text())
    assert len(doc["stations"]) == 2 and not any(s.get("off_grid") for s in doc["stations"])


def test_off_grid_flag_survives_xml_and_json(tmp_path: Path) -> None:
    from lrplan import exporters

    program = run(narrow_cell(), time_limit_s=20, adaptive=True, clock=frozen).program
    assert any(s.off_grid for s in program.stations)
    exporters.write(program, tmp_path / "p.lrp.xml")
    back = exporters.read(tmp_path / "p.lrp.xml")
    assert [s.off_grid for s in back.stations] == [s.off_grid for s in program.stations]
    assert 'offGrid="true"' in (tmp_path / "p.lrp.xml").read_text()
    exporters.write(program, tmp_path / "p.json")
    doc = json.loads((tmp_path / "p.json").read_text())
    assert [s["off_grid"] for s in doc["stations"]] == [s.off_grid for s in program.stations]


def test_sweep_gains_an_adaptive_row() -> None:
    from lrplan.app.sweep import sweep

    rows = sweep(narrow_cell(), samples_per_axis=[4], time_limit_s=10, adaptive=True)
    assert [r["adaptive"] for r in rows] == [False, True]
    uniform, ada = rows
    assert ada["samples_per_axis"] == 4 and ada["configurations"] > uniform["configurations"]
    assert (ada["unreached"], ada["stations"]) < (uniform["unreached"], uniform["stations"])


def test_count_only_solve_gives_the_minimal_count_in_a_feasible_order() -> None:
    """The rounds' re-solve (solve(count_only=True)): the same proven station count as the full
    solve, no cycle search, stations in an order that obeys the N_s rule."""
    from lrplan.model.kinematics import motion_of
    from lrplan.solve.feasibility import is_feasible
    from lrplan.solve.flow import solve

    cell = _ends_cell()
    conf = grid(cell, z_step_mm=100.0, theta_step_deg=20.0)
    vis = compute_visibility(cell, conf)
    motion = motion_of(cell, conf)
    full = solve(vis.coverage, vis.spheres, cell.n_s, motion, clock=frozen)
    quick = solve(vis.coverage, vis.spheres, cell.n_s, motion, count_only=True, clock=frozen)
    assert full.stations_proven and quick.stations_proven and quick.status == full.status
    assert quick.n_stations == full.n_stations >= 2 and quick.unreachable == full.unreachable
    assert quick.stats["cycle"]["search"] == "none (count only)" and not quick.cycle_time_proven
    assert vis.coverage[quick.stations].any(axis=0).sum() == vis.coverage[full.stations].any(axis=0).sum()
    sph = vis.spheres[quick.stations]
    seen = sph[0].copy()
    for row in sph[1:]:  # each station re-measures N_s spheres measured before
        assert (row & seen).sum() >= cell.n_s
        seen |= row
    assert is_feasible(sph, cell.n_s) and quick.cycle_time_s >= full.cycle_time_s - 1e-9


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**32 - 1), st.lists(st.integers(0, 12), min_size=1, max_size=5))
def test_the_maximal_configurations_tracked_over_rounds_are_those_of_all(seed: int, batches: list[int]
                                                                         ) -> None:
    """The rounds keep the maximal rows (features ∪ spheres, a row seeing < N_s spheres
    empty) from one dominance pass per round: after every round they are exactly the
    maximal rows of all configurations so far (brute force: a strict superset, or an
    equal earlier row), and a round's count of new combinations is what
    adds_new_combination gives against the maximal rows before it."""
    from lrplan.sampling.adaptive import _Samples, adds_new_combination
    from lrplan.visibility.engine import Visibility

    rng = np.random.default_rng(seed)
    cell = validate_cell(simple_cell(spheres=_spheres((-60.0, -20.0, 20.0, 60.0))))
    n_f = len(cell.features)

    def vis(n: int) -> Visibility:
        # few bits per row, so that subsets, supersets and repeats all occur
        cov, sph = rng.random((n, n_f)) < 0.3, rng.random((n, len(cell.spheres))) < 0.7
        conf = Configurations(rng.uniform(0, 500, n), rng.uniform(0, 360, n), 0, 0)
        return Visibility(conf, cov, sph, np.zeros((n, n_f), np.float32), np.zeros((n, n_f), np.uint8),
                          np.zeros(sph.shape, np.uint8))

    def maximal(rows: np.ndarray) -> np.ndarray:
        out = np.ones(len(rows), dtype=bool)
        for i in range(len(rows)):
            for j in range(len(rows)):
                inside = bool(np.all(rows[i] <= rows[j]))
                if i != j and inside and (not np.array_equal(rows[i], rows[j]) or j < i):
                    out[i] = False
        return out

    first = vis(6)
    s = _Samples(cell, first, np.ones(6), np.ones(6), np.zeros(6, np.uint8), np.zeros(6, dtype=bool),
                 None, None, (1.0, 1.0))  # type: ignore[arg-type]
    s.maximal = maximal(s.rows(first))
    for n in batches:
        new = vis(n)
        old_rows = s.rows(s.vis, np.flatnonzero(s.maximal))
        expected_fresh = int(adds_new_combination(old_rows, s.rows(new)).sum())
        fresh = s.add(new, np.ones(n), np.ones(n), np.ones(n, np.uint8))
        assert fresh == expected_fresh
        np.testing.assert_array_equal(s.maximal, maximal(s.rows(s.vis)))
