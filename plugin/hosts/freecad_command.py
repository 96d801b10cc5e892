"""The lrplan commands in FreeCAD's GUI: **Plan stations** and **Cancel planning** (workbench "lrplan").

Install the workbench (a toolbar and a menu with both commands) with
``python -m lrplan.hosts.freecad_install``; or, in FreeCAD's Python console or a macro:

    from lrplan.hosts import freecad_command
    freecad_command.register()               # FreeCADGui.addCommand for both commands
    FreeCADGui.runCommand("Lrplan_Plan")

*Plan stations* plans the active document: its shapes by role (lrplan.hosts.freecad), the
faces picked in the 3D view (Ctrl+click; each measured as what it is: lrplan.hosts.faces)
or, with none picked, the features file named in the document (``Meta["lrplan:features_file"]``,
a QIF/CSV/YAML), and the document's cell settings (``lrplan.hosts.freecad.set_document_settings``).
It plans in a worker thread (lrplan.plan_async) polled by a Qt timer through
lrplan.hosts.planrun.PlanRun: FreeCAD stays responsive, the status bar shows the phase and
percent; *Cancel planning* keeps the best program found (with its gap). At the end the
program goes to ``<document>-lrplan/program.lrp.xml`` and ``program.json`` beside the saved
document (else in the working directory) and every station is drawn (``Station_001`` …).

The logic is :func:`start` / :func:`finish` (and :func:`run_command`, which waits: freecadcmd,
scripts); the GUI glue (:class:`PlanCommand`, :class:`CancelCommand`, the timer) only adds
the selection and the status bar. This module imports without FreeCAD's GUI.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import FreeCAD
import lrplan
from lrplan.hosts import freecad
from lrplan.hosts.planrun import FINISHED, PlanRun, RunStep
from lrplan.hosts.scene import HostSettings

log = logging.getLogger(__name__)
COMMAND, CANCEL = "Lrplan_Plan", "Lrplan_Cancel"
FEATURES_KEY = "lrplan:features_file"
#: the runs going on in the GUI (with their timers: Qt must not collect them)
ACTIVE: list[tuple[CommandRun, Any]] = []


@dataclass
class CommandRun:
    """One run of the command: the document, the plan run the timer drives, the output folder."""

    doc: Any
    run: PlanRun
    out: Path


def default_out(doc: Any) -> Path:
    """``<document>-lrplan`` beside the saved document, else in the working directory."""
    if getattr(doc, "FileName", ""):
        saved = Path(doc.FileName)
        return saved.parent / f"{saved.stem}-lrplan"
    return Path.cwd() / f"{doc.Name}-lrplan"


def _features(doc: Any, selection: Sequence[Any],
              features: str | os.PathLike[str] | None) -> str | os.PathLike[str] | list[tuple[Any, int]]:
    picks = freecad.selection_picks(selection)
    if picks:
        return picks
    given = features or dict(getattr(doc, "Meta", None) or {}).get(FEATURES_KEY)
    if given:
        return given
    raise lrplan.CellError("no features: no faces are picked and the document names no features file",
                           where=f"document {doc.Name!r}",
                           hint=f"pick faces of the part (Ctrl+click in the 3D view), or set "
                                f"doc.Meta[{FEATURES_KEY!r}] to a QIF/CSV/YAML features file")


def start(doc: Any, selection: Sequence[Any] = (), *, features: str | os.PathLike[str] | None = None,
          out: str | os.PathLike[str] | None = None, settings: HostSettings | None = None,
          faces_as: str = "auto", **options: Any) -> CommandRun:
    """Build the document's cell (picked faces, else its features file) and start planning it;
    ``options`` go to :func:`lrplan.plan_async` (e.g. ``progress``). LrplanError when the cell
    is not plannable (it names what to fix)."""
    if doc is None:
        raise lrplan.LrplanError("no active document", hint="open or create the cell's document first")
    settings = settings or freecad.document_settings(doc)
    cell = freecad.document_cell(doc, features=_features(doc, selection, features), settings=settings,
                                 faces_as=faces_as)
    job = lrplan.plan_async(cell, **{"time_limit_s": settings.time_limit_s, "engine": settings.engine,
                                     **options})
    return CommandRun(doc, PlanRun(job), Path(out) if out is not None else default_out(doc))


def finish(crun: CommandRun, step: RunStep) -> list[Path]:
    """At the run's end: its program written and drawn (the files), or nothing (cancelled or
    failed before a program: ``step.status`` says why)."""
    if step.state != FINISHED or step.program is None:
        return []
    return freecad.write_program(crun.doc, step.program, crun.out)


def run_command(doc: Any, selection: Sequence[Any] = (), *, poll_s: float = 0.05,
                **kw: Any) -> tuple[RunStep, list[Path]]:
    """What *Plan stations* does, waiting for the end (freecadcmd, scripts): the last step and
    the files written."""
    crun = start(doc, selection, **kw)
    step = crun.run.tick()
    while not step.over:
        time.sleep(poll_s)
        step = crun.run.tick()
    return step, finish(crun, step)


def _say(text: str, error: bool = False) -> None:
    (FreeCAD.Console.PrintError if error else FreeCAD.Console.PrintMessage)(f"lrplan: {text}\n")


def _poll(crun: CommandRun) -> None:
    """Drive the run from a Qt timer (the GUI thread), showing it in the status bar."""
    import FreeCADGui
    from PySide import QtCore  # FreeCAD's PySide (PySide2 in 0.20)

    bar = FreeCADGui.getMainWindow().statusBar()
    timer = QtCore.QTimer()

    def tick() -> None:
        step = crun.run.tick()
        if not step.over:
            bar.showMessage(f"lrplan: {step.status} ({step.percent} %)")
            return
        timer.stop()
        ACTIVE[:] = [a for a in ACTIVE if a[0] is not crun]
        files = finish(crun, step)
        bar.showMessage(f"lrplan: {step.status}")
        _say(step.status + (f"; wrote {', '.join(map(str, files))}" if files else ""),
             error=step.state != FINISHED)

    timer.timeout.connect(tick)
    ACTIVE.append((crun, timer))
    timer.start(200)


class PlanCommand:
    """*Plan stations*: plan the active document with the picked faces (FreeCAD command)."""

    def GetResources(self) -> dict[str, str]:  # noqa: N802 - FreeCAD's command protocol
        return {"MenuText": "Plan stations",
                "ToolTip": "Plan laser-radar stations for the active document: the picked faces (or the "
                           "document's features file) are the features; the stations are drawn and the "
                           "program written beside the document"}

    def IsActive(self) -> bool:  # noqa: N802
        doc = FreeCAD.ActiveDocument
        return doc is not None and not ACTIVE and any(hasattr(o, "Shape") for o in doc.Objects)

    def Activated(self) -> None:  # noqa: N802
        import FreeCADGui

        try:
            crun = start(FreeCAD.ActiveDocument, FreeCADGui.Selection.getSelectionEx())
        except lrplan.LrplanError as exc:
            _say(str(exc), error=True)
            return
        _poll(crun)


class CancelCommand:
    """*Cancel planning*: stop the running plan; the solve keeps its best program (with its gap)."""

    def GetResources(self) -> dict[str, str]:  # noqa: N802
        return {"MenuText": "Cancel planning",
                "ToolTip": "Stop planning: during the solve the best program found so far is kept"}

    def IsActive(self) -> bool:  # noqa: N802
        return bool(ACTIVE)

    def Activated(self) -> None:  # noqa: N802
        for crun, _timer in ACTIVE:
            crun.run.cancel()


def register() -> None:
    """Add both commands to FreeCAD's GUI (``FreeCADGui.addCommand``); an LrplanError without it."""
    import FreeCADGui

    if not getattr(FreeCAD, "GuiUp", False) or not hasattr(FreeCADGui, "addCommand"):
        raise lrplan.LrplanError("FreeCAD's GUI is not running (freecadcmd)", where="lrplan FreeCAD command",
                                 hint="without the GUI call lrplan.hosts.freecad_command.run_command(doc, "
                                      "[(obj, 'Face3'), ...]) or lrplan.hosts.freecad.plan_document")
    FreeCADGui.addCommand(COMMAND, PlanCommand())
    FreeCADGui.addCommand(CANCEL, CancelCommand())


__all__ = ["CANCEL", "COMMAND", "FEATURES_KEY", "CancelCommand", "CommandRun", "PlanCommand", "default_out",
           "finish", "register", "run_command", "start"]
