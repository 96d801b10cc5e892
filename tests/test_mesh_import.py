"""Mesh importer: STL/OBJ/PLY/OFF/GLB/glTF through trimesh, units, scene transforms, errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh
from conftest import shared_path
from lrplan import importers
from lrplan.errors import FormatError
from lrplan.importers.mesh import LENGTH_UNITS, read_meshes, unit_scale_mm, write_mesh
from lrplan.model.cell import MeshPart


def _box() -> trimesh.Trimesh:
    return trimesh.creation.box(extents=(400.0, 200.0, 100.0))


def _triangles(part: MeshPart) -> np.ndarray:
    """Triangles as sorted vertex-coordinate tuples: independent of vertex order and indexing."""
    tri = part.vertices_mm[part.faces]  # (F, 3, 3)
    keyed = np.sort(tri.round(6).reshape(len(tri), -1).view(
        [("", tri.dtype)] * 9).reshape(-1))
    return keyed


@pytest.mark.parametrize("ext", ["stl", "obj", "ply", "off", "glb"])
def test_every_format_reads_the_same_triangles(tmp_path: Path, ext: str) -> None:
    box = _box()
    path = tmp_path / f"part.{ext}"
    box.export(path)
    (part,) = importers.read_meshes(path, units="mm")
    assert part.name == "part" and part.rotating and part.n_triangles == 12
    assert part.vertices_mm.dtype == np.float64 and part.faces.dtype == np.int64
    ref = MeshPart("ref", np.asarray(box.vertices), np.asarray(box.faces))
    assert np.array_equal(_triangles(part), _triangles(ref))
    assert np.allclose(part.vertices_mm.min(axis=0), [-200, -100, -50])


def test_gltf_with_buffers_and_upper_case_extension(tmp_path: Path) -> None:
    scene = trimesh.Scene(_box())
    files = scene.export(file_type="gltf")  # dict: name → bytes (json + buffers)
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
    gltf = next(tmp_path.glob("*.gltf"))
    upper = gltf.rename(tmp_path / "PART.GLTF")
    (part,) = importers.read_meshes(upper)
    # glTF is metres by specification: 400 → 400 000 mm
    assert np.allclose(np.ptp(part.vertices_mm, axis=0), [400_000, 200_000, 100_000])


def test_glb_scene_graph_transforms_and_metres(tmp_path: Path) -> None:
    scene = trimesh.Scene()
    rot = trimesh.transformations.rotation_matrix(np.pi / 2, [0, 0, 1])
    move = trimesh.transformations.translation_matrix([1.0, 2.0, 3.0])
    scene.add_geometry(trimesh.creation.box(extents=(0.4, 0.2, 0.1)), node_name="a", transform=move @ rot)
    scene.add_geometry(trimesh.creation.icosphere(subdivisions=1, radius=0.05), node_name="b",
                       transform=trimesh.transformations.translation_matrix([-1.0, 0.0, 0.0]))
    path = tmp_path / "scene.glb"
    path.write_bytes(scene.export(file_type="glb"))
    parts = {p.name: p for p in read_meshes(path, rotating=False)}
    assert set(parts) == {"scene/a", "scene/b"}
    a, b = parts["scene/a"], parts["scene/b"]
    assert not a.rotating and not b.rotating
    # rotated 90° about z: x-extent 200 mm, y-extent 400 mm; centred at (1000, 2000, 3000) mm
    assert np.allclose(a.vertices_mm.min(axis=0), [900, 1800, 2950])
    assert np.allclose(a.vertices_mm.max(axis=0), [1100, 2200, 3050])
    assert np.allclose(np.linalg.norm(b.vertices_mm - [-1000, 0, 0], axis=1), 50.0)
    # explicit units override the declaration, scale overrides both
    (a_mm,) = [p for p in read_meshes(path, units="mm") if p.name.endswith("/a")]
    assert np.allclose(a_mm.vertices_mm.max(axis=0), [1.1, 2.2, 3.05])
    (a_sc,) = [p for p in read_meshes(path, scale=25.4, units="m") if p.name.endswith("/a")]
    assert np.allclose(a_sc.vertices_mm, a_mm.vertices_mm * 25.4)


def test_mirroring_node_keeps_outward_winding(tmp_path: Path) -> None:
    scene = trimesh.Scene()
    scene.add_geometry(_box(), node_name="m", transform=np.diag([-1.0, 1.0, 1.0, 1.0]))
    path = tmp_path / "mirror.glb"
    path.write_bytes(scene.export(file_type="glb"))
    (part,) = read_meshes(path, units="mm")
    assert trimesh.Trimesh(part.vertices_mm, part.faces, process=False).volume > 0


def test_non_mesh_geometry_is_skipped(tmp_path: Path) -> None:
    scene = trimesh.Scene()
    scene.add_geometry(trimesh.PointCloud(np.random.default_rng(0).random((20, 3))), node_name="cloud")
    scene.add_geometry(trimesh.load_path(np.array([[0.0, 0, 0], [1, 1, 1]])), node_name="curve")
    scene.add_geometry(_box(), node_name="solid")
    path = tmp_path / "mixed.glb"
    path.write_bytes(scene.export(file_type="glb"))
    parts = read_meshes(path, units="mm")
    assert [p.name for p in parts] == ["mixed"] and parts[0].n_triangles == 12
    only = trimesh.Scene()
    only.add_geometry(trimesh.PointCloud(np.random.default_rng(0).random((20, 3))), node_name="cloud")
    path2 = tmp_path / "cloud.glb"
    path2.write_bytes(only.export(file_type="glb"))
    with pytest.raises(FormatError, match=r"cloud\.glb: the file contains no triangles"):
        read_meshes(path2)


@pytest.mark.parametrize(("name", "content"), [
    ("empty.stl", b""),
    ("junk.stl", b"solid x\nfacet normal oops\n"),
    ("junk.ply", b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nend_header\n1\n"),
    ("junk.obj", b"v 1 2\nf 1 2 9\n"),
    ("junk.glb", b"glTF\x02\x00\x00\x00garbage"),
    ("junk.off", b"OFF\n3 1 0\n0 0 0\n"),
    ("text.gltf", b"{not json"),
])
def test_unreadable_or_empty_files_name_the_file(tmp_path: Path, name: str, content: bytes) -> None:
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(FormatError) as info:
        importers.read_meshes(path)
    assert str(info.value).startswith(str(path))


def test_missing_file_and_bad_options(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match="file not found"):
        importers.read_meshes(tmp_path / "none.stl")
    path = tmp_path / "b.stl"
    _box().export(path)
    with pytest.raises(FormatError, match="unknown length unit 'furlong'"):
        read_meshes(path, units="furlong")
    with pytest.raises(FormatError, match="scale must be a positive number"):
        read_meshes(path, scale=-2.0)
    with pytest.raises(FormatError, match="no meshes reader"):
        (tmp_path / "x.xyz1").write_text("")
        importers.read_meshes(tmp_path / "x.xyz1")


def test_units_table() -> None:
    assert unit_scale_mm("M", "w") == 1000.0 and unit_scale_mm(" inch ", "w") == 25.4
    assert LENGTH_UNITS["cm"] == 10.0
    with pytest.raises(FormatError, match="w: unknown length unit"):
        unit_scale_mm(3, "w")


def test_write_mesh_ply_is_bit_exact_and_standard(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    v = rng.normal(size=(50, 3)) * 1234.5678 + rng.random((50, 3)) * 1e-9
    f = rng.integers(0, 40, size=(70, 3))  # vertices 40..49 unreferenced, degenerate faces kept
    f[0] = [3, 3, 5]
    part = MeshPart("odd name ä", v, f, rotating=False)
    path = tmp_path / "p.ply"
    write_mesh(part, path)
    head = path.read_bytes()[:300]
    assert b"format binary_little_endian 1.0" in head and b"property double x" in head
    (back,) = read_meshes(path)
    assert np.array_equal(back.vertices_mm, v) and np.array_equal(back.faces, f)
    # an independent reader (trimesh directly) agrees
    m = trimesh.load(path, process=False)
    assert np.array_equal(np.asarray(m.vertices), v)
    obj = tmp_path / "p.obj"
    write_mesh(part, obj, "obj")
    (back_obj,) = read_meshes(obj)
    assert np.array_equal(back_obj.vertices_mm[back_obj.faces], v[f])
    with pytest.raises(FormatError, match="cannot write meshes as 'stl'"):
        write_mesh(part, tmp_path / "p.stl", "stl")


def test_real_step_part_through_trimesh_skips_point_cloud() -> None:
    # NIST CTC 01 (STEP AP242, mm): 11,176 triangles + a PointCloud "COMPOUND" (shared/data/cad/README.md)
    path = shared_path("data", "cad", "nist_ctc_01_asme1_ap242-e1.stp")
    parts = read_meshes(path)
    assert len(parts) == 1 and parts[0].n_triangles == 11_176
    assert parts[0].name == "nist_ctc_01_asme1_ap242-e1"
    assert np.allclose(parts[0].vertices_mm.min(axis=0), [-400, -225, -100], atol=1e-3)
    assert np.allclose(parts[0].vertices_mm.max(axis=0), [400, 225, 50], atol=1e-3)


def _ply_variants(m: trimesh.Trimesh) -> dict[str, bytes]:
    """One mesh as PLY files of every encoding: trimesh's ascii and binary (float32), big-endian
    float32 with a vertex colour and a face flag around the list (uint count, 'vertex_index'),
    an element before the vertices and one after the faces."""
    v, f = m.vertices, m.faces
    out = {"ascii": trimesh.exchange.ply.export_ply(m, encoding="ascii"),
           "binary": trimesh.exchange.ply.export_ply(m, encoding="binary")}
    head = (f"ply\nformat binary_big_endian 1.0\ncomment units ignored\nelement camera 1\nproperty float t\n"
            f"element vertex {len(v)}\nproperty float x\nproperty float y\nproperty float z\n"
            f"property uchar red\nelement face {len(f)}\nproperty uchar before\n"
            f"property list uint int vertex_index\nproperty uchar flag\nelement edge 1\n"
            f"property int vertex1\nproperty int vertex2\nend_header\n").encode()
    vr = np.zeros(len(v), dtype=[("x", ">f4"), ("y", ">f4"), ("z", ">f4"), ("r", "u1")])
    vr["x"], vr["y"], vr["z"], vr["r"] = *v.T, 7
    fr = np.zeros(len(f), dtype=[("b", "u1"), ("n", ">u4"), ("i", ">i4", (3,)), ("fl", "u1")])
    fr["n"], fr["i"] = 3, f
    out["big_endian"] = head + np.float32(1).byteswap().tobytes() + vr.tobytes() + fr.tobytes() + bytes(8)
    rows = "\n".join(f"{a!r} {b!r} {c!r}" for a, b, c in v.tolist())
    faces = "\n".join(f"3 {a} {b} {c}" for a, b, c in f.tolist())
    out["ascii_double"] = (f"ply\nformat ascii 1.0\nelement vertex {len(v)}\nproperty double x\n"
                           f"property double y\nproperty double z\nelement face {len(f)}\n"
                           f"property list uchar int vertex_indices\nend_header\n{rows}\n{faces}\n").encode()
    return out


def test_ply_reader_gives_what_trimesh_reads(tmp_path: Path) -> None:
    """The numpy PLY reader (no trimesh import) against trimesh's loader, bit for bit, on
    every encoding; polygons still go through trimesh (triangulated as before)."""
    from lrplan.importers.ply import read_ply

    m = trimesh.creation.icosphere(2)
    m.vertices = m.vertices * 123.456789 + [1e3, -2e3, 0.5]
    for name, data in _ply_variants(m).items():
        path = tmp_path / f"{name}.ply"
        path.write_bytes(data)
        read = read_ply(path)
        assert read is not None, name
        ref = next(iter(trimesh.load_scene(str(path), process=False).geometry.values()))
        assert np.array_equal(np.asarray(read[0], dtype=np.float64), ref.vertices), name
        assert np.array_equal(read[1], ref.faces) and read[1].dtype == np.int64, name
        (part,) = read_meshes(path)
        assert np.array_equal(part.vertices_mm, ref.vertices) and np.array_equal(part.faces, ref.faces)
    quad = tmp_path / "quad.ply"
    quad.write_text("ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\n"
                    "property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
                    "0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n")
    assert read_ply(quad) is None
    (part,) = read_meshes(quad)
    assert part.n_triangles == 2


@pytest.mark.parametrize(("content", "message"), [
    (b"solid x\n", "not a PLY file"),
    (b"ply\nformat ascii 1.0\nelement vertex x\nend_header\n", "header line 3 is not valid"),
    (b"ply\nformat binary_middle_endian 1.0\nend_header\n", "header line 2 is not valid"),
    (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float128 x\nend_header\n", "line 4 is not valid"),
    (b"ply\nelement vertex 0\nend_header\n", "no 'format' line"),
    (b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nend_header\n1 2\n3 4\n",
     "need the properties x, y and z"),
    (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n"
     b"end_header\n1 2 zz\n", "not numeric"),
    (b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty double x\nproperty double y\n"
     b"property double z\nend_header\n" + bytes(40), "ends inside the vertex element"),
])
def test_a_bad_ply_file_is_a_clear_error(tmp_path: Path, content: bytes, message: str) -> None:
    path = tmp_path / "bad.ply"
    path.write_bytes(content)
    with pytest.raises(FormatError, match=message) as info:
        read_meshes(path)
    assert str(info.value).startswith(str(path))
