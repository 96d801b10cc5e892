"""QIF checks: what the XSD does not check (counts, idMax, unit vectors, references of the right kind),
and the official QIF 3.0 schema set loaded offline.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

from lrplan.errors import FormatError
from lxml import etree

from .base import _Q, UNIT_TOLERANCE, XMLDSIG_NS, XSD_NS

# wrappers whose @n counts one kind of child only (others count all their children)
_COUNTED_CHILD = {"BestFit": "BaseFeature"}


def check_document(root: etree._Element) -> list[str]:
    """What the QIF XSD does not check: @n counts, idMax, unit vectors, plan references.

    Returns the problems found (empty when the document is right).
    """
    problems: list[str] = []
    ids: dict[int, str] = {}
    for el in root.iter():
        if not isinstance(el.tag, str):
            continue
        n = el.get("n")
        if n is not None:
            counted = _COUNTED_CHILD.get(etree.QName(el).localname)
            count = sum(1 for ch in el if isinstance(ch.tag, str)
                        and (counted is None or etree.QName(ch).localname == counted))
            if int(n) != count:
                problems.append(f"line {el.sourceline}: {etree.QName(el).localname} n={n} holds {count}")
        i = el.get("id")
        if i is not None:
            ids[int(i)] = etree.QName(el).localname
    id_max = int(root.get("idMax", "0"))
    if ids and id_max < max(ids):
        problems.append(f"idMax {id_max} < largest id {max(ids)}")
    unit_tags = ("Normal", "XDirection", "YDirection", "ZDirection")
    for tag in unit_tags:
        for el in root.iter(_Q + tag):
            v = [float(x) for x in (el.text or "").split()]
            if abs(math.sqrt(sum(x * x for x in v)) - 1.0) > UNIT_TOLERANCE:
                problems.append(f"line {el.sourceline}: {tag} {el.text!r} is not unit length")
    for el in root.iter(_Q + "FeatureItemIds"):
        for ref in el.iter(_Q + "Id"):
            kind = ids.get(int(ref.text or "0"), "")
            if not kind.endswith("FeatureItem"):
                problems.append(f"line {ref.sourceline}: FeatureItemIds Id {ref.text} is not a feature item")
    for el in root.iter(_Q + "PreferredResourceIds", _Q + "ChosenResourceIds"):
        for ref in el.iter(_Q + "Id"):
            if ids.get(int(ref.text or "0")) != "LaserRadar":
                problems.append(f"line {ref.sourceline}: resource Id {ref.text} is not the LaserRadar")
    return problems


def load_schema(xsd_dir: str | os.PathLike[str]) -> etree.XMLSchema:
    """The official QIF 3.0 schema set under ``xsd_dir`` (QIFApplications/, QIFLibrary/), offline.

    The xmldsig import's URL is mapped to QIFLibrary/xmldsig-core-schema.xsd (see
    docs/formats.md, QIF); the QIF files themselves are used unchanged.
    """
    base = Path(xsd_dir)
    doc_path = base / "QIFApplications" / "QIFDocument.xsd"
    local = base / "QIFLibrary" / "xmldsig-core-schema.xsd"
    if not doc_path.exists() or not local.exists():
        raise FormatError("the QIF 3.0 schema set is incomplete", where=str(base),
                          hint="expected QIFApplications/QIFDocument.xsd and "
                               "QIFLibrary/xmldsig-core-schema.xsd")
    parser = etree.XMLParser(resolve_entities=False, no_network=True)
    doc = etree.parse(str(doc_path), parser)
    for imp in doc.getroot().iter(f"{{{XSD_NS}}}import"):
        if imp.get("namespace") == XMLDSIG_NS:
            imp.set("schemaLocation", "../QIFLibrary/xmldsig-core-schema.xsd")
    return etree.XMLSchema(doc)
