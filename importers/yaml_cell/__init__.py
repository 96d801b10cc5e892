"""The YAML cell file: a whole inspection cell in one human-edited file.

Read with a safe loader that keeps the line of every node, checked against the JSON
Schema ``lrplan/schemas/cell.schema.json`` (draft 2020-12), then built into a
:class:`~lrplan.model.cell.Cell` and checked by :func:`~lrplan.model.cell.validate_cell`. Every error
names the file, the line and the key, e.g.
``cell.yaml:12: features[3].max_incidence_deg: 95 is greater than or equal to the maximum of 90``
(list indices count from 0).

Lengths in the file are in ``units`` (default mm; cm, m, inch accepted) whatever the
key suffix says; angles in degrees, times in seconds. Mesh files are read in the units
they declare (glTF: metres), else mm, unless the mesh entry gives ``units`` or ``scale``.
:func:`write_cell` writes a cell that reads back identical (floats as repr, meshes as
float64 binary PLY).

The parts: :mod:`.loading` (the safe loader that keeps every node's line, the value
and schema checks and their messages), :mod:`.building` (the Cell from a checked
document: :func:`read_cell`, :func:`read_features_yaml`) and :mod:`.writing`
(:func:`write_cell`). This package registers the format and offers their names.

A minimal file (every key but ``meshes`` optional; the Cell defaults apply)::

    name: demo
    units: mm
    turntable: {axis_point_mm: [0, 0, 0], theta_range_deg: [-180, 180], speed_deg_s: 10}
    track: {origin_mm: [3000, 0, 0], z_range_mm: [0, 1000], speed_mm_s: 100}
    sensor: {range_mm: [500, 30000], elevation_deg: [-45, 45]}
    meshes:
      - {file: part.stl, rotating: true, transform: {translate: [0, 0, 300]}}
      - {file: column.glb, rotating: false}
    features:
      - {name: P1, point: [200, 0, 300], normal: [1, 0, 0], max_incidence_deg: 45}
      - {name: H1, type: hole, points: [[0, 200, 300], [0, 200, 310]],
         normals: [[0, 1, 0], [0, 1, 0]]}
    features_file: more_features.csv
    spheres:
      - {name: TS1, center_mm: [400, 0, 50], radius_mm: 19.05}
    spheres_file: spheres.csv
"""

from __future__ import annotations

from lrplan.importers import Format, register_format
from lrplan.importers.mesh import unit_scale_mm as unit_scale_mm

from .building import _all_features as _all_features
from .building import _all_meshes as _all_meshes
from .building import _all_spheres as _all_spheres
from .building import _as_files as _as_files
from .building import _features_from as _features_from
from .building import _keep_exact_unit as _keep_exact_unit
from .building import _mm_keys as _mm_keys
from .building import _move_features as _move_features
from .building import _nominal_from as _nominal_from
from .building import _read_feature_file as _read_feature_file
from .building import _read_mesh_entry as _read_mesh_entry
from .building import _referenced_files as _referenced_files
from .building import _rotation_xyz as _rotation_xyz
from .building import _say_mm_keys_take_the_units as _say_mm_keys_take_the_units
from .building import _setting_value as _setting_value
from .building import _settings as _settings
from .building import _vec as _vec
from .building import build_cell as build_cell
from .building import mesh_transform as mesh_transform
from .building import read_cell as read_cell
from .building import read_features_yaml as read_features_yaml
from .building import read_features_yaml_located as read_features_yaml_located
from .loading import _EXP_FLOAT as _EXP_FLOAT
from .loading import _YAML_KEYS as _YAML_KEYS
from .loading import MAX_INT_DIGITS as MAX_INT_DIGITS
from .loading import MAX_NODES as MAX_NODES
from .loading import Path_ as Path_
from .loading import _check_values as _check_values
from .loading import _construct_int as _construct_int
from .loading import _describe as _describe
from .loading import _Doc as _Doc
from .loading import _fmt_path as _fmt_path
from .loading import _HugeInt as _HugeInt
from .loading import _index_nodes as _index_nodes
from .loading import _item_location as _item_location
from .loading import _Loader as _Loader
from .loading import _Located as _Located
from .loading import _relocate as _relocate
from .loading import _SafeBase as _SafeBase
from .loading import _schema_check as _schema_check
from .loading import _short as _short
from .loading import _validator as _validator
from .loading import cell_schema as cell_schema
from .loading import load_yaml as load_yaml
from .writing import _TABLE_GROUPS as _TABLE_GROUPS
from .writing import INLINE_FEATURES_MAX as INLINE_FEATURES_MAX
from .writing import _Dumper as _Dumper
from .writing import _feature_dict as _feature_dict
from .writing import _floats as _floats
from .writing import _represent_list as _represent_list
from .writing import _safe_stem as _safe_stem
from .writing import cell_document as cell_document
from .writing import write_cell as write_cell

register_format(Format("yaml", (".yaml", ".yml"), read_cell=read_cell, read_features=read_features_yaml))
