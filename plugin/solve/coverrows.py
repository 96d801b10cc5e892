"""Which candidate configurations can be a station of a minimal program.

A program with the minimal station count m is a covering set X of m configurations. A
configuration c is in such a set only if the features c does not see can be covered by
m − 1 others: when the set cover number of F ∖ F(c) is ≥ m, no minimal program has c,
and a bound over minimal programs (the N_s-rule tour bound of
:mod:`lrplan.solve.chainfloor`) may leave c out. Rows of few features (bridges of the
sphere chain, rows that see nothing to cover) are the ones this drops when the plain set
cover already needs m stations; a tour through them is shorter than any minimal program's.

The test runs per distinct feature set (a "type") and propagates both ways:

* a type that holds the private features of a station of a known m-set (the features
  only that station sees there) can replace it: it is in, and so is every superset;
* a type whose remainder needs ≥ m rows (a set-cover MIP on the remainder, dominated rows
  dropped, solved to optimality) is out, and so is every subset (a subset's remainder
  is larger).

Effort is counted: at most ``max_tests`` MIPs (default :func:`test_limit`), each with a
node limit; a type left untested, or a MIP that stops on its node limit, stays in (only
leaving a row in can lower the bound, so the bound stays valid). Same input, same rows.

Where the plain set cover needs fewer than m rows (the N_s rule costs stations) this test
keeps every row; :func:`chain_rows` then keeps the sphere rule: per (feature set, sphere
set) type, the chain MIP with the row forced in decides whether some N_s-feasible covering
set of ≤ m rows holds it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..arrays import BoolArray, FloatArray, IntArray
from .bits import pack_rows
from .bounds import cover_mip
from .mip import Mip

TESTS_PER_STATION = 3     # set-cover MIPs per station of the minimal program (see test_limit)
MIP_NODES = 200           # branch-and-bound nodes of one test


def level_limit(m: int) -> int:
    """Fewest-spheres MIPs (:func:`fewest_spheres`) for m stations: m // 2 + 1."""
    return max(1, m) // 2 + 1


def test_limit(m: int) -> int:
    """Set-cover MIPs the filter may solve for m stations: TESTS_PER_STATION · m."""
    return TESTS_PER_STATION * max(1, m)


@dataclass
class CoverRows:
    """``keep`` (n,): rows that may be a station of a minimal program; the counts."""

    keep: BoolArray
    types: int
    tests: int
    dropped: int
    by_duals: int = 0     # of the tests, those the whole LP's duals decided (no LP or MIP)


def _contains(words: NDArray[np.uint64], need: NDArray[np.uint64]) -> BoolArray:
    """(k, n) bool: row j of ``words`` (n, W) holds every bit of need[t] (k, W)."""
    ok = np.ones((need.shape[0], words.shape[0]), dtype=bool)
    for w in range(words.shape[1]):
        ok &= (need[:, w, None] & ~words[None, :, w]) == 0
    return ok


def _replaceable(words: NDArray[np.uint64], types: BoolArray, x: IntArray) -> BoolArray:
    """(k,) bool: the types that hold the private features (those no other member sees)
    of some member of the covering set ``x`` (type indices, ≤ m of them): swapped in for
    that member they keep the cover, so each is in a covering set of ≤ m rows."""
    sub = types[x]
    private = sub & (sub.sum(axis=0) == 1)[None, :]
    return np.asarray(_contains(words, pack_rows(private)).any(axis=0), dtype=bool)


def greedy_words(words: NDArray[np.uint64], todo: NDArray[np.uint64]) -> IntArray:
    """:func:`~.bounds.greedy_cover` with unit costs over bit-packed rows: the same cover of
    the features ``todo`` (W,) by the rows ``words`` (n, W), its picks (the first of the most
    new features) and its redundant-row removal alike, by popcounts of whole words instead
    of an (n, F) slice and product per call."""
    todo = todo & np.bitwise_or.reduce(words, axis=0)
    want = todo.copy()
    chosen: list[int] = []
    while todo.any():
        gain = np.bitwise_count(words & todo[None]).sum(axis=1, dtype=np.int64)
        i = int(np.argmax(np.where(gain > 0, gain, -1)))
        chosen.append(i)
        todo = todo & ~words[i]
    sel = np.array(chosen, dtype=np.int64)
    # a row is redundant when every wanted feature it sees is seen by another row still
    # chosen (then the rest covers what the set covers): per feature, the rows seeing it
    seen = np.unpackbits((words[sel] & want[None]).view(np.uint8), axis=1, bitorder="little").astype(bool)
    count = seen.sum(axis=0)
    keep = np.ones(sel.size, dtype=bool)
    for j in range(sel.size):                  # unit costs: in the order chosen (greedy_cover's)
        if (count[seen[j]] >= 2).all():
            keep[j] = False
            count -= seen[j]
    return np.sort(sel[keep])


def cover_duals(cov: BoolArray) -> tuple[float, FloatArray | None]:
    """:func:`cover_lp`'s value and a feasible solution y (F,) of the LP's dual: y ≥ 0
    and Σ_{f ∈ r} y_f ≤ 1 for every row r of ``cov`` (n, F), so that for any subset S of
    the columns Σ_{f ∈ S} y_f bounds the rows of every cover of S from below (weak
    duality: y restricted to S is feasible for S's LP). y: HiGHS's row duals, clipped at 0
    and scaled down until every row's load is ≤ 1 in float arithmetic (HiGHS's
    tolerances leave ~1e-9 over); None when the LP is not solved to optimality."""
    if cov.shape[1] == 0:
        return 0.0, np.zeros(0)
    rows = np.flatnonzero(cov.any(axis=1))
    lp = cover_mip(cov[rows], np.ones(rows.size), integer=False)
    res = lp.solve(3600.0)   # an LP of a few hundred columns: the time is only a stop
    if res.status == "interrupted":
        raise KeyboardInterrupt
    if res.status == "infeasible":
        return np.inf, None
    if res.status != "optimal":
        return 0.0, None
    sol = lp.h.getSolution()
    y = np.clip(np.asarray(sol.row_dual, dtype=np.float64), 0.0, None)
    if not sol.dual_valid or y.shape != (cov.shape[1],):
        return float(res.value), None
    load = float((cov[rows].astype(np.float64) @ y).max(initial=0.0))
    if load > 1.0:
        y = y / (load * (1.0 + 1e-12))
    return float(res.value), y


def cover_lp(cov: BoolArray) -> float:
    """The LP relaxation of the set cover of the columns of ``cov`` (each seen by some
    row): a lower bound on the rows of every cover (∞ when HiGHS proves none)."""
    return cover_duals(cov)[0]


# an LP value above size + this proves no cover of ≤ size rows: well above HiGHS's LP
# tolerances (1e-7 per row), so a value reported a hair high never proves a wrong "none"
LP_MARGIN = 1e-3


def cover_within(cov: BoolArray, size: int, lp_first: bool = False
                 ) -> tuple[bool | None, IntArray | None]:
    """Whether the columns of ``cov`` (each seen by some row) have a cover of ≤ ``size``
    rows: (True, such a cover) / (False, None) when none exists (proven) / (None, None)
    when the MIP stopped on its node limit first. ``lp_first``: the LP relaxation
    (:func:`cover_lp`) first, a proof of "none" when it exceeds ``size`` (the MIP then
    not run: about a fifth of its time)."""
    if cov.shape[1] == 0:
        return True, np.zeros(0, dtype=np.int64)
    if size <= 0 or not cov.any(axis=0).all():
        return False, None
    if lp_first and cover_lp(cov) > size + LP_MARGIN:
        return False, None
    rows = np.flatnonzero(cov.any(axis=1))    # HiGHS's presolve drops dominated, equal ones
    n = rows.size
    mip = cover_mip(cov[rows], np.ones(n), integer=True)
    mip.add_bool_rows(np.ones((1, n), dtype=bool), 0.0, float(size))
    mip.h.setOptionValue("mip_max_nodes", MIP_NODES)
    mip.h.setOptionValue("mip_max_improving_sols", 1)     # any cover within size will do
    res = mip.solve(3600.0)   # the node limit bounds it; the time is only a stop
    if res.status == "interrupted":      # Ctrl-C inside HiGHS: the caller stops with its bound
        raise KeyboardInterrupt
    if res.x is not None and res.value <= size + 0.5:
        return True, rows[res.x > 0.5]
    if res.status == "infeasible":
        return False, None
    return None, None


#: with ``useful_rows``, the forecast's margin: the tests go on while the rows kept could get
#: under it dropping this many times as many rows a test as they have so far (see below)
FORECAST_RATE = 2.0


def _hopeless(start: int, kept: int, tests: int, limit: int, useful_rows: int) -> bool:
    """Whether the tests left (of ``limit``, ``tests`` done, ≥ 1), each dropping
    ``FORECAST_RATE`` × the rows a test has dropped so far (from ``start`` to ``kept``),
    could not bring the rows kept to ``useful_rows``."""
    return kept - FORECAST_RATE * (start - kept) / tests * (limit - tests) > useful_rows


def minimal_cover_rows(cov: BoolArray, m: int, known: list[IntArray],
                       max_tests: int | None = None, useful_rows: int | None = None) -> CoverRows:
    """The rows of ``cov`` (n, F) that may be a station of a covering set of m rows.

    ``known``: covering sets of m rows (row indices), each a certificate that the rows
    able to replace one of its stations are in. ``max_tests``: set-cover MIPs at most
    (default :func:`test_limit`). ``useful_rows``: the most rows the caller can use (the
    tour bound runs on at most ``chainfloor.WORK_PER_NODE``): once a quarter of the tests
    are done, they stop when the rows kept, dropping ``FORECAST_RATE`` × as many rows a test
    as the tests so far have, could not get under it with the tests left (a forecast of
    effort only: a row untested stays in, so the rows kept stay valid; the same input, the
    same rows).
    """
    n = cov.shape[0]
    if cov.shape[1] == 0 or n == 0:              # nothing to cover: any row may be a station
        return CoverRows(np.ones(n, dtype=bool), int(n > 0), 0, 0)
    limit = test_limit(m) if max_tests is None else int(max_tests)
    words, first, inv = np.unique(pack_rows(cov), axis=0, return_index=True, return_inverse=True)
    inv = inv.reshape(-1)
    types = cov[first]
    k = types.shape[0]
    state = np.zeros(k, dtype=np.int8)         # 0 untested, 1 in, -1 out
    for x in known:
        x = np.unique(inv[np.asarray(x, dtype=np.int64)])
        if x.size <= m and types[x].any(axis=0).all():
            state[_replaceable(words, types, x)] = 1
    inside = _contains(words, words)           # inside[a, b]: type b holds type a
    # a cover may take maximal types only (a row inside another is replaceable by it)
    maximal = np.flatnonzero(inside.sum(axis=1) == 1)
    tests = 0
    every = pack_rows(np.ones((1, cov.shape[1]), dtype=bool))[0]
    maximal_words = words[maximal]
    # a type's remainder has an LP of at least the whole one's − 1 (the type covers the
    # rest at x = 1): where the whole LP leaves less than one row of room below m, the LP
    # often proves a remainder needs ≥ m rows alone (the industrial example: 30 of 33
    # tests), so each test tries it first; elsewhere it never can and is not tried.
    # The whole LP's duals y decide many of those tests with no LP or MIP of their own:
    # the remainder of type t needs ≥ Σ_{f ∉ t} y_f rows (y is feasible for its LP too), a
    # bound under the remainder's own LP, so a type it puts out is one that test puts out
    # (counted as a test: the same tests in the same order, the same rows kept)
    whole, y = cover_duals(types[maximal])
    lp_first = whole > m - 1 + LP_MARGIN
    rest_lp = (float(y.sum()) - types.astype(np.float64) @ y if y is not None and lp_first
               else np.zeros(k))
    by_duals = 0
    # the fewest features first (the row that sees nothing decides everything when the
    # plain set cover needs fewer than m rows), then the most
    order = np.argsort(types.sum(axis=1), kind="stable")
    kept = n
    for t in np.concatenate([order[:1], order[1:][::-1]]).tolist():
        if tests >= limit:
            break     # untested and in are both kept: a certificate now changes no row kept
        if useful_rows is not None and kept > useful_rows and 4 * tests >= limit:
            kept = int((state >= 0)[inv].sum())
            if _hopeless(n, kept, tests, limit, useful_rows):
                break
        if state[t] != 0:
            continue
        rest = ~types[t]
        cover = maximal[greedy_words(maximal_words, every & ~words[t])]   # a quick certificate: in
        found: IntArray | None = None
        if cover.size <= m - 1:
            out: bool | None = False
            found = np.union1d(cover, [t])
        elif rest_lp[t] > m - 1 + LP_MARGIN:
            tests += 1
            by_duals += 1
            out = True
        else:
            tests += 1
            within, got = cover_within(types[maximal][:, rest], m - 1, lp_first)
            out = None if within is None else not within
            if got is not None:
                found = np.union1d(maximal[got], [t])
        if out is True:
            state[inside[:, t] & (state == 0)] = -1        # its subsets: out too
        elif out is False:
            state[inside[t] & (state == 0)] = 1            # its supersets: in
            if found is not None:
                state[_replaceable(words, types, found) & (state == 0)] = 1
    keep = (state >= 0)[inv]
    return CoverRows(keep, int(k), tests, int(n - keep.sum()), by_duals)


def fewest_spheres(cov: BoolArray, spheres: IntArray, keep: BoolArray, m: int,
                   max_tests: int | None = None) -> tuple[FloatArray, int]:
    """(n,): per row kept, a lower bound on the spheres of every covering set of m rows
    that holds it (∞ for rows not kept), and the MIPs solved.

    A row c of such a set X leaves X ∖ {c}: m − 1 rows covering F ∖ F(c), each seeing at
    least as many spheres as the fewest of its feature set's rows. Solved exactly (min
    spheres over covers of ≤ m − 1 rows, the rows short of m − 1 counted at the fewest
    spheres of any row) for the maximal feature sets among the rows kept (at most
    ``max_tests``, default :func:`level_limit`, fewest features first: their rest is the
    largest, so they exclude most); a row inside one gets
    that value, which its own set can only exceed; a row inside none solved, (m − 1) times
    the fewest spheres of any row.
    """
    n = cov.shape[0]
    out = np.full(n, np.inf)
    if n == 0 or not keep.any():
        return out, 0
    limit = level_limit(m) if max_tests is None else int(max_tests)
    words, first, inv = np.unique(pack_rows(cov), axis=0, return_index=True, return_inverse=True)
    inv = inv.reshape(-1)
    types = cov[first]
    fewest = np.full(types.shape[0], np.iinfo(np.int64).max, dtype=np.int64)
    np.minimum.at(fewest, inv, np.asarray(spheres, dtype=np.int64))
    low = int(np.min(spheres))
    kept_types = np.unique(inv[keep])
    inside = _contains(words[kept_types], words[kept_types])      # among the kept types
    top = kept_types[inside.sum(axis=1) == 1]
    top = top[np.argsort(types[top].sum(axis=1), kind="stable")][:limit]
    rest_value = np.full(types.shape[0], float(low * max(0, m - 1)))
    hold = _contains(words, words[top])                           # (top, all types): holds
    for i, t in enumerate(top.tolist()):
        value = _fewest_cover(types, fewest, ~types[t], m - 1, low)
        ok = hold[i]
        rest_value[ok] = np.maximum(rest_value[ok], value)
    out[keep] = np.asarray(spheres, dtype=np.float64)[keep] + rest_value[inv[keep]]
    return out, int(top.size)


def _fewest_cover(types: BoolArray, fewest: IntArray, rest: BoolArray, size: int, low: int) -> float:
    """A lower bound on Σ spheres of ``size`` rows covering the columns ``rest`` (the
    rows' fewest spheres per feature set; rows short of ``size`` at ``low`` each)."""
    if size < 0:
        return np.inf
    if not rest.any():
        return float(low * size)
    rows = np.flatnonzero(types[:, rest].any(axis=1))
    k = rows.size
    mip = cover_mip(types[rows][:, rest], (fewest[rows] - low).astype(np.float64), integer=True)
    mip.add_bool_rows(np.ones((1, k), dtype=bool), 0.0, float(size))
    mip.h.setOptionValue("mip_max_nodes", MIP_NODES)
    res = mip.solve(3600.0)   # the node limit bounds it; the time is only a stop
    if res.status == "interrupted":
        raise KeyboardInterrupt
    if res.status == "infeasible":
        return np.inf
    bound = res.value if res.status == "optimal" else res.bound
    return float(max(0.0, bound) + low * size) if np.isfinite(bound) else float(low * size)


def chain_rows(cov: BoolArray, sph: BoolArray, n_s: int, m: int, keep: BoolArray,
               known: list[IntArray], max_tests: int | None = None,
               useful_rows: int | None = None) -> CoverRows:
    """The rows of ``keep`` that may be a station of an N_s-feasible covering set of ≤ m
    rows: the set cover test of :func:`minimal_cover_rows` with the sphere rule kept.

    Per distinct (feature set, sphere set) type among the kept rows, the chain MIP of
    :class:`lrplan.solve.methods.chains.ChainModel` (every chain cut up front) with the
    row forced in, on the rows no other row dominates (a station of a feasible set can be
    swapped for a row that sees its features and its spheres: the order stays feasible,
    and a row there twice is kept once), ≤ m stations. Infeasible: the type is out, and
    every type inside it (features and spheres) too. A feasible set found, or one of
    ``known``, puts in each type that holds a member's spheres and its private features.
    At most ``max_tests`` MIPs (default :func:`test_limit`), most features first, each
    ≤ ``MIP_NODES`` nodes; a type untested or stopped stays in. With too many spheres
    for the cuts up front, no test: ``keep`` as given. ``useful_rows``: the tests stop on
    the forecast of :func:`minimal_cover_rows`.
    """
    from .methods.chains import MAX_UPFRONT_CUTS, all_sphere_sets
    from .reduce import dominated_rows

    n = cov.shape[0]
    keep = np.asarray(keep, dtype=bool)
    cuts = all_sphere_sets(sph, n_s, max_sets=MAX_UPFRONT_CUTS) if n else None
    if cuts is None or cov.shape[1] == 0 or not keep.any():
        return CoverRows(keep.copy(), 0, 0, int(n - keep.sum()))
    limit = test_limit(m) if max_tests is None else int(max_tests)
    both = np.concatenate([cov, sph], axis=1)
    words, first, inv = np.unique(pack_rows(both), axis=0, return_index=True, return_inverse=True)
    inv = inv.reshape(-1)
    state = np.zeros(first.size, dtype=np.int8)          # 0 untested, 1 in, -1 out
    state[np.setdiff1d(np.arange(first.size), inv[keep])] = -1
    inside = _contains(words, words)                     # inside[a, b]: type b holds type a
    free = np.flatnonzero(~dominated_rows(both))         # the other stations of a test
    for x in known:
        _certify(cov, sph, n_s, m, words, inv, state, np.asarray(x, dtype=np.int64))
    tests = 0
    # the most features first: an infeasible one puts out every type inside it
    order = np.argsort(-cov[first].sum(axis=1), kind="stable")
    start = kept_now = int(keep.sum())
    for t in order.tolist():
        if tests >= limit:
            break
        if useful_rows is not None and kept_now > useful_rows and 4 * tests >= limit:
            kept_now = int((keep & (state >= 0)[inv]).sum())
            if _hopeless(start, kept_now, tests, limit, useful_rows):
                break
        if state[t] != 0:
            continue
        tests += 1
        out, found = _forced_chain(cov, sph, n_s, m, cuts, free, int(first[t]))
        if out:
            state[inside[:, t] & (state == 0)] = -1      # the types inside it: out too
        elif found is not None:
            _certify(cov, sph, n_s, m, words, inv, state, found)
    kept = keep & (state >= 0)[inv]
    return CoverRows(kept, int(first.size), tests, int(n - kept.sum()))


def _certify(cov: BoolArray, sph: BoolArray, n_s: int, m: int, words: NDArray[np.uint64],
             inv: IntArray, state: NDArray[np.int8], x: IntArray) -> None:
    """Mark in the types able to replace a member of ``x`` when it is an N_s-feasible
    covering set of ≤ m rows (each type holding a member's spheres and the features only
    that member sees there); anything else certifies nothing."""
    from .feasibility import is_feasible

    x = np.unique(x)
    if x.size == 0 or x.size > m or not cov[x].any(axis=0).all() or not is_feasible(sph[x], n_s):
        return
    sub = cov[x]
    private = sub & (sub.sum(axis=0) == 1)[None, :]
    need = pack_rows(np.concatenate([private, sph[x]], axis=1))
    ok = _contains(words, need).any(axis=0)
    state[ok & (state == 0)] = 1


def _add_cuts(mip: Mip, sph: BoolArray, n_s: int, cuts: BoolArray, k: int) -> None:
    """The chain cuts of every sphere set in ``cuts`` (K, S) at once, as
    :meth:`lrplan.solve.methods.chains.ChainModel.add_cut` adds them one by one (x: columns
    0..k−1, y: k..2k−1; a column z_W each): z_W ≥ x_i for i outside In(W), and
    Σ_{B(W)} x − z_W − Σ_{In(W)} y ≥ −1."""
    n_cuts = cuts.shape[0]
    z0 = mip.add_columns(np.zeros(n_cuts), np.zeros(n_cuts), np.ones(n_cuts))
    outside = (sph[None, :, :] & ~cuts[:, None, :]).any(axis=2)          # (K, k)
    bridge = outside & ((sph[None, :, :] & cuts[:, None, :]).sum(axis=2) >= n_s)
    w, i = np.nonzero(outside)
    rr = np.arange(w.size)
    mip.add_triplets(np.concatenate([rr, rr]), np.concatenate([i, z0 + w]),
                     np.concatenate([np.ones(w.size), -np.ones(w.size)]), w.size, -np.inf, 0.0)
    bw, bi = np.nonzero(bridge)
    iw, ii = np.nonzero(~outside)
    mip.add_triplets(np.concatenate([bw, np.arange(n_cuts), iw]),
                     np.concatenate([bi, z0 + np.arange(n_cuts), k + ii]),
                     np.concatenate([np.ones(bw.size), -np.ones(n_cuts), -np.ones(iw.size)]),
                     n_cuts, -1.0, np.inf)


def _forced_chain(cov: BoolArray, sph: BoolArray, n_s: int, m: int, cuts: BoolArray,
                  free: IntArray, c: int) -> tuple[bool, IntArray | None]:
    """(out, a set found): whether no N_s-feasible covering set of ≤ m rows of ``free``
    and ``c`` holds ``c`` (proven), else such a set if the MIP found one."""
    from .methods.chains import ChainModel

    rows = np.union1d(free, [c]).astype(np.int64)
    j = int(np.searchsorted(rows, c))
    k = rows.size
    model = ChainModel(cov[rows], sph[rows], n_s)
    mip = model.mip
    _add_cuts(mip, sph[rows], n_s, cuts, k)
    mip.add_triplets(np.zeros(1, dtype=np.int64), np.array([j]), np.ones(1), 1, 1.0, 1.0)
    mip.add_triplets(np.zeros(k, dtype=np.int64), np.arange(k), np.ones(k), 1, 0.0, float(m))
    mip.h.setOptionValue("mip_max_nodes", MIP_NODES)
    mip.h.setOptionValue("mip_max_improving_sols", 1)     # any feasible set will do
    res = mip.solve(3600.0)   # the node limit bounds it; the time is only a stop
    if res.status == "interrupted":
        raise KeyboardInterrupt
    if res.status == "infeasible":
        return True, None
    if res.x is None:
        return False, None
    return False, rows[res.x[:k] > 0.5]
