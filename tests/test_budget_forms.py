"""The budgeted planner's faster forms against the forms they replace, on a small cell.

* the chain station update with its contractions as batched matrix products (``products``,
  planning's form) against the three-operand contractions (the assessment's), over every
  N_s-feasible program of up to three stations: every registration figure to 1e-12 relative;
* the completion's Cholesky-Gram blocks with the candidates on the last axis and the Gram
  formed on its 21 upper entries: bit for bit the full form, and Xᵀ a⁻¹ X per candidate
  (an independent per-matrix solve) to 1e-10;
* the network bound formed on its pairs only (``pair_values``) against the (N, F) array per
  superset rank it replaces, bit for bit;
* ``_pair_u95``'s feature mask against the full ``allowed & mask`` matrix, bit for bit.
"""

from __future__ import annotations

import numpy as np
import pytest
from _brute import rule_programs
from cells import budget_problem, small_case
from lrplan.accuracy.budget import _pair_figures, _pair_u95
from lrplan.accuracy.budget_floor import TABLE_SLACK, pair_values
from lrplan.accuracy.network_budget import (
    _cholesky_gram,
    _cholesky_gram_last,
    network_bounds,
    network_floor,
)
from lrplan.accuracy.registration import (
    _reading_cov,
    chain_continued,
    chain_prefix_states,
    registrations,
)
from lrplan.model.instrument import Instrument

INST = Instrument(points_per_sphere=6)


@pytest.fixture(scope="module")
def small() -> tuple:
    return small_case(n_z=2)


def _problem(cell, conf, vis, strategy: str, calibration_um: float | None = None):  # type: ignore[no-untyped-def]
    return budget_problem(cell, conf, vis, INST, strategy, calibration_um)


def _close(a: np.ndarray, b: np.ndarray, rtol: float) -> bool:
    fin = np.isfinite(a)
    scale = np.maximum(np.abs(b[fin]).max(initial=0.0), 1e-300)
    return bool(np.array_equal(fin, np.isfinite(b)) and np.all(np.abs(a[fin] - b[fin]) <= rtol * scale))


def test_reading_covariance_as_products_is_the_contraction() -> None:
    rng = np.random.default_rng(3)
    for b_n, k, n in ((1, 6, 3), (7, 6, 5), (4, 18, 6)):
        gy = rng.normal(size=(b_n, k, n, 3))
        half = rng.normal(size=(b_n, n, 3, 3))
        cov = half @ np.swapaxes(half, -1, -2)
        want = np.einsum("bkqi,bqij,blqj->bkl", gy, cov, gy)
        got = _reading_cov(gy, cov, products=True)
        assert np.array_equal(_reading_cov(gy, cov), want)              # the default: as it was
        assert np.allclose(got, want, rtol=1e-13, atol=1e-13 * np.abs(want).max())


@pytest.mark.parametrize("calibration_um", [None, 4.0])
def test_chain_products_equal_the_contractions_in_every_program(small: tuple,
                                                                calibration_um: float | None) -> None:
    """Every N_s-feasible program of up to 3 stations: the registrations with the products
    equal those with the contractions (1e-12), the chain continued from a program's prefix
    states too, and the broken / registered flags are the same."""
    cell, conf, vis = small
    cell, _, prob = _problem(cell, conf, vis, "chain", calibration_um)
    cal = cell.registration.calibration_mm(cell.sphere_names)
    checked = 0
    for m in (1, 2, 3):
        orders = rule_programs(vis.spheres, cell.n_s, m)
        if len(orders) == 0:
            continue
        js, cov = prob.padded(orders)
        old = registrations(prob.centres, js, cov, "chain", cal)
        new = registrations(prob.centres, js, cov, "chain", cal, products=True)
        assert np.array_equal(old.broken, new.broken) and np.array_equal(old.registered, new.registered)
        for name in ("cov6", "centroid", "condition", "weights", "est_weights"):
            assert _close(getattr(new, name), getattr(old, name), 1e-12), name
        # from the first program's prefix states, every program sharing its first station
        base = orders[0]
        states = chain_prefix_states(prob.centres, *prob.padded(base[None]), cal)
        share = orders[orders[:, 0] == base[0]]
        start = np.ones(len(share), dtype=np.int64) if m > 1 else np.zeros(len(share), dtype=np.int64)
        cont = chain_continued(prob.centres, states, start, *prob.padded(share))
        full = registrations(prob.centres, *prob.padded(share), "chain", cal)
        rows = np.arange(m)[None, :] >= start[:, None]
        assert _close(cont.cov6[rows], full.cov6[rows], 1e-12)
        checked += len(orders)
    assert checked > 10


def test_cholesky_gram_last_is_the_full_form_and_the_solve() -> None:
    rng = np.random.default_rng(5)
    b_n, d, t = 9, 12, 4
    half = rng.normal(size=(b_n, d, d))
    a = half @ np.swapaxes(half, 1, 2) + d * np.eye(d)
    rhs = rng.normal(size=(b_n, d, t, 6))
    got = _cholesky_gram_last(np.ascontiguousarray(np.moveaxis(a, 0, -1)),
                              np.ascontiguousarray(np.moveaxis(rhs, 0, -1)))
    assert np.array_equal(got, _cholesky_gram(a, rhs))
    for b in range(b_n):                                                  # per candidate, a solve
        for s in range(t):
            x = rhs[b, :, s]
            want = x.T @ np.linalg.solve(a[b], x)
            assert np.allclose(got[b, s], want, rtol=1e-10, atol=1e-12 * np.abs(want).max())
            assert np.array_equal(got[b, s], got[b, s].T)                 # mirrored: exactly symmetric


@pytest.mark.parametrize("calibration_um", [None, 4.0])
def test_network_bound_on_its_pairs_is_the_array_form(small: tuple, calibration_um: float | None) -> None:
    """pair_values scattered is _pair_figures, and network_floor equals its former form (the
    least of one (N, F) array per superset rank), bit for bit, for a target at which some
    features are close to their bound (the exact radius) and some not."""
    cell, conf, vis = small
    cell, floor, _ = _problem(cell, conf, vis, "network", calibration_um)
    pairs = vis.coverage
    regs, ok = network_bounds(cell, INST, conf, vis.spheres, pairs)
    assert len(regs) >= 1
    sel = pairs & ok[:, None]
    ci, fk, vals = pair_values(cell, INST, conf, sel, regs)
    arrays = _pair_figures(cell, INST, conf, sel, regs)
    for v, full in zip(vals, arrays, strict=True):
        rebuilt = np.full(sel.shape, np.inf)
        rebuilt[ci, fk] = v
        assert np.array_equal(rebuilt, full)
    figs = np.min(arrays, axis=0)                                         # the former form
    best_tab = np.where(sel, figs, np.inf).min(axis=0, initial=np.inf)
    for target in (np.full(floor.shape[1], np.inf), best_tab.copy()):    # none close; every one close
        want = np.where(sel, np.maximum(floor, figs * (1.0 - TABLE_SLACK)), floor)
        close = (best_tab * (1.0 - TABLE_SLACK) <= target) & (best_tab * (1.0 + TABLE_SLACK) > target)
        if close.any():
            near = sel & close[None]
            exact = np.min(_pair_figures(cell, INST, conf, near, regs, exact=True), axis=0)
            want = np.where(near, np.maximum(floor, exact * (1.0 - 1e-6)), want)
        got = network_floor(cell, INST, conf, vis.spheres, pairs, floor, target)
        assert np.array_equal(got, want)


def test_pair_u95_mask_is_the_masked_matrix(small: tuple) -> None:
    cell, conf, vis = small
    cell, _, prob = _problem(cell, conf, vis, "chain")
    order = rule_programs(vis.spheres, cell.n_s, 2)[0]
    regs = prob.registrations(order[None])
    mask = np.zeros(vis.coverage.shape[1], dtype=bool)
    mask[::2] = True
    conf_of = np.concatenate([order, order[::-1]])
    cov6 = np.concatenate([regs.cov6[0], regs.cov6[0][::-1]])
    cen = np.concatenate([regs.centroid[0], regs.centroid[0][::-1]])
    got = _pair_u95(prob.cache, conf_of, cov6, cen, vis.coverage, mask)
    want = _pair_u95(prob.cache, conf_of, cov6, cen, vis.coverage & mask[None])
    assert got[2].size > 0
    for x, y in zip(got, want, strict=True):
        assert np.array_equal(x, y)


def test_completion_scores_in_blocks_are_the_problems_scores(small: tuple) -> None:
    """_scores (a reused block buffer) is _Problem.score on the full-width figures, bit for bit,
    over more programs than one block and failing columns spread over the features."""
    from lrplan.accuracy.network_budget import CANDIDATE_CHUNK, _scores

    cell, conf, vis = small
    _, _, prob = _problem(cell, conf, vis, "network")
    rng = np.random.default_rng(11)
    n_f = vis.coverage.shape[1]
    prob.budget = rng.uniform(0.01, 0.05, n_f)
    prob.seen = np.ones(n_f, dtype=bool)
    cols = np.flatnonzero(rng.random(n_f) < 0.6)
    best = prob.budget * rng.uniform(0.5, 0.99, n_f)                      # within, off the columns
    n_b = 2 * CANDIDATE_CHUNK + 37
    got = prob.budget[cols][None] * rng.uniform(0.7, 1.6, (n_b, len(cols)))
    full = np.broadcast_to(best, (n_b, n_f)).copy()
    full[:, cols] = got
    counts, excess = _scores(prob, got, cols)
    want_c, want_e = prob.score(full)
    assert np.array_equal(counts, want_c) and np.array_equal(excess, want_e)
    assert (counts > 0).any() and (counts < len(cols)).any()
