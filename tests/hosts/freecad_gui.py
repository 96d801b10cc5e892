"""Run in FreeCAD's GUI under a virtual display (``xvfb-run -a freecad this``; LRPLAN_OUT: a folder;
the lrplan workbench installed in FREECAD_USER_HOME by python -m lrplan.hosts.freecad_install):
activates the workbench, picks faces in the GUI's selection, runs the Plan stations command
and lets FreeCAD's event loop drive it (the Qt timer polls the plan run) until the stations
are drawn. Writes OUT/gui.json and quits."""

import json
import math
import os
import time
import traceback
from pathlib import Path

import FreeCAD
import FreeCADGui
import Part

out = Path(os.environ["LRPLAN_OUT"])
result = {"gui_up": bool(FreeCAD.GuiUp)}
try:
    from PySide import QtCore, QtGui

    FreeCADGui.activateWorkbench("LrplanWorkbench")
    result["workbench"] = FreeCADGui.activeWorkbench().name()
    result["commands"] = sorted(c for c in FreeCADGui.listCommands() if c.startswith("Lrplan"))
    from lrplan.hosts import freecad, freecad_command
    from lrplan.hosts.scene import HostSettings

    doc = FreeCAD.newDocument("cell")
    V = FreeCAD.Vector
    part = doc.addObject("Part::Feature", "part")
    part.Shape = Part.makeBox(600, 400, 300, V(-300, -200, 100))
    plate = doc.addObject("Part::Feature", "plate")
    plate.Shape = Part.makeBox(1400, 1400, 40, V(-700, -700, 60))
    freecad.set_role(plate, "fixture")
    for k in range(4):
        a = math.pi / 4 + k * math.pi / 2
        s = doc.addObject("Part::Feature", f"TS{k + 1}")
        s.Shape = Part.makeSphere(19.05, V(600 * math.cos(a), 600 * math.sin(a), 119.05))
    doc.recompute()
    # the radar high enough to see the top face (a plane feature) within its 45° incidence
    settings = HostSettings(track_origin_x_mm=2000.0, z_max_mm=3000.0, range_min_mm=800.0,
                            elevation_min_deg=-60.0, z_step_mm=10.0, theta_step_deg=2.0, time_limit_s=60.0)
    freecad.set_document_settings(doc, settings)
    doc.saveAs(str(out / "cell.FCStd"))  # the program goes beside it
    picked = [i for i, f in enumerate(part.Shape.Faces) if f.normalAt(0, 0).z > -0.5]
    FreeCADGui.Selection.clearSelection()
    for i in picked:
        FreeCADGui.Selection.addSelection(doc.Name, part.Name, f"Face{i + 1}")
    result["selected"] = [list(s.SubElementNames) for s in FreeCADGui.Selection.getSelectionEx()]
    result["plan_active"] = freecad_command.PlanCommand().IsActive()
    FreeCADGui.runCommand(freecad_command.COMMAND)
    result["cancel_active_while_planning"] = freecad_command.CancelCommand().IsActive()
    bar = FreeCADGui.getMainWindow().statusBar()
    messages = []

    def shown(text):  # every message the command's timer shows, not a sample of them
        if text and (not messages or messages[-1] != text):
            messages.append(text)

    bar.messageChanged.connect(shown)
    shown(bar.currentMessage())
    deadline = time.monotonic() + 400
    while (freecad_command.ACTIVE or not messages) and time.monotonic() < deadline:
        QtGui.QApplication.processEvents(QtCore.QEventLoop.AllEvents, 100)
        time.sleep(0.02)
    QtGui.QApplication.processEvents()
    shown(bar.currentMessage())
    result["status_bar"] = messages
    result["still_running"] = bool(freecad_command.ACTIVE)
    result["drawn"] = sorted(o.Name for o in doc.Objects if o.Name.startswith("Station_"))
    result["files"] = sorted(p.name for p in (out / "cell-lrplan").glob("program.*"))
except Exception:  # noqa: BLE001 - reported to the test
    result["error"] = traceback.format_exc()
(out / "gui.json").write_text(json.dumps(result, indent=1))
os._exit(0)
