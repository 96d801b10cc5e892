"""DMIS exporter: statement structure, labels defined before use, registration, geometry."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import lrplan.exporters as exporters
import numpy as np
import pytest
from factories import VARIANTS, renamed, sample_program
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as hs
from lrplan.errors import FormatError
from lrplan.exporters import dmis
from lrplan.program import Program

LABEL = r"[A-Z][A-Z0-9_]{0,15}"
NUM = r"-?\d+\.\d+"
NUMS = lambda k: ",".join([NUM] * k)  # noqa: E731
STATEMENTS = {
    "DMISMN": re.compile(r"^DMISMN/'[A-Za-z0-9 _.,:;()+\-=/]*',05\.2$"),
    "COMMENT": re.compile(r"^\$\$ .*$"),
    "UNITS": re.compile(r"^UNITS/MM,ANGDEC$"),
    "MODE": re.compile(r"^MODE/PROG,MAN$"),
    "ROTDEF": re.compile(rf"^RT\(TT\)=ROTDEF/{NUMS(6)}$"),
    "ROTSET": re.compile(rf"^ROTSET/RT\(TT\),{NUM}$"),
    "ROTAB": re.compile(rf"^ROTAB/RT\(TT\),ROTABS,(SHORT|CW|CCW),{NUM}$"),
    "FEAT_SPHERE": re.compile(rf"^F\(({LABEL})\)=FEAT/SPHERE,OUTER,CART,{NUMS(4)}$"),
    "FEAT_POINT": re.compile(rf"^F\(({LABEL})\)=FEAT/POINT,CART,{NUMS(6)}$"),
    "FEAT_PLANE": re.compile(rf"^F\(({LABEL})\)=FEAT/PLANE,CART,{NUMS(6)}$"),
    "TEXT": re.compile(r"^TEXT/OPER,'[A-Za-z0-9 _.,:;()+\-=/]*'$"),
    "RECALL": re.compile(r"^RECALL/D\(MCS\)$"),
    "MEAS": re.compile(rf"^MEAS/(SPHERE|POINT),F\(({LABEL})\),(\d+)$"),
    "PTMEAS": re.compile(rf"^PTMEAS/CART,{NUMS(6)}$"),
    "ENDMES": re.compile(r"^ENDMES$"),
    "CONST": re.compile(rf"^CONST/PLANE,F\(({LABEL})\),BF,((FA\({LABEL}\),)*FA\({LABEL}\))$"),
    "LOCATE": re.compile(rf"^D\((ST\d+)\)=LOCATE/((FA\({LABEL}\),)*FA\({LABEL}\))$"),
    "SAVE": re.compile(r"^SAVE/D\((ST\d+)\)$"),
    "OUTPUT": re.compile(rf"^OUTPUT/FA\(({LABEL})\)$"),
    "ENDFIL": re.compile(r"^ENDFIL$"),
}
FA = re.compile(rf"FA\(({LABEL})\)")


def classify(line: str) -> tuple[str, re.Match[str]]:
    for kind, rx in STATEMENTS.items():
        m = rx.match(line)
        if m:
            return kind, m
    raise AssertionError(f"not a known DMIS statement: {line!r}")


def check_structure(lines: list[str]) -> dict[str, Any]:
    """Known statements only, DMISMN first, ENDFIL last, MEAS…ENDMES balanced, labels defined before use."""
    assert lines[0].startswith("DMISMN/") and lines[-1] == "ENDFIL"
    assert sum(1 for x in lines if x.startswith("DMISMN/")) == 1 and lines.count("ENDFIL") == 1
    defined: dict[str, str] = {}
    open_meas: tuple[str, int, int] | None = None  # label, declared points, counted
    measured: list[str] = []
    locates: list[list[str]] = []
    for line in lines:
        kind, m = classify(line)
        if open_meas is not None:
            assert kind in ("PTMEAS", "ENDMES", "COMMENT"), f"{line!r} inside MEAS"
        if kind.startswith("FEAT_"):
            assert m.group(1) not in defined, f"label {m.group(1)} defined twice"
            defined[m.group(1)] = kind
        elif kind == "MEAS":
            assert m.group(2) in defined, f"MEAS of undefined {m.group(2)}"
            assert defined[m.group(2)] == f"FEAT_{m.group(1)}"
            open_meas = (m.group(2), int(m.group(3)), 0)
            measured.append(m.group(2))
        elif kind == "PTMEAS":
            assert open_meas is not None, "PTMEAS outside MEAS"
            open_meas = (open_meas[0], open_meas[1], open_meas[2] + 1)
        elif kind == "ENDMES":
            assert open_meas is not None, "ENDMES without MEAS"
            assert open_meas[1] == open_meas[2], f"MEAS {open_meas[0]} declares {open_meas[1]} points"
            open_meas = None
        elif kind in ("CONST", "LOCATE", "OUTPUT"):
            used = FA.findall(line)
            for lab in used:
                assert lab in defined and lab in measured, f"{kind} uses {lab} before FEAT/MEAS"
            if kind == "CONST":
                assert m.group(1) in defined and defined[m.group(1)] == "FEAT_PLANE"
            if kind == "LOCATE":
                locates.append(used)
    assert open_meas is None
    return {"defined": defined, "measured": measured, "locates": locates}


def _labels(lines: list[str]) -> dict[str, str]:
    out = {}
    for line in lines:
        m = re.match(rf"^\$\$ LABEL F\(({LABEL})\) = (sphere|feature) (\"(?:[^\"\\]|\\.)*\")", line)
        if m:
            out[m.group(1)] = json.loads(m.group(3))
    return out


def _write(program: Program, path: Path) -> list[str]:
    exporters.write(program, path)
    raw = path.read_bytes()
    raw.decode("ascii")  # the whole file is ASCII
    return raw.decode("ascii").splitlines()


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_structure_and_labels(tmp_path: Path, variant: str) -> None:
    p = sample_program(**VARIANTS[variant])
    lines = _write(p, tmp_path / f"prog {variant}.dmi")
    info = check_structure(lines)
    labels = _labels(lines)
    # every sphere and every feature point has a label, mapped back to its name by the comment
    n_points = sum(len(f.points_mm) for f in p.features)
    assert len(labels) == len(p.spheres) + n_points
    assert set(labels.values()) == {s.name for s in p.spheres} | {f.name for f in p.features}
    assert set(labels) <= set(info["defined"])
    assert all(len(lab) <= 16 for lab in info["defined"])
    n_meas = sum(len(st.spheres) + sum(len(fm.beams) for fm in st.features) for st in p.stations)
    assert len(info["measured"]) == n_meas
    assert sum(1 for x in lines if x.startswith("OUTPUT/")) == sum(
        len(fm.beams) for st in p.stations for fm in st.features)
    if not p.stations:
        assert not info["measured"]
    for u in p.unreached:
        assert any(x.startswith(f"$$ UNREACHED {u.what.upper()} {json.dumps(u.name)}") for x in lines)


def test_stations_moves_and_registration(tmp_path: Path) -> None:
    p = sample_program(4, 8)
    lines = _write(p, tmp_path / "p.dmi")
    info = check_structure(lines)
    labels = _labels(lines)
    rotabs = [float(x.rsplit(",", 1)[1]) for x in lines if x.startswith("ROTAB/")]
    assert rotabs[:-1] == pytest.approx([st.theta_deg for st in p.stations], abs=1e-6)
    assert rotabs[-1] == p.cell.home_theta_deg  # back home
    tracks = [float(x.split(",")[1]) for x in lines if x.startswith("$$ LRPLAN TRACK/ZABS,")]
    assert tracks[:-1] == pytest.approx([st.z_mm for st in p.stations], abs=1e-6)
    assert len(info["locates"]) == p.n_stations
    for st, used in zip(p.stations, info["locates"], strict=True):
        names = [labels[lab] for lab in used]
        if st.index == 1:
            assert names == [sm.sphere for sm in st.spheres]
        else:
            assert names == list(st.common_spheres) and len(names) >= p.cell.n_s


def test_sphere_probe_points_lie_on_the_visible_cap(tmp_path: Path) -> None:
    p = sample_program()
    lines = _write(p, tmp_path / "g.dmi")
    radius = {s.name: s.radius_mm for s in p.spheres}
    labels = _labels(lines)
    st_iter = iter(p.stations)
    st = None
    current: list[np.ndarray] = []
    label = ""
    for line in lines:
        if line.startswith("$$ STATION"):
            st = next(st_iter)
        elif line.startswith("MEAS/SPHERE"):
            label, current = re.findall(r"F\((\w+)\)", line)[0], []
        elif line.startswith("PTMEAS") and label:
            current.append(np.array([float(v) for v in line.split(",")[1:]]))
        elif line == "ENDMES" and label:
            assert st is not None
            sm = next(s for s in st.spheres if s.sphere == labels[label])
            centre, source = np.array(sm.beam.target_mm), np.array(st.source_mm)
            towards = (source - centre) / np.linalg.norm(source - centre)
            for row in current:
                pt, n = row[:3], row[3:]
                assert np.linalg.norm(pt - centre) == pytest.approx(radius[sm.sphere], abs=1e-5)
                assert np.linalg.norm(n) == pytest.approx(1.0, abs=1e-8)
                assert float(n @ towards) >= np.cos(np.radians(45.0)) - 1e-6  # faces the sensor
            label = ""


def test_label_sanitizing() -> None:
    alloc = dmis.LabelAllocator()
    names = ["a-b", "a_b", "A B", "Bohrung_ä", "3rd hole", "", "a" * 40, "a" * 40 + "x", "孔"]
    labels = [alloc.allocate(n, "P") for n in names]
    assert len(set(labels)) == len(labels)
    for lab in labels:
        assert re.fullmatch(LABEL, lab), lab
    assert labels[0] == "A_B" and labels[3] == "BOHRUNG_A" and labels[4] == "P_3RD_HOLE"
    assert labels[5] == "P" and labels[8].startswith("P")
    assert len(labels[6]) == 16 and len(labels[7]) == 16


def test_colliding_names_get_unique_labels(tmp_path: Path) -> None:
    import dataclasses

    p = sample_program(2, 3)
    f = p.features
    renamed = (dataclasses.replace(f[0], name="x y"), dataclasses.replace(f[1], name="x-y"),
               dataclasses.replace(f[2], name="X_Y"))
    mapping = {old.name: new.name for old, new in zip(f, renamed, strict=True)}
    stations = tuple(
        dataclasses.replace(st, features=tuple(dataclasses.replace(fm, feature=mapping[fm.feature])
                                               for fm in st.features))
        for st in p.stations)
    q = dataclasses.replace(p, features=renamed, stations=stations)
    lines = _write(q, tmp_path / "c.dmi")
    check_structure(lines)
    assert set(_labels(lines).values()) >= {"x y", "x-y", "X_Y"}


def test_empty_program(tmp_path: Path) -> None:
    lines = _write(sample_program(empty=True), tmp_path / "e.dmi")
    info = check_structure(lines)
    assert not info["measured"] and not any(x.startswith("ROTAB") for x in lines)


def test_undefined_reference_is_an_error() -> None:
    import dataclasses

    p = sample_program()
    st = p.stations[0]
    fm = dataclasses.replace(st.features[0], feature="NOPE")
    bad = dataclasses.replace(p, stations=(dataclasses.replace(st, features=(fm,)), *p.stations[1:]))
    with pytest.raises(FormatError, match="undefined feature 'NOPE'"):
        dmis.dumps(bad)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(feature_names=hs.lists(hs.text(alphabet=hs.characters(blacklist_categories=("Cs",)), min_size=1,
                                      max_size=30), min_size=6, max_size=6, unique=True))
def test_any_names_give_valid_labels(tmp_path: Path, feature_names: list[str]) -> None:
    p = renamed(sample_program(3, 6, partial=True), feature_names)
    lines = _write(p, tmp_path / "prop.dmi")
    info = check_structure(lines)
    labels = _labels(lines)
    assert set(labels.values()) == set(feature_names) | {s.name for s in p.spheres}
    assert len(info["defined"]) == len(set(info["defined"]))
