"""Run inside Blender (``blender -b --python this -- OUT SITE``) or with ``bpy`` as a module: the
add-on's modal path with real plans of the scene of tests/hosts/blender_cell.py.

A background Blender has no event loop (no window: no timer, no modal handler), so the
operator's own ``modal()`` is called with the real context and TIMER / ESC events, on an
operator stand-in (bpy makes neither Events nor Operator instances from Python). The planning
thread is held at a chosen step (a progress gate) so that the cancel lands where it must:

- "solve": start → progress moves → Esc (cancelling) → finished: the best program so far
  (status interrupted, with its bound) drawn and kept for Export;
- "visibility": Esc before a program exists → cancelled, the last plan still drawn;
- no cancel: finished, the same program as planning with wait=True.

Writes OUT/modal.json."""

import json
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

sys.path.insert(0, str(Path(__file__).resolve().parent))
import blender_cell  # noqa: E402

args = blender_cell.script_arguments()
out = Path(args[0])
blender_cell.use_environment(args[1])

import bpy  # noqa: E402
from lrplan.hosts import blender as addon  # noqa: E402

scene, _made = blender_cell.build_scene(bpy, addon)


class Gate:
    """Holds the planning thread at its first (phase, done ≥ at) report until released."""

    def __init__(self, phase, at):
        self.phase, self.at = phase, at
        self.reached, self.released = threading.Event(), threading.Event()

    def __call__(self, phase, done, total):
        if phase == self.phase and done >= self.at and not self.reached.is_set():
            self.reached.set()
            self.released.wait(300)


def modal(op, kind):
    return sorted(addon.LRPLAN_OT_plan.modal(op, bpy.context, SimpleNamespace(type=kind)))


def drive(gate):
    """One run through the operator's modal() until it ends; the events' answers and what the UI
    showed (progress %, status line) after each."""
    reports = []
    op = SimpleNamespace(_run=addon.start_run(scene, progress=gate), _timer=None,
                         report=lambda kind, text: reports.append([sorted(kind), text]))
    seen, answers = [], []

    def event(kind):
        answers.append([kind, modal(op, kind)])
        seen.append([scene.lrplan_progress, scene.lrplan_status])
        return answers[-1][1]

    while True:
        if gate.phase and gate.reached.is_set() and not gate.released.is_set():
            event("TIMER")  # held at the gate: the phase it stopped in shows
            event("MOUSEMOVE")  # other events pass through to the UI
            event("ESC")
            gate.released.set()
        if event("TIMER") in (["FINISHED"], ["CANCELLED"]):
            break
        time.sleep(0.02)
    gate.released.set()
    program = addon.PROGRAMS.get(scene.name)
    coll = bpy.data.collections.get(addon.PLAN_COLLECTION)
    drawn = sorted([o.name, o["lrplan_z_mm"], o["lrplan_theta_deg"]] for o in coll.objects
                   if "." not in o.name) if coll else []
    return {"seen": seen, "answers": answers, "reports": reports, "state": op._run.state,
            "running": scene.name in addon.RUNS, "drawn": drawn,
            "program": None if program is None else {
                "status": program.status, "n": program.n_stations, "bound": program.station_lower_bound,
                "stations": [[s.z_mm, s.theta_deg] for s in program.stations]}}


reference = addon.plan_scene(scene, wait=True)
result = {"blender": bpy.app.version_string,
          "reference": {"n": reference.n_stations, "status": reference.status,
                        "stations": [[s.z_mm, s.theta_deg] for s in reference.stations]}}
result["solve"] = drive(Gate("solve", 2))  # after pruning: a greedy program exists
result["visibility"] = drive(Gate("visibility", 1))  # before any program
result["plain"] = drive(Gate("", 0))
(out / "modal.json").write_text(json.dumps(result, indent=1))
print("LRPLAN_MODAL", json.dumps(result)[:2000])
