"""Compiled kernels of the classical observation models (numba, parallel over particles).

Each kernel scores K particles of one map against one scan, fused: no (K, beams)
intermediate is stored and no Python runs per particle or beam.

Ray casting (the beam model's expected ranges) is :mod:`pfnets.raycast`'s sphere
tracing on the map's distance grid (:func:`~pfnets.raycast.distance_grid`, built per
map by the models), a block of particles at a time (:func:`~pfnets.raycast.cast_block`).

Conventions: the grid is (H, W), row v, column u, pixel (v, u) covering
``x in origin_x + [u, u + 1) * res`` and ``y in origin_y + [v, v + 1) * res``
(row 0 at the bottom); poses (x m, y m, theta rad); ranges in metres.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from pfnets import raycast
from pfnets.filtering.numpy_belief import wrap
from pfnets.raycast import BLOCK, CHUNK, cast_block

__all__ = [
    "beam_log_likelihood",
    "field_log_likelihood",
    "amcl_motion",
    "warm_up",
]

_COMBINE_PRODUCT = 0  # the textbook: the log-likelihood is the sum over beams of log p
_COMBINE_AMCL = 1  # ROS AMCL: log(1 + sum over beams of p^3)


@njit(parallel=True, fastmath=True, cache=True)
def beam_log_likelihood(
    dist, origin_x, origin_y, res, states, cos_b, sin_b, ranges, max_range,
    z_hit, z_short, z_max, z_rand, sigma_hit, lambda_short, combine, out,
):  # fmt: skip
    """The beam model's log-likelihood of the scan ``ranges`` (n,) for K poses, into ``out`` (K,).

    Per beam (AMCL's form, metres): ``p = z_hit exp(-(z - z*)^2 / (2 sigma_hit^2))
    + z_short lambda e^(-lambda z) [z < z*] + z_max [z >= max_range]
    + z_rand / max_range [z < max_range]``, ``z*`` ray cast in ``dist`` (as
    :func:`pfnets.raycast.cast_rays`, a block of particles at a time). Beams combine as a product
    (``combine`` 0: sum of log p) or as AMCL does (1: log(1 + sum p^3)).

    What depends on the reading alone (the short-reading term, the max / random
    floor) is computed once per beam, not per particle; the Gaussian is skipped
    where it is below 1e-16 of z_hit (|z - z*| > 8.6 sigma); the product is
    accumulated directly and its log taken every 16 beams, so a beam costs its ray
    cast and at most one exp.
    """
    k = states.shape[0]
    n = ranges.shape[0]
    h, w = dist.shape
    flat = dist.ravel()
    max_px = max_range / res
    two_var = 2.0 * sigma_hit * sigma_hit
    far = 74.0 * sigma_hit * sigma_hit  # gap^2 beyond which exp(-gap^2 / two_var) < 1e-16
    short = np.empty(n)
    floor = np.empty(n)
    for j in range(n):
        short[j] = z_short * lambda_short * math.exp(-lambda_short * ranges[j])
        floor[j] = z_max if ranges[j] >= max_range else z_rand / max_range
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
                total = 0.0
                product = 1.0
                for j in range(n):
                    gap = ranges[j] - got[(i - i0) * n + j] * res
                    p = floor[j]
                    if gap < 0.0:
                        p += short[j]
                    if gap * gap < far:
                        p += z_hit * math.exp(-gap * gap / two_var)
                    if combine == _COMBINE_PRODUCT:
                        product *= p
                        if j % 16 == 15:  # 16 factors, each >= min(z_rand / max, z_max)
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


@njit(fastmath=True, cache=True)
def amcl_motion(states, dx, dy, dtheta, a1, a2, a3, a4, eps, out):
    """AMCL's odometry motion model on K poses (the same maths as
    ``models.AMCLOdometryMotion``, for one robot): ``states`` (K, 3), the odometry
    (dx, dy, dtheta) in the robot frame, standard normals ``eps`` (K, 3) -> ``out`` (K, 3).
    """
    trans = math.hypot(dx, dy)
    rot1 = 0.0 if trans < 0.01 else math.atan2(dy, dx)
    rot2 = wrap(dtheta - rot1)
    n1 = min(abs(wrap(rot1)), abs(wrap(rot1 - math.pi)))
    n2 = min(abs(wrap(rot2)), abs(wrap(rot2 - math.pi)))
    s_rot1 = math.sqrt(a1 * n1 * n1 + a2 * trans * trans)
    s_trans = math.sqrt(a3 * trans * trans + a4 * (n1 * n1 + n2 * n2))
    s_rot2 = math.sqrt(a1 * n2 * n2 + a2 * trans * trans)
    for i in range(states.shape[0]):  # pragma: no cover (compiled)
        heading = states[i, 2] + rot1 + s_rot1 * eps[i, 0]
        t = trans + s_trans * eps[i, 1]
        out[i, 0] = states[i, 0] + t * math.cos(heading)
        out[i, 1] = states[i, 1] + t * math.sin(heading)
        out[i, 2] = wrap(heading + rot2 + s_rot2 * eps[i, 2])


def warm_up() -> None:
    """Compile (or load from numba's cache) every kernel on a tiny input, the ray caster's
    (:func:`pfnets.raycast.warm_up`) included."""
    raycast.warm_up()
    dist = raycast.distance_grid(np.zeros((4, 4), bool))
    states = np.full((1, 3), 2.0, np.float32)
    cb = np.ones(1, np.float32)
    sb = np.zeros(1, np.float32)
    z = np.ones(1, np.float32)
    out = np.zeros(1, np.float32)
    beam_log_likelihood(dist, 0.0, 0.0, 1.0, states, cb, sb, z, 2.0, 0.9, 0.1, 0.05, 0.05,
                        0.2, 0.1, 0, out)  # fmt: skip
    field_log_likelihood(
        np.ones((4, 4), np.float32), 0.0, 0.0, 1.0, states, cb, sb, z, 2.0, -1.0, 0, out
    )
    amcl_motion(states, 0.1, 0.0, 0.1, 0.1, 0.1, 0.1, 0.1, np.zeros((1, 3), np.float32),
                np.empty_like(states))  # fmt: skip
