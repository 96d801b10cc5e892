"""Budgets from a real QIF's tolerances, end to end.

NIST CTC-01: the STEP part, its QIF 3 features and characteristics, and a cell file whose
``accuracy:`` block asks for budgets from the tolerances → ``import_step`` → USD stage
(the budget travels as ``inspection:budget:*``) → read → plan. Every measured feature's
Monte Carlo U95 in the returned program is within its budget (span / (2·TUR)), or the
feature is reported as unmeetable with its best achievable U95, which indeed exceeds the
budget. The Monte Carlo is recomputed here from the returned program, independently of
the planner's own verification.
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
from conftest import shared_path
from lrplan.accuracy.budget import tolerance_spans_mm
from lrplan.accuracy.uncertainty import chain_of_program, monte_carlo
from lrplan.app.pipeline import import_step, run
from lrplan.importers import read_cell
from lrplan.model.cell import Cell

CELL = Path(__file__).parent / "data" / "step" / "cell.yaml"
IMPOSSIBLE = "no configuration can measure it within budget"
MARGIN_ONLY = "within budget only without the"


@pytest.fixture(scope="module")
def ctc01(tmp_path_factory: pytest.TempPathFactory) -> Cell:
    step = shared_path("data", "cad", "nist_ctc_01_asme1_ap242-e1.stp")
    qif = shared_path("data", "cad", "nist_ctc_01_asme1_ap242.qif")
    d = tmp_path_factory.mktemp("ctc01")
    (d / "cell.yaml").write_text(CELL.read_text(encoding="utf-8") + "accuracy: {from_tolerances: true}\n",
                                 encoding="utf-8")
    return read_cell(import_step(step, qif, d / "cell.yaml", d / "cell.usda", translate_mm=(0, 0, 100)))


@pytest.mark.parametrize("ratio", [None, 20.0])  # the default 4:1, and one most features cannot meet
def test_every_feature_meets_its_tolerance_budget_or_is_reported_unmeetable(ctc01: Cell,
                                                                            ratio: float | None) -> None:
    cell = copy.deepcopy(ctc01)
    assert cell.budget.from_tolerances and cell.budget.test_uncertainty_ratio == 4.0  # read from the stage
    spans = tolerance_spans_mm(cell)
    assert sum(s is not None for s in spans) >= 8  # the QIF's characteristics give the budgets
    planned = run(cell) if ratio is None else run(cell, test_uncertainty_ratio=ratio)
    tur = 4.0 if ratio is None else ratio
    result = planned.budget
    assert result is not None
    expected = np.array([np.inf if s is None else s / (2 * tur) for s in spans])
    assert np.allclose(result.budget_mm, expected)

    program = planned.program
    # the planned cell: derived points the plan moved to a pattern it sees (the caller's cell is untouched)
    planned_cell = planned.cell
    mc = monte_carlo(chain_of_program(planned_cell, cell.instrument, program), cell.budget.samples,
                     cell.budget.seed)
    index = {n: k for k, n in enumerate(cell.feature_names)}
    over = result.over_budget
    measured = [fm for st in program.stations for fm in st.features]
    assert {fm.feature for fm in measured} == set(cell.feature_names)  # CTC-01: all nine are seen
    reported = 0
    for fm in measured:
        k = index[fm.feature]
        if not np.isfinite(expected[k]):  # no tolerance on it (CTC-01's two lines): no budget, NaN
            assert np.isnan(fm.budget_mm) and k not in over, fm.feature
            continue
        assert fm.budget_mm == pytest.approx(expected[k])
        if k in over:  # unmeetable: proven by the instrument noise alone, with its best U95
            reported += 1
            if over[k].startswith(MARGIN_ONLY):  # within budget, but not within budget · (1 − margin)
                assert result.best_achievable_mm[k] > expected[k] * (1 - cell.budget.budget_margin)
            else:
                assert over[k].startswith(IMPOSSIBLE), (fm.feature, over[k])
                assert result.best_achievable_mm[k] > expected[k]
            assert mc.feature_u95_mm[k] >= result.best_achievable_mm[k] * 0.97  # a bound, MC noise aside
        else:
            assert mc.feature_u95_mm[k] <= expected[k], fm.feature
            assert fm.u95_mm <= expected[k], fm.feature
    # the planner's own check: the Monte Carlo of the whole program, sample for sample, on the
    # features within their target by the linearised figure (the others are not met either way)
    verified = result.linearised.feature_u95_mm <= result.target_mm
    assert np.allclose(mc.feature_u95_mm[verified], result.monte_carlo.feature_u95_mm[verified])
    assert np.isnan(result.monte_carlo.feature_u95_mm[~verified]).all()
    assert np.allclose(mc.registration_u95_mm, result.monte_carlo.registration_u95_mm)
    # the station count: proven where it reaches the relaxation's bound (a set cover over the
    # pairs within budget, with the N_s rule), else that bound and the gap are reported
    assert program.n_stations >= result.relaxation_bound
    assert program.station_lower_bound == result.relaxation_bound
    closes = program.n_stations == result.relaxation_bound
    assert result.proven == closes and program.stations_proven == closes
    assert (program.status == "optimal") == closes or program.status == "time_limit"
    if not closes:  # the gap is reported: the program's bound, not proven, not called optimal
        assert program.status != "optimal" and program.station_lower_bound < program.n_stations
    if ratio is None:
        assert reported == 0  # every feature met
    else:
        assert 0 < reported < len(measured)
    report = {e["feature"]: e for e in result.report(cell.feature_names)["over_budget"]}
    assert set(report) == {cell.feature_names[k] for k in over}
    # over budget, or over budget · (1 − margin) (MARGIN_ONLY)
    assert all(e["best_achievable_u95_mm"] > e["budget_mm"] * (1 - cell.budget.budget_margin)
               for e in report.values())
