"""The plan run a host's modal loop drives (lrplan.hosts.planrun.PlanRun), with real plans and no
host: the planning thread is held at a chosen progress step (a gate) so that a cancel lands
where it must. The same machine inside Blender: tests/test_hosts.py (the add-on's modal())."""

from __future__ import annotations

import threading
import time

import lrplan
import pytest
from lrplan.app.example import example_cell
from lrplan.hosts.planrun import (
    CANCELLED,
    CANCELLING,
    FAILED,
    FINISHED,
    RUNNING,
    PlanRun,
    RunStep,
    overall_percent,
)


class Gate:
    """Holds the planning thread at its first (phase, done ≥ at) report until released."""

    def __init__(self, phase: str, at: int) -> None:
        self.phase, self.at = phase, at
        self.reached, self.released = threading.Event(), threading.Event()

    def __call__(self, phase: str, done: int, total: int) -> None:
        if phase == self.phase and done >= self.at and not self.reached.is_set():
            self.reached.set()
            self.released.wait(300)


def _drive(run: PlanRun, gate: Gate, cancel: bool) -> list[RunStep]:
    steps = [run.tick()]
    while not gate.reached.is_set() and not run.job.done():
        time.sleep(0.01)
        steps.append(run.tick())
    steps.append(run.tick())
    if cancel:
        steps.append(run.cancel())
        steps.append(run.cancel())  # twice: still one cancel
    gate.released.set()
    while not steps[-1].over:
        time.sleep(0.02)
        steps.append(run.tick())
    return steps


@pytest.fixture(scope="module")
def reference() -> lrplan.Program:
    return lrplan.plan(example_cell(), time_limit_s=60)


def test_cancel_in_the_solve_keeps_the_best_program(reference: lrplan.Program) -> None:
    gate = Gate("solve", 2)  # after pruning: a greedy program exists
    run = PlanRun(lrplan.plan_async(example_cell(), time_limit_s=60, progress=gate))
    steps = _drive(run, gate, cancel=True)
    percents = [s.percent for s in steps]
    assert percents == sorted(percents) and len(set(percents)) >= 3 and percents[-1] == 100
    assert {s.phase for s in steps} >= {"visibility", "solve"}
    held = [s for s in steps if s.state == CANCELLING]
    assert held and held[0].status == "solve 2/5 (cancelling)" and not held[0].over
    end = steps[-1]
    assert end.state == FINISHED and run.state == FINISHED and end.program is not None
    assert end.program.status == "interrupted"
    assert end.program.n_stations >= reference.n_stations >= end.program.station_lower_bound
    gap = end.program.n_stations - end.program.station_lower_bound
    assert f"gap {gap}, interrupted" in end.status
    assert lrplan.assembly.program.check_program(end.program) == []
    assert run.tick() is end and run.cancel() is end  # over: the last step again


def test_cancel_before_the_solve_has_no_program() -> None:
    gate = Gate("visibility", 1)
    run = PlanRun(lrplan.plan_async(example_cell(), time_limit_s=60, progress=gate))
    steps = _drive(run, gate, cancel=True)
    assert [s.state for s in steps[:-1]].count(RUNNING) >= 1
    end = steps[-1]
    assert end.state == CANCELLED and end.program is None
    assert end.status.startswith("cancelled during visibility: no program yet")


def test_uncancelled_run_gives_the_plan(reference: lrplan.Program) -> None:
    gate = Gate("", 0)
    run = PlanRun(lrplan.plan_async(example_cell(), time_limit_s=60, progress=gate))
    end = _drive(run, gate, cancel=False)[-1]
    assert end.state == FINISHED and end.program is not None
    assert [(s.z_mm, s.theta_deg) for s in end.program.stations] == [
        (s.z_mm, s.theta_deg) for s in reference.stations
    ]
    assert "proven minimal" in end.status or "gap" in end.status


def test_a_failed_run_says_why() -> None:
    cell = example_cell()
    cell.features = []
    run = PlanRun(lrplan.plan_async(cell))
    while not run.job.done():
        time.sleep(0.01)
    end = run.tick()
    assert end.state == FAILED and "no features to inspect" in end.status and end.program is None


def test_the_progress_bar_spans_the_phases() -> None:
    assert overall_percent("visibility", 0, 100) == 5 and overall_percent("visibility", 100, 100) == 60
    assert overall_percent("solve", 0, 5) == 70 and overall_percent("solve", 5, 5) == 99
    assert overall_percent("unknown", 3, 4) == 0 and overall_percent("visibility", 9, 0) == 60
