"""Brute force over all subsets and all orders, for the solver tests (tiny instances only)."""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from lrplan.model.kinematics import Motion


def order_ok(sph: np.ndarray, order: tuple[int, ...], n_s: int) -> bool:
    """The N_s rule exactly as docs/model.md states it (union of all spheres measured so far)."""
    if not order:
        return True
    if sph[order[0]].sum() < n_s:
        return False
    seen = sph[order[0]].copy()
    for c in order[1:]:
        if (sph[c] & seen).sum() < n_s:
            return False
        seen |= sph[c]
    return True


def feasible_sets(sph: np.ndarray, n_s: int) -> set[int]:
    """Every station set (bitmask) that some order visits under the rule: the prefixes
    reachable from the empty program by adding one station at a time."""
    n = sph.shape[0]
    frontier, found = [0], {0}
    while frontier:
        nxt = []
        for used in frontier:
            order = [c for c in range(n) if used >> c & 1]
            seen = sph[order].any(axis=0) if order else np.zeros(sph.shape[1], dtype=bool)
            for c in range(n):
                if used >> c & 1:
                    continue
                ok = sph[c].sum() >= n_s if not order else (sph[c] & seen).sum() >= n_s
                if ok and (used | 1 << c) not in found:
                    found.add(used | 1 << c)
                    nxt.append(used | 1 << c)
        frontier = nxt
    return found


def members(mask: int, n: int) -> list[int]:
    return [c for c in range(n) if mask >> c & 1]


def coverable_target(cov: np.ndarray, sph: np.ndarray, n_s: int) -> np.ndarray:
    """Features some feasible station set covers."""
    union = 0
    for mask in feasible_sets(sph, n_s):
        union |= mask
    idx = members(union, cov.shape[0])
    return cov[idx].any(axis=0) if idx else np.zeros(cov.shape[1], dtype=bool)


def feasible_set(sph: np.ndarray, sub: tuple[int, ...], n_s: int) -> bool:
    return any(order_ok(sph, p, n_s) for p in itertools.permutations(sub))


def min_stations(cov: np.ndarray, sph: np.ndarray, n_s: int, target: np.ndarray) -> int | None:
    """Fewest stations of a feasible set covering ``target`` (None: no single set does)."""
    n = cov.shape[0]
    best = None
    for mask in feasible_sets(sph, n_s):
        idx = members(mask, n)
        covers = cov[idx].any(axis=0)[target].all() if idx else not target.any()
        if covers and (best is None or len(idx) < best):
            best = len(idx)
    return best


def minimal_instance(cov: np.ndarray, sph: np.ndarray, n_s: int) -> tuple[np.ndarray, int] | None:
    """The coverable features' columns of ``cov`` and the fewest stations covering them
    (None when no feasible set covers them, or none is needed)."""
    target = coverable_target(cov, sph, n_s)
    m = min_stations(cov, sph, n_s, target)
    return (cov[:, target], m) if m else None


def rule_programs(spheres: np.ndarray, n_s: int, m: int) -> np.ndarray:
    """(k, m) every ordered program of m distinct configurations (rows of ``spheres``) whose
    order keeps the N_s rule."""
    return np.array([o for o in itertools.permutations(range(len(spheres)), m)
                     if order_ok(spheres, o, n_s)], dtype=np.int64).reshape(-1, m)


def tour_time(travel: np.ndarray, order: tuple[int, ...]) -> float:
    nodes = [0] + [k + 1 for k in order] + [0]
    return float(sum(travel[a, b] for a, b in zip(nodes[:-1], nodes[1:], strict=True)))


def min_cycle(cov: np.ndarray, sph: np.ndarray, n_s: int, target: np.ndarray, m: int,
              motion: Motion) -> float:
    """Shortest travel + calibration over all minimal sets and all their feasible orders."""
    best = np.inf
    for sub in itertools.combinations(range(cov.shape[0]), m):
        if not cov[list(sub)][:, target].any(axis=0).all():
            continue
        travel = motion.travel(np.array(sub))
        calib = sph[list(sub)].sum() * motion.time_per_sphere_s
        for perm in itertools.permutations(range(m)):
            order = tuple(sub[p] for p in perm)
            if order_ok(sph, order, n_s):
                best = min(best, tour_time(travel, perm) + calib)
    return best


@dataclass
class BruteTour:
    order: np.ndarray
    travel_s: float
    lower_bound_s: float
    proven: bool
    method: str = "brute"


def brute_orderer(spheres: np.ndarray, travel: np.ndarray, n_s: int, *,
                  time_limit_s: float = 10.0) -> BruteTour | None:
    """The shortest feasible order by trying all permutations (≤ 8 stations)."""
    n = spheres.shape[0]
    best, arg = np.inf, None
    for perm in itertools.permutations(range(n)):
        if order_ok(spheres, perm, n_s):
            t = tour_time(travel, perm)
            if t < best:
                best, arg = t, perm
    if arg is None:
        return None
    return BruteTour(np.array(arg, dtype=np.int64), best, best, True)


def random_instance(rng: np.random.Generator, n_max: int = 10
                    ) -> tuple[np.ndarray, np.ndarray, int, Motion]:
    n = int(rng.integers(4, n_max + 1))
    s = int(rng.integers(4, 8))
    f = int(rng.integers(3, 12))
    n_s = int(rng.integers(2, 4))
    sph = rng.random((n, s)) < rng.uniform(0.45, 0.85)
    cov = rng.random((n, f)) < rng.uniform(0.15, 0.5)
    motion = Motion(rng.uniform(0, 1000, n), rng.uniform(-180, 180, n), home_z_mm=0.0,
                    home_theta_deg=0.0, speed_mm_s=100.0, speed_deg_s=10.0,
                    time_per_sphere_s=float(rng.choice([0.0, 2.0])), time_per_point_s=0.5)
    return cov, sph, n_s, motion


def coverable_instances(rng: np.random.Generator, tries: int, n_max: int = 10
                        ) -> Iterator[tuple[np.ndarray, np.ndarray, int, Motion]]:
    """Of ``tries`` random instances, those with a feature some rule-abiding program covers,
    their columns cut to the coverable features."""
    for _ in range(tries):
        cov, sph, n_s, motion = random_instance(rng, n_max=n_max)
        target = coverable_target(cov, sph, n_s)
        if target.any():
            yield cov[:, target], sph, n_s, motion


# ------------------------------------------------------------------ test-only helpers
# (moved out of the package: only the tests use them)

def clusters(spheres_of_set: np.ndarray, n_s: int) -> np.ndarray:
    """Cluster label (m,) of each station: connected components of "shares ≥ n_s spheres"."""
    from scipy.sparse.csgraph import connected_components

    sp = np.asarray(spheres_of_set, dtype=bool)
    if sp.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    linked = (sp.astype(np.int32) @ sp.T.astype(np.int32)) >= n_s
    _, labels = connected_components(linked, directed=False)
    return np.asarray(labels, dtype=np.int64)


def is_feasible_clusters(spheres_of_set: np.ndarray, n_s: int) -> bool:
    """Algorithm 2 on merged clusters (an independent check of lrplan's is_feasible)."""
    sp = np.asarray(spheres_of_set, dtype=bool)
    m = sp.shape[0]
    if m == 0:
        return True
    lab = clusters(sp, n_s)
    k = int(lab.max()) + 1
    member = np.zeros((k, m), dtype=bool)
    member[lab, np.arange(m)] = True
    cl_spheres = (member.astype(np.int32) @ sp.astype(np.int32)) > 0
    starts = np.flatnonzero((member & (sp.sum(axis=1) >= n_s)[None, :]).any(axis=1))
    if starts.size == 0:
        return False
    included = np.zeros((starts.size, k), dtype=bool)
    included[np.arange(starts.size), starts] = True
    while True:
        union = (included.astype(np.int32) @ cl_spheres.astype(np.int32)) > 0
        station_ok = (union.astype(np.int32) @ sp.T.astype(np.int32)) >= n_s
        grown = included | ((station_ok.astype(np.int32) @ member.T.astype(np.int32)) > 0)
        if grown.all(axis=1).any():
            return True
        if (grown == included).all():
            return False
        included = grown


def order_feasible(spheres_in_order: np.ndarray, n_s: int) -> bool:
    """Does this visiting order obey the N_s rule exactly as docs/model.md states it?"""
    return order_ok(np.asarray(spheres_in_order, dtype=bool),
                    tuple(range(np.asarray(spheres_in_order).shape[0])), n_s)


def greedy_order(spheres_of_set: np.ndarray, n_s: int) -> np.ndarray | None:
    """Some feasible visiting order (positions), or None: Algorithm 2 replayed one by one."""
    sp = np.asarray(spheres_of_set, dtype=bool)
    m = sp.shape[0]
    if m == 0:
        return np.zeros(0, dtype=np.int64)
    counts = sp.sum(axis=1)
    for start in np.argsort(-counts, kind="stable"):
        if counts[start] < n_s:
            break
        order, used, union = [int(start)], np.zeros(m, dtype=bool), sp[start].copy()
        used[start] = True
        while not used.all():
            ok = ~used & ((sp & union).sum(axis=1) >= n_s)
            if not ok.any():
                break
            nxt = int(np.flatnonzero(ok)[0])
            order.append(nxt)
            used[nxt] = True
            union |= sp[nxt]
        if used.all():
            return np.array(order, dtype=np.int64)
    return None


def read_orlib(path: str | object) -> tuple[np.ndarray, np.ndarray]:
    """An OR-Library set-cover file → (coverage (n_columns, m_rows) bool, costs (n,))."""
    from pathlib import Path

    from lrplan.errors import FormatError

    try:
        tokens = np.array(Path(str(path)).read_text().split(), dtype=np.int64)
    except (OSError, ValueError) as exc:
        raise FormatError(f"cannot read an OR-Library set-cover file: {exc}", where=str(path),
                          hint="expected whitespace-separated integers: m n, costs, rows") from exc
    m, n = int(tokens[0]), int(tokens[1])
    cost = tokens[2:2 + n].astype(np.float64)
    cov = np.zeros((n, m), dtype=bool)
    pos = 2 + n
    for r in range(m):  # rows are variable-length: a loop over the file's rows
        k = int(tokens[pos])
        cov[tokens[pos + 1:pos + 1 + k] - 1, r] = True
        pos += 1 + k
    return cov, cost


def travel_times(cell: object, z_a: np.ndarray, theta_a: np.ndarray, z_b: np.ndarray,
                 theta_b: np.ndarray) -> np.ndarray:
    """d(i, k) between configurations a and b of a cell, in seconds: (len(a), len(b))."""
    from lrplan.model.kinematics import pairwise_travel

    return pairwise_travel(z_a, theta_a, z_b, theta_b, speed_mm_s=cell.track.speed_mm_s,  # type: ignore[attr-defined]
                           speed_deg_s=cell.turntable.speed_deg_s,  # type: ignore[attr-defined]
                           continuous=cell.turntable.continuous)  # type: ignore[attr-defined]
