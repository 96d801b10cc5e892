"""The trade-off sweep: no real clock decides a row's statuses (its plans and the
common-feature re-solves read the clock they are given, or the planning default's)."""

from __future__ import annotations

import pytest
from cells import simple_cell


class CountingClock:
    """A frozen clock that counts its reads: the time limit is never reached, and the
    test sees who read it."""

    def __init__(self) -> None:
        self.reads = 0

    def __call__(self) -> float:
        self.reads += 1
        return 0.0


def test_every_row_and_re_solve_reads_the_clock_given() -> None:
    from lrplan.app import sweep

    clock = CountingClock()
    planned = [sweep.plan_row(simple_cell(), d, 6, time_limit_s=0.5, clock=clock) for d in (20.0, 45.0)]
    after_rows = clock.reads
    assert after_rows > 0
    rows = sweep.finish_rows(planned, time_limit_s=0.5, clock=clock)
    assert clock.reads > after_rows  # the common-feature re-solves read it too
    # a frozen clock: every status follows from the work done, here all proven within 0.5 s "of it"
    assert all(r["proven"] and r["status"] == "optimal" for r in rows)
    assert all(r["proven_common"] and r["stations_common"] <= r["stations"] for r in rows)


def test_the_re_solve_s_default_clock_is_the_planning_default(monkeypatch: pytest.MonkeyPatch) -> None:
    from lrplan.app import pipeline, sweep

    clock = CountingClock()
    monkeypatch.setitem(pipeline.PLAN_DEFAULTS, "clock", clock)  # type: ignore[misc]
    rows = sweep.sweep(simple_cell(), deltas_deg=[30.0], samples_per_axis=[6], time_limit_s=0.5)
    planned_reads = clock.reads
    assert planned_reads > 0 and rows[0]["proven_common"] and rows[0]["proven"]
    row = sweep.plan_row(simple_cell(), 30.0, 6, time_limit_s=0.5)
    before = clock.reads
    sweep.common_stations(row, list(row.covered), time_limit_s=0.5)
    assert clock.reads > before
