"""Run inside Blender (``blender -b --python this -- OUT [SITE]``) or with ``bpy`` as a module:
builds a small cell as a user would (tests/hosts/blender_cell.py), plans it with the lrplan
add-on and writes OUT/result.json, the program (OUT/addon.lrp.json) and the cell as YAML
(OUT/cell/cell.yaml) for the CLI to plan the same cell."""

import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import blender_cell  # noqa: E402

args = blender_cell.script_arguments()
out = Path(args[0])
if len(args) > 1:  # the environment lrplan is installed in, first (as the add-on's bootstrap does)
    blender_cell.use_environment(args[1])

import bpy  # noqa: E402
import lrplan  # noqa: E402
from lrplan.hosts import blender as addon  # noqa: E402

scene, made = blender_cell.build_scene(bpy, addon)
cell = addon.scene_cell(scene)
t0 = time.perf_counter()
program = addon.plan_scene(scene, wait=True)
seconds = time.perf_counter() - t0
lrplan.export(program, out / "addon.lrp.json")
from lrplan.importers.yaml_cell import write_cell  # noqa: E402

write_cell(cell, out / "cell")
stations = [o for o in bpy.data.collections[addon.PLAN_COLLECTION].objects if o.name.startswith("Station_")]
result = {
    "blender": bpy.app.version_string,
    "background": bool(bpy.app.background),
    "features": len(made),
    "spheres": [[sp.name, list(map(float, sp.center_mm)), sp.radius_mm] for sp in cell.spheres],
    "stations": program.n_stations,
    "hole": [
        [
            f.kind,
            f.nominal.shape if f.nominal else "",
            list(map(float, f.nominal.centre_mm)),
            f.nominal.diameter_mm,
        ]
        for f in cell.features
        if f.kind == "hole"
    ],
    "plan_seconds": seconds,
    "drawn": sorted(o.name for o in stations),
    "drawn_children": sorted(c.name for o in stations for c in o.children),
    "beam_bevel": [o.data.bevel_depth for o in bpy.data.objects if o.name.endswith(".beams")][:1],
    "engine": dict(program.stats).get("engine", ""),
}
(out / "result.json").write_text(json.dumps(result, indent=1))
print("LRPLAN_RESULT", json.dumps(result))
