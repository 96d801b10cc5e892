"""How much of the NIST parts' PMI a program carries, and how many features it reaches.

Each NIST part (CTC-01, CTC-05 in inches, FTC-06; ``$LRPLAN_SHARED/data/cad``, by default
``../shared``) is imported with its QIF into the ``lrplan init`` template cell, resting on
the template's fixture (its top at z = 40 mm), exactly as a user would with::

    lrplan init tpl
    lrplan import-step PART.stp --features PART.qif --cell tpl/cell.yaml <placement> -o part.usda
    lrplan plan part.usda -o part.dmi

(placements: CTC-01 ``--translate 0 0 140``, CTC-05 ``--translate 0 0 40``, FTC-06
``--rotate x 180 --translate 0 48.9 40``), then planned. Reported per part: the QIF's
characteristics and how many the cell carries (the rest are listed as left out, with why),
how many of those the DMIS program gives a ``T(..)=TOL/…`` statement, the QIF's datums and
datum targets and how many are carried, and the features the program reaches of those the
cell holds (lines, cylindrical segments and datum targets included).

    python benchmarks/nist_pmi.py [--json] [--time-limit S] [--parts ctc01 ctc05 ftc06]

Not a timing: the counts are what the importer and planner do, on any machine.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CAD = Path(os.environ.get("LRPLAN_SHARED", ROOT.parent / "shared")) / "data" / "cad"  # as tests/conftest.py
PARTS = {  # name → (STEP, QIF, placement keywords of import_step)
    "ctc01": ("nist_ctc_01_asme1_ap242-e1.stp", "nist_ctc_01_asme1_ap242.qif", {"translate_mm": (0, 0, 140)}),
    "ctc05": ("nist_ctc_05_asme1_ap242-e1.stp", "nist_ctc_05_asme1_ap242.qif", {"translate_mm": (0, 0, 40)}),
    "ftc06": ("nist_ftc_06_asme1_ap242-e2.stp", "nist_ftc_06_asme1_ap242.qif",
              {"translate_mm": (0, 48.9, 40), "rotate": [("x", 180.0)]}),
}


def _qif_counts(path: Path) -> dict[str, int]:
    from lxml import etree

    parser = etree.XMLParser(resolve_entities=False, no_network=True)
    root = etree.parse(str(path), parser).getroot()
    q = "{http://qifstandards.org/xsd/qif3}"
    return {
        "characteristics": len(root.findall(f"{q}Characteristics/{q}CharacteristicNominals/*")),
        "datums": len(root.findall(f"{q}DatumDefinitions/{q}DatumDefinition")),
        "datum_targets": len(root.findall(f"{q}DatumTargetDefinitions/{q}DatumTarget")),
    }


def measure(name: str, time_limit_s: float, work: Path) -> dict[str, object]:
    import lrplan
    from lrplan.app.init_template import write_template
    from lrplan.app.pipeline import import_step
    from lrplan.exporters import dmis
    from lrplan.importers import read_cell

    step, qif, placement = PARTS[name]
    tpl = work / "tpl"
    if not (tpl / "cell.yaml").exists():
        write_template(tpl)
    stage = import_step(CAD / step, CAD / qif, tpl / "cell.yaml", work / f"{name}.usda", **placement)
    cell = read_cell(stage)
    program = lrplan.plan(cell, time_limit_s=time_limit_s)
    measured = {fm.feature for st in program.stations for fm in st.features}
    text = dmis.dumps(program)
    tols = sum(1 for line in text.split("\n") if line.startswith("T(") and "=TOL/" in line)
    src = _qif_counts(CAD / qif)
    return {
        "part": name,
        "characteristics_in_qif": src["characteristics"],
        "characteristics_carried": len(cell.characteristics),
        "dmis_tol_statements": tols,
        "datums_in_qif": src["datums"],
        "datums_carried": len(cell.datums),
        "datum_targets_in_qif": src["datum_targets"],
        "datum_targets_carried": sum(f.kind == "datum_target" for f in cell.features),
        "features": len(cell.features),
        "features_reached": len(measured),
        "lines": sum(f.kind == "line" for f in cell.features),
        "cylindrical_segments": sum(getattr(f.nominal, "arc_deg", None) is not None for f in cell.features),
        "left_out": len(cell.left_out),
        "stations": program.n_stations,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", action="store_true", help="one JSON object on stdout")
    ap.add_argument("--time-limit", type=float, default=60.0, help="solver time limit per part, s")
    ap.add_argument("--parts", nargs="+", choices=sorted(PARTS), default=sorted(PARTS))
    args = ap.parse_args(argv)
    if not CAD.exists():
        print(f"the NIST parts are not at {CAD}", file=sys.stderr)
        return 1
    with tempfile.TemporaryDirectory() as tmp:
        rows = [measure(p, args.time_limit, Path(tmp)) for p in args.parts]
    if args.json:
        print(json.dumps({"parts": rows}, indent=2))
        return 0
    for r in rows:
        print(f"{r['part']}: characteristics {r['characteristics_carried']}/{r['characteristics_in_qif']} "
              f"carried ({r['dmis_tol_statements']} DMIS TOL), "
              f"datums {r['datums_carried']}/{r['datums_in_qif']}, "
              f"datum targets {r['datum_targets_carried']}/{r['datum_targets_in_qif']}, features reached "
              f"{r['features_reached']}/{r['features']} ({r['lines']} lines, {r['cylindrical_segments']} "
              f"cylindrical segments), {r['stations']} stations")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
