"""Travel by lookup on a grid (lrplan.motion.GridTravel) against pairwise_travel: the same
floats, bit for bit, on grids and on scattered positions (no tables there)."""

from __future__ import annotations

import numpy as np
import pytest
from lrplan.motion import GridTravel, pairwise_travel


@pytest.mark.parametrize("continuous", [False, True])
def test_grid_travel_is_pairwise_travel_bit_for_bit(continuous: bool) -> None:
    rng = np.random.default_rng(7)
    z = rng.choice(np.arange(-40, 260) * 10.0 + 0.1, 900)          # a grid: few values
    theta = rng.choice(np.arange(40) * 9.0 - 180.0, 900)
    for max_values in (2048, 10):                                    # tables, then none
        g = GridTravel(z, theta, speed_mm_s=80.0, speed_deg_s=7.5, continuous=continuous,
                       max_values=max_values)
        assert (g.tables is None) is (max_values == 10)
        for _ in range(5):
            a = rng.integers(0, z.size, int(rng.integers(1, 300)))
            b = rng.integers(0, z.size, int(rng.integers(1, 300)))
            want = pairwise_travel(z[a], theta[a], z[b], theta[b], speed_mm_s=80.0,
                                   speed_deg_s=7.5, continuous=continuous)
            got = g(a, b)
            assert got.shape == want.shape and np.array_equal(got.view(np.int64), want.view(np.int64))


def test_grid_travel_on_scattered_positions() -> None:
    rng = np.random.default_rng(8)
    z, theta = rng.uniform(-500, 500, 3000), rng.uniform(-180, 180, 3000)
    g = GridTravel(z, theta, speed_mm_s=100.0, speed_deg_s=10.0, continuous=True)
    assert g.tables is None                                          # 3,000 distinct values
    a, b = np.arange(50), np.arange(100, 170)
    assert np.array_equal(g(a, b), pairwise_travel(z[a], theta[a], z[b], theta[b], speed_mm_s=100.0,
                                                   speed_deg_s=10.0, continuous=True))
