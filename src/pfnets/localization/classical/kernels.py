"""Compiled kernels of the classical observation models (numba, parallel over particles).

Each kernel scores K particles of one map against one scan, fused: no (K, beams)
intermediate is stored and no Python runs per particle or beam.

Ray casting (the beam model's expected ranges) is sphere tracing on the map's
distance transform: from the particle, step along the beam by the distance to
the nearest wall (minus half a pixel, so a step never crosses a wall pixel),
until that distance is under one pixel or the range passes ``max_range``.
A beam in open space takes a handful of steps; the result is the range to
the first wall pixel, within a pixel.

Conventions: the grid is (H, W), row v, column u, pixel (v, u) covering
``x in origin_x + [u, u + 1) * res`` and ``y in origin_y + [v, v + 1) * res``
(row 0 at the bottom); poses (x m, y m, theta rad); ranges in metres.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

__all__ = ["beam_log_likelihood", "field_log_likelihood", "cast_rays", "warm_up"]

_COMBINE_PRODUCT = 0  # the textbook: the log-likelihood is the sum over beams of log p
_COMBINE_AMCL = 1  # ROS AMCL: log(1 + sum over beams of p^3)


@njit(fastmath=True, cache=True, inline="always")
def _cast(dist, x, y, c, s, max_px):  # pragma: no cover (compiled)
    """Range in pixels from (x, y) pixel coordinates along (c, s) to the first wall pixel."""
    h, w = dist.shape
    r = 0.0
    while True:
        u = int(math.floor(x + r * c))
        v = int(math.floor(y + r * s))
        if u < 0 or v < 0 or u >= w or v >= h:
            return max_px  # left the map: nothing to hit
        d = dist[v, u]
        if d < 1:
            return r
        r += d - 0.5
        if r >= max_px:
            return max_px


@njit(parallel=True, fastmath=True, cache=True)
def cast_rays(dist, origin_x, origin_y, res, states, cos_b, sin_b, max_range, out):
    """Expected ranges (K, n) metres of n beams from K poses ``states`` (K, 3) into ``out``.

    ``dist`` (H, W) uint8: distance in pixels from each pixel to the nearest wall
    pixel (0 on walls, capped at 255: a step of at most 255 pixels); ``cos_b``,
    ``sin_b`` (n,): the beam directions relative to the heading.
    """
    k, n = out.shape
    max_px = max_range / res
    for i in prange(k):  # pragma: no cover (compiled)
        x = (states[i, 0] - origin_x) / res
        y = (states[i, 1] - origin_y) / res
        ct, st = math.cos(states[i, 2]), math.sin(states[i, 2])
        for j in range(n):
            c = ct * cos_b[j] - st * sin_b[j]
            s = st * cos_b[j] + ct * sin_b[j]
            out[i, j] = _cast(dist, x, y, c, s, max_px) * res


@njit(parallel=True, fastmath=True, cache=True)
def beam_log_likelihood(
    dist, origin_x, origin_y, res, states, cos_b, sin_b, ranges, max_range,
    z_hit, z_short, z_max, z_rand, sigma_hit, lambda_short, combine, out,
):  # fmt: skip
    """The beam model's log-likelihood of the scan ``ranges`` (n,) for K poses, into ``out`` (K,).

    Per beam (AMCL's form, metres): ``p = z_hit exp(-(z - z*)^2 / (2 sigma_hit^2))
    + z_short lambda e^(-lambda z) [z < z*] + z_max [z >= max_range]
    + z_rand / max_range [z < max_range]``, ``z*`` ray cast in the map. Beams
    combine as a product (``combine`` 0: sum of log p) or as AMCL does (1: log(1 +
    sum p^3)).

    What depends on the reading alone (the short-reading term, the max / random
    floor) is computed once per beam, not per particle; the Gaussian is skipped
    where it is below 1e-16 of z_hit (|z - z*| > 8.6 sigma); the product is
    accumulated directly and its log taken every 16 beams, so a beam costs its ray
    cast and at most one exp.
    """
    k = states.shape[0]
    n = ranges.shape[0]
    max_px = max_range / res
    two_var = 2.0 * sigma_hit * sigma_hit
    far = 74.0 * sigma_hit * sigma_hit  # gap^2 beyond which exp(-gap^2 / two_var) < 1e-16
    short = np.empty(n)
    floor = np.empty(n)
    for j in range(n):
        short[j] = z_short * lambda_short * math.exp(-lambda_short * ranges[j])
        floor[j] = z_max if ranges[j] >= max_range else z_rand / max_range
    for i in prange(k):  # pragma: no cover (compiled)
        x = (states[i, 0] - origin_x) / res
        y = (states[i, 1] - origin_y) / res
        ct, st = math.cos(states[i, 2]), math.sin(states[i, 2])
        total = 0.0
        product = 1.0
        for j in range(n):
            c = ct * cos_b[j] - st * sin_b[j]
            s = st * cos_b[j] + ct * sin_b[j]
            gap = ranges[j] - _cast(dist, x, y, c, s, max_px) * res
            p = floor[j]
            if gap < 0.0:
                p += short[j]
            if gap * gap < far:
                p += z_hit * math.exp(-gap * gap / two_var)
            if combine == _COMBINE_PRODUCT:
                product *= p
                if j % 16 == 15:  # 16 factors, each >= min(z_rand / max, z_max): no underflow
                    total += math.log(product)
                    product = 1.0
            else:
                total += p * p * p
        if combine == _COMBINE_PRODUCT:
            out[i] = total + math.log(product)
        else:
            out[i] = math.log(1.0 + total)


@njit(parallel=True, fastmath=True, cache=True)
def field_log_likelihood(field, origin_x, origin_y, res, states, cos_b, sin_b, ranges,
                         max_range, outside, combine, out):  # fmt: skip
    """The likelihood field's log-likelihood of ``ranges`` (n,) for K poses, into ``out`` (K,).

    ``field`` (H, W) float32 holds each pixel's per-beam score, precomputed once per
    map from the distance d to the nearest wall: log p (``combine`` 0) or p (1),
    ``p = z_hit exp(-d^2 / (2 sigma_hit^2)) + z_rand / max_range``; ``outside`` is the
    score of an endpoint off the map. Beams that read ``max_range`` have no
    endpoint and are skipped, as in AMCL. So a beam costs one lookup.
    """
    k = states.shape[0]
    n = ranges.shape[0]
    h, w = field.shape
    inv = 1.0 / res
    for i in prange(k):  # pragma: no cover (compiled)
        ct, st = math.cos(states[i, 2]), math.sin(states[i, 2])
        x, y = states[i, 0] - origin_x, states[i, 1] - origin_y
        total = 0.0
        for j in range(n):
            z = ranges[j]
            if z >= max_range:
                continue
            c = ct * cos_b[j] - st * sin_b[j]
            s = st * cos_b[j] + ct * sin_b[j]
            u = int(math.floor((x + z * c) * inv))
            v = int(math.floor((y + z * s) * inv))
            p = field[v, u] if 0 <= u < w and 0 <= v < h else outside
            total += p if combine == _COMBINE_PRODUCT else p * p * p
        out[i] = total if combine == _COMBINE_PRODUCT else math.log(1.0 + total)


def warm_up() -> None:
    """Compile (or load from numba's cache) every kernel on a tiny input."""
    dist = np.ones((4, 4), np.uint8)
    states = np.zeros((1, 3), np.float32)
    cb = np.ones(1, np.float32)
    sb = np.zeros(1, np.float32)
    z = np.ones(1, np.float32)
    cast_rays(dist, 0.0, 0.0, 1.0, states, cb, sb, 2.0, np.zeros((1, 1), np.float32))
    out = np.zeros(1, np.float32)
    beam_log_likelihood(dist, 0.0, 0.0, 1.0, states, cb, sb, z, 2.0, 0.9, 0.1, 0.05, 0.05,
                        0.2, 0.1, 0, out)  # fmt: skip
    field_log_likelihood(
        np.ones((4, 4), np.float32), 0.0, 0.0, 1.0, states, cb, sb, z, 2.0, -1.0, 0, out
    )
