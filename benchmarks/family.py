"""A benchmark family of cells that need many stations (15–35): three part shapes on the
example cell's fixture, six tooling spheres whose guard plates and posts shadow them, a
static column shadowing part of the cell, Δ drawn in 30–45°. With the default 900
features (``FEATURES``) the cells need 18–26 stations at 100 mm × 15° (624
configurations) and 17–22 at 10 mm × 9° (10,040 configurations), seed 0; 500 features
gave 12–18, short of the family's span.

Shapes (table frame, mm; every feature a point on one of the part's facets, with that
facet's outward normal):

* ``nacelle``: a ring segment of a nacelle skin (radius 900 mm, 150° of arc, 1.3 m
  high) with inner frames and stringers; points on the outer and inner skin, the frames'
  inner rims and the stringers' flanks.
* ``rib_bay``: a wing box section, two spars and five ribs on a lower skin, open at the
  top; points on the spars' and ribs' faces inside the bays and outside.
* ``door``: a curved skin with a door cut-out (radius 950 mm, 80° of arc), edge members
  and intercostals round the cut-out; points on the skin both sides and on the members.

Candidate points are drawn on the part's facets (the same count on each part mesh, area
weighted within it); a candidate is kept when the project's visibility engine sees it,
with Δ reduced by 0.5°, from ≥ 2 configurations of the coarse 100 mm × 10° grid (and of
the 20 × 20 grid, and of the benchmark grids ``CHECK_STEPS``: 100 mm × 15° and
10 mm × 9°) on one sphere chain — the example generator's own rule
(``examples/example_cells.py``'s ``_Selector``), so every feature is reachable where it
is planned. The fixture, spheres, shields and mesh helpers are that generator's.

    from family import family_cell          # benchmarks/ on the path
    cell = family_cell("nacelle", seed=0, z_step_mm=60, theta_step_deg=15)

    python benchmarks/family.py SHAPE -o DIR [--seed 0] [--features 900] [--steps 100 15]

writes the cell as a YAML cell folder (``lrplan plan DIR/cell.yaml`` plans it).
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
from lrplan.model.cell import Cell, Feature, MeshPart, Sampling, Sensor, Track, Turntable, validate_cell
from lrplan.model.kinematics import Configurations, grid

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))  # the example-cell generator
import example_cells as ex  # noqa: E402

SHAPES = ("nacelle", "rib_bay", "door")
Z_MAX_MM = 2500.0          # the track's travel: 26 × 24 = 624 configurations at 100 mm × 15°
CANDIDATES_PER_FEATURE = 3.0
CHECK_STEPS = ((100.0, 15.0), (10.0, 9.0))   # the benchmark grids (mm, °): every feature reachable
FEATURES = 900             # features of a family cell (its station count grows with them)


def _shell(name: str, r_out: float, r_in: float, phi_deg: tuple[float, float], z: tuple[float, float],
           n_phi: int, n_z: int, cut: tuple[float, float, float, float] | None = None) -> MeshPart:
    """A closed cylindrical shell piece about the table axis (``cut``: φ0, φ1, z0, z1 removed)."""
    phi = np.radians(np.linspace(phi_deg[0], phi_deg[1], n_phi + 1))
    ze = np.linspace(z[0], z[1], n_z + 1)
    keep = np.ones((n_phi, n_z), dtype=bool)
    if cut is not None:
        pc = np.degrees(0.5 * (phi[:-1] + phi[1:]))
        zc = 0.5 * (ze[:-1] + ze[1:])
        keep &= ~(((pc > cut[0]) & (pc < cut[1]))[:, None] & ((zc > cut[2]) & (zc < cut[3]))[None, :])
    v, f = ex._closed_shell(np.zeros(2), r_out, r_in, phi, ze, keep)
    return MeshPart(name, v, f)


def _radial_boxes(name: str, phi_deg: np.ndarray, r_mid: float, z_mid: np.ndarray,
                  half: np.ndarray) -> MeshPart:
    """Boxes with local axes (e_r, e_φ, e_z) at angles ``phi_deg``; ``half`` (B, 3)."""
    phi = np.radians(np.asarray(phi_deg, dtype=float))
    c = np.c_[r_mid * np.cos(phi), r_mid * np.sin(phi), z_mid]
    v, f = ex._boxes(c, ex._frame(phi), half)
    return MeshPart(name, v, f)


def _plates(name: str, centers: np.ndarray, half: np.ndarray) -> MeshPart:
    v, f = ex._boxes(np.asarray(centers, float), np.tile(np.eye(3), (len(centers), 1, 1)),
                     np.asarray(half, float))
    return MeshPart(name, v, f)


def _nacelle(rng: np.random.Generator) -> list[MeshPart]:
    r, top = 900.0, 1540.0
    arc = (-75.0, 75.0)
    z_fr = np.linspace(400.0, 1380.0, 6) + rng.uniform(-15, 15, 6)
    frames = [_shell(f"frame{k}", r - 3.0, r - 150.0, arc, (z - 4.0, z + 4.0), 60, 1)
              for k, z in enumerate(z_fr)]
    v, f = ex._merge([(p.vertices_mm, p.faces) for p in frames])
    phi_st = np.linspace(-66.0, 66.0, 12) + rng.uniform(-2, 2, 12)
    n = len(phi_st)
    stringers = _radial_boxes("stringers", phi_st, r - 4.0 - 45.0, np.full(n, 0.5 * (240.0 + top)),
                              np.tile([45.0, 3.0, 0.5 * (top - 240.0)], (n, 1)))
    return [_shell("skin", r, r - 4.0, arc, (240.0, top), 75, 26), MeshPart("frames", v, f), stringers]


def _rib_bay(rng: np.random.Generator) -> list[MeshPart]:
    x_ribs = np.array([-620.0, -310.0, 0.0, 310.0, 620.0]) + rng.uniform(-25, 25, 5)
    z0, z1 = 240.0, 900.0
    zc, hz = 0.5 * (z0 + z1), 0.5 * (z1 - z0)
    spars = _plates("spars", [[0.0, -380.0, zc], [0.0, 380.0, zc]], [[680.0, 5.0, hz]] * 2)
    ribs = _plates("ribs", np.c_[x_ribs, np.zeros(5), np.full(5, zc)],
                   np.tile([4.0, 375.0, hz - 40.0], (5, 1)))
    skin = _plates("lower_skin", [[0.0, 0.0, z0 - 3.0]], [[690.0, 390.0, 3.0]])
    # stiffeners on the spars' inner faces, one per bay
    xs = 0.5 * (x_ribs[:-1] + x_ribs[1:])
    st = _plates("stiffeners", np.r_[np.c_[xs, np.full(4, -360.0), np.full(4, zc)],
                                    np.c_[xs, np.full(4, 360.0), np.full(4, zc)]],
                 np.tile([3.0, 15.0, hz - 20.0], (8, 1)))
    return [spars, ribs, skin, st]


def _door(rng: np.random.Generator) -> list[MeshPart]:
    r = 950.0
    arc, cut = (-40.0, 40.0), (-17.0, 17.0, 620.0, 1500.0)
    skin = _shell("skin", r, r - 4.0, arc, (240.0, 1800.0), 64, 39, cut)
    # edge members: vertical posts beside the cut-out, sills above and below it (inside)
    posts = _radial_boxes("edge_members", np.array([cut[0] - 2.5, cut[1] + 2.5]), r - 4.0 - 45.0,
                          np.full(2, 0.5 * (cut[2] + cut[3])),
                          np.tile([45.0, 25.0, 0.5 * (cut[3] - cut[2]) + 40], (2, 1)))
    sills = [_shell(f"sill{k}", r - 3.0, r - 95.0, (cut[0] - 6.0, cut[1] + 6.0), (z - 10.0, z + 10.0), 24, 1)
             for k, z in enumerate((cut[2] - 12.0, cut[3] + 12.0))]
    n_ic = 6
    phi_ic = np.r_[np.linspace(-36.0, -24.0, n_ic // 2), np.linspace(24.0, 36.0, n_ic // 2)]
    phi_ic = phi_ic + rng.uniform(-1, 1, n_ic)
    ic = _radial_boxes("intercostals", phi_ic, r - 4.0 - 30.0, np.full(n_ic, 1020.0),
                       np.tile([30.0, 2.5, 760.0], (n_ic, 1)))
    v, f = ex._merge([(p.vertices_mm, p.faces) for p in sills])
    return [skin, posts, MeshPart("sills", v, f), ic]


class _GridSelector(ex._Selector):
    """The example generator's rule (≥ 2 configurations on one sphere chain), checked on
    the coarse 100 mm × 10° grid, the 20 × 20 grid and each of ``grids``."""

    def __init__(self, cell: Cell, grids: list[Configurations] | None = None) -> None:
        super().__init__(cell, ex.SHIELD_CHECK_AXES)
        for g in grids or []:
            other = ex._Selector(cell)
            other.conf = g
            self.others.append(other)


def _on_facets(rng: np.random.Generator, part: MeshPart, n: int) -> tuple[np.ndarray, np.ndarray]:
    """n random points on the part's facets (area weighted) and the facets' normals."""
    v, f = np.asarray(part.vertices_mm, float), np.asarray(part.faces)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    cross = np.cross(b - a, c - a)
    area = 0.5 * np.linalg.norm(cross, axis=1)
    k = rng.choice(len(f), size=n, p=area / area.sum())
    u, w = rng.random(n), rng.random(n)
    flip = u + w > 1.0
    u[flip], w[flip] = 1.0 - u[flip], 1.0 - w[flip]
    # stay 1 mm away from the facet's edges, where a neighbouring part may touch it
    u, w = 0.02 + 0.96 * u, 0.02 + 0.96 * w
    u, w = u * 0.98, w * 0.98
    pts = a[k] + u[:, None] * (b[k] - a[k]) + w[:, None] * (c[k] - a[k])
    return pts, cross[k] / (2.0 * area[k])[:, None]


def family_cell(shape: str, seed: int = 0, *, features: int = FEATURES, z_step_mm: float = 100.0,
                theta_step_deg: float = 15.0) -> Cell:
    """The family cell ``shape`` (one of :data:`SHAPES`) for ``seed``, sampled as given."""
    builders = {"nacelle": _nacelle, "rib_bay": _rib_bay, "door": _door}
    if shape not in builders:
        raise SystemExit(f"unknown shape {shape!r}: choose from {', '.join(SHAPES)}")
    rng = np.random.default_rng([seed, SHAPES.index(shape)])
    fixture, spheres = ex._fixture_meshes(rng)
    part = builders[shape](rng)
    column = _plates("shadow_column", [[2300.0, 650.0, 1000.0]], [[60.0, 60.0, 1000.0]])
    column = replace(column, rotating=False)
    cell = Cell(
        name=f"family-{shape}-seed{seed}",
        turntable=Turntable(speed_deg_s=7.5),
        track=Track(origin_mm=np.array([3500.0, 0.0, 0.0]), z_max_mm=Z_MAX_MM, speed_mm_s=80.0),
        sensor=Sensor(offset_mm=np.array([-120.0, 0.0, 180.0]), range_min_mm=1000.0,
                      range_max_mm=12000.0, elevation_min_deg=-60.0, elevation_max_deg=60.0,
                      time_per_sphere_s=8.0, time_per_point_s=0.7),
        features=[], spheres=spheres, meshes=fixture + part + ex._static_meshes() + [column],
        sampling=Sampling(z_step_mm=z_step_mm, theta_step_deg=theta_step_deg), source="")
    cell.meshes.insert(len(fixture), ex._shield_layout(cell, np.random.default_rng([seed, 7])))
    selector = _GridSelector(cell, [grid(cell, z_step_mm=z, theta_step_deg=t) for z, t in CHECK_STEPS])
    per = int(math.ceil(CANDIDATES_PER_FEATURE * features / len(part)))
    picked: list[tuple[np.ndarray, np.ndarray, float]] = []
    for _round in range(4):
        drawn = [_on_facets(rng, p, per) for p in part]
        pts = np.concatenate([d[0] for d in drawn])
        nrm = np.concatenate([d[1] for d in drawn])
        delta = rng.integers(30, 46, len(pts)).astype(float)
        (ok,) = selector.keep([(list(pts[:, None]), list(nrm[:, None]), delta)])
        picked += [(pts[k], nrm[k], float(delta[k])) for k in np.flatnonzero(ok)]
        if len(picked) >= features:
            break
    if len(picked) < features:
        raise SystemExit(f"{shape}: only {len(picked)} reachable points for {features} features")
    take = np.sort(rng.choice(len(picked), features, replace=False))
    cell.features = [Feature(f"SP{i + 1:04d}", "surface_point", picked[k][0][None], picked[k][1][None],
                             picked[k][2]) for i, k in enumerate(take)]
    validate_cell(cell)
    return cell


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("shape", choices=SHAPES)
    ap.add_argument("-o", "--output", required=True, help="folder for the YAML cell (created)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--features", type=int, default=FEATURES)
    ap.add_argument("--steps", nargs=2, type=float, default=(100.0, 15.0), metavar=("Z_MM", "THETA_DEG"))
    args = ap.parse_args()
    from lrplan.importers.yaml_cell import write_cell

    cell = family_cell(args.shape, args.seed, features=args.features, z_step_mm=args.steps[0],
                       theta_step_deg=args.steps[1])
    print(write_cell(cell, Path(args.output)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
