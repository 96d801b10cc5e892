"""The network completion's station limit as a cell setting (``accuracy.completion_stations``):
none by default, a declared limit honoured by the budgeted plan, and the listing's reason
naming the limit that stopped the completion."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from cells import small_case
from lrplan.accuracy.budget import _NoiseCache, _Problem, floor_u95, plan_with_budget
from lrplan.accuracy.network_budget import network_floor
from lrplan.errors import CellError
from lrplan.model.instrument import Budget, Instrument, Registration, validate_budget
from lrplan.model.kinematics import motion_of
from lrplan.solve.flow import solve

INST = Instrument(points_per_sphere=6)


def test_no_limit_by_default() -> None:
    assert Budget().completion_stations is None
    declared = Budget(max_uncertainty_mm=0.05, completion_stations=4)
    assert validate_budget(declared, []).completion_stations == 4


@pytest.mark.parametrize("bad", [-1, 2.5, True, "many"])
def test_a_bad_limit_is_a_cell_error_naming_the_key(bad: object) -> None:
    with pytest.raises(CellError, match="completion_stations"):
        validate_budget(Budget(max_uncertainty_mm=0.05, completion_stations=bad), [])  # type: ignore[arg-type]


def test_the_budgeted_plan_honours_the_declared_limit_and_names_it() -> None:
    """Targets between the solver's program's network figure and the network bound: the
    completion must add stations; with the limit declared 0 it adds none, the features stay
    listed, and their reason names the declared limit; unlimited (none of this small cell's
    configurations reaches these targets), the reason says it found no station better."""
    cell, conf, vis = small_case(n_z=2)
    cell = copy.deepcopy(cell)
    cell.registration = Registration("network", None)
    motion = motion_of(cell, conf)

    def solver(cov):  # type: ignore[no-untyped-def]
        return solve(cov, vis.spheres, cell.n_s, motion, time_limit_s=20)

    n_f = len(cell.features)
    floor = floor_u95(cell, INST, conf, vis.coverage, vis.spheres, cell.registration)
    prob = _Problem(cell, INST, conf, vis, np.full(n_f, np.inf), floor, np.zeros(n_f, dtype=bool),
                    _NoiseCache(cell, INST, conf))
    order = np.asarray(solver(vis.coverage).stations, dtype=np.int64)
    now = prob.u95(order[None], vis.coverage)[0].min(axis=0, initial=np.inf)
    unlimited = np.full(n_f, np.inf)
    bound = network_floor(cell, INST, conf, vis.spheres, vis.coverage, floor, unlimited).min(axis=0)
    assert np.all(bound < now)
    budget = (bound + 0.3 * (now - bound)) / (1 - cell.budget.budget_margin)
    reasons = {}
    for declared in (None, 0):
        cell.budget.completion_stations = declared
        res = plan_with_budget(cell, INST, conf, vis, budget, solver)
        assert res.over_budget, "the case must leave features to the completion"
        reasons[declared] = set(res.over_budget.values())
    assert all("at most 0 stations (accuracy.completion_stations)" in r for r in reasons[0])
    assert all("found no further station that improves it" in r for r in reasons[None])
