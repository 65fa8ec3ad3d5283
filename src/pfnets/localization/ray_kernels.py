"""The compiled likelihood of a predicted scan against rays cast in the map (numba).

The floor-plan-depth localizer (:mod:`~pfnets.localization.floorplan_depth`) predicts,
per ray, a range and its scale from a camera frame (:class:`~pfnets.localization.ray_net.RayNet`);
:func:`ray_log_likelihood` scores K poses of one map against that prediction, fused:
the rays are cast by :mod:`pfnets.raycast`'s sphere tracing on the map's distance grid
(:func:`~pfnets.raycast.distance_grid`), a block of particles at a time, and no
(K, rays) intermediate is stored.

Conventions: the grid is (H, W), row v, column u, pixel (v, u) covering
``x in origin_x + [u, u + 1) * res`` and ``y in origin_y + [v, v + 1) * res``
(row 0 at the bottom); poses (x m, y m, theta rad); ranges in metres.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from pfnets import raycast
from pfnets.raycast import BLOCK, CHUNK, cast_block

__all__ = ["ray_log_likelihood", "warm_up"]


@njit(parallel=True, fastmath=True, cache=True)
def ray_log_likelihood(
    dist, origin_x, origin_y, res, states, cos_b, sin_b, mean, scale, max_range, z_rand,
    gaussian, weight, out,
):  # fmt: skip
    """A predicted scan's log-likelihood for K poses, into ``out`` (K,): per ray j,
    ``p = (1 - z_rand) f(z* | mean_j, scale_j) + z_rand / max_range`` with ``z*`` the
    range ray cast in ``dist`` from the pose (:func:`pfnets.raycast.cast_block`, as the
    beam model casts) and ``f`` the Laplace density ``exp(-|z* - m| / s) / 2s``
    (``gaussian`` 0) or the Gaussian ``exp(-(z* - m)^2 / 2s^2) / (sqrt(2 pi) s)`` (1);
    ``out = weight * sum_j log p``.

    ``mean``, ``scale`` (n,) metres: what an image network predicts for each ray (the
    floor-plan-depth model); ``weight`` < 1 tempers rays whose errors are correlated.
    """
    k = states.shape[0]
    n = mean.shape[0]
    h, w = dist.shape
    flat = dist.ravel()
    max_px = max_range / res
    peak = np.empty(n)
    inv = np.empty(n)
    for j in range(n):
        inv[j] = 1.0 / scale[j]
        norm = 2.0 * scale[j] if gaussian == 0 else math.sqrt(2.0 * math.pi) * scale[j]
        peak[j] = (1.0 - z_rand) / norm
    floor = z_rand / max_range
    for c in prange((k + CHUNK - 1) // CHUNK):  # pragma: no cover (compiled)
        size = BLOCK * n  # one block's scratch, allocated apart (each thread its own)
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
                total = 0.0
                for j in range(n):
                    gap = (mean[j] - got[(i - i0) * n + j] * res) * inv[j]
                    e = abs(gap) if gaussian == 0 else 0.5 * gap * gap
                    total += math.log(peak[j] * math.exp(-e) + floor)
                out[i] = weight * total


def warm_up() -> None:
    """Compile (or load from numba's cache) :func:`ray_log_likelihood` on a tiny input,
    the ray caster's (:func:`pfnets.raycast.warm_up`) included."""
    raycast.warm_up()
    dist = raycast.distance_grid(np.zeros((4, 4), bool))
    states = np.full((1, 3), 2.0, np.float32)
    one, zero = np.ones(1, np.float32), np.zeros(1, np.float32)
    out = np.zeros(1, np.float32)
    ray_log_likelihood(dist, 0.0, 0.0, 1.0, states, one, zero, one, one, 2.0, 0.05, 0, 1.0, out)
