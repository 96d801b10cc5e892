"""The lrplan Blender add-on (Blender 3.4+ and 4.x; install: ``python -m lrplan.hosts.blender_install``).

In the 3D view's sidebar (N), tab "lrplan":

- **Role** of the selected objects: part / fixture (rotate with the table), static (cell
  frame), tooling sphere (a sphere mesh: its centre and radius are fitted), ignore.
- **Add features** from the selected faces or vertices of the mesh in Edit Mode: one
  surface point per face (its centre and normal) or vertex (its normal), or one plane from
  all selected faces; Δ from the panel. A feature is an Empty parented to the object (it
  moves with the part; its points are stored relative to the Empty).
- **Cell settings**: track, ranges, sampling, n_s, time limit, ray engine.
- **Plan** runs in a worker thread (lrplan.plan_async) that the modal operator drives through
  lrplan.hosts.planrun.PlanRun on a timer (0.2 s): the UI stays
  responsive, the status line and the window's progress move; **Cancel** (or Esc) keeps
  the best program found with its gap. The plan is drawn in the collection "lrplan plan":
  per station an Empty ``Station_001`` at the radar (table frame), its beams as a curve
  with a bevel (renders) and the points it measures as a mesh of markers.
- **Export** writes any lrplan format by its extension (.lrp.xml, .json, .qif, .dmi, .usda,
  .html, .png) through lrplan.export.
- **Import** (File → Import → lrplan plan) brings a USD plan in at its size: the stage's
  metersPerUnit against the scene's unit scale (Blender's USD importer up to 4.2 ignores
  metersPerUnit); without a USD importer (Debian's Blender 3.4) lrplan draws the stored program.

Units: Blender's scene unit scale (metres per Blender unit) gives mm per unit; world
space at frame time is the table frame at θ = 0.
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path
from typing import Any

import bpy
import lrplan
import numpy as np
from lrplan.hosts.planrun import FINISHED, PlanRun, RunStep
from lrplan.hosts.scene import HostFeature, HostObject, HostSettings, cell_from_host, drawing, fit_circle
from lrplan.model.cell import CircleNominal

bl_info = {
    "name": "lrplan: laser-radar inspection planning",
    "author": "lrplan",
    "version": (0, 1, 0),
    "blender": (3, 4, 0),
    "location": "View3D > Sidebar > lrplan",
    "description": "Plan laser-radar stations for the scene's part, fixture and tooling spheres",
    "category": "Object",
}

log = logging.getLogger(__name__)
PLAN_COLLECTION = "lrplan plan"
ROLE_ITEMS = [("ignore", "Ignore", "not part of the cell"), ("part", "Part", "rotates with the table"),
              ("fixture", "Fixture", "rotates with the table"), ("static", "Static", "cell frame obstacle"),
              ("sphere", "Tooling sphere", "a sphere mesh: centre and radius fitted")]
#: the last program planned per scene name (what Export writes), and the running plans
PROGRAMS: dict[str, lrplan.Program] = {}
RUNS: dict[str, PlanRun] = {}


def mm_per_unit(scene: Any) -> float:
    """Millimetres per Blender unit (the scene's unit scale is metres per unit, a float32: 0.001
    is stored as 0.0010000000474974513, taken as the millimetre it means)."""
    from lrplan.files.usdschema import named_length_unit

    return 1000.0 * named_length_unit(float(scene.unit_settings.scale_length or 1.0))


def _matrix(ob: Any) -> np.ndarray:
    return np.array([list(row) for row in ob.matrix_world], dtype=np.float64)


def _mesh_arrays(ob: Any) -> tuple[np.ndarray, list[list[int]]]:
    me = ob.data
    v = np.zeros(len(me.vertices) * 3)
    me.vertices.foreach_get("co", v)
    return v.reshape(-1, 3), [list(p.vertices) for p in me.polygons]


def host_objects(scene: Any) -> list[HostObject]:
    """The scene's meshes with a role (lrplan_role)."""
    out = []
    for ob in scene.objects:
        role = getattr(ob, "lrplan_role", "ignore")
        if ob.type != "MESH" or role == "ignore":
            continue
        v, f = _mesh_arrays(ob)
        out.append(HostObject(ob.name, role, v, f, _matrix(ob)))
    return out


def host_features(scene: Any) -> list[HostFeature]:
    """The feature Empties of the scene (lrplan_kind), in world space."""
    out = []
    for ob in sorted((o for o in scene.objects if "lrplan_kind" in o), key=lambda o: o.name):
        m = _matrix(ob)
        pts = np.asarray(ob["lrplan_points"], dtype=np.float64).reshape(-1, 3)
        nrm = np.asarray(ob["lrplan_normals"], dtype=np.float64).reshape(-1, 3)
        nominal = None
        if "lrplan_circle" in ob:  # a hole: its circle relative to the Empty
            cx = np.asarray(ob["lrplan_circle"], dtype=np.float64)
            scale = float(abs(np.linalg.det(m[:3, :3])) ** (1.0 / 3.0))
            axis = m[:3, :3] @ cx[3:6]
            nominal = CircleNominal(m[:3, :3] @ cx[:3] + m[:3, 3], axis / np.linalg.norm(axis),
                                    float(cx[6]) * scale)
        # normals by the inverse transpose (a non-uniformly scaled object keeps them normal)
        out.append(HostFeature(ob.name, str(ob["lrplan_kind"]), pts @ m[:3, :3].T + m[:3, 3],
                               nrm @ np.linalg.inv(m[:3, :3]), float(ob.get("lrplan_delta", 45.0)),
                               ob.parent.name if ob.parent else "", nominal))
    return out


def host_settings(scene: Any) -> HostSettings:
    s = scene.lrplan
    return HostSettings(**{name: getattr(s, name) for name in HostSettings.names()})


def scene_cell(scene: Any) -> lrplan.Cell:
    """The cell of a Blender scene (roles, features, settings), checked."""
    settings = host_settings(scene)
    bpy.context.view_layer.update()  # matrix_world of objects moved by a script
    return cell_from_host(host_objects(scene), host_features(scene), settings, mm_per_unit(scene),
                          source=bpy.path.basename(bpy.data.filepath) if bpy.data.filepath else "")


def add_features(context: Any, mode: str = "POINTS", delta_deg: float = 45.0) -> list[Any]:
    """Feature Empties from the selection of the active mesh (Edit Mode or not): one per
    selected face (or vertex, in vertex select mode), one plane of all selected faces
    (``PLANE``), or one hole through the selected rim vertices (``HOLE``, vertex mode)."""
    ob = context.active_object
    if ob is None or ob.type != "MESH":
        raise ValueError("select a mesh object and its faces or vertices")
    if ob.mode == "EDIT":
        ob.update_from_editmode()
    me = ob.data
    vertex_mode = context.tool_settings.mesh_select_mode[0] and not any(p.select for p in me.polygons)
    if vertex_mode:
        picked = [(np.array(v.co), np.array(v.normal)) for v in me.vertices if v.select]
    else:
        picked = [(np.array(p.center), np.array(p.normal)) for p in me.polygons if p.select]
    if not picked:
        raise ValueError(f"no selected {'vertices' if vertex_mode else 'faces'} on {ob.name}")
    if mode == "HOLE":
        return [_add_hole(context, ob, picked, delta_deg)]
    groups = [picked] if mode == "PLANE" else [[p] for p in picked]
    made = []
    for g in groups:
        pts = np.array([p for p, _ in g])
        nrm = np.array([n for _, n in g])
        centre = pts.mean(axis=0)
        empty = _feature_empty(context, ob, centre, "SINGLE_ARROW" if len(g) == 1 else "CIRCLE")
        empty["lrplan_kind"] = "surface_point" if len(g) == 1 else "plane"
        empty["lrplan_points"] = (pts - centre).reshape(-1).tolist()  # relative to the Empty
        empty["lrplan_normals"] = nrm.reshape(-1).tolist()
        empty["lrplan_delta"] = float(delta_deg)
        made.append(empty)
    return made


def _feature_empty(context: Any, ob: Any, centre: np.ndarray, display: str) -> Any:
    """A new feature Empty F001, F002 … parented to ``ob`` at ``centre`` (its local space)."""
    existing = {o.name for o in bpy.data.objects}
    k = 1
    while f"F{k:03d}" in existing:
        k += 1
    empty = bpy.data.objects.new(f"F{k:03d}", None)
    empty.empty_display_type = display
    empty.empty_display_size = 0.02 * max(ob.dimensions) or 0.05
    context.scene.collection.objects.link(empty)
    empty.parent = ob
    empty.location = centre.tolist()
    return empty


def _add_hole(context: Any, ob: Any, picked: list[tuple[np.ndarray, np.ndarray]], delta_deg: float) -> Any:
    """A hole from its selected rim vertices (an edge loop): the circle fitted through them
    (lrplan.hosts.scene.fit_circle), its points by lrplan's rule when planned."""
    pts = np.array([p for p, _ in picked])
    centre, axis, diameter, off = fit_circle(pts, np.array([n for _, n in picked]))
    if off > 0.02 * diameter:
        raise ValueError(f"the selected vertices are up to {off:.3g} units off a circle "
                         f"(diameter {diameter:.3g}): select one hole's rim loop")
    empty = _feature_empty(context, ob, centre, "CIRCLE")
    empty["lrplan_kind"] = "hole"
    empty["lrplan_points"], empty["lrplan_normals"] = [], []
    empty["lrplan_circle"] = [0.0, 0.0, 0.0, *axis.tolist(), float(diameter)]
    empty["lrplan_delta"] = float(delta_deg)
    return empty


def _clear_plan(scene: Any) -> Any:
    old = bpy.data.collections.get(PLAN_COLLECTION)
    if old is not None:
        for ob in list(old.objects):
            bpy.data.objects.remove(ob, do_unlink=True)
        bpy.data.collections.remove(old)
    coll = bpy.data.collections.new(PLAN_COLLECTION)
    scene.collection.children.link(coll)
    return coll


_OCTA = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.float64)
_OCTA_FACES = [(0, 2, 4), (2, 1, 4), (1, 3, 4), (3, 0, 4), (2, 0, 5), (1, 2, 5), (3, 1, 5), (0, 3, 5)]


def draw_program(scene: Any, program: lrplan.Program) -> list[Any]:
    """Stations, beams and features-by-station as Blender objects (collection "lrplan plan")."""
    coll = _clear_plan(scene)
    unit = mm_per_unit(scene)
    stations = []
    for st in drawing(program, unit):
        empty = bpy.data.objects.new(st.name, None)
        empty.empty_display_type = "CONE"
        empty.empty_display_size = 100.0 / unit
        empty.location = st.radar.tolist()
        empty["lrplan_features"] = st.features
        empty["lrplan_spheres"] = st.spheres
        src = program.stations[st.index - 1]
        empty["lrplan_z_mm"], empty["lrplan_theta_deg"] = float(src.z_mm), float(src.theta_deg)
        coll.objects.link(empty)
        curve = bpy.data.curves.new(f"{st.name}.beams", "CURVE")
        curve.dimensions = "3D"
        curve.bevel_depth = 1.0 / unit  # 2 mm beams: renderable
        for a, b in st.beams - st.radar:
            spline = curve.splines.new("POLY")
            spline.points.add(1)
            spline.points[0].co = (*a, 1.0)
            spline.points[1].co = (*b, 1.0)
        beams = bpy.data.objects.new(f"{st.name}.beams", curve)
        beams.parent = empty
        coll.objects.link(beams)
        h = 6.0 / unit
        verts = (st.points[:, None, :] - st.radar + h * _OCTA[None]).reshape(-1, 3)
        faces = [tuple(6 * i + j for j in f) for i in range(len(st.points)) for f in _OCTA_FACES]
        me = bpy.data.meshes.new(f"{st.name}.features")
        me.from_pydata(verts.tolist(), [], faces)
        feats = bpy.data.objects.new(f"{st.name}.features", me)
        feats.parent = empty
        coll.objects.link(feats)
        stations.append(empty)
    return stations


def plan_scene(scene: Any, *, wait: bool = True, **options: Any) -> lrplan.PlanJob | lrplan.Program:
    """Plan the scene: a running job (``wait=False``), or the program drawn (``wait=True``:
    background mode and scripts). ``options`` go to :func:`lrplan.plan_async` (e.g. ``progress``)."""
    cell = scene_cell(scene)
    s = scene.lrplan
    options = {"time_limit_s": float(s.time_limit_s), "engine": str(s.engine), **options}
    job = lrplan.plan_async(cell, **options)
    if not wait:
        return job
    run = RUNS[scene.name] = PlanRun(job)
    while not job.done():
        time.sleep(0.05)
    apply_step(scene, run.tick())
    return job.result()  # raises what the run raised


def start_run(scene: Any, **options: Any) -> PlanRun:
    """Start planning the scene in the background: the run the modal operator drives."""
    job = plan_scene(scene, wait=False, **options)
    assert isinstance(job, lrplan.PlanJob)
    run = RUNS[scene.name] = PlanRun(job)
    scene.lrplan_status, scene.lrplan_progress = "starting", 0
    return run


def apply_step(scene: Any, step: RunStep) -> None:
    """Show one step of a run in the scene (status line, progress bar); at its end forget the
    run, and when it has a program keep it (what Export writes) and draw it. A run cancelled
    before the solve leaves the last plan drawn."""
    scene.lrplan_status = step.status
    scene.lrplan_progress = step.percent
    if not step.over:
        return
    RUNS.pop(scene.name, None)
    if step.program is not None:
        PROGRAMS[scene.name] = step.program
        draw_program(scene, step.program)


def stage_meters_per_unit(path: str | os.PathLike[str]) -> float:
    """The stage's metersPerUnit (its root layer's; a float32 value that is a named unit within
    USD's tolerance taken as that unit: Blender's 0.0010000000474974513 is the millimetre)."""
    from lrplan.files.usdschema import named_length_unit
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(path), Usd.Stage.LoadNone)
    return named_length_unit(float(UsdGeom.GetStageMetersPerUnit(stage)))


def usd_import_options(meters_per_unit: float, scene: Any) -> dict[str, Any]:
    """Options of ``bpy.ops.wm.usd_import`` that bring a stage in at its size in this scene:
    ``scale`` = the stage's metres per unit over the scene's (``unit_settings.scale_length``).
    Blender up to 4.2 ignores metersPerUnit; 4.3+ applies it itself when
    ``apply_unit_conversion_scale`` is on (then switched off here, so that it is applied once)."""
    scene_m = float(scene.unit_settings.scale_length or 1.0)
    options: dict[str, Any] = {"scale": meters_per_unit / scene_m}
    if "apply_unit_conversion_scale" in bpy.ops.wm.usd_import.get_rna_type().properties.keys():
        options["apply_unit_conversion_scale"] = False
    return options


def import_plan(scene: Any, path: str | os.PathLike[str], *, geometry: bool = True) -> list[Any]:
    """Bring an lrplan USD plan (the ``*_root`` stage, or the plan layer alone) into the scene at
    its size, whatever the stage's and the scene's units; the objects made.

    With Blender's USD importer (4.x) the stage is imported with :func:`usd_import_options`:
    stations keep their names (``Station_001`` with ``Radar``, ``BeamsTable``, ``Beams``,
    ``Features``), the cell's geometry comes too. Without one (Debian's Blender 3.4 is built
    without USD) lrplan reads the program stored in the layer and draws it
    (:func:`draw_program`), with the cell's meshes when the stage has them (``geometry``)."""
    path = Path(bpy.path.abspath(str(path)))
    before = set(bpy.data.objects)
    if bpy.app.build_options.usd:
        options = usd_import_options(stage_meters_per_unit(path), scene)
        bpy.ops.wm.usd_import(filepath=str(path), import_guide=False, **options)
        return [o for o in bpy.data.objects if o not in before]
    import lrplan.exporters

    program = lrplan.exporters.read(path, "usd")
    if geometry:
        _draw_cell_geometry(scene, path)
    PROGRAMS[scene.name] = program
    draw_program(scene, program)
    return [o for o in bpy.data.objects if o not in before]


def _draw_cell_geometry(scene: Any, path: Path) -> None:
    """The meshes (role part or static) and tooling spheres (Empties) of the stage's cell, in the
    scene's units; nothing when the file is a plan layer without its cell."""
    try:
        cell = lrplan.load(path)
    except lrplan.LrplanError as exc:
        log.info("%s: no cell geometry drawn (%s)", path, exc)
        return
    unit = mm_per_unit(scene)
    for m in cell.meshes:
        me = bpy.data.meshes.new(m.name)
        me.from_pydata((np.asarray(m.vertices_mm) / unit).tolist(), [], np.asarray(m.faces).tolist())
        ob = bpy.data.objects.new(m.name, me)
        ob.lrplan_role = "part" if m.rotating else "static"
        scene.collection.objects.link(ob)
    for sp in cell.spheres:
        ob = bpy.data.objects.new(sp.name, None)
        ob.empty_display_type = "SPHERE"
        ob.empty_display_size = float(sp.radius_mm) / unit
        ob.location = (np.asarray(sp.center_mm) / unit).tolist()
        scene.collection.objects.link(ob)


# ------------------------------------------------------------------ Blender types


def _settings_class() -> type:
    annotations: dict[str, Any] = {}
    for name, value in vars(HostSettings()).items():
        if name == "engine":
            annotations[name] = bpy.props.EnumProperty(
                name="Ray engine", items=[(e, e, "") for e in ("auto", "embree", "numpy", "embree-child")],
                default=value)
        elif isinstance(value, str):
            annotations[name] = bpy.props.StringProperty(name=name, default=value)
        elif isinstance(value, int):
            annotations[name] = bpy.props.IntProperty(name=name, default=value, min=1)
        else:
            annotations[name] = bpy.props.FloatProperty(name=name, default=value)
    return type("LRPLAN_PG_settings", (bpy.types.PropertyGroup,), {"__annotations__": annotations})


LRPLAN_PG_settings = _settings_class()


class LRPLAN_OT_set_role(bpy.types.Operator):
    """Set the lrplan role of the selected objects"""

    bl_idname = "lrplan.set_role"
    bl_label = "Set role"
    role: bpy.props.EnumProperty(items=ROLE_ITEMS)  # type: ignore[valid-type]

    def execute(self, context: Any) -> set[str]:
        for ob in context.selected_objects:
            ob.lrplan_role = self.role
        return {"FINISHED"}


class LRPLAN_OT_add_features(bpy.types.Operator):
    """Add features from the selected faces or vertices of the active mesh"""

    bl_idname = "lrplan.add_features"
    bl_label = "Add features"
    bl_options = {"REGISTER", "UNDO"}
    mode: bpy.props.EnumProperty(items=[  # type: ignore[valid-type]
        ("POINTS", "Points", "one surface point per face or vertex"),
        ("PLANE", "Plane", "one plane of all selected faces"),
        ("HOLE", "Hole", "one hole: a circle fitted to the selected rim vertices (an edge loop)")])
    delta_deg: bpy.props.FloatProperty(name="Δ (max incidence, °)", default=45.0, min=1.0, max=89.0)  # type: ignore[valid-type]

    def execute(self, context: Any) -> set[str]:
        try:
            made = add_features(context, self.mode, self.delta_deg)
        except ValueError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"added {len(made)} feature(s)")
        return {"FINISHED"}


class LRPLAN_OT_plan(bpy.types.Operator):
    """Plan the stations (in the background: the UI stays responsive; Esc or Cancel keeps the best)"""

    bl_idname = "lrplan.plan"
    bl_label = "Plan"
    _timer: Any = None
    _run: PlanRun | None = None

    def execute(self, context: Any) -> set[str]:
        scene = context.scene
        if scene.name in RUNS:
            self.report({"WARNING"}, "already planning this scene (Cancel stops it)")
            return {"CANCELLED"}
        try:
            if bpy.app.background or context.window is None:  # no event loop: plan and draw now
                plan_scene(scene, wait=True)
                self.report({"INFO"}, scene.lrplan_status)
                return {"FINISHED"}
            self._run = start_run(scene)
        except lrplan.LrplanError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        wm = context.window_manager
        wm.progress_begin(0, 100)
        self._timer = wm.event_timer_add(0.2, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context: Any, event: Any) -> set[str]:
        """Drive the run (lrplan.hosts.planrun.PlanRun): a TIMER event polls it, Esc cancels it."""
        assert self._run is not None
        if event.type == "ESC":
            step = self._run.cancel()
        elif event.type == "TIMER":
            step = self._run.tick()
        else:
            return {"PASS_THROUGH"}
        apply_step(context.scene, step)
        wm = context.window_manager
        wm.progress_update(step.percent)
        for area in context.screen.areas if context.screen else []:
            area.tag_redraw()
        if not step.over:
            return {"RUNNING_MODAL"} if event.type == "ESC" else {"PASS_THROUGH"}
        if self._timer is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        wm.progress_end()
        self.report({"INFO"} if step.state == FINISHED else {"WARNING"}, step.status)
        return {"FINISHED"} if step.state == FINISHED else {"CANCELLED"}


class LRPLAN_OT_cancel(bpy.types.Operator):
    """Stop planning; the best program found so far is kept (with its gap)"""

    bl_idname = "lrplan.cancel"
    bl_label = "Cancel"

    def execute(self, context: Any) -> set[str]:
        run = RUNS.get(context.scene.name)
        if run is not None:
            apply_step(context.scene, run.cancel())
        return {"FINISHED"}


class LRPLAN_OT_export(bpy.types.Operator):
    """Write the last program in an lrplan format (by the file's extension)"""

    bl_idname = "lrplan.export"
    bl_label = "Export program"
    filepath: bpy.props.StringProperty(subtype="FILE_PATH")  # type: ignore[valid-type]

    def invoke(self, context: Any, event: Any) -> set[str]:
        self.filepath = "program.lrp.xml"
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context: Any) -> set[str]:
        program = PROGRAMS.get(context.scene.name)
        if program is None:
            self.report({"ERROR"}, "plan first")
            return {"CANCELLED"}
        try:
            lrplan.export(program, bpy.path.abspath(self.filepath))
        except lrplan.LrplanError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        return {"FINISHED"}


class LRPLAN_OT_import_plan(bpy.types.Operator):
    """Import an lrplan USD plan at its size (the stage's metersPerUnit applied; also without USD)"""

    bl_idname = "lrplan.import_plan"
    bl_label = "lrplan plan (.usda)"
    bl_options = {"REGISTER", "UNDO"}
    filepath: bpy.props.StringProperty(subtype="FILE_PATH")  # type: ignore[valid-type]
    filter_glob: bpy.props.StringProperty(default="*.usd;*.usda;*.usdc", options={"HIDDEN"})  # type: ignore[valid-type]

    def invoke(self, context: Any, event: Any) -> set[str]:
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context: Any) -> set[str]:
        try:
            made = import_plan(context.scene, self.filepath)
        except lrplan.LrplanError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"imported {len(made)} objects")
        return {"FINISHED"}


def _import_menu(self: Any, context: Any) -> None:
    self.layout.operator(LRPLAN_OT_import_plan.bl_idname)


class LRPLAN_PT_panel(bpy.types.Panel):
    bl_label = "lrplan"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "lrplan"

    def draw(self, context: Any) -> None:
        layout = self.layout
        ob = context.active_object
        if ob is not None:
            layout.prop(ob, "lrplan_role", text=f"{ob.name}")
        row = layout.row()
        row.operator("lrplan.add_features", text="Points from selection").mode = "POINTS"
        row.operator("lrplan.add_features", text="Plane from faces").mode = "PLANE"
        row.operator("lrplan.add_features", text="Hole from rim").mode = "HOLE"
        box = layout.box()
        for name in HostSettings.names():
            box.prop(context.scene.lrplan, name)
        row = layout.row()
        row.operator("lrplan.plan")
        row.operator("lrplan.cancel")
        scene = context.scene
        if scene.name in RUNS and hasattr(layout, "progress"):  # Blender 4.0+: a progress bar
            layout.progress(factor=scene.lrplan_progress / 100.0, type="BAR", text=scene.lrplan_status)
        else:
            if scene.name in RUNS:
                layout.prop(scene, "lrplan_progress", slider=True)
            layout.label(text=scene.lrplan_status)
        layout.operator("lrplan.export")


classes = (LRPLAN_PG_settings, LRPLAN_OT_set_role, LRPLAN_OT_add_features, LRPLAN_OT_plan, LRPLAN_OT_cancel,
           LRPLAN_OT_export, LRPLAN_OT_import_plan, LRPLAN_PT_panel)


def register() -> None:
    for cls in classes:
        bpy.utils.register_class(cls)
    bpy.types.Scene.lrplan = bpy.props.PointerProperty(type=LRPLAN_PG_settings)
    bpy.types.Scene.lrplan_status = bpy.props.StringProperty(name="status", default="")
    bpy.types.Scene.lrplan_progress = bpy.props.IntProperty(name="progress", subtype="PERCENTAGE", min=0,
                                                            max=100, default=0)
    bpy.types.Object.lrplan_role = bpy.props.EnumProperty(name="lrplan role", items=ROLE_ITEMS,
                                                          default="ignore")
    bpy.types.TOPBAR_MT_file_import.append(_import_menu)


def unregister() -> None:
    bpy.types.TOPBAR_MT_file_import.remove(_import_menu)
    for name in ("lrplan", "lrplan_status", "lrplan_progress"):
        if hasattr(bpy.types.Scene, name):
            delattr(bpy.types.Scene, name)
    if hasattr(bpy.types.Object, "lrplan_role"):
        del bpy.types.Object.lrplan_role
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
