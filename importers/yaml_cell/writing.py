"""Writing a cell file: the YAML mapping of a Cell (from the settings table), mesh files as
float64 binary PLY (or OBJ), more than :data:`INLINE_FEATURES_MAX` features to a CSV file,
each written atomically and never over the cell's own inputs.
"""

from __future__ import annotations

import logging
import os
import re
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from lrplan.assembly.inputs import cell_inputs
from lrplan.errors import FormatError
from lrplan.files.io import check_not_input, write_text_atomic
from lrplan.importers.csv_features import (
    write_features_csv,
)
from lrplan.importers.mesh import write_mesh
from lrplan.model.cell import (
    Cell,
    Feature,
    nominal_fields,
)
from lrplan.model.instrument import (
    Budget,
    Instrument,
    Registration,
    accuracy_to_mapping,
    registration_to_mapping,
)
from lrplan.model.settings import yaml_mapping

from .loading import _EXP_FLOAT

log = logging.getLogger(__name__)

#: Above this many features :func:`write_cell` writes them to a CSV file.
INLINE_FEATURES_MAX = 50


class _Dumper(yaml.SafeDumper):
    """Safe dumper: numeric lists in flow style, strings quoted when _Loader would not read them back."""


_Dumper.add_implicit_resolver("tag:yaml.org,2002:float", _EXP_FLOAT, list("-+0123456789"))


def _represent_list(dumper: yaml.SafeDumper, data: list[Any]) -> yaml.Node:
    flow = bool(data) and len(data) <= 16 and all(
        isinstance(x, int | float) and not isinstance(x, bool) for x in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)


_Dumper.add_representer(list, _represent_list)


def _floats(a: Any) -> Any:
    """Plain Python floats (nested lists) so YAML writes repr-exact numbers."""
    return np.asarray(a, dtype=np.float64).tolist()


def _feature_dict(f: Feature) -> dict[str, Any]:
    pts = np.asarray(f.points_mm, dtype=np.float64).reshape(-1, 3)
    nrm = np.asarray(f.normals, dtype=np.float64).reshape(-1, 3)
    out: dict[str, Any] = {"name": f.name, "type": f.kind}
    if len(pts) == 1:
        out["point"], out["normal"] = _floats(pts[0]), _floats(nrm[0])
    else:
        out["points"], out["normals"] = _floats(pts), _floats(nrm)
    out["max_incidence_deg"] = float(f.max_incidence_deg)
    if f.nominal is not None:  # what it is (mm, table frame), and whether lrplan derived its points
        out["nominal"] = {k: v for k, v in nominal_fields(f.nominal).items() if v is not None}
        if f.derived:
            out["derived"] = True
    return out


def _safe_stem(name: str) -> str:
    s = re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("._") or "mesh"
    return s[:60]


#: the groups of the settings table the cell file writes from it (the accuracy block is
#: accuracy_to_mapping's, the same keys)
_TABLE_GROUPS = ("turntable", "track", "sensor", "", "sampling", "visibility")


def cell_document(cell: Cell, mesh_files: list[str], features_file: str | None) -> dict[str, Any]:
    """The YAML mapping of a cell (mm) with the given mesh and features file names.

    The settings come from the settings table (:func:`lrplan.model.settings.yaml_mapping`).
    """
    doc: dict[str, Any] = {"name": cell.name, "units": "mm"}
    doc.update(yaml_mapping(cell, _TABLE_GROUPS))
    doc["meshes"] = [{"name": m.name, "file": f, "rotating": bool(m.rotating)}
                     for m, f in zip(cell.meshes, mesh_files, strict=True)]
    doc["spheres"] = [{"name": s.name, "center_mm": _floats(s.center_mm), "radius_mm": float(s.radius_mm)}
                      for s in cell.spheres]
    if cell.instrument != Instrument() or cell.budget != Budget() or cell.registration != Registration():
        doc["accuracy"] = accuracy_to_mapping(cell.instrument, cell.budget)
        if cell.registration != Registration():  # the registration settings
            doc["accuracy"]["registration"] = registration_to_mapping(cell.registration)
    if features_file is not None:
        doc["features_file"] = features_file
    else:
        doc["features"] = [_feature_dict(f) for f in cell.features]
    return doc


def write_cell(cell: Cell, directory: str | os.PathLike[str], name: str = "cell.yaml",
               mesh_format: str = "ply") -> Path:
    """Write ``cell`` as a YAML cell file plus one mesh file per MeshPart; return the YAML path.

    Everything is in mm; floats are written exactly, meshes as float64 binary PLY (or
    OBJ), more than 50 features go to a CSV file. Each file is written atomically and
    the cell's own input files are never overwritten; the YAML is written last.
    """
    if mesh_format not in ("ply", "obj"):
        raise FormatError(f"cannot write meshes as {mesh_format!r}", hint="use 'ply' or 'obj'")
    out_dir = Path(directory)
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / name
    stem = Path(name).stem
    prefix = "" if stem == "cell" else f"{stem}_"
    inputs = cell_inputs(cell)

    used: set[str] = {target.name.lower()}
    mesh_files: list[str] = []
    for m in cell.meshes:
        base = f"{prefix}{_safe_stem(m.name)}"
        fname, n = f"{base}.{mesh_format}", 2
        while fname.lower() in used:
            fname, n = f"{base}_{n}.{mesh_format}", n + 1
        used.add(fname.lower())
        mesh_files.append(fname)
    features_file = f"{prefix}features.csv" if len(cell.features) > INLINE_FEATURES_MAX else None
    # refuse before writing anything, so a refused write leaves no partial output
    for f in [name, *mesh_files, *([features_file] if features_file else [])]:
        check_not_input(out_dir / f, inputs)
    for m, fname in zip(cell.meshes, mesh_files, strict=True):
        write_mesh(m, out_dir / fname, mesh_format, inputs)
    if features_file is not None:
        write_features_csv(cell.features, out_dir / features_file, inputs)
    doc = cell_document(cell, mesh_files, features_file)
    text = "# lrplan cell file (lengths mm, angles degrees, times s)\n" + yaml.dump(
        doc, Dumper=_Dumper, sort_keys=False, allow_unicode=True, width=100, default_flow_style=False)
    write_text_atomic(target, text, inputs)
    log.info("wrote %s (%d meshes, %d features)", target, len(mesh_files), len(cell.features))
    return target
