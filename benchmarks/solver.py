"""Benchmark of the exact methods: the paper's computational study rebuilt.

Instances (``--family paper``, the default): the example cell generator with shielded
spheres (``example_cells.generate_cell(seed, "custom", features=388 + extra,
sphere_shields=True)``: a guard plate behind each sphere, so each is seen over a limited
θ window, a station sees typically 3 of the 6, and the set cover often cannot be ordered
under the N_s rule, as in the paper's industrial cell) with 388 base features plus 233,
388 or 543 more (621, 776, 931 features; a new seed is a new random panel and feature
set), N_z × N_θ = 20 × 20 sampling, visibility by ``lrplan.visibility.engine.compute_visibility``.
``--family open``: the same cells without shields (every station sees 4-6 spheres: the
rule never binds). ``--family hard``: :func:`hard_instance` (random visibility windows).
``--family harder``: the same with 776 features on a 150 × 150 grid (≥ 3,000
configurations left after pruning; the JSON's ``set_cover_not_feasible`` counts the
instances where the 3-sphere rule binds); per method the median and worst time and gap.
``--synthetic``: a synthetic random geometric model instead (:func:`synthetic_instance`,
documented there); the JSON then says ``"instances": "synthetic"``.

Shared and excluded from every method's time: building the cell, visibility, and
:func:`prepare` (the largest sphere chain's configurations and dominance pruning; the
flow does these once for any method). Inside each method's time: everything it needs to
prove optimality from those matrices. ``--start none`` (default): the method gets the
matrices only (the slot models compute their set-cover bound and run the paper's slot
strategy; "chains" enumerates or falls back to its bound and cuts). ``--start greedy``:
the set cover and the greedy program are computed inside each method's clock and handed
to it (the same start for all). Each timing is the median of ``--runs`` runs.

    python benchmarks/solver.py [--json] [--quick] [--runs 3] [--limit 300]
                                [--methods chains active_after active_once]
                                [--family paper|open|hard|harder] [--start none|greedy]
                                [--no-prune] [--tradeoff]
                                [--cycle [--baseline OLD.json] [--save-instances DIR]]

``--cycle``: the second objective on the same cells (see :func:`cycle_study`).
``--quick``: 3 instances (one per size), 60 s limit. ``--tradeoff``: stations and
computing time vs samples per axis (10, 20, 30, 40) and vs Δ (30°, 35°, 40°, 45°) with
the default method. ``--no-prune`` hands the methods the unpruned reachable matrices
(a harder test of the models). Targets: "chains" proves every instance optimal in
≤ 60 s and its median time is ≥ 10× below ActiveAfter's. The JSON's
``set_cover_not_feasible`` summarises the instances where the set cover cannot be
ordered (where a method has more to do than confirm the set-cover bound).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from baseline import baseline_s  # benchmarks/baseline.py (this script's folder)
from lrplan.solve import methods
from lrplan.solve.bounds import set_cover
from lrplan.solve.feasibility import closures, is_feasible
from lrplan.solve.reduce import reduce

N_S = 3
BASE_FEATURES = 388
EXTRAS = (233, 388, 543)
HARDER_FEATURES = 776      # --family harder: 776 features on a 150 × 150 grid, so that
HARDER_AXIS = 150          # ≥ 3,000 configurations are left after pruning


# --------------------------------------------------------------------------- instances

def synthetic_instance(seed: int, n_features: int, n_axis: int = 20, delta_deg: float = 40.0,
                       n_spheres: int = 6, facing_deg: float = 115.0
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Coverage (N, F) and spheres (N, S) from a random geometric model (no meshes).

    A part = vertical cylinder, radius 400 mm, height 1000 mm, on a table turning θ in
    [-180°, 180°) (n_axis steps); the sensor at 1800 mm from the axis, height z in
    [0, 1500] mm (n_axis steps). Features: random points on the side (normals outward,
    tilted up to ±40°) and on top. A feature is covered when its incidence is ≤ Δ and
    the beam misses three random posts (radius 60 mm, on the table). Spheres: on a ring
    of radius 650 mm at heights 300-1400 mm; seen when they face the sensor within ±facing_deg (115°) and
    the beam misses the part cylinder and the posts.
    """
    rng = np.random.default_rng(seed)
    th = np.radians(-180.0 + 360.0 * np.arange(n_axis) / n_axis)
    z = np.linspace(0.0, 1500.0, n_axis)
    zg, tg = np.meshgrid(z, th, indexing="ij")
    zz, tt = zg.ravel(), tg.ravel()
    # sensor in the table frame: rotate the fixed sensor by −θ
    src = np.stack([1800.0 * np.cos(-tt), 1800.0 * np.sin(-tt), zz], axis=1)      # (N, 3)
    side = rng.random(n_features) < 0.8
    phi = rng.uniform(-np.pi, np.pi, n_features)
    h = np.where(side, rng.uniform(50.0, 950.0, n_features), 1000.0)
    r = np.where(side, 400.0, rng.uniform(0.0, 380.0, n_features))
    pts = np.stack([r * np.cos(phi), r * np.sin(phi), h], axis=1)
    tilt = np.radians(rng.uniform(-40.0, 40.0, n_features))
    nrm = np.where(side[:, None],
                   np.stack([np.cos(phi) * np.cos(tilt), np.sin(phi) * np.cos(tilt),
                             np.sin(tilt)], axis=1),
                   np.array([0.0, 0.0, 1.0]))
    posts = np.stack([rng.uniform(-550, 550, 3), rng.uniform(-550, 550, 3)], axis=1)
    posts = posts[np.hypot(posts[:, 0], posts[:, 1]) > 480.0] if len(posts) else posts

    def blocked(p0: np.ndarray, p1: np.ndarray, cx: float, cy: float, rad: float,
                top: float) -> np.ndarray:
        d = p1 - p0
        fx, fy = p0[..., 0] - cx, p0[..., 1] - cy
        a = d[..., 0] ** 2 + d[..., 1] ** 2
        b = 2 * (fx * d[..., 0] + fy * d[..., 1])
        c = fx ** 2 + fy ** 2 - rad ** 2
        disc = b * b - 4 * a * c
        ok = disc > 0
        sq = np.sqrt(np.where(ok, disc, 0.0))
        t1 = (-b - sq) / np.maximum(2 * a, 1e-12)
        t2 = (-b + sq) / np.maximum(2 * a, 1e-12)
        lo, hi = np.maximum(t1, 1e-6), np.minimum(t2, 1 - 1e-3)
        # z along the beam at lo and hi: blocked when some part of [lo, hi] is below top
        zlo = p0[..., 2] + lo * d[..., 2]
        zhi = p0[..., 2] + hi * d[..., 2]
        return ok & (lo < hi) & (np.minimum(zlo, zhi) <= top)

    s_ = src[:, None, :]
    dvec = s_ - pts[None]
    dist = np.linalg.norm(dvec, axis=2)
    cos_inc = (dvec * nrm[None]).sum(axis=2) / dist
    cov = cos_inc >= np.cos(np.radians(delta_deg))
    p1 = np.broadcast_to(pts[None], dvec.shape)
    for cx, cy in posts:
        cov &= ~blocked(np.broadcast_to(s_, dvec.shape), p1, cx, cy, 60.0, 1100.0)
    ang = np.radians(np.arange(n_spheres) * 360.0 / n_spheres + rng.uniform(-15, 15, n_spheres))
    sc = np.stack([650 * np.cos(ang), 650 * np.sin(ang), rng.uniform(300, 1400, n_spheres)],
                  axis=1)
    outward = np.stack([np.cos(ang), np.sin(ang), np.zeros(n_spheres)], axis=1)
    dv = s_ - sc[None]
    facing = (dv * outward[None]).sum(axis=2) / np.linalg.norm(dv, axis=2) > np.cos(np.radians(facing_deg))
    q1 = np.broadcast_to(sc[None], dv.shape)
    q0 = np.broadcast_to(s_, dv.shape)
    sph = facing & ~blocked(q0, q1, 0.0, 0.0, 400.0, 1000.0)
    for cx, cy in posts:
        sph &= ~blocked(q0, q1, cx, cy, 60.0, 1100.0)
    return cov, sph


def hard_instance(seed: int, n_features: int, n_axis: int = 20, n_spheres: int = 6,
                  window_deg: float = 90.0, drop: float = 0.15) -> tuple[np.ndarray, np.ndarray]:
    """A family where the sphere rule binds (``--family hard``): random visibility windows.

    Sphere j (at a random angle and height) is seen from θ within ±window_deg of its
    angle and |z − height| < 1000 mm, less a random 15 % drop; so a station sees 0-4
    spheres and the set cover often cannot be ordered. Feature k (random angle and
    height) is seen within ±15-45° and ±150-500 mm of them, less a random 20 % drop.
    """
    rng = np.random.default_rng(seed)
    th = -180.0 + 360.0 * np.arange(n_axis) / n_axis
    zs = np.linspace(0.0, 1500.0, n_axis)
    zg, tg = np.meshgrid(zs, th, indexing="ij")
    zz, tt = zg.ravel(), tg.ravel()
    ang = np.arange(n_spheres) * 360.0 / n_spheres + rng.uniform(-20, 20, n_spheres)
    hgt = rng.uniform(0, 1500, n_spheres)
    dth = np.abs((tt[:, None] - ang[None, :] + 180.0) % 360.0 - 180.0)
    sph = (dth <= window_deg) & (np.abs(zz[:, None] - hgt[None, :]) < 1000.0) & \
        (rng.random((tt.size, n_spheres)) > drop)
    fa, fh = rng.uniform(-180, 180, n_features), rng.uniform(0, 1500, n_features)
    wa, wh = rng.uniform(15, 45, n_features), rng.uniform(150, 500, n_features)
    dfa = np.abs((tt[:, None] - fa[None, :] + 180.0) % 360.0 - 180.0)
    cov = (dfa <= wa[None, :]) & (np.abs(zz[:, None] - fh[None, :]) <= wh[None, :]) & \
        (rng.random((tt.size, n_features)) > 0.2)
    return cov, sph


def generated_instance(seed: int, n_features: int, n_axis: int = 20,
                       delta_deg: float | None = None, shields: bool = False
                       ) -> tuple[np.ndarray, np.ndarray, int]:
    """Coverage and spheres of the example cell generator.

    ``shields``: the generator's ``sphere_shields`` option (guard plates behind the
    spheres, so each is seen over a limited θ window and the N_s rule binds).
    """
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))  # the example-cell generator
    from example_cells import generate_cell
    from lrplan.model.kinematics import grid
    from lrplan.visibility.engine import compute_visibility

    cell = generate_cell(seed, "custom", features=n_features, sphere_shields=shields)
    if delta_deg is not None:
        cell = dataclasses.replace(cell, features=[
            dataclasses.replace(f, max_incidence_deg=float(delta_deg)) for f in cell.features])
    conf = grid(cell, n_z=n_axis, n_theta=n_axis)
    vis = compute_visibility(cell, conf)
    return vis.coverage, vis.spheres, int(cell.n_s)


def make_instance(kind: str, seed: int, n_features: int, n_axis: int = 20,
                  delta_deg: float | None = None) -> tuple[np.ndarray, np.ndarray, int]:
    if kind in ("generated", "shielded"):
        return generated_instance(seed, n_features, n_axis, delta_deg, kind == "shielded")
    if kind == "hard":
        cov, sph = hard_instance(seed, n_features, n_axis)
        return cov, sph, N_S
    cov, sph = synthetic_instance(seed, n_features, n_axis,
                                  40.0 if delta_deg is None else delta_deg)
    return cov, sph, N_S


def instance_kind() -> str:
    """The study's instances: the package's cell generator (``--synthetic``: the model)."""
    return "generated"


# --------------------------------------------------------------------------- solving

def prepare(cov: np.ndarray, sph: np.ndarray, n_s: int, prune: bool
            ) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """The matrices a method receives in the flow: one reachable chain, pruned."""
    t = time.perf_counter()
    cl = closures(sph, n_s)
    if cl.shape[0] == 0:
        cl = np.zeros((1, cov.shape[0]), dtype=bool)
    by_chain = (cl.astype(np.int32) @ cov.astype(np.int32)) > 0
    k = int(np.argmax(by_chain.sum(axis=1)))
    allowed = cl[(by_chain == by_chain[k]).all(axis=1)].any(axis=0)
    c, s = cov[allowed][:, cov[allowed].any(axis=0)], sph[allowed]
    info: dict[str, Any] = {"configurations": int(cov.shape[0]), "features": int(cov.shape[1]),
                            "coverable": int(c.shape[1])}
    if prune:
        p = reduce(c, s)
        c, s = p.coverage, p.spheres
    info.update({"n_conf": int(c.shape[0]), "n_feat": int(c.shape[1]),
                 "prepare_s": time.perf_counter() - t})
    return c, s, info


def run_method(name: str, c: np.ndarray, s: np.ndarray, n_s: int, limit_s: float,
               start: str = "none") -> tuple[float, Any]:
    """One timed run from the pruned matrices, all of the method's work inside the clock.

    start "none": the method gets the matrices only and computes whatever it uses itself
    (the slot models their set-cover bound and slot strategy, "chains" its enumeration or
    its bound and cuts). start "greedy": the set cover and the greedy program are computed
    inside the clock and handed to the method (the same start for every method).
    """
    t, cpu = time.perf_counter(), time.process_time()
    cover, inc = None, None
    if start == "greedy":
        cover = set_cover(c, time_limit_s=limit_s)
        inc = methods.initial_program(c, s, n_s, cover)
    left = max(limit_s - (time.perf_counter() - t), 0.01)
    res = methods.get(name)(c, s, n_s, time_limit_s=left, cover=cover, incumbent=inc)
    res.stats["cpu_s"] = time.process_time() - cpu   # HiGHS's threads included (one process)
    return time.perf_counter() - t, res


def timed(name: str, c: np.ndarray, s: np.ndarray, n_s: int, limit_s: float,
          runs: int, start: str = "none") -> tuple[float, Any]:
    times, res = [], None
    for r in range(runs):
        dt, res = run_method(name, c, s, n_s, limit_s, start)
        times.append(dt)
        if r == 0 and dt > 5.0:  # slow: one run is representative enough
            break
    return statistics.median(times), res


def study(args: argparse.Namespace, kind: str) -> dict[str, Any]:
    seeds_all = list(range(1 if args.quick else args.instances))
    harder = args.family == "harder"
    groups = [(HARDER_FEATURES - BASE_FEATURES, seeds_all)] if harder else \
        [(e, seeds_all) for e in EXTRAS]
    n_axis = HARDER_AXIS if harder else 20
    per: dict[str, list[dict[str, Any]]] = {m: [] for m in args.methods}
    rows: list[dict[str, Any]] = []
    for extra, seeds in groups:
        for seed in seeds:
            t = time.perf_counter()
            cov, sph, n_s = make_instance(kind, 1000 * extra + seed, BASE_FEATURES + extra, n_axis)
            build_s = time.perf_counter() - t
            c, s, info = prepare(cov, sph, n_s, not args.no_prune)
            cover = set_cover(c, time_limit_s=args.limit)
            row: dict[str, Any] = {"extra": extra, "seed": seed, "build_s": build_s, **info,
                                   "set_cover": cover.value, "set_cover_s": cover.seconds,
                                   "set_cover_feasible": bool(
                                       len(cover.chosen) and is_feasible(s[cover.chosen], n_s))}
            for m in args.methods:
                sec, res = timed(m, c, s, n_s, args.limit, args.runs, args.start)
                rec = {"seconds": sec, "stations": res.value, "bound": res.bound,
                       "proven": res.proven, "status": res.status,
                       "proof": res.stats.get("proof", ""),
                       # CPU seconds of the last run (the wall time above suffers the load)
                       "cpu_s": res.stats.get("cpu_s", 0.0),
                       # no program at all: the whole gap (100 %)
                       "gap": 0.0 if res.proven else 1.0 if res.value <= 0 else
                       max(0.0, (res.value - res.bound) / res.value)}
                per[m].append(rec)
                row[m] = rec
            rows.append(row)
            log.info("extra %d seed %d: %s", extra, seed,
                     {m: (row[m]["stations"], round(row[m]["seconds"], 3)) for m in args.methods})
    summary: dict[str, Any] = {}
    base = per.get("active_after")
    for m, recs in per.items():
        secs = [r["seconds"] for r in recs]
        out: dict[str, Any] = {"instances": len(recs),
                               "proven": sum(bool(r["proven"]) for r in recs),
                               "median_s": statistics.median(secs), "mean_s": statistics.mean(secs),
                               "max_s": max(secs),
                               "median_gap": statistics.median(r["gap"] for r in recs),
                               "worst_gap": max(r["gap"] for r in recs)}
        if base is not None:
            out["speedup_vs_active_after"] = (statistics.median(r["seconds"] for r in base)
                                              / max(statistics.median(secs), 1e-9))
            out["median_ratio_vs_active_after"] = statistics.median(
                b["seconds"] / max(r["seconds"], 1e-9) for b, r in zip(base, recs, strict=True))
            out["same_optimum_as_active_after"] = all(
                r["stations"] == b["stations"] for b, r in zip(base, recs, strict=True)
                if r["proven"] and b["proven"])
        summary[m] = out
    # the instances where the set cover cannot be ordered under the N_s rule: the only
    # ones where a method has more to do than confirm the set-cover bound
    hard = [i for i, r in enumerate(rows) if not r["set_cover_feasible"]]
    needing: dict[str, Any] = {"instances": len(hard), "share": len(hard) / max(len(rows), 1)}
    if hard:
        for m in per:
            needing[m] = {"median_s": statistics.median(per[m][i]["seconds"] for i in hard),
                          "max_s": max(per[m][i]["seconds"] for i in hard),
                          "proven": sum(bool(per[m][i]["proven"]) for i in hard)}
            if base is not None:
                needing[m]["speedup_vs_active_after"] = (
                    statistics.median(base[i]["seconds"] for i in hard)
                    / max(needing[m]["median_s"], 1e-9))
    return {"methods": summary, "set_cover_not_feasible": needing, "per_instance": rows}


def cycle_instance(seed: int, n_features: int, shields: bool = True) -> tuple[Any, ...]:
    """A study cell as the flow sees it: coverage, spheres, N_s and its Motion."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))  # the example-cell generator
    from example_cells import generate_cell
    from lrplan.model.kinematics import grid, motion_of
    from lrplan.visibility.engine import compute_visibility

    cell = generate_cell(seed, "custom", features=n_features, sphere_shields=shields)
    conf = grid(cell, n_z=20, n_theta=20)
    vis = compute_visibility(cell, conf)
    return vis.coverage, vis.spheres, int(cell.n_s), motion_of(cell, conf)


def cycle_study(args: argparse.Namespace) -> dict[str, Any]:
    """The second objective on the study's cells: the whole solve (default method), its
    cycle time, bound and gap; ``work_s`` = travel + calibration (what the station choice
    and order change; measuring is fixed by the features). With ``--baseline FILE`` (the
    JSON of an earlier run, e.g. an older lrplan) each instance's work_s is compared."""
    from lrplan.solve.flow import solve

    seeds = list(range(1 if args.quick else args.instances))
    rows: list[dict[str, Any]] = []
    for extra in EXTRAS:
        for seed in seeds:
            cov, sph, n_s, motion = cycle_instance(1000 * extra + seed, BASE_FEATURES + extra)
            if args.save_instances:
                np.savez_compressed(f"{args.save_instances}/cycle-{extra}-{seed}.npz", cov=cov,
                                    sph=sph, n_s=n_s, z=motion.z_mm, theta=motion.theta_deg,
                                    motion=np.array([motion.home_z_mm, motion.home_theta_deg,
                                                     motion.speed_mm_s, motion.speed_deg_s,
                                                     float(motion.continuous),
                                                     motion.time_per_sphere_s,
                                                     motion.time_per_point_s]),
                                    points=motion.points_per_feature)
            t = time.perf_counter()
            sol = solve(cov, sph, n_s, motion, time_limit_s=args.limit)
            rows.append({"extra": extra, "seed": seed, "seconds": time.perf_counter() - t,
                         "stations": sol.n_stations, "stations_proven": sol.stations_proven,
                         "cycle_s": sol.cycle_time_s, "cycle_lower_bound_s": sol.cycle_lower_bound_s,
                         "cycle_gap": sol.cycle_gap, "cycle_time_proven": sol.cycle_time_proven,
                         "work_s": sol.travel_time_s + sol.calibration_s,
                         # the N_s-rule tour bound's share of `seconds` (0 when not run)
                         "chain_floor_seconds": sol.timings_s.get("cycle_time_chain_floor", 0.0),
                         "chain_floor": sol.stats.get("cycle", {}).get("chain_floor", "")})
            log.info("extra %d seed %d: %d stations, cycle %.1f s, gap %.2f %%", extra, seed,
                     sol.n_stations, sol.cycle_time_s, 100 * sol.cycle_gap)
    out: dict[str, Any] = {
        "instances": len(rows), "cycle_time_proven": sum(r["cycle_time_proven"] for r in rows),
        "share_proven": sum(r["cycle_time_proven"] for r in rows) / max(1, len(rows)),
        "median_gap": statistics.median(r["cycle_gap"] for r in rows),
        "worst_gap": max(r["cycle_gap"] for r in rows),
        "median_s": statistics.median(r["seconds"] for r in rows),
        "max_s": max(r["seconds"] for r in rows),
        "median_chain_floor_s": statistics.median(r["chain_floor_seconds"] for r in rows),
        "per_instance": rows}
    if args.baseline:
        with open(args.baseline, encoding="utf-8") as fh:
            base = {(r["extra"], r["seed"]): r for r in json.load(fh)["cycle"]["per_instance"]}
        pairs = [(r, base[(r["extra"], r["seed"])]) for r in rows if (r["extra"], r["seed"]) in base]
        out["vs_baseline"] = {
            "compared": len(pairs),
            "never_worse": all(r["work_s"] <= b["work_s"] + 1e-6 for r, b in pairs
                               if r["stations"] == b["stations"]),
            "same_stations": all(r["stations"] == b["stations"] for r, b in pairs),
            "median_work_saved_s": statistics.median(b["work_s"] - r["work_s"] for r, b in pairs)
            if pairs else 0.0,
            "max_work_saved_s": max((b["work_s"] - r["work_s"] for r, b in pairs), default=0.0)}
    return out


def tradeoff(args: argparse.Namespace, kind: str) -> dict[str, Any]:
    seeds = range(1 if args.quick else 3)
    out: dict[str, Any] = {"samples_per_axis": [], "delta_deg": []}
    for axis in (10, 20, 30, 40):
        for seed in seeds:
            out["samples_per_axis"].append(_trade_point(kind, seed, axis, None, args))
    for delta in (30.0, 35.0, 40.0, 45.0):
        for seed in seeds:
            out["delta_deg"].append(_trade_point(kind, seed, 20, delta, args))
    return out


def _trade_point(kind: str, seed: int, axis: int, delta: float | None,
                 args: argparse.Namespace) -> dict[str, Any]:
    t = time.perf_counter()
    cov, sph, n_s = make_instance(kind, 7 + seed, BASE_FEATURES + 233, axis, delta)
    build_s = time.perf_counter() - t
    c, s, info = prepare(cov, sph, n_s, True)
    t = time.perf_counter()
    cover = set_cover(c, time_limit_s=args.limit)
    inc = methods.initial_program(c, s, n_s, cover)
    res = methods.get(methods.DEFAULT)(c, s, n_s, time_limit_s=args.limit, cover=cover,
                                       incumbent=inc)
    return {"seed": seed, "samples_per_axis": axis, "delta_deg": delta, **info,
            "build_s": build_s, "stations": res.value, "bound": res.bound,
            "proven": res.proven, "solve_s": time.perf_counter() - t}


log = logging.getLogger("benchmarks.solver")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--quick", action="store_true", help="3 instances, 60 s limit")
    ap.add_argument("--runs", type=int, default=3, help="runs per timing (median)")
    ap.add_argument("--instances", type=int, default=10, help="instances per size")
    ap.add_argument("--limit", type=float, default=None, help="time limit per solve (s)")
    ap.add_argument("--methods", nargs="+", default=["chains", "active_after", "active_once"])
    ap.add_argument("--no-prune", action="store_true", help="methods get unpruned matrices")
    ap.add_argument("--tradeoff", action="store_true", help="sampling and Δ trade-off studies")
    ap.add_argument("--cycle", action="store_true",
                    help="the second objective: cycle time, bound and gap of the whole solve")
    ap.add_argument("--baseline", help="with --cycle: compare with this earlier --cycle JSON")
    ap.add_argument("--save-instances", help="with --cycle: also save each instance here (npz)")
    ap.add_argument("--synthetic", action="store_true", help="force the synthetic model")
    ap.add_argument("--start", choices=["none", "greedy"], default="none",
                    help="none: each method from the matrices alone; greedy: the set cover "
                         "and greedy program, timed, handed to every method")
    ap.add_argument("--family", choices=["paper", "open", "hard", "harder"], default="paper",
                    help="paper: generated cells with shielded spheres (the N_s rule binds); "
                         "open: the same cells without shields; hard: random windows; "
                         "harder: random windows, 776 features, ≥ 3,000 configurations pruned")
    args = ap.parse_args()
    if args.limit is None:
        args.limit = 60.0 if args.quick else 300.0
    logging.basicConfig(level=logging.WARNING if args.json else logging.INFO,
                        format="%(message)s", stream=sys.stderr)
    kind = "hard" if args.family in ("hard", "harder") else (
        "synthetic" if args.synthetic else instance_kind())
    if kind == "generated" and args.family == "paper":
        kind = "shielded"
    t0 = time.perf_counter()
    result: dict[str, Any] = {"benchmark": "solver", "instances": kind, "family": args.family,
                              "start": args.start, "quick": args.quick,
                              "limit_s": args.limit, "runs": args.runs,
                              "pruned": not args.no_prune, "baseline_sort_s": baseline_s()}
    if args.cycle:
        result["cycle"] = cycle_study(args)
    elif args.tradeoff:
        result["tradeoff"] = tradeoff(args, kind)
    else:
        result.update(study(args, kind))
    result["total_s"] = time.perf_counter() - t0
    if args.json:
        print(json.dumps(result))
    else:
        for m, s in result.get("methods", {}).items():
            print(f"{m:13s} {s['proven']}/{s['instances']} proven, median {s['median_s']:.4f} s,"
                  f" mean {s['mean_s']:.4f} s, max {s['max_s']:.4f} s"
                  + (f", speedup vs active_after {s['speedup_vs_active_after']:.1f}×"
                     if "speedup_vs_active_after" in s else ""))
        hard = result.get("set_cover_not_feasible")
        if hard:
            print(f"set cover not N_s-feasible on {hard['instances']} instances: " + ", ".join(
                f"{m} median {v['median_s']:.4f} s" for m, v in hard.items()
                if isinstance(v, dict)))
        if "tradeoff" in result:
            for k, pts in result["tradeoff"].items():
                for p in pts:
                    print(f"{k}: axis {p['samples_per_axis']} Δ {p['delta_deg']} seed {p['seed']}:"
                          f" {p['stations']} stations (bound {p['bound']}, proven {p['proven']})"
                          f" {p['solve_s']:.2f} s, {p['n_conf']} conf after pruning")
        print(f"total {result['total_s']:.1f} s ({kind} instances)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
