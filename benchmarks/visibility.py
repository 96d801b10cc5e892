"""Benchmark of the visibility engine at the paper's industrial scale.

The cell is ``lrplan.example.generate_cell(seed, "industrial")`` (~720k triangles, 800
features, 6 tooling spheres) sampled every 10 mm × 10° on a 0–3000 mm track (10,836
configurations); without lrplan.example a synthetic ribbed cylinder panel of the same
size is built here. ``--quick`` uses the small example cell (or a small synthetic one)
at 50 mm × 10°.

    python benchmarks/visibility.py [--json] [--repeats 3] [--quick] [--engine auto]

Reported: the median wall time of the whole ``compute_visibility`` call (scene build,
cheap tests, ray casts, bookkeeping) over the repeats, its rays per second, and
``embree_ratio`` = that rate / the rate of one raw single-threaded Embree occlusion
call over exactly the rays the computation cast (recorded in the same run).
``embree_ratio_threaded`` compares with raw Embree split over all cores instead. The raw
figures are medians over ``--repeats`` raw runs; ``cpu_seconds`` is the median process CPU
time of a cold run (all threads).
``seconds_warm`` / ``embree_ratio_warm``: the same cell computed again, its ray scenes
kept from the previous call (what a Δ or sampling sweep pays per run).
Targets (2-core machine): ≤ 3 s, embree_ratio ≥ 0.5.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from typing import Any

import numpy as np
from lrplan.cell import Cell, Feature, MeshPart, Sensor, ToolingSphere, Track, Turntable
from lrplan.kinematics import grid
from lrplan.raycast import EmbreeCaster, embree_available
from lrplan.visibility import clear_scene_cache, compute_visibility


def synthetic_cell(n_triangles: int, n_features: int, seed: int = 0) -> Cell:
    """A curved skin panel (a 120° cylinder sector, noisy) with ribs, on a turntable."""
    rng = np.random.default_rng(seed)
    radius, height = 900.0, 2400.0
    # Skin: n_a × n_h quads (2 triangles each), ribs: 6 radial fins of quads.
    n_h = int(np.sqrt(n_triangles / 2 / 2.0))
    n_a = max(8, int(n_triangles / 2 / n_h * 0.8))
    a = np.radians(np.linspace(-60, 60, n_a + 1))
    h = np.linspace(200, 200 + height, n_h + 1)
    aa, hh = np.meshgrid(a, h, indexing="ij")
    r = radius + rng.normal(0, 0.3, aa.shape)
    v = np.stack([r * np.cos(aa), r * np.sin(aa), hh], axis=-1).reshape(-1, 3)
    idx = np.arange(len(v)).reshape(n_a + 1, n_h + 1)
    q = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], axis=-1).reshape(-1, 4)
    faces = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
    meshes = [MeshPart("skin", v, faces)]
    n_rib = max(1, int(0.2 * n_triangles / 2 / 6 / 40))
    for k, ang in enumerate(np.radians(np.linspace(-50, 50, 6))):
        rr = np.linspace(radius - 150, radius - 5, 41)
        hz = np.linspace(200, 200 + height, n_rib + 1)
        r2, h2 = np.meshgrid(rr, hz, indexing="ij")
        rv = np.stack([r2 * np.cos(ang), r2 * np.sin(ang), h2], axis=-1).reshape(-1, 3)
        ri = np.arange(len(rv)).reshape(41, n_rib + 1)
        rq = np.stack([ri[:-1, :-1], ri[1:, :-1], ri[1:, 1:], ri[:-1, 1:]], axis=-1).reshape(-1, 4)
        meshes.append(MeshPart(f"rib{k}", rv, np.concatenate([rq[:, [0, 1, 2]], rq[:, [0, 2, 3]]])))
    fa = np.radians(rng.uniform(-58, 58, n_features))
    fh = rng.uniform(250, 150 + height, n_features)
    feats = [Feature(f"p{k}", "surface_point",
                     np.array([[(radius + 0.5) * np.cos(fa[k]), (radius + 0.5) * np.sin(fa[k]), fh[k]]]),
                     np.array([[np.cos(fa[k]), np.sin(fa[k]), 0.0]]), 45.0) for k in range(n_features)]
    spheres = [ToolingSphere(f"S{j}", np.array([1100 * np.cos(t), 1100 * np.sin(t), 150.0]))
               for j, t in enumerate(np.radians(np.arange(6) * 60.0 + 15.0))]
    column = MeshPart("column", np.array([[3700, -200, 0], [3700, 200, 0], [3700, 200, 3500],
                                          [3700, -200, 3500.0]]), np.array([[0, 1, 2], [0, 2, 3]]), False)
    return Cell("synthetic", Turntable(), Track(origin_mm=np.array([3500.0, 0, 0])),
                Sensor(range_min_mm=1000, range_max_mm=12000, elevation_min_deg=-60, elevation_max_deg=60),
                feats, spheres, [*meshes, column])


def build_cell(quick: bool, seed: int) -> tuple[Cell, str]:
    try:
        from lrplan.example import generate_cell
    except ImportError:
        generate_cell = None
    if generate_cell is not None:
        size = "small" if quick else "industrial"
        return generate_cell(seed, size), f"example-{size}"
    return (synthetic_cell(40_000, 300, seed) if quick else synthetic_cell(720_000, 800, seed)), "synthetic"


def raw_embree(log: list[tuple[Any, Any, Any, Any]], threads: int | None) -> float:
    """Seconds of one raw Embree occlusion call per scene over the logged rays (scene frame)."""
    total = 0.0
    by_caster: dict[int, tuple[EmbreeCaster, list[Any]]] = {}
    for caster, o, d, t in log:
        by_caster.setdefault(id(caster), (caster, []))[1].append((o, d, t))
    for caster, batches in by_caster.values():
        o = np.ascontiguousarray(np.concatenate([b[0] for b in batches]), dtype=np.float32)
        d = np.ascontiguousarray(np.concatenate([b[1] for b in batches]), dtype=np.float32)
        t = np.ascontiguousarray(np.concatenate([b[2] for b in batches]), dtype=np.float32)
        live = t > 0
        o, d, t = o[live], d[live], t[live]
        t0 = time.perf_counter()
        caster.occluded_raw(o, d, t, threads=threads)
        total += time.perf_counter() - t0
    return total


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--repeats", type=int, default=3, help="runs; the median is reported")
    ap.add_argument("--quick", action="store_true", help="small cell, 50 mm × 10° sampling")
    ap.add_argument("--engine", default="auto", choices=["auto", "embree", "numpy"])
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    t0 = time.perf_counter()
    cell, scene = build_cell(args.quick, args.seed)
    conf = grid(cell, z_step_mm=50.0 if args.quick else 10.0, theta_step_deg=10.0)
    build_s = time.perf_counter() - t0
    runs: list[float] = []
    cpu: list[float] = []
    vis = None
    ray_log: list[tuple[Any, Any, Any, Any]] = []
    for k in range(max(1, args.repeats)):
        clear_scene_cache()  # cold: every run builds its ray scenes
        t, c = time.perf_counter(), time.process_time()
        vis = compute_visibility(cell, conf, engine=args.engine, ray_log=ray_log if k == 0 else None)
        runs.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    assert vis is not None
    seconds = statistics.median(runs)
    warm: list[float] = []
    for _ in range(max(1, args.repeats)):  # the same cell again: scenes kept from the last run
        t = time.perf_counter()
        compute_visibility(cell, conf, engine=args.engine)
        warm.append(time.perf_counter() - t)
    clear_scene_cache()
    seconds_warm = statistics.median(warm)
    rays = int(vis.stats["rays"])
    out: dict[str, Any] = {
        "scene": scene, "engine": vis.stats["engine"],
        "configurations": len(conf), "features": len(cell.features),
        "points": int(vis.stats["points"]), "spheres": len(cell.spheres),
        "triangles": cell.n_triangles, "pairs": int(vis.stats["pairs"]), "rays": rays,
        "seconds": round(seconds, 4), "seconds_runs": [round(s, 4) for s in runs],
        "cpu_seconds": round(statistics.median(cpu), 4),  # all threads: less sensitive to load
        "seconds_scene_build": round(float(vis.stats["seconds_build"]), 4),
        "seconds_cast": round(float(vis.stats["seconds_cast"]), 4),
        "rays_per_second": round(rays / seconds, 1),
        "seconds_warm": round(seconds_warm, 4), "rays_per_second_warm": round(rays / seconds_warm, 1),
        "coverage_fraction": round(float(vis.coverage.mean()), 4),
        "sphere_fraction": round(float(vis.spheres.mean()), 4),
        "cell_generation_s": round(build_s, 2),
        "cpus": len(os.sched_getaffinity(0)), "load_average": [round(x, 2) for x in os.getloadavg()],
    }
    if embree_available() and ray_log and all(isinstance(c, EmbreeCaster) for c, *_ in ray_log):
        # Medians over as many raw runs as computation runs (the machine's load varies).
        raw1 = statistics.median(raw_embree(ray_log, threads=1) for _ in range(max(1, args.repeats)))
        rawn = statistics.median(raw_embree(ray_log, threads=None) for _ in range(max(1, args.repeats)))
        out.update({
            "raw_embree_seconds": round(raw1, 4), "raw_embree_threaded_seconds": round(rawn, 4),
            "raw_embree_rays_per_second": round(rays / raw1, 1),
            "embree_ratio": round((rays / seconds) / (rays / raw1), 4),
            "embree_ratio_threaded": round((rays / seconds) / (rays / rawn), 4),
            "embree_ratio_warm": round((rays / seconds_warm) / (rays / raw1), 4),
        })
    else:
        out["embree_ratio"] = None
    if args.json:
        print(json.dumps(out))
    else:
        for key, value in out.items():
            print(f"{key:>28}: {value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
