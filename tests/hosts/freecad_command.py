"""Run with ``freecadcmd`` (LRPLAN_SITE: lrplan's site-packages, LRPLAN_OUT: a folder): the
*Plan stations* command's logic without FreeCAD's GUI, on real Part shapes.

A part (a box with a pin on its top, a bore through it along x, a spherical dimple and one
filleted edge), a plate, a static column and four sphere solids. The faces are turned into
features (lrplan.hosts.faces through freecad.face_data), then a face selection as the GUI
gives it plans the document with the document's own settings (run_command: what
PlanCommand.Activated does); the cell goes to YAML for the CLI to plan the same cell.
Writes OUT/result.json."""

import json
import math
import os
import site
import sys
from pathlib import Path
from types import SimpleNamespace

before = list(sys.path)
site.addsitedir(os.environ["LRPLAN_SITE"])  # lrplan's environment first (numpy >= 2)
sys.path[:] = [p for p in sys.path if p not in before] + before
out = Path(os.environ["LRPLAN_OUT"])

import FreeCAD  # noqa: E402
import Part  # noqa: E402

result = {"gui_up": bool(FreeCAD.GuiUp)}
import lrplan  # noqa: E402
from lrplan.app.pipeline import cell_of  # noqa: E402
from lrplan.hosts import freecad, freecad_command  # noqa: E402 - imports without FreeCADGui's GUI
from lrplan.hosts.faces import nominal_of  # noqa: E402
from lrplan.hosts.scene import HostSettings, drawing  # noqa: E402
from lrplan.importers.yaml_cell import write_cell  # noqa: E402
from lrplan.model.cell import nominal_fields  # noqa: E402

try:
    freecad_command.register()
    result["register"] = "registered"
except lrplan.LrplanError as exc:
    result["register"] = str(exc)

doc = FreeCAD.newDocument("cell")
V = FreeCAD.Vector
body = Part.makeBox(600, 400, 300, V(-300, -200, 100))
body = body.fuse(Part.makeCylinder(30, 80, V(-150, 100, 400)))  # a pin on the top
body = body.cut(Part.makeCylinder(25, 700, V(-350, -100, 250), V(1, 0, 0)))  # a bore along x
body = body.cut(Part.makeSphere(40, V(150, 0, 400)))  # a spherical dimple in the top
edge = [e for e in body.Edges if all(abs(v.Point.x - 300) < 1e-6 and abs(v.Point.y - 200) < 1e-6
                                     for v in e.Vertexes)]
body = body.makeFillet(15, edge)  # the vertical edge at x = 300, y = 200
part = doc.addObject("Part::Feature", "part")
part.Shape = body.removeSplitter()
plate = doc.addObject("Part::Feature", "plate")
plate.Shape = Part.makeBox(1400, 1400, 40, V(-700, -700, 60))
freecad.set_role(plate, "fixture")
column = doc.addObject("Part::Feature", "column")
column.Shape = Part.makeBox(200, 200, 2500, V(-2600, -100, 0))
freecad.set_role(column, "static")
for k in range(4):
    a = math.pi / 4 + k * math.pi / 2
    s = doc.addObject("Part::Feature", f"TS{k + 1}")
    s.Shape = Part.makeSphere(19.05, V(600 * math.cos(a), 600 * math.sin(a), 119.05))
doc.recompute()

# every face of the part as face data, and what it is
faces = []
for i in range(len(part.Shape.Faces)):
    fd = freecad.face_data(part, i)
    nominal = nominal_of(fd)
    on = part.Shape.Faces[i].distToShape(Part.Vertex(V(*fd.point)))[0]
    faces.append({"index": i, "surface": fd.surface, "point": fd.point.tolist(), "normal": fd.normal.tolist(),
                  "off_face": on, "nominal": None if nominal is None else nominal_fields(nominal)})
result["faces"] = faces


def pick(surface, test):
    return [f["index"] for f in faces if f["surface"] == surface and test(f)]


top = pick("plane", lambda f: f["normal"][2] > 0.99 and abs(f["point"][2] - 400) < 1e-6)
side = pick("plane", lambda f: f["normal"][0] > 0.99)
pin = pick("cylinder", lambda f: f["nominal"] and not f["nominal"]["internal"])
bore = pick("cylinder", lambda f: f["nominal"] and f["nominal"]["internal"])
fillet = pick("cylinder", lambda f: f["nominal"] is None)
dimple = pick("sphere", lambda f: True)
result["picked"] = {"top": top, "side": side, "pin": pin, "bore": bore, "fillet": fillet, "dimple": dimple}
# the selection as FreeCAD's GUI gives it (getSelectionEx items) plus (object, "FaceN") pairs;
# an edge and a whole object are left out
selection = [SimpleNamespace(Object=part,
                             SubElementNames=(f"Face{top[0] + 1}", "Edge1", f"Face{pin[0] + 1}")),
             (part, f"Face{side[0] + 1}"), (part, f"Face{fillet[0] + 1}"), (part, f"Face{dimple[0] + 1}"),
             SimpleNamespace(Object=plate, SubElementNames=())]
picks = freecad.selection_picks(selection)
result["picks"] = [[o.Label, i] for o, i in picks]

# the radar high enough to see the top face and into the dimple
settings = HostSettings(track_origin_x_mm=2000.0, z_max_mm=3000.0, range_min_mm=800.0,
                        elevation_min_deg=-60.0, z_step_mm=100.0, theta_step_deg=15.0, time_limit_s=60.0)
freecad.set_document_settings(doc, settings)
result["settings_kept"] = freecad.document_settings(doc) == settings
command = freecad_command.PlanCommand()
result["resources"] = sorted(command.GetResources())
result["is_active"] = command.IsActive()
try:
    freecad_command.start(doc, [])
except lrplan.LrplanError as exc:
    result["no_features"] = str(exc)

cell = freecad.document_cell(doc, features=picks)  # the document's settings
result["features"] = [[f.name, f.kind, f.nominal.shape if f.nominal else ""] for f in cell.features]
step, files = freecad_command.run_command(doc, selection, out=out / "plan")
program = step.program
if program is None:
    print("LRPLAN_FAILED", step.state, step.status, json.dumps(result)[:3000])
    sys.exit(1)
write_cell(cell_of(program), out / "cell")  # as planned: the derived targets placed on the part
result["unreached"] = [u.name for u in program.unreached]
result.update(state=step.state, status=step.status, percent=step.percent, files=[str(p) for p in files])
result["drawn"] = sorted(o.Name for o in doc.Objects if o.Name.startswith("Station_"))
# every point the program measures lies on the part (table frame, mm)
shape = part.Shape
result["targets_off_part"] = max(shape.distToShape(Part.Vertex(V(*p)))[0]
                                 for st in drawing(program, 1.0) for p in st.points)
(out / "result.json").write_text(json.dumps(result, indent=1))
print("LRPLAN_RESULT", json.dumps({k: result[k] for k in ("state", "status", "drawn")}))
