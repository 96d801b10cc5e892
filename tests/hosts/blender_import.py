"""Run inside Blender (``blender -b --python this -- OUT SITE STAGE``) or with ``bpy`` as a module:
imports an lrplan USD plan (STAGE: a *_root.usda of a millimetre cell) with the add-on's
import (lrplan.hosts.blender.import_plan) into a metre scene and a millimetre scene, and, where
Blender has a USD importer, with its own defaults too. Records, in mm, where the radar markers,
the feature markers and the part landed. Writes OUT/import.json."""

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import blender_cell  # noqa: E402

args = blender_cell.script_arguments()
out, stage = Path(args[0]), args[2]
blender_cell.use_environment(args[1])

import bpy  # noqa: E402
import numpy as np  # noqa: E402
from lrplan.hosts import blender as addon  # noqa: E402

addon.register()


def world_centre(ob):
    """The centre of an object's vertices (world space) or its location."""
    if ob.type == "MESH" and len(ob.data.vertices):
        v = np.array([list(ob.matrix_world @ p.co) for p in ob.data.vertices])
        return v.mean(axis=0)
    return np.array(list(ob.matrix_world.translation))


def scene_mm(scale_length, plain=False):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.unit_settings.scale_length = scale_length
    if plain:
        bpy.ops.wm.usd_import(filepath=stage)  # Blender's defaults
    else:
        addon.import_plan(scene, stage)
    bpy.context.view_layer.update()
    mm = 1000.0 * scale_length  # mm per Blender unit
    radar, features, beams = {}, {}, {}
    for station in [o for o in bpy.data.objects if o.name.startswith("Station_") and "." not in o.name]:
        kids = {c.name.split(".")[0] if c.name.startswith(("Radar", "Features")) else c.name.split(".")[-1]: c
                for c in station.children}
        # USD: the Radar marker mesh; the add-on's own drawing: the station Empty is at the radar
        radar[station.name] = (world_centre(kids.get("Radar", station)) * mm).tolist()
        marks = kids.get("Features") or kids.get("features")
        if marks is not None:
            features[station.name] = (world_centre(marks) * mm).tolist()
        cell_beams = [c for c in station.children if c.name.split(".")[0] == "Beams"]
        if cell_beams:  # the cell-frame beams (USD purpose render): their points, world, mm
            ob = cell_beams[0]
            beams[station.name] = [list(ob.matrix_world @ p.position * mm) for p in ob.data.points]
    part = bpy.data.objects.get("part")
    return {"radar": radar, "features": features, "cell_beams": beams,
            "part_dims_mm": None if part is None else [d * mm for d in part.dimensions],
            "curves": sorted(o.name for o in bpy.data.objects if o.type in ("CURVE", "CURVES")),
            "objects": len(bpy.data.objects)}


result = {"blender": bpy.app.version_string, "usd": bool(bpy.app.build_options.usd),
          "metre_scene": scene_mm(1.0), "mm_scene": scene_mm(0.001)}
if bpy.app.build_options.usd:
    result["plain_import_metre_scene"] = scene_mm(1.0, plain=True)
(out / "import.json").write_text(json.dumps(result, indent=1))
print("LRPLAN_IMPORT", json.dumps(result)[:1500])
