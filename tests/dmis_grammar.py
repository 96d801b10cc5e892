"""A written grammar of the DMIS subset lrplan emits, and a checker that parses every statement.

Each statement form names the public DMIS 5.x source it follows. The DMIS standard itself
(ANSI/DMIS 105, CAM-I 105.0-2004 "DMIS 05.0", DMIS 5.2/5.3 by the DMSC) is sold; the
forms below are those shown in public listings and tutorials, collected in
``shared/FORMATS.md`` §2 (sources: cmmts.com "getting started" and "datums";
mbccmm.com/cmmq "DMIS corner" and "Today I Learned" pages; cmm-quarterly "DMIS Probe
Command Set"; RationalDMIS listings on blog.csdn.net; PTC Creo "Supported DMIS
Commands"). Forms FORMATS.md marks *unverified* are marked so here too.

The checker joins "$"-continued lines into statements, then fails on: a line over 80
characters or not ASCII, a statement no form matches, a label used before it is defined,
MEAS without ENDMES, DMISMN not first or ENDFIL not last.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

LABEL = r"[A-Z][A-Z0-9_]{0,15}"
NUM = r"-?\d+(?:\.\d+)?"
TEXT = r"'[A-Za-z0-9 _.,:;()+\-=/]*'"
VERSION = r"05\.\d"


def nums(k: int) -> str:
    return ",".join([NUM] * k)


@dataclass(frozen=True)
class Form:
    name: str
    pattern: re.Pattern[str]
    source: str
    defines: str = ""  # the label kind this form defines ("F", "S", "D", "RT", "DAT")


def _f(name: str, rx: str, source: str, defines: str = "") -> Form:
    return Form(name, re.compile("^" + rx + "$"), source, defines)


CMMTS = "cmmts.com/getting-started (FORMATS.md §2)"
MBC_FEAT = "mbccmm.com/cmmq 'Today I Learned - DMIS FEAT' (FORMATS.md §2)"
MBC_SLOT = "mbccmm.com/cmmq 'Today I Learned about the DMIS Slot command' (FEAT/CPARLN)"
MBC_DATUMS = "mbccmm.com/cmmq DMIS corner 'datums-creating-coordinate-systems'; cmmts.com/datums"
PROBE = "cmm-quarterly 'DMIS Probe Command Set' (FORMATS.md §2)"
LISTINGS = "public RationalDMIS/VisualDMIS listings (FORMATS.md §2 'Further public facts')"
UNVERIFIED = "DMIS 5.x as recalled in FORMATS.md §2, marked unverified there"
QIF_DEMO = ("qif-community bindings/Python/demoQIFin.py (the QIF consortium's public QIF->DMIS demo: "
            "T(..)=TOL/DIAM,lo,hi; TOL/FLAT,zone; TOL/POS,3D,zone,MMC,DAT(A),DAT(B),MMC; "
            "DATDEF/FA(..),DAT(..); "
            "OUTPUT/FA(..),TA(..))")
UNVERIFIED_TOL = "DMIS 5.x tolerance words as recalled (docs/formats.md, DMIS tolerances: unverified)"
DATUMS = r"(?:,DAT\([A-Z][A-Z0-9_]{0,15}\)(?:,(?:MMC|LMC|RFS))?)*"
#: the tolerance's own material condition, after its zone (the QIF demo's TOL/POS and TOL/PERP)
ZONE_MODIFIER = r"(?:,(?:MMC|LMC|RFS))?"
#: a best-fit construction from measured features: a public DMIS generator writes
#: F(PLN)=FEAT/PLANE,… then CONST/PLANE,F(PLN),BF,FA(a),FA(b),… (search corpus, a DMIS
#: "module plane" template); Creo's "Supported DMIS Commands" list CONST with BF (FORMATS.md §2)
CONST_BF = ("public DMIS generator listing 'CONST/PLANE,F(PLN),BF,FA(..),FA(..)' after its "
            "'F(PLN)=FEAT/PLANE' nominal; Creo 'Supported DMIS Commands' (CONST … BF, FORMATS.md §2)")
MIDPT = "cmm-quarterly 'POINT - Mid Point': F(PT5)=FEAT/POINT,… then CONST/POINT,F(PT5),MIDPT,FA(PT3),FA(PT4)"
UNVERIFIED_DATUM = ("DMIS 5.x compound features as recalled (FEAT/PARPLN, a width; FEAT/COMPOUND,AXIAL, "
                    "a common axis; FEAT/PATERN, a pattern): the same words a public DMIS 5 parser's "
                    "tests in the search corpus accept; unverified against the standard (docs/formats.md)")

UNVERIFIED_LINE = ("DMIS 5.x bounded line as recalled: F(..)=FEAT/LINE,BND,CART,x1,y1,z1,x2,y2,z2,i,j,k (its "
                   "ends and the normal of the plane it lies in; PTMEAS and MEAS/LINE as for the other "
                   "features, CMMTS); unverified against the standard (docs/formats.md)")

FORMS: tuple[Form, ...] = (
    _f("DMISMN", rf"DMISMN/{TEXT},{VERSION}", CMMTS),
    _f("FILNAM", rf"FILNAM/{TEXT},{VERSION}", LISTINGS),
    _f("UNITS", r"UNITS/MM,ANGDEC", CMMTS),
    _f("MODE", r"MODE/PROG,MAN", CMMTS),
    _f("SNSDEF", rf"S\(({LABEL})\)=SNSDEF/PROBE,FIXED,CART,{nums(7)}", PROBE, "S"),
    _f("SNSLCT", rf"SNSLCT/S\(({LABEL})\)", PROBE),
    _f("ROTDEF", rf"RT\(({LABEL})\)=ROTDEF/{nums(6)}", UNVERIFIED, "RT"),
    _f("ROTSET", rf"ROTSET/RT\(({LABEL})\),{NUM}", UNVERIFIED),
    _f("ROTAB", rf"ROTAB/RT\(({LABEL})\),ROTABS,(?:SHORT|CW|CCW),{NUM}", UNVERIFIED),
    _f("FEAT/POINT", rf"F\(({LABEL})\)=FEAT/POINT,CART,{nums(6)}", CMMTS + "; " + MBC_FEAT, "F"),
    _f("FEAT/PLANE", rf"F\(({LABEL})\)=FEAT/PLANE,CART,{nums(6)}", MBC_FEAT, "F"),
    _f("FEAT/CIRCLE", rf"F\(({LABEL})\)=FEAT/CIRCLE,(?:INNER|OUTER),CART,{nums(7)}", LISTINGS, "F"),
    _f("FEAT/CYLNDR", rf"F\(({LABEL})\)=FEAT/CYLNDR,(?:INNER|OUTER),CART,{nums(7)}(?:,{NUM})?", LISTINGS,
       "F"),
    _f("FEAT/SPHERE", rf"F\(({LABEL})\)=FEAT/SPHERE,(?:INNER|OUTER),CART,{nums(4)}", CMMTS, "F"),
    _f("FEAT/CPARLN", rf"F\(({LABEL})\)=FEAT/CPARLN,(?:INNER|OUTER),(?:ROUND|FLAT),CART,{nums(11)}",
       MBC_SLOT, "F"),
    _f("FEAT/PARPLN", rf"F\(({LABEL})\)=FEAT/PARPLN,(?:INNER|OUTER),CART,{nums(7)}", UNVERIFIED_DATUM, "F"),
    _f("FEAT/COMPOUND", rf"F\(({LABEL})\)=FEAT/COMPOUND,AXIAL(?:,F\({LABEL}\)){{2,}}", UNVERIFIED_DATUM, "F"),
    _f("FEAT/PATERN", rf"F\(({LABEL})\)=FEAT/PATERN(?:,F\({LABEL}\)){{2,}}", UNVERIFIED_DATUM, "F"),
    _f("CONST/PLANE", rf"CONST/PLANE,F\(({LABEL})\),BF(?:,FA\({LABEL}\)){{2,}}", CONST_BF),
    _f("CONST/PARPLN", rf"CONST/PARPLN,F\(({LABEL})\),BF,FA\({LABEL}\),FA\({LABEL}\)",
       CONST_BF + "; " + MIDPT + " (the two-feature form); " + UNVERIFIED_DATUM),
    _f("FEAT/LINE", rf"F\(({LABEL})\)=FEAT/LINE,BND,CART,{nums(9)}", UNVERIFIED_LINE, "F"),
    _f("MEAS", rf"MEAS/(?:POINT|PLANE|CIRCLE|CYLNDR|SPHERE|CPARLN|LINE),F\(({LABEL})\),\d+", CMMTS),
    _f("PTMEAS", rf"PTMEAS/CART,{nums(6)}", CMMTS),
    _f("ENDMES", r"ENDMES", CMMTS),
    _f("TEXT", rf"TEXT/OPER,{TEXT}", CMMTS),
    _f("RECALL", rf"RECALL/D\(({LABEL})\)", CMMTS),
    _f("DATDEF", rf"DATDEF/FA\(({LABEL})\),DAT\(({LABEL})\)", MBC_DATUMS, "DAT"),
    _f("EQUATE", rf"EQUATE/DA\(({LABEL})\),DA\(({LABEL})\)", "DMIS 5.2 text on re-positioned parts "
       "(FORMATS.md §2 'Further public facts')"),
    _f("LOCATE", rf"D\(({LABEL})\)=LOCATE/FA\({LABEL}\)(?:,FA\({LABEL}\))*", UNVERIFIED, "D"),
    _f("SAVE", rf"SAVE/D\(({LABEL})\)", CMMTS),
    _f("OUTPUT", rf"OUTPUT/FA\(({LABEL})\)", CMMTS),
    _f("OUTPUT/TA", rf"OUTPUT/FA\(({LABEL})\)(?:,TA\({LABEL}\))+", QIF_DEMO),
    _f("TOL/DIAM", rf"T\(({LABEL})\)=TOL/DIAM,{nums(2)}", QIF_DEMO, "T"),
    _f("TOL/FLAT", rf"T\(({LABEL})\)=TOL/FLAT,{NUM}", QIF_DEMO, "T"),
    _f("TOL/POS", rf"T\(({LABEL})\)=TOL/POS,3D,{NUM}{ZONE_MODIFIER}{DATUMS}", QIF_DEMO, "T"),
    _f("TOL/PERP", rf"T\(({LABEL})\)=TOL/PERP,{NUM}{ZONE_MODIFIER}{DATUMS}", QIF_DEMO, "T"),
    _f("TOL/size", rf"T\(({LABEL})\)=TOL/(?:RAD|WIDTH),{nums(2)}", UNVERIFIED_TOL, "T"),
    _f("TOL/form", rf"T\(({LABEL})\)=TOL/(?:STRGHT|CIRLTY|CYLCTY),{NUM}", UNVERIFIED_TOL, "T"),
    _f("TOL/orientation", rf"T\(({LABEL})\)=TOL/(?:PARLEL|ANGLR|CRNOUT|TRNOUT|CONCEN|COAXL|SYM),"
       rf"{NUM}{ZONE_MODIFIER}{DATUMS}", UNVERIFIED_TOL, "T"),
    _f("TOL/profile", rf"T\(({LABEL})\)=TOL/(?:PROFS|PROFL),{nums(2)}{DATUMS}", UNVERIFIED_TOL, "T"),
    _f("ENDFIL", r"ENDFIL", CMMTS),
)
REFERENCE = re.compile(rf"\b(F|FA|S|D|RT|DAT|DA|T|TA)\(({LABEL})\)")
#: a tolerance names its datums by label: DMIS resolves them when the tolerance is evaluated
#: (the QIF demo defines T before its DATDEF), so a DAT in a TOL may come before its DATDEF
FORWARD = {"DAT"}
PREDEFINED = {("D", "MCS")}  # the machine coordinate system


@dataclass
class Parsed:
    statements: list[tuple[str, str]]  # (form name, statement text), comments left out
    defined: dict[tuple[str, str], int]  # (kind, label) → statement index


def statements(lines: list[str]) -> list[str]:
    """Join "$"-continued lines (a line ending in "$" but not a "$$" comment)."""
    out: list[str] = []
    pending = ""
    for line in lines:
        if pending or not line.startswith("$$"):
            if line.endswith("$") and not line.startswith("$$"):
                pending += line[:-1]
                continue
            out.append(pending + line)
            pending = ""
        else:
            out.append(line)
    assert not pending, "the last statement is continued with '$' but never ends"
    return out


def check(text: str) -> Parsed:
    """Parse every statement; raise AssertionError naming the first thing that is wrong."""
    assert text.endswith("\n")
    lines = text[:-1].split("\n")
    for i, line in enumerate(lines, start=1):
        assert len(line) <= 80, f"line {i} has {len(line)} characters: {line!r}"
        assert line.isascii(), f"line {i} is not ASCII: {line!r}"
    parsed = Parsed([], {})
    in_meas = False
    datdef = re.compile(rf"^DATDEF/FA\({LABEL}\),DAT\(({LABEL})\)$")
    datums = {m.group(1) for st in statements(lines) for m in [datdef.match(st)] if m}
    for stmt in statements(lines):
        if stmt.startswith("$$"):
            continue
        form = next((f for f in FORMS if f.pattern.match(stmt)), None)
        assert form is not None, f"unknown statement: {stmt!r}"
        index = len(parsed.statements)
        defined_here = _defined(form, stmt)
        for kind, label in REFERENCE.findall(stmt):
            key = ("F" if kind == "FA" else "DAT" if kind == "DA" else "T" if kind == "TA" else kind, label)
            if key in defined_here or key in PREDEFINED:
                continue
            if form.name.startswith("TOL/") and key[0] in FORWARD:
                assert label in datums, f"datum DAT({label}) of a tolerance is never defined: {stmt!r}"
                continue
            assert key in parsed.defined, f"label {kind}({label}) used before it is defined: {stmt!r}"
        for key in defined_here:
            parsed.defined.setdefault(key, index)
        if form.name == "MEAS":
            assert not in_meas, f"MEAS inside MEAS: {stmt!r}"
            in_meas = True
        elif form.name == "ENDMES":
            assert in_meas, "ENDMES without MEAS"
            in_meas = False
        elif form.name != "PTMEAS":
            assert not in_meas, f"{form.name} inside a MEAS block"
        else:
            assert in_meas, "PTMEAS outside a MEAS block"
        parsed.statements.append((form.name, stmt))
    assert parsed.statements[0][0] == "DMISMN", "DMISMN is not the first statement"
    assert parsed.statements[-1][0] == "ENDFIL", "ENDFIL is not the last statement"
    assert sum(1 for n, _ in parsed.statements if n in ("DMISMN", "ENDFIL")) == 2
    return parsed


def _defined(form: Form, stmt: str) -> set[tuple[str, str]]:
    if not form.defines:
        return set()
    m = form.pattern.match(stmt)
    assert m is not None
    label = m.group(2) if form.name == "DATDEF" else m.group(1)
    return {(form.defines, label)}
