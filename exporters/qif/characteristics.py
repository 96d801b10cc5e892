"""QIF characteristics: the standards, datum definitions and datum frames, and the characteristics
(definitions, nominals, items) carried from the cell.
"""

from __future__ import annotations

import logging

from lrplan.assembly.program import Program
from lrplan.errors import FormatError
from lxml import etree

from .base import _Q, QIF_NS, _Builder
from .header import _comment_text, _Ids

log = logging.getLogger(__name__)


STANDARDS_ORGANIZATIONS = ("AIAG", "ANSI", "ASAM", "ASME", "AWS", "BSI", "DIN", "DOD", "EASC", "GOST",
                           "IEC", "ISO", "JIS", "NIST", "SAC")


def _standards(b: _Builder, root: etree._Element, program: Program, ids: _Ids) -> None:
    """The characteristics' standard (e.g. "ASME Y14.5 2009", as the input QIF gives it)."""
    standard = next((ch.standard for ch in program.characteristics if ch.standard), "ASME Y14.5")
    org, _, designator = standard.partition(" ")
    defs = b.listed(root, "StandardsDefinitions", 1)
    st = b.sub(defs, "Standard", id=str(ids.standard))
    orgs = b.sub(st, "Organization")
    if org in STANDARDS_ORGANIZATIONS:
        b.sub(orgs, "StandardsOrganizationEnum", org)
    else:
        b.sub(orgs, "OtherStandardsOrganization", org)
    b.sub(st, "Designator", designator or standard)


def target_label(feature: str) -> str:
    """A datum target's label from its feature's name ("datum target A1" → "A1")."""
    return feature.removeprefix("datum target ")


def _datum_definitions(b: _Builder, root: etree._Element, program: Program, ids: _Ids) -> None:
    """The datums: on their features, or on datum targets (DatumTargetIds, then the targets'
    DatumTargetDefinitions, each on its feature nominal)."""
    noms = _nominal_ids_by_name(program, ids)
    by_name = {f.name: f for f in program.features}
    targets = [f for f in program.features if f.kind == "datum_target"]

    def target_id(name: str) -> int:
        f = by_name[name]
        return ids.of("target", f.source.id or f.name)

    defs = b.listed(root, "DatumDefinitions", len(program.datums)) if program.datums else None
    for d in program.datums:
        assert defs is not None
        dd = b.sub(defs, "DatumDefinition", id=str(ids.of("datum", d.id)))
        b.sub(dd, "DatumLabel", d.label)
        if d.features and all(by_name[n].kind == "datum_target" for n in d.features if n in by_name):
            b.ids(dd, "DatumTargetIds", [target_id(n) for n in d.features])
        else:
            b.ids(dd, "FeatureNominalIds", [i for name in d.features for i in noms[name]])
    if targets:
        tdefs = b.listed(root, "DatumTargetDefinitions", len(targets))
        for f in targets:
            dt = b.sub(tdefs, "DatumTarget", id=str(target_id(f.name)))
            b.sub(dt, "DatumTargetLabel", target_label(f.name))
            b.sub(dt, "FeatureNominalId", str(noms[f.name][0]))


def _datum_frames(b: _Builder, root: etree._Element, program: Program, ids: _Ids) -> None:
    by_label = {d.label: ids.of("datum", d.id) for d in program.datums}
    frames = b.listed(root, "DatumReferenceFrames", len(program.datum_frames))
    for fr in program.datum_frames:
        el = b.sub(frames, "DatumReferenceFrame", id=str(ids.of("frame", fr.id)))
        datums = b.listed(el, "Datums", len(fr.datums))
        for ref in fr.datums:
            datum = b.sub(datums, "Datum")
            sd = b.sub(datum, "SimpleDatum")
            b.sub(sd, "DatumDefinitionId", str(by_label[ref.datum]))
            b.sub(sd, "MaterialModifier", ref.material_modifier)
            b.sub(sd, "ReferencedComponent", "NOMINAL")
            b.sub(b.sub(datum, "Precedence"), "PrecedenceEnum", ref.precedence)


def _nominal_ids_by_name(program: Program, ids: _Ids) -> dict[str, list[int]]:
    out: dict[str, list[int]] = {}
    for f in program.features:
        out[f.name] = ([ids.feature_nom[f.name]] if f.name in ids.feature_nom
                       else [ids.point_nom[(f.name, k)] for k in range(len(f.points_mm))])
    return out


def _verbatim(xml: str, what: str) -> etree._Element:
    parser = etree.XMLParser(resolve_entities=False, no_network=True, load_dtd=False)
    try:
        el = etree.fromstring(xml.encode("utf-8"), parser)
    except etree.XMLSyntaxError as exc:
        raise FormatError(f"{what}: its QIF text is not well-formed ({exc.msg})", where="program") from None
    if etree.QName(el).namespace != QIF_NS:
        raise FormatError(f"{what}: its QIF text is not a QIF 3 element", where="program")
    return el


def _characteristics(b: _Builder, root: etree._Element, program: Program, ids: _Ids) -> None:
    """The input's characteristics carried through: definitions and nominals as read (ids
    kept, references re-pointed at this document's elements), and one item per
    characteristic on the feature items that measure its features."""
    carried = [ch for ch in program.characteristics if ch.qif_definition and ch.qif_nominal]
    for ch in program.characteristics:
        if ch not in carried:
            log.warning("QIF: characteristic %r has no QIF definition to carry and is left out", ch.name)
    if not carried:
        return
    noms = _nominal_ids_by_name(program, ids)
    items_of: dict[str, list[int]] = {}
    for f_items in ids.feature_items:
        for item_id, name, _k in f_items:
            items_of.setdefault(name, []).append(item_id)
    chars = b.sub(root, "Characteristics")
    b.sub(chars, "FormalStandardId", str(ids.standard))
    defs = b.listed(chars, "CharacteristicDefinitions", len({ch.definition_id for ch in carried}))
    seen: set[str] = set()
    for ch in carried:
        if ch.definition_id in seen:
            continue
        seen.add(ch.definition_id)
        d = _verbatim(ch.qif_definition, f"characteristic {ch.name!r}")
        d.set("id", str(ids.of("definition", ch.definition_id)))
        frame = d.find(_Q + "DatumReferenceFrameId")
        if frame is not None and ch.datum_frame is not None:
            frame.text = str(ids.of("frame", ch.datum_frame))
        defs.append(d)
    cnoms = b.listed(chars, "CharacteristicNominals", len(carried))
    unreached = {u.name for u in program.unreached if u.what == "feature"}
    for ch in carried:
        missing = [name for name in ch.features if name in unreached]
        if missing:
            cnoms.append(etree.Comment(_comment_text(f" {ch.name}: not evaluable: features "
                                                     f"{', '.join(missing)} "
                                                     "unreached ")))
        n = _verbatim(ch.qif_nominal, f"characteristic {ch.name!r}")
        n.set("id", str(ids.of("characteristic", ch.source.id)))
        ref = n.find(_Q + "CharacteristicDefinitionId")
        if ref is not None:
            ref.text = str(ids.of("definition", ch.definition_id))
        fids = n.find(_Q + "FeatureNominalIds")
        if fids is not None:
            for child in list(fids):
                fids.remove(child)
            targets = [i for name in ch.features for i in noms[name]]
            fids.set("n", str(len(targets)))
            for i in targets:
                b.sub(fids, "Id", str(i))
        cnoms.append(n)
    measured = [ch for ch in carried if any(items_of.get(name) for name in ch.features)]
    if measured:
        citems = b.listed(chars, "CharacteristicItems", len(measured))
        for ch in measured:
            item = b.sub(citems, f"{ch.kind}CharacteristicItem", id=str(b.new_id()))
            b.sub(item, "Name", ch.name)
            b.ids(item, "FeatureItemIds", [i for name in ch.features for i in items_of.get(name, [])])
            b.sub(item, "CharacteristicNominalId", str(ids.of("characteristic", ch.source.id)))
