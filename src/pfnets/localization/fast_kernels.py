"""The fast PF-net's per-particle work at inference, fused in one numba kernel.

What :func:`~pfnets.localization.map_features.sample_windows` and
:func:`~pfnets.localization.pfnet_core.pointwise_head` compute with torch (and
differentiate, for training), this kernel computes without building
any (K, 8, 14, 14) intermediate: per particle, each of the 196 window anchors is
read bilinearly from the two heading bins around the particle's heading, mixed
by the pointwise joint layer with the element's observation half, and max-pooled
and summed into the log-likelihood on the fly. Parallel over particles; no
gradient: ``PFNetConfig.backend`` says when it runs (``"auto"``: on CPU when no
gradient is required; :mod:`~pfnets.localization.pfnet_fast`). Equal to the torch
path up to float rounding (``tests/test_map_features.py``).

Geometry: for a particle (x, y, theta) and bin angle a, the lattice coordinates
of window anchor (p, q) are affine in (p, q) (cells of ``cell``, d = the
particle's offset from the lattice centre in cells, S = 2 P)::

    row = (S/2 - 1/2 - d.f_a - 27.5 cos(theta - a) - 13.5 sin(a - theta)) / 2
          + p cos(theta - a) + q sin(a - theta)
    col = (S/2 - 1/2 - d.l_a + 27.5 sin(a - theta) - 13.5 cos(theta - a)) / 2
          - p sin(a - theta) + q cos(theta - a)

with f_a = (cos a, sin a), l_a = (-sin a, cos a); so each anchor costs four
multiply-adds before its bilinear read.

Shapes: U distinct maps, B batch, K particles, F = 8 features, bins + 1 slices
of P x P features, 196 window positions, 16 joint channels.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from pfnets.localization.pfnet_core import FAST_POOLED_SIDE as _POOLED
from pfnets.localization.pfnet_core import FEATURES as _FEATURES

__all__ = ["fast_log_likelihood"]


@njit(parallel=True, fastmath=True, cache=True)
def fast_log_likelihood(
    volume: np.ndarray,  # (U, bins + 1, P, P, F) float32, channels last
    centre: np.ndarray,  # (U, 2) float32
    rows: np.ndarray,  # (B,) int64: volume row of each element
    states: np.ndarray,  # (B, K, 3) float32
    obs_half: np.ndarray,  # (B, 196, 16) float32
    weight: np.ndarray,  # (196, F, 16) float32: the joint layer's map half
    dense: np.ndarray,  # (6, 6, 16) float32
    dense_bias: float,
    cell: float,
    ring: int,
) -> np.ndarray:
    """Log-likelihoods (B, K) float32 of the fast PF-net (see the module)."""
    batch, particles = states.shape[0], states.shape[1]
    bins = volume.shape[1] - 1
    pside = volume.shape[2]
    # F = volume.shape[4] is 8: the loops below use the literal (unrolled, vectorized).
    half = pside  # S / 2 in cells: the lattice side S is 2 P
    out = np.empty((batch, particles), dtype=np.float32)
    flat = volume.reshape(-1)
    obs_flat = obs_half.reshape(-1)
    w_flat = weight.reshape(-1)
    dense_flat = dense.reshape(-1)
    lo = np.float32(ring)
    hi = np.float32(pside - 1 - ring)
    two_pi = 2.0 * math.pi
    one = np.float32(1.0)
    for n in prange(batch * particles):
        b = n // particles
        k = n - b * particles
        u = rows[b]
        x, y, theta = states[b, k, 0], states[b, k, 1], states[b, k, 2]
        z = (theta % two_pi) * (bins / two_pi)
        low = min(max(int(math.floor(z)), 0), bins - 1)
        frac = z - low
        feats = np.empty(_FEATURES * _FEATURES * 8, dtype=np.float32)  # (p, q, c) flat
        # Per bin, lattice coordinates are affine in the window index (p, q):
        # (the formulas of the module's docstring).
        dx0 = (x - centre[u, 0]) / cell
        dy0 = (y - centre[u, 1]) / cell
        a0 = low * two_pi / bins
        a1 = (low + 1) * two_pi / bins
        cf0 = math.cos(theta - a0)
        sf0 = math.sin(a0 - theta)
        cf1 = math.cos(theta - a1)
        sf1 = math.sin(a1 - theta)
        r00 = 0.5 * (
            half - 0.5 - (dx0 * math.cos(a0) + dy0 * math.sin(a0)) - 27.5 * cf0 - 13.5 * sf0
        )
        c00 = 0.5 * (
            half - 0.5 - (dy0 * math.cos(a0) - dx0 * math.sin(a0)) + 27.5 * sf0 - 13.5 * cf0
        )
        r01 = 0.5 * (
            half - 0.5 - (dx0 * math.cos(a1) + dy0 * math.sin(a1)) - 27.5 * cf1 - 13.5 * sf1
        )
        c01 = 0.5 * (
            half - 0.5 - (dy0 * math.cos(a1) - dx0 * math.sin(a1)) + 27.5 * sf1 - 13.5 * cf1
        )
        share0, share1 = np.float32(1.0 - frac), np.float32(frac)
        base0 = (u * (bins + 1) + low) * pside * pside * 8
        base1 = base0 + pside * pside * 8
        for p in range(_FEATURES):
            for q in range(_FEATURES):
                # Eight scalar accumulators (one per feature) over 2 bins x 4 taps: they
                # stay in registers, and the loads of 8 contiguous floats vectorize.
                c0 = c1 = c2 = c3 = c4 = c5 = c6 = c7 = np.float32(0.0)
                for s in range(2):
                    if s == 0:
                        pp = r00 + p * cf0 + q * sf0
                        qq = c00 - p * sf0 + q * cf0
                    else:
                        pp = r01 + p * cf1 + q * sf1
                        qq = c01 - p * sf1 + q * cf1
                    pp = min(max(pp, lo), hi)
                    qq = min(max(qq, lo), hi)
                    i0 = min(int(pp), pside - 2)
                    j0 = min(int(qq), pside - 2)
                    ti = np.float32(pp - i0)
                    tj = np.float32(qq - j0)
                    share = share0 if s == 0 else share1
                    # float32 ones: with the literal 1 the tap weights (and every one of
                    # the 32 products below) were computed in float64, each load
                    # converted; in float32 the kernel runs in about half the time.
                    w00 = share * (one - ti) * (one - tj)
                    w01 = share * (one - ti) * tj
                    w10 = share * ti * (one - tj)
                    w11 = share * ti * tj
                    # Unsigned offsets: numba then skips the negative-index wraparound
                    # test on each of the 32 loads below.
                    at = np.uint64((base0 if s == 0 else base1) + (i0 * pside + j0) * 8)
                    dn = at + np.uint64(pside * 8)
                    c0 += w00 * flat[at] + w01 * flat[at + 8] + w10 * flat[dn] + w11 * flat[dn + 8]
                    c1 += (
                        w00 * flat[at + 1]
                        + w01 * flat[at + 9]
                        + w10 * flat[dn + 1]
                        + w11 * flat[dn + 9]
                    )
                    c2 += (
                        w00 * flat[at + 2]
                        + w01 * flat[at + 10]
                        + w10 * flat[dn + 2]
                        + w11 * flat[dn + 10]
                    )
                    c3 += (
                        w00 * flat[at + 3]
                        + w01 * flat[at + 11]
                        + w10 * flat[dn + 3]
                        + w11 * flat[dn + 11]
                    )
                    c4 += (
                        w00 * flat[at + 4]
                        + w01 * flat[at + 12]
                        + w10 * flat[dn + 4]
                        + w11 * flat[dn + 12]
                    )
                    c5 += (
                        w00 * flat[at + 5]
                        + w01 * flat[at + 13]
                        + w10 * flat[dn + 5]
                        + w11 * flat[dn + 13]
                    )
                    c6 += (
                        w00 * flat[at + 6]
                        + w01 * flat[at + 14]
                        + w10 * flat[dn + 6]
                        + w11 * flat[dn + 14]
                    )
                    c7 += (
                        w00 * flat[at + 7]
                        + w01 * flat[at + 15]
                        + w10 * flat[dn + 7]
                        + w11 * flat[dn + 15]
                    )
                fa = (p * _FEATURES + q) * 8
                feats[fa] = c0
                feats[fa + 1] = c1
                feats[fa + 2] = c2
                feats[fa + 3] = c3
                feats[fa + 4] = c4
                feats[fa + 5] = c5
                feats[fa + 6] = c6
                feats[fa + 7] = c7
        joint = np.empty((_FEATURES, _FEATURES, 16), dtype=np.float32)
        for p in range(_FEATURES):
            for q in range(_FEATURES):
                pos = p * _FEATURES + q
                # Sixteen independent accumulators (one per output channel): a single
                # accumulator chains 8 dependent multiply-adds per output and is bound by
                # their latency; these run side by side (and vectorize).
                ob = (b * 196 + pos) * 16
                j0, j1, j2, j3, j4, j5, j6, j7, j8, j9, j10, j11, j12, j13, j14, j15 = (
                    obs_flat[ob + 0],
                    obs_flat[ob + 1],
                    obs_flat[ob + 2],
                    obs_flat[ob + 3],
                    obs_flat[ob + 4],
                    obs_flat[ob + 5],
                    obs_flat[ob + 6],
                    obs_flat[ob + 7],
                    obs_flat[ob + 8],
                    obs_flat[ob + 9],
                    obs_flat[ob + 10],
                    obs_flat[ob + 11],
                    obs_flat[ob + 12],
                    obs_flat[ob + 13],
                    obs_flat[ob + 14],
                    obs_flat[ob + 15],
                )
                for c in range(8):
                    fc = feats[pos * 8 + c]
                    wb = (pos * 8 + c) * 16
                    j0 += fc * w_flat[wb + 0]
                    j1 += fc * w_flat[wb + 1]
                    j2 += fc * w_flat[wb + 2]
                    j3 += fc * w_flat[wb + 3]
                    j4 += fc * w_flat[wb + 4]
                    j5 += fc * w_flat[wb + 5]
                    j6 += fc * w_flat[wb + 6]
                    j7 += fc * w_flat[wb + 7]
                    j8 += fc * w_flat[wb + 8]
                    j9 += fc * w_flat[wb + 9]
                    j10 += fc * w_flat[wb + 10]
                    j11 += fc * w_flat[wb + 11]
                    j12 += fc * w_flat[wb + 12]
                    j13 += fc * w_flat[wb + 13]
                    j14 += fc * w_flat[wb + 14]
                    j15 += fc * w_flat[wb + 15]
                row = joint[p, q]
                row[0] = max(j0, np.float32(0.0))
                row[1] = max(j1, np.float32(0.0))
                row[2] = max(j2, np.float32(0.0))
                row[3] = max(j3, np.float32(0.0))
                row[4] = max(j4, np.float32(0.0))
                row[5] = max(j5, np.float32(0.0))
                row[6] = max(j6, np.float32(0.0))
                row[7] = max(j7, np.float32(0.0))
                row[8] = max(j8, np.float32(0.0))
                row[9] = max(j9, np.float32(0.0))
                row[10] = max(j10, np.float32(0.0))
                row[11] = max(j11, np.float32(0.0))
                row[12] = max(j12, np.float32(0.0))
                row[13] = max(j13, np.float32(0.0))
                row[14] = max(j14, np.float32(0.0))
                row[15] = max(j15, np.float32(0.0))
        total = np.float32(dense_bias)
        flat_joint = joint.reshape(-1)
        for i in range(_POOLED):
            for j in range(_POOLED):
                # 3x3 max over 16 channels held in 16 scalars (vectorizes), then the
                # dense layer's share of this pooled cell.
                corner = ((2 * i) * _FEATURES + 2 * j) * 16
                m0, m1, m2, m3, m4, m5, m6, m7, m8, m9, m10, m11, m12, m13, m14, m15 = (
                    flat_joint[corner + 0],
                    flat_joint[corner + 1],
                    flat_joint[corner + 2],
                    flat_joint[corner + 3],
                    flat_joint[corner + 4],
                    flat_joint[corner + 5],
                    flat_joint[corner + 6],
                    flat_joint[corner + 7],
                    flat_joint[corner + 8],
                    flat_joint[corner + 9],
                    flat_joint[corner + 10],
                    flat_joint[corner + 11],
                    flat_joint[corner + 12],
                    flat_joint[corner + 13],
                    flat_joint[corner + 14],
                    flat_joint[corner + 15],
                )
                for di in range(3):
                    for dj in range(3):
                        r = ((2 * i + di) * _FEATURES + 2 * j + dj) * 16
                        m0 = max(m0, flat_joint[r + 0])
                        m1 = max(m1, flat_joint[r + 1])
                        m2 = max(m2, flat_joint[r + 2])
                        m3 = max(m3, flat_joint[r + 3])
                        m4 = max(m4, flat_joint[r + 4])
                        m5 = max(m5, flat_joint[r + 5])
                        m6 = max(m6, flat_joint[r + 6])
                        m7 = max(m7, flat_joint[r + 7])
                        m8 = max(m8, flat_joint[r + 8])
                        m9 = max(m9, flat_joint[r + 9])
                        m10 = max(m10, flat_joint[r + 10])
                        m11 = max(m11, flat_joint[r + 11])
                        m12 = max(m12, flat_joint[r + 12])
                        m13 = max(m13, flat_joint[r + 13])
                        m14 = max(m14, flat_joint[r + 14])
                        m15 = max(m15, flat_joint[r + 15])
                d = (i * _POOLED + j) * 16
                total += (
                    m0 * dense_flat[d + 0]
                    + m1 * dense_flat[d + 1]
                    + m2 * dense_flat[d + 2]
                    + m3 * dense_flat[d + 3]
                    + m4 * dense_flat[d + 4]
                    + m5 * dense_flat[d + 5]
                    + m6 * dense_flat[d + 6]
                    + m7 * dense_flat[d + 7]
                    + m8 * dense_flat[d + 8]
                    + m9 * dense_flat[d + 9]
                    + m10 * dense_flat[d + 10]
                    + m11 * dense_flat[d + 11]
                    + m12 * dense_flat[d + 12]
                    + m13 * dense_flat[d + 13]
                    + m14 * dense_flat[d + 14]
                    + m15 * dense_flat[d + 15]
                )
        out[b, k] = total
    return out
