"""YAML cell files, feature/sphere CSV and the cell JSON Schema: round trips and errors."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import re
from pathlib import Path

import jsonschema
import numpy as np
import pytest
import trimesh
from lrplan import importers
from lrplan.errors import CellError, FormatError
from lrplan.importers.csv_features import (
    read_features_csv,
    read_spheres_csv,
    spheres_csv_text,
    write_features_csv,
)
from lrplan.importers.yaml_cell import (
    INLINE_FEATURES_MAX,
    cell_schema,
    mesh_transform,
    read_cell,
    read_features_yaml,
    write_cell,
)
from lrplan.model.cell import (
    Cell,
    Feature,
    MeshPart,
    Sampling,
    Sensor,
    ToolingSphere,
    Track,
    Turntable,
    VisibilityOptions,
    validate_cell,
)

# --------------------------------------------------------------------------- helpers


def _ugly(rng: np.random.Generator, *shape: int, scale: float = 1000.0) -> np.ndarray:
    """Floats with full 53-bit mantissas (no short decimal form)."""
    return rng.normal(size=shape) * scale + rng.random(size=shape) * 1e-7


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def rich_cell(n_features: int = 7, seed: int = 3) -> Cell:
    """A validated cell exercising every field with non-default, non-round values."""
    rng = np.random.default_rng(seed)
    box = trimesh.creation.box(extents=(400.0, 300.0, 200.0))
    names = ["P1", "yes", "1e3", "#hash", "null", "Bohrung_ä 孔", "it's: a \"hole\", x"]
    features = []
    for i in range(n_features):
        n_pts = 1 if i % 3 else 4
        name = names[i] if i < len(names) else f"F{i:04d}"
        features.append(Feature(name=name, kind=("surface_point", "hole", "plane", "slot")[i % 4],
                                points_mm=_ugly(rng, n_pts, 3), normals=_unit(rng.normal(size=(n_pts, 3))),
                                max_incidence_deg=float(rng.uniform(5, 85))))
    spheres = [ToolingSphere(f"TS{j}", _ugly(rng, 3), float(rng.uniform(5, 30))) for j in range(5)]
    static_v = _ugly(rng, 9, 3)  # includes unreferenced vertices
    meshes = [
        MeshPart("work piece", np.asarray(box.vertices) + _ugly(rng, 8, 3, scale=1e-3),
                 np.asarray(box.faces, dtype=np.int64), True),
        MeshPart("column/guard", static_v, np.array([[0, 1, 2], [2, 3, 4], [4, 3, 1]]), False),
    ]
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    cell = Cell(
        name="rich ✓ cell",
        turntable=Turntable(axis_point_mm=_ugly(rng, 3), axis_direction=_unit(np.array([0.01, -0.02, 1.0])),
                            theta_min_deg=-170.25, theta_max_deg=165.125, continuous=True,
                            speed_deg_s=12.3456789),
        track=Track(origin_mm=np.array([3000.1, 0.3, -5.0]) + _ugly(rng, 3, scale=1e-3),
                    direction=_unit(np.array([0.001, 0.0, 1.0])), z_min_mm=-12.5, z_max_mm=2345.678,
                    speed_mm_s=151.1),
        sensor=Sensor(offset_mm=_ugly(rng, 3, scale=10), range_min_mm=321.0, range_max_mm=29999.5,
                      azimuth_min_deg=-99.5, azimuth_max_deg=101.25, elevation_min_deg=-44.1,
                      elevation_max_deg=60.2, time_per_sphere_s=7.7, time_per_point_s=0.33, frame=q),
        features=features, spheres=spheres, meshes=meshes, n_s=4,
        home_z_mm=100.0 + 1e-9, home_theta_deg=-3.3,
        sampling=Sampling(z_step_mm=12.5, theta_step_deg=7.5, n_z=17, n_theta=None),
        visibility=VisibilityOptions(target_tolerance_mm=0.05, sphere_rays=8, sphere_ray_angle_deg=30.5,
                                     robust=True, robust_rays=5, robust_radius_mm=0.75),
    )
    return validate_cell(cell)


def assert_same_cell(a: Cell, b: Cell) -> None:
    """Field-by-field, bit-exact comparison (``source`` and ``inputs``, where it was read from, excepted)."""

    def same(x: object, y: object, where: str) -> None:
        if dataclasses.is_dataclass(x) and not isinstance(x, type):
            assert type(x) is type(y), where
            for f in dataclasses.fields(x):
                if f.name not in ("source", "inputs"):
                    same(getattr(x, f.name), getattr(y, f.name), f"{where}.{f.name}")
        elif isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            xa, ya = np.asarray(x), np.asarray(y)
            assert xa.shape == ya.shape, where
            assert np.array_equal(xa, ya), f"{where}: max diff {np.max(np.abs(xa - ya))}"
        elif isinstance(x, list):
            assert isinstance(y, list) and len(x) == len(y), where
            for i, (u, v) in enumerate(zip(x, y, strict=True)):
                same(u, v, f"{where}[{i}]")
        else:
            assert x == y and type(x) is type(y), f"{where}: {x!r} != {y!r}"

    same(a, b, "cell")


def write_box(path: Path, extents: tuple[float, float, float] = (400.0, 400.0, 400.0)) -> Path:
    trimesh.creation.box(extents=extents).export(path)
    return path


BASE_YAML = """\
name: demo
turntable:
  axis_point_mm: [0, 0, 0]
  theta_range_deg: [-180, 180]
  speed_deg_s: 10
track:
  origin_mm: [3000, 0, 0]
  z_range_mm: [0, 1000]
  speed_mm_s: 100
sensor:
  range_mm: [100, 10000]
  azimuth_deg: [-180, 180]
  elevation_deg: [-80, 80]
home: {z_mm: 0, theta_deg: 0}
meshes:
  - file: box.stl
    rotating: true
features:
  - {name: P1, point: [200, 0, 300], normal: [1, 0, 0]}
  - name: H1
    type: hole
    points: [[0, 200, 300], [0, 200, 310]]
    normals: [[0, 1, 0], [0, 1, 0]]
    max_incidence_deg: 30
spheres:
  - {name: S1, center_mm: [400, 0, 50]}
  - {name: S2, center_mm: [0, 400, 50]}
  - {name: S3, center_mm: [-400, 0, 50]}
"""


@pytest.fixture
def cell_dir(tmp_path: Path) -> Path:
    write_box(tmp_path / "box.stl")
    (tmp_path / "cell.yaml").write_text(BASE_YAML)
    return tmp_path


def _write(cell_dir: Path, text: str, name: str = "cell.yaml") -> Path:
    p = cell_dir / name
    p.write_text(text)
    return p


def _line_of(text: str, needle: str, nth: int = 0) -> int:
    lines = [i + 1 for i, line in enumerate(text.splitlines()) if needle in line]
    return lines[nth]


# --------------------------------------------------------------------------- reading


def test_base_file_reads_with_defaults(cell_dir: Path) -> None:
    cell = importers.read_cell(cell_dir / "cell.yaml")
    assert cell.name == "demo" and cell.source == str(cell_dir / "cell.yaml")
    assert [f.name for f in cell.features] == ["P1", "H1"]
    assert cell.features[0].kind == "surface_point" and cell.features[0].max_incidence_deg == 45.0
    assert cell.features[1].points_mm.shape == (2, 3) and cell.features[1].max_incidence_deg == 30.0
    assert [s.radius_mm for s in cell.spheres] == [19.05] * 3
    assert cell.n_s == 3 and cell.sampling == Sampling() and cell.visibility == VisibilityOptions()
    assert cell.sensor.time_per_sphere_s == Sensor().time_per_sphere_s
    assert cell.meshes[0].name == "box" and cell.meshes[0].rotating and cell.n_triangles == 12
    assert cell.track.z_max_mm == 1000.0 and cell.turntable.speed_deg_s == 10.0


def test_exponent_floats_without_dot_are_numbers(cell_dir: Path) -> None:
    text = BASE_YAML.replace("range_mm: [100, 10000]", "range_mm: [1e2, 1.5e4]")
    cell = read_cell(_write(cell_dir, text))
    assert (cell.sensor.range_min_mm, cell.sensor.range_max_mm) == (100.0, 15000.0)


def test_schema_is_valid_draft_2020_12_and_packaged() -> None:
    schema = cell_schema()
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    jsonschema.Draft202012Validator.check_schema(schema)
    on_disk = json.loads((Path(__file__).parents[1] / "schemas" / "cell.schema.json").read_text())
    assert on_disk == schema


# --------------------------------------------------------------------------- round trip


def test_round_trip_is_exact(tmp_path: Path) -> None:
    cell = rich_cell()
    path = write_cell(cell, tmp_path / "out")
    assert path == tmp_path / "out" / "cell.yaml"
    written = sorted(p.name for p in path.parent.iterdir())
    assert written == ["cell.yaml", "column_guard.ply", "work_piece.ply"]
    back = read_cell(path)
    assert_same_cell(cell, back)
    # and a second generation is byte-identical
    again = write_cell(back, tmp_path / "again")
    assert again.read_text() == path.read_text()
    assert (again.parent / "work_piece.ply").read_bytes() == (path.parent / "work_piece.ply").read_bytes()


def test_round_trip_many_features_goes_through_csv(tmp_path: Path) -> None:
    cell = rich_cell(n_features=INLINE_FEATURES_MAX + 13)
    path = write_cell(cell, tmp_path, name="big.yaml")
    assert (tmp_path / "big_features.csv").is_file()
    assert "features_file: big_features.csv" in path.read_text()
    assert "point:" not in path.read_text()
    assert_same_cell(cell, read_cell(path))


def test_round_trip_obj_meshes_keep_triangles_exact(tmp_path: Path) -> None:
    cell = rich_cell()
    back = read_cell(write_cell(cell, tmp_path, mesh_format="obj"))
    for a, b in zip(cell.meshes, back.meshes, strict=True):
        assert a.name == b.name and a.rotating == b.rotating
        # OBJ drops unreferenced vertices; the triangles themselves are bit-exact
        assert np.array_equal(a.vertices_mm[a.faces], b.vertices_mm[b.faces])


def test_write_refuses_to_overwrite_inputs_and_leaves_them_intact(cell_dir: Path) -> None:
    trimesh.load(cell_dir / "box.stl").export(cell_dir / "box.ply")
    src = _write(cell_dir, BASE_YAML.replace("file: box.stl", "file: box.ply"), "orig.yaml")
    cell = read_cell(src)
    before = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in cell_dir.iterdir()}
    with pytest.raises(FormatError, match="refusing to overwrite an input"):
        write_cell(cell, cell_dir, name="orig.yaml")  # the cell file itself
    with pytest.raises(FormatError, match=r"box\.ply: refusing to overwrite an input"):
        write_cell(cell, cell_dir)  # cell.yaml is new, but box.ply is the source's mesh
    after = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in cell_dir.iterdir()}
    assert after == before  # nothing changed, no temporary files left


def test_write_next_to_inputs_under_other_names_is_fine(cell_dir: Path) -> None:
    cell = read_cell(cell_dir / "cell.yaml")
    out = write_cell(cell, cell_dir / "copy")
    assert_same_cell(cell, read_cell(out))


# --------------------------------------------------------------------------- units, transforms


def test_units_convert_every_length_but_no_angle(cell_dir: Path) -> None:
    text = """\
units: m
turntable: {axis_point_mm: [0.001, 0.002, 0.003], theta_range_deg: [-90, 90], speed_deg_s: 5}
track: {origin_mm: [3, 0, 0], z_range_mm: [0, 1.5], speed_mm_s: 0.2}
sensor: {offset_mm: [0, 0, 0.25], range_mm: [0.1, 20], elevation_deg: [-60, 60]}
home: {z_mm: 0.5, theta_deg: 45}
sampling: {z_step_mm: 0.05, theta_step_deg: 15}
visibility: {target_tolerance_mm: 0.0002, robust_radius_mm: 0.002}
meshes:
  - {file: box.stl}
  - {file: box.stl, units: m, name: metres, rotating: false}
  - {file: box.stl, transform: {translate: [1, 0, 0]}, name: moved}
features: [{name: P, point: [0.2, 0, 0.3], normal: [1, 0, 0], max_incidence_deg: 40}]
spheres:
  - {name: S1, center_mm: [0.4, 0, 0.05], radius_mm: 0.0127}
  - {name: S2, center_mm: [0, 0.4, 0.05]}
  - {name: S3, center_mm: [-0.4, 0, 0.05]}
"""
    cell = read_cell(_write(cell_dir, text))
    assert np.allclose(cell.turntable.axis_point_mm, [1, 2, 3])
    assert (cell.turntable.theta_min_deg, cell.turntable.speed_deg_s) == (-90.0, 5.0)
    assert np.array_equal(cell.track.origin_mm, [3000, 0, 0]) and cell.track.z_max_mm == 1500.0
    assert cell.track.speed_mm_s == 200.0
    assert np.array_equal(cell.sensor.offset_mm, [0, 0, 250]) and cell.sensor.range_max_mm == 20000.0
    assert cell.sensor.elevation_max_deg == 60.0
    assert (cell.home_z_mm, cell.home_theta_deg) == (500.0, 45.0)
    assert cell.sampling.z_step_mm == 50.0 and cell.sampling.theta_step_deg == 15.0
    assert np.isclose(cell.visibility.target_tolerance_mm, 0.2)
    assert np.isclose(cell.visibility.robust_radius_mm, 2.0)
    assert np.allclose(cell.features[0].points_mm, [[200, 0, 300]])
    assert cell.features[0].max_incidence_deg == 40.0
    assert np.isclose(cell.spheres[0].radius_mm, 12.7) and cell.spheres[1].radius_mm == 19.05
    assert np.allclose(cell.spheres[0].center_mm, [400, 0, 50])
    # mesh files are mm unless declared: the STL stays 400 mm, 'units: m' makes it 400 m
    assert np.allclose(np.ptp(cell.meshes[0].vertices_mm, axis=0), 400.0)
    assert np.allclose(np.ptp(cell.meshes[1].vertices_mm, axis=0), 400_000.0)
    assert not cell.meshes[1].rotating
    # translations in a transform are file units (m)
    assert np.allclose(cell.meshes[2].vertices_mm.mean(axis=0), [1000.0, 0, 0])


@pytest.mark.parametrize(("unit", "factor"), [("cm", 10.0), ("inch", 25.4), ("mm", 1.0), ("metre", 1000.0)])
def test_unit_names(cell_dir: Path, unit: str, factor: float) -> None:
    cell = read_cell(_write(cell_dir, f"units: {unit}\n" + BASE_YAML.replace(
        "z_range_mm: [0, 1000]", "z_range_mm: [0, 1000000]").replace(
        "range_mm: [100, 10000]", "range_mm: [1, 1000000]")))
    assert np.allclose(cell.features[0].points_mm, [[200 * factor, 0, 300 * factor]])
    assert np.isclose(cell.spheres[0].center_mm[0], 400 * factor)


def test_glb_mesh_in_metres_is_scaled_and_scene_transforms_apply(cell_dir: Path) -> None:
    scene = trimesh.Scene()
    scene.add_geometry(trimesh.creation.box(extents=(0.4, 0.2, 0.1)), node_name="part",
                       transform=trimesh.transformations.translation_matrix([1.0, 0.0, 0.5]))
    (cell_dir / "part.glb").write_bytes(scene.export(file_type="glb"))
    cell = read_cell(_write(cell_dir, BASE_YAML.replace("file: box.stl", "file: part.glb")))
    v = cell.meshes[0].vertices_mm
    assert np.allclose(v.min(axis=0), [800, -100, 450]) and np.allclose(v.max(axis=0), [1200, 100, 550])


def test_transform_matrix_and_object_forms_agree(cell_dir: Path) -> None:
    rot = mesh_transform({"rotate_deg": [0, 0, 90]})
    assert np.allclose(rot[:3, :3] @ [1, 0, 0], [0, 1, 0])
    obj = {"scale": 2.0, "rotate_deg": [90, 0, 90], "translate": [10, 20, 30]}
    m = mesh_transform(obj)
    # scale first, then x-rotation, then z-rotation, then translation
    p = np.array([1.0, 2.0, 3.0]) * 2.0
    p = np.array([p[0], -p[2], p[1]])  # +90° about x
    p = np.array([-p[1], p[0], p[2]])  # +90° about z
    assert np.allclose(m[:3, :3] @ [1.0, 2.0, 3.0] + m[:3, 3], p + [10, 20, 30])
    matrix_text = "[" + ", ".join("[" + ", ".join(repr(float(x)) for x in row) + "]" for row in m) + "]"
    a = read_cell(_write(cell_dir, BASE_YAML.replace(
        "rotating: true", "rotating: true\n    transform: {scale: 2, rotate_deg: [90, 0, 90], "
                          "translate: [10, 20, 30]}"), "a.yaml"))
    b = read_cell(_write(cell_dir, BASE_YAML.replace(
        "rotating: true", f"rotating: true\n    transform: {matrix_text}"), "b.yaml"))
    box = trimesh.load(cell_dir / "box.stl", process=False)
    assert np.allclose(a.meshes[0].vertices_mm, box.vertices @ m[:3, :3].T + m[:3, 3])
    assert np.allclose(a.meshes[0].vertices_mm, b.meshes[0].vertices_mm)


def test_mirror_transform_keeps_outward_winding(cell_dir: Path) -> None:
    cell = read_cell(_write(cell_dir, BASE_YAML.replace(
        "rotating: true", "rotating: true\n    transform: {scale: [-1, 1, 1]}")))
    m = trimesh.Trimesh(cell.meshes[0].vertices_mm, cell.meshes[0].faces, process=False)
    assert m.volume > 0  # positive signed volume: normals still point out


# --------------------------------------------------------------------------- schema errors


SCHEMA_CASES = [
    # (old, new, needle on the reported line, expected "key path", expected text)
    ("max_incidence_deg: 30", "max_incidence_deg: 95", "max_incidence_deg", "features[1].max_incidence_deg",
     "95 is greater than or equal to the maximum of 90"),
    ("features:", "featurs:", "featurs", "featurs", "unknown key 'featurs'"),
    ("speed_deg_s: 10", "speed_deg_s: fast", "speed_deg_s", "turntable.speed_deg_s", "not of type 'number'"),
    ("speed_mm_s: 100", "speed_mm_s: -5", "speed_mm_s", "track.speed_mm_s",
     "less than or equal to the minimum of 0"),
    ("speed_deg_s: 10", "speed_deg_s: 0", "speed_deg_s", "turntable.speed_deg_s", "minimum of 0"),
    ("origin_mm: [3000, 0, 0]", "origin_mm: [3000, 0]", "origin_mm", "track.origin_mm", "too short"),
    ("name: demo", "name: demo\nn_s: 0", "n_s", "n_s", "less than the minimum of 1"),
    ("name: demo", "name: demo\nn_s: 2.5", "n_s", "n_s", "not of type 'integer'"),
    ("- {name: P1, point:", "- {nme: P1, point:", "nme", "features[0].nme", "unknown key 'nme'"),
    ("normal: [1, 0, 0]}", "nrml: [1, 0, 0]}", "nrml", "features[0].nrml", "did you mean 'normal'"),
    ("type: hole", "type: bolt", "type: bolt", "features[1].type", "'bolt' is not one of"),
    ("name: demo", "name: demo\nunits: furlong", "furlong", "units", "is not one of"),
    ("rotating: true", "rotating: maybe", "rotating", "meshes[0].rotating", "not of type 'boolean'"),
    ("{name: S2, center_mm: [0, 400, 50]}", "{name: S2}", "name: S2", "spheres[1]",
     "'center_mm' is a required property"),
    ("{name: S2, center_mm: [0, 400, 50]}", "{name: S2, center_mm: [0, .nan, 50]}", "name: S2",
     "spheres[1].center_mm[1]", "nan is not a finite number"),
    ("z_range_mm: [0, 1000]", "z_range_mm: [0, .inf]", "z_range_mm", "track.z_range_mm[1]",
     "inf is not a finite number"),
    ("elevation_deg: [-80, 80]", "elevation_deg: 80", "elevation_deg", "sensor.elevation_deg",
     "not of type 'array'"),
    ("home: {z_mm: 0, theta_deg: 0}", "home: {z: 0}", "home:", "home.z", "unknown key 'z'"),
    ("home: {z_mm: 0, theta_deg: 0}", "home: [0, 0]", "home:", "home", "is a list, expected object"),
    ("  - file: box.stl", "  - fil: box.stl", "fil:", "meshes[0].fil", "unknown key 'fil'"),
    ("speed_mm_s: 100", "speed_mm_s: 100\n  speed_mm_s: 200", "speed_mm_s: 200", "track.speed_mm_s",
     "duplicate key 'speed_mm_s'"),
]


@pytest.mark.parametrize(("old", "new", "needle", "key", "text"), SCHEMA_CASES,
                         ids=[c[3] + ":" + c[4][:20] for c in SCHEMA_CASES])
def test_schema_errors_name_file_line_and_key(cell_dir: Path, old: str, new: str, needle: str,
                                              key: str, text: str) -> None:
    assert old in BASE_YAML
    doc = BASE_YAML.replace(old, new, 1)
    path = _write(cell_dir, doc)
    with pytest.raises(FormatError) as info:
        read_cell(path)
    msg = str(info.value)
    line = _line_of(doc, needle)
    assert msg.startswith(f"{path}:{line}: {key}: "), msg
    assert text in msg


def test_all_schema_errors_are_listed_in_line_order(cell_dir: Path) -> None:
    doc = BASE_YAML.replace("speed_mm_s: 100", "speed_mm_s: -1").replace("speed_deg_s: 10", "speed_deg_s: x")
    with pytest.raises(FormatError) as info:
        read_cell(_write(cell_dir, doc))
    msg = str(info.value)
    assert f":{_line_of(doc, 'speed_deg_s')}: turntable.speed_deg_s" in msg.splitlines()[0]
    assert f":{_line_of(doc, 'speed_mm_s')}: track.speed_mm_s" in msg.splitlines()[2]


# --------------------------------------------------------------------------- semantic errors


SEMANTIC_CASES = [
    ("theta_range_deg: [-180, 180]", "theta_range_deg: [180, -180]", "theta_range_deg",
     "turntable.theta range", "inverted"),
    ("z_range_mm: [0, 1000]", "z_range_mm: [1000, 0]", "z_range_mm", "track.z range", "inverted"),
    ("range_mm: [100, 10000]", "range_mm: [10000, 100]", "range_mm: [10000", "sensor range", "inverted"),
    ("azimuth_deg: [-180, 180]", "azimuth_deg: [10, -10]", "azimuth_deg", "sensor azimuth limits",
     "inverted"),
    ("elevation_deg: [-80, 80]", "elevation_deg: [80, -80]", "elevation_deg", "sensor elevation limits",
     "inverted"),
    ("- name: H1", "- name: P1", "- name: P1", "feature 'P1'", "duplicate name"),
    ("{name: S3,", "{name: S1,", "{name: S1, center_mm: [-400", "tooling sphere 'S1'", "duplicate name"),
    ("{name: S3,", "{name: H1,", "{name: H1", "tooling sphere 'H1'", "duplicate name (also a feature)"),
    ("name: demo", "name: demo\nn_s: 4", "spheres:", "spheres", "needs at least 4"),
    ("normal: [1, 0, 0]}", "normal: [0, 0, 0]}", "P1", "feature 'P1'", "zero normal"),
    ("home: {z_mm: 0, theta_deg: 0}", "home: {z_mm: 5000, theta_deg: 0}", "home:", "home",
     "outside the track"),
    ("origin_mm: [3000, 0, 0]", "origin_mm: [3000, 0, 0]\n  direction: [0, 0, 0]", "direction",
     "track.direction", "zero vector"),
]


@pytest.mark.parametrize(("old", "new", "needle", "item", "text"), SEMANTIC_CASES,
                         ids=[c[3] + ":" + c[4] for c in SEMANTIC_CASES])
def test_cell_errors_name_item_and_line(cell_dir: Path, old: str, new: str, needle: str,
                                        item: str, text: str) -> None:
    assert old in BASE_YAML
    doc = BASE_YAML.replace(old, new, 1)
    path = _write(cell_dir, doc)
    with pytest.raises(CellError) as info:
        read_cell(path)
    msg = str(info.value)
    line = _line_of(doc, needle, -1 if "duplicate" in text else 0)
    assert msg.startswith(f"{path}:{line}: {item}: "), msg
    assert text in msg


def test_no_geometry_and_point_form_errors(cell_dir: Path) -> None:
    doc = re.sub(r"meshes:\n  - file: box.stl\n    rotating: true\n", "meshes: []\n", BASE_YAML)
    with pytest.raises(CellError, match=r"meshes: the cell has no geometry"):
        read_cell(_write(cell_dir, doc))
    both = BASE_YAML.replace("normal: [1, 0, 0]}", "normal: [1, 0, 0], points: [[1, 2, 3]], "
                                                   "normals: [[1, 0, 0]]}")
    with pytest.raises(FormatError, match=r"features\[0\]: give either point\+normal or points"):
        read_cell(_write(cell_dir, both))
    neither = BASE_YAML.replace("point: [200, 0, 300], normal: [1, 0, 0]", "type: hole")
    with pytest.raises(FormatError, match=r"features\[0\]: has no point"):
        read_cell(_write(cell_dir, neither))
    counts = BASE_YAML.replace("normals: [[0, 1, 0], [0, 1, 0]]", "normals: [[0, 1, 0]]")
    with pytest.raises(FormatError, match=r"features\[1\]\.normals: has 2 points but 1 normals"):
        read_cell(_write(cell_dir, counts))
    lone = BASE_YAML.replace(", normal: [1, 0, 0]", "")
    with pytest.raises(FormatError, match=r"features\[0\]: 'normal' is a dependency of 'point'"):
        read_cell(_write(cell_dir, lone))


def test_bad_files(cell_dir: Path, tmp_path: Path) -> None:
    with pytest.raises(FormatError, match="file not found"):
        importers.read_cell(tmp_path / "nope.yaml")
    with pytest.raises(FormatError, match=r"cell\.yaml:3: is not valid YAML: .*expected ',' or ']'"):
        read_cell(_write(cell_dir, "name: a\nturntable: {axis: [1, 2\n"))
    with pytest.raises(FormatError, match="is empty"):
        read_cell(_write(cell_dir, "# only a comment\n"))
    with pytest.raises(FormatError, match="must be a mapping"):
        read_cell(_write(cell_dir, "- 1\n- 2\n"))
    (cell_dir / "bin.yaml").write_bytes(b"\xff\xfe\x00garbage\x81")
    with pytest.raises(FormatError, match="not UTF-8"):
        read_cell(cell_dir / "bin.yaml")
    with pytest.raises(FormatError, match="recursive alias"):
        read_cell(_write(cell_dir, "a: &x [1, *x]\n"))
    with pytest.raises(FormatError, match="not valid YAML"):
        read_cell(_write(cell_dir, "a: !!python/object:os.system ls\n"))
    with pytest.raises(FormatError, match="not valid YAML"):
        read_cell(_write(cell_dir, "a: 1\n---\nb: 2\n"))


def test_mesh_file_errors_name_the_file(cell_dir: Path) -> None:
    doc = BASE_YAML.replace("file: box.stl", "file: missing.stl")
    with pytest.raises(FormatError) as info:
        read_cell(_write(cell_dir, doc))
    assert f":{_line_of(doc, 'missing.stl')}: meshes[0].file: mesh file not found: " in str(info.value)
    assert str(cell_dir / "missing.stl") in str(info.value)
    (cell_dir / "empty.obj").write_text("# nothing\n")
    doc = BASE_YAML.replace("file: box.stl", "file: empty.obj")
    with pytest.raises(FormatError, match=r"meshes\[0\]\.file: .*empty\.obj: the file contains no triangles"):
        read_cell(_write(cell_dir, doc))
    (cell_dir / "junk.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 5\n")
    with pytest.raises(FormatError, match=r"junk\.ply"):
        read_cell(_write(cell_dir, BASE_YAML.replace("file: box.stl", "file: junk.ply")))
    with pytest.raises(FormatError, match="no meshes reader"):
        (cell_dir / "a.txt").write_text("x")
        read_cell(_write(cell_dir, BASE_YAML.replace("file: box.stl", "file: a.txt")))


# --------------------------------------------------------------------------- CSV and feature files


FEATURES_CSV = """\
# exported from the CMM program
name,type,x,y,z,nx,ny,nz,max_incidence_deg
P1,surface_point,200,0,300,1,0,0,40
H7,hole,0,200,300,0,1,0,30

H7,hole,0,200,310,0,2,0,30
"plane, top",plane,1,1,500,0,0,1,45
H7,hole,0,200,320,0,1,0,30
"""


def test_csv_multi_point_features_group_by_name(tmp_path: Path) -> None:
    p = tmp_path / "f.csv"
    p.write_text(FEATURES_CSV)
    feats = importers.read_features(p)
    assert [f.name for f in feats] == ["P1", "H7", "plane, top"]
    h7 = feats[1]
    assert h7.kind == "hole" and h7.max_incidence_deg == 30.0
    assert np.array_equal(h7.points_mm, [[0, 200, 300], [0, 200, 310], [0, 200, 320]])
    assert np.array_equal(h7.normals[1], [0, 2, 0])  # normalised by validate_cell, not the reader


def test_csv_unit_column_and_defaults(tmp_path: Path) -> None:
    p = tmp_path / "f.csv"
    p.write_text("name,x,y,z,nx,ny,nz,unit\nA,1,2,3,0,0,1,m\nB,1,2,3,0,0,1,\nC,1,0,0,1,0,0,inch\n")
    a, b, c = read_features_csv(p)
    assert np.array_equal(a.points_mm, [[1000, 2000, 3000]]) and np.array_equal(b.points_mm, [[1, 2, 3]])
    assert np.allclose(c.points_mm, [[25.4, 0, 0]])
    assert a.kind == "surface_point" and a.max_incidence_deg == 45.0
    assert np.array_equal(read_features_csv(p, units="cm")[1].points_mm, [[10, 20, 30]])


CSV_ERRORS = [
    ("name,x,y,z,nx,ny\nA,1,2,3,0,0\n", ":1", "header lacks column(s) nz"),
    ("name,x,y,z,nx,ny,nz\nA,1,2,3,0,0,1\nB,1,two,3,0,0,1\n", ":3: column 'y'", "'two' is not a number"),
    ("name,x,y,z,nx,ny,nz\nA,1,2,3,0,0\n", ":2", "has 6 fields, the header has 7"),
    ("name,x,y,z,nx,ny,nz\nA,1,nan,3,0,0,1\n", ":2: column 'y'", "not a finite number"),
    ("name,x,y,z,nx,ny,nz,max_incidence_deg\nA,1,2,3,0,0,1,90\n", ":2: column 'max_incidence_deg'",
     "outside (0°, 90°)"),
    ("name,x,y,z,nx,ny,nz\nA,1,2,3,0,0,0\n", ":2: columns 'nx','ny','nz'", "zero normal"),
    ("name,type,x,y,z,nx,ny,nz\nA,hole,1,2,3,0,0,1\nA,slot,1,2,4,0,0,1\n", ":3: column 'type'",
     "but 'hole' on line 2"),
    ("name,type,x,y,z,nx,ny,nz\nA,bolt,1,2,3,0,0,1\n", ":2: column 'type'", "unknown feature type 'bolt'"),
    ("name,x,y,z,nx,ny,nz,unit\nA,1,2,3,0,0,1,furlong\n", ":2: column 'unit'", "unknown length unit"),
    ("name,x,y,z,nx,ny,nz\n,1,2,3,0,0,1\n", ":2: column 'name'", "empty name"),
    ("# c\nname,x,y,z,nx,ny,nz\n# c\n\n\"A,1,2,3,0,0,1\n", ":5", "has 1 fields"),
    ("# comment only\n\n", "", "is empty"),
    ("name,x,x,y,z,nx,ny,nz\n", ":1", "duplicate column(s) x"),
]


@pytest.mark.parametrize(("text", "where", "message"), CSV_ERRORS, ids=[c[2] for c in CSV_ERRORS])
def test_csv_errors_name_line_and_column(tmp_path: Path, text: str, where: str, message: str) -> None:
    p = tmp_path / "f.csv"
    p.write_text(text)
    with pytest.raises(FormatError) as info:
        read_features_csv(p)
    msg = str(info.value)
    assert msg.startswith(f"{p}{where}: "), msg
    assert message in msg


def test_csv_not_utf8_and_nul(tmp_path: Path) -> None:
    p = tmp_path / "f.csv"
    p.write_bytes(b"name,x\n\xff\xfe")
    with pytest.raises(FormatError, match="not UTF-8"):
        read_features_csv(p)
    p.write_bytes(b"name,x,y,z,nx,ny,nz\nA\x00,1,2,3,0,0,1\n")
    with pytest.raises(FormatError, match=r"f\.csv:2: column 'name': .*control character"):
        read_features_csv(p)


def test_spheres_csv(tmp_path: Path) -> None:
    p = tmp_path / "s.csv"
    p.write_text("name,x,y,z,radius\nS1,1,2,3,19.05\nS2,4,5,6,12.7\n")
    s1, s2 = read_spheres_csv(p)
    assert s1.name == "S1" and np.array_equal(s1.center_mm, [1, 2, 3]) and s2.radius_mm == 12.7
    p.write_text("name,x,y,z,radius\nS1,1,2,3,19.05\nS1,4,5,6,12.7\n")
    with pytest.raises(FormatError, match=r"s\.csv:3: column 'name': duplicate sphere name 'S1'"):
        read_spheres_csv(p)
    p.write_text("name,x,y,z,radius\nS1,1,2,3,-1\n")
    with pytest.raises(FormatError, match=r"s\.csv:2: column 'radius': radius must be positive"):
        read_spheres_csv(p)
    spheres = [ToolingSphere("#a, b", np.array([0.1, 0.2, 1 / 3]), 19.05)]
    p.write_text(spheres_csv_text(spheres))
    (back,) = read_spheres_csv(p)
    assert back.name == "#a, b" and np.array_equal(back.center_mm, spheres[0].center_mm)


def test_duplicate_between_inline_and_csv_names_the_csv_line(cell_dir: Path) -> None:
    (cell_dir / "f.csv").write_text(FEATURES_CSV)
    doc = BASE_YAML.replace("features:\n", "features_file: f.csv\nfeatures:\n")
    with pytest.raises(CellError) as info:
        read_cell(_write(cell_dir, doc))
    assert str(info.value).startswith(f"{cell_dir / 'f.csv'}:3: feature 'P1': duplicate name")


def test_feature_files_combine(cell_dir: Path) -> None:
    (cell_dir / "f.csv").write_text(FEATURES_CSV.replace("P1,", "Q1,"))
    (cell_dir / "s.csv").write_text("name,x,y,z,radius\nS4,1,2,3,19.05\nS5,4,5,6,12.7\n")
    (cell_dir / "more.yaml").write_text(
        "units: cm\nfeatures:\n  - {name: Y1, point: [1, 2, 3], normal: [0, 0, 1]}\n")
    doc = BASE_YAML.replace("features:\n",
                            "features_file: [f.csv, more.yaml]\nspheres_file: s.csv\nfeatures:\n")
    cell = read_cell(_write(cell_dir, doc))
    assert cell.feature_names == ["P1", "H1", "Q1", "H7", "plane, top", "Y1"]
    assert np.array_equal(cell.features[-1].points_mm, [[10, 20, 30]])
    assert cell.sphere_names == ["S1", "S2", "S3", "S4", "S5"]
    missing = doc.replace("spheres_file: s.csv", "spheres_file: nope.csv")
    with pytest.raises(FormatError, match=r"cell\.yaml:\d+: spheres_file: spheres file not found"):
        read_cell(_write(cell_dir, missing))
    missing = doc.replace("[f.csv, more.yaml]", "[f.csv, gone.yaml]")
    with pytest.raises(FormatError, match=r"cell\.yaml:18: features_file\[1\]: features file not found"):
        read_cell(_write(cell_dir, missing))


def test_features_yaml_file_and_errors(tmp_path: Path) -> None:
    p = tmp_path / "f.yaml"
    p.write_text("- {name: A, point: [1, 2, 3], normal: [0, 0, 1]}\n- {name: B, point: [1, 2, 3]}\n")
    with pytest.raises(FormatError, match=r"f\.yaml:2: \[1\]: 'normal' is a dependency"):
        read_features_yaml(p)
    p.write_text("- {name: A, point: [1, 2, 3], normal: [0, 0, 1]}\n")
    (a,) = importers.read_features(p)
    assert a.name == "A" and np.array_equal(a.points_mm, [[1, 2, 3]])


def test_csv_writer_round_trip_exact(tmp_path: Path) -> None:
    cell = rich_cell(n_features=12)
    p = tmp_path / "f.csv"
    write_features_csv(cell.features, p)
    back = read_features_csv(p)
    assert [f.name for f in back] == [f.name for f in cell.features]
    for a, b in zip(cell.features, back, strict=True):
        assert np.array_equal(a.points_mm, b.points_mm) and np.array_equal(a.normals, b.normals)
        assert a.kind == b.kind and a.max_incidence_deg == b.max_incidence_deg


def test_documented_example_matches_the_schema() -> None:
    import yaml
    from lrplan.importers import yaml_cell

    block = (yaml_cell.__doc__ or "").split("::\n", 1)[1]
    data = yaml.safe_load("\n".join(line[4:] for line in block.splitlines()))
    assert list(jsonschema.Draft202012Validator(cell_schema()).iter_errors(data)) == []
    assert data["features_file"] == "more_features.csv"


def test_too_few_spheres_from_a_file_points_at_spheres_file(cell_dir: Path) -> None:
    (cell_dir / "s.csv").write_text("name,x,y,z,radius\nS4,1,2,3,19.05\n")
    doc = re.sub(r"spheres:\n(  - .*\n)+", "spheres_file: s.csv\n", BASE_YAML)
    with pytest.raises(CellError) as info:
        read_cell(_write(cell_dir, doc))
    line = _line_of(doc, "spheres_file")
    assert str(info.value).startswith(f"{cell_dir / 'cell.yaml'}:{line}: spheres: has 1")


def test_written_unit_normals_are_kept_to_the_last_bit() -> None:
    """A normal written as a unit vector (within 4 ulp) is kept as written, bit for bit;
    any other is the validated (normalised) one; every feature at once, as one by one."""
    from lrplan.importers.yaml_cell.building import _keep_exact_normals, _keep_exact_unit
    from lrplan.model.cell import Feature

    rng = np.random.default_rng(5)
    raw = rng.normal(size=(40, 3))
    unit = raw / np.linalg.norm(raw, axis=1, keepdims=True)
    written = [unit[:3], raw[3:5], np.vstack([unit[5], raw[6]]), unit[7:8], raw[8:9] * 1e-3]
    normalised = [w / np.linalg.norm(w, axis=1, keepdims=True) for w in written]
    feats = [Feature(name=f"F{i}", kind="surface_point", points_mm=np.zeros((len(w), 3)), normals=n.copy())
             for i, (w, n) in enumerate(zip(written, normalised, strict=True))]
    _keep_exact_normals(feats, written)
    for f, w, n in zip(feats, written, normalised, strict=True):
        want = _keep_exact_unit(w, n)
        assert np.array_equal(f.normals, want) and f.normals.dtype == np.float64
    assert np.array_equal(feats[0].normals, written[0]) and np.array_equal(feats[1].normals, normalised[1])
    assert np.array_equal(feats[2].normals[0], written[2][0]) and np.array_equal(feats[2].normals[1],
                                                                                normalised[2][1])
