"""What the Blender test scripts share (run inside Blender or with ``bpy`` as a module): lrplan's
environment first on ``sys.path`` (as the add-on's bootstrap does), and the small cell a user
builds (a part, a fixture plate, a static column, four UV spheres marked as tooling spheres,
features picked from selected faces and a hole from a selected rim loop)."""

import math
import site
import sys


def script_arguments():
    """The script's own arguments (after Blender's ``--``)."""
    return sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else sys.argv[1:]


def use_environment(site_packages):
    """lrplan's site-packages first on sys.path (numpy >= 2 before a system numpy)."""
    before = list(sys.path)
    site.addsitedir(site_packages)
    sys.path[:] = [p for p in sys.path if p not in before] + before


def add_mesh(bpy, scene, name, verts, faces, role, location=(0.0, 0.0, 0.0)):
    me = bpy.data.meshes.new(name)
    me.from_pydata(verts, [], faces)
    me.update()
    ob = bpy.data.objects.new(name, me)
    ob.location = location
    scene.collection.objects.link(ob)
    ob.lrplan_role = role
    return ob


def box(sx, sy, sz):
    v = [(x * sx / 2, y * sy / 2, z * sz / 2) for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]
    f = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    return v, f


def uv_sphere(r, n=16):
    v = [(0.0, 0.0, r)]
    for i in range(1, n // 2):
        t = math.pi * i / (n // 2)
        v += [
            (
                r * math.sin(t) * math.cos(2 * math.pi * j / n),
                r * math.sin(t) * math.sin(2 * math.pi * j / n),
                r * math.cos(t),
            )
            for j in range(n)
        ]
    v.append((0.0, 0.0, -r))
    f = [(0, 1 + j, 1 + (j + 1) % n) for j in range(n)]
    for i in range(n // 2 - 2):
        a, b = 1 + i * n, 1 + (i + 1) * n
        f += [(a + j, b + j, b + (j + 1) % n, a + (j + 1) % n) for j in range(n)]
    last = len(v) - 1
    f += [(last, 1 + (n // 2 - 2) * n + (j + 1) % n, 1 + (n // 2 - 2) * n + j) for j in range(n)]
    return v, f


def build_scene(bpy, addon):
    """The add-on registered, a fresh millimetre scene with the cell; the feature Empties made."""
    addon.register()
    bpy.ops.wm.read_factory_settings(use_empty=True) if not bpy.app.background else None
    scene = bpy.context.scene
    for ob in list(scene.objects):
        bpy.data.objects.remove(ob, do_unlink=True)
    scene.unit_settings.scale_length = 0.001  # a millimetre scene: 1 Blender unit = 1 mm
    part = add_mesh(bpy, scene, "part", *box(600.0, 400.0, 300.0), "part", (0.0, 0.0, 250.0))
    add_mesh(bpy, scene, "plate", *box(1400.0, 1400.0, 40.0), "fixture", (0.0, 0.0, 80.0))
    add_mesh(bpy, scene, "column", *box(200.0, 200.0, 2500.0), "static", (-2500.0, 0.0, 1250.0))
    for k in range(4):
        a = math.pi / 4 + k * math.pi / 2
        add_mesh(bpy, scene, f"TS{k + 1}", *uv_sphere(19.05), "sphere",
                 (600.0 * math.cos(a), 600.0 * math.sin(a), 119.05))
    # features: every face of the part but its bottom, one surface point each (picked as a user does)
    bpy.context.view_layer.objects.active = part
    for p in part.data.polygons:
        p.select = p.normal.z > -0.5
    made = addon.add_features(bpy.context, "POINTS", 60.0)
    # a hole: a flange on the top face, its inner edge loop selected in vertex mode
    n = 24
    ring = [
        (r * math.cos(2 * math.pi * j / n), r * math.sin(2 * math.pi * j / n), 0.0)
        for r in (10.0, 40.0)
        for j in range(n)
    ]
    quads = [(j, (j + 1) % n, n + (j + 1) % n, n + j) for j in range(n)]
    flange = add_mesh(bpy, scene, "flange", ring, quads, "part", (100.0, 50.0, 401.0))
    bpy.context.view_layer.objects.active = flange
    for p in flange.data.polygons:
        p.select = False
    for k, v in enumerate(flange.data.vertices):
        v.select = k < n
    bpy.context.tool_settings.mesh_select_mode = (True, False, False)
    made += addon.add_features(bpy.context, "HOLE", 60.0)
    s = scene.lrplan
    s.track_origin_x_mm, s.z_max_mm, s.range_min_mm = 2800.0, 1500.0, 800.0
    s.z_step_mm, s.theta_step_deg, s.time_limit_s = 100.0, 15.0, 60.0
    return scene, made
