"""USD exporter: the plan annotated into a non-destructive layer over the cell's stage.

Two ways in (docs/formats.md, USD plan layer):

* :func:`annotate` authors the plan into a given ``Sdf.Layer`` of an open ``Usd.Stage``
  (a DCC host's case); nothing else of the stage is touched.
* :func:`write` makes files: the plan layer ``path`` (e.g. ``x_plan.usda``) and a root
  stage ``<stem>_root<ext>`` that sublayers ``[plan layer, cell stage]`` (strongest
  first). When the program came from a USD stage, that stage is the input, which stays
  byte-identical; from another cell (YAML), ``cell=`` gives the cell and its geometry is
  written as ``<stem>_cell<ext>`` (meshes, spheres, features, the turntable hierarchy,
  :mod:`lrplan.exporters.usdcell`). ``flatten=True`` adds ``<stem>_flat.usda``,
  everything composed into one layer. Open ``<stem>_root<ext>`` in a USD viewer.

What is authored, under ``<defaultPrim or /Cell>/InspectionPlan`` (a Scope):

* ``Station_001`` … in visiting order: Xforms translated to the beam source λ(z)
  (cell frame), with ``inspection:station:*`` attributes (index, configuration,
  zMm, thetaDeg, sourceMm, travel/calibration/measuringSeconds, spheresMeasured,
  commonSpheres, features, registrationAreaMm2 (mm²), registrationDepth). Each has two
  BasisCurves (linear, one curve per beam, sphere beams first): ``Beams`` in the **cell
  frame** (the real beam at that station, where the part stands at the station's θ;
  purpose ``render``: renderers and DCC importers such as Blender's bring it in, a viewer's
  default purposes do not draw it, since over the part at θ = 0 it would seem to miss it)
  and ``BeamsTable`` in the **table frame** at θ = 0, the frame of the stage's part
  geometry, so these are the ones that land on the part in a viewer; and two
  Meshes a DCC renders: ``Radar``, an octahedron where the table-frame beams start, and
  ``Features``, one small octahedron at each point measured there (the features by
  station, named by ``inspection:features``). Every point is authored in its parent's
  space (``inspection:plan:cellToScope`` on the scope maps the cell frame into it), never
  with ``!resetXformStack!``, which some importers (Blender's) ignore; the
  ``inspection:beamTargets`` attribute names each curve's target. A station keeps its
  name in a DCC: an Xform with several children is not merged into one of them.
* Per feature ``inspection:plan:*`` overs on the feature's prim when the stage has one
  (a prim with the LrInspectionFeatureAPI schema or ``inspection:`` attributes, matched
  by ``inspection:name`` or prim name); otherwise ``Features/<name>`` Points prims under
  the plan scope. Spheres likewise (``Spheres/<name>``, UsdGeom.Sphere).
* The summary as ``inspection:plan:*`` on the scope and in the layer's
  ``customLayerData["lrplan:summary"]``; the whole program as the lossless JSON of
  :mod:`lrplan.exporters.json` in ``customLayerData["lrplan:program"]``.

Units: attributes whose names end in ``Mm``/``Deg``/``Seconds`` hold mm, degrees and
seconds (cell frame) whatever the stage units; geometry (translates, curve points,
widths, sphere radii) is in stage units (every layer written authors ``metersPerUnit``
and ``upAxis``; an importer that ignores them, as Blender's up to 4.2, takes its
``scale`` = metersPerUnit, as the Blender add-on's import does:
lrplan.hosts.blender.import_plan) and in the parents' space: the cell frame mapped back
through the cell prim's transform, metersPerUnit and upAxis, the inverse of
:mod:`lrplan.importers.usd`. :func:`read` reads the program back and checks that the
prims still agree with it.

The parts: :mod:`.frame` (prim names, the cell frame → stage mapping, the stage's target
prims), :mod:`.authoring` (:func:`annotate`), :mod:`.files` (:func:`write`, :func:`read`) and
:mod:`.checks` (:func:`check_prims`). This package registers the format and offers their names.
"""

from __future__ import annotations

from lrplan.exporters import Format, register_format
from lrplan.files.usdschema import USD_WRITABLE_EXTENSIONS

from .authoring import _OCTAHEDRON as _OCTAHEDRON
from .authoring import _OCTAHEDRON_FACES as _OCTAHEDRON_FACES
from .authoring import BEAM_WIDTH_MM as BEAM_WIDTH_MM
from .authoring import FEATURE_COLOR as FEATURE_COLOR
from .authoring import FEATURE_MARKER_MM as FEATURE_MARKER_MM
from .authoring import PROGRAM_KEY as PROGRAM_KEY
from .authoring import RADAR_COLOR as RADAR_COLOR
from .authoring import RADAR_MARKER_MM as RADAR_MARKER_MM
from .authoring import SPHERE_COLOR as SPHERE_COLOR
from .authoring import SUMMARY_KEY as SUMMARY_KEY
from .authoring import _author_accuracy as _author_accuracy
from .authoring import _author_features as _author_features
from .authoring import _author_spheres as _author_spheres
from .authoring import _author_station as _author_station
from .authoring import _author_summary as _author_summary
from .authoring import _author_what_it_is as _author_what_it_is
from .authoring import _curves as _curves
from .authoring import _feature_assignments as _feature_assignments
from .authoring import _marker_mesh as _marker_mesh
from .authoring import _place as _place
from .authoring import _set as _set
from .authoring import _station_beams as _station_beams
from .authoring import annotate as annotate
from .authoring import summary as summary
from .checks import ATTR_TOLERANCE as ATTR_TOLERANCE
from .checks import _feature_problems as _feature_problems
from .checks import _same as _same
from .checks import check_prims as check_prims
from .files import _anonymous_layer as _anonymous_layer
from .files import _compose as _compose
from .files import _export as _export
from .files import _Input as _Input
from .files import _is_usd as _is_usd
from .files import _open_layer as _open_layer
from .files import _stage_metadata as _stage_metadata
from .files import _stored_program as _stored_program
from .files import cell_stage_path as cell_stage_path
from .files import output_paths as output_paths
from .files import read as read
from .files import write as write
from .frame import _Y_UP_TO_Z_UP as _Y_UP_TO_Z_UP
from .frame import DEFAULT_ROOT as DEFAULT_ROOT
from .frame import _Frame as _Frame
from .frame import _stage_name as _stage_name
from .frame import _target_name as _target_name
from .frame import _to_table_frame as _to_table_frame
from .frame import _unique_names as _unique_names
from .frame import cell_root_prim as cell_root_prim
from .frame import find_target_prims as find_target_prims
from .frame import plan_scope_path as plan_scope_path
from .frame import prim_name as prim_name
from .frame import station_prim_name as station_prim_name

register_format(Format("usd", USD_WRITABLE_EXTENSIONS, write=write, read=read,
                       description="the plan annotated into a USD layer over the cell's stage"))

__all__ = ["annotate", "write", "read", "check_prims", "find_target_prims", "output_paths",
           "plan_scope_path", "prim_name", "summary"]
