"""Faces picked on a CAD model → features, with no host import (FreeCAD's GUI selection, a script).

A CAD host knows what a picked face *is* (its analytic surface), so a pick is measured as what
it is, as a metrology engineer would select it (``as_="auto"``):

- a **plane** → a plane feature (:class:`~lrplan.model.cell.PlaneNominal`: a point, the outward
  normal and the face's outer boundary); its points are spread inside it by lrplan's rule;
- a **cylinder** that goes all the way round (a bore or a pin) → a cylinder feature
  (:class:`~lrplan.model.cell.CylinderNominal`: the axis from the face's lower end along the
  surface's axis, its diameter and length, ``internal`` when the outward normal faces the
  axis); points on two levels of its wall;
- a **sphere** → a sphere feature (:class:`~lrplan.model.cell.SphereNominal`);
- anything else (a fillet, a partial cylinder, a free-form face) → one surface point at the
  face's centre, with its outward normal.

``as_="points"`` makes every pick one surface point. The host turns its faces into
:class:`PickedFace` data (``lrplan.hosts.freecad.face_data`` for FreeCAD) and
:func:`features_from_faces` does the rest; everything is in host units, world space.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..arrays import FloatArray
from ..errors import CellError
from ..model.cell import CylinderNominal, Nominal, PlaneNominal, SphereNominal
from .scene import HostFeature

SURFACES = ("plane", "cylinder", "sphere", "other")
#: a cylinder face spanning less than this angle is not a bore or a pin (a fillet, a split face)
FULL_TURN_RAD = 2.0 * math.pi - 1e-6


@dataclass(frozen=True)
class PickedFace:
    """One picked face: ``point`` on it (its centre) with the outward unit ``normal`` there,
    and what its surface is. ``surface``: plane, cylinder, sphere or other. A cylinder has
    ``axis_point`` (on the axis, level with the face's lower end), unit ``axis``, ``radius``,
    ``length`` along the axis and the ``angle_span`` the face covers (radians); a sphere
    ``axis_point`` (its centre) and ``radius``; a plane its outer ``boundary`` (K, 3)."""

    name: str
    source_id: str
    surface: str
    point: FloatArray
    normal: FloatArray
    axis_point: FloatArray | None = None
    axis: FloatArray | None = None
    radius: float = 0.0
    length: float = 0.0
    angle_span: float = 0.0
    boundary: FloatArray | None = None


def _unit(v: FloatArray, where: str) -> FloatArray:
    v = np.asarray(v, dtype=np.float64).reshape(3)
    n = float(np.linalg.norm(v))
    if not np.isfinite(n) or n < 1e-12:
        raise CellError("has no direction (a zero or invalid normal/axis)", where=where)
    return v / n


def nominal_of(face: PickedFace) -> Nominal | None:
    """What the face is, as a nominal (None: measured as a surface point)."""
    where = f"picked face {face.name!r}"
    normal = _unit(face.normal, where)
    if face.surface not in SURFACES:
        raise CellError(f"unknown surface {face.surface!r}", where=where,
                        hint=f"use one of {', '.join(SURFACES)}")
    if face.surface == "plane":
        boundary = None if face.boundary is None else \
            np.asarray(face.boundary, dtype=np.float64).reshape(-1, 3)
        return PlaneNominal(np.asarray(face.point, dtype=np.float64), normal, boundary)
    if face.surface == "cylinder" and face.angle_span >= FULL_TURN_RAD and face.length > 0:
        assert face.axis_point is not None and face.axis is not None, where
        axis = _unit(face.axis, where)
        foot = np.asarray(face.axis_point, dtype=np.float64)
        radial = np.asarray(face.point, dtype=np.float64) - foot
        radial -= (radial @ axis) * axis
        return CylinderNominal(foot, axis, 2.0 * face.radius, face.length, internal=bool(normal @ radial < 0))
    if face.surface == "sphere":
        assert face.axis_point is not None, where
        centre = np.asarray(face.axis_point, dtype=np.float64)
        inward = float(normal @ (centre - np.asarray(face.point, dtype=np.float64))) > 0
        return SphereNominal(centre, 2.0 * face.radius, internal=inward)
    return None


def features_from_faces(faces: Sequence[PickedFace], *, as_: str = "auto",
                        max_incidence_deg: float = 45.0) -> list[HostFeature]:
    """The features of picked faces (see the module docstring): ``as_`` "auto" or "points"."""
    if as_ not in ("auto", "points"):
        raise CellError(f"unknown way to take picked faces {as_!r}", where="picked faces",
                        hint='use "auto" (as what they are) or "points" (one surface point each)')
    out = []
    for face in faces:
        nominal = None if as_ == "points" else nominal_of(face)
        if nominal is None:
            normal = _unit(face.normal, f"picked face {face.name!r}")
            out.append(HostFeature(face.name, "surface_point", np.asarray(face.point, dtype=np.float64)[None],
                                   normal[None], max_incidence_deg, face.source_id))
        else:  # no points: lrplan's rule measures it as what it is (the kind comes with them)
            out.append(HostFeature(face.name, "", np.zeros((0, 3)), np.zeros((0, 3)), max_incidence_deg,
                                   face.source_id, nominal))
    return out


__all__ = ["FULL_TURN_RAD", "SURFACES", "PickedFace", "features_from_faces", "nominal_of"]
