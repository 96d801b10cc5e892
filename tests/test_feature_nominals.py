"""The Feature model: nominals from YAML and CSV, points derived from them, the checks on them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from cells import simple_cell
from lrplan.errors import CellError
from lrplan.importers import read_features
from lrplan.model.cell import (
    Characteristic,
    CircleNominal,
    CylinderNominal,
    Feature,
    LineNominal,
    PlaneNominal,
    SlotNominal,
    SphereNominal,
    nominal_deviation_mm,
    transform_nominal,
    validate_cell,
)
from lrplan.model.nominals import derive_points

Z = np.array([0.0, 0.0, 1.0])
NOMINALS = [
    CircleNominal(np.array([10.0, 0, 0]), Z, 12.0),
    CircleNominal(np.array([10.0, 0, 0]), Z, 12.0, internal=False),
    CylinderNominal(np.array([0.0, 5, 0]), -Z, 10.0, 20.0),
    CylinderNominal(np.array([0.0, 5, 0]), Z, 10.0, 20.0, internal=False),
    PlaneNominal(np.array([0.0, 0, 3]), Z, np.array([[-9.0, -9, 3], [9, -9, 3], [9, 9, 3], [-9, 9, 3]])),
    PlaneNominal(np.array([0.0, 0, 3]), Z),
    SlotNominal(np.zeros(3), Z, np.array([1.0, 0, 0]), 8.0, 30.0),
    SphereNominal(np.array([1.0, 2, 3]), 25.4),
    CylinderNominal(np.array([0.0, 5, 0]), Z, 10.0, 20.0, False, np.array([1.0, 0, 0]), 90.0),  # a fillet
    LineNominal(np.array([0.0, 0, 3]), np.array([1.0, 0, 0]), 40.0, Z),
]


@pytest.mark.parametrize("nominal", NOMINALS, ids=lambda n: n.shape)
def test_derived_points_lie_on_their_nominal(nominal: object) -> None:
    kind, pts, nrm = derive_points(nominal)  # type: ignore[arg-type]
    assert len(pts) == len(nrm) >= 1 and np.allclose(np.linalg.norm(nrm, axis=1), 1.0)
    assert nominal_deviation_mm(nominal, pts).max() < 1e-9  # type: ignore[arg-type]
    if isinstance(nominal, CircleNominal) and nominal.internal:  # rim outside the hole, on its face
        assert kind == "hole" and np.allclose(np.linalg.norm(pts - nominal.centre_mm, axis=1), 7.0)
    if isinstance(nominal, PlaneNominal) and nominal.extent_mm is not None:  # inside the extent
        assert (np.abs(pts[:, :2]) < 9.0).all()


def test_transform_moves_positions_turns_directions_scales_sizes() -> None:
    c = CylinderNominal(np.array([1.0, 0, 0]), np.array([1.0, 0, 0]), 10.0, 20.0)
    rot = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    t = transform_nominal(c, rot, np.array([0.0, 0, 100]), scale=25.4)
    assert isinstance(t, CylinderNominal)
    assert np.allclose(t.axis_point_mm, [0, 25.4, 100]) and np.allclose(t.direction, [0, 1, 0])
    assert t.diameter_mm == 254.0 and t.length_mm == 508.0 and t.internal


def test_a_segments_arc_turns_with_a_placement_and_is_never_scaled() -> None:
    seg = CylinderNominal(np.array([1.0, 0, 0]), Z, 10.0, 20.0, False, np.array([1.0, 0, 0]), 90.0)
    rot = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    t = transform_nominal(seg, rot, np.array([0.0, 0, 100]), scale=25.4)
    assert isinstance(t, CylinderNominal) and t.arc_deg == 90.0 and np.allclose(t.arc_start, [0, 1, 0])
    line = transform_nominal(LineNominal(np.zeros(3), np.array([1.0, 0, 0]), 40.0, Z), rot, np.zeros(3), 2.0)
    assert isinstance(line, LineNominal) and line.length_mm == 80.0 and np.allclose(line.direction, [0, 1, 0])


@pytest.mark.parametrize(("nominal", "message"), [
    (LineNominal(np.zeros(3), np.array([1.0, 0, 0]), 40.0, np.array([1.0, 0, 0])),
     "normal lies along the axis"),
    (LineNominal(np.zeros(3), np.array([1.0, 0, 0]), 0.0, Z), "length_mm must be positive"),
    (CylinderNominal(np.zeros(3), Z, 10.0, 20.0, True, None, 90.0), "needs both arc_start and arc_deg"),
    (CylinderNominal(np.zeros(3), Z, 10.0, 20.0, True, np.array([1.0, 0, 0]), 400.0), "at most 360 degrees"),
    (CylinderNominal(np.zeros(3), Z, 10.0, 20.0, True, Z, 90.0), "arc_start lies along the axis"),
])
def test_a_bad_line_or_segment_is_an_error_naming_it(nominal: object, message: str) -> None:
    cell = simple_cell()
    cell.features.append(Feature("bad", "line" if isinstance(nominal, LineNominal) else "cylinder",
                                 np.zeros((1, 3)), Z[None], nominal=nominal))  # type: ignore[arg-type]
    with pytest.raises(CellError, match=message) as err:
        validate_cell(cell)
    assert "bad" in str(err.value)


def test_lines_segments_and_datum_targets_survive_yaml_and_usd(tmp_path: Path) -> None:
    """A cell's line, cylindrical segment and datum target (kind, nominal, arc) come back the
    same from the YAML writer/reader and the USD writer/reader."""
    from lrplan.exporters.usdcell import write_cell as write_usd
    from lrplan.importers import read_cell
    from lrplan.importers.yaml_cell import write_cell as write_yaml
    from lrplan.model.nominals import derive

    cell = simple_cell()
    seg, line = NOMINALS[-2], NOMINALS[-1]
    corners = np.array([[-2.0, -1, 3], [2, -1, 3], [2, 1, 3], [-2, 1, 3]])
    area = PlaneNominal(np.array([0.0, 0, 3]), Z, corners)
    for name, kind, nom in (("fillet", "", seg), ("edge", "", line),
                            ("datum target A1", "datum_target", area)):
        d = derive(nom)  # type: ignore[arg-type]
        cell.features.append(Feature(name, kind or d.kind, d.points, d.normals, nominal=nom, derived=True))
    cell = validate_cell(cell)
    for back in (read_cell(write_yaml(cell, tmp_path / "y")),
                 read_cell(write_usd(cell, tmp_path / "c.usda"))):
        got = {f.name: f for f in back.features}
        for f in cell.features[-3:]:
            g = got[f.name]
            assert g.kind == f.kind and type(g.nominal) is type(f.nominal) and g.derived
            for key in ("arc_start", "arc_deg", "start_mm", "direction", "length_mm", "normal", "extent_mm"):
                a, b = getattr(g.nominal, key, None), getattr(f.nominal, key, None)
                assert (a is None) == (b is None), key
                if a is not None:
                    assert np.allclose(a, b, atol=1e-9), key


def test_yaml_nominals_derive_points_and_keep_their_source(tmp_path: Path) -> None:
    path = tmp_path / "features.yaml"
    path.write_text(
        "units: cm\nfeatures:\n"
        "  - name: H1\n"
        "    nominal: {shape: circle, centre_mm: [10, 0, 5], axis: [1, 0, 0], diameter_mm: 1.2}\n"
        "  - name: S1\n    point: [0, 0, 10]\n    normal: [0, 0, 1]\n"
        "    nominal: {shape: point, position_mm: [0, 0, 10], normal: [0, 0, 1]}\n", encoding="utf-8")
    h1, s1 = read_features(path)
    assert isinstance(h1.nominal, CircleNominal) and h1.kind == "hole"
    assert np.allclose(h1.nominal.centre_mm, [100, 0, 50]) and h1.nominal.diameter_mm == pytest.approx(12.0)
    assert np.allclose(np.linalg.norm(h1.points_mm - [100, 0, 50], axis=1), 7.0)  # rim: r + 1 mm
    assert (h1.source.file, h1.source.id, h1.source.format) == ("features.yaml", "H1", "yaml")
    assert np.allclose(s1.points_mm, [[0, 0, 100]]) and s1.nominal is not None


def test_csv_nominal_columns(tmp_path: Path) -> None:
    path = tmp_path / "features.csv"
    path.write_text("name,type,x,y,z,nx,ny,nz,shape,cx,cy,cz,ax,ay,az,diameter_mm,length_mm,internal\n"
                    "B1,,,,,,,,cylinder,0,100,50,0,-1,0,10,20,true\n"
                    "P1,surface_point,0,0,100,0,0,1,point,0,0,100,0,0,1,,,\n", encoding="utf-8")
    b1, p1 = read_features(path)
    # a Ø10 × 20 bore at Δ 45°: its edge circle (the lesser way), six targets beside the edge
    assert isinstance(b1.nominal, CylinderNominal) and b1.kind == "hole" and b1.nominal.length_mm == 20.0
    assert nominal_deviation_mm(b1.nominal, b1.points_mm).max() < 1e-9
    assert len(b1.points_mm) == 6 and b1.derived
    assert b1.source.format == "csv" and b1.source.file == "features.csv"
    assert p1.nominal is not None and len(p1.points_mm) == 1


def test_validate_cell_checks_nominals_and_characteristics() -> None:
    cell = simple_cell()
    f = cell.features[0]
    cell.features[0] = Feature(f.name, f.kind, f.points_mm, f.normals, 45.0,
                               PlaneNominal(f.points_mm[0] + 2.0 * f.normals[0], f.normals[0] * 3.0))
    with pytest.raises(CellError, match="P0.*2.000 mm off its plane nominal"):
        validate_cell(cell)
    cell.features[0].nominal = CircleNominal(f.points_mm[0], f.normals[0], -1.0)
    with pytest.raises(CellError, match="diameter_mm must be a positive number"):
        validate_cell(cell)
    cell.features[0].nominal = PlaneNominal(f.points_mm[0], f.normals[0] * 3.0)
    validate_cell(cell)
    assert np.allclose(np.linalg.norm(cell.features[0].nominal.normal), 1.0)  # normalised
    cell.characteristics = [Characteristic("Flatness.1", "Flatness", ("NOPE",))]
    with pytest.raises(CellError, match="Flatness.1.*names missing feature.*NOPE"):
        validate_cell(cell)
