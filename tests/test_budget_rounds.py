"""The budgeted planning loop ends a round as soon as it cannot be kept, with the same result.

On the demo cell with a 0.025 mm budget under ``chain`` the first round meets every feature
it holds only with stations the repair inserted, so a second round re-solves looking for
fewer stations; that round cannot be kept. With ``early_stop`` (the default) the loop stops
it early (the solver's count, then the repaired program's count, reach the best program's)
and does not verify it by Monte Carlo: the program, its figures and its notes must be
exactly those of the loop run to every round's end, for less solver and Monte Carlo work.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from lrplan.accuracy import budget as budget_module
from lrplan.accuracy.budget import plan_with_budget
from lrplan.model.kinematics import grid, motion_of
from lrplan.solve.flow import solve
from lrplan.visibility.engine import compute_visibility

ASSESS = budget_module.assess
DEMO = Path(__file__).resolve().parents[1] / "plugin" / "data" / "example" / "cell.yaml"


@pytest.fixture(scope="module")
def demo() -> tuple:
    import lrplan

    cell = lrplan.load(DEMO)
    conf = grid(cell)
    return cell, conf, compute_visibility(cell, conf), motion_of(cell, conf)


def _plan(demo: tuple, monkeypatch: pytest.MonkeyPatch, **kw: Any) -> tuple[Any, dict[str, int]]:
    cell, conf, vis, motion = demo
    calls = {"full": 0, "count": 0, "monte_carlo": 0}
    def counted_assess(*a: Any, **k: Any) -> Any:
        calls["monte_carlo"] += 1
        return ASSESS(*a, **k)

    def solver(cov: np.ndarray) -> Any:
        calls["full"] += 1
        return solve(cov, vis.spheres, cell.n_s, motion, time_limit_s=60)

    def count_solver(cov: np.ndarray) -> Any:
        calls["count"] += 1
        return solve(cov, vis.spheres, cell.n_s, motion, time_limit_s=60, count_only=True)

    monkeypatch.setattr(budget_module, "assess", counted_assess)
    res = plan_with_budget(cell, cell.instrument, conf, vis, np.full(len(cell.features), 0.025), solver,
                           samples=500, count_solver=count_solver, **kw)
    return res, calls


def test_a_round_that_cannot_be_kept_stops_early_with_the_same_result(
        demo: tuple, monkeypatch: pytest.MonkeyPatch) -> None:
    slow, slow_calls = _plan(demo, monkeypatch, early_stop=False)
    fast, fast_calls = _plan(demo, monkeypatch)
    assert slow.rounds == fast.rounds == 2                       # the case this test is about
    assert len(slow.solution.stations) > slow.relaxation_bound    # met with inserted stations
    assert np.array_equal(slow.solution.stations, fast.solution.stations)
    assert slow.over_budget == fast.over_budget and slow.stats == fast.stats
    assert slow.solution.cycle_time_s == fast.solution.cycle_time_s
    for a, b in ((slow.linearised, fast.linearised), (slow.monte_carlo, fast.monte_carlo)):
        assert np.array_equal(a.feature_u95_mm, b.feature_u95_mm, equal_nan=True)
        assert np.array_equal(a.registration_u95_mm, b.registration_u95_mm)
    assert slow_calls == {"full": 2, "count": 0, "monte_carlo": 2}
    # the second round: its count asked first, its program repaired only up to the best's count,
    # and the only Monte Carlo the one of the program kept
    assert fast_calls["count"] == 1 and fast_calls["full"] <= 2 and fast_calls["monte_carlo"] == 1


@pytest.mark.parametrize("strategy", ["chain", "network"])
def test_the_monte_carlo_of_some_features_is_the_full_runs_on_them(demo: tuple, strategy: str) -> None:
    """The budget verifies by Monte Carlo only the features within their target by the
    linearised figure: every reading is still drawn, so the figures it forms are the full
    run's, sample for sample (the stations' too), and the others are NaN."""
    import dataclasses

    from lrplan.accuracy.chain import build_chain
    from lrplan.accuracy.montecarlo import monte_carlo

    cell, conf, vis, motion = demo
    cell = dataclasses.replace(cell, registration=dataclasses.replace(cell.registration, strategy=strategy))
    order = solve(vis.coverage, vis.spheres, cell.n_s, motion, time_limit_s=60, count_only=True).stations
    fs = np.where(vis.coverage[order].any(axis=0), np.argmax(vis.coverage[order], axis=0), -1)
    chain = build_chain(cell, cell.instrument, conf.z_mm[order], conf.theta_deg[order],
                        [np.flatnonzero(vis.spheres[c]) for c in order], fs)
    some = np.zeros(len(fs), dtype=bool)
    some[::7] = True
    some &= fs >= 0
    assert some.sum() > 10 and (fs[some] != fs[some][0]).any()  # several stations' features
    full, part = monte_carlo(chain, 300, 3), monte_carlo(chain, 300, 3, features=some)
    for name in ("feature_u95_mm", "feature_normal_u95_mrad", "feature_u_k2_worst_mm"):
        a, b = getattr(full, name), getattr(part, name)
        assert np.array_equal(a[some], b[some]) and np.isfinite(a[some]).all(), name
        assert np.isnan(b[~some]).all() and np.isfinite(a[fs >= 0]).all(), name
    assert np.array_equal(full.registration_u95_mm, part.registration_u95_mm)
    assert np.array_equal(full.transform_cov, part.transform_cov)
