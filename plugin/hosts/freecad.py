"""The lrplan FreeCAD command/macro: the active document → plan → program files, stations drawn.

    # in FreeCAD's Python console, or a macro, or freecadcmd script.py
    from lrplan.hosts import freecad
    program = freecad.plan_document(App.ActiveDocument, features="part.qif", out="plan/")
    program = freecad.plan_document(App.ActiveDocument, features=freecad.selected_faces())

Each shape of the document (Part features) is tessellated (``tolerance_mm``) and takes a role:
its ``LrplanRole`` property when it has one (part, fixture, static, sphere, ignore; add it
with :func:`set_role`), else "sphere" for a shape that is one spherical face (its centre
and radius are exact) and "part" otherwise. Features come from a QIF/CSV/YAML features
file, or from picked faces ``[(object, face index), ...]``, each measured as what it is
(a plane, a bore or pin, a sphere; else a surface point at its centre with its outward
normal: :mod:`lrplan.hosts.faces`). The cell settings are the document's own
(:func:`set_document_settings`, saved in the .FCStd). The toolbar command and the workbench:
:mod:`lrplan.hosts.freecad_command`. The program is written as ``program.lrp.xml`` and
``program.json`` in ``out`` and each station drawn as a Part feature ``Station_001`` (the
radar point and its beams, table frame) in the document. FreeCAD works in mm.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import FreeCAD
import lrplan
import lrplan.importers
import numpy as np
import Part
from lrplan.hosts.faces import PickedFace, features_from_faces
from lrplan.hosts.scene import HostFeature, HostObject, HostSettings, cell_from_host, drawing
from lrplan.model.cell import ToolingSphere

ROLE_PROPERTY = "LrplanRole"


def set_role(obj: Any, role: str) -> None:
    """Give a document object its lrplan role (a string property ``LrplanRole``)."""
    if ROLE_PROPERTY not in obj.PropertiesList:
        obj.addProperty("App::PropertyString", ROLE_PROPERTY, "lrplan", "lrplan role")
    setattr(obj, ROLE_PROPERTY, role)


def _role(obj: Any) -> str:
    if ROLE_PROPERTY in obj.PropertiesList:
        return str(getattr(obj, ROLE_PROPERTY))
    faces = obj.Shape.Faces
    return "sphere" if len(faces) == 1 and isinstance(faces[0].Surface, Part.Sphere) else "part"


def document_objects(doc: Any, tolerance_mm: float = 0.5) -> tuple[list[HostObject], list[ToolingSphere]]:
    """The document's shapes as host objects (tessellated, world space) and its exact spheres."""
    objects, spheres = [], []
    for obj in doc.Objects:
        if not hasattr(obj, "Shape") or obj.Shape.isNull() or not obj.Shape.Faces or obj.Name.startswith(
                "Station_"):
            continue
        role = _role(obj)
        faces = obj.Shape.Faces
        if role == "sphere" and len(faces) == 1 and isinstance(faces[0].Surface, Part.Sphere):
            surface = faces[0].Surface
            spheres.append(ToolingSphere(obj.Label, np.array(tuple(surface.Center), dtype=np.float64),
                                         float(surface.Radius)))
            continue
        pts, tris = obj.Shape.tessellate(tolerance_mm)  # placement applied: world space
        objects.append(HostObject(obj.Label, role, np.array([tuple(p) for p in pts], dtype=np.float64),
                                  np.array(tris, dtype=np.int64).reshape(-1, 3)))
    return objects, spheres


def _point_on_face(face: Any) -> tuple[Any, tuple[float, float]]:
    """A point on the face near its centre of mass and its surface parameters: the centre of
    mass projected onto the surface (a curved face's centre of mass is off it), else the
    middle of its parameter range, else its tessellation's vertex nearest the centre."""
    c = face.CenterOfMass
    u0, u1, v0, v1 = face.ParameterRange
    for uv in (face.Surface.parameter(c), ((u0 + u1) / 2.0, (v0 + v1) / 2.0)):
        p = face.Surface.value(*uv)
        if face.isInside(p, 1e-6, True):
            return p, (float(uv[0]), float(uv[1]))
    pts, _tris = face.tessellate(0.1)
    p = min(pts, key=lambda q: (q - c).Length)
    u, v = face.Surface.parameter(p)
    return p, (float(u), float(v))


def face_data(obj: Any, index: int, *, name: str | None = None) -> PickedFace:
    """Face ``index`` (0-based) of ``obj``'s shape as :class:`lrplan.hosts.faces.PickedFace`: a point
    on it near its centre with the outward normal there (the face's orientation applied), and
    its analytic surface (plane with its outer boundary, cylinder, sphere, else other)."""
    faces = obj.Shape.Faces
    if not 0 <= index < len(faces):
        raise lrplan.CellError(f"has no face {index + 1} (it has {len(faces)})",
                               where=f"object {obj.Label!r}")
    face = faces[index]
    p, (u, v) = _point_on_face(face)
    common = {"name": name or f"{obj.Label}_F{index + 1}", "source_id": obj.Label,
              "point": _vec(p), "normal": _vec(face.normalAt(u, v))}
    surface = face.Surface
    if isinstance(surface, Part.Plane):
        boundary = np.array([_vec(q) for q in face.OuterWire.discretize(Deflection=0.1)])
        if len(boundary) > 1 and np.allclose(boundary[0], boundary[-1]):
            boundary = boundary[:-1]
        return PickedFace(surface="plane", boundary=boundary, **common)
    if isinstance(surface, Part.Cylinder):
        u0, u1, v0, v1 = face.ParameterRange
        axis = _vec(surface.Axis)
        return PickedFace(surface="cylinder", axis_point=_vec(surface.Center) + v0 * axis, axis=axis,
                          radius=float(surface.Radius), length=float(v1 - v0), angle_span=float(u1 - u0),
                          **common)
    if isinstance(surface, Part.Sphere):
        return PickedFace(surface="sphere", axis_point=_vec(surface.Center), radius=float(surface.Radius),
                          **common)
    return PickedFace(surface="other", **common)


def _vec(v: Any) -> np.ndarray:
    return np.array([float(v.x), float(v.y), float(v.z)])


def picked_features(picks: Sequence[tuple[Any, int]], max_incidence_deg: float = 45.0, *,
                    as_: str = "auto") -> list[HostFeature]:
    """The features of picked faces ``(object, face index)`` (0-based): each as what it is
    (a plane, a bore or pin, a sphere; else a surface point: lrplan.hosts.faces), or with
    ``as_="points"`` each a surface point at its centre with its outward normal."""
    return features_from_faces([face_data(obj, i) for obj, i in picks], as_=as_,
                               max_incidence_deg=max_incidence_deg)


def selection_picks(selection: Sequence[Any]) -> list[tuple[Any, int]]:
    """``(object, face index)`` pairs (0-based) from a selection: FreeCAD's
    ``Gui.Selection.getSelectionEx()`` items (``.Object``, ``.SubElementNames``) or
    ``(object, "Face3")`` / ``(object, 2)`` pairs. Other sub-elements (edges, vertices) and
    whole objects are left out."""
    out: list[tuple[Any, int]] = []
    for item in selection:
        obj, names = (item[0], [item[1]]) if isinstance(item, tuple) else (item.Object, item.SubElementNames)
        for sub in names:
            if isinstance(sub, int):
                out.append((obj, sub))
            elif str(sub).startswith("Face") and str(sub)[4:].isdigit():
                out.append((obj, int(str(sub)[4:]) - 1))
    return out


def selected_faces() -> list[tuple[Any, int]]:
    """The faces picked in FreeCAD's GUI (``Gui.Selection``) as ``(object, face index)`` pairs,
    for ``plan_document(doc, features=selected_faces())`` in the Python console or a macro."""
    import FreeCADGui

    return selection_picks(FreeCADGui.Selection.getSelectionEx())


SETTINGS_PREFIX = "lrplan:"


def document_settings(doc: Any) -> HostSettings:
    """The cell settings stored in the document (its ``Meta`` entries ``lrplan:<name>``, saved
    with the .FCStd; :func:`set_document_settings`), lrplan's defaults for the others."""
    meta = dict(getattr(doc, "Meta", None) or {})
    defaults, values = HostSettings(), {}
    for name in HostSettings.names():
        key = SETTINGS_PREFIX + name
        if key not in meta:
            continue
        kind = type(getattr(defaults, name))
        try:
            values[name] = kind(meta[key])
        except ValueError:
            raise lrplan.CellError(f"setting {key} = {meta[key]!r} is not a{'n' if kind is int else ''} "
                                   f"{kind.__name__}", where=f"document {doc.Name!r}",
                                   hint="set it with lrplan.hosts.freecad.set_document_settings") from None
    return HostSettings(**values)


def set_document_settings(doc: Any, settings: HostSettings) -> None:
    """Store ``settings`` in the document (``Meta``: saved with it; the command plans with them)."""
    meta = dict(getattr(doc, "Meta", None) or {})
    meta.update({SETTINGS_PREFIX + k: str(v) for k, v in vars(settings).items()})
    doc.Meta = meta


def document_cell(doc: Any, *, features: str | os.PathLike[str] | Sequence[tuple[Any, int]],
                  settings: HostSettings | None = None, tolerance_mm: float = 0.5,
                  faces_as: str = "auto") -> lrplan.Cell:
    """The checked cell of a FreeCAD document (see the module docstring)."""
    settings = settings or document_settings(doc)
    objects, spheres = document_objects(doc, tolerance_mm)
    picks = [] if isinstance(features, str | os.PathLike) else list(features)
    read = lrplan.importers.read_features(features) if isinstance(features, str | os.PathLike) else []
    return cell_from_host(objects, picked_features(picks, as_=faces_as), settings, 1.0,
                          source=doc.Name + ".FCStd",
                          spheres=spheres, extra_features=read)


def draw(doc: Any, program: lrplan.Program) -> list[Any]:
    """Each station as a Part feature ``Station_001``: the radar point and its beams (table frame)."""
    for obj in [o for o in doc.Objects if o.Name.startswith("Station_")]:
        doc.removeObject(obj.Name)
    made = []
    for st in drawing(program, 1.0):
        shapes = [Part.Vertex(FreeCAD.Vector(*st.radar))]
        shapes += [Part.makeLine(FreeCAD.Vector(*a), FreeCAD.Vector(*b)) for a, b in st.beams]
        obj = doc.addObject("Part::Feature", st.name)
        obj.Shape = Part.makeCompound(shapes)
        made.append(obj)
    doc.recompute()
    return made


def write_program(doc: Any, program: lrplan.Program, out: str | os.PathLike[str]) -> list[Path]:
    """Write ``out``/program.lrp.xml and program.json and draw the stations; the files."""
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    files = [folder / "program.lrp.xml", folder / "program.json"]
    for path in files:
        lrplan.export(program, path)
    draw(doc, program)
    return files


def plan_document(doc: Any, *, features: str | os.PathLike[str] | Sequence[tuple[Any, int]],
                  out: str | os.PathLike[str] = "lrplan-plan", settings: HostSettings | None = None,
                  tolerance_mm: float = 0.5, faces_as: str = "auto") -> lrplan.Program:
    """Plan the document, write ``out``/program.lrp.xml and program.json, draw the stations.
    ``settings``: default the document's (:func:`document_settings`); ``faces_as``: picked
    faces as what they are ("auto") or as surface points ("points"; lrplan.hosts.faces)."""
    settings = settings or document_settings(doc)
    cell = document_cell(doc, features=features, settings=settings, tolerance_mm=tolerance_mm,
                         faces_as=faces_as)
    program = lrplan.plan(cell, time_limit_s=settings.time_limit_s, engine=settings.engine)
    write_program(doc, program, out)
    return program


__all__ = ["ROLE_PROPERTY", "SETTINGS_PREFIX", "document_cell", "document_objects", "document_settings",
           "draw", "face_data", "picked_features", "plan_document", "selected_faces", "selection_picks",
           "set_document_settings", "set_role", "write_program"]
