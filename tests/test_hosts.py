"""lrplan inside hosts: the errors and units a DCC scene needs, the in-memory path, host-friendly
execution, and real runs in Debian's Blender, in Blender as a module (bpy) and in FreeCAD.

The host runs skip with the reason when the host is absent: Debian's Blender and FreeCAD
come from apt (.ci/run installs them as root); bpy (856 MB) is not installed by CI: point
LRPLAN_BPY_PYTHON at a Python 3.11 with ``pip install "bpy>=4.0,<4.3"`` to run those.
"""

from __future__ import annotations

import json
import logging
import math
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import time
from pathlib import Path
from typing import Any

import lrplan
import numpy as np
import pytest
import trimesh
from lrplan.app.example import example_cell
from lrplan.errors import CellError, FormatError
from lrplan.model.cell import CircleNominal
from pxr import Sdf, Usd, UsdGeom

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-c", "import sys; from lrplan.app.cli import main; sys.exit(main())"]
SITE = sysconfig.get_paths()["purelib"]  # this environment's site-packages (lrplan, numpy ≥ 2)
BLENDER = shutil.which("blender")
FREECADCMD = shutil.which("freecadcmd")
XVFB_RUN = shutil.which("xvfb-run")
BPY_PYTHON = os.environ.get("LRPLAN_BPY_PYTHON")  # a Python 3.11 with bpy 4.x
needs_blender = pytest.mark.skipif(
    BLENDER is None,
    reason="Debian's Blender is not installed (apt-get install blender; .ci/run does it as root)",
)
needs_freecad = pytest.mark.skipif(
    FREECADCMD is None, reason="FreeCAD is not installed (apt-get install freecad; .ci/run does it as root)"
)
needs_bpy = pytest.mark.skipif(
    BPY_PYTHON is None,
    reason="bpy is not installed: set LRPLAN_BPY_PYTHON to a "
    "Python 3.11 with pip install 'bpy>=4.0,<4.3' (856 MB, not in CI)",
)


def small_cell(**changes: object) -> lrplan.Cell:
    """A box part, a plate, four fitted UV spheres and points on the part's faces (mm)."""
    b = lrplan.build
    part = trimesh.creation.box(extents=(600.0, 400.0, 300.0))
    plate = trimesh.creation.box(extents=(1400.0, 1400.0, 40.0))
    ball = trimesh.creation.uv_sphere(radius=19.05)
    up = np.eye(4)
    up[:3, 3] = [0, 0, 250.0]
    spheres = [
        b.sphere_from_points(f"TS{k + 1}", ball.vertices + [600 * math.cos(a), 600 * math.sin(a), 119.05])
        for k, a in enumerate(math.pi / 4 + np.arange(4) * math.pi / 2)
    ]
    feats = [
        b.feature(f"P{i}", [p], [n])
        for i, (p, n) in enumerate(
            [
                ([300, 0, 250], [1, 0, 0]),
                ([-300, 0, 250], [-1, 0, 0]),
                ([0, 200, 250], [0, 1, 0]),
                ([0, -200, 250], [0, -1, 0]),
                ([0, 0, 400], [0, 0, 1]),
            ]
        )
    ]
    settings: dict[str, object] = dict(
        track=lrplan.Track(origin_mm=np.array([2800.0, 0, 0]), z_max_mm=1500.0),
        sensor=lrplan.Sensor(range_min_mm=800.0),
        sampling=lrplan.model.cell.Sampling(z_step_mm=100.0, theta_step_deg=15.0),
    )
    settings.update(changes)
    return lrplan.Cell.from_arrays(
        meshes=[
            b.mesh("part", part.vertices, part.faces, transform=up),
            b.mesh("plate", plate.vertices, plate.faces, transform=np.diag([1, 1, 1, 1.0]) @ _at(0, 0, 80)),
        ],
        spheres=spheres,
        features=feats,
        name="small",
        **settings,
    )  # type: ignore[arg-type]


def _at(x: float, y: float, z: float) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = [x, y, z]
    return m


# ------------------------------------------------------------------ clear errors


def test_zero_features_is_a_user_error_in_load_and_plan(tmp_path: Path) -> None:
    cell = small_cell()
    cell.features = []
    with pytest.raises(CellError, match="no features to inspect"):
        lrplan.plan(cell)
    from lrplan.exporters.usdcell import write_cell

    path = write_cell(small_cell(), tmp_path / "c.usda")
    stage = Usd.Stage.Open(str(path))
    for path_ in [p.GetPath() for p in stage.Traverse() if p.HasAttribute("inspection:points")]:
        stage.RemovePrim(path_)
    stage.GetRootLayer().Save()
    with pytest.raises(CellError, match="no features to inspect"):
        lrplan.load(path)
    # the CLI's check says so, without a traceback
    res = subprocess.run(
        [*CLI, "check", str(path)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert res.returncode != 0 and "no features to inspect" in res.stderr and "Traceback" not in res.stderr


def _add_mesh_sphere(
    stage: Usd.Stage,
    path: str,
    vertices: np.ndarray,
    faces: np.ndarray,
    api: bool,
    name: str | None = None,
    type_name: str = "Mesh",
) -> Usd.Prim:
    prim = stage.DefinePrim(path, type_name)
    if type_name == "Mesh":
        mesh = UsdGeom.Mesh(prim)
        mesh.CreatePointsAttr([tuple(map(float, v)) for v in vertices])
        mesh.CreateFaceVertexCountsAttr([3] * len(faces))
        mesh.CreateFaceVertexIndicesAttr([int(i) for i in np.asarray(faces).reshape(-1)])
    if api:
        prim.SetMetadata("apiSchemas", Sdf.TokenListOp.Create(prependedItems=["LrToolingSphereAPI"]))
    if name:
        prim.CreateAttribute("inspection:sphereName", Sdf.ValueTypeNames.String).Set(name)
    return prim


def test_sphere_api_on_a_mesh_is_fitted_and_on_other_prims_refused(tmp_path: Path) -> None:
    from lrplan.exporters.usdcell import write_cell

    path = write_cell(small_cell(), tmp_path / "c.usda")
    stage = Usd.Stage.Open(str(path))
    ball = trimesh.creation.icosphere(subdivisions=2, radius=25.4)
    _add_mesh_sphere(stage, "/Cell/Turntable/TS9", ball.vertices + [500.0, -100.0, 130.0], ball.faces, True)
    stage.GetRootLayer().Save()
    cell = lrplan.load(path)
    ts9 = cell.spheres[cell.sphere_names.index("TS9")]
    np.testing.assert_allclose(ts9.center_mm, [500.0, -100.0, 130.0], atol=1e-4)
    assert abs(ts9.radius_mm - 25.4) < 1e-4
    assert not any(m.name.endswith("TS9") for m in cell.meshes)  # the sphere is not an obstacle too
    # a box carrying the API is refused by name, so is a Cube prim
    box = trimesh.creation.box(extents=(30.0, 30.0, 30.0))
    _add_mesh_sphere(stage, "/Cell/Turntable/Block", box.vertices, box.faces, True)
    stage.GetRootLayer().Save()
    with pytest.raises(FormatError, match=r"/Cell/Turntable/Block.*is not a sphere"):
        lrplan.load(path)
    stage.RemovePrim("/Cell/Turntable/Block")
    _add_mesh_sphere(stage, "/Cell/Turntable/Cube", box.vertices, box.faces, True, type_name="Cube")
    stage.GetRootLayer().Save()
    with pytest.raises(FormatError, match=r"/Cell/Turntable/Cube.*LrToolingSphereAPI is on a Cube prim"):
        lrplan.load(path)


def test_duplicate_sphere_names_name_both_prims_and_the_attribute(tmp_path: Path) -> None:
    from lrplan.exporters.usdcell import write_cell

    path = write_cell(small_cell(), tmp_path / "c.usda")
    stage = Usd.Stage.Open(str(path))
    ball = trimesh.creation.icosphere(subdivisions=2, radius=19.05)
    _add_mesh_sphere(
        stage, "/Cell/Turntable/Other", ball.vertices + [0.0, 650.0, 130.0], ball.faces, True, name="TS1"
    )
    stage.GetRootLayer().Save()
    with pytest.raises(FormatError) as err:
        lrplan.load(path)
    text = str(err.value)
    assert "/Cell/Turntable/Other" in text and "TS1" in text and "inspection:sphereName" in text
    first = [
        p
        for p in stage.Traverse()
        if p.GetAttribute("inspection:sphereName").Get() == "TS1"
        or (p.GetName() == "TS1" and p.IsA(UsdGeom.Sphere))
    ]
    assert str(first[0].GetPath()) in text


# ------------------------------------------------------------------ units


def test_float32_meters_per_unit_agrees_with_millimetres(tmp_path: Path) -> None:
    """Blender's exporter writes metersPerUnit as a float32: the root layer's 0.001 agrees."""
    from lrplan.exporters.usdcell import write_cell

    cell_path = write_cell(small_cell(), tmp_path / "c.usda")
    layer = Sdf.Layer.FindOrOpen(str(cell_path))
    layer.pseudoRoot.SetInfo("metersPerUnit", 0.0010000000474974513)
    for spec in [layer.GetPrimAtPath("/Cell")]:  # the stage metadata decide, not the cell prim
        for key in ("inspection:metersPerUnit", "inspection:upAxis"):
            if key in spec.properties:
                spec.RemoveProperty(spec.properties[key])
    layer.Save()
    root = Sdf.Layer.CreateNew(str(tmp_path / "root.usda"))
    root.subLayerPaths.append("c.usda")
    root.pseudoRoot.SetInfo("metersPerUnit", 0.001)
    root.pseudoRoot.SetInfo("upAxis", "Z")
    root.Save()
    cell = lrplan.load(tmp_path / "root.usda")
    np.testing.assert_allclose(cell.spheres[0].center_mm, small_cell().spheres[0].center_mm, rtol=1e-12)
    alone = lrplan.load(cell_path)  # the float32 value alone is millimetres, exactly
    np.testing.assert_array_equal(alone.meshes[0].vertices_mm, cell.meshes[0].vertices_mm)
    # a real disagreement (cm against mm) is still an error naming both layers
    layer.pseudoRoot.SetInfo("metersPerUnit", 0.01)
    layer.Save()
    with pytest.raises(FormatError, match="disagree on metersPerUnit"):
        lrplan.load(tmp_path / "root.usda")


@pytest.mark.parametrize(
    ("scale", "turn", "cause"),
    [
        (0.001, None, "1000× too small"),
        (1000.0, None, "1000× too large"),
        (1.0, "y", "Y up read as Z up"),
        (0.001, "y", "1000× too small and Y up read as Z up"),
    ],
)
def test_implausible_scale_or_up_axis_is_a_warning_naming_the_cause(
    caplog: pytest.LogCaptureFixture, scale: float, turn: str | None, cause: str
) -> None:
    from lrplan.model.plausibility import scale_problems

    assert scale_problems(small_cell()) == [] and scale_problems(example_cell()) == []
    z_to_y = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # a Z-up mesh written Y up
    cell = example_cell()  # a tall panel: its up axis shows
    for m in cell.meshes:
        m.vertices_mm = (m.vertices_mm @ z_to_y if turn else m.vertices_mm) * scale
    with caplog.at_level(logging.WARNING, logger="lrplan"):
        from lrplan.model.plausibility import warn_scale

        problems = warn_scale(cell)
    assert len(problems) == 1 and cause in problems[0], problems
    assert cause in caplog.text


# ------------------------------------------------------------------ the in-memory path


def test_from_arrays_in_host_units_and_export_writes_the_cell_geometry(tmp_path: Path) -> None:
    b = lrplan.build
    # metres and an object matrix, as a DCC gives them: the same cell as in mm
    m = _at(0.0, 0.0, 0.25)
    part = trimesh.creation.box(extents=(0.6, 0.4, 0.3))
    mesh_m = b.mesh("part", part.vertices, part.faces, transform=m, mm_per_unit=1000.0)
    mesh_mm = small_cell().meshes[0]
    np.testing.assert_allclose(
        np.sort(mesh_m.vertices_mm, axis=0), np.sort(mesh_mm.vertices_mm, axis=0), atol=1e-9
    )
    hole = b.feature(
        "H1",
        nominal=CircleNominal(np.array([0.1, 0.0, 0.15]), np.array([0.0, 0, 1]), 0.01),
        transform=m,
        mm_per_unit=1000.0,
    )
    assert hole.kind == "hole" and hole.nominal is not None
    np.testing.assert_allclose(hole.nominal.centre_mm, [100.0, 0.0, 400.0])  # moved with its points
    assert hole.nominal.diameter_mm == pytest.approx(10.0)
    np.testing.assert_allclose(hole.points_mm[:, 2], 400.0)
    turned = b.transform_feature(hole, np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]]), [0, 0, 0])
    np.testing.assert_allclose(turned.nominal.centre_mm, [0.0, 100.0, 400.0], atol=1e-12)  # type: ignore[union-attr]
    with pytest.raises(CellError, match="3 points but no kind"):
        b.feature("X", [[0, 0, 0]] * 3, [[0, 0, 1]] * 3)
    with pytest.raises(CellError, match="is not a sphere"):
        b.sphere_from_points("bad", part.vertices, faces=part.faces)  # a box: its corners fit a sphere
    program = lrplan.plan(small_cell(), time_limit_s=30)
    assert lrplan.app.pipeline.cell_of(program) is not None
    lrplan.export(program, tmp_path / "p.usda")  # no cell=: the program knows its cell
    assert (tmp_path / "p_cell.usda").is_file() and (tmp_path / "p_root.usda").is_file()
    plan_text = (tmp_path / "p.usda").read_text()
    assert "resetXformStack" not in plan_text and 'def Mesh "Radar"' in plan_text  # what DCCs import
    again = lrplan.load(tmp_path / "p_root.usda")
    assert again.feature_names == program_features(program) and again.n_triangles == small_cell().n_triangles


def program_features(program: lrplan.Program) -> list[str]:
    return [f.name for f in program.features]


def test_features_option_for_usd_stages(tmp_path: Path) -> None:
    from lrplan.exporters.usdcell import write_cell

    path = write_cell(small_cell(), tmp_path / "c.usda")
    picked = [lrplan.build.feature("Q1", [[300.0, 0.0, 250.0]], [[1.0, 0.0, 0.0]])]
    assert lrplan.load(path, features=picked).feature_names == ["Q1"]
    program = lrplan.plan_stage(Usd.Stage.Open(str(path)), annotate=False, features=picked, time_limit_s=20)
    assert [f.name for f in program.features] == ["Q1"]


# ------------------------------------------------------------------ execution in a host


def test_cancel_keeps_the_best_program_and_plan_async_polls() -> None:
    cell = example_cell()
    reference = lrplan.plan(cell, time_limit_s=60)
    token = lrplan.CancelToken()
    phases: list[tuple[str, int, int]] = []

    def progress(phase: str, done: int, total: int) -> None:
        phases.append((phase, done, total))
        if phase == "solve" and done == 2:  # after pruning: a greedy program exists
            token.cancel()

    program = lrplan.plan(example_cell(), cancel=token, progress=progress)
    assert program.status == "interrupted" and program.n_stations >= reference.n_stations
    assert program.station_lower_bound <= reference.n_stations
    assert lrplan.assembly.program.check_program(program) == []
    done_early = lrplan.CancelToken()
    done_early.cancel()
    with pytest.raises(lrplan.Cancelled):
        lrplan.plan(example_cell(), cancel=done_early)
    job = lrplan.plan_async(example_cell(), time_limit_s=60)
    seen = set()
    while not job.done():
        seen.add(job.progress[0])
        time.sleep(0.02)
    assert "solve" in seen or "visibility" in seen
    assert job.result().n_stations == reference.n_stations
    assert [s.z_mm for s in job.result().stations] == [s.z_mm for s in reference.stations]


def test_progress_moves_during_load_visibility_solve_and_export(tmp_path: Path) -> None:
    from lrplan.exporters.usdcell import write_cell
    from lrplan.model.kinematics import grid
    from lrplan.visibility.engine import compute_visibility

    path = write_cell(small_cell(), tmp_path / "c.usda")
    seen: list[tuple[str, int, int]] = []
    cell = lrplan.load(path, progress=lambda *a: seen.append(a))
    program = lrplan.plan(cell, time_limit_s=20, progress=lambda *a: seen.append(a))
    lrplan.export(program, tmp_path / "p.json", progress=lambda *a: seen.append(a))
    by_phase: dict[str, list[int]] = {}
    for phase, done, _total in seen:
        by_phase.setdefault(phase, []).append(done)
    assert by_phase["load"] == [0, 1, 2, 3, 4] and by_phase["export"] == [1, 2]
    assert len(by_phase["visibility"]) >= 10 and by_phase["visibility"] == sorted(by_phase["visibility"])
    assert by_phase["solve"][-1] == 5
    # the finer steps give the very same visibility
    conf = grid(cell)
    a = compute_visibility(cell, conf)
    b = compute_visibility(cell, conf, progress=lambda d, n: None)
    assert np.array_equal(a.coverage, b.coverage) and np.array_equal(a.spheres, b.spheres)


def test_child_caster_gives_embree_results() -> None:
    from lrplan.visibility.raycast import embree_available, make_caster

    if not embree_available():
        pytest.skip("embreex is not installed")
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=100.0)
    rng = np.random.default_rng(1)
    o = rng.normal(size=(5000, 3)) * 300
    d = rng.normal(size=(5000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t = rng.uniform(10, 600, 5000)
    direct = make_caster(mesh.vertices, mesh.faces, "embree")
    child = make_caster(mesh.vertices, mesh.faces, "embree-child")
    assert child.engine == "embree-child" and child.n_triangles == direct.n_triangles
    assert np.array_equal(direct.occluded(o, d, t), child.occluded(o, d, t))


def test_host_script_reads_its_arguments_after_the_hosts() -> None:
    sys.path.insert(0, str(ROOT / "examples"))
    try:
        import host_script
    finally:
        sys.path.pop(0)
    assert host_script.script_arguments(["blender", "-b", "--python", "x.py", "--", "-o", "out"]) == [
        "-o",
        "out",
    ]
    assert host_script.script_arguments(["host_script.py", "cell.usda"]) == ["cell.usda"]


def test_numpy_version_is_read_from_a_literal_or_the_distribution(tmp_path: Path) -> None:
    """A pip numpy's version.py holds the literal; Debian's computes it (``version =
    vinfo["version"]``): then the distribution's metadata beside it gives the version."""
    from lrplan.version import _numpy_version

    pip_np = tmp_path / "pip" / "numpy"
    pip_np.mkdir(parents=True)
    (pip_np / "version.py").write_text('version: str = "2.4.6"\n__version__ = version\n')
    assert _numpy_version(str(pip_np), str(pip_np.parent)) == "2.4.6"
    deb = tmp_path / "deb"
    (deb / "numpy").mkdir(parents=True)
    (deb / "numpy" / "version.py").write_text('vinfo = {"version": "1.24.2"}\nversion = vinfo["version"]\n')
    info = deb / "numpy-1.24.2.egg-info"
    info.mkdir()
    (info / "PKG-INFO").write_text("Metadata-Version: 2.1\nName: numpy\nVersion: 1.24.2\n")
    assert _numpy_version(str(deb / "numpy"), str(deb)) == "1.24.2"
    (info / "PKG-INFO").unlink()
    info.rmdir()
    assert _numpy_version(str(deb / "numpy"), str(deb)) is None  # neither: no guess


def test_import_lrplan_names_an_old_numpy_and_its_folder() -> None:
    system = "/usr/bin/python3"
    probe = (
        subprocess.run(
            [system, "-c", "import numpy; print(numpy.__version__)"],
            capture_output=True,
            text=True,
            check=False,
        )
        if Path(system).is_file()
        else None
    )
    if probe is None or probe.returncode != 0 or int(probe.stdout.split(".")[0]) >= 2:
        pytest.skip("no system Python with a numpy < 2 (Debian's python3-numpy) to import lrplan with")
    code = f"import site; site.addsitedir({SITE!r}); import lrplan"  # appended: the system numpy wins
    res = subprocess.run([system, "-c", code], capture_output=True, text=True, check=False)
    assert res.returncode != 0
    assert f"numpy {probe.stdout.strip()}" in res.stderr and "dist-packages" in res.stderr


# ------------------------------------------------------------------ real hosts


def _cli_program(cell_yaml: Path, out: Path) -> dict[str, object]:
    res = subprocess.run(
        [*CLI, "plan", str(cell_yaml), "-o", str(out), "--time-limit", "60", "-q"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert res.returncode in (0, 2) and out.is_file(), res.stderr  # 2: a feature no station reaches
    return dict(json.loads(out.read_text()))


def _stations(program: dict[str, object]) -> list[tuple[object, ...]]:
    return [
        (
            s["z_mm"],
            s["theta_deg"],
            [f["feature"] for f in s["features"]],
            [m["sphere"] for m in s["spheres"]],
        )
        for s in program["stations"]
    ]  # type: ignore[attr-defined]


def _host_script(python_cmd: list[str], script: str, out: Path,
                 *extra: str) -> subprocess.CompletedProcess[str]:
    """tests/hosts/SCRIPT run by a Blender (``blender -b … --python`` or bpy's Python), given
    ``-- OUT SITE EXTRA…``: the folder it writes its result into and this venv's site-packages."""
    return subprocess.run([*python_cmd, str(ROOT / "tests" / "hosts" / script), "--", str(out), SITE, *extra],
                          capture_output=True, text=True, timeout=600, check=False)


def _host_result(python_cmd: list[str], script: str, out: Path, result: str) -> dict[str, Any]:
    """Run tests/hosts/SCRIPT (:func:`_host_script`): it exits 0 without a crash and writes
    OUT/RESULT, whose JSON this returns."""
    out.mkdir(parents=True, exist_ok=True)
    res = _host_script(python_cmd, script, out)
    assert res.returncode == 0 and (out / result).is_file(), res.stdout[-2000:] + res.stderr[-2000:]
    assert "blender.crash" not in res.stdout + res.stderr, res.stdout[-2000:]
    return dict(json.loads((out / result).read_text()))


def _run_scene(python_cmd: list[str], out: Path) -> dict[str, object]:
    return _host_result(python_cmd, "blender_scene.py", out, "result.json")


@needs_blender
def test_addon_in_debians_blender_plans_like_the_cli(tmp_path: Path) -> None:
    """The add-on in Debian's Blender (system Embree 3 loaded: the child caster) plans the scene
    built in it; the CLI plans the same cell exported to YAML: the same program."""
    assert BLENDER is not None
    result = _run_scene([BLENDER, "-b", "--factory-startup", "--python"], tmp_path / "blender")
    assert result["engine"] == '"embree-child"' and result["features"] == 6
    ((kind, shape, centre, diameter),) = result["hole"]  # type: ignore[misc]
    assert kind == "hole" and shape == "circle" and abs(diameter - 20.0) < 1e-6
    np.testing.assert_allclose(centre, [100.0, 50.0, 401.0], atol=1e-6)
    for name, centre, radius in result["spheres"]:  # type: ignore[attr-defined]
        assert abs(radius - 19.05) < 1e-4 and abs(centre[2] - 119.05) < 1e-4, name
    addon = json.loads((tmp_path / "blender" / "addon.lrp.json").read_text())
    cli = _cli_program(tmp_path / "blender" / "cell" / "cell.yaml", tmp_path / "cli.lrp.json")
    assert _stations(addon) == _stations(cli) and addon["stations"]
    n = len(addon["stations"])
    assert [x for x in result["drawn"] if "." not in x] == [f"Station_{i:03d}" for i in range(1, n + 1)]
    assert result["beam_bevel"] and result["beam_bevel"][0] > 0  # type: ignore[index]


@needs_blender
def test_host_example_in_debians_blender_with_the_default_engine(tmp_path: Path) -> None:
    assert BLENDER is not None
    boot = tmp_path / "boot.py"
    boot.write_text(
        f"import runpy, site, sys\nbefore = list(sys.path)\nsite.addsitedir({SITE!r})\n"
        "sys.path[:] = [p for p in sys.path if p not in before] + before\n"
        f"runpy.run_path({str(ROOT / 'examples' / 'host_script.py')!r}, run_name='__main__')\n"
    )
    res = subprocess.run(
        [BLENDER, "-b", "--factory-startup", "--python", str(boot), "--", "-o", str(tmp_path / "b")],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    out = res.stdout + res.stderr
    assert "stations" in out and "HostEmbreeWarning" in out and "blender.crash" not in out, out[-3000:]
    cli = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "host_script.py"), "-o", str(tmp_path / "c")],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert cli.returncode == 0, cli.stderr

    def same(folder: str) -> str:  # the engine stat names the child, and the run id hashes the stats
        text = (
            (tmp_path / folder / "program.lrp.xml")
            .read_text()
            .replace('value="embree-child"', 'value="embree"')
        )
        return re.sub(r' run="[0-9a-f]+"', "", text)

    assert same("b") == same("c")


@needs_bpy
def test_addon_with_bpy_plans_like_the_cli(tmp_path: Path) -> None:
    assert BPY_PYTHON is not None
    result = _run_scene([BPY_PYTHON], tmp_path / "bpy")
    assert result["engine"] == '"embree"'  # bpy's own Embree 4 is not in the global scope
    addon = json.loads((tmp_path / "bpy" / "addon.lrp.json").read_text())
    cli = _cli_program(tmp_path / "bpy" / "cell" / "cell.yaml", tmp_path / "cli.lrp.json")
    assert _stations(addon) == _stations(cli)


def _run_modal(python_cmd: list[str], out: Path) -> dict[str, Any]:
    return _host_result(python_cmd, "blender_modal.py", out, "modal.json")


def _check_modal(result: dict[str, Any]) -> None:
    """The add-on's modal(), driven by TIMER/ESC events over real plans (tests/hosts/blender_modal.py):
    progress moves, Esc in the solve keeps the best program and draws it, Esc before the solve
    leaves the last plan, an uncancelled run plans as wait=True does."""
    ref = result["reference"]
    solve, vis, plain = result["solve"], result["visibility"], result["plain"]
    for run in (solve, vis, plain):
        assert not run["running"] and len(run["reports"]) == 1
        percents = [p for p, _status in run["seen"]]
        assert percents == sorted(percents), run["seen"]  # the bar never goes back
    assert len({p for p, _ in solve["seen"]}) >= 4 and solve["seen"][-1][0] == 100
    statuses = [status for _, status in solve["seen"]]
    assert any(x.startswith("visibility ") for x in statuses)
    assert any(x.startswith("solve ") for x in statuses)
    assert "solve 2/5 (cancelling)" in statuses
    answers = solve["answers"]
    assert ["ESC", ["RUNNING_MODAL"]] in answers and ["MOUSEMOVE", ["PASS_THROUGH"]] in answers
    assert answers[-1] == ["TIMER", ["FINISHED"]]
    got = solve["program"]
    assert got["status"] == "interrupted" and got["n"] >= ref["n"] >= got["bound"]
    assert solve["reports"][0][0] == ["INFO"] and "interrupted" in solve["reports"][0][1]
    drawn = solve["drawn"]  # the interrupted program is what is drawn
    assert [[z, t] for _name, z, t in drawn] == got["stations"]
    assert [name for name, _z, _t in drawn] == [f"Station_{i:03d}" for i in range(1, got["n"] + 1)]
    assert vis["answers"][-1] == ["TIMER", ["CANCELLED"]] and vis["state"] == "cancelled"
    assert vis["reports"][0][0] == ["WARNING"] and "no program yet" in vis["reports"][0][1]
    assert vis["drawn"] == drawn and vis["program"] == got  # the last plan stays (drawn, for Export)
    assert plain["state"] == "finished" and plain["program"]["stations"] == ref["stations"]
    assert [[z, t] for _name, z, t in plain["drawn"]] == ref["stations"]


@needs_blender
def test_addon_modal_path_in_debians_blender(tmp_path: Path) -> None:
    assert BLENDER is not None
    _check_modal(_run_modal([BLENDER, "-b", "--factory-startup", "--python"], tmp_path))


@needs_bpy
def test_addon_modal_path_with_bpy(tmp_path: Path) -> None:
    assert BPY_PYTHON is not None
    _check_modal(_run_modal([BPY_PYTHON], tmp_path))


@needs_bpy
def test_blender_usd_import_of_the_plan_layer(tmp_path: Path) -> None:
    """Blender's USD importer: stations keep their names with a marker, beams land on the part,
    features show; with scale = metersPerUnit a mm scene comes back at its size."""
    assert BPY_PYTHON is not None
    program = lrplan.plan(small_cell(), time_limit_s=30)
    lrplan.export(program, tmp_path / "p.usda")
    script = tmp_path / "imp.py"
    script.write_text(
        "import bpy, json, sys\n"
        "bpy.ops.wm.read_factory_settings(use_empty=True)\n"
        "bpy.ops.wm.usd_import(filepath=sys.argv[1], scale=0.001)\n"
        "obs = {o.name: (o.type, o.parent.name if o.parent else None, list(o.matrix_world.translation),"
        " list(o.dimensions)) for o in bpy.data.objects}\n"
        "print('LRPLAN_OBJECTS', json.dumps(obs))\n"
    )
    res = subprocess.run(
        [BPY_PYTHON, str(script), str(tmp_path / "p_root.usda")],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    line = [x for x in res.stdout.splitlines() if x.startswith("LRPLAN_OBJECTS")]
    assert line, res.stdout[-2000:] + res.stderr[-2000:]
    obs = json.loads(line[0].split(" ", 1)[1])
    for st in program.stations:
        name = f"Station_{st.index:03d}"
        assert obs[name][0] == "EMPTY", name
        kids = {k: v for k, v in obs.items() if v[1] == name}
        assert any(v[0] == "MESH" for v in kids.values()) and any(v[0] == "CURVES" for v in kids.values())
        np.testing.assert_allclose(obs[name][2], np.array(st.source_mm) / 1000.0, atol=1e-6)  # metres
    assert obs["part"][3] == pytest.approx([0.6, 0.4, 0.3], abs=1e-6)  # the mm part at its size
    assert "unreachable" not in res.stderr


def _import_plan_in(python_cmd: list[str], tmp_path: Path) -> tuple[dict[str, Any], lrplan.Program]:
    """A mm cell planned and exported as USD here, imported by tests/hosts/blender_import.py."""
    program = lrplan.plan(small_cell(), time_limit_s=30)
    lrplan.export(program, tmp_path / "p.usda")
    assert UsdGeom.GetStageMetersPerUnit(Usd.Stage.Open(str(tmp_path / "p_root.usda"))) == 0.001
    out = tmp_path / "out"
    out.mkdir()
    res = _host_script(python_cmd, "blender_import.py", out, str(tmp_path / "p_root.usda"))
    assert (out / "import.json").is_file(), res.stdout[-2000:] + res.stderr[-2000:]
    return dict(json.loads((out / "import.json").read_text())), program


def _check_at_size(result: dict[str, Any], program: lrplan.Program) -> None:
    """In a metre scene and in a millimetre scene the radar and feature markers of every station
    and the part land where the program put them (mm, table frame)."""
    from lrplan.hosts.scene import drawing

    want = {d.name: d for d in drawing(program, 1.0)}
    for key in ("metre_scene", "mm_scene"):
        got = result[key]
        assert sorted(got["radar"]) == sorted(want), key
        for name, d in want.items():
            np.testing.assert_allclose(got["radar"][name], d.radar, atol=0.01, err_msg=f"{key} {name}")
            np.testing.assert_allclose(got["features"][name], d.points.mean(axis=0), atol=0.01)
        assert got["part_dims_mm"] == pytest.approx([600.0, 400.0, 300.0], abs=0.01), key


@needs_blender
def test_addon_imports_a_mm_plan_at_its_size_in_debians_blender(tmp_path: Path) -> None:
    """Debian's Blender 3.4 has no USD importer: the add-on's import reads the program stored in
    the plan layer and draws it, with the cell's meshes, at its size in any scene unit."""
    assert BLENDER is not None
    result, program = _import_plan_in([BLENDER, "-b", "--factory-startup", "--python"], tmp_path)
    assert result["usd"] is False
    _check_at_size(result, program)


@needs_bpy
def test_addon_imports_a_mm_plan_at_its_size_with_bpy(tmp_path: Path) -> None:
    """bpy 4.2's USD importer ignores metersPerUnit (its own defaults bring the mm cell in 1000×
    too large in a metre scene); the add-on's import applies it: at its size in both scenes,
    the cell-frame beams too."""
    assert BPY_PYTHON is not None
    result, program = _import_plan_in([BPY_PYTHON], tmp_path)
    assert result["usd"] is True
    _check_at_size(result, program)
    if result["blender"].startswith("4.2"):
        assert result["plain_import_metre_scene"]["part_dims_mm"] == pytest.approx([6e5, 4e5, 3e5], rel=1e-6)
    # the cell-frame beams come in too (purpose render), as the real beams: radar → target
    for key in ("metre_scene", "mm_scene"):
        beams = result[key]["cell_beams"]
        assert sorted(beams) == [f"Station_{st.index:03d}" for st in program.stations], key
        for st in program.stations:
            targets = [m.beam.target_mm for m in st.spheres]
            targets += [b.target_mm for f in st.features for b in f.beams]
            pts = np.array(beams[f"Station_{st.index:03d}"])
            np.testing.assert_allclose(pts[0::2], np.tile(st.source_mm, (len(targets), 1)), atol=0.01)
            np.testing.assert_allclose(pts[1::2], np.array(targets), atol=0.01)


def test_plan_layer_beams_are_renderable_and_valid(tmp_path: Path) -> None:
    """Both beam curves of a station render (the cell-frame ones with purpose render: a DCC
    importer brings them, a viewer's default purposes leave them out), and the 30 UsdValidation
    validators find nothing in the plan layer or the composed stage."""
    from pxr import UsdValidation

    program = lrplan.plan(small_cell(), time_limit_s=30)
    lrplan.export(program, tmp_path / "p.usda")
    root = Usd.Stage.Open(str(tmp_path / "p_root.usda"))
    for st in program.stations:
        station = next(p for p in root.Traverse() if p.GetName() == f"Station_{st.index:03d}")
        beams, table = station.GetChild("Beams"), station.GetChild("BeamsTable")
        assert UsdGeom.Imageable(beams).ComputePurpose() == UsdGeom.Tokens.render
        assert UsdGeom.Imageable(table).ComputePurpose() == UsdGeom.Tokens.default_
        for curves in (beams, table):
            assert UsdGeom.BasisCurves(curves).GetWidthsAttr().Get()[0] > 0  # a width: it renders
    registry = UsdValidation.ValidationRegistry()
    validators = registry.GetOrLoadAllValidators()
    assert len(validators) >= 30
    for stage in (root, Usd.Stage.Open(str(tmp_path / "p.usda"))):
        errors = UsdValidation.ValidationContext(validators).Validate(stage)
        assert [f"{e.GetName()}: {e.GetMessage()}" for e in errors] == []
    assert lrplan.exporters.read(tmp_path / "p_root.usda", "usd").n_stations == program.n_stations


@needs_freecad
def test_freecad_macro_plans_the_active_document(tmp_path: Path) -> None:
    assert FREECADCMD is not None
    script = ROOT / "tests" / "hosts" / "freecad_doc.py"
    env = {**os.environ, "LRPLAN_SITE": SITE, "LRPLAN_OUT": str(tmp_path)}
    res = subprocess.run(
        [FREECADCMD, str(script)], capture_output=True, text=True, timeout=600, check=False, env=env
    )
    assert (tmp_path / "result.json").is_file(), res.stdout[-3000:] + res.stderr[-3000:]
    result = json.loads((tmp_path / "result.json").read_text())
    cli = _cli_program(tmp_path / "cell" / "cell.yaml", tmp_path / "cli.lrp.json")
    freecad = json.loads((tmp_path / "program.json").read_text())
    assert _stations(freecad) == _stations(cli) and freecad["stations"]
    assert result["drawn"] == [f"Station_{i:03d}" for i in range(1, len(freecad["stations"]) + 1)]
    assert (tmp_path / "program.lrp.xml").is_file()


@needs_freecad
def test_freecad_command_plans_picked_faces_as_what_they_are(tmp_path: Path) -> None:
    """The Plan stations command's logic under freecadcmd (no GUI: the module imports, register()
    says why it cannot): real Part faces → features (a plane with its boundary, a pin and a
    bore as cylinders, a dimple as an internal sphere, a fillet as a surface point); a GUI-like
    face selection plans the document with its own settings, writes the program, draws the
    stations, measures only points on the part, and is the CLI's program of the same cell."""
    assert FREECADCMD is not None
    env = {**os.environ, "LRPLAN_SITE": SITE, "LRPLAN_OUT": str(tmp_path)}
    res = subprocess.run(
        [FREECADCMD, str(ROOT / "tests" / "hosts" / "freecad_command.py")],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
        env=env,
    )
    assert (tmp_path / "result.json").is_file(), res.stdout[-3000:] + res.stderr[-3000:]
    r = json.loads((tmp_path / "result.json").read_text())
    assert not r["gui_up"] and "GUI is not running" in r["register"] and "run_command" in r["register"]
    faces = {f["index"]: f for f in r["faces"]}
    assert all(f["off_face"] < 1e-9 for f in faces.values())  # the face's point is on it
    top = faces[r["picked"]["top"][0]]["nominal"]
    assert top["shape"] == "plane" and top["normal"] == pytest.approx([0, 0, 1])
    ext = np.array(top["extent_mm"])
    assert np.allclose(ext[:, 2], 400.0) and ext[:, 0].min() == pytest.approx(-300.0)
    assert ext[:, 1].max() == pytest.approx(200.0)
    pin = faces[r["picked"]["pin"][0]]["nominal"]
    assert pin["shape"] == "cylinder" and not pin["internal"] and pin["diameter_mm"] == pytest.approx(60.0)
    assert pin["length_mm"] == pytest.approx(80.0) and pin["axis_point_mm"] == pytest.approx([-150, 100, 400])
    bore = faces[r["picked"]["bore"][0]]["nominal"]
    assert bore["internal"] and bore["diameter_mm"] == pytest.approx(50.0)
    assert bore["length_mm"] == pytest.approx(600.0) and abs(bore["direction"][0]) == pytest.approx(1.0)
    dimple = faces[r["picked"]["dimple"][0]]["nominal"]
    assert dimple["shape"] == "sphere" and dimple["internal"] and dimple["diameter_mm"] == pytest.approx(80.0)
    assert faces[r["picked"]["fillet"][0]]["nominal"] is None  # a quarter cylinder: a surface point
    # the selection: faces only (an edge and a whole object left out), in the order picked
    p = r["picked"]
    assert r["picks"] == [["part", i[0]] for i in (p["top"], p["pin"], p["side"], p["fillet"], p["dimple"])]
    kinds = [k for _name, k, _shape in r["features"]]
    assert kinds == ["plane", "cylinder", "plane", "surface_point", "sphere"]
    assert r["settings_kept"] and r["is_active"] and r["resources"] == ["MenuText", "ToolTip"]
    assert "no faces are picked" in r["no_features"] and "lrplan:features_file" in r["no_features"]
    assert r["state"] == "finished" and r["percent"] == 100 and r["targets_off_part"] < 1e-6
    assert r["unreached"] == [], r["unreached"]  # every picked face is measured
    program = json.loads((tmp_path / "plan" / "program.json").read_text())
    assert r["drawn"] == [f"Station_{i:03d}" for i in range(1, len(program["stations"]) + 1)]
    assert (tmp_path / "plan" / "program.lrp.xml").is_file()
    cli = _cli_program(tmp_path / "cell" / "cell.yaml", tmp_path / "cli.lrp.json")
    assert _stations(program) == _stations(cli) and program["stations"]


def _freecad_env(tmp_path: Path, **more: str) -> dict[str, str]:
    """FreeCAD with its user folder in tmp_path (FREECAD_USER_HOME), without the venv's
    VIRTUAL_ENV (FreeCAD then looks for an activate_this.py)."""
    env = {k: v for k, v in os.environ.items() if k != "VIRTUAL_ENV"}
    (tmp_path / "home").mkdir(exist_ok=True)  # else FreeCAD falls back to the real user folder
    return {**env, "FREECAD_USER_HOME": str(tmp_path / "home"), **more}


@needs_freecad
def test_freecad_install_writes_the_workbench_where_freecad_looks(tmp_path: Path) -> None:
    res = subprocess.run(
        [sys.executable, "-m", "lrplan.hosts.freecad_install", "--freecadcmd", str(FREECADCMD)],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
        env=_freecad_env(tmp_path),
    )
    assert res.returncode == 0, res.stdout + res.stderr
    init = tmp_path / "home" / "Mod" / "lrplan" / "InitGui.py"
    assert init.is_file() and f"wrote {init}" in res.stdout
    text = init.read_text()
    assert SITE in text and "Gui::PythonWorkbench" in text and "freecad_command.register()" in text
    compile(text, str(init), "exec")


@needs_freecad
@pytest.mark.skipif(
    XVFB_RUN is None, reason="no virtual display for FreeCAD's GUI: apt-get install xvfb (xvfb-run)"
)
def test_freecad_gui_workbench_plans_the_selected_faces(tmp_path: Path) -> None:
    """FreeCAD's GUI under xvfb: the installed workbench registers both commands; faces selected
    in Gui.Selection, runCommand("Lrplan_Plan"), and FreeCAD's own event loop (the Qt timer
    polling the plan run) plans, shows progress in the status bar, writes the program beside
    the saved document and draws the stations."""
    env = _freecad_env(tmp_path, LRPLAN_OUT=str(tmp_path), QTWEBENGINE_DISABLE_SANDBOX="1")
    subprocess.run(
        [sys.executable, "-m", "lrplan.hosts.freecad_install", "--freecadcmd", str(FREECADCMD)],
        capture_output=True,
        timeout=300,
        check=True,
        env=env,
    )
    res = subprocess.run(
        [str(XVFB_RUN), "-a", "freecad", str(ROOT / "tests" / "hosts" / "freecad_gui.py")],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
        env=env,
    )
    assert (tmp_path / "gui.json").is_file(), res.stdout[-3000:] + res.stderr[-3000:]
    r = json.loads((tmp_path / "gui.json").read_text())
    assert "error" not in r, r.get("error")
    assert r["gui_up"] and r["workbench"] == "LrplanWorkbench"
    assert r["commands"] == ["Lrplan_Cancel", "Lrplan_Plan"]
    assert r["selected"] == [["Face1", "Face2", "Face3", "Face4", "Face6"]]  # all but the bottom
    assert r["plan_active"] and r["cancel_active_while_planning"] and not r["still_running"]
    # every message the timer showed: the phases with their percent, then the program. How many
    # progress messages a plan spans depends on the machine's speed against the 200 ms timer, so
    # one is asked for here; the phases' order and the bar's never going back are
    # test_hosts_planrun's (every tick of a run, no clock)
    bar = r["status_bar"]
    percents = [int(m.rsplit("(", 1)[1].rstrip(" %)")) for m in bar if m.endswith("%)")]
    assert len(percents) >= 1 and percents == sorted(percents), bar
    assert any(" stations (proven minimal, optimal)" in m for m in bar)
    assert r["files"] == ["program.json", "program.lrp.xml"]
    program = json.loads((tmp_path / "cell-lrplan" / "program.json").read_text())
    assert r["drawn"] == [f"Station_{i:03d}" for i in range(1, len(program["stations"]) + 1)]
    assert not program["unreached"]


def _run_installer(tmp_path: Path, *args: str) -> tuple[subprocess.CompletedProcess[str], dict[str, str]]:
    """``python -m lrplan.hosts.blender_install ARGS`` with Blender's user folders in
    ``tmp_path`` (the user's own are never touched), and that environment."""
    env = {
        **os.environ,
        "BLENDER_USER_SCRIPTS": str(tmp_path / "scripts"),
        "BLENDER_USER_CONFIG": str(tmp_path / "config"),
    }
    res = subprocess.run([sys.executable, "-m", "lrplan.hosts.blender_install", *args],
                         capture_output=True, text=True, timeout=600, check=False, env=env)
    return res, env


@needs_blender
def test_blender_install_is_one_step(tmp_path: Path) -> None:
    """python -m lrplan.hosts.blender_install --blender: written, enabled, registered at start-up."""
    assert BLENDER is not None
    res, env = _run_installer(tmp_path, "--blender", BLENDER)
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "scripts" / "addons" / "lrplan_blender.py").is_file()
    assert "enabled in the preferences of Blender 3." in res.stdout
    assert (tmp_path / "config" / "userpref.blend").is_file()
    probe = (
        "import addon_utils, bpy; print('LRPLAN_STATE', addon_utils.check('lrplan_blender')[1], "
        "hasattr(bpy.types.Scene, 'lrplan'), 'lrplan.plan' in dir(bpy.ops.lrplan) or "
        "hasattr(bpy.ops.lrplan, 'plan'))"
    )
    res = subprocess.run(
        [BLENDER, "-b", "--python-expr", probe],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
        env=env,
    )
    assert "LRPLAN_STATE True True True" in res.stdout, res.stdout[-2000:] + res.stderr[-2000:]


@needs_bpy
def test_blender_install_into_bpy_4_2(tmp_path: Path) -> None:
    """--bpy-python: Blender 4.2 as a module is asked for its add-on folder (the legacy
    scripts/addons, still loaded by 4.2 beside extensions), the add-on is loaded once to check
    that it registers, the preferences are left alone (bpy reads none; an application's must
    not be overwritten) and the installer says how to enable it after ``import bpy``."""
    assert BPY_PYTHON is not None
    res, env = _run_installer(tmp_path, "--bpy-python", BPY_PYTHON)
    assert res.returncode == 0, res.stdout + res.stderr[-2000:]
    assert (tmp_path / "scripts" / "addons" / "lrplan_blender.py").is_file()
    assert "Blender 4.2" in res.stdout and "legacy add-on" in res.stdout
    assert "addon_utils.enable('lrplan_blender')" in res.stdout
    assert not (tmp_path / "config" / "userpref.blend").exists()
    probe = (
        "import bpy, addon_utils\naddon_utils.enable('lrplan_blender')\n"
        "print('LRPLAN_STATE', addon_utils.check('lrplan_blender')[1], hasattr(bpy.types.Scene, 'lrplan'), "
        "'plan' in dir(bpy.ops.lrplan))"
    )
    res = subprocess.run(
        [BPY_PYTHON, "-c", probe], capture_output=True, text=True, timeout=300, check=False, env=env
    )
    assert "LRPLAN_STATE True True True" in res.stdout, res.stdout[-2000:] + res.stderr[-2000:]


def test_blender_install_refuses_another_python_with_what_to_do() -> None:
    from lrplan.hosts.blender_install import advice, python_problem

    assert python_problem([3, 11], (3, 11)) is None
    problem = python_problem([3, 10], (3, 11))
    assert problem is not None and "Python 3.10" in problem and "Python 3.11" in problem
    assert "create a Python 3.10 environment" in problem
    facts = {"version": [4, 2, 3], "addons": "/u/4.2/scripts/addons"}
    assert any("legacy add-on" in line for line in advice(facts, module=False))
    assert advice({"version": [3, 4, 1], "addons": "/u"}, module=False) == []
    assert any("addon_utils.enable" in line for line in advice(facts, module=True))


def test_a_foreign_embree_selects_the_child_or_numpy_with_a_named_warning(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Outside Blender the clash is simulated (foreign_embree says a library is there): auto and
    embree go to the child caster with a HostEmbreeWarning, and to numpy when no child starts."""
    from lrplan.visibility import raycast

    if not raycast.embree_available():
        pytest.skip("embreex is not installed")
    assert raycast.foreign_embree() is None  # this process: no other Embree in the global scope
    monkeypatch.setattr(raycast, "foreign_embree", lambda: "/usr/lib/libembree3.so.3 (simulated)")
    monkeypatch.setattr(raycast, "_CLASH_WARNED", set())
    with pytest.warns(raycast.HostEmbreeWarning, match="child process"):
        assert raycast.resolve_engine("auto") == "embree-child"
    assert raycast.resolve_engine("embree") == "embree-child"
    assert raycast.resolve_engine("numpy") == "numpy"

    def no_child() -> None:
        raise lrplan.LrplanError("no Python interpreter found for the ray-casting child process")

    monkeypatch.setattr(raycast, "_child", no_child)
    with pytest.warns(raycast.HostEmbreeWarning, match="numpy ray caster"):
        assert raycast.resolve_engine("auto") == "numpy"


@needs_freecad
def test_freecad_macro_plans_a_nist_part_with_its_qif(tmp_path: Path) -> None:
    """CTC-01 read by FreeCAD (Part.Shape().read, tessellated), its 13 QIF features (each of
    the opposite planes of its widths a plane of its own): planned by the macro as the CLI
    plans the same cell."""
    from conftest import shared_path

    assert FREECADCMD is not None
    step = shared_path("data", "cad", "nist_ctc_01_asme1_ap242-e1.stp")
    qif = shared_path("data", "cad", "nist_ctc_01_asme1_ap242.qif")
    env = {
        **os.environ,
        "LRPLAN_SITE": SITE,
        "LRPLAN_OUT": str(tmp_path),
        "LRPLAN_STEP": str(step),
        "LRPLAN_QIF": str(qif),
    }
    res = subprocess.run(
        [FREECADCMD, str(ROOT / "tests" / "hosts" / "freecad_step.py")],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
        env=env,
    )
    assert (tmp_path / "result.json").is_file(), res.stdout[-3000:] + res.stderr[-3000:]
    result = json.loads((tmp_path / "result.json").read_text())
    assert result["features"] == 13 and result["spheres"] == 6 and result["triangles"] > 10_000
    freecad = json.loads((tmp_path / "program.json").read_text())
    cli = _cli_program(tmp_path / "cell" / "cell.yaml", tmp_path / "cli.lrp.json")
    assert _stations(freecad) == _stations(cli) and freecad["stations"]
    assert result["drawn"] == [f"Station_{i:03d}" for i in range(1, len(freecad["stations"]) + 1)]
