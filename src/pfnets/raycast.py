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

numba's cache of a compiled caller is keyed on the caller's own source file, so the
classical kernels that inline :func:`cast_block` are not recompiled when only this
file changes: clear the ``__pycache__`` ``*.nbi``/``*.nbc`` files after editing it.

Conventions: the grid is (H, W), row v, column u, pixel (v, u) covering
``x in origin_x + [u, u + 1) * res`` and ``y in origin_y + [v, v + 1) * res``
(row 0 at the bottom); poses (x m, y m, theta rad); ranges in metres.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from pfnets.errors import ShapeError

__all__ = [
    "BLOCK",
    "CHUNK",
    "cast_block",
    "cast_rays",
    "cast_rays_serial",
    "distance_grid",
    "warm_up",
]

_EXIT = 255  # the ray caster's grid: the map's outermost ring of pixels, where a ray leaves
BLOCK = 8  #: poses whose rays are cast together, in lockstep
CHUNK = 64  #: poses per parallel task (one set of scratch arrays each)
_COMPACT = 0.5  # drop finished rays from the pool once at most this share is still going


def distance_grid(walls: np.ndarray) -> np.ndarray:
    """The ray caster's grid of a bool wall grid (H, W): uint8, per pixel the distance in
    pixels from its centre to the nearest wall pixel's centre, truncated (0 on walls),
    capped at 254 and at the pixel's Chebyshev distance to the outermost ring, which
    holds ``_EXIT`` (255): a step from any pixel stays on the grid, so a ray needs no
    bounds check per step and leaves the map where it reaches the ring.

    The distances are exact (the squared distance in integers, then its square root):
    the values of ``scipy.ndimage.distance_transform_edt``, 6-8x faster (a
    1 cm grid of a house has millions of pixels).
    """
    walls = np.ascontiguousarray(walls, dtype=np.bool_)
    if walls.ndim != 2:
        raise ShapeError(f"distance_grid: expected a (H, W) wall grid, got shape {walls.shape}")
    return _rows_to_grid(_column_distances(walls))


#: Distance of a pixel with no wall in its column, pixels: beyond any grid, so the exact
#: distance of every pixel is under it and its square (2^40) is exact in float64.
_FAR = 1 << 20


@njit(cache=True)
def _column_distances(walls):  # pragma: no cover (compiled)
    """Per pixel of ``walls`` (H, W) bool, the distance in pixels to the nearest wall pixel
    of its column (``_FAR`` where the column has none), int32: a sweep up and one down,
    row by row (memory in order)."""
    h, w = walls.shape
    out = np.empty((h, w), np.int32)
    for u in range(w):
        out[0, u] = 0 if walls[0, u] else _FAR
    for v in range(1, h):
        for u in range(w):
            out[v, u] = 0 if walls[v, u] else min(out[v - 1, u] + 1, _FAR)
    for v in range(h - 2, -1, -1):
        for u in range(w):
            out[v, u] = min(out[v, u], out[v + 1, u] + 1)
    return out


@njit(parallel=True, cache=True)
def _rows_to_grid(g):  # pragma: no cover (compiled)
    """The :func:`distance_grid` of the column distances ``g`` (H, W): per row, the squared
    distance ``min over q of (u - q)^2 + g[q]^2`` by the lower envelope of parabolas
    (Felzenszwalb and Huttenlocher's 1-D transform: floats only pick the parabola, the
    value is computed in integers, so it is exact), then its root, truncated and capped."""
    h, w = g.shape
    grid = np.empty((h, w), np.uint8)
    for v in prange(h):
        f = g[v].astype(np.int64) ** 2
        sites = np.empty(w, np.int64)  # the parabolas on the envelope, left to right
        starts = np.empty(w + 1)  # where each one starts being the lowest
        k = 0
        sites[0] = 0
        starts[0] = -np.inf
        for q in range(1, w):
            fq = f[q] + q * q
            while True:  # drop the parabolas the new one is lower than from where they start
                p = sites[k]
                s = (fq - (f[p] + p * p)) / (2.0 * (q - p))
                if s > starts[k]:  # always at k = 0, which starts at -inf
                    break
                k -= 1
            k += 1
            sites[k] = q
            starts[k] = s
        starts[k + 1] = np.inf
        j = 0
        for u in range(w):
            while starts[j + 1] < u:
                j += 1
            p = sites[j]
            d2 = (u - p) * (u - p) + f[p]
            d = math.sqrt(np.float64(d2)) if d2 < 254 * 254 else 254.0  # no root past the cap
            ring = min(v, h - 1 - v, u, w - 1 - u)
            grid[v, u] = _EXIT if ring == 0 else min(np.uint8(d), ring)
    return grid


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


@njit(fastmath=True, cache=True, inline="always")
def _cast_chunk(flat, h, w, x0, y0, res, states, c0, c1, cos_b, sin_b, max_px,
                out):  # fmt: skip  # pragma: no cover (compiled)
    """Ranges (metres) of poses ``c0 <= i < c1`` into ``out[i]``, a block at a time."""
    n = cos_b.shape[0]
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
    for i0 in range(c0, c1, BLOCK):
        i1 = min(c1, i0 + BLOCK)
        cast_block(flat, h, w, x0, y0, res, states, i0, i1, cos_b, sin_b, max_px, px, py, cs,
                   ss, r, fin, idx, live, got)  # fmt: skip
        for i in range(i0, i1):
            for j in range(n):
                out[i, j] = got[(i - i0) * n + j] * res


@njit(parallel=True, fastmath=True, cache=True)
def cast_rays(dist, origin_x, origin_y, res, states, cos_b, sin_b, max_range, out):
    """Expected ranges (K, n) metres of n beams from K poses ``states`` (K, 3) into ``out``.

    ``dist`` (H, W) uint8: the map's :func:`distance_grid` (pixels of ``res`` metres);
    ``cos_b``, ``sin_b`` (n,): the beam directions relative to the heading. Parallel
    over chunks of :data:`CHUNK` poses.
    """
    k = out.shape[0]
    h, w = dist.shape
    flat = dist.ravel()
    max_px = max_range / res
    for c in prange((k + CHUNK - 1) // CHUNK):  # pragma: no cover (compiled)
        _cast_chunk(flat, h, w, origin_x, origin_y, res, states, c * CHUNK,
                    min(k, (c + 1) * CHUNK), cos_b, sin_b, max_px, out)  # fmt: skip


@njit(fastmath=True, cache=True)
def cast_rays_serial(dist, origin_x, origin_y, res, states, cos_b, sin_b, max_range, out):
    """:func:`cast_rays` in the calling thread, the same ranges: for a few poses (a robot's
    own scan), where starting the parallel threads would cost more than the cast."""
    h, w = dist.shape
    max_px = max_range / res
    _cast_chunk(dist.ravel(), h, w, origin_x, origin_y, res, states, 0, out.shape[0], cos_b,
                sin_b, max_px, out)  # fmt: skip


def warm_up() -> None:
    """Compile (or load from numba's cache) :func:`cast_rays` and :func:`cast_rays_serial`
    on a tiny input, for the argument types the callers use (float32 poses, directions
    and ranges)."""
    dist = distance_grid(np.zeros((4, 4), bool))
    args = (np.full((1, 3), 2.0, np.float32), np.ones(1, np.float32), np.zeros(1, np.float32))
    for cast in (cast_rays, cast_rays_serial):
        cast(dist, 0.0, 0.0, 1.0, *args, 2.0, np.zeros((1, 1), np.float32))
