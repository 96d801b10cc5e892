"""What each feature is, kept from import to every export, on the NIST parts; reproducible outputs.

- CTC-01: STEP + QIF → USD stage → full plan → QIF (valid, circle/cylinder/plane nominals with the
  input's ids, the input's characteristics) and DMIS (parses against tests/dmis_grammar.py).
- Every NIST part with a QIF: QIF → features and characteristics → QIF out (a program
  without stations: the exporters' view of the features), every supported feature and
  characteristic of the input present with its id and nominal, the others named.
- Two ``lrplan demo`` runs write byte-identical QIF, DMIS, XML and JSON.
"""

from __future__ import annotations

import math
from pathlib import Path

import dmis_grammar
import numpy as np
import pytest
from conftest import shared_path
from lrplan.assembly.program import Program, cell_info, nominal_features
from lrplan.exporters import qif
from lrplan.model.cell import Cell, MeshPart, validate_cell
from lxml import etree

Q = "http://qifstandards.org/xsd/qif3"
NS = {"q": Q}
CELL = Path(__file__).parent / "data" / "step" / "cell.yaml"
SUPPORTED = {"PointFeatureNominal": "PointFeatureNominal", "CircleFeatureNominal": "CircleFeatureNominal",
             "CylinderFeatureNominal": "CylinderFeatureNominal",
             "CylindricalSegmentFeatureNominal": "CylindricalSegmentFeatureNominal",
             "LineFeatureNominal": "LineFeatureNominal",
             "PlaneFeatureNominal": "PlaneFeatureNominal", "SphereFeatureNominal": "SphereFeatureNominal",
             "ElongatedCircleFeatureNominal": "ElongatedCircleFeatureNominal",
             "EdgePointFeatureNominal": "EdgePointFeatureNominal"}
#: read only with the part (a QIF line gives no Normal: the part's face along it is its face)
WITH_THE_PART = ("LineFeatureNominal",)
PARTS = ("nist_ctc_01_asme1_ap242", "nist_ctc_05_asme1_ap242", "nist_ftc_06_asme1_ap242")


@pytest.fixture(scope="module")
def qif_schema() -> etree.XMLSchema:
    return qif.load_schema(shared_path("qif3", "xsd"))


def _local(el: etree._Element) -> str:
    return etree.QName(el).localname


def _location(el: etree._Element) -> np.ndarray:
    text = el.findtext("q:Location", namespaces=NS) or el.findtext("q:Axis/q:AxisPoint", namespaces=NS) \
        or el.findtext("q:CenterLine/q:StartPoint", namespaces=NS)
    return np.array([float(x) for x in (text or "").split()])


def _check_against_input(source: Path, out: etree._Element, dropped: list[str], offset: np.ndarray,
                         scale: float = 1.0, skipped: frozenset[str] = frozenset()) -> dict[str, int]:
    """Every supported input feature nominal and every characteristic appears in ``out``
    with its id, type and nominal location (+ the placement ``offset``); the others are
    skipped (features) or named in ``dropped`` (characteristics)."""
    src = etree.parse(str(source)).getroot()
    ids = {el.get("id"): el for el in out.iter() if isinstance(el.tag, str) and el.get("id")}
    found = {"features": 0, "characteristics": 0}
    for nom in src.iterfind("q:Features/q:FeatureNominals/*", NS):
        tag = _local(nom)
        if tag not in SUPPORTED:
            assert _local(ids[nom.get("id")]) != tag if nom.get("id") in ids else True
            continue
        if tag in WITH_THE_PART and nom.get("id") in skipped:  # read without the part: left out, said so
            continue
        el = ids[nom.get("id")]
        assert _local(el) == SUPPORTED[tag]
        assert np.allclose(_location(el), _location(nom) * scale + offset, atol=1e-3)
        found["features"] += 1
    for cn in src.iterfind("q:Characteristics/q:CharacteristicNominals/*", NS):
        cid = cn.get("id")
        if cid in ids:
            assert _local(ids[cid]) == _local(cn)
            assert ids[cid].findtext("q:Name", namespaces=NS) == cn.findtext("q:Name", namespaces=NS)
            found["characteristics"] += 1
        else:
            assert any(f"id={cid})" in d for d in dropped), f"characteristic {cid} silently dropped"
    return found


def _without_stations(cell: Cell) -> Program:
    """The program an exporter sees for a cell before planning: features, spheres, no stations."""
    from lrplan.assembly.program import NominalSphere

    return Program(cell=cell_info(cell), features=nominal_features(cell),
                   spheres=tuple(NominalSphere(s.name, tuple(s.center_mm), s.radius_mm)  # type: ignore[arg-type]
                                 for s in cell.spheres),
                   stations=(), unreached=(), status="empty", method="none", station_lower_bound=0,
                   stations_proven=False, sequence_proven=False, travel_s=0.0, travel_lower_bound_s=0.0,
                   calibration_s=0.0, measuring_s=0.0, cycle_s=0.0, quality=0.0,
                   characteristics=tuple(cell.characteristics), datums=tuple(cell.datums),
                   datum_frames=tuple(cell.datum_frames))


def test_ctc01_plan_exports_nominals_and_characteristics(tmp_path: Path, qif_schema: etree.XMLSchema) -> None:
    import lrplan
    from lrplan.app.pipeline import import_step
    from lrplan.importers.usd import read_cell

    step, source = shared_path("data", "cad", "nist_ctc_01_asme1_ap242-e1.stp"), \
        shared_path("data", "cad", "nist_ctc_01_asme1_ap242.qif")
    from lrplan.importers.qif import read_report

    # the CLI's path: import-step writes a USD stage (nominals, sources, characteristics), plan reads it
    cell = read_cell(import_step(step, source, CELL, tmp_path / "ctc01 cell.usda", translate_mm=(0, 0, 100)))
    assert len(cell.characteristics) == 11 and len(cell.datums) == 3 and len(cell.datum_frames) == 2
    dropped = read_report(source).dropped
    assert {f.nominal.shape for f in cell.features if f.nominal} == {"cylinder", "plane", "line"}
    program = lrplan.plan(cell, time_limit_s=60)
    assert program.stations_proven and not lrplan.assembly.program.check_program(program)
    lrplan.export(program, tmp_path / "ctc01.qif")
    lrplan.export(program, tmp_path / "ctc01.dmi")
    doc = etree.parse(str(tmp_path / "ctc01.qif"))
    assert qif_schema.validate(doc), list(qif_schema.error_log)[:3]
    root = doc.getroot()
    assert qif.check_document(root) == []
    found = _check_against_input(source, root, dropped, np.array([0.0, 0.0, 100.0]))
    # 7 cylinders + 2 planes (+ the 4 faces of two opposite-plane pairs); 11 characteristics
    assert found == {"features": 9 + 2, "characteristics": 11}  # + its 2 lines
    kinds = {_local(el) for el in root.iterfind(".//q:CharacteristicNominals/*", NS)}
    assert kinds == {"DiameterCharacteristicNominal", "FlatnessCharacteristicNominal",
                     "PerpendicularityCharacteristicNominal", "PositionCharacteristicNominal"}
    # a characteristic item per characteristic of a measured feature, on that feature's item
    measured = {fm.feature for st in program.stations for fm in st.features}
    items = root.findall(".//q:CharacteristicItems/*", NS)
    assert len(items) == sum(1 for ch in program.characteristics if set(ch.features) & measured)
    drf = root.find(".//q:DatumReferenceFrame[@id='1440']", NS)
    labels = [root.find(f".//q:DatumDefinition[@id='{i.text}']", NS).findtext("q:DatumLabel", namespaces=NS)
              for i in drf.iterfind(".//q:DatumDefinitionId", NS)]
    assert labels == ["A", "B", "C"]
    parsed = dmis_grammar.check((tmp_path / "ctc01.dmi").read_text(encoding="ascii"))
    forms = [n for n, _ in parsed.statements]
    # seven bores: on their wall (FEAT/CYLNDR) or, where no configuration sees a wall pattern,
    # as their edge circle (FEAT/CIRCLE, the lesser way, said so in a comment)
    lesser = (tmp_path / "ctc01.dmi").read_text(encoding="ascii").count("MEASURED AS ITS EDGE CIRCLE")
    assert forms.count("FEAT/CYLNDR") + forms.count("FEAT/CIRCLE") == 7 and forms.count("FEAT/PLANE") == 2 + 4
    assert forms.count("FEAT/CIRCLE") == lesser


@pytest.mark.parametrize("part", PARTS)
def test_every_nist_qif_round_trips(tmp_path: Path, part: str, qif_schema: etree.XMLSchema,
                                    caplog: pytest.LogCaptureFixture) -> None:
    from lrplan import importers
    from lrplan.importers import qif as qif_in

    source = shared_path("data", "cad", f"{part}.qif")
    report = qif_in.read_report(source)
    cell = importers.read_cell(CELL, validate=False)
    floor = np.array([[0, 0, -500.0], [1, 0, -500], [0, 1, -500]])
    cell.meshes = [MeshPart("floor", floor, np.array([[0, 1, 2]]))]
    cell.features, cell.characteristics = report.features, report.characteristics
    cell.datums, cell.datum_frames = report.datums, report.datum_frames
    validate_cell(cell)
    data = qif.dumps(_without_stations(cell))
    root = etree.fromstring(data)
    assert qif_schema.validate(etree.ElementTree(root)), list(qif_schema.error_log)[:3]
    found = _check_against_input(source, root, report.dropped, np.zeros(3), report.scale_to_mm,
                                 frozenset(report.skipped_ids))
    faces = [f for f in report.features if f.name.endswith((" side 1", " side 2"))]  # opposite planes' faces
    targets = [f for f in report.features if f.kind == "datum_target"]  # DatumTargets, not feature nominals
    assert found == {"features": len(report.features) - len(faces) - len(targets),
                     "characteristics": len(report.characteristics)}
    # cones, tori and lines are skipped with the warning
    for tag in ("ConeFeatureNominal", "ToroidalSegmentFeatureNominal", "LineFeatureNominal"):
        if report.skipped.get(tag):
            assert any(tag in r.getMessage() and "skipped" in r.getMessage() for r in caplog.records)


def test_two_demo_runs_write_identical_files(tmp_path: Path, qif_schema: etree.XMLSchema) -> None:
    from lrplan.app.cli import main

    outputs = ("program.qif", "program.dmi", "program.lrp.xml", "program.json")
    for run in ("a", "b"):
        assert main(["demo", "-q", "-o", str(tmp_path / run)]) == 0
    for name in outputs:
        a, b = (tmp_path / "a" / name).read_bytes(), (tmp_path / "b" / name).read_bytes()
        assert a == b, f"{name} differs between two demo runs"
        assert b"/tmp" not in a and str(tmp_path).encode() not in a  # no absolute paths
    dmis_grammar.check((tmp_path / "a" / "program.dmi").read_text(encoding="ascii"))
    assert qif_schema.validate(etree.parse(str(tmp_path / "a" / "program.qif")))
    assert not math.isnan(float(etree.parse(str(tmp_path / "a" / "program.lrp.xml")).getroot()
                                .find("{urn:lrplan:program:1}Totals").get("cycle")))
