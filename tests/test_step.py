"""STEP tessellation on the real NIST parts (README table of ../shared/data/cad)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import shared_path
from lrplan.errors import FormatError
from lrplan.importers import read_meshes

# file → (triangles of the main solid at cascadio's default tolerance, bbox min, bbox max) in mm
PARTS = {
    "nist_ctc_01_asme1_ap242-e1.stp": (11_176, (-400, -225, -100), (400, 225, 50)),
    "nist_ctc_05_asme1_ap242-e1.stp": (70_764, (-263.5, -279.4, 0), (263.5, 279.4, 482.6)),
    "nist_ftc_06_asme1_ap242-e2.stp": (74_506, (-152.4, 0, -247.65), (152.4, 97.79, 0)),
    "nist_ftc_10_asme1_ap242-e2.stp": (39_722, (-79, 0, -37.5), (79, 31, 37.5)),
    "nist_ctc_04_asme1_ap242-e1.stp": (108_120, (-250, 0, -100.6), (250, 780, 30)),
}


@pytest.mark.parametrize("name", sorted(PARTS))
def test_tessellation_matches_the_readme(name: str) -> None:
    tri, lo, hi = PARTS[name]
    parts = read_meshes(shared_path("data", "cad", name))
    main = max(parts, key=lambda m: m.n_triangles)
    assert main.n_triangles == tri
    assert all(m.rotating for m in parts)
    assert not any(m.name.rsplit("/", 1)[-1].upper().startswith(("SHELL", "COMPOUND")) for m in parts)
    v = main.vertices_mm
    assert np.allclose(v.min(axis=0), lo, atol=0.05) and np.allclose(v.max(axis=0), hi, atol=0.05)


def test_supplemental_meshes_kept_on_request() -> None:
    path = shared_path("data", "cad", "nist_ctc_04_asme1_ap242-e1.stp")
    assert len(read_meshes(path, keep_supplemental=True)) > len(read_meshes(path))


def test_tolerance_option_refines_the_mesh() -> None:
    path = shared_path("data", "cad", "nist_ctc_01_asme1_ap242-e1.stp")
    coarse = read_meshes(path)[0].n_triangles
    fine = read_meshes(path, tol_linear_mm=0.002)[0].n_triangles
    assert fine > coarse * 1.5


def test_not_a_step_file(tmp_path) -> None:  # type: ignore[no-untyped-def]
    p = tmp_path / "part.step"
    p.write_text("solid nothing\nendsolid\n")
    with pytest.raises(FormatError, match="part.step: not a STEP file"):
        read_meshes(p)


def test_bad_tolerance() -> None:
    with pytest.raises(FormatError, match="tolerance"):
        read_meshes(shared_path("data", "cad", "nist_ctc_01_asme1_ap242-e1.stp"), tol_linear_mm=-1)
