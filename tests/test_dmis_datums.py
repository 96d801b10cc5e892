"""DMIS datums on several features (FTC-06): datum B on two opposite parallel planes (a
width: its centre plane, FEAT/PARPLN built from the two measured sides) and datum F on a
pattern of four holes (FEAT/PATERN), each DATDEFed after its last member is measured, so
every tolerance whose datum frame names B or F becomes a real T(..)=TOL/… statement."""

from __future__ import annotations

import re
from pathlib import Path

import dmis_grammar
import lrplan
import numpy as np
import pytest
from conftest import shared_path
from lrplan.exporters import dmis
from lrplan.exporters.dmis_tol import compound_datum, defined_datums, tol_statement
from lrplan.importers.step import step_cell

CELL = Path(__file__).parent / "data" / "step" / "cell.yaml"


@pytest.fixture(scope="module")
def ftc06() -> tuple[lrplan.Cell, lrplan.Program, str]:
    cell = step_cell(shared_path("data", "cad", "nist_ftc_06_asme1_ap242-e2.stp"),
                     shared_path("data", "cad", "nist_ftc_06_asme1_ap242.qif"), CELL,
                     translate_mm=(0, 0, 100))
    program = lrplan.plan(cell, time_limit_s=30)
    return cell, program, dmis.dumps(program)


def _statement(parsed: dmis_grammar.Parsed, start: str) -> tuple[int, str]:
    return next((i, s) for i, (_, s) in enumerate(parsed.statements) if s.startswith(start))


def test_compound_datums_are_constructed_and_defined(ftc06: tuple) -> None:  # type: ignore[type-arg]
    cell, program, text = ftc06
    parsed = dmis_grammar.check(text)
    datums = {d.label: d for d in program.datums}
    assert len(datums["B"].features) == 2 and len(datums["F"].features) == 4
    assert compound_datum(program, datums["B"]).form == "PARPLN"
    assert compound_datum(program, datums["F"]).form == "PATERN"
    assert {"B", "F"} <= defined_datums(program)
    # B: the width's nominal centre plane: midway between the sides, their distance apart
    _, feat = _statement(parsed, "F(DATUM_B)=FEAT/PARPLN,")
    words = feat.split(",")
    sides = [f for f in program.features if f.name in datums["B"].features]
    mid = np.mean([np.asarray(dict(f.nominal.fields)["point_mm"]) for f in sides], axis=0)  # type: ignore[union-attr]
    gap = abs(float(np.subtract(*[dict(f.nominal.fields)["point_mm"][0] for f in sides])))  # type: ignore[union-attr]
    assert words[1] == "OUTER"  # the sides' outward normals face away from each other: a tab
    assert np.allclose([float(w) for w in words[3:6]][0], mid[0], atol=1e-3)
    assert float(words[9]) == pytest.approx(gap, abs=1e-3)
    # constructed from the sides' actuals after both are measured, then made datum B
    i_const, const = _statement(parsed, "CONST/PARPLN,F(DATUM_B),BF,")
    i_def, _ = _statement(parsed, "DATDEF/FA(DATUM_B),DAT(B)")
    assert i_def == i_const + 1
    for label in re.findall(r"FA\(([A-Z0-9_]+)\)", const):
        i_meas, _ = _statement(parsed, f"MEAS/PLANE,F({label}),")
        assert i_meas < i_const
    _, pattern = _statement(parsed, "F(DATUM_F)=FEAT/PATERN,")
    i_f, _ = _statement(parsed, "DATDEF/FA(DATUM_F),DAT(F)")
    members = re.findall(r"F\(([A-Z0-9_]+)\)", pattern)[1:]
    assert len(members) == 4
    for label in members:  # each hole measured before the pattern becomes datum F
        assert any(s.startswith("MEAS/") and f",F({label})," in s and k < i_f
                   for k, (_, s) in enumerate(parsed.statements)), label


def test_every_tolerance_on_b_or_f_is_a_tol_statement(ftc06: tuple) -> None:  # type: ignore[type-arg]
    cell, program, text = ftc06
    frames = {f.id: {r.datum for r in f.datums} for f in program.datum_frames}
    unreached = {u.name for u in program.unreached if u.what == "feature"}
    on_compound = [ch for ch in program.characteristics if ch.datum_frame
                   and frames[ch.datum_frame] & {"B", "F"} and not unreached & set(ch.features)]
    assert len(on_compound) >= 8
    tols = [s for n, s in dmis_grammar.check(text).statements if n.startswith("TOL/")]
    for ch in on_compound:
        want = {d: f"DAT({d})" for d in frames[ch.datum_frame]}
        assert any(all(w in s for w in want.values()) for s in tols), ch.name
    assert "not established by the program" not in text.replace("\n$$", "") or unreached


def test_the_ftc06_outputs_validate_and_carry_lines_segments_and_targets(ftc06: tuple) -> None:  # type: ignore[type-arg]
    """The QIF (official XSD, byte-identical on rerun) and the program XML (its XSD) of a
    program with cylindrical segments, lines and line datum targets; the QIF's datums J and
    K are on their DatumTargets, each on its own feature nominal."""
    from lrplan.exporters import qif, xml
    from lxml import etree

    cell, program, text = ftc06
    data = qif.dumps(program)
    assert data == qif.dumps(program)
    schema = qif.load_schema(shared_path("qif3", "xsd"))
    root = etree.fromstring(data)
    assert schema.validate(etree.ElementTree(root)), schema.error_log.last_error
    assert not qif.check_document(root)
    q = "{http://qifstandards.org/xsd/qif3}"
    assert len(root.findall(f"{q}Features/{q}FeatureNominals/{q}CylindricalSegmentFeatureNominal")) == 18
    assert all(el.find(f"{q}Sweep/{q}DomainAngle") is not None
               for el in root.iter(f"{q}CylindricalSegmentFeatureNominal"))
    assert len(root.findall(f"{q}Features/{q}FeatureNominals/{q}LineFeatureNominal")) == 4 + 4  # + targets
    targets = {t.findtext(f"{q}DatumTargetLabel"): t for t in root.iter(f"{q}DatumTarget")}
    assert sorted(targets) == ["J1", "J2", "K1", "K2"]
    noms = {el.get("id") for el in root.iter(f"{q}*") if el.tag.endswith("FeatureNominal")}
    assert all(t.findtext(f"{q}FeatureNominalId") in noms for t in targets.values())
    by_label = {d.findtext(f"{q}DatumLabel"): d for d in root.iter(f"{q}DatumDefinition")}
    ids = {t.get("id") for t in targets.values()}
    assert {i.text for i in by_label["J"].iter(f"{q}Id")} <= ids
    x = xml.dumps(program)
    xml.schema().assertValid(etree.fromstring(x))
    assert x == xml.dumps(program)
    # J: two parallel target lines (on the two faces of a V) span the datum plane through them
    j = next(d for d in program.datums if d.label == "J")
    assert compound_datum(program, j).form == "PLANE"
    parsed = dmis_grammar.check(text)
    _, feat = _statement(parsed, "F(DATUM_J)=FEAT/PLANE,CART,")
    assert [float(w) for w in feat.split(",")[5:8]] == [0.0, 1.0, 0.0]  # facing the targets' normals
    i_const, _ = _statement(parsed, "CONST/PLANE,F(DATUM_J),BF,FA(DATUM_TARGET_J1),FA(DATUM_TARGET_J2)")
    assert parsed.statements[i_const + 1][1] == "DATDEF/FA(DATUM_J),DAT(J)"


def test_the_usd_plan_annotates_segments_lines_and_targets(ftc06: tuple, tmp_path: Path) -> None:  # type: ignore[type-arg]
    """The plan stage's feature prims carry each segment's arc, each line's start and face
    normal, and the datum targets' kind, as the cell stage does."""
    import lrplan
    from pxr import Usd

    _, program, _ = ftc06
    out = tmp_path / "plan.usda"
    lrplan.export(program, out)
    from lrplan.exporters.usd import output_paths

    root = output_paths(out)[1]  # the plan layer over the cell's stage
    stage = Usd.Stage.Open(str(root if root.exists() else out))
    arcs, starts, kinds = [], 0, []
    for prim in stage.Traverse():
        a = prim.GetAttribute("inspection:nominal:arcDeg")
        if a and a.HasAuthoredValue():
            arcs.append(a.Get())
        s = prim.GetAttribute("inspection:nominal:start")
        starts += bool(s and s.HasAuthoredValue())
        k = prim.GetAttribute("inspection:type")
        if k and k.HasAuthoredValue():
            kinds.append(k.Get())
    assert len(arcs) == 18 and all(0 < x < 360 for x in arcs)
    assert starts == 4 + 4 and kinds.count("datum_target") == 4 and kinds.count("line") == 4


def test_a_tolerance_at_mmc_keeps_its_modifier_after_the_zone(ftc06: tuple) -> None:  # type: ignore[type-arg]
    """FTC-06's positions at maximum material condition (QIF MaterialCondition MAXIMUM): the
    DMIS tolerance writes MMC after the zone, as the QIF demo does; those with NONE do not;
    and the file's statements are these."""
    cell, program, text = ftc06
    at_mmc = [ch for ch in program.characteristics if ch.tolerance.material_condition == "MAXIMUM"]
    assert len(at_mmc) >= 2 and all(ch.kind == "Position" for ch in at_mmc)
    zone = re.compile(r"T\(T\)=TOL/POS,3D,[-0-9.]+(,MMC|,LMC|,RFS)?(?:,DAT|$)")
    written = {True: 0, False: 0}
    for ch in program.characteristics:
        if ch.kind != "Position" or (stmt := tol_statement(program, ch, "T", dmis._num)) is None:
            continue
        m = zone.match(stmt)
        assert m is not None, stmt
        assert (m.group(1) == ",MMC") == (ch.tolerance.material_condition == "MAXIMUM"), (ch.name, stmt)
        written[ch.tolerance.material_condition == "MAXIMUM"] += 1
    assert written[True] >= 2 and written[False] >= 1
    in_file = [s for n, s in dmis_grammar.check(text).statements if n == "TOL/POS"]
    assert sum(bool(re.search(r"=TOL/POS,3D,[-0-9.]+,MMC", s)) for s in in_file) == written[True]


def test_what_a_modifier_cannot_carry_is_said() -> None:
    """A reciprocity requirement is written as its MMC / LMC with a note; a modifier on a form
    tolerance (DMIS's form words take none here) is a note; a plain position has none."""
    from lrplan.exporters.dmis_tol import modifier_note, zone_modifier
    from lrplan.model.requirements import Characteristic, Tolerance

    def ch(kind: str, mc: str) -> Characteristic:
        return Characteristic("C", kind, ("H1",), Tolerance(value=0.1, material_condition=mc))

    assert [zone_modifier(ch("Position", m)) for m in ("", "MAXIMUM", "LEAST", "REGARDLESS", "MAXIMUM_RPR")] \
        == ["", ",MMC", ",LMC", ",RFS", ",MMC"]
    assert modifier_note(ch("Position", "MAXIMUM")) is None and modifier_note(ch("Position", "")) is None
    assert "reciprocity" in (modifier_note(ch("Position", "LEAST_RPR")) or "")
    assert "not carried" in (modifier_note(ch("Straightness", "MAXIMUM")) or "")
