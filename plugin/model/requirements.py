"""What a cell's features must meet, and where features came from.

The characteristics (GD&T and size requirements on features) with their tolerances,
datums and datum reference frames, as QIF 3 gives them (:class:`Characteristic`,
:class:`Tolerance`, :class:`Datum`, :class:`DatumReference`, :class:`DatumReferenceFrame`);
a feature's or characteristic's origin (:class:`FeatureSource`, :func:`source_file`); and
their canonical JSON, how a USD stage carries them (:func:`requirements_to_json` and its
inverses).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Protocol

from ..errors import CellError


@dataclass(frozen=True)
class FeatureSource:
    """Where a feature came from: ``file`` as given relative to the cell file, or its
    basename (never an absolute path), ``id`` in that file (QIF id, USD prim path, CSV
    or YAML feature name) and ``format`` ("qif", "usd", "csv", "yaml", "step"; "" when
    the feature was built in code)."""

    file: str = ""
    id: str = ""
    format: str = ""


def source_file(path: str | os.PathLike[str], relative_to: str | os.PathLike[str] | None = None) -> str:
    """A source file name fit for outputs: relative to ``relative_to``'s directory when
    the file lies under it, else its basename; never absolute, always with "/"."""
    p = os.path.abspath(os.fspath(path))
    if relative_to is not None:
        base = os.path.dirname(os.path.abspath(os.fspath(relative_to)))
        rel = os.path.relpath(p, base)
        if not rel.startswith(".."):
            return rel.replace(os.sep, "/")
    return os.path.basename(p)


# ---------------------------------------------------------------------------
# Characteristics (GD&T and size requirements on features), as QIF 3 gives them.


@dataclass(frozen=True)
class Tolerance:
    """A characteristic's tolerance, in ``unit`` ("mm" or "deg").

    ``value``: the zone size of a geometric tolerance (flatness, position, profile …);
    ``upper``/``lower``: the limits of a size tolerance (QIF MaxValue/MinValue),
    relative to the target (e.g. +0 / −0.2 mm), or the limits themselves when
    ``defined_as_limit``. Unset parts are None. ``material_condition``: the modifier on the
    tolerance itself (QIF ``MaterialCondition``: "MAXIMUM", "LEAST", "REGARDLESS",
    "MAXIMUM_RPR", "LEAST_RPR"), "" when none is given (QIF "NONE").
    """

    value: float | None = None
    upper: float | None = None
    lower: float | None = None
    unit: str = "mm"
    defined_as_limit: bool = False
    material_condition: str = ""


@dataclass(frozen=True)
class Datum:
    """A datum: ``label`` (A, B, …) on the features named in ``features``; ``id`` in the source."""

    label: str
    features: tuple[str, ...]
    id: str = ""


@dataclass(frozen=True)
class DatumReference:
    """One datum of a datum reference frame, in precedence order (PRIMARY, SECONDARY, TERTIARY)."""

    datum: str  # the datum's label
    precedence: str = "PRIMARY"
    material_modifier: str = "NONE"


@dataclass(frozen=True)
class DatumReferenceFrame:
    """A datum reference frame: its datums in precedence order; ``id`` in the source."""

    id: str
    datums: tuple[DatumReference, ...]


@dataclass(frozen=True)
class Characteristic:
    """A requirement on one or more features (a diameter, a position, a flatness …).

    ``kind``: the QIF characteristic type without its suffix ("Diameter", "Position",
    "Flatness", "SurfaceProfile", "Perpendicularity", "Angle" …); ``features``: the names
    of the features it applies to; ``target``: the nominal value of a size
    characteristic (mm or deg, as ``tolerance.unit``); ``datum_frame``: the id of the
    datum reference frame it refers to, if any. ``source.id`` is the characteristic
    nominal's id and ``definition_id`` its definition's id in the source file.
    ``qif_definition`` and ``qif_nominal`` hold the source QIF elements verbatim so the
    QIF export carries them through losslessly ("" when not from a QIF).
    """

    name: str
    kind: str
    features: tuple[str, ...]
    tolerance: Tolerance = field(default_factory=Tolerance)
    target: float | None = None
    datum_frame: str | None = None
    source: FeatureSource = field(default_factory=FeatureSource)
    definition_id: str = ""
    standard: str = ""  # the standard it is defined by, e.g. "ASME Y14.5 2009"
    qif_definition: str = ""
    qif_nominal: str = ""


class Requirements(Protocol):
    """What :func:`requirements_to_json` reads (a :class:`~lrplan.model.cell.Cell` has it)."""

    characteristics: list[Characteristic]
    datums: list[Datum]
    datum_frames: list[DatumReferenceFrame]
    left_out: list[tuple[str, str, str]]
    qif_sources: list[tuple[str, str, int]]


REQUIREMENTS_ATTR = "lrplan:requirements"  # the cell prim's custom attribute holding them


def requirements_to_json(cell: Requirements) -> str:
    """The cell's characteristics, datums and datum reference frames as canonical JSON (mm,
    degrees; feature names): how a USD stage carries them (attribute ``lrplan:requirements``)."""
    import dataclasses
    import json

    doc: dict[str, object] = {"characteristics": [dataclasses.asdict(c) for c in cell.characteristics],
                              "datums": [dataclasses.asdict(d) for d in cell.datums],
                              "datum_frames": [dataclasses.asdict(f) for f in cell.datum_frames]}
    if cell.left_out:
        doc["left_out"] = [list(x) for x in cell.left_out]
    if cell.qif_sources:
        doc["qif_sources"] = [list(x) for x in cell.qif_sources]
    return json.dumps(doc, sort_keys=True, ensure_ascii=False)


def left_out_from_json(text: str) -> list[tuple[str, str, str]]:
    """The ``left_out`` items :func:`requirements_to_json` carries (empty when none)."""
    import json

    try:
        items = json.loads(text).get("left_out", [])
        return [(str(a), str(b), str(c)) for a, b, c in items]
    except (ValueError, TypeError, AttributeError):
        return []


def qif_sources_from_json(text: str) -> list[tuple[str, str, int]]:
    """The ``qif_sources`` :func:`requirements_to_json` carries (empty when none)."""
    import json

    try:
        items = json.loads(text).get("qif_sources", [])
        return [(str(a), str(b), int(c)) for a, b, c in items]
    except (ValueError, TypeError, AttributeError):
        return []


def requirements_from_json(text: str, where: str) -> tuple[list[Characteristic], list[Datum],
                                                             list[DatumReferenceFrame]]:
    """Inverse of :func:`requirements_to_json`; CellError naming ``where`` when it is not that."""
    import json

    try:
        d = json.loads(text)
        chars = [Characteristic(**{**c, "features": tuple(c["features"]),
                                   "tolerance": Tolerance(**c["tolerance"]),
                                   "source": FeatureSource(**c["source"])}) for c in d["characteristics"]]
        datums = [Datum(x["label"], tuple(x["features"]), x["id"]) for x in d["datums"]]
        frames = [DatumReferenceFrame(f["id"], tuple(DatumReference(**r) for r in f["datums"]))
                  for f in d["datum_frames"]]
    except (ValueError, KeyError, TypeError) as exc:
        raise CellError(f"the characteristics are not lrplan's JSON ({exc})", where=where) from None
    return chars, datums, frames
