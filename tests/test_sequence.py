"""Station ordering: Held-Karp (Algorithm 1) against TSPLIB optima and brute force,
constrained local search against Held-Karp."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import shared_path
from lrplan.errors import LrplanError
from lrplan.solve.bits import pack_rows as sphere_masks
from lrplan.solve.feasibility import is_feasible
from lrplan.solve.sequence import (
    HELD_KARP,
    LOCAL_SEARCH,
    TRIVIAL,
    Tour,
    _moves,
    assignment_bound,
    held_karp,
    held_karp_bytes,
    insertions_feasible,
    is_metric,
    local_search,
    one_tree_bound,
    order_stations,
    orders_feasible,
    tour_costs,
)

# --------------------------------------------------------------------------- TSPLIB reader


def _geo_radians(x: float) -> float:
    deg = math.trunc(x)  # TSPLIB: degrees truncated, PI = 3.141592
    return 3.141592 * (deg + 5.0 * (x - deg) / 3.0) / 180.0


def read_tsplib(path: Path) -> np.ndarray:
    """Distance matrix of a TSPLIB file (GEO, or EXPLICIT LOWER_DIAG_ROW / FULL_MATRIX)."""
    header: dict[str, str] = {}
    lines = path.read_text().splitlines()
    body_at = next(i for i, line in enumerate(lines)
                   if line.strip() in ("NODE_COORD_SECTION", "EDGE_WEIGHT_SECTION"))
    for line in lines[:body_at]:
        key, _, value = line.partition(":")
        header[key.strip()] = value.strip()
    n = int(header["DIMENSION"])
    words = " ".join(ln for ln in lines[body_at + 1:] if ln.strip() not in ("EOF", "")).split()
    kind = header["EDGE_WEIGHT_TYPE"]
    if kind == "GEO":
        xy = np.array(words[: 3 * n], dtype=float).reshape(n, 3)[:, 1:]
        lat = np.array([_geo_radians(v) for v in xy[:, 0]])
        lon = np.array([_geo_radians(v) for v in xy[:, 1]])
        q1 = np.cos(lon[:, None] - lon[None, :])
        q2 = np.cos(lat[:, None] - lat[None, :])
        q3 = np.cos(lat[:, None] + lat[None, :])
        d = np.floor(6378.388 * np.arccos(0.5 * ((1 + q1) * q2 - (1 - q1) * q3)) + 1.0)
        np.fill_diagonal(d, 0.0)
        return d
    values = np.array(words, dtype=float)
    fmt = header["EDGE_WEIGHT_FORMAT"]
    if fmt == "FULL_MATRIX":
        return values[: n * n].reshape(n, n)
    assert fmt == "LOWER_DIAG_ROW"
    d = np.zeros((n, n))
    d[np.tril_indices(n)] = values[: n * (n + 1) // 2]
    return d + np.tril(d, -1).T


def read_tour(path: Path) -> np.ndarray:
    """0-based city order of a TSPLIB .opt.tour file."""
    lines = path.read_text().splitlines()
    start = lines.index("TOUR_SECTION") + 1
    cities = []
    for word in " ".join(lines[start:]).split():
        if word == "-1":
            break
        cities.append(int(word) - 1)
    return np.array(cities)


def cycle_length(d: np.ndarray, cities: np.ndarray) -> float:
    return float(d[cities, np.roll(cities, -1)].sum())


def tsp_as_stations(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """City 1 is home (node 0), the others are stations without spheres."""
    return np.zeros((d.shape[0] - 1, 0), dtype=bool), d


@pytest.mark.parametrize("name, optimum", [
    ("burma14.tsp", 3323), ("ulysses16.tsp", 6859), ("gr17.tsp", 2085), ("br17.atsp", 39),
    ("gr21.tsp", 2707),
])
def test_held_karp_reproduces_tsplib_optima(name: str, optimum: int) -> None:
    d = read_tsplib(shared_path("data", "tsplib", name))
    spheres, travel = tsp_as_stations(d)
    tour = order_stations(spheres, travel, 0, time_limit_s=60.0)
    assert tour is not None and tour.method == HELD_KARP and tour.proven
    assert tour.travel_s == optimum
    assert tour.lower_bound_s == optimum
    # the returned order really has that length, and visits every station once
    assert sorted(tour.order.tolist()) == list(range(d.shape[0] - 1))
    assert cycle_length(d, np.concatenate([[0], tour.order + 1])) == optimum


@pytest.mark.parametrize("name, optimum", [("ulysses16", 6859), ("ulysses22", 7013)])
def test_tsplib_opt_tours_have_the_published_length(name: str, optimum: int) -> None:
    d = read_tsplib(shared_path("data", "tsplib", f"{name}.tsp"))
    cities = read_tour(shared_path("data", "tsplib", f"{name}.opt.tour"))
    assert sorted(cities.tolist()) == list(range(d.shape[0]))
    assert cycle_length(d, cities) == optimum


def test_local_search_on_ulysses22_is_close_and_bounded() -> None:
    d = read_tsplib(shared_path("data", "tsplib", "ulysses22.tsp"))
    spheres, travel = tsp_as_stations(d)  # 21 stations > max_exact = 20
    tour = order_stations(spheres, travel, 0, time_limit_s=5.0)
    assert tour is not None and tour.method == LOCAL_SEARCH
    assert 7013 <= tour.travel_s <= 7013 * 1.02
    assert tour.lower_bound_s <= 7013
    assert tour.lower_bound_s >= 0.9 * 7013  # the 1-tree bound is strong on symmetric TSPs
    assert cycle_length(d, np.concatenate([[0], tour.order + 1])) == tour.travel_s


# --------------------------------------------------------------------------- brute force


def brute_force(spheres: np.ndarray, travel: np.ndarray, n_s: int) -> float | None:
    """Shortest feasible travel over all permutations (bool sets, no bitmasks), or None."""
    n = spheres.shape[0]
    perms = np.array(list(itertools.permutations(range(n))))
    seen = spheres[perms]                                        # (P, n, S)
    before = np.logical_or.accumulate(seen, axis=1)[:, :-1]
    ok = (seen[:, 0].sum(-1) >= n_s) & ((seen[:, 1:] & before).sum(-1) >= n_s).all(axis=1)
    nodes = np.concatenate([np.zeros((len(perms), 1), int), perms + 1, np.zeros((len(perms), 1), int)], 1)
    cost = travel[nodes[:, :-1], nodes[:, 1:]].sum(axis=1)
    return float(cost[ok].min()) if ok.any() else None


def random_instance(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, int]:
    n_spheres = int(rng.choice([4, 6, 8, 70]))  # 70: more than one 64-bit word
    density = rng.uniform(0.45, 0.85) if n_spheres <= 8 else rng.uniform(0.04, 0.2)
    spheres = rng.random((n, n_spheres)) < density
    if rng.random() < 0.5:  # asymmetric travel
        travel = rng.uniform(1.0, 20.0, (n + 1, n + 1))
    else:  # cell-like: max(|Δz|/v, |Δθ|/ω)
        z, th = rng.uniform(0, 1500, n + 1), rng.uniform(-180, 180, n + 1)
        travel = np.maximum(np.abs(z[:, None] - z) / 100.0, np.abs(th[:, None] - th) / 10.0)
    return spheres, travel, int(rng.integers(2, 4))


def test_held_karp_matches_brute_force_with_the_sphere_rule() -> None:
    rng = np.random.default_rng(7)
    feasible = infeasible = 0
    for _ in range(120):
        n = int(rng.integers(2, 9))
        spheres, travel, n_s = random_instance(rng, n)
        expect = brute_force(spheres, travel, n_s)
        tour = order_stations(spheres, travel, n_s)
        assert is_feasible(spheres, n_s) == (expect is not None)
        if expect is None:
            assert tour is None
            infeasible += 1
            continue
        feasible += 1
        assert tour is not None and tour.proven
        assert tour.method == (TRIVIAL if n == 1 else HELD_KARP)
        assert tour.travel_s == pytest.approx(expect, rel=1e-12)
        assert orders_feasible(tour.order[None], sphere_masks(spheres), n_s)[0]
        assert tour_costs(tour.order[None], travel)[0] == pytest.approx(tour.travel_s, rel=1e-12)
    assert feasible >= 30 and infeasible >= 20  # both cases really exercised


def test_sphere_rule_counts_the_union_of_all_earlier_spheres() -> None:
    # station 2 shares only 2 spheres with station 0 and 2 with station 1, but 3 with their union
    spheres = np.zeros((3, 6), dtype=bool)
    spheres[0, [0, 1, 2, 3]] = True
    spheres[1, [0, 1, 2, 4]] = True
    spheres[2, [2, 3, 4, 5]] = True
    travel = np.ones((4, 4))
    travel[0, 3] = travel[3, 1] = 0.1  # home → 2 → 0 would be cheapest, but 2 must come last
    tour = order_stations(spheres, travel, 3)
    assert tour is not None and tour.order[-1] == 2
    assert tour.travel_s == pytest.approx(4.0)
    free = order_stations(spheres, travel, 0)  # without the rule: home → 2 → 0 → 1 → home
    assert free is not None and free.order.tolist() == [2, 0, 1] and free.travel_s == pytest.approx(2.2)
    # N_s = 4: stations 0 and 1 share only 3 spheres, station 2 shares ≤ 3 with any union
    assert order_stations(spheres, travel, 4) is None


def test_trivial_cases() -> None:
    empty = order_stations(np.zeros((0, 4), bool), np.zeros((1, 1)), 3)
    assert empty is not None and empty.method == TRIVIAL and empty.travel_s == 0.0 and empty.order.size == 0
    one = order_stations(np.ones((1, 4), bool), np.array([[0.0, 2.0], [3.0, 0.0]]), 3)
    assert one is not None and one.travel_s == 5.0 and one.order.tolist() == [0]
    assert order_stations(np.array([[True, True, False]]), np.zeros((2, 2)), 3) is None


def test_bad_input_is_a_clear_error() -> None:
    with pytest.raises(LrplanError, match="travel must be"):
        order_stations(np.ones((3, 4), bool), np.zeros((3, 3)), 3)
    with pytest.raises(LrplanError, match="finite"):
        t = np.ones((3, 3))
        t[0, 1] = np.nan
        order_stations(np.ones((2, 4), bool), t, 3)


# --------------------------------------------------------------------------- local search


def test_moves_are_permutations_and_cover_the_neighbourhood() -> None:
    n = 9
    perms = _moves(n)
    assert (np.sort(perms, axis=1) == np.arange(n)).all()
    assert len({tuple(p) for p in perms}) == len(perms)
    as_set = {tuple(p) for p in perms}
    # a 2-opt reversal, a swap, a relocate and a reversed or-opt are all in
    assert (0, 1, 5, 4, 3, 2, 6, 7, 8) in as_set
    assert (0, 7, 2, 3, 4, 5, 6, 1, 8) in as_set
    assert (0, 2, 3, 4, 1, 5, 6, 7, 8) in as_set
    assert (0, 4, 5, 1, 2, 3, 6, 7, 8) in as_set
    assert (0, 4, 5, 3, 2, 1, 6, 7, 8) in as_set


def test_local_search_is_feasible_and_close_to_held_karp() -> None:
    rng = np.random.default_rng(11)
    ratios = []
    for _ in range(25):
        n = int(rng.integers(6, 13))
        spheres, travel, n_s = random_instance(rng, n)
        masks = sphere_masks(spheres)
        exact = order_stations(spheres, travel, n_s)
        found = local_search(spheres, travel, n_s, time_limit_s=2.0)
        if exact is None:
            assert found is None
            continue
        assert found is not None
        order, cost = found
        assert sorted(order.tolist()) == list(range(n))
        assert orders_feasible(order[None], masks, n_s)[0]
        assert cost == pytest.approx(tour_costs(order[None], travel)[0])
        assert cost >= exact.travel_s - 1e-9
        assert assignment_bound(travel) <= exact.travel_s + 1e-9
        ratios.append(cost / exact.travel_s)
    assert len(ratios) >= 10
    assert np.mean(ratios) < 1.02 and max(ratios) < 1.15


def test_beyond_max_exact_uses_local_search_with_a_valid_bound() -> None:
    rng = np.random.default_rng(3)
    n = 14
    z, th = rng.uniform(0, 1500, n + 1), rng.uniform(-180, 180, n + 1)
    travel = np.maximum(np.abs(z[:, None] - z) / 100.0, np.abs(th[:, None] - th) / 10.0)
    spheres = np.abs(((th[1:, None] - np.arange(0, 360, 45)[None, :]) + 180) % 360 - 180) < 100
    exact = order_stations(spheres, travel, 3)
    assert exact is not None and exact.method == HELD_KARP
    approx = order_stations(spheres, travel, 3, max_exact=10, time_limit_s=3.0)
    assert approx is not None and approx.method == LOCAL_SEARCH
    assert exact.travel_s - 1e-9 <= approx.travel_s <= 1.1 * exact.travel_s
    assert approx.lower_bound_s <= exact.travel_s + 1e-9
    assert approx.proven == (approx.lower_bound_s >= approx.travel_s - 1e-9)
    # too little memory for the exact DP also falls back to local search
    small = order_stations(spheres, travel, 3, memory_limit_bytes=held_karp_bytes(n) - 1)
    assert small is not None and small.method == LOCAL_SEARCH


def test_one_tree_bound_is_below_the_optimum_and_tight_on_tsplib() -> None:
    d = read_tsplib(shared_path("data", "tsplib", "gr17.tsp"))
    bound = one_tree_bound(d, 2085.0)
    assert 0.95 * 2085 <= bound <= 2085 + 1e-9


@pytest.mark.parametrize("seed", range(4))
def test_tour_fields_describe_the_order(seed: int) -> None:
    """Every field of a Tour says what it claims: the order is a feasible permutation,
    travel_s is that order's home → … → home time, the bound lies below it, proven means
    bound = travel = the brute-force optimum, and a local search's bound is still a bound."""
    from _brute import brute_orderer, order_ok, tour_time

    rng = np.random.default_rng(100 + seed)
    n = 7
    z, th = rng.uniform(0, 1500, n + 1), rng.uniform(-180, 180, n + 1)
    travel = np.maximum(np.abs(z[:, None] - z) / 100.0, np.abs(th[:, None] - th) / 10.0)
    spheres = rng.random((n, 6)) < 0.7
    spheres[0] = True
    best = brute_orderer(spheres, travel, 2)
    for tour in (order_stations(spheres, travel, 2), order_stations(spheres, travel, 2, max_exact=0)):
        assert best is not None and tour is not None and isinstance(tour, Tour)
        assert tour.order.dtype == np.int64 and sorted(tour.order.tolist()) == list(range(n))
        assert order_ok(spheres, tuple(tour.order.tolist()), 2)
        assert math.isclose(tour.travel_s, tour_time(travel, tuple(tour.order.tolist())), rel_tol=1e-12)
        assert tour.lower_bound_s <= best.travel_s + 1e-9 <= tour.travel_s + 2e-9
        assert tour.proven == math.isclose(tour.lower_bound_s, tour.travel_s, rel_tol=1e-9)
        if tour.method == HELD_KARP:
            assert tour.proven and math.isclose(tour.travel_s, best.travel_s, rel_tol=1e-12)
        else:
            assert tour.method == LOCAL_SEARCH


def test_held_karp_past_the_time_limit_falls_back_to_local_search() -> None:
    rng = np.random.default_rng(5)
    n = 18
    z, th = rng.uniform(0, 1500, n + 1), rng.uniform(-180, 180, n + 1)
    travel = np.maximum(np.abs(z[:, None] - z) / 100.0, np.abs(th[:, None] - th) / 10.0)
    spheres = np.ones((n, 5), dtype=bool)
    tour = order_stations(spheres, travel, 3, time_limit_s=1e-6)
    assert tour is not None and tour.method == LOCAL_SEARCH
    assert sorted(tour.order.tolist()) == list(range(n))
    exact = order_stations(spheres, travel, 3)
    assert exact is not None and exact.method == HELD_KARP
    assert tour.travel_s >= exact.travel_s - 1e-9 >= tour.lower_bound_s - 2e-9


def test_assignment_bound_is_the_least_derangement() -> None:
    """The assignment bound against brute force: the least Σ d(i, p(i)) over permutations
    without a fixed point (no node assigned to itself), ties and zero legs included."""
    rng = np.random.default_rng(8)
    for n in range(2, 8):
        for k in range(6):
            d = rng.random((n, n)) * 50 if k % 2 else np.round(rng.random((n, n)) * 3)
            best = min(sum(d[i, p[i]] for i in range(n)) for p in itertools.permutations(range(n))
                       if all(p[i] != i for i in range(n)))
            assert assignment_bound(d) == pytest.approx(best, abs=1e-9)


def test_assignment_bound_ends_on_the_travel_scipys_matching_loops_on() -> None:
    """The 22 × 22 travel of a planned cell (family seed 2, nacelle, 10 mm × 9°) on which
    scipy's min_weight_full_bipartite_matching (this bound's solver before) never returns:
    the bound ends (in a child process, stopped after 60 s) and is scipy's dense solver's
    least derangement (linear_sum_assignment, the diagonal priced out)."""
    import subprocess
    import sys

    from scipy.optimize import linear_sum_assignment

    path = Path(__file__).parent / "data" / "solve" / "assignment_22.csv"
    d = np.loadtxt(path, delimiter=",")
    code = ("import sys, numpy as np; from lrplan.solve.sequence import assignment_bound; "
            f"print(repr(assignment_bound(np.loadtxt({str(path)!r}, delimiter=','))))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                          check=True)
    w = d.copy()
    np.fill_diagonal(w, 1e9)
    rows, cols = linear_sum_assignment(w)
    assert float(done.stdout) == pytest.approx(float(d[rows, cols].sum()), abs=1e-9)


def test_min_cost_assignment_against_scipys_dense_solver() -> None:
    """The Hungarian method against scipy.optimize.linear_sum_assignment: the same least
    cost on random square matrices up to 40 × 40, ties (rounded entries) included, and a
    permutation each time."""
    from lrplan.solve.sequence import min_cost_assignment
    from scipy.optimize import linear_sum_assignment

    rng = np.random.default_rng(21)
    for n in (1, 2, 3, 9, 22, 40):
        for k in range(4):
            c = rng.random((n, n)) * 100 if k % 2 else np.round(rng.random((n, n)) * 4)
            cols = min_cost_assignment(c)
            assert sorted(cols.tolist()) == list(range(n))
            r, q = linear_sum_assignment(c)
            assert c[np.arange(n), cols].sum() == pytest.approx(c[r, q].sum(), abs=1e-9)

def test_held_karp_bounded_by_a_known_order_gives_the_same_order() -> None:
    """A known feasible order's travel (``upper_s``) only drops states: on cell-like
    (metric) travel, ties included (integer grid positions), and on non-metric matrices
    (no pruning then), the order and travel are those of the unbounded programme and of
    brute force; a wrong hint (below the optimum) never loses the order."""
    rng = np.random.default_rng(11)
    checked = 0
    for trial in range(90):
        n = int(rng.integers(3, 9))
        spheres, travel, n_s = random_instance(rng, n)
        if trial % 3 == 0:  # many equal travels: ties between orders
            z, th = rng.integers(0, 4, n + 1) * 100.0, rng.integers(-2, 3, n + 1) * 30.0
            travel = np.maximum(np.abs(z[:, None] - z) / 100.0, np.abs(th[:, None] - th) / 10.0)
        masks = sphere_masks(spheres)
        plain = held_karp(masks, travel, n_s)
        expect = brute_force(spheres, travel, n_s)
        assert (plain is None) == (expect is None)
        if plain is None:
            continue
        assert plain[1] == pytest.approx(expect, rel=1e-12)
        perms = np.array(list(itertools.permutations(range(n))))
        ok = orders_feasible(perms, masks, n_s)
        costs = tour_costs(perms[ok], travel)
        for upper in (plain[1], float(np.median(costs)), float(costs.max())):
            got = held_karp(masks, travel, n_s, upper_s=upper)
            assert got is not None and np.array_equal(got[0], plain[0]) and got[1] == plain[1]
            tour = order_stations(spheres, travel, n_s, upper_s=upper)
            assert tour is not None and np.array_equal(tour.order, plain[0]) and tour.travel_s == plain[1]
        low = order_stations(spheres, travel, n_s, upper_s=plain[1] * 0.5)   # a wrong hint
        assert low is not None and np.array_equal(low.order, plain[0])
        checked += int(is_metric(travel))
    assert checked >= 30  # the pruning really ran on many of them (metric matrices)


def dense_held_karp(spheres: np.ndarray, travel: np.ndarray, n_s: int) -> tuple[list[int], float] | None:
    """Algorithm 1 as written: a dense φ over every (subset, last station), plain loops, the
    predecessor of least index among equal sums (np.argmin's rule): the reference for the
    frontier tables and the tour bound of :func:`held_karp`."""
    n = spheres.shape[0]
    d_out, back = travel[1:, 1:], travel[1:, 0]
    phi = np.full((1 << n, n), np.inf)
    for k in range(n):
        if spheres[k].sum() >= n_s:
            phi[1 << k, k] = travel[0, k + 1]
    for b in range(1, 1 << n):
        seen = spheres[[k for k in range(n) if b >> k & 1]].any(axis=0)
        for i in range(n):
            if not b >> i & 1 and (seen & spheres[i]).sum() >= n_s:
                phi[b | 1 << i, i] = min(phi[b | 1 << i, i], float((phi[b] + d_out[:, i]).min()))
    full = (1 << n) - 1
    total = phi[full] + back
    last = int(np.argmin(total))
    if not np.isfinite(total[last]):
        return None
    order, mask, i = [last], full, last
    for _ in range(n - 1):
        mask ^= 1 << i
        i = int(np.argmin(phi[mask] + d_out[:, i]))
        order.append(i)
    return order[::-1], float(total[last])


def test_held_karp_tour_bound_and_frontier_tables_match_the_dense_programme() -> None:
    """The frontier tables and the bound on the rest of a tour (max over unvisited r of
    d(k, r) + d(r, home)) give the dense programme's order and travel bit for bit, on
    cell-like travel with many ties, one and two sphere words, hints from the optimum to
    the worst feasible order; the bound keeps fewer states than no bound."""
    rng = np.random.default_rng(25)
    fewer = feasible = 0
    for trial in range(40):
        n = int(rng.integers(6, 11))
        z, th = rng.integers(0, 5, n + 1) * 100.0, rng.integers(-3, 4, n + 1) * 15.0
        travel = np.maximum(np.abs(z[:, None] - z) / 80.0, np.abs(th[:, None] - th) / 7.5)
        n_spheres = 70 if trial % 4 == 0 else 6
        spheres = rng.random((n, n_spheres)) < (0.15 if n_spheres == 70 else 0.7)
        n_s = int(rng.integers(1, 4))
        want = dense_held_karp(spheres, travel, n_s)
        masks = sphere_masks(spheres)
        plain_stats: dict[str, int] = {}
        plain = held_karp(masks, travel, n_s, stats=plain_stats)
        assert (plain is None) == (want is None)
        if plain is None or want is None:
            continue
        feasible += 1
        assert plain[0].tolist() == want[0] and plain[1] == want[1]
        for upper in (want[1], want[1] * 1.1, 2.0 * float(travel.sum())):
            stats: dict[str, int] = {}
            got = held_karp(masks, travel, n_s, upper_s=upper, stats=stats)
            assert got is not None and got[0].tolist() == want[0] and got[1] == want[1]
            assert stats["states"] <= plain_stats["states"]
        tight: dict[str, int] = {}
        held_karp(masks, travel, n_s, upper_s=want[1], stats=tight)
        fewer += int(tight["states"] < plain_stats["states"])
    assert feasible >= 20 and fewer >= 0.8 * feasible   # the bound really prunes


def test_local_search_estimate_from_the_changed_legs_gives_the_same_descent() -> None:
    """On a symmetric matrix the descent sums in full only the moves whose travel, estimated
    from the legs they change (_move_edges), may improve: the estimate is each move's
    travel (to rounding), and the searches (orders, travels, orders evaluated) are those
    of the full sums on every move, on cell-like travel with ties and on Euclidean travel."""
    from lrplan.solve.sequence import _LocalSearch, _moves

    rng = np.random.default_rng(28)
    for trial in range(24):
        n = int(rng.integers(8, 27))
        if trial % 2:
            z, th = rng.integers(0, 26, n + 1) * 100.0, rng.integers(-12, 12, n + 1) * 15.0
            travel = np.maximum(np.abs(z[:, None] - z) / 80.0, np.abs(th[:, None] - th) / 7.5)
        else:
            xy = rng.random((n + 1, 2)) * 1000.0
            travel = np.sqrt(((xy[:, None] - xy[None]) ** 2).sum(-1))
        masks = sphere_masks(rng.random((n, 8)) < 0.6)
        n_s = int(rng.integers(1, 3))
        runs = []
        for full_sums in (False, True):
            ls = _LocalSearch(masks, travel, n_s, np.random.default_rng(3), 60 * n ** 3)
            assert ls.edges is not None
            if full_sums:
                ls.edges = None
            runs.append((ls.run(-np.inf, 10), ls.evaluated))
        (a, used_a), (b, used_b) = runs
        assert used_a == used_b and (a is None) == (b is None)
        if a is not None and b is not None:
            assert np.array_equal(a[0], b[0]) and a[1] == b[1]
        order = rng.permutation(n)
        ls = _LocalSearch(masks, travel, n_s, rng, 1)
        cost = tour_costs(order[None], travel)[0]
        moves = order[_moves(n)]
        est = ls.estimate(order, cost, 0, moves.shape[0])
        assert np.allclose(est, tour_costs(moves, travel), rtol=1e-12, atol=0.0)
    asym = rng.uniform(1.0, 20.0, (10, 10))
    assert _LocalSearch(sphere_masks(np.ones((9, 4), bool)), asym, 1, rng, 1).edges is None


def test_is_metric() -> None:
    z = np.array([0.0, 300.0, 100.0])
    d = np.abs(z[:, None] - z) / 100.0
    assert is_metric(d)
    d[0, 1] = d[1, 0] = 10.0  # longer than going through node 2
    assert not is_metric(d)


def test_insertions_feasible_is_orders_feasible_on_every_insertion() -> None:
    """The N_s rule of every order ``rest`` with one row inserted, without building them,
    against orders_feasible on each of those orders (one and two sphere words, N_s 1-3)."""
    rng = np.random.default_rng(11)
    checked = feasible = 0
    for _ in range(300):
        n_words, n = int(rng.integers(1, 3)), 24
        masks = sphere_masks(rng.random((n, 64 * n_words)) < rng.uniform(0.03, 0.2))
        n_s, k = int(rng.integers(1, 4)), int(rng.integers(0, 7))
        rest, new = rng.choice(n, k, replace=False), rng.integers(0, n, 6)
        got = insertions_feasible(masks[rest], masks[new], n_s)
        assert got.shape == (k + 1, new.size)
        for p in range(k + 1):
            orders = np.array([np.concatenate([rest[:p], [c], rest[p:]]) for c in new], dtype=np.int64)
            want = orders_feasible(orders, masks, n_s)
            assert np.array_equal(got[p], want)
            checked += want.size
            feasible += int(want.sum())
    assert 0 < feasible < checked
