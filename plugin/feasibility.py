"""Feasibility under the N_s-sphere rule (MODEL.md; the paper's Appendix B, Algorithm 2).

A station set is feasible when it can be ordered so that the first station sees
≥ N_s spheres and every later one shares ≥ N_s spheres with the union of all spheres
seen before it. Feasibility depends only on the *distinct* sphere sets of the stations,
so rows are deduplicated first and all starts are grown at once (one row each).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]

SEEN_BY_NONE = "seen by no configuration"
UNREACHABLE = "seen only from configurations that no sphere chain can reach"
SEPARATE_CHAIN = ("seen only from configurations whose sphere chain cannot join the "
                  "chain of the program's other stations")


def distinct_rows(spheres: BoolArray) -> tuple[BoolArray, IntArray]:
    """Distinct sphere sets (u, S) and, per input row, its index among them (n,)."""
    sp = np.asarray(spheres, dtype=bool)
    if sp.shape[0] == 0:
        return sp.reshape(0, sp.shape[1]), np.zeros(0, dtype=np.int64)
    uniq, inverse = np.unique(sp, axis=0, return_inverse=True)
    return uniq, inverse.reshape(-1).astype(np.int64)


def grow(starts: BoolArray, spheres: BoolArray, n_s: int) -> BoolArray:
    """Algorithm 2 from several starts at once.

    starts:  (r, u) bool, the initial stations of each run (rows of ``spheres``)
    spheres: (u, S) bool
    Returns (r, u) bool: the stations each run includes once nothing more can be added
    (a station joins when it shares ≥ n_s spheres with the union of the included ones).
    """
    sp = spheres.astype(np.int32)
    included = np.asarray(starts, dtype=bool).copy()
    while True:
        union = (included.astype(np.int32) @ sp) > 0           # (r, S)
        shared = union.astype(np.int32) @ sp.T                 # (r, u)
        grown = included | (shared >= n_s)
        if (grown == included).all():
            return included
        included = grown


def _start_rows(spheres: BoolArray, n_s: int) -> IntArray:
    return np.flatnonzero(spheres.sum(axis=1) >= n_s)


def is_feasible(spheres_of_set: BoolArray, n_s: int) -> bool:
    """Can these stations (m, S) all be visited in some order under the N_s rule?"""
    uniq, _ = distinct_rows(spheres_of_set)
    u = uniq.shape[0]
    if u == 0:
        return True
    starts = _start_rows(uniq, n_s)
    if starts.size == 0:
        return False
    init = np.zeros((starts.size, u), dtype=bool)
    init[np.arange(starts.size), starts] = True
    return bool(grow(init, uniq, n_s).all(axis=1).any())


def clusters(spheres_of_set: BoolArray, n_s: int) -> IntArray:
    """Cluster label (m,) of each station: connected components of "shares ≥ n_s spheres".

    Inside a cluster every station can follow the others, so a cluster joins a chain
    as soon as one of its stations does.
    """
    sp = np.asarray(spheres_of_set, dtype=bool)
    m = sp.shape[0]
    if m == 0:
        return np.zeros(0, dtype=np.int64)
    linked = (sp.astype(np.int32) @ sp.T.astype(np.int32)) >= n_s
    np.fill_diagonal(linked, True)
    label = np.arange(m, dtype=np.int64)
    while True:  # min-label propagation: at most the component diameter rounds
        new = np.where(linked, label[None, :], m).min(axis=1)
        if (new == label).all():
            break
        label = new
    _, dense = np.unique(label, return_inverse=True)
    return dense.reshape(-1).astype(np.int64)


def is_feasible_clusters(spheres_of_set: BoolArray, n_s: int) -> bool:
    """Algorithm 2 on merged clusters (same answer as :func:`is_feasible`).

    A cluster is added when one of its stations shares ≥ n_s spheres with the union;
    it then brings the union of all its stations' spheres.
    """
    sp = np.asarray(spheres_of_set, dtype=bool)
    m = sp.shape[0]
    if m == 0:
        return True
    lab = clusters(sp, n_s)
    k = int(lab.max()) + 1
    member = np.zeros((k, m), dtype=bool)
    member[lab, np.arange(m)] = True
    cl_spheres = (member.astype(np.int32) @ sp.astype(np.int32)) > 0     # (k, S)
    can_start = (member & (sp.sum(axis=1) >= n_s)[None, :]).any(axis=1)
    starts = np.flatnonzero(can_start)
    if starts.size == 0:
        return False
    included = np.zeros((starts.size, k), dtype=bool)
    included[np.arange(starts.size), starts] = True
    spi = sp.astype(np.int32)
    while True:
        union = (included.astype(np.int32) @ cl_spheres.astype(np.int32)) > 0
        station_ok = (union.astype(np.int32) @ spi.T) >= n_s              # (r, m)
        grown = included | ((station_ok.astype(np.int32) @ member.T.astype(np.int32)) > 0)
        if grown.all(axis=1).any():
            return True
        if (grown == included).all():
            return False
        included = grown


def closures(spheres: BoolArray, n_s: int) -> BoolArray:
    """The distinct maximal feasible station sets: (K, N) bool.

    Every feasible set lies in the closure of its first station (Algorithm 2 over all
    configurations from that start), so these closures are all the maximal ones.
    """
    sp = np.asarray(spheres, dtype=bool)
    n = sp.shape[0]
    uniq, inv = distinct_rows(sp)
    starts = _start_rows(uniq, n_s)
    if starts.size == 0:
        return np.zeros((0, n), dtype=bool)
    init = np.zeros((starts.size, uniq.shape[0]), dtype=bool)
    init[np.arange(starts.size), starts] = True
    reach = np.unique(grow(init, uniq, n_s), axis=0)
    # keep only maximal ones (a closure inside another is not maximal)
    ri = reach.astype(np.int32)
    inside = (ri @ ri.T) == ri.sum(axis=1)[:, None]         # inside[a, b]: a ⊆ b
    strictly = inside & ~np.eye(len(reach), dtype=bool)
    maximal = reach[~strictly.any(axis=1)]
    return maximal[:, inv]


def reachable_configurations(spheres: BoolArray, n_s: int) -> BoolArray:
    """(N,) bool: configurations that some feasible station sequence can contain."""
    cl = closures(spheres, n_s)
    if cl.shape[0] == 0:
        return np.zeros(np.asarray(spheres).shape[0], dtype=bool)
    return np.asarray(cl.any(axis=0), dtype=bool)


def order_feasible(spheres_in_order: BoolArray, n_s: int) -> bool:
    """Does this visiting order obey the N_s rule exactly as MODEL.md states it?"""
    sp = np.asarray(spheres_in_order, dtype=bool)
    if sp.shape[0] == 0:
        return True
    if sp[0].sum() < n_s:
        return False
    seen = np.logical_or.accumulate(sp, axis=0)
    return bool(((sp[1:] & seen[:-1]).sum(axis=1) >= n_s).all())


def greedy_order(spheres_of_set: BoolArray, n_s: int) -> IntArray | None:
    """Some feasible visiting order (positions), or None: Algorithm 2 replayed one by one."""
    sp = np.asarray(spheres_of_set, dtype=bool)
    m = sp.shape[0]
    if m == 0:
        return np.zeros(0, dtype=np.int64)
    counts = sp.sum(axis=1)
    for start in np.argsort(-counts, kind="stable"):
        if counts[start] < n_s:
            break
        order = [int(start)]
        used = np.zeros(m, dtype=bool)
        used[start] = True
        union = sp[start].copy()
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


@dataclass
class Reach:
    """What sphere chains allow: the configurations a program may use and the features it
    must cover, with the reason for every feature it cannot cover."""

    allowed: BoolArray          # (N,) configurations of the chosen chain(s)
    target: BoolArray           # (F,) features to cover
    unreachable: dict[int, str]
    closures: int                # how many maximal chains there are
    reachable_configurations: int  # configurations in some chain


def reach(coverage: BoolArray, spheres: BoolArray, n_s: int) -> Reach:
    """The maximal sphere chains (closures) and what they can cover.

    A program lies within one chain's closure. If no single chain sees every feature that
    some chain sees, the chain that sees the most is kept and the rest are reported as
    SEPARATE_CHAIN.
    """
    cov = np.asarray(coverage, dtype=bool)
    n_conf, n_feat = cov.shape
    seen = cov.any(axis=0)
    unreachable = {int(k): SEEN_BY_NONE for k in np.flatnonzero(~seen)}
    cl = closures(spheres, n_s)
    if cl.shape[0] == 0:
        unreachable.update({int(k): UNREACHABLE for k in np.flatnonzero(seen)})
        return Reach(np.zeros(n_conf, dtype=bool), np.zeros(n_feat, dtype=bool),
                     dict(sorted(unreachable.items())), 0, 0)
    by_chain = (cl.astype(np.int32) @ cov.astype(np.int32)) > 0            # (K, F)
    reach_feat = by_chain.any(axis=0)
    unreachable.update({int(k): UNREACHABLE for k in np.flatnonzero(seen & ~reach_feat)})
    full = by_chain[:, reach_feat].all(axis=1)
    if full.any():
        allowed = cl[full].any(axis=0)
    else:  # no single chain sees everything: keep the chain that sees most
        k = int(np.argmax(by_chain.sum(axis=1)))
        allowed = cl[(by_chain == by_chain[k]).all(axis=1)].any(axis=0)
        unreachable.update({int(f): SEPARATE_CHAIN for f in np.flatnonzero(reach_feat & ~by_chain[k])})
    target = np.asarray(cov[allowed].any(axis=0), dtype=bool)
    return Reach(np.asarray(allowed, dtype=bool), target, dict(sorted(unreachable.items())),
                 int(cl.shape[0]), int(cl.any(axis=0).sum()))


def unreachable_features(coverage: BoolArray, spheres: BoolArray, n_s: int) -> dict[int, str]:
    """Feature index → reason, for features no feasible program can cover."""
    return reach(coverage, spheres, n_s).unreachable
