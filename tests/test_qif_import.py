"""Features from the NIST QIF 3 files, checked against the tessellated STEP parts."""

from __future__ import annotations

import re
from collections import Counter

import numpy as np
import pytest
import trimesh
from conftest import shared_path
from lrplan.errors import FormatError
from lrplan.importers import read_features
from lrplan.importers.qif import on_surface, read_report
from lrplan.importers.step import read_meshes

CASES = {  # qif → (step, expected feature kinds, skipped nominal types)
    # without the part: the first pattern of each strategy (wall hits on two levels where a beam
    # within Δ 45° reaches enough of the wall, kind "cylinder"; else the edge circle, kind "hole")
    # (opposite parallel planes: one plane feature per face)
    "nist_ctc_01_asme1_ap242.qif": ("nist_ctc_01_asme1_ap242-e1.stp", {"cylinder": 7, "plane": 2 + 4}),
    # (datum targets: CTC-05's two areas, FTC-06's four lines; lines only with the part, which
    # gives the face they lie on: the files give them no Normal)
    "nist_ctc_05_asme1_ap242.qif": ("nist_ctc_05_asme1_ap242-e1.stp",
                                    {"plane": 4 + 2, "cylinder": 6, "datum_target": 2}),
    "nist_ftc_06_asme1_ap242.qif": ("nist_ftc_06_asme1_ap242-e2.stp",
                                    {"plane": 27 + 6, "hole": 18, "cylinder": 26, "sphere": 2,
                                     "datum_target": 4}),
}


def _surface(step: str) -> trimesh.Trimesh:
    part = read_meshes(shared_path("data", "cad", step))[0]
    return trimesh.Trimesh(part.vertices_mm, part.faces, process=False)


@pytest.mark.parametrize("qif", sorted(CASES))
def test_counts_per_kind(qif: str) -> None:
    feats = read_features(shared_path("data", "cad", qif))
    assert dict(Counter(f.kind for f in feats)) == CASES[qif][1]
    assert len({f.name for f in feats}) == len(feats)
    for f in feats:
        assert np.allclose(np.linalg.norm(f.normals, axis=1), 1.0)


def test_ctc01_bores_are_measured_on_their_wall_on_the_part() -> None:
    """A beam within Δ 45° reaches ±36° of each CTC-01 bore's far wall through its opening:
    two levels of three hits there, on the tessellated part, fit a cylinder of its diameter
    (the old rim points 1 mm outside the opening fitted a circle 2 mm too large)."""
    from lrplan.model.fit import fit_cylinder

    surface = _surface("nist_ctc_01_asme1_ap242-e1.stp")
    report = read_report(shared_path("data", "cad", "nist_ctc_01_asme1_ap242.qif"), surface=surface)
    bores = [f for f in report.features if f.kind == "cylinder"]
    assert len(bores) == 7 and not report.off_surface and all(f.derived for f in bores)
    diam = []
    for h in bores:
        assert on_surface(surface, h.points_mm, h.normals).all(), h.name
        fit = fit_cylinder(h.points_mm, h.nominal.direction)
        assert abs(fit.diameter - h.nominal.diameter_mm) < 1e-6
        diam.append(round(fit.diameter, 3))
    assert 35.0 in diam  # CylinderFeatureDefinition Diameter 35 mm


def test_ctc05_inch_file_is_converted_to_mm() -> None:
    surface = _surface("nist_ctc_05_asme1_ap242-e1.stp")  # the STEP comes out in mm too
    report = read_report(shared_path("data", "cad", "nist_ctc_05_asme1_ap242.qif"), surface=surface)
    assert report.unit == "inch" and report.scale_to_mm == pytest.approx(25.4)
    cyl = np.concatenate([f.points_mm for f in report.features if f.nominal.shape == "cylinder"])
    nrm = np.concatenate([f.normals for f in report.features if f.nominal.shape == "cylinder"])
    assert on_surface(surface, cyl, nrm).all() and not report.off_surface
    lo, hi = surface.bounds
    assert np.all(cyl >= lo - 1) and np.all(cyl <= hi + 1)


def test_surface_check_moves_points_onto_the_part() -> None:
    surface = _surface("nist_ftc_06_asme1_ap242-e2.stp")
    plain = read_report(shared_path("data", "cad", "nist_ftc_06_asme1_ap242.qif"))
    checked = read_report(shared_path("data", "cad", "nist_ftc_06_asme1_ap242.qif"), surface=surface)

    def on_fraction(feats: list) -> float:  # type: ignore[type-arg]
        pts = np.concatenate([f.points_mm for f in feats])
        nrm = np.concatenate([f.normals for f in feats])
        return float(on_surface(surface, pts, nrm).mean())

    assert on_fraction(checked.features) > on_fraction(plain.features)
    # the circles whose face is not at them (3647, 3648, 3709, 3711) are measured on their wall
    assert on_fraction(checked.features) == 1.0 and not checked.off_surface
    lines = [f for f in checked.features if f.kind == "line"]
    assert len(lines) == 4 and len(checked.features) == len(plain.features) + len(lines)
    assert sorted(plain.skip_reasons) == sorted(f.source.id for f in lines)  # no face without the part
    assert all("no Normal" in why for why in plain.skip_reasons.values())
    walls = [f for f in checked.features if f.kind == "cylinder" and f.nominal.shape == "circle"]
    assert sorted(f.source.id for f in walls) == ["3647", "3648", "3709", "3711"]


def _write(tmp_path, text: str, name: str = "x.qif"):  # type: ignore[no-untyped-def]
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


QIF_HEAD = '<QIFDocument xmlns="http://qifstandards.org/xsd/qif3" versionQIF="3.0.0" idMax="9">'


def test_not_xml(tmp_path) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(FormatError, match="x.qif.*not a well-formed XML"):
        read_features(_write(tmp_path, "this is not xml"))


def test_not_qif(tmp_path) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(FormatError, match="not a QIF 3 document"):
        read_features(_write(tmp_path, "<html/>"))


def test_entity_expansion_is_refused(tmp_path) -> None:  # type: ignore[no-untyped-def]
    bomb = ('<?xml version="1.0"?><!DOCTYPE QIFDocument [<!ENTITY a "aaaaaaaaaa">'
            '<!ENTITY b "&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;">]>' + QIF_HEAD + "<QPId>&b;</QPId></QIFDocument>")
    with pytest.raises(FormatError, match="entities"):
        read_features(_write(tmp_path, bomb))


def test_missing_location_names_the_nominal(tmp_path) -> None:  # type: ignore[no-untyped-def]
    doc = (QIF_HEAD + "<Features><FeatureNominals n='1'><PointFeatureNominal id='5'>"
           "<FeatureDefinitionId>4</FeatureDefinitionId><Normal>0 0 1</Normal></PointFeatureNominal>"
           "</FeatureNominals></Features></QIFDocument>")
    with pytest.raises(FormatError, match="PointFeatureNominal id=5.*missing Location"):
        read_features(_write(tmp_path, doc))


def test_bad_numbers_name_the_element(tmp_path) -> None:  # type: ignore[no-untyped-def]
    doc = (QIF_HEAD + "<Features><FeatureNominals n='1'><PointFeatureNominal id='5'>"
           "<FeatureDefinitionId>4</FeatureDefinitionId><Location>1 2</Location><Normal>0 0 1</Normal>"
           "</PointFeatureNominal></FeatureNominals></Features></QIFDocument>")
    with pytest.raises(FormatError, match="id=5 Location.*expected 3"):
        read_features(_write(tmp_path, doc))


def test_point_nominal_in_inches(tmp_path) -> None:  # type: ignore[no-untyped-def]
    doc = (QIF_HEAD + "<FileUnits><PrimaryUnits><LinearUnit><SIUnitName>meter</SIUnitName>"
           "<UnitName>inch</UnitName><UnitConversion><Factor>0.0254</Factor></UnitConversion></LinearUnit>"
           "</PrimaryUnits></FileUnits><Features><FeatureNominals n='1'><PointFeatureNominal id='5'>"
           "<Name>P &amp; Q</Name><FeatureDefinitionId>4</FeatureDefinitionId><Location>1 2 3</Location>"
           "<Normal>0 0 2</Normal></PointFeatureNominal></FeatureNominals></Features></QIFDocument>")
    (f,) = read_features(_write(tmp_path, doc), max_incidence_deg=30.0)
    assert f.name == "P & Q" and f.kind == "surface_point" and f.max_incidence_deg == 30.0
    assert np.allclose(f.points_mm, [[25.4, 50.8, 76.2]]) and np.allclose(f.normals, [[0, 0, 1]])


# ---------------------------------------------------------------------------
# What each feature is: nominals, sources, characteristics, datums; bad input

def _circle_doc(diameter: str = "12", points: str = "", extra: str = "") -> str:
    point_list = "<PointList n='1'><WholePointSetId>90</WholePointSetId></PointList>" if points else ""
    sets = (f"<NominalPointSets n='1'><NominalPointSet id='90' n='1'><MeasurePoint id='91'><Point>{points}"
            "</Point><Normal>0 0 1</Normal></MeasurePoint></NominalPointSet></NominalPointSets>"
            if points else "")
    return (QIF_HEAD + "<Features><FeatureDefinitions n='1'><CircleFeatureDefinition id='4'>"
            f"<InternalExternal>INTERNAL</InternalExternal><Diameter>{diameter}</Diameter>"
            "</CircleFeatureDefinition></FeatureDefinitions><FeatureNominals n='1'>"
            "<CircleFeatureNominal id='5'><Name>H1</Name><FeatureDefinitionId>4</FeatureDefinitionId>"
            f"{point_list}<Location>10 20 0</Location><Normal>0 0 1</Normal></CircleFeatureNominal>"
            f"</FeatureNominals>{sets}</Features>{extra}</QIFDocument>")


def test_ctc01_nominals_sources_and_characteristics() -> None:
    path = shared_path("data", "cad", "nist_ctc_01_asme1_ap242.qif")
    r = read_report(path)
    by_id = {f.source.id: f for f in r.features}
    hole = by_id["2156"]
    assert hole.source.file == "nist_ctc_01_asme1_ap242.qif" and hole.source.format == "qif"  # not absolute
    assert hole.nominal is not None and hole.nominal.shape == "cylinder"
    assert np.allclose(hole.nominal.axis_point_mm, [-325, -175, 0]) and hole.nominal.internal  # type: ignore[union-attr]
    assert hole.nominal.diameter_mm == pytest.approx(35.0) and hole.nominal.length_mm == 100.0  # type: ignore[union-attr]
    plane = by_id["2154"]
    assert plane.nominal is not None and plane.nominal.shape == "plane"
    assert plane.nominal.extent_mm.shape == (396, 3)  # type: ignore[union-attr]
    # the 9 characteristics on supported features, the 5 others named with why
    kinds = Counter(c.kind for c in r.characteristics)
    # + the positions of two widths (opposite parallel planes)
    assert kinds == {"Diameter": 7, "Flatness": 1, "Perpendicularity": 1, "Position": 2}
    assert len(r.dropped) == 3 and all("unsupported feature" in d for d in r.dropped)
    size1 = next(c for c in r.characteristics if c.name == "Linear Size.1")
    assert size1.features == (hole.name,) and size1.target == 35.0
    assert (size1.tolerance.upper, size1.tolerance.lower, size1.tolerance.unit) == (0.0, -0.2, "mm")
    limits = next(c for c in r.characteristics if c.name == "Linear Size.7")
    assert limits.tolerance.defined_as_limit and limits.tolerance.upper == 35.2
    perp = next(c for c in r.characteristics if c.kind == "Perpendicularity")
    assert perp.tolerance.value == 1.5 and perp.datum_frame == "1459" and perp.standard == "ASME Y14.5 2009"
    assert [(d.label, d.features) for d in r.datums] == [("A", (by_id["2154"].name,)), ("B", (hole.name,)),
                                                         ("C", (by_id["2157"].name,))]
    frame = next(f for f in r.datum_frames if f.id == "1440")
    assert [(x.datum, x.precedence) for x in frame.datums] == [("A", "PRIMARY"), ("B", "SECONDARY"),
                                                               ("C", "TERTIARY")]


def test_inch_characteristics_are_carried_in_mm() -> None:
    r = read_report(shared_path("data", "cad", "nist_ftc_06_asme1_ap242.qif"))  # PMI in inches
    flat = next(c for c in r.characteristics if c.kind == "Flatness")
    assert flat.tolerance.value == pytest.approx(0.01 * 25.4) and 'linearUnit="mm"' in flat.qif_definition


def test_points_that_contradict_the_nominal_are_an_error(tmp_path) -> None:  # type: ignore[no-untyped-def]
    (f,) = read_features(_write(tmp_path, _circle_doc(points="16 20 0")))  # on the face: consistent
    assert np.allclose(f.points_mm, [[16, 20, 0]]) and f.nominal is not None
    with pytest.raises(FormatError, match="CircleFeatureNominal id=5.*3.000 mm off its circle nominal"):
        read_features(_write(tmp_path, _circle_doc(points="16 20 3")))


@pytest.mark.parametrize("diameter", ["0", "-2"])
def test_zero_or_negative_diameter_is_an_error(tmp_path, diameter: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(FormatError, match="CircleFeatureNominal id=5.*Diameter must be a positive length"):
        read_features(_write(tmp_path, _circle_doc(diameter)))


def test_characteristic_naming_a_missing_feature(tmp_path) -> None:  # type: ignore[no-untyped-def]
    chars = ("<Characteristics><FormalStandardId>1</FormalStandardId><CharacteristicDefinitions n='1'>"
             "<DiameterCharacteristicDefinition id='7'><Tolerance><MaxValue>0.1</MaxValue>"
             "<MinValue>-0.1</MinValue><DefinedAsLimit>false</DefinedAsLimit></Tolerance>"
             "</DiameterCharacteristicDefinition></CharacteristicDefinitions><CharacteristicNominals n='1'>"
             "<DiameterCharacteristicNominal id='8'>"
             "<CharacteristicDefinitionId>7</CharacteristicDefinitionId>"
             "<FeatureNominalIds n='1'><Id>{id}</Id></FeatureNominalIds><Name>D1</Name>"
             "</DiameterCharacteristicNominal></CharacteristicNominals></Characteristics>")
    r = read_report(_write(tmp_path, _circle_doc(extra=chars.format(id=5))))
    (c,) = r.characteristics
    assert c.features == ("H1",) and c.tolerance.upper == 0.1 and c.definition_id == "7"
    with pytest.raises(FormatError, match=r"characteristic 'D1' \(Diameter id=8\) names missing feature"):
        read_report(_write(tmp_path, _circle_doc(extra=chars.format(id=66))))


def test_material_conditions_are_read_from_the_definitions() -> None:
    """FTC-06's positions: MaterialCondition MAXIMUM read as such, NONE as no modifier; the
    counts are the file's (4 MAXIMUM definitions, each characteristic takes its definition's)."""
    r = read_report(shared_path("data", "cad", "nist_ftc_06_asme1_ap242.qif"))
    text = open(shared_path("data", "cad", "nist_ftc_06_asme1_ap242.qif"), encoding="utf-8").read()
    mmc_defs = set(re.findall(r'<(\w+CharacteristicDefinition) id="(\d+)">(?:(?!</\1>).)*?'
                              r"<MaterialCondition>MAXIMUM</MaterialCondition>", text, flags=re.S))
    assert len(mmc_defs) == 4
    got = {c.definition_id for c in r.characteristics if c.tolerance.material_condition == "MAXIMUM"}
    assert got and got <= {i for _, i in mmc_defs}
    assert {c.tolerance.material_condition for c in r.characteristics} == {"", "MAXIMUM"}


def test_an_unknown_material_condition_names_the_definition(tmp_path) -> None:  # type: ignore[no-untyped-def]
    chars = ("<Characteristics><FormalStandardId>1</FormalStandardId><CharacteristicDefinitions n='1'>"
             "<PositionCharacteristicDefinition id='7'><ToleranceValue>0.1</ToleranceValue>"
             "<MaterialCondition>{mc}</MaterialCondition>"
             "</PositionCharacteristicDefinition></CharacteristicDefinitions><CharacteristicNominals n='1'>"
             "<PositionCharacteristicNominal id='8'>"
             "<CharacteristicDefinitionId>7</CharacteristicDefinitionId>"
             "<FeatureNominalIds n='1'><Id>5</Id></FeatureNominalIds><Name>P1</Name>"
             "</PositionCharacteristicNominal></CharacteristicNominals></Characteristics>")
    (c,) = read_report(_write(tmp_path, _circle_doc(extra=chars.format(mc="LEAST")))).characteristics
    assert c.tolerance.material_condition == "LEAST" and c.tolerance.value == 0.1
    with pytest.raises(FormatError, match="PositionCharacteristicDefinition id=7 has MaterialCondition"):
        read_report(_write(tmp_path, _circle_doc(extra=chars.format(mc="BEST"))))
