"""Compiled ray casting on a 2-D occupancy grid (numba): sphere tracing on a distance grid.

The one ray caster of the package: the classical filters' beam model casts its
expected ranges with it (``pfnets.localization.classical.kernels``), the simulated
LIDAR its readings (``pfnets.world.lidar``).

Sphere tracing on the grid's distance transform (:func:`distance_grid`): from the
pose, step along the beam by the distance to the nearest occupied pixel (minus half
a pixel, so a step never crosses an occupied pixel), until that distance is under
one pixel or the range passes ``max_range``. A beam in open space takes a handful
of steps; the result is the range to the first occupied pixel, within a pixel. The
rays of a block of poses are traced in lockstep (see :func:`cast_block`): the steps
of one ray depend on each other, those of different rays do not, so the CPU
overlaps them.

Conventions: the grid is (H, W), row v, column u, pixel (v, u) covering
``x in origin_x + [u, u + 1) * res`` and ``y in origin_y + [v, v + 1) * res``
(row 0 at the bottom); poses (x m, y m, theta rad); ranges in metres.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange
from scipy import ndimage

__all__ = ["BLOCK", "CHUNK", "cast_block", "cast_rays", "distance_grid", "warm_up"]

_EXIT = 255  # the ray caster's grid: the map's outermost ring of pixels, where a ray leaves
BLOCK = 8  #: poses whose rays are cast together, in lockstep
CHUNK = 64  #: poses per parallel task (one set of scratch arrays each)
_COMPACT = 0.5  # drop finished rays from the pool once at most this share is still going


def distance_grid(walls: np.ndarray) -> np.ndarray:
    """The ray caster's grid of a bool wall grid (H, W): uint8, per pixel the distance in
    pixels from its centre to the nearest wall pixel's centre, truncated (0 on walls),
    capped at 254 and at the pixel's Chebyshev distance to the outermost ring, which
    holds ``_EXIT`` (255): a step from any pixel stays on the grid, so a ray needs no
    bounds check per step and leaves the map where it reaches the ring."""
    h, w = walls.shape
    d = ndimage.distance_transform_edt(~walls) if walls.any() else np.full(walls.shape, 1e6)
    rows, cols = np.arange(h), np.arange(w)
    ring = np.minimum.outer(np.minimum(rows, h - 1 - rows), np.minimum(cols, w - 1 - cols))
    grid = np.minimum(np.minimum(d, 254), ring).astype(np.uint8)
    grid[ring == 0] = _EXIT
    return np.ascontiguousarray(grid)


@njit(fastmath=True, cache=True, inline="always")
def cast_block(flat, h, w, x0, y0, res, states, i0, i1, cos_b, sin_b, max_px, px, py, cs,
               ss, r, fin, idx, live, got):  # fmt: skip  # pragma: no cover (compiled)
    """Ranges in pixels of every beam of poses ``i0 <= i < i1`` into ``got[(i - i0) n + j]``.

    Sphere tracing on ``flat``, a :func:`distance_grid` raveled, the rays of the block
    in lockstep: each round advances every ray still going by one step, branch-free
    (independent iterations, so the CPU overlaps their memory lookups instead of
    waiting on each ray's chain of dependent steps); once at most half are still
    going, the finished ones are dropped from the pool (``px``, ``py``, ``cs``,
    ``ss``, ``r``: each ray's start, direction and range so far, pixels; ``fin``: its
    range once finished; ``idx``: its slot in ``got``; arrays allocated apart, so the
    compiler knows they do not alias). A ray stops on a wall pixel (its range), past
    ``max_px`` or on the grid's ring (``max_px``); a pose off the grid's interior
    reads ``max_px`` on every beam.
    """
    n = cos_b.shape[0]
    wu, last = np.uint64(w), np.uint64(h * w - 1)
    m = 0
    for i in range(i0, i1):
        x = (states[i, 0] - x0) / res
        y = (states[i, 1] - y0) / res
        ct, st = math.cos(states[i, 2]), math.sin(states[i, 2])
        inside = (x >= 1.0) & (y >= 1.0) & (x < w - 1.0) & (y < h - 1.0)
        for j in range(n):
            t = (i - i0) * n + j
            got[t] = max_px
            px[m] = x
            py[m] = y
            cs[m] = ct * cos_b[j] - st * sin_b[j]
            ss[m] = st * cos_b[j] + ct * sin_b[j]
            r[m] = 0.0
            idx[m] = t
            m += inside
    while m > 0:
        going = 0
        for a in range(m):  # one step of every ray in the pool, no branch
            ra = r[a]
            at = np.uint64(py[a] + ra * ss[a]) * wu + np.uint64(px[a] + ra * cs[a])
            g = flat[min(at, last)]  # on the grid already; the min: no stray read, even on NaN
            d = np.float64(g)
            hit = d < 1.0
            rn = ra + d - 0.5
            step = (not hit) & (g != _EXIT) & (rn < max_px)
            r[a] = rn if step else ra  # a finished ray stays put, on the grid, until dropped
            fin[a] = ra if hit else max_px  # its range, should it have finished
            live[a] = step
            going += step
        if going <= _COMPACT * m:
            k = 0
            for a in range(m):
                t = idx[a]
                got[t] = fin[a]
                px[k] = px[a]
                py[k] = py[a]
                cs[k] = cs[a]
                ss[k] = ss[a]
                r[k] = r[a]
                idx[k] = t
                k += live[a]
            m = k


@njit(parallel=True, fastmath=True, cache=True)
def cast_rays(dist, origin_x, origin_y, res, states, cos_b, sin_b, max_range, out):
    """Expected ranges (K, n) metres of n beams from K poses ``states`` (K, 3) into ``out``.

    ``dist`` (H, W) uint8: the map's :func:`distance_grid` (pixels of ``res`` metres);
    ``cos_b``, ``sin_b`` (n,): the beam directions relative to the heading.
    """
    k, n = out.shape
    h, w = dist.shape
    flat = dist.ravel()
    max_px = max_range / res
    for c in prange((k + CHUNK - 1) // CHUNK):  # pragma: no cover (compiled)
        # One block's scratch (see cast_block), one statement each: allocated apart, the
        # compiler knows they do not alias (packed in a tuple, the cast runs 2x slower).
        size = BLOCK * n
        px = np.empty(size)
        py = np.empty(size)
        cs = np.empty(size)
        ss = np.empty(size)
        r = np.empty(size)
        fin = np.empty(size)
        idx = np.empty(size, np.int32)
        live = np.empty(size, np.uint8)
        got = np.empty(size)
        for i0 in range(c * CHUNK, min(k, (c + 1) * CHUNK), BLOCK):
            i1 = min(k, i0 + BLOCK, (c + 1) * CHUNK)
            cast_block(flat, h, w, origin_x, origin_y, res, states, i0, i1, cos_b, sin_b,
                        max_px, px, py, cs, ss, r, fin, idx, live, got)  # fmt: skip
            for i in range(i0, i1):
                for j in range(n):
                    out[i, j] = got[(i - i0) * n + j] * res


def warm_up() -> None:
    """Compile (or load from numba's cache) :func:`cast_rays` on a tiny input, for the
    argument types the callers use (float32 poses, directions and ranges)."""
    dist = distance_grid(np.zeros((4, 4), bool))
    states = np.full((1, 3), 2.0, np.float32)
    cast_rays(dist, 0.0, 0.0, 1.0, states, np.ones(1, np.float32), np.zeros(1, np.float32), 2.0,
              np.zeros((1, 1), np.float32))  # fmt: skip
