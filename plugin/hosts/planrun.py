"""A plan run as a host's UI drives it: a state machine over :class:`lrplan.PlanJob`, no host import.

A host's modal loop (Blender's modal operator, a FreeCAD timer) owns one :class:`PlanRun`
and calls :meth:`PlanRun.tick` on every timer event and :meth:`PlanRun.cancel` when the
user presses Cancel or Esc; each returns a :class:`RunStep` with everything the UI shows:

    run = PlanRun(lrplan.plan_async(cell, time_limit_s=60))
    step = run.tick()              # on the UI's timer
    step.status, step.percent      # the status line and the progress bar (0–100, never backwards)
    if step.over:                  # FINISHED (step.program), CANCELLED or FAILED (step.status says why)
        ...

States::

    RUNNING ──cancel()──▶ CANCELLING
       │                      │
       └──── the job ends ────┴──▶ FINISHED   a program (after a cancel in the solve: the best
                                              found, status "interrupted", with its bound and gap)
                                   CANCELLED  cancelled before the solve: no program exists
                                   FAILED     the run raised (the message of its LrplanError)

The progress bar is one scale over the phases, so it does not jump back at a new phase:
load 0–5 %, visibility 5–60 %, adaptive sampling 5–70 %, solve 70–99 %, the program 100 %.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from ..app.cancel import Cancelled
from ..app.execution import PlanJob
from ..assembly.program import Program
from ..errors import LrplanError

log = logging.getLogger(__name__)

RUNNING, CANCELLING, FINISHED, CANCELLED, FAILED = "running", "cancelling", "finished", "cancelled", "failed"
#: the share of the progress bar each phase fills (start %, end %)
PHASE_SPANS: dict[str, tuple[int, int]] = {
    "queued": (0, 0), "load": (0, 5), "visibility": (5, 60), "adaptive": (5, 70), "solve": (70, 99),
    "export": (99, 99),
}


@dataclass(frozen=True)
class RunStep:
    """What the UI shows after one event: the state, the job's last (phase, done, total),
    the progress bar (percent), the status line, and at the end the program or the reason."""

    state: str
    phase: str
    done: int
    total: int
    percent: int
    status: str
    program: Program | None = None

    @property
    def over(self) -> bool:
        """The run has ended (the modal loop stops: FINISHED, CANCELLED or FAILED)."""
        return self.state in (FINISHED, CANCELLED, FAILED)


def overall_percent(phase: str, done: int, total: int) -> int:
    """The progress bar's percent for a phase's (done, total)."""
    lo, hi = PHASE_SPANS.get(phase, (0, 0))
    return int(lo + (hi - lo) * min(1.0, max(0.0, done / max(1, total))))


def program_summary(program: Program) -> str:
    """The status line of a planned program: stations, proven or bound and gap, status, cycle."""
    if program.stations_proven:
        proof = "proven minimal"
    else:
        bound = program.station_lower_bound
        proof = f"bound {bound}, gap {program.n_stations - bound}"
    return f"{program.n_stations} stations ({proof}, {program.status}), cycle {program.cycle_s:.0f} s"


class PlanRun:
    """The modal loop's state over one :class:`PlanJob` (see the module docstring)."""

    def __init__(self, job: PlanJob) -> None:
        self.job = job
        self.state = RUNNING
        self._percent = 0
        self._last: RunStep | None = None

    def cancel(self) -> RunStep:
        """The user cancels: the job is asked to stop (it keeps the best program if the solve
        has one); the run is CANCELLING until the job ends. Idempotent."""
        if self.state == RUNNING:
            self.job.cancel()
            self.state = CANCELLING
        return self.tick()

    def tick(self) -> RunStep:
        """One timer event: the job's progress, or its end (FINISHED/CANCELLED/FAILED)."""
        if self._last is not None and self._last.over:
            return self._last
        phase, done, total = self.job.progress
        self._percent = max(self._percent, overall_percent(phase, done, total))
        if not self.job.done():
            status = f"{phase} {done}/{total}" + (" (cancelling)" if self.state == CANCELLING else "")
            self._last = RunStep(self.state, phase, done, total, self._percent, status)
            return self._last
        self._last = self._ended(phase, done, total)
        self.state = self._last.state
        return self._last

    def _ended(self, phase: str, done: int, total: int) -> RunStep:
        try:
            program = self.job.result()
        except Cancelled:
            return RunStep(CANCELLED, phase, done, total, self._percent,
                           f"cancelled during {phase}: no program yet (one exists once the solve starts)")
        except LrplanError as exc:
            return RunStep(FAILED, phase, done, total, self._percent, str(exc))
        except Exception as exc:  # noqa: BLE001 - a bug in planning: shown, logged, the UI lives on
            log.exception("planning failed")
            return RunStep(FAILED, phase, done, total, self._percent, f"planning failed: {exc!r}")
        return RunStep(FINISHED, phase, done, total, 100, program_summary(program), program)


__all__ = ["CANCELLED", "CANCELLING", "FAILED", "FINISHED", "PHASE_SPANS", "RUNNING", "PlanRun", "RunStep",
           "overall_percent", "program_summary"]
