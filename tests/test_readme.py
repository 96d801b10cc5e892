"""The README is the user's manual: its cell-file example reads, and CI runs its test command."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import trimesh
from cells import box_part
from lrplan.importers import read_cell
from lrplan.importers.mesh import write_mesh

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")


def test_ci_runs_the_readme_test_command() -> None:
    blocks = re.findall(r"```bash\n(.*?)```", README, flags=re.S)
    test_command = blocks[1].strip()
    assert "pytest" in test_command
    assert test_command in (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    assert blocks[0].strip().endswith("lrplan demo")


def test_cell_file_example_reads(tmp_path: Path) -> None:
    text = re.search(r"```yaml\n(.*?)```", README, flags=re.S)
    assert text is not None
    (tmp_path / "cell.yaml").write_text(text.group(1), encoding="utf-8")
    write_mesh(box_part((800.0, 800.0, 40.0), (0.0, 0.0, 20.0)), tmp_path / "fixture.ply")
    column = trimesh.creation.box(extents=(200.0, 200.0, 3000.0))
    column.apply_translation((3800.0, 0.0, 1500.0))
    column.export(tmp_path / "column.stl")
    (tmp_path / "features.csv").write_text(
        "name,type,x,y,z,nx,ny,nz,max_incidence_deg\n"
        "P1,surface_point,400,0,20,1,0,0,40\n"
        "H1,hole,100,0,40,0,0,1,35\nH1,hole,0,100,40,0,0,1,35\nH1,hole,-100,0,40,0,0,1,35\n",
        encoding="utf-8",
    )
    cell = read_cell(tmp_path / "cell.yaml")
    assert [m.rotating for m in cell.meshes] == [True, False]
    assert [f.name for f in cell.features] == ["P1", "H1"] and len(cell.features[1].points_mm) == 3
    assert cell.sampling.z_step_mm == 10 and cell.turntable.speed_deg_s == 6
    assert np.allclose(cell.track.origin_mm, [3500, 0, 0])
