"""A QIF output of a QIF-fed program: valid against the official XSD, byte-identical on
rerun, referencing its source document, numbering new elements above the source's ids,
with decimalPlaces that follow the inch → mm conversion, and listing what it left out."""

from __future__ import annotations

from pathlib import Path

import lrplan
import pytest
from conftest import shared_path
from lrplan.exporters import dmis, qif
from lrplan.importers.step import step_cell
from lxml import etree

CELL = Path(__file__).parent / "data" / "step" / "cell.yaml"
_Q = "{http://qifstandards.org/xsd/qif3}"


@pytest.fixture(scope="module")
def ctc05() -> tuple[lrplan.Cell, lrplan.Program]:
    cell = step_cell(shared_path("data", "cad", "nist_ctc_05_asme1_ap242-e1.stp"),
                     shared_path("data", "cad", "nist_ctc_05_asme1_ap242.qif"), CELL)
    return cell, lrplan.plan(cell, time_limit_s=30)


def test_the_source_is_referenced_and_new_ids_are_above_its_ids(ctc05: tuple) -> None:  # type: ignore[type-arg]
    cell, program = ctc05
    data = qif.dumps(program)
    assert data == qif.dumps(program)  # deterministic
    schema = qif.load_schema(shared_path("qif3", "xsd"))
    root = etree.fromstring(data)
    assert schema.validate(etree.ElementTree(root)), schema.error_log.last_error
    assert not qif.check_document(root)
    src = etree.parse(str(shared_path("data", "cad", "nist_ctc_05_asme1_ap242.qif"))).getroot()
    ref = root.find(f"{_Q}ExternalQIFReferences/{_Q}ExternalQIFDocument")
    assert ref is not None and ref.findtext(f"{_Q}QPId") == src.findtext(f"{_Q}QPId")
    assert ref.findtext(f"{_Q}URI") == "nist_ctc_05_asme1_ap242.qif"
    source_ids = {int(i) for i in src.xpath("//@id")}
    kept = ({int(f.source.id) for f in cell.features if f.source.id.isdigit()}
            | {int(c.source.id) for c in cell.characteristics}
            | {int(c.definition_id) for c in cell.characteristics} | {int(d.id) for d in cell.datums}
            | {int(f.id) for f in cell.datum_frames})  # the source's own elements keep their ids
    new = {int(i) for i in root.xpath("//@id")} - kept
    assert min(new) > max(source_ids | {int(src.get("idMax"))})  # no reuse of a dropped element's id


def test_decimal_places_follow_the_converted_values(ctc05: tuple) -> None:  # type: ignore[type-arg]
    cell, _ = ctc05
    converted = [etree.fromstring(c.qif_definition) for c in cell.characteristics]
    places = {v.get("decimalPlaces") for d in converted for v in d.iter() if v.get("decimalPlaces")}
    assert places and places <= {"2"}  # 3 places of an inch: 2 of a millimetre (0.001 in = 0.0254 mm)


def test_what_is_left_out_is_listed_in_the_qif_and_the_dmis(ctc05: tuple) -> None:  # type: ignore[type-arg]
    cell, program = ctc05
    # CTC-05's six lines and its two area datum targets (C1, D1) are carried now, and with them
    # datums C and D, their frames and every characteristic on them: nothing is left out
    assert not cell.left_out
    assert sum(f.kind == "line" for f in cell.features) == 6
    assert {d.label: d.features for d in cell.datums}["C"] == ("datum target C1",)
    text = qif.dumps(program).decode()
    assert f"lrplan left out {len(cell.left_out)} item(s)" in text
    d = dmis.dumps(program)
    assert f"$$ LEFT OUT: {len(cell.left_out)} item(s)" in d
    for what, ident, _ in cell.left_out:
        assert ident.split(" ")[0].strip("'") in " ".join(d.split()).replace("$$ ", "") or what


def test_dmis_carries_every_tolerance_datum_and_actual(ctc05: tuple) -> None:  # type: ignore[type-arg]
    """T(..)=TOL/… per characteristic with a form, DATDEF of the part datums measured,
    OUTPUT/FA(..),TA(..) per feature; each other characteristic named in a comment."""
    import json
    import re

    import dmis_grammar

    cell, program = ctc05
    text = dmis.dumps(program)
    parsed = dmis_grammar.check(text)
    forms = [n for n, _ in parsed.statements]
    tols = [s for n, s in parsed.statements if n.startswith("TOL/")]
    assert tols and any(s.startswith("T(") and "=TOL/DIAM," in s for s in tols)
    said = len(re.findall(r"^\$\$ characteristic ", text, flags=re.M))
    assert said == len(cell.characteristics)  # every one carried: a TOL or a comment saying why not
    # each characteristic: its TOL, or a comment saying why DMIS cannot evaluate it
    assert len(tols) + text.count("$$ NOT EVALUABLE: datum") + text.count("$$ NO DMIS TOLERANCE FORM") \
        + text.count("$$ WARNING RUNOUT_WITHOUT_DATUM") + text.count("$$ NO TOLERANCE:") \
        == len(cell.characteristics)
    # CTC-05's three circular runouts have no datum frame in the source: a named warning, never a TOL
    bare = [ch for ch in cell.characteristics if ch.kind.endswith("Runout") and ch.datum_frame is None]
    assert len(bare) == 3 and text.count("$$ WARNING RUNOUT_WITHOUT_DATUM") == 3
    assert "OUTPUT/TA" in forms and ("DATDEF" in forms)
    measured = {fm.feature for st in program.stations for fm in st.features}
    datums = [d for d in cell.datums if len(d.features) == 1 and d.features[0] in measured]
    for d in datums:
        assert re.search(rf"^DATDEF/FA\([A-Z0-9_]+\),DAT\({d.label}\)$", text, flags=re.M), d.label
    stats = {k: json.loads(v) for k, v in program.stats}
    unreached = {u.name for u in program.unreached if u.what == "feature"}
    flagged = {x["characteristic"] for x in stats["not_evaluable"]}
    assert flagged == {ch.name for ch in cell.characteristics if unreached & set(ch.features)} | {
        ch.name for ch in bare}
    for ch in bare:
        assert any("RUNOUT_WITHOUT_DATUM" in x["reason"] for x in stats["not_evaluable"]
                   if x["characteristic"] == ch.name), ch.name
