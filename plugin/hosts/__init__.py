"""lrplan inside DCC/CAD hosts: the Blender add-on and the FreeCAD macro (docs/hosts.md).

- :mod:`lrplan.hosts.scene`: what both share, with no host import: the cell from a host's
  objects (roles, world matrices, units) and features, the settings a panel edits, and
  the program turned into drawable stations, beams and features-by-station.
- :mod:`lrplan.hosts.blender`: the Blender add-on (imports ``bpy``; Blender 3.4+ and 4.x).
  :mod:`lrplan.hosts.blender_install` installs it in one step (no ``bpy`` needed).
- :mod:`lrplan.hosts.freecad`: the FreeCAD macro (imports ``FreeCAD``/``Part``);
  :mod:`lrplan.hosts.freecad_command` its GUI commands (Plan stations, Cancel planning),
  :mod:`lrplan.hosts.freecad_install` the workbench's one-step installer.
- :mod:`lrplan.hosts.faces` (picked CAD faces → features) and :mod:`lrplan.hosts.planrun`
  (the plan run a host's modal loop drives: progress, cancel, end), with no host import.

Only these host modules import a host's API, so ``import lrplan`` works without a host.

May import: everything (it sits on :mod:`lrplan.app`); nothing in lrplan imports it.
"""
