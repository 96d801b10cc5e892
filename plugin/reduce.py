"""Pruning (MODEL.md step 2): dominated configurations and implied features.

A configuration i is dropped when another ī has F(i) ⊆ F(ī) and S(i) ⊆ S(ī) (ties keep
the lowest index): replacing i by ī in any program keeps it feasible (ī shares at least
the spheres i shares) and covering. A feature k is dropped when its covering set
contains another feature's: covering that one covers k too. Both keep the optimum.
Subset tests run on bit-packed rows (uint64 words), blocked over rows.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from .feasibility import reachable_configurations

log = logging.getLogger(__name__)

BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]

_BLOCK_BYTES = 32 * 2**20


@dataclass
class Problem:
    """A pruned problem and the way back to the original indices.

    coverage (n, f) / spheres (n, S): the pruned matrices; conf_index (n,) and
    feature_index (f,) the original configuration / feature of each row / column.
    uncoverable: original features no configuration covers (dropped, to be reported).
    unreachable: original features seen only from configurations no sphere chain
    reaches (dropped when ``n_s`` was given).
    """

    coverage: BoolArray
    spheres: BoolArray
    conf_index: IntArray
    feature_index: IntArray
    n_conf_before: int
    n_feat_before: int
    uncoverable: IntArray
    unreachable: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    stats: dict[str, int] = field(default_factory=dict)

    @property
    def n_conf(self) -> int:
        return int(self.coverage.shape[0])

    @property
    def n_feat(self) -> int:
        return int(self.coverage.shape[1])


def pack_rows(rows: BoolArray) -> NDArray[np.uint64]:
    """Bool (n, b) → (n, W) uint64 words (zero padded)."""
    rows = np.asarray(rows, dtype=bool)
    n, b = rows.shape
    nbytes = max(8, -(-b // 64) * 8)
    packed = np.zeros((n, nbytes), dtype=np.uint8)
    if b:
        p = np.packbits(rows, axis=1)
        packed[:, :p.shape[1]] = p
    return packed.view(np.uint64)


def dominated_rows(rows: BoolArray) -> BoolArray:
    """(n,) bool: rows that are a subset of another row (identical rows: all but the first).

    Blocked over rows; within a block the candidate pairs (i, j) with |i| ≤ |j| are
    tested word by word (i & ~j == 0), densely for the first words, then only on the
    pairs still standing (most pairs fail on the first words).
    """
    words = pack_rows(rows)
    n, w = words.shape
    out = np.zeros(n, dtype=bool)
    if n < 2:
        return out
    count = np.bitwise_count(words).sum(axis=1, dtype=np.int64)
    not_words = ~words
    step = max(1, _BLOCK_BYTES // max(1, n * 8))
    for start in range(0, n, step):  # blocks of rows, vectorized inside
        me = np.arange(start, min(n, start + step))
        a = words[me]
        cand = count[None, :] >= count[me][:, None]
        cand[np.arange(me.size), me] = False
        k = 0
        while k < w and cand.any():
            cand &= (a[:, k, None] & not_words[None, :, k]) == 0
            k += 1
            if cand.mean() < 0.02:
                break
        ia, jb = np.nonzero(cand)
        ok = np.ones(ia.size, dtype=bool)
        for kk in range(k, w):  # the remaining words, on the surviving pairs only
            ok &= (a[ia, kk] & not_words[jb, kk]) == 0
        i_row = me[ia]
        # i ⊆ j: drop i if j is strictly larger, or equal (same count) and comes first
        drop = ok & ((count[jb] > count[i_row]) | (jb < i_row))
        out[i_row[drop]] = True
    return out


def reduce(coverage: BoolArray, spheres: BoolArray, *, keep_for_travel: bool = False,
           n_s: int | None = None, max_rounds: int = 20) -> Problem:
    """Prune configurations and features without changing the minimal station count.

    coverage (N, F) and spheres (N, S) bool. With ``keep_for_travel`` no configuration is
    dropped by dominance (a dominated one may give shorter travel). With ``n_s`` the
    configurations no sphere chain can reach are dropped first and the features only
    they see are listed in ``Problem.unreachable``.
    """
    cov = np.asarray(coverage, dtype=bool)
    sph = np.asarray(spheres, dtype=bool)
    if cov.ndim != 2 or sph.ndim != 2 or cov.shape[0] != sph.shape[0]:
        from .errors import SolverError

        raise SolverError(f"coverage {cov.shape} and spheres {sph.shape} must be 2-D with one "
                          "row per configuration", hint="pass Visibility.coverage and .spheres")
    n0, f0 = cov.shape
    conf = np.arange(n0, dtype=np.int64)
    feat = np.arange(f0, dtype=np.int64)
    stats = {"dominated_configurations": 0, "implied_features": 0,
             "unreachable_configurations": 0}

    seen = cov.any(axis=0)
    uncoverable = feat[~seen]
    unreachable = np.zeros(0, dtype=np.int64)
    if n_s is not None:
        reach = reachable_configurations(sph, n_s)
        stats["unreachable_configurations"] = int((~reach).sum())
        unreachable = feat[seen & ~cov[reach].any(axis=0)]
        conf = conf[reach]
        feat = feat[cov[reach].any(axis=0)]
    else:
        feat = feat[seen]
    c = cov[np.ix_(conf, feat)]
    s = sph[conf]

    for _ in range(max_rounds):
        changed = False
        if c.shape[1] > 1:
            # feature k implied when C_F(l) ⊆ C_F(k): the *superset* column is dropped
            cols = np.ascontiguousarray(c.T)
            implied = _implied(cols)
            if implied.any():
                stats["implied_features"] += int(implied.sum())
                c, feat = c[:, ~implied], feat[~implied]
                changed = True
        if not keep_for_travel and c.shape[0] > 1:
            dom = dominated_rows(np.concatenate([c, s], axis=1))
            if dom.any():
                stats["dominated_configurations"] += int(dom.sum())
                keep = ~dom
                c, s, conf = c[keep], s[keep], conf[keep]
                changed = True
        if not changed:
            break
    log.info("pruned %d → %d configurations, %d → %d features", n0, len(conf), f0, len(feat))
    return Problem(c, s, conf, feat, n0, f0, uncoverable, unreachable, stats)


def _implied(cols: BoolArray) -> BoolArray:
    """(f,) bool: columns that are a superset of another column (ties: all but the first)."""
    # k is implied if some l has cols[l] ⊆ cols[k]: the "dominated" test on complements
    return dominated_rows(~cols) if cols.shape[1] else np.zeros(cols.shape[0], dtype=bool)
