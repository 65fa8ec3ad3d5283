"""The fast PF-net's per-particle work at inference, fused in one numba kernel.

What :func:`~pfnets.localization.map_features.sample_windows` and
:meth:`~pfnets.localization.pfnet.PFNetObservation.joint_features` compute with
torch (and differentiate, for training), this kernel computes without building
any (K, 8, 14, 14) intermediate: per particle, each of the 196 window anchors is
read bilinearly from the two heading bins around the particle's heading, mixed
by the pointwise joint layer with the element's observation half, and max-pooled
and summed into the log-likelihood on the fly. Parallel over particles; no
gradient (the torch path is used whenever autograd records). Equal to the torch
path up to float rounding (``tests/test_map_features.py``).

Shapes: U distinct maps, B batch, K particles, F = 8 features, bins + 1 slices
of P x P features, 196 window positions, 16 joint channels.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

__all__ = ["fast_log_likelihood"]

_FEATURES = 14
_POOLED = 6


@njit(parallel=True, fastmath=True, cache=True)
def fast_log_likelihood(
    volume: np.ndarray,  # (U, bins + 1, P, P, F) float32, channels last
    centre: np.ndarray,  # (U, 2) float32
    rows: np.ndarray,  # (B,) int64: volume row of each element
    states: np.ndarray,  # (B, K, 3) float32
    obs_half: np.ndarray,  # (B, 196, 16) float32
    weight_t: np.ndarray,  # (196, 16, F) float32: the joint layer's map half, transposed
    dense: np.ndarray,  # (6, 6, 16) float32
    dense_bias: float,
    cell: float,
    ring: int,
) -> np.ndarray:
    """Log-likelihoods (B, K) float32 of the fast PF-net (see the module)."""
    batch, particles = states.shape[0], states.shape[1]
    bins = volume.shape[1] - 1
    pside = volume.shape[2]
    nf = volume.shape[4]  # 8 (the loops below use the literal for speed)
    half = pside  # S / 2 in cells: the lattice side S is 2 P
    out = np.empty((batch, particles), dtype=np.float32)
    flat = volume.reshape(-1)
    lo = np.float32(ring)
    hi = np.float32(pside - 1 - ring)
    two_pi = 2.0 * math.pi
    for n in prange(batch * particles):
        b = n // particles
        k = n - b * particles
        u = rows[b]
        x, y, theta = states[b, k, 0], states[b, k, 1], states[b, k, 2]
        ct, st = math.cos(theta), math.sin(theta)
        z = (theta % two_pi) * (bins / two_pi)
        low = min(max(int(math.floor(z)), 0), bins - 1)
        frac = z - low
        feats = np.zeros((_FEATURES, _FEATURES, nf), dtype=np.float32)
        for s in range(2):
            slot = low + s
            share = frac if s == 1 else 1.0 - frac
            a = slot * two_pi / bins
            fx, fy = math.cos(a), math.sin(a)
            lx, ly = -fy, fx
            dx0 = x - centre[u, 0]
            dy0 = y - centre[u, 1]
            for p in range(_FEATURES):
                fwd = (27.5 - 2 * p) * cell
                for q in range(_FEATURES):
                    left = (13.5 - 2 * q) * cell
                    wx = dx0 + fwd * ct - left * st
                    wy = dy0 + fwd * st + left * ct
                    pp = (half - 0.5 - (wx * fx + wy * fy) / cell) * 0.5
                    qq = (half - 0.5 - (wx * lx + wy * ly) / cell) * 0.5
                    pp = min(max(pp, lo), hi)
                    qq = min(max(qq, lo), hi)
                    i0 = min(int(pp), pside - 2)
                    j0 = min(int(qq), pside - 2)
                    ti = pp - i0
                    tj = qq - j0
                    w00 = share * (1 - ti) * (1 - tj)
                    w01 = share * (1 - ti) * tj
                    w10 = share * ti * (1 - tj)
                    w11 = share * ti * tj
                    # Flat offsets into the contiguous volume: fewer index multiplies.
                    at = (((u * (bins + 1) + slot) * pside + i0) * pside + j0) * 8
                    down = at + pside * 8
                    for c in range(8):
                        feats[p, q, c] += (
                            w00 * flat[at + c]
                            + w01 * flat[at + 8 + c]
                            + w10 * flat[down + c]
                            + w11 * flat[down + 8 + c]
                        )
        joint = np.empty((_FEATURES, _FEATURES, 16), dtype=np.float32)
        for p in range(_FEATURES):
            for q in range(_FEATURES):
                pos = p * _FEATURES + q
                # A scalar accumulator over a literal 8 features (unrolled, in a
                # register): ~3x faster than accumulating into the array.
                for o in range(16):
                    acc = obs_half[b, pos, o]
                    for c in range(8):
                        acc += feats[p, q, c] * weight_t[pos, o, c]
                    joint[p, q, o] = max(acc, np.float32(0.0))
        total = dense_bias
        best = np.empty(16, dtype=np.float32)
        for i in range(_POOLED):
            for j in range(_POOLED):
                for o in range(16):
                    best[o] = joint[2 * i, 2 * j, o]
                for di in range(3):
                    for dj in range(3):
                        for o in range(16):
                            best[o] = max(best[o], joint[2 * i + di, 2 * j + dj, o])
                for o in range(16):
                    total += best[o] * dense[i, j, o]
        out[b, k] = total
    return out
