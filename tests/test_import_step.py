"""STEP part + QIF features + cell file → USD stage → plan (the import-step workflow)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import shared_path
from lrplan.app.cli import main
from lrplan.app.pipeline import import_step
from lrplan.importers import read_cell

CELL = Path(__file__).parent / "data" / "step" / "cell.yaml"


def test_import_step_writes_a_stage_the_planner_reads(tmp_path: Path) -> None:
    step = shared_path("data", "cad", "nist_ctc_01_asme1_ap242-e1.stp")
    qif = shared_path("data", "cad", "nist_ctc_01_asme1_ap242.qif")
    out = import_step(step, qif, CELL, tmp_path / "ctc01 cell.usda", translate_mm=(0, 0, 100))
    cell = read_cell(out)
    # + the faces of 2 opposite-plane pairs, + 2 lines (on the faces the part gives them)
    assert len(cell.spheres) == 6 and len(cell.features) == 9 + 4 + 2
    assert cell.n_triangles == 11_176 and all(m.rotating for m in cell.meshes)
    lo = np.min([m.vertices_mm.min(axis=0) for m in cell.meshes], axis=0)
    assert np.allclose(lo, [-400, -225, 0], atol=1e-3)  # placed by translate_mm (GLB is float32)
    bores = [f for f in cell.features if f.nominal is not None and f.nominal.shape == "cylinder"]
    assert len(bores) == 7 and all(f.derived and f.kind == "cylinder" for f in bores)  # wall hits, 2 levels
    assert all(len(np.unique(np.round((f.points_mm - f.points_mm[0]) @ f.nominal.direction, 6))) == 2
               for f in bores)

    import lrplan

    program = lrplan.plan(cell, time_limit_s=60)
    assert program.stations_proven and not lrplan.assembly.program.check_program(program)
    measured = {fm.feature for st in program.stations for fm in st.features}
    unreached = {u.name for u in program.unreached if u.what == "feature"}
    assert measured | unreached == {f.name for f in cell.features} and not measured & unreached


def test_import_step_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    step = shared_path("data", "cad", "nist_ctc_01_asme1_ap242-e1.stp")
    qif = shared_path("data", "cad", "nist_ctc_01_asme1_ap242.qif")
    out = tmp_path / "cell.usdc"
    assert main(["import-step", str(step), "--features", str(qif), "--cell", str(CELL), "-o", str(out),
                 "--tolerance", "0.05"]) == 0
    assert out.exists()
    assert main(["import-step", str(step), "--features", str(qif), "--cell", str(CELL), "-o", str(step)]) == 1
    assert "overwrite an input" in capsys.readouterr().err
