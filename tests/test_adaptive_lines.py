"""Adaptive sampling's 1-D generators (lrplan.sampling.adaptive): the ranges' ends, sampled
densely in the first round, and the turntable swept at each station's height."""

from __future__ import annotations

import numpy as np
from cells import simple_cell
from lrplan.app.pipeline import run
from lrplan.assembly.program import check_program
from lrplan.model.cell import Cell, Feature, Sampling, validate_cell
from lrplan.model.kinematics import Configurations, grid
from lrplan.sampling.adaptive import (
    RANGE_END,
    STATION_LINE,
    AdaptiveOptions,
    on_lattice,
    range_ends,
    refine,
    station_lines,
)
from lrplan.visibility.engine import compute_visibility
from lrplan.visibility.windows import window_thetas
from test_adaptive import _ends_cell, _inside_ranges, _spheres, frozen


def _tilted(angle_deg: float, name: str, elevation_deg: float = 22.0, delta_deg: float = 12.0) -> Feature:
    """A point at 300 mm on a 250 mm radius, its normal at ``angle_deg`` tilted up; Δ given."""
    a, e = np.radians(angle_deg), np.radians(elevation_deg)
    return Feature(name, "surface_point", np.array([[250.0 * np.cos(a), 250.0 * np.sin(a), 300.0]]),
                   np.array([[np.cos(a) * np.cos(e), np.sin(a) * np.cos(e), np.sin(e)]]), delta_deg)


def top_corner_cell() -> Cell:
    """Two points tilted up 22° (Δ = 12°, 14° apart in azimuth) that only the top of the
    track sees together: z 910–1000 mm, θ −8.5…−5.5° — above the coarse grid's last row
    (z 900 on the 1,000 mm track at a 300 mm step) and between its 30° columns."""
    cell = simple_cell(features=[_tilted(0.0, "T0"), _tilted(14.0, "T1")], spheres=_spheres(),
                       sampling=Sampling(z_step_mm=300.0, theta_step_deg=30.0))
    return validate_cell(cell)


def test_the_corner_is_where_the_cell_says() -> None:
    """The premise, on the exact visibility of a 10 mm × 0.5° grid."""
    cell = top_corner_cell()
    fine = grid(cell, z_step_mm=10.0, theta_step_deg=0.5)
    vis = compute_visibility(cell, fine)
    both = vis.coverage.all(axis=1) & (vis.spheres.sum(axis=1) >= cell.n_s)
    assert both.any()
    assert fine.z_mm[both].min() > grid(cell).z_mm.max() and fine.z_mm[both].max() == cell.track.z_max_mm
    assert -9.0 <= fine.theta_deg[both].min() and fine.theta_deg[both].max() <= -5.0


def test_the_first_round_samples_the_ranges_ends_and_finds_the_corner_station() -> None:
    cell = top_corner_cell()
    coarse = run(cell, time_limit_s=20, clock=frozen).program
    assert coarse.n_stations == 1 and [u.name for u in coarse.unreached] == ["T1"]
    res = refine(cell, grid(cell), clock=frozen)
    first = res.rounds[1]
    assert first.added["range ends"] > 0 and sum(first.added.values()) == first.added["range ends"]
    assert res.rounds[0].unreached == 1 and (first.unreached, first.stations) == (0, 1)
    ends = res.configurations.subset(np.flatnonzero(res.origin == RANGE_END))
    # z_min and z_max at every 4° (30° / 8 on the 0.5° lattice), less what the coarse grid has
    assert set(np.unique(ends.z_mm)) == {cell.track.z_min_mm, cell.track.z_max_mm}
    every = window_thetas(cell, 4.0)
    top = ends.theta_deg[ends.z_mm == cell.track.z_max_mm]
    assert np.array_equal(np.sort(top), every)  # the coarse grid has no row at z_max
    bottom = ends.theta_deg[ends.z_mm == cell.track.z_min_mm]
    assert np.array_equal(np.sort(bottom), every[~np.isin(every, grid(cell).theta_deg)])
    planned = run(cell, time_limit_s=20, adaptive=True, clock=frozen)
    p = planned.program
    assert p.n_stations == 1 and p.stations[0].z_mm == cell.track.z_max_mm and p.stations[0].off_grid
    assert {fm.feature for fm in p.stations[0].features} == {"T0", "T1"} and check_program(p) == []


def test_range_ends_on_a_limited_table_include_the_theta_limits() -> None:
    cell = _ends_cell(continuous=False)  # θ −150…170°, z 0…1000 mm
    z, t, sz, st = range_ends(cell, (200.0, 40.0), 8, 1.0, 0.5)
    tt, tr = cell.turntable, cell.track
    assert _inside_ranges(cell, Configurations(z, t, 0, 0))
    on_z_end = np.isin(z, [tr.z_min_mm, tr.z_max_mm])
    on_t_end = np.isin(t, [tt.theta_min_deg, tt.theta_max_deg])
    assert (on_z_end | on_t_end).all()
    assert np.array_equal(np.unique(t[z == tr.z_max_mm]), window_thetas(cell, 5.0))  # 40° / 8
    assert np.array_equal(np.unique(z[t == tt.theta_min_deg]), np.arange(0.0, 1001.0, 25.0))  # 200 / 8
    # on the lattice already, and the spacing: the line's step along it, the coarse step across
    zl, tl = on_lattice(cell, z, t, 1.0, 0.5)
    assert np.array_equal(zl, z) and np.array_equal(tl, t)
    assert np.all(np.where(on_z_end & ~on_t_end, (sz == 200.0) & (st == 5.0), True))
    assert np.all(np.where(on_t_end & ~on_z_end, (sz == 25.0) & (st == 40.0), True))
    # a full circle has no θ ends: the track's ends only
    full = _ends_cell(continuous=True)
    z, t, _, _ = range_ends(full, (200.0, 40.0), 8, 1.0, 0.5)
    assert np.isin(z, [full.track.z_min_mm, full.track.z_max_mm]).all()


def mid_height_cell() -> Cell:
    """Three points tilted up 4° (Δ 6°), 100° apart: seen from the middle of the track, so
    the stations are not at its ends (whose lines the first round has already cast)."""
    feats = [_tilted(a, f"M{i}", 4.0, 6.0) for i, a in enumerate((0.0, 100.0, 200.0))]
    return validate_cell(simple_cell(features=feats, spheres=_spheres((0.0, 90.0, 180.0, 270.0)),
                                     sampling=Sampling(z_step_mm=250.0, theta_step_deg=40.0)))


def test_station_lines_sweep_each_height_once_at_the_line_step() -> None:
    cell = mid_height_cell()
    z, t = station_lines(cell, np.array([120.0, 480.0]), 40.0, 8, 0.5)
    every = window_thetas(cell, 5.0)  # 40° / 8
    assert np.array_equal(z, np.repeat([120.0, 480.0], len(every))) and np.array_equal(t, np.tile(every, 2))
    res = refine(cell, grid(cell), options=AdaptiveOptions(patience=2), clock=frozen)
    lines = res.configurations.subset(np.flatnonzero(res.origin == STATION_LINE))
    assert len(lines) > 0
    conf = res.configurations
    for h in np.unique(lines.z_mm):
        # the whole line is sampled at that height (a point some other generator had first
        # is credited to it), and it was cast once: no two configurations coincide
        at = conf.theta_deg[conf.z_mm == h]
        assert np.isin(every, at).all()
    keys = np.round(conf.z_mm * 1000).astype(np.int64) * (1 << 22) + np.round(
        (conf.theta_deg + 1000) * 1000).astype(np.int64)
    assert len(np.unique(keys)) == len(keys)
    # off (station_line_division 0): no lines
    off = refine(cell, grid(cell), options=AdaptiveOptions(patience=2, station_line_division=0), clock=frozen)
    assert (off.origin != STATION_LINE).all()
