"""Building a Cell from a schema-checked YAML cell document: lengths in the file's units to mm,
the settings through the settings table, features (inline, feature files, a mesh's own),
tooling spheres, meshes and their transforms, then validate_cell; and the readers
:func:`read_cell` and :func:`read_features_yaml`.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any

import numpy as np
from lrplan.errors import FormatError, LrplanError
from lrplan.importers.csv_features import (
    read_features_csv_located,
    read_spheres_csv_located,
)
from lrplan.importers.mesh import is_file, unit_scale_mm
from lrplan.model.cell import (
    Cell,
    CellError,
    Feature,
    FeatureSource,
    MeshPart,
    Nominal,
    Sampling,
    Sensor,
    ToolingSphere,
    Track,
    Turntable,
    VisibilityOptions,
    nominal_from_fields,
    source_file,
    transform_nominal,
    validate_cell,
)
from lrplan.model.geometry import transform_mesh_4x4
from lrplan.model.instrument import (
    accuracy_from_mapping,
    registration_from_mapping,
)
from lrplan.model.nominals import DerivationOptions, derive_points
from lrplan.model.settings import SETTINGS, UNITS, Setting

from .loading import Path_, _Doc, _Located, _relocate, _schema_check, load_yaml

log = logging.getLogger(__name__)


def _rotation_xyz(deg: list[float]) -> np.ndarray:
    rx, ry, rz = np.radians(np.asarray(deg, dtype=np.float64))
    cx, sx, cy, sy, cz, sz = np.cos(rx), np.sin(rx), np.cos(ry), np.sin(ry), np.cos(rz), np.sin(rz)
    mx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    my = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    mz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return mz @ my @ mx


def mesh_transform(spec: Any, length_scale: float = 1.0, where: str = "transform") -> np.ndarray:
    """4×4 matrix (mm) of a YAML transform: a 4×4 list or {translate, rotate_deg, scale}.

    The object form applies scale, then rotations about the fixed x, y, z axes, then the
    translation; translations are in file units, multiplied by ``length_scale`` to mm.
    """
    if isinstance(spec, list):
        m = np.asarray(spec, dtype=np.float64)
        if not np.allclose(m[3], [0.0, 0.0, 0.0, 1.0]):
            raise FormatError("the last row of a 4×4 transform must be [0, 0, 0, 1]", where=where,
                              hint="projective transforms are not allowed")
        out = m.copy()
    else:
        lin = np.eye(3)
        sc = spec.get("scale")
        if sc is not None:
            lin = np.diag(np.broadcast_to(np.asarray(sc, dtype=np.float64), (3,)))
        if spec.get("rotate_deg") is not None:
            lin = _rotation_xyz(spec["rotate_deg"]) @ lin
        out = np.eye(4)
        out[:3, :3] = lin
        if spec.get("translate") is not None:
            out[:3, 3] = np.asarray(spec["translate"], dtype=np.float64)
    out[:3, 3] *= length_scale
    if abs(float(np.linalg.det(out[:3, :3]))) < 1e-12:
        raise FormatError("the transform is singular (it flattens the mesh)", where=where)
    return out


def _vec(value: Any, scale: float = 1.0) -> np.ndarray:
    return np.asarray(value, dtype=np.float64) * scale


def _as_files(value: Any) -> list[str]:
    return [value] if isinstance(value, str) else list(value)


def _nominal_from(doc: _Doc, item: dict[str, Any], scale: float, path: Path_) -> Nominal | None:
    """A feature's optional ``nominal`` (lengths in the document's units → mm)."""
    if "nominal" not in item:
        return None
    nominal = nominal_from_fields(dict(item["nominal"]), where=doc.at(*path, "nominal"))
    return transform_nominal(nominal, np.eye(3), np.zeros(3), scale)


def _features_from(doc: _Doc, items: list[Any], scale: float, prefix: Path_,
                   located: _Located) -> list[Feature]:
    out: list[Feature] = []
    for i, item in enumerate(items):
        path = prefix + (i,)
        has_one, has_many = "point" in item, "points" in item
        if has_one and has_many:
            raise FormatError("give either point+normal or points+normals, not both",
                              where=doc.at(*path))
        nominal = _nominal_from(doc, item, scale, path)
        name = str(item["name"])
        source = FeatureSource(source_file(doc.file), name, "yaml")
        if not (has_one or has_many) and nominal is not None:  # derived by the documented rule
            delta = float(item.get("max_incidence_deg", 45.0))
            kind, pts, nrm = derive_points(nominal, DerivationOptions(max_incidence_deg=delta))
            out.append(Feature(name=name, kind=kind, points_mm=pts, normals=nrm, max_incidence_deg=delta,
                               nominal=nominal, source=source, derived=True))
            located.features.setdefault(name, []).append(f"{doc.file}:{doc.line(path)}")
            continue
        if not (has_one or has_many):
            raise FormatError("has no point", where=doc.at(*path),
                              hint="give point: [x, y, z] and normal: [nx, ny, nz], points/normals, "
                                   "or its nominal")
        if has_one:
            pts = _vec([item["point"]], scale)
            nrm = _vec([item["normal"]])
        else:
            pts = _vec(item["points"], scale)
            nrm = _vec(item["normals"])
            if len(pts) != len(nrm):
                raise FormatError(f"has {len(pts)} points but {len(nrm)} normals",
                                  where=doc.at(*path, "normals"))
        out.append(Feature(name=name, kind=item.get("type", "surface_point"), points_mm=pts,
                           normals=nrm, max_incidence_deg=float(item.get("max_incidence_deg", 45.0)),
                           nominal=nominal, source=source, derived=bool(item.get("derived", False))))
        located.features.setdefault(name, []).append(f"{doc.file}:{doc.line(path)}")
    return out


def read_features_yaml_located(path: str | os.PathLike[str], *, units: str | None = None
                               ) -> tuple[list[Feature], _Located]:
    doc = load_yaml(path)
    _schema_check(doc, "features_document")
    data = doc.data
    prefix: Path_ = ()
    if isinstance(data, list):
        items, unit = data, units or "mm"
    else:
        items, prefix, unit = data["features"], ("features",), data.get("units", units or "mm")
    located = _Located()
    feats = _features_from(doc, items, unit_scale_mm(unit, doc.at("units")), prefix, located)
    return feats, located


def read_features_yaml(path: str | os.PathLike[str], *, units: str | None = None) -> list[Feature]:
    """Features of a YAML file (a list of features, or {units, features: [...]}) in mm."""
    return read_features_yaml_located(path, units=units)[0]


def _read_feature_file(doc: _Doc, file: str, index: int | None, located: _Located,
                       key: tuple[str | int, ...] | None = None) -> list[Feature]:
    if key is None:
        key = ("features_file",) if index is None else ("features_file", index)
    p = Path(doc.file).parent / file
    if not is_file(p):
        raise FormatError(f"features file not found: {p}", where=doc.at(*key))
    suffix = p.suffix.lower()
    if suffix == ".csv":
        feats, lines = read_features_csv_located(p)
        for name, line in lines.items():
            located.features.setdefault(name, []).append(f"{p}:{line}")
        return feats
    if suffix in (".yaml", ".yml"):
        feats, sub = read_features_yaml_located(p)
        for name, locs in sub.features.items():
            located.features.setdefault(name, []).extend(locs)
        return feats
    from lrplan import importers

    feats = importers.read_features(p)
    for f in feats:
        located.features.setdefault(f.name, []).append(str(p))
    return feats


def _read_mesh_entry(doc: _Doc, i: int, entry: dict[str, Any], scale: float) -> list[MeshPart]:
    from lrplan import importers

    p = Path(doc.file).parent / entry["file"]
    if not is_file(p):
        raise FormatError(f"mesh file not found: {p}", where=doc.at("meshes", i, "file"),
                          hint="paths are relative to the cell file")
    options: dict[str, Any] = {}
    if "units" in entry:
        options["units"] = entry["units"]
    if "scale" in entry:
        options["scale"] = float(entry["scale"])
    try:
        parts = importers.read_meshes(p, **options)
    except LrplanError as exc:
        raise FormatError(str(exc), where=doc.at("meshes", i, "file")) from None
    rotating = bool(entry.get("rotating", True))
    name = entry.get("name") or p.stem
    matrix = None
    if "transform" in entry:
        matrix = mesh_transform(entry["transform"], scale, doc.at("meshes", i, "transform"))
    for part in parts:
        if len(parts) == 1:
            part.name = name
        elif not part.name.startswith(f"{name}/"):
            tail = part.name.split("/", 1)[1] if part.name.startswith(f"{p.stem}/") else part.name
            part.name = f"{name}/{tail}"
        part.rotating = rotating
        if matrix is not None:
            part.vertices_mm, part.faces = transform_mesh_4x4(part.vertices_mm, part.faces, matrix)
    return parts


def _referenced_files(doc: _Doc) -> list[str]:
    """The files a (schema-checked) cell document names: meshes, feature and sphere files."""
    d: dict[str, Any] = doc.data
    names = [m["file"] for m in d.get("meshes", [])]
    names += [m["features"] for m in d.get("meshes", []) if "features" in m]
    for key in ("features_file", "spheres_file"):
        if key in d:
            names += _as_files(d[key])
    return [str(Path(doc.file).parent / n) for n in names]


def _keep_exact_unit(original: np.ndarray, normalised: np.ndarray) -> np.ndarray:
    # renormalising a unit vector can change its last bit; keep the written one then
    orig = np.asarray(original, dtype=np.float64)
    if orig.shape != normalised.shape:
        return normalised
    ok = np.abs(np.linalg.norm(orig, axis=-1) - 1.0) <= 4 * np.finfo(np.float64).eps
    return np.where(ok[..., None], orig, normalised) if orig.ndim > 1 else (orig if ok else normalised)


def _keep_exact_normals(features: list[Feature], written: list[np.ndarray]) -> None:
    """:func:`_keep_exact_unit` for every feature's normals (in place), the (n, 3) ones tested
    in one step."""
    same = [i for i, (f, w) in enumerate(zip(features, written, strict=True))
            if np.ndim(w) == 2 and np.shape(w) == f.normals.shape and f.normals.shape[-1:] == (3,)]
    if same:
        orig = np.concatenate([np.asarray(written[i], dtype=np.float64) for i in same])
        norm = np.concatenate([features[i].normals for i in same])
        ok = np.abs(np.linalg.norm(orig, axis=-1) - 1.0) <= 4 * np.finfo(np.float64).eps
        kept = np.where(ok[:, None], orig, norm)
        ends = np.cumsum([len(written[i]) for i in same]).tolist()
        for i, a, b in zip(same, [0, *ends[:-1]], ends, strict=True):
            features[i].normals = kept[a:b].copy()
    for i in sorted(set(range(len(features))) - set(same)):
        features[i].normals = _keep_exact_unit(written[i], features[i].normals)


def _setting_value(s: Setting, raw: Any, u: float) -> Any:
    """A schema-checked YAML value as the setting's unit kind says (lengths × ``u`` → mm)."""
    unit = UNITS[s.unit]
    if unit.usd_type == "string":
        return str(raw)
    if unit.usd_type == "bool":
        return bool(raw)
    if unit.usd_type == "int":
        return int(raw)
    if unit.usd_type in ("point3d", "vector3d", "matrix3d"):
        return _vec(raw, u if unit.scaled else 1.0)
    return float(raw) * (u if unit.scaled else 1.0)


def _settings(group: str, d: dict[str, Any], u: float) -> dict[str, Any]:
    """The settings of one group of the table (lrplan.model.settings) that the file gives, by field."""
    out: dict[str, Any] = {}
    for s in SETTINGS:
        if s.group != group:
            continue
        node: Any = d
        for key in s.yaml_path[:-1]:
            node = node.get(key, {})
        if s.yaml_path[-1] in node:
            raw = node[s.yaml_path[-1]]
            out[s.field] = _setting_value(s, raw if s.pair_index is None else raw[s.pair_index], u)
    return out


def _all_features(doc: _Doc, u: float, located: _Located) -> list[Feature]:
    d: dict[str, Any] = doc.data
    features = _features_from(doc, d.get("features", []), u, ("features",), located)
    if "features_file" in d:
        moved = [m.get("name") or Path(str(m["file"])).stem for m in d.get("meshes", []) if "transform" in m]
        for i, f in enumerate(_as_files(d["features_file"])):
            index = None if isinstance(d["features_file"], str) else i
            if moved and Path(f).suffix.lower() == ".qif":  # part-frame features beside a moved mesh
                key = ("features_file",) if index is None else ("features_file", index)
                raise FormatError(
                    f"{f} holds part-frame features (QIF), but the mesh(es) {', '.join(map(str, moved))} "
                    "are moved by a transform: lrplan will not guess which part they belong to",
                    where=doc.at(*key), hint="give the QIF as that mesh's `features: FILE`, so its transform "
                    "moves them too, or place the part with lrplan import-step --translate/--rotate")
            features += _read_feature_file(doc, f, index, located)
    for i, entry in enumerate(d.get("meshes", [])):
        if "features" in entry:  # the mesh's own features: its transform moves them with it
            feats = _read_feature_file(doc, str(entry["features"]), None, located, ("meshes", i, "features"))
            if "transform" in entry:
                _move_features(feats, mesh_transform(entry["transform"], u, doc.at("meshes", i, "transform")))
            features += feats
    return features


def _move_features(features: list[Feature], matrix: np.ndarray) -> None:
    """Points, normals and nominals moved by a mesh's 4×4 rigid (or uniformly scaled) transform."""
    lin, t = matrix[:3, :3], matrix[:3, 3]
    scale = float(np.cbrt(abs(np.linalg.det(lin))))
    rot = lin / scale
    for f in features:
        f.points_mm = np.asarray(f.points_mm) @ lin.T + t
        n = np.asarray(f.normals) @ rot.T
        f.normals = n / np.linalg.norm(n, axis=1, keepdims=True)
        if f.nominal is not None:
            f.nominal = transform_nominal(f.nominal, rot, t, scale)


def _all_spheres(doc: _Doc, u: float, located: _Located) -> list[ToolingSphere]:
    d: dict[str, Any] = doc.data
    spheres: list[ToolingSphere] = []
    for i, item in enumerate(d.get("spheres", [])):
        sphere = ToolingSphere(name=str(item["name"]), center_mm=_vec(item["center_mm"], u))
        if "radius_mm" in item:
            sphere.radius_mm = float(item["radius_mm"]) * u
        spheres.append(sphere)
        located.spheres.setdefault(sphere.name, []).append(f"{doc.file}:{doc.line(('spheres', i))}")
    raw = d.get("spheres_file")
    for i, f in enumerate(_as_files(raw) if raw is not None else []):
        key: Path_ = ("spheres_file",) if isinstance(raw, str) else ("spheres_file", i)
        p = Path(doc.file).parent / f
        if not is_file(p):
            raise FormatError(f"spheres file not found: {p}", where=doc.at(*key))
        if p.suffix.lower() != ".csv":
            raise FormatError("a spheres file must be CSV (name,x,y,z,radius)", where=doc.at(*key))
        sph, lines = read_spheres_csv_located(p)
        spheres += sph
        for name, line in lines.items():
            located.spheres.setdefault(name, []).append(f"{p}:{line}")
    return spheres


def _all_meshes(doc: _Doc, u: float, located: _Located) -> list[MeshPart]:
    meshes: list[MeshPart] = []
    for i, entry in enumerate(doc.data.get("meshes", [])):
        parts = _read_mesh_entry(doc, i, entry, u)
        for part in parts:
            located.meshes.setdefault(part.name, f"{doc.file}:{doc.line(('meshes', i))}")
        meshes += parts
    return meshes


def _mm_keys(data: Any, prefix: str = "") -> list[str]:
    """The dotted names of the keys ending in ``_mm`` (lists as ``[i]``), in file order."""
    out: list[str] = []
    items = data.items() if isinstance(data, dict) else enumerate(data) if isinstance(data, list) else ()
    for k, v in items:
        name = f"{prefix}[{k}]" if isinstance(k, int) else f"{prefix}.{k}" if prefix else str(k)
        if isinstance(k, str) and k.endswith("_mm"):
            out.append(name)
        out += _mm_keys(v, name)
    return out


def _say_mm_keys_take_the_units(doc: _Doc, scale_mm: float) -> None:
    """The documented rule, said where it matters: with ``units`` other than mm every
    length, ``_mm`` keys included, is in that unit. One warning line naming the keys."""
    if scale_mm == 1.0:
        return
    keys = _mm_keys(doc.data)
    if keys:
        shown = ", ".join(keys[:3]) + (f" and {len(keys) - 3} more" if len(keys) > 3 else "")
        unit = doc.data["units"]
        log.warning("%s: units: %s: every length is read in %s, the _mm keys too (%s): × %g to mm",
                    doc.file, unit, unit, shown, scale_mm)


def build_cell(doc: _Doc, validate: bool = True) -> Cell:
    """Build (and validate) a Cell from a schema-checked cell document."""
    d: dict[str, Any] = doc.data
    u = unit_scale_mm(d.get("units", "mm"), doc.at("units"))
    _say_mm_keys_take_the_units(doc, u)
    located = _Located()
    tt, tr = Turntable(**_settings("turntable", d, u)), Track(**_settings("track", d, u))
    features = _all_features(doc, u, located)
    cell = Cell(
        name=str(d.get("name") or Path(doc.file).stem), turntable=tt, track=tr,
        sensor=Sensor(**_settings("sensor", d, u)), features=features,
        spheres=_all_spheres(doc, u, located), meshes=_all_meshes(doc, u, located),
        sampling=Sampling(**_settings("sampling", d, u)),
        visibility=VisibilityOptions(**_settings("visibility", d, u)), **_settings("", d, u),
        source=doc.file, inputs=_referenced_files(doc),
    )
    if "accuracy" in d:  # the instrument (µm, µrad whatever ``units``) and the budgets (lengths)
        cell.instrument, cell.budget = accuracy_from_mapping(d["accuracy"], [f.name for f in features],
                                                             doc.at("accuracy"), length_scale=u)
        reg = (d["accuracy"] or {}).get("registration") if isinstance(d["accuracy"], dict) else None
        if reg is not None:  # the registration settings (strategy, the spheres' calibration)
            if not isinstance(reg, dict):
                raise CellError("must be a mapping (strategy, sphere_calibration_um, spheres)",
                                where=f"{doc.at('accuracy')}.registration")
            cell.registration = registration_from_mapping(reg, [s.name for s in cell.spheres],
                                                          f"{doc.at('accuracy')}.registration")
    if not validate:  # a partial cell, to be completed (lrplan import-step adds the part)
        return cell
    written = [f.normals for f in features]
    axis, track_dir = tt.axis_direction, tr.direction
    try:
        validate_cell(cell)
    except CellError as exc:
        raise _relocate(exc, doc, located) from None
    _keep_exact_normals(features, written)
    tt.axis_direction = _keep_exact_unit(axis, tt.axis_direction)
    tr.direction = _keep_exact_unit(track_dir, tr.direction)
    log.debug("%s: %s", doc.file, cell.summary())
    return cell


def read_cell(path: str | os.PathLike[str], *, validate: bool = True, **options: Any) -> Cell:
    """Read and validate a YAML cell file (lengths converted to mm).

    ``validate=False`` reads a partial cell (no geometry or features yet) to complete.
    """
    if options:
        raise FormatError(f"unknown option(s) {', '.join(options)} for a YAML cell file", where=str(path))
    doc = load_yaml(path)
    if not isinstance(doc.data, dict):
        raise FormatError("must be a mapping of cell keys (turntable, track, sensor, meshes, …)",
                          where=f"{doc.file}:{doc.line(())}")
    _schema_check(doc)
    return build_cell(doc, validate)
