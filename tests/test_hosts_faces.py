"""Picked CAD faces → features (lrplan.hosts.faces), without a host: the face data FreeCAD gives
(tests/test_hosts.py runs the same on real Part faces under freecadcmd)."""

from __future__ import annotations

import math

import lrplan
import numpy as np
import pytest
from lrplan.errors import CellError
from lrplan.hosts.faces import PickedFace, features_from_faces, nominal_of
from lrplan.model.cell import CylinderNominal, PlaneNominal, SphereNominal


def _bore(span: float = 2 * math.pi, inward: bool = True) -> PickedFace:
    # a bore of radius 25 along x from x = -300, its centre point on the wall at y = +25
    return PickedFace("bore", "part", "cylinder", np.array([0.0, 25.0, 250.0]),
                      np.array([0.0, -1.0 if inward else 1.0, 0.0]),
                      axis_point=np.array([-300.0, 0.0, 250.0]), axis=np.array([2.0, 0.0, 0.0]),
                      radius=25.0, length=600.0, angle_span=span)


def test_faces_are_measured_as_what_they_are() -> None:
    square = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], dtype=float) * 100 + [0, 0, 400]
    plane = PickedFace("top", "part", "plane", np.array([0.0, 0, 400]), np.array([0, 0, 2.0]),
                       boundary=square)
    dimple = PickedFace("dimple", "part", "sphere", np.array([150.0, 0, 360]), np.array([0, 0, 1.0]),
                        axis_point=np.array([150.0, 0, 400]), radius=40.0)
    n = nominal_of(plane)
    assert isinstance(n, PlaneNominal) and np.allclose(n.normal, [0, 0, 1]) and n.extent_mm is not None
    bore = nominal_of(_bore())
    assert isinstance(bore, CylinderNominal) and bore.internal and bore.diameter_mm == 50.0
    assert np.allclose(bore.direction, [1, 0, 0]) and bore.length_mm == 600.0
    pin = nominal_of(_bore(inward=False))
    assert isinstance(pin, CylinderNominal) and not pin.internal
    socket = nominal_of(dimple)
    assert isinstance(socket, SphereNominal) and socket.internal and socket.diameter_mm == 80.0
    assert nominal_of(_bore(span=math.pi / 2)) is None  # a fillet, not a bore: a surface point
    feats = features_from_faces([plane, _bore(span=1.0)], max_incidence_deg=60.0)
    assert feats[0].nominal is not None and len(feats[0].points) == 0  # lrplan's rule derives them
    assert feats[1].kind == "surface_point" and np.allclose(feats[1].normals, [[0, -1, 0]])
    assert all(f.max_incidence_deg == 60.0 and f.source_id == "part" for f in feats)
    points = features_from_faces([plane, _bore()], as_="points")
    assert [f.kind for f in points] == ["surface_point"] * 2 and np.allclose(points[0].points, [[0, 0, 400]])
    # a derived plane is a feature of a cell, its points inside the boundary on the plane
    f = lrplan.build.feature("top", nominal=feats[0].nominal)
    assert f.kind == "plane" and f.derived and np.allclose(f.points_mm[:, 2], 400.0)
    assert np.abs(f.points_mm[:, :2]).max() <= 100.0


def test_bad_face_data_is_named() -> None:
    with pytest.raises(CellError, match="picked face 'z'.*no direction"):
        nominal_of(PickedFace("z", "part", "plane", np.zeros(3), np.zeros(3)))
    with pytest.raises(CellError, match="unknown surface 'torus'"):
        nominal_of(PickedFace("t", "part", "torus", np.zeros(3), np.array([0, 0, 1.0])))
    with pytest.raises(CellError, match="unknown way"):
        features_from_faces([], as_="planes")
