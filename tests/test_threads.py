"""A plan made in a background thread (a host's modal run, a dask worker's task) is the plan
made in the main thread: HiGHS runs another way there (no Ctrl-C hook), and a model whose
options it refuses on that path must not give another bound in silence."""

from __future__ import annotations

import json
import logging
import threading
from typing import Any

import numpy as np
import pytest
from lrplan.app.example import example_cell
from lrplan.app.pipeline import plan
from lrplan.exporters.json import run_identity
from lrplan.solve.mip import Mip


def _in_thread(fn: Any) -> Any:
    out: list[Any] = []
    t = threading.Thread(target=lambda: out.append(fn()))
    t.start()
    t.join()
    return out[0]


def test_a_plan_in_a_background_thread_is_the_main_threads() -> None:
    cell = example_cell()
    for f in cell.features:
        f.max_incidence_deg = 42.5       # a cell whose cycle bound needs the set-cover row tests
    here = plan(cell, n_z=40, n_theta=40)
    there = _in_thread(lambda: plan(cell, n_z=40, n_theta=40))
    stats = json.loads(dict(here.stats)["cycle"])
    assert stats["cover_row_tests"] > 0 and stats["chain_floor_rows"] < stats["candidate_configurations"]
    assert dict(there.stats)["cycle"] == dict(here.stats)["cycle"]
    assert run_identity(there) == run_identity(here)


def _cover_mip() -> Mip:
    rng = np.random.default_rng(0)
    cov = rng.random((40, 30)) < 0.15
    cov[np.arange(30) % 40, np.arange(30)] = True
    mip = Mip(np.ones(40), np.zeros(40), np.ones(40), np.ones(40, dtype=bool))
    mip.add_bool_rows(np.ascontiguousarray(cov.T), 1.0, np.inf)
    mip.add_bool_rows(np.ones((1, 40), dtype=bool), 0.0, 3.0)
    return mip


def test_a_model_highs_refuses_in_a_thread_is_said(caplog: pytest.LogCaptureFixture) -> None:
    """In a thread HiGHS will not change its thread count once its scheduler runs: the
    result then proves nothing (status "other", no bound), and the log says why."""
    def two() -> tuple[str, str]:
        first = _cover_mip().solve(60.0)
        return first.status, _cover_mip().solve(60.0, threads=1).status

    with caplog.at_level(logging.WARNING, logger="lrplan.solve.mip"):
        first, second = _in_thread(two)
    assert first == "infeasible"
    if second != "infeasible":          # HiGHS's default was not one thread: it refused the change
        assert second == "other"
        assert any("HiGHS did not run this model" in r.getMessage() for r in caplog.records)
