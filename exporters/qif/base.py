"""QIF writing basics: the namespaces, number and vector formatting, the element builder that hands out ids,
the file units and the QIF shape family of each nominal.
"""

from __future__ import annotations

import math
import uuid
from collections.abc import Iterable, Sequence

import numpy as np
from lrplan.assembly.program import Vec3
from lrplan.errors import FormatError
from lrplan.model.cell import (
    CylinderNominal,
    Nominal,
)
from lrplan.model.strategy import is_segment
from lxml import etree

QIF_NS = "http://qifstandards.org/xsd/qif3"
XSD_NS = "http://www.w3.org/2001/XMLSchema"
XMLDSIG_NS = "http://www.w3.org/2000/09/xmldsig#"
_Q = f"{{{QIF_NS}}}"
# a fixed namespace for uuid5 so that QPIds are reproducible across runs and machines
LRPLAN_QIF_NAMESPACE = uuid.UUID("6f1c2a4e-9b57-5d1e-8a3c-2e0b7c4d9f10")
UNIT_TOLERANCE = 1e-9


def _finite_attributes(pairs: tuple[tuple[str, float], ...]) -> list[tuple[str, str, str]]:
    """AttributeD1 triples of the finite values only (predicted accuracy: NaN = not assessed,
    ∞ = ill-conditioned registration, which QIF's xs:double attributes would not carry)."""
    return [("AttributeD1", name, fmt(v)) for name, v in pairs if math.isfinite(v)]


def fmt(x: float) -> str:
    """Exact text of a finite double (repr)."""
    x = float(x)
    if not math.isfinite(x):
        raise FormatError(f"QIF needs finite numbers, got {x!r}", where="program",
                          hint="the program holds a NaN or infinite coordinate")
    return repr(x)


def _v(values: Iterable[float]) -> str:
    return " ".join(fmt(x) for x in values)


def _unit(v: Sequence[float] | np.ndarray, what: str) -> Vec3:
    n = math.sqrt(sum(float(x) * float(x) for x in v))
    if not math.isfinite(n) or n == 0.0:
        raise FormatError(f"{what} has a zero or invalid direction {tuple(v)!r}", where="program",
                          hint="give a non-zero unit vector")
    return (float(v[0]) / n, float(v[1]) / n, float(v[2]) / n)


class _Builder:
    """Assigns ids and builds elements; ids start at 1 and are unique in the document."""

    def __init__(self) -> None:
        self.last_id = 0

    def new_id(self) -> int:
        self.last_id += 1
        return self.last_id

    @staticmethod
    def sub(parent: etree._Element, tag: str, text: str | None = None, **attrs: str) -> etree._Element:
        el = etree.SubElement(parent, _Q + tag, attrs)
        if text is not None:
            el.text = text
        return el

    def listed(self, parent: etree._Element, tag: str, n: int) -> etree._Element:
        return self.sub(parent, tag, n=str(n))

    def ids(self, parent: etree._Element, tag: str, ids: Sequence[int]) -> etree._Element:
        el = self.listed(parent, tag, len(ids))
        for i in ids:
            self.sub(el, "Id", str(i))
        return el

    def attributes(self, parent: etree._Element, items: Sequence[tuple[str, str, str]]) -> None:
        """Attributes n=… with (element, name, value) triples, e.g. ("AttributeD1", "x", "1.0")."""
        el = self.listed(parent, "Attributes", len(items))
        for tag, name, value in items:
            self.sub(el, tag, name=name, value=value)


def _units(b: _Builder, root: etree._Element) -> None:
    pu = b.sub(b.sub(root, "FileUnits"), "PrimaryUnits")
    ang = b.sub(pu, "AngularUnit")
    b.sub(ang, "SIUnitName", "radian")
    b.sub(ang, "UnitName", "degree")
    b.sub(b.sub(ang, "UnitConversion"), "Factor", repr(math.pi / 180.0))
    lin = b.sub(pu, "LinearUnit")
    b.sub(lin, "SIUnitName", "meter")
    b.sub(lin, "UnitName", "mm")
    b.sub(b.sub(lin, "UnitConversion"), "Factor", "0.001")


# QIF element family of each nominal shape (…FeatureDefinition/Nominal/Item)
QIF_SHAPE = {"point": "PointFeature", "edge_point": "EdgePointFeature", "circle": "CircleFeature",
             "cylinder": "CylinderFeature", "plane": "PlaneFeature", "slot": "ElongatedCircleFeature",
             "sphere": "SphereFeature", "line": "LineFeature"}


def qif_family(nominal: Nominal) -> str:
    """The QIF element family of a nominal: its shape's, a cylinder swept over less than a
    turn being a CylindricalSegmentFeature (with its Sweep)."""
    if isinstance(nominal, CylinderNominal) and is_segment(nominal):
        return "CylindricalSegmentFeature"
    return QIF_SHAPE[nominal.shape]
