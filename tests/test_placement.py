"""CAD placed on the table: one placement moves a part's meshes, feature points, normals
and nominals together (import-step --translate/--rotate, a YAML mesh's transform with its
own features), QIF features beside a moved mesh are an error, import-step --cell says
what of the cell file's own part it keeps, and every target ends on the part."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import shared_path
from lrplan.app.cli import main
from lrplan.errors import FormatError
from lrplan.importers import read_cell
from lrplan.importers.step import placement_matrix, step_cell
from lrplan.visibility.onpart import place_on_part, probe_points, surface_of

CELL = Path(__file__).parent / "data" / "step" / "cell.yaml"


def test_placement_matrix_turns_right_handed_then_moves() -> None:
    m = placement_matrix((1.0, 2.0, 3.0), [("x", 90.0)])
    assert np.allclose(m[:3, :3] @ [0, 1, 0], [0, 0, 1]) and np.allclose(m[:3, 3], [1, 2, 3])
    assert np.allclose(placement_matrix(None, [("y", 90.0)])[:3, :3] @ [0, 0, 1], [1, 0, 0])
    assert np.allclose(placement_matrix(None, [("z", 90.0)])[:3, :3] @ [1, 0, 0], [0, 1, 0])
    with pytest.raises(FormatError, match="cannot rotate about 'w'"):
        placement_matrix(None, [("w", 1.0)])


def _on_part(cell) -> float:  # type: ignore[no-untyped-def]
    surface = surface_of(cell.meshes)
    pts = np.concatenate([f.points_mm for f in cell.features])
    nrm = np.concatenate([f.normals for f in cell.features])
    return float(probe_points(surface, pts, nrm).ok.mean())


def test_import_step_places_ftc06_upright_with_its_features() -> None:
    step = shared_path("data", "cad", "nist_ftc_06_asme1_ap242-e2.stp")
    qif = shared_path("data", "cad", "nist_ftc_06_asme1_ap242.qif")
    cell = step_cell(step, qif, CELL, rotate=[("x", 180.0)], translate_mm=(0, 48.9, 40))
    part = [m for m in cell.meshes if m.name.startswith("nist_ftc_06")]
    lo = np.min([m.vertices_mm.min(axis=0) for m in part], axis=0)
    assert lo[2] == pytest.approx(40.0, abs=1e-3)  # its lowest point on the plate, not below the table
    assert _on_part(cell) == 1.0  # points, normals and nominals moved with the meshes
    circles = [f for f in cell.features if f.nominal is not None and f.nominal.shape == "circle"]
    assert circles and all(c.nominal.centre_mm[2] > 40 for c in circles)
    assert {w for w, _, _ in cell.left_out} >= {"characteristic", "feature"}  # listed, not silent


def test_yaml_mesh_transform_moves_the_features_that_belong_to_it(tmp_path: Path) -> None:
    step = shared_path("data", "cad", "nist_ctc_01_asme1_ap242-e1.stp")
    qif = shared_path("data", "cad", "nist_ctc_01_asme1_ap242.qif")
    shutil.copy(step, tmp_path / "part.stp")
    shutil.copy(qif, tmp_path / "part.qif")
    base = CELL.read_text(encoding="utf-8")
    (tmp_path / "cell.yaml").write_text(
        base + "meshes:\n  - {name: ctc01, file: part.stp, features: part.qif, "
        "transform: {translate: [0, 0, 140]}}\n", encoding="utf-8")
    cell = read_cell(tmp_path / "cell.yaml")
    assert len(cell.features) == 13 and all(f.derived for f in cell.features)
    place_on_part(cell)  # derived points are placed on the part (or said so)
    assert _on_part(cell) == 1.0
    assert min(f.points_mm[:, 2].min() for f in cell.features) > 40
    (tmp_path / "bad.yaml").write_text(
        base + "features_file: part.qif\nmeshes:\n  - {name: ctc01, file: part.stp, "
        "transform: {translate: [0, 0, 140]}}\n", encoding="utf-8")
    with pytest.raises(FormatError, match="part-frame features.*moved by a transform"):
        read_cell(tmp_path / "bad.yaml")


def test_import_step_with_the_init_template_says_what_it_keeps(tmp_path: Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    step = shared_path("data", "cad", "nist_ctc_01_asme1_ap242-e1.stp")
    qif = shared_path("data", "cad", "nist_ctc_01_asme1_ap242.qif")
    assert main(["init", str(tmp_path / "tpl")]) == 0
    capsys.readouterr()
    out = tmp_path / "cell.usda"
    template = str(tmp_path / "tpl" / "cell.yaml")
    assert main(["import-step", str(step), "--features", str(qif), "--cell", template,
                 "--translate", "0", "0", "140", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "left out the cell file's 18 own feature(s)" in " ".join(text.split())
    assert "the lrplan init template's example part" in " ".join(text.split())
    assert "kept the cell file's mesh(es) fixture" in " ".join(text.split())
    cell = read_cell(out)
    assert len(cell.features) == 13 + 2 and not any(m.name == "part" for m in cell.meshes)  # + its 2 lines
    assert cell.left_out  # carried through the stage


def test_a_given_point_off_the_part_is_an_error_naming_it(tmp_path: Path) -> None:
    """A point the input gives 6 mm above the part: an error with the feature, the distance
    and the fix (lrplan never sends the radar into the air)."""
    from lrplan.app.pipeline import load
    from lrplan.errors import CellError

    step = shared_path("data", "cad", "nist_ctc_01_asme1_ap242-e1.stp")
    shutil.copy(step, tmp_path / "part.stp")
    (tmp_path / "features.csv").write_text("name,type,x,y,z,nx,ny,nz\nAIR,surface_point,0,0,56,0,0,1\n"
                                           "TOP,surface_point,0,0,50,0,0,1\n", encoding="utf-8")
    (tmp_path / "cell.yaml").write_text(CELL.read_text(encoding="utf-8")
                                        + "features_file: features.csv\nmeshes:\n  - {file: part.stp}\n",
                                        encoding="utf-8")
    cell = load(tmp_path / "cell.yaml")
    with pytest.raises(CellError,
                       match=r"feature 'AIR'.*not on the part: no surface within 2 mm.*move the point"):
        place_on_part(cell)
    assert main(["check", str(tmp_path / "cell.yaml"), "--no-visibility"]) == 1


def test_the_cell_files_placement_block_places_the_part(tmp_path: Path) -> None:
    step = shared_path("data", "cad", "nist_ftc_06_asme1_ap242-e2.stp")
    qif = shared_path("data", "cad", "nist_ftc_06_asme1_ap242.qif")
    cell_file = tmp_path / "cell.yaml"
    block = "placement: {rotate_deg: [[x, 180]], translate: [0, 48.9, 40]}\n"
    cell_file.write_text(CELL.read_text(encoding="utf-8") + block, encoding="utf-8")
    said: list[str] = []
    cell = step_cell(step, qif, cell_file, said=said)
    lo = np.min([m.vertices_mm.min(axis=0) for m in cell.meshes], axis=0)
    assert lo[2] == pytest.approx(40.0, abs=1e-3) and any("placement" in s for s in said)
    assert _on_part(cell) == 1.0


def _demo_probes(seed: int):  # type: ignore[no-untyped-def]
    """The demo cell and its targets three times: as planned, moved off the part (0.3 mm
    and 2 mm of noise) and with tilted normals: (cell, points, normals)."""
    from lrplan.app.example import example_cell

    cell = example_cell()
    pts = np.concatenate([f.points_mm for f in cell.features])
    nrm = np.concatenate([f.normals for f in cell.features])
    rng = np.random.default_rng(seed)
    p = np.concatenate([pts, pts + rng.normal(0, 0.3, pts.shape), pts + rng.normal(0, 2, pts.shape)])
    n = np.concatenate([nrm, nrm, nrm + rng.normal(0, 0.3, nrm.shape)])
    return cell, p, n


def test_the_on_part_test_without_trimesh_is_bit_identical_to_trimeshs() -> None:
    """surface_of's meshes (numpy + embreex, no trimesh import) give the distances, angles,
    face normals and areas trimesh's Trimesh and embreex intersector give, bit for bit: on
    the demo cell's targets, the targets moved off the part and with tilted normals."""
    import trimesh

    cell, p, n = _demo_probes(3)
    ours = surface_of(cell.meshes)
    assert isinstance(ours, list) and "trimesh" not in type(ours[0]).__module__
    theirs = [trimesh.Trimesh(m.vertices, m.faces, process=False) for m in ours]
    a, b = probe_points(ours, p, n, 0.1), probe_points(theirs, p, n, 0.1)
    assert 0 < a.ok.sum() < len(p)
    for name in ("ok", "distance_mm", "angle_deg"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    for x, y in zip(ours, theirs, strict=True):
        assert np.array_equal(x.face_normals, y.face_normals) and np.array_equal(x.area_faces, y.area_faces)
        assert x.scale == y.scale


def test_the_normals_of_a_few_faces_are_those_of_all_faces_bit_for_bit() -> None:
    """MeshSurface.normals_of (the probe's: only the faces it hits) against face_normals."""
    from lrplan.visibility.surface import MeshSurface

    rng = np.random.default_rng(7)
    vertices = rng.normal(size=(400, 3)) * 300.0
    faces = rng.integers(0, 400, size=(2_000, 3))
    faces[5] = [3, 3, 9]                                   # degenerate: a zero normal
    picked = np.array([0, 5, 17, 1999, 17, 640], dtype=np.int64)
    few = MeshSurface(vertices, faces).normals_of(picked)  # before face_normals exists
    whole = MeshSurface(vertices, faces)
    assert np.array_equal(few, whole.face_normals[picked]) and not few[1].any()
    assert np.array_equal(whole.normals_of(picked), few)   # after: read from it


def _tent() -> tuple[np.ndarray, np.ndarray]:
    """A prism 200 mm long whose two roof faces (normals 30° either side of +z) meet at a
    ridge along x at z = 50 mm: (vertices, faces), each roof face split in many triangles."""
    import trimesh

    pts = np.array([[x, y, z] for x in (-100.0, 100.0) for y, z in ((-86.6, 0.0), (86.6, 0.0), (0.0, 50.0))])
    hull = trimesh.convex.convex_hull(pts)
    fine = hull.subdivide().subdivide().subdivide()
    return np.asarray(fine.vertices), np.asarray(fine.faces, dtype=np.int64)


def test_a_target_on_an_edge_is_on_the_part_whichever_face_its_ray_meets() -> None:
    """Targets on the ridge between two faces: a target's own ray meets both faces at one
    distance and the intersector returns one of them; probed again from points beside it,
    every target with either face's normal is on the part. Off the part stays off."""
    from lrplan.visibility import onpart
    from lrplan.visibility.surface import MeshSurface

    v, f = _tent()
    surface = [MeshSurface(v, f)]
    xs = np.linspace(-90.0, 90.0, 37)
    ridge = np.column_stack([xs, np.zeros_like(xs), np.full_like(xs, 50.0)])
    left, right = np.array([0.0, -0.5, 0.866]), np.array([0.0, 0.5, 0.866])
    for normal in (left, right):
        normals = np.repeat((normal / np.linalg.norm(normal))[None], len(xs), axis=0)
        res = onpart.probe_points(surface, ridge, normals, 0.1)
        assert res.ok.all() and (res.distance_mm <= 0.1).all() and (res.angle_deg <= 10.0).all()
        assert not onpart.probe_points(surface, ridge + 0.5 * normals, normals, 0.1).ok.any()  # in the air
        assert not onpart.probe_points(surface, ridge, -normals, 0.1).ok.any()   # facing into the part


def test_faces_near_keeps_every_triangle_whose_box_meets_a_segment() -> None:
    """MeshSurface.faces_near against brute force: every triangle whose box meets a
    segment's box is kept (random triangles of many sizes, three very large, and random
    segments), and most of the others are not."""
    from lrplan.visibility.surface import MeshSurface

    rng = np.random.default_rng(11)
    centres = rng.uniform(-500.0, 500.0, size=(6_000, 3))
    size = rng.uniform(0.5, 8.0, 6_000)
    size[[7, 2_000, 4_321]] = 300.0                        # a few large ones: always kept
    vertices = (centres[:, None, :] + rng.normal(size=(6_000, 3, 3)) * size[:, None, None] / 3).reshape(-1, 3)
    faces = np.arange(18_000, dtype=np.int64).reshape(-1, 3)
    mesh = MeshSurface(vertices, faces)
    origins = rng.uniform(-500.0, 500.0, size=(300, 3))
    directions = rng.normal(size=(300, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    for reach in (2.0, 25.0):
        kept = np.zeros(len(faces), dtype=bool)
        kept[mesh.faces_near(origins, directions, reach)] = True
        tri = vertices[faces]
        lo, hi = tri.min(axis=1), tri.max(axis=1)
        ends = origins + reach * directions
        qlo, qhi = np.minimum(origins, ends), np.maximum(origins, ends)
        meets = ((lo[:, None, :] <= qhi[None]) & (hi[:, None, :] >= qlo[None])).all(axis=2).any(axis=1)
        assert meets.any() and not (meets & ~kept).any()
        assert kept.mean() < 0.5


def test_a_large_mesh_probed_near_its_rays_gives_what_its_whole_scene_gives(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The local scene (the triangles near the probe's rays, surface.LOCAL_MIN_FACES
    triangles and more) against one scene of every triangle: the same ok, distances and
    angles, bit for bit, on the demo cell's targets moved off the part and tilted and on
    the tent's ridge (two faces met at one distance)."""
    from lrplan.visibility import surface as surface_module
    from lrplan.visibility.surface import MeshSurface

    cell, p, n = _demo_probes(5)
    v, f = _tent()
    xs = np.linspace(-90.0, 90.0, 37)
    ridge = np.column_stack([xs, np.zeros_like(xs), np.full_like(xs, 50.0)])
    normal = np.array([0.0, -0.5, 0.866]) / np.linalg.norm([0.0, -0.5, 0.866])
    cases = [(lambda: surface_of(cell.meshes), p, n),
             (lambda: [MeshSurface(v, f)], ridge, np.repeat(normal[None], len(xs), axis=0))]
    for make, points, normals in cases:
        monkeypatch.setattr(surface_module, "LOCAL_MIN_FACES", 10**12)
        whole = probe_points(make(), points, normals, 0.1)
        monkeypatch.setattr(surface_module, "LOCAL_MIN_FACES", 0)
        local = probe_points(make(), points, normals, 0.1)
        assert whole.ok.any()
        for name in ("ok", "distance_mm", "angle_deg"):
            assert np.array_equal(getattr(whole, name), getattr(local, name)), name


def test_without_the_second_probe_some_ridge_targets_would_be_off_the_part(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The case the second probe is for exists: with it off, the intersector's choice at the
    ridge puts some of those targets off the part."""
    from lrplan.visibility import onpart
    from lrplan.visibility.surface import MeshSurface

    v, f = _tent()
    xs = np.linspace(-90.0, 90.0, 37)
    ridge = np.column_stack([xs, np.zeros_like(xs), np.full_like(xs, 50.0)])
    monkeypatch.setattr(onpart, "EDGE_OFFSET", 0.0)
    off = 0
    for normal in (np.array([0.0, -0.5, 0.866]), np.array([0.0, 0.5, 0.866])):
        normals = np.repeat((normal / np.linalg.norm(normal))[None], len(xs), axis=0)
        off += int((~onpart.probe_points([MeshSurface(v, f)], ridge, normals, 0.1).ok).sum())
    assert off > 0   # Embree here: all 37 with one face's normal (it returns the other face)
