"""The ray caster's grid and its two entry points (``pfnets.raycast``)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import ndimage

from pfnets import raycast
from pfnets.geometry import scan_angles


def scipy_grid(walls: np.ndarray) -> np.ndarray:
    """The grid as :func:`raycast.distance_grid` documents it, from scipy's exact transform."""
    h, w = walls.shape
    d = ndimage.distance_transform_edt(~walls) if walls.any() else np.full(walls.shape, 1e6)
    rows, cols = np.arange(h), np.arange(w)
    ring = np.minimum.outer(np.minimum(rows, h - 1 - rows), np.minimum(cols, w - 1 - cols))
    grid = np.minimum(np.minimum(d, 254), ring).astype(np.uint8)
    grid[ring == 0] = 255
    return grid


@pytest.mark.parametrize(
    "shape, density",
    [((1, 1), 0.5), ((1, 9), 0.3), ((9, 1), 0.3), ((40, 50), 0.03), ((30, 40), 0.0),
     ((20, 20), 1.0), ((300, 700), 5e-4), ((600, 620), 1e-5)],
)  # fmt: skip
def test_distance_grid_is_scipys_exact_transform(shape, density):
    # Sparse walls on a big grid: distances past the 254 cap and lines with no wall.
    rng = np.random.default_rng(shape[0] * 1000 + shape[1])
    for _ in range(3):
        walls = rng.random(shape) < density
        grid = raycast.distance_grid(walls)
        assert grid.dtype == np.uint8 and grid.flags.c_contiguous
        np.testing.assert_array_equal(grid, scipy_grid(walls))


def test_distance_grid_of_one_wall_pixel():
    walls = np.zeros((600, 600), bool)
    walls[5, 5] = True
    grid = raycast.distance_grid(walls)
    assert grid[5, 5] == 0 and grid[5, 6] == 1 and grid[6, 6] == 1  # sqrt 2, truncated
    assert grid[8, 9] == 5 and grid[300, 300] == 254  # 417 pixels away: the cap
    assert grid[200, 5] == 5 and grid[0, 10] == 255  # 5 from the ring; on the ring
    with pytest.raises(ValueError, match="expected a \\(H, W\\) wall grid"):
        raycast.distance_grid(np.zeros((2, 3, 4), bool))


def test_the_serial_cast_gives_the_parallel_casts_ranges():
    walls = np.zeros((400, 500), bool)
    walls[[0, -1]] = walls[:, [0, -1]] = True
    walls[150:170, 100:330] = True
    dist = raycast.distance_grid(walls)
    rng = np.random.default_rng(1)
    states = np.stack([rng.uniform(0.0, 5.0, 150), rng.uniform(0.0, 4.0, 150),
                       rng.uniform(-math.pi, math.pi, 150)], 1).astype(np.float32)  # fmt: skip
    angles = scan_angles(54, 360.0)
    cb, sb = np.cos(angles).astype(np.float32), np.sin(angles).astype(np.float32)
    parallel = np.zeros((150, 54), np.float32)
    serial = np.zeros((150, 54), np.float32)
    raycast.cast_rays(dist, 0.0, 0.0, 0.01, states, cb, sb, 3.0, parallel)
    raycast.cast_rays_serial(dist, 0.0, 0.0, 0.01, states, cb, sb, 3.0, serial)
    np.testing.assert_array_equal(serial, parallel)
    assert (parallel < 3.0).any() and (parallel == 3.0).any()
