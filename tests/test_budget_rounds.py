"""The budgeted planning loop's later rounds, and its Monte Carlo verification.

On the demo cell with a 0.025 mm budget under ``chain`` the first round meets every feature
it holds only with stations the repair inserted, so a second round re-solves looking for
fewer stations. With ``early_stop`` (the default) a later round plays its count-only program
first (no cycle-time search): one that cannot beat the best program ends the round, one that
beats it with inserted stations is the round's program, one that beats it as the solver gave
it is solved in full. The Monte Carlo verification samples only the features within their
target by the linearised figure, with the full run's figures on them, and is deferred to the
program kept (a failure there takes the plan back to that round). The 500-sample Monte Carlo
fails one feature of the demo's 10-station chain program, the 2,000-sample one (the plan's)
none: the tests of the rounds use 2,000.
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
    inner = kw.pop("assess", ASSESS)

    def counted_assess(*a: Any, **k: Any) -> Any:
        calls["monte_carlo"] += 1
        return inner(*a, **k)

    def solver(cov: np.ndarray) -> Any:
        calls["full"] += 1
        return solve(cov, vis.spheres, cell.n_s, motion, time_limit_s=60)

    def count_solver(cov: np.ndarray) -> Any:
        calls["count"] += 1
        return solve(cov, vis.spheres, cell.n_s, motion, time_limit_s=60, count_only=True)

    monkeypatch.setattr(budget_module, "assess", counted_assess)
    res = plan_with_budget(cell, cell.instrument, conf, vis, np.full(len(cell.features), 0.025), solver,
                           count_solver=count_solver, **{"samples": 500, **kw})
    return res, calls


def test_later_rounds_play_their_count_only_program_first(demo: tuple,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    """Every round to its end (``early_stop=False``: each solved in full, 11 stations whatever
    the round) against the default, where a later round first plays its count-only program:
    on the demo the second round's count-only program, repaired, meets every feature it holds
    with fewer stations than the first round's (10 against 11), so it is kept without a full
    solve; the third round's cannot beat it and ends there. The program kept is honest: its
    figures are those of an assessment of it from scratch, and it claims neither a minimal
    count nor a shortest order."""
    slow, slow_calls = _plan(demo, monkeypatch, early_stop=False, samples=2000)
    fast, fast_calls = _plan(demo, monkeypatch, samples=2000)
    assert slow.rounds == 3 and fast.rounds == 3                 # the case this test is about
    # each round solved in full and verified (no round meets every feature with fewer stations)
    assert slow_calls == {"full": 3, "count": 0, "monte_carlo": 3}
    # only the first round solved in full; later rounds count-only, the last ending at its count;
    # the Monte Carlo only on the program kept, at the end
    assert fast_calls["full"] == 1 and fast_calls["count"] == 2 and fast_calls["monte_carlo"] == 1
    each, each_calls = _plan(demo, monkeypatch, defer_monte_carlo=False, samples=2000)
    assert each_calls == {"full": 1, "count": 2, "monte_carlo": 2}
    assert np.array_equal(each.solution.stations, fast.solution.stations)
    assert each.over_budget == fast.over_budget
    held = ~np.isin(np.arange(len(fast.budget_mm)), list(fast.over_budget))
    n_slow, n_fast = len(slow.solution.stations), len(fast.solution.stations)
    assert n_fast < n_slow and len(fast.over_budget) <= len(slow.over_budget)
    assert n_fast > fast.relaxation_bound and not fast.proven and not fast.solution.stations_proven
    assert fast.solution.status != "optimal" and not fast.solution.sequence_proven
    assert fast.solution.stats["cycle"]["search"] == "none (count only)"
    cell, conf, vis, _ = demo
    lin, mc = ASSESS(cell, cell.instrument, conf, vis.spheres, fast.solution.stations,
                     _stations_of(fast, vis), 2000, cell.budget.seed, fast.target_mm)
    for a, b in ((lin, fast.linearised), (mc, fast.monte_carlo)):
        assert np.array_equal(a.feature_u95_mm, b.feature_u95_mm, equal_nan=True)
        assert np.array_equal(a.registration_u95_mm, b.registration_u95_mm)
    assert np.all(lin.feature_u95_mm[held] <= fast.target_mm[held])
    assert np.all(mc.feature_u95_mm[held] <= fast.budget_mm[held])


def _stations_of(res: Any, vis: Any) -> np.ndarray:
    """Each feature's station (index into the program; −1: not measured), from the assignment."""
    cov = res.assignment_visibility.coverage[res.solution.stations]
    return np.where(cov.any(axis=0) & vis.coverage.any(axis=0), np.argmax(cov, axis=0), -1)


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


@pytest.mark.parametrize("strategy", ["chain", "network"])
def test_a_deferred_monte_carlo_that_fails_takes_the_plan_back_to_its_round(
        demo: tuple, monkeypatch: pytest.MonkeyPatch, strategy: str) -> None:
    """The Monte Carlo is deferred to the program kept; when it fails there, the plan goes
    back to that round with the failures and verifies every round from then on. With a Monte
    Carlo that finds every feature over in the program the plan would keep (and in no other),
    the deferred plan is the plan verifying each round in its turn, and keeps another program."""
    import dataclasses

    cell, conf, vis, motion = demo
    cell = dataclasses.replace(cell, registration=dataclasses.replace(cell.registration, strategy=strategy))
    d = (cell, conf, vis, motion)
    plain, _ = _plan(d, monkeypatch, samples=2000)
    kept = np.asarray(plain.solution.stations)
    assert len(kept) > plain.relaxation_bound  # rounds after the first: the case this test is about

    def failing_assess(*a: Any, **k: Any) -> Any:
        lin, mc = ASSESS(*a, **k)
        if np.array_equal(np.asarray(a[4]), kept):
            mc = dataclasses.replace(mc, feature_u95_mm=mc.feature_u95_mm * 1.5)
        return lin, mc

    fast, fast_calls = _plan(d, monkeypatch, assess=failing_assess, samples=2000)
    each, each_calls = _plan(d, monkeypatch, assess=failing_assess, defer_monte_carlo=False, samples=2000)
    assert not np.array_equal(fast.solution.stations, kept)
    assert np.array_equal(fast.solution.stations, each.solution.stations)
    assert fast.over_budget == each.over_budget and fast.rounds == each.rounds
    assert np.array_equal(fast.monte_carlo.feature_u95_mm, each.monte_carlo.feature_u95_mm, equal_nan=True)
    assert fast_calls["monte_carlo"] <= each_calls["monte_carlo"]
