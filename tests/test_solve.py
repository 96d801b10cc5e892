"""The solve flow (Figure 3) against brute force over all subsets and orders."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from _brute import (
    brute_orderer,
    coverable_target,
    feasible_sets,
    members,
    min_cycle,
    min_stations,
    order_ok,
    random_instance,
)
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from lrplan.errors import SolverError
from lrplan.model.kinematics import Motion
from lrplan.solve.feasibility import SEEN_BY_NONE, SEPARATE_CHAIN, UNREACHABLE
from lrplan.solve.flow import EMPTY, INTERRUPTED, OPTIMAL, TIME_LIMIT, solve


def _frozen() -> float:
    """A clock that never moves: the time limit never passes, so a status asserted below
    cannot depend on how fast or loaded the machine is."""
    return 0.0


def _motion(n: int, seed: int = 0, per_sphere: float = 1.0) -> Motion:
    rng = np.random.default_rng(seed)
    return Motion(rng.uniform(0, 1000, n), rng.uniform(-180, 180, n), time_per_sphere_s=per_sphere,
                  time_per_point_s=0.5)


def _check_program(sol, cov, sph, n_s) -> None:  # type: ignore[no-untyped-def]
    order = tuple(sol.stations.tolist())
    assert len(set(order)) == len(order)
    assert order_ok(sph, order, n_s), "the N_s rule (union of all spheres so far) is violated"
    covered = cov[list(order)].any(axis=0) if order else np.zeros(cov.shape[1], dtype=bool)
    assert (covered == sol.covered).all()
    missing = ~covered & cov.any(axis=0)
    for k in np.flatnonzero(missing):
        assert int(k) in sol.unreachable
    for k in np.flatnonzero(~cov.any(axis=0)):
        assert sol.unreachable[int(k)] == SEEN_BY_NONE


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("use_sequence", [False, True])
def test_stations_and_cycle_time_match_brute_force(seed: int, use_sequence: bool) -> None:
    rng = np.random.default_rng(3000 + seed)
    done = 0
    for _ in range(12):
        cov, sph, n_s, motion = random_instance(rng, n_max=10)
        target = coverable_target(cov, sph, n_s)
        m = min_stations(cov, sph, n_s, target)
        sol = solve(cov, sph, n_s, motion, time_limit_s=30.0,
                    orderer=None if use_sequence else brute_orderer, clock=_frozen)
        _check_program(sol, cov, sph, n_s)
        if m is None:
            continue
        assert sol.status in (OPTIMAL, EMPTY)
        assert sol.n_stations == m and sol.stations_proven and sol.station_lower_bound == m
        if m:
            best = min_cycle(cov, sph, n_s, target, m, motion) + 0.5 * target.sum()
            assert sol.cycle_time_s == pytest.approx(best, abs=1e-6)
            # the lexicographic optimum is proven: bound met, parts add up
            assert sol.cycle_time_proven and sol.cycle_gap == 0.0
            assert sol.cycle_lower_bound_s == pytest.approx(best, abs=1e-6)
            assert sol.stats["cycle"]["cycle_time_proven"]  # type: ignore[index]
            assert sol.sequence_proven
            assert sol.cycle_time_s == pytest.approx(
                sol.travel_time_s + sol.calibration_s + sol.measuring_s, abs=1e-9)
        assert not sol.unreachable or sol.partial
        done += 1
    assert done >= 6


@pytest.mark.parametrize("method", ["active_after", "active_once"])
def test_paper_methods_give_the_same_count(method: str) -> None:
    rng = np.random.default_rng(77)
    for _ in range(8):
        cov, sph, n_s, motion = random_instance(rng, n_max=10)
        a = solve(cov, sph, n_s, motion, time_limit_s=30.0, orderer=brute_orderer)
        b = solve(cov, sph, n_s, motion, method=method, time_limit_s=30.0, orderer=brute_orderer)
        assert a.n_stations == b.n_stations and b.stations_proven
        assert b.method == method
        _check_program(b, cov, sph, n_s)


def test_separate_chains_keep_the_larger_one() -> None:
    # two sphere chains that cannot join: {0,1,2} and {3,4,5} (n_s = 3)
    sph = np.array([[1, 1, 1, 0, 0, 0], [1, 1, 1, 0, 0, 0], [0, 0, 0, 1, 1, 1]], dtype=bool)
    cov = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]], dtype=bool)
    sol = solve(cov, sph, 3, _motion(3), time_limit_s=10.0, orderer=brute_orderer)
    assert sorted(sol.stations.tolist()) == [0, 1]
    assert sol.unreachable == {2: SEPARATE_CHAIN, 3: SEEN_BY_NONE} and sol.partial
    # brute force: the largest coverage of any feasible set is 2 features
    best = max(cov[members(m, 3)].any(axis=0).sum() for m in feasible_sets(sph, 3) if m)
    assert sol.covered.sum() == best


def test_unreachable_and_empty() -> None:
    sph = np.array([[1, 1, 0], [1, 1, 0]], dtype=bool)          # nobody sees 3 spheres
    cov = np.array([[1, 0], [0, 0]], dtype=bool)
    sol = solve(cov, sph, 3, _motion(2), time_limit_s=5.0)
    assert sol.status == EMPTY and sol.n_stations == 0
    assert sol.unreachable == {0: UNREACHABLE, 1: SEEN_BY_NONE}
    sol = solve(np.zeros((2, 3), dtype=bool), np.ones((2, 4), dtype=bool), 3, _motion(2))
    assert sol.status == EMPTY and sol.unreachable == {0: SEEN_BY_NONE, 1: SEEN_BY_NONE,
                                                       2: SEEN_BY_NONE}


def test_bad_input_is_a_solver_error() -> None:
    with pytest.raises(SolverError, match="one row per configuration"):
        solve(np.zeros((3, 2), dtype=bool), np.zeros((2, 2), dtype=bool), 3, _motion(3))
    with pytest.raises(SolverError, match="motion has"):
        solve(np.zeros((3, 2), dtype=bool), np.zeros((3, 2), dtype=bool), 3, _motion(4))
    with pytest.raises(SolverError, match="choose one of"):
        solve(np.zeros((3, 2), dtype=bool), np.zeros((3, 2), dtype=bool), 3, _motion(3),
              method="nope")


def _larger_instance(seed: int, n: int = 300, f: int = 250) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    cov = rng.random((n, f)) < 0.04
    cov[rng.integers(0, n, f), np.arange(f)] = True
    sph = rng.random((n, 6)) < 0.65
    return cov, sph


def test_time_limit_gives_a_valid_program() -> None:
    cov, sph = _larger_instance(1)
    sol = solve(cov, sph, 3, _motion(len(cov)), time_limit_s=0.3)
    _check_program(sol, cov, sph, 3)
    assert sol.n_stations > 0
    assert sol.status in (TIME_LIMIT, OPTIMAL)
    assert sol.station_lower_bound <= sol.n_stations
    if sol.status == TIME_LIMIT:
        assert not sol.stations_proven and sol.station_gap >= 0
    else:
        assert sol.stations_proven and sol.station_gap == 0


def test_keyboard_interrupt_returns_the_incumbent() -> None:
    cov, sph = _larger_instance(2, n=60, f=40)
    calls = {"n": 0}

    def impatient(spheres, travel, n_s, *, time_limit_s=10.0):  # type: ignore[no-untyped-def]
        calls["n"] += 1
        raise KeyboardInterrupt

    sol = solve(cov, sph, 3, _motion(len(cov)), time_limit_s=20.0, orderer=impatient)
    assert calls["n"] == 1 and sol.status == INTERRUPTED
    _check_program(sol, cov, sph, 3)
    assert sol.n_stations > 0


def test_stations_are_original_indices() -> None:
    # duplicate configurations and padding rows: indices must refer to the input rows
    cov, sph = _larger_instance(3, n=40, f=30)
    pad = 25
    cov2 = np.concatenate([np.zeros((pad, cov.shape[1]), dtype=bool), cov, cov])
    sph2 = np.concatenate([np.ones((pad, 6), dtype=bool), sph, sph])
    sol = solve(cov2, sph2, 3, _motion(len(cov2)), time_limit_s=20.0)
    _check_program(sol, cov2, sph2, 3)
    weak = sph2.sum(axis=1) < 3          # the only configurations no chain reaches
    only_weak = cov2.any(axis=0) & ~cov2[~weak].any(axis=0)
    assert sol.covered[cov2.any(axis=0) & ~only_weak].all()
    assert {k for k, r in sol.unreachable.items() if r == UNREACHABLE} == \
        set(np.flatnonzero(only_weak).tolist())


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), n_s=st.integers(1, 3), density=st.floats(0.3, 0.9))
def test_property_rule_and_coverage(seed: int, n_s: int, density: float) -> None:
    rng = np.random.default_rng(seed)
    n, f, s = int(rng.integers(1, 25)), int(rng.integers(0, 20)), int(rng.integers(3, 7))
    cov = rng.random((n, f)) < 0.2
    sph = rng.random((n, s)) < density
    sol = solve(cov, sph, n_s, _motion(n, seed), time_limit_s=10.0)
    _check_program(sol, cov, sph, n_s)
    # every feature some reachable chain covers is covered, unless reported
    if n <= 12:
        target = coverable_target(cov, sph, n_s)
        if min_stations(cov, sph, n_s, target) is not None:
            assert sol.covered[target].all()
    assert set(sol.unreachable.values()) <= {SEEN_BY_NONE, UNREACHABLE, SEPARATE_CHAIN}


def test_real_ctrl_c_during_a_mip(shared) -> None:  # type: ignore[no-untyped-def]
    """SIGINT while HiGHS works on a hard cover: the flow returns its incumbent."""
    import os
    import signal
    import threading
    import time

    from _brute import read_orlib

    cov, _ = read_orlib(shared.path("data", "setcover", "scpcyc06.txt"))
    sph = np.ones((cov.shape[0], 4), dtype=bool)
    timer = threading.Timer(1.5, lambda: os.kill(os.getpid(), signal.SIGINT))
    t0 = time.perf_counter()
    timer.start()
    try:
        sol = solve(cov, sph, 3, _motion(cov.shape[0]), time_limit_s=120.0)
    finally:
        timer.cancel()
    assert time.perf_counter() - t0 < 30.0
    assert sol.status == INTERRUPTED and not sol.stations_proven
    assert sol.covered.all() and sol.n_stations >= 60 and sol.station_lower_bound <= 60
    _check_program(sol, cov, sph, 3)


def test_shielded_example_cell_chains_and_active_after_agree() -> None:
    """A generated cell with shielded spheres (the N_s rule binds) through the whole flow."""
    from example_cells import generate_cell
    from lrplan.model.kinematics import grid
    from lrplan.visibility.engine import compute_visibility

    cell = generate_cell(233_000, "custom", features=200, sphere_shields=True)
    conf = grid(cell, n_z=20, n_theta=20)
    vis = compute_visibility(cell, conf)
    motion = Motion(conf.z_mm, conf.theta_deg, time_per_sphere_s=8.0, time_per_point_s=0.7)
    sols = {m: solve(vis.coverage, vis.spheres, cell.n_s, motion, method=m, time_limit_s=60.0)
            for m in ("chains", "active_after")}
    for sol in sols.values():
        assert sol.stations_proven and not sol.partial
        _check_program(sol, vis.coverage, vis.spheres, cell.n_s)
    assert len(sols["chains"].stations) == len(sols["active_after"].stations)
    assert sols["chains"].station_lower_bound == len(sols["chains"].stations)


# ------------------------------------------------------------------ truthful stops

@pytest.mark.parametrize("stop", ["interrupt", "time_limit"])
@pytest.mark.parametrize("after", [1, 2, 3, 4])
def test_a_stop_after_each_phase_is_reported_truthfully(stop: str, after: int) -> None:
    """Ctrl-C or the time limit right after phase ``after``: the next phase is named, the
    program (when there is one) obeys the rule, nothing unproven is claimed."""
    from lrplan.solve.flow import PHASES

    cov, sph = _larger_instance(4, n=80, f=60)
    limit = 5.0
    now = [0.0]                             # the solve's clock, moved only by this test

    def progress(done: int, total: int) -> None:
        if done == after:
            if stop == "interrupt":
                raise KeyboardInterrupt
            now[0] = limit + 0.05           # the limit passes while this phase reports

    sol = solve(cov, sph, 3, _motion(len(cov)), time_limit_s=limit, progress=progress,
                clock=lambda: now[0])
    assert sol.status == (INTERRUPTED if stop == "interrupt" else TIME_LIMIT)
    # the clock is read from the bound phase on (pruning always runs: the first program)
    assert sol.stopped_in == PHASES[max(after, 2) if stop == "time_limit" else after]
    assert not sol.cycle_time_proven
    if after == 1 and stop == "interrupt":  # before pruning: no program yet, and it says so
        assert sol.n_stations == 0 and not sol.stations_proven
        assert sol.stats["note"] == "stopped before any program was found"
    else:
        _check_program(sol, cov, sph, 3)
        assert sol.n_stations > 0 and sol.station_lower_bound <= sol.n_stations
        assert sol.cycle_lower_bound_s <= sol.cycle_time_s
    assert sol.stations_proven == (after >= 4)


def test_the_same_input_gives_the_same_solution() -> None:
    """Two runs: identical stations, bounds and statistics (timings aside)."""
    cov, sph = _larger_instance(5, n=120, f=80)
    a, b = (solve(cov, sph, 3, _motion(len(cov), 5), time_limit_s=60.0, clock=_frozen) for _ in range(2))

    assert a.status == b.status == OPTIMAL
    # the phases, and inside the cycle phase the N_s-rule tour bound's share (it ran: gap open)
    assert set(a.timings_s) == {"reachability", "pruning", "bound", "exact", "cycle_time",
                                "cycle_time_chain_floor", "total"}
    assert a.stations.tolist() == b.stations.tolist()
    assert (a.cycle_time_s, a.cycle_lower_bound_s, a.cycle_time_proven) == \
        (b.cycle_time_s, b.cycle_lower_bound_s, b.cycle_time_proven)
    assert a.stats == b.stats                 # no clock readings in the statistics


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1))
def test_property_lexicographic_optimum_and_valid_cycle_bound(seed: int) -> None:
    """Random small cells: the station count is the brute-force minimum, the cycle bound
    never exceeds the brute-force shortest cycle, and a proven cycle is that cycle."""
    rng = np.random.default_rng(seed)
    cov, sph, n_s, motion = random_instance(rng, n_max=8)
    target = coverable_target(cov, sph, n_s)
    m = min_stations(cov, sph, n_s, target)
    sol = solve(cov, sph, n_s, motion, time_limit_s=30.0)
    _check_program(sol, cov, sph, n_s)
    if m is None or m == 0:
        return
    assert sol.n_stations == m and sol.stations_proven
    best = min_cycle(cov, sph, n_s, target, m, motion) + 0.5 * target.sum()
    assert sol.cycle_lower_bound_s <= best + 1e-6 <= sol.cycle_time_s + 2e-6
    if sol.cycle_time_proven:
        assert sol.cycle_time_s == pytest.approx(best, abs=1e-6)


def test_measuring_is_points_times_time_per_point() -> None:
    """One definition: a feature of p points takes p × time per point."""
    cov = np.array([[1, 0, 0], [0, 1, 1]], dtype=bool)
    sph = np.ones((2, 4), dtype=bool)
    motion = Motion(np.array([0.0, 100.0]), np.array([10.0, 20.0]), time_per_sphere_s=2.0,
                    time_per_point_s=0.5, points_per_feature=np.array([1, 4, 2]))
    sol = solve(cov, sph, 3, motion, time_limit_s=10.0)
    assert sol.measuring_s == pytest.approx(0.5 * 7)
    assert sol.calibration_s == pytest.approx(2.0 * 8)
    assert sol.cycle_time_s == pytest.approx(sol.travel_time_s + sol.calibration_s + sol.measuring_s)


# ------------------------------------------------------------------ the CLI says the same

def _demo_cell() -> str:
    from lrplan.app.example import example_cell_path

    return str(example_cell_path())


def test_cli_time_limit_cutting_the_cycle_phase_exits_3_with_the_gap(
        tmp_path, capsys, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """`lrplan plan` on the demo cell, the time limit passing inside the cycle search (made
    slow here): exit 3, stations proven, the cycle with its bound and gap, also in the file."""
    import json
    import time

    from lrplan import exporters
    from lrplan.app import cli
    from lrplan.solve import cycle

    slow = cycle._improve

    def improve_slowly(*args, **kwargs):  # type: ignore[no-untyped-def]
        time.sleep(1.2)
        return slow(*args, **kwargs)

    monkeypatch.setattr(cycle, "_improve", improve_slowly)
    out = tmp_path / "program.json"
    code = cli.main(["plan", _demo_cell(), "--time-limit", "1", "--json", "-o", str(out)])
    summary = json.loads(capsys.readouterr().out)
    assert code == 3
    assert summary["status"] == "time_limit" and summary["stopped_in"] == "cycle_time"
    assert summary["stations_proven"] and not summary["cycle_time_proven"]
    assert 0 < summary["cycle_lower_bound_s"] <= summary["cycle_time_s"]
    assert summary["proof"].startswith("stations proven minimal; cycle time within")
    assert "proven optimal" not in summary["proof"]
    program = exporters.read(out)
    assert program.status == "time_limit" and not program.cycle_time_proven
    # the file holds times to 0.01 s
    assert program.cycle_lower_bound_s == pytest.approx(summary["cycle_lower_bound_s"], abs=0.006)
    assert program.cycle_s == pytest.approx(program.travel_s + program.calibration_s +
                                            program.measuring_s, abs=0.02)


def test_cli_tiny_time_limit_never_claims_a_proof() -> None:
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "lrplan.app.cli", "plan", _demo_cell(), "--time-limit",
                        "0.001"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 3, r.stderr
    words = " ".join(r.stdout.split())
    assert "proven optimal" not in words and "stopped by the time limit" in words
    assert "stations: bound" in words


def test_demo_program_and_solution_agree_on_every_part() -> None:
    """Solution and Program price the cycle the same way (one measuring definition)."""
    from lrplan.app.pipeline import load, run
    from lrplan.assembly.program import check_program

    planned = run(load(_demo_cell()))
    sol, prog = planned.solution, planned.program
    assert prog.measuring_s == pytest.approx(sol.measuring_s, abs=1e-9)
    assert prog.calibration_s == pytest.approx(sol.calibration_s, abs=1e-9)
    assert prog.travel_s == pytest.approx(sol.travel_time_s, abs=1e-9)
    assert prog.cycle_s == pytest.approx(sol.cycle_time_s, abs=1e-9)
    assert sol.cycle_lower_bound_s <= sol.cycle_time_s and not check_program(prog)
    assert prog.cycle_lower_bound_s == pytest.approx(sol.cycle_lower_bound_s)


@pytest.mark.parametrize("max_nodes", [2, 1200])
def test_tour_floor_is_below_every_covering_tour(max_nodes: int) -> None:
    """The k-feature tour bound, exact or over grouped configurations, never exceeds the
    shortest travel of a minimal program (brute force over all sets and orders)."""
    from dataclasses import replace

    from lrplan.solve.cycle import _Rows, tour_floor_s

    rng = np.random.default_rng(91)
    checked = 0
    for _ in range(15):
        cov, sph, n_s, motion = random_instance(rng, n_max=8)
        motion = replace(motion, time_per_sphere_s=0.0)
        target = coverable_target(cov, sph, n_s)
        m = min_stations(cov, sph, n_s, target)
        if not m:
            continue
        rows = np.arange(cov.shape[0], dtype=np.int64)
        r = _Rows(cov[:, target], sph, rows, motion)
        floor = tour_floor_s(r, k=4, max_nodes=max_nodes)
        assert floor <= min_cycle(cov, sph, n_s, target, m, motion) + 1e-9
        checked += 1
    assert checked >= 5


def test_cli_json_is_the_same_on_every_run(capsys) -> None:  # type: ignore[no-untyped-def]
    """Two `lrplan plan --json` runs of the demo cell: the same JSON but the timings."""
    import json

    from lrplan.app import cli

    runs = []
    for _ in range(2):
        assert cli.main(["plan", _demo_cell(), "--json"]) == 0
        d = json.loads(capsys.readouterr().out)
        d.pop("timings")
        runs.append(d)
    assert runs[0] == runs[1]
    assert runs[0]["stations_proven"] and runs[0]["cycle_lower_bound_s"] <= runs[0]["cycle_time_s"]


def test_the_rule_abiding_tour_bound_proves_a_detour_the_sweeps_miss() -> None:
    """Near and far stations share one sphere of N_s = 3, so the shortest program detours
    through the bridge at θ 90° (28 s; the axis sweeps only give 20 s). 20 more bridges
    far away make > 16 candidates (no enumeration): the N_s-rule tour bound proves it."""
    n = 23
    cov = np.zeros((n, 2), dtype=bool)
    cov[0, 0] = cov[1, 1] = True
    sph = np.zeros((n, 5), dtype=bool)
    sph[0, :3] = True
    sph[1, 2:] = True
    sph[2:] = True
    z = np.concatenate([[100.0, 1000.0, 100.0], np.full(n - 3, 3000.0)])
    theta = np.concatenate([[0.0, 0.0, 90.0], np.linspace(-170.0, 170.0, n - 3)])
    motion = Motion(z, theta, speed_mm_s=100.0, speed_deg_s=10.0, time_per_point_s=0.5)
    sol = solve(cov, sph, 3, motion, time_limit_s=60.0)
    assert sol.n_stations == 3 and sol.stations_proven
    assert sol.travel_time_s == pytest.approx(28.0)
    cyc = sol.stats["cycle"]
    assert cyc["candidate_configurations"] > 16 and cyc["travel_floor_s"] == pytest.approx(20.0)
    assert cyc["chain_floor"] in ("met", "covered")
    assert sol.cycle_time_proven and sol.cycle_lower_bound_s == pytest.approx(sol.cycle_time_s)
    assert "cycle_time_chain_floor" in sol.timings_s
    # a quick cycle search (adaptive sampling's rounds): the same count, no tour bound
    quick = solve(cov, sph, 3, motion, time_limit_s=60.0, quick_cycle=True)
    assert quick.n_stations == sol.n_stations and quick.stations_proven
    assert quick.cycle_time_s >= sol.cycle_time_s and quick.cycle_lower_bound_s < sol.cycle_lower_bound_s
    assert not quick.cycle_time_proven and "cycle_time_chain_floor" not in quick.timings_s


def test_reordered_swaps_keep_programs_valid_and_only_ever_shorten() -> None:
    """From every covering N_s-feasible set of the minimal size on small random cells:
    a re-ordered swap, when it finds one, returns a covering, rule-abiding order of the
    same size with a strictly shorter cycle; the brute-force optimum is never beaten."""
    from itertools import combinations

    from lrplan.solve.cycle import Effort, _reordered_swap, _Rows, price
    from lrplan.solve.sequence import order_stations

    rng = np.random.default_rng(17)
    found = 0
    for _ in range(12):
        cov, sph, n_s, motion = random_instance(rng, n_max=7)
        target = coverable_target(cov, sph, n_s)
        m = min_stations(cov, sph, n_s, target)
        if not m or m < 2:
            continue
        best = min_cycle(cov, sph, n_s, target, m, motion)
        r = _Rows(cov[:, target], sph, np.arange(cov.shape[0], dtype=np.int64), motion)
        for sub in combinations(range(cov.shape[0]), m):
            rows = np.array(sub, dtype=np.int64)
            if not cov[rows][:, target].any(axis=0).all() or \
                    not any(order_ok(sph, p, n_s) for p in itertools.permutations(sub)):
                continue
            start = price(rows, sph[rows], n_s, motion, order_stations, 0.0, 10.0)
            got = _reordered_swap(r, rows[_order_of(rows, start.stations)], n_s, 0.0, start.cycle_s,
                                  lambda: None, Effort.for_stations(m))
            if got is None:
                continue
            p, order = got
            found += 1
            assert len(order) == m and cov[order][:, target].any(axis=0).all()
            assert order_ok(sph, tuple(order.tolist()), n_s)
            assert p.cycle_s < start.cycle_s and p.cycle_s >= best - 1e-9
    assert found >= 3


def _order_of(rows: np.ndarray, ordered: np.ndarray) -> np.ndarray:
    return np.array([int(np.flatnonzero(rows == c)[0]) for c in ordered], dtype=np.int64)


def _many_stations(seed: int, n_z: int = 10, n_theta: int = 24, f: int = 240
                   ) -> tuple[np.ndarray, np.ndarray, Motion]:
    """A grid cell (n_z × n_theta configurations) whose features are each seen from a
    small window of it, six spheres each seen over ~150° of θ: 20+ stations."""
    rng = np.random.default_rng(seed)
    zi, ti = np.meshgrid(np.arange(n_z), np.arange(n_theta), indexing="ij")
    zi, ti = zi.ravel(), ti.ravel()
    cz, ct = rng.integers(0, n_z, f), rng.integers(0, n_theta, f)
    wz, wt = rng.integers(0, 2, f), rng.integers(0, 2, f)
    dt = np.abs((ti[:, None] - ct[None, :] + n_theta // 2) % n_theta - n_theta // 2)
    cov = (np.abs(zi[:, None] - cz[None, :]) <= wz[None, :]) & (dt <= wt[None, :])
    centre = np.arange(6) * n_theta / 6
    ds = np.abs((ti[:, None] - centre[None, :] + n_theta / 2) % n_theta - n_theta / 2)
    sph = ds <= 0.21 * n_theta
    motion = Motion(zi * 100.0, ti * 360.0 / n_theta - 180.0, speed_mm_s=80.0, speed_deg_s=7.5,
                    time_per_sphere_s=8.0, time_per_point_s=0.7)
    return cov, sph, motion


def test_cycle_search_effort_is_counted_not_timed(monkeypatch: pytest.MonkeyPatch) -> None:
    """A cell of 20+ stations: two runs give the same program, bounds and statistics, and so
    does a run on a machine 1,000 × slower (every clock the solve could read runs 1,000 ×
    faster: a clock-set budget would stop far earlier there)."""
    import time

    cov, sph, motion = _many_stations(2)
    a, b = (solve(cov, sph, 3, motion, time_limit_s=1e7) for _ in range(2))
    real = time.perf_counter
    t0 = real()

    def slow() -> float:
        return t0 + 1000.0 * (real() - t0)

    monkeypatch.setattr(time, "perf_counter", slow)
    c = solve(cov, sph, 3, motion, time_limit_s=1e7, clock=slow)
    monkeypatch.undo()
    assert a.n_stations >= 15 and a.stats["cycle"]["search_orders"] > 0
    for other in (b, c):
        assert other.stations.tolist() == a.stations.tolist()
        assert (other.cycle_time_s, other.cycle_lower_bound_s, other.cycle_time_proven) == \
            (a.cycle_time_s, a.cycle_lower_bound_s, a.cycle_time_proven)
        assert other.stats == a.stats
    _check_program(a, cov, sph, 3)
    assert a.cycle_lower_bound_s <= a.cycle_time_s


def test_polish_price_gives_a_real_order_exact_where_cheap() -> None:
    """The cycle phase's start beyond Held-Karp (``polish_price``): a feasible order whose
    travel and calibration are its own; up to 12 stations the exact shortest one."""
    from lrplan.solve.bits import pack_rows
    from lrplan.solve.cycle import polish_price
    from lrplan.solve.sequence import held_karp, tour_costs

    rng = np.random.default_rng(4)
    checked = 0
    for n in (6, 9, 12, 15, 24):
        for _ in range(6):
            sph = rng.random((n, 6)) < 0.8
            motion = _motion(n, seed=int(rng.integers(1 << 30)), per_sphere=2.0)
            st = np.arange(n, dtype=np.int64)
            got = polish_price(st, sph, 3, motion, 7.0)
            exact = held_karp(pack_rows(sph), motion.travel(st), 3) if n <= 15 else None
            if got is None:             # no order obeys the rule
                assert n > 15 or exact is None
                continue
            order = got.stations
            assert sorted(order.tolist()) == list(range(n))
            assert order_ok(sph, tuple(order.tolist()), 3)
            travel = motion.travel(order)
            assert got.travel_s == pytest.approx(float(tour_costs(np.arange(n)[None], travel)[0]))
            assert got.calibration_s == pytest.approx(2.0 * sph.sum())
            assert got.measuring_s == 7.0
            if exact is not None:
                assert got.travel_s >= exact[1] - 1e-9
                if n <= 12:
                    assert got.sequence_proven and got.travel_s == pytest.approx(exact[1])
            checked += 1
    assert checked >= 12
