"""The network completion's station limit as a cell setting (``accuracy.completion_stations``):
the default rule, a declared limit honoured by the budgeted plan, and the listing's reason
naming the setting so an engineer knows how to let the completion add more."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from cells import small_case
from lrplan.accuracy.budget import _NoiseCache, _Problem, floor_u95, plan_with_budget
from lrplan.accuracy.network_budget import completion_limit, network_floor
from lrplan.errors import CellError
from lrplan.model.instrument import Budget, Instrument, Registration, validate_budget
from lrplan.model.kinematics import motion_of
from lrplan.solve.flow import solve

INST = Instrument(points_per_sphere=6)


def test_declared_limit_wins_over_the_default_rule() -> None:
    assert [completion_limit(n) for n in (1, 8, 25, 40)] == [2, 2, 6, 10]
    assert [completion_limit(25, d) for d in (0, 3, 40)] == [0, 3, 40]


@pytest.mark.parametrize("bad", [-1, 2.5, True, "many"])
def test_a_bad_limit_is_a_cell_error_naming_the_key(bad: object) -> None:
    with pytest.raises(CellError, match="completion_stations"):
        validate_budget(Budget(max_uncertainty_mm=0.05, completion_stations=bad), [])  # type: ignore[arg-type]


def test_the_budgeted_plan_honours_the_declared_limit_and_names_it() -> None:
    """Targets between the solver's program's network figure and the network bound: the
    completion must add stations; with the limit declared 0 it adds none, the features stay
    listed, and their reason names the declared limit (the default's names the setting)."""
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
    assert all("accuracy.completion_stations sets another limit" in r for r in reasons[None])
