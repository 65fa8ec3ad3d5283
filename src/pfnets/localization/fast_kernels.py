"""The fast PF-net's per-particle work at inference, fused in one numba kernel.

What :func:`~pfnets.localization.map_features.sample_windows` and
:func:`~pfnets.localization.pfnet_core.pointwise_head` compute with torch (and
differentiate, for training), this kernel computes without building
any (K, 8, 14, 14) intermediate: per particle, each window anchor is read
bilinearly from the two heading bins around the particle's heading, mixed by the
pointwise joint layer with the element's observation half, and max-pooled and
summed into the log-likelihood on the fly. Parallel over particles; no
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

with f_a = (cos a, sin a), l_a = (-sin a, cos a).

Vectorization. Numba leaves LLVM's SLP vectorizer off (it miscompiled, numba
#8705) and LLVM unrolls loops of 8 or 16 iterations completely before its loop
vectorizer sees them, so a loop over the 8 features or the 16 joint channels
compiles to scalar code whatever its form. Here the channel vectors are values
of their own type (:data:`F8`, :data:`F16`: LLVM ``<8 x float>``,
``<16 x float>``, one or two AVX registers) with a few intrinsics (:func:`load8`,
:func:`fma_scalar`, :func:`matvec`, ...), so per anchor the kernel issues 8
vector multiply-adds for the 2 bins x 4 taps of the bilinear read, 16 for the
joint layer (8 features x 2 halves of 16 channels) and one vector max per
pool cell it reaches. The tap offsets and weights of all anchors of one bin are
computed first, in a loop over anchors that the loop vectorizer does vectorize
(:func:`_taps`). Only the 13 x 13 anchors that a 3/2 'valid' pool cell reads are
computed (row and column 13 of the 14 x 14 window feed none); the pool runs
along each window row in registers and keeps one (6, 6, 16) buffer per thread.

Shapes: U distinct maps, B batch, K particles, F = 8 features, bins + 1 slices
of P x P features, 196 window positions, 16 joint channels.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from llvmlite import ir
from numba import njit, prange, types
from numba.extending import intrinsic as _numba_intrinsic
from numba.extending import models, register_model

from pfnets.errors import ShapeError
from pfnets.localization.pfnet_core import FAST_POOLED_SIDE as _POOLED
from pfnets.localization.pfnet_core import FEATURE_SIDE as _FEATURE_SIDE

__all__ = ["fast_log_likelihood", "Float32Vector", "F8", "F16"]


class Float32Vector(types.Type):
    """A numba type for an LLVM vector of ``lanes`` float32 (no Python object: it lives
    only inside jitted code, in registers)."""

    def __init__(self, lanes: int) -> None:
        self.lanes = lanes
        super().__init__(name=f"float32x{lanes}")


@register_model(Float32Vector)
class _VectorModel(models.PrimitiveModel):
    def __init__(self, dmm: Any, fe_type: Float32Vector) -> None:
        super().__init__(dmm, fe_type, ir.VectorType(ir.FloatType(), fe_type.lanes))


# Typed as Any: jitted code calls an intrinsic without its first parameter (typingctx).
_intrinsic: Any = _numba_intrinsic

#: The 8 map features of a window anchor, and the 16 joint channels.
F8 = Float32Vector(8)
F16 = Float32Vector(16)
_I32 = ir.IntType(32)
# The kernel's own arithmetic is compiled with fastmath; the intrinsics match it.
_FAST = ("fast",)


def _splat(builder: ir.IRBuilder, scalar: ir.Value, lanes: int) -> ir.Value:
    """``scalar`` in every lane (a broadcast)."""
    vt = ir.VectorType(scalar.type, lanes)
    vec = builder.insert_element(ir.Constant(vt, ir.Undefined), scalar, ir.Constant(_I32, 0))
    mask = ir.Constant(ir.VectorType(_I32, lanes), [0] * lanes)
    return builder.shuffle_vector(vec, ir.Constant(vt, ir.Undefined), mask)


def _lane(builder: ir.IRBuilder, vec: ir.Value, lane: int, lanes: int) -> ir.Value:
    """Lane ``lane`` of ``vec`` in every one of ``lanes`` lanes."""
    mask = ir.Constant(ir.VectorType(_I32, lanes), [lane] * lanes)
    return builder.shuffle_vector(vec, ir.Constant(vec.type, ir.Undefined), mask)


def _fma(builder: ir.IRBuilder, a: ir.Value, b: ir.Value, c: ir.Value) -> ir.Value:
    """a * b + c; fast-math flags let LLVM fuse it into one vfmadd."""
    return builder.fadd(builder.fmul(a, b, flags=_FAST), c, flags=_FAST)


def _address(
    context: Any, builder: ir.IRBuilder, arrty: Any, arr: ir.Value, index: ir.Value, indexty: Any
) -> ir.Value:
    """The address of element ``index`` of a 1-d float32 array (no bounds check)."""
    data = context.make_array(arrty)(context, builder, arr).data
    return builder.gep(data, [context.cast(builder, index, indexty, types.intp)])


def _vector_at(builder: ir.IRBuilder, address: ir.Value, lanes: int) -> ir.Value:
    """``address`` as a pointer to ``lanes`` float32 (unaligned: 4-byte alignment)."""
    return builder.bitcast(address, ir.VectorType(ir.FloatType(), lanes).as_pointer())


def _loader(vty: Float32Vector) -> Callable[..., Any]:
    @_intrinsic
    def load(typingctx: Any, arr: Any, index: Any) -> Any:
        def codegen(context: Any, builder: ir.IRBuilder, sig: Any, args: Any) -> ir.Value:
            at = _address(context, builder, sig.args[0], args[0], args[1], sig.args[1])
            return builder.load(_vector_at(builder, at, vty.lanes), align=4)

        return vty(arr, index), codegen

    return load


#: ``load8(arr, i)``, ``load16(arr, i)``: arr[i : i + 8] / arr[i : i + 16] of a 1-d
#: float32 array as one vector (no bounds check).
load8 = _loader(F8)
load16 = _loader(F16)


def _zeros(vty: Float32Vector) -> Callable[..., Any]:
    @_intrinsic
    def zeros(typingctx: Any) -> Any:
        def codegen(context: Any, builder: ir.IRBuilder, sig: Any, args: Any) -> ir.Value:
            return ir.Constant(ir.VectorType(ir.FloatType(), vty.lanes), [0.0] * vty.lanes)

        return vty(), codegen

    return zeros


zeros8 = _zeros(F8)
zeros16 = _zeros(F16)


@_intrinsic
def store(typingctx: Any, arr: Any, index: Any, vec: Any) -> Any:
    """``arr[index : index + lanes] = vec`` (1-d float32 array, no bounds check)."""

    def codegen(context: Any, builder: ir.IRBuilder, sig: Any, args: Any) -> Any:
        at = _address(context, builder, sig.args[0], args[0], args[1], sig.args[1])
        builder.store(args[2], _vector_at(builder, at, vec.lanes), align=4)
        return context.get_dummy_value()

    return types.none(arr, index, vec), codegen


@_intrinsic
def fma_scalar(typingctx: Any, acc: Any, weight: Any, vec: Any) -> Any:
    """``acc + weight * vec``, ``weight`` a float32 scalar."""

    def codegen(context: Any, builder: ir.IRBuilder, sig: Any, args: Any) -> ir.Value:
        w = context.cast(builder, args[1], sig.args[1], types.float32)
        return _fma(builder, _splat(builder, w, acc.lanes), args[2], args[0])

    return acc(acc, weight, vec), codegen


@_intrinsic
def matvec(typingctx: Any, acc: Any, x: Any, mat: Any, index: Any) -> Any:
    """``acc + sum_c x[c] * mat[index + n c : index + n (c + 1)]``: a (m, n) row-major
    block of the 1-d float32 array ``mat`` times the m lanes of ``x``, n = acc's lanes."""
    n, m = acc.lanes, x.lanes

    def codegen(context: Any, builder: ir.IRBuilder, sig: Any, args: Any) -> ir.Value:
        out, xv = args[0], args[1]
        row0 = _address(context, builder, sig.args[2], args[2], args[3], sig.args[3])
        for c in range(m):  # unrolled here, at code generation
            at = builder.gep(row0, [ir.Constant(ir.IntType(64), n * c)])
            row = builder.load(_vector_at(builder, at, n), align=4)
            out = _fma(builder, _lane(builder, xv, c, n), row, out)
        return out

    return acc(acc, x, mat, index), codegen


@_intrinsic
def vmax(typingctx: Any, a: Any, b: Any) -> Any:
    """The lane-wise maximum (``llvm.maxnum``: one vmaxps under fast-math)."""

    def codegen(context: Any, builder: ir.IRBuilder, sig: Any, args: Any) -> ir.Value:
        vt = args[0].type
        name = f"llvm.maxnum.v{a.lanes}f32"
        fn = builder.module.globals.get(name) or ir.Function(
            builder.module, ir.FunctionType(vt, [vt, vt]), name
        )
        return builder.call(fn, [args[0], args[1]], fastmath=_FAST)

    return a(a, b), codegen


@_intrinsic
def muladd(typingctx: Any, acc: Any, a: Any, b: Any) -> Any:
    """``acc + a * b`` lane-wise."""

    def codegen(context: Any, builder: ir.IRBuilder, sig: Any, args: Any) -> ir.Value:
        return _fma(builder, args[1], args[2], args[0])

    return acc(acc, a, b), codegen


@_intrinsic
def lane_sum(typingctx: Any, a: Any) -> Any:
    """The sum of the lanes (float32)."""

    def codegen(context: Any, builder: ir.IRBuilder, sig: Any, args: Any) -> ir.Value:
        total = builder.extract_element(args[0], ir.Constant(_I32, 0))
        for i in range(1, a.lanes):
            lane = builder.extract_element(args[0], ir.Constant(_I32, i))
            total = builder.fadd(total, lane, flags=_FAST)
        return total

    return types.float32(a), codegen


#: Rows (and columns) of the 14 x 14 window that a 3/2 'valid' pool cell reads: 13.
_USED = 2 * _POOLED + 1
#: Particles per task of the parallel loop (each task allocates its buffers once).
_CHUNK = 32


@njit(fastmath=True, inline="always")
def _taps(
    anchors: np.ndarray,  # (2, 169) float32: p and q of each used anchor
    row0: np.float32,
    col0: np.float32,
    cos_: np.float32,
    sin_: np.float32,
    share: np.float32,
    lo: np.float32,
    hi: np.float32,
    limit: np.int32,
    pside: np.int32,
    offsets: np.ndarray,  # (2, 169) int32, written at [s]
    weights: np.ndarray,  # (2, 4, 169) float32, written at [s]
    s: int,
) -> None:
    """For bin ``s`` (0: below the heading, 1: above) of one particle: each used anchor's
    offset (in floats) of its top-left tap in the bin's P x P x 8 slice and its four
    bilinear weights times the bin's ``share`` (the module's geometry; float32, one
    vectorized loop over anchors). ``limit`` = P - 2, the last top-left tap row / column;
    every integer is int32 (numba would widen int32 arithmetic to int64, which AVX2
    converts lane by lane)."""
    one = np.float32(1.0)
    none = np.int32(0)
    for n in range(anchors.shape[1]):
        p = anchors[0, n]
        q = anchors[1, n]
        pp = min(max(row0 + p * cos_ + q * sin_, lo), hi)
        qq = min(max(col0 - p * sin_ + q * cos_, lo), hi)
        # Clamped both ways: a non-finite pose reads the slice's corner, never outside it.
        i0 = max(min(np.int32(pp), limit), none)
        j0 = max(min(np.int32(qq), limit), none)
        ti = pp - np.float32(i0)
        tj = qq - np.float32(j0)
        up = share * (one - ti)
        down = share * ti
        offsets[s, n] = (i0 * pside + j0) * np.int32(8)
        weights[s, 0, n] = up * (one - tj)
        weights[s, 1, n] = up * tj
        weights[s, 2, n] = down * (one - tj)
        weights[s, 3, n] = down * tj


@njit(inline="always", fastmath=True)
def _particle_taps(
    anchors, x, y, theta, centre_x, centre_y, cell, bins, half, lo, hi, limit, pside,
    offsets, weights,
):  # fmt: skip
    """One particle's taps into its two neighbouring heading bins (``_taps`` for each,
    weighted by the heading's share of each); returns the lower bin. Inlined into
    :func:`fast_log_likelihood` (numba's IR inlining: the same code as written there)."""
    two_pi = 2.0 * math.pi
    z = (theta % two_pi) * (bins / two_pi)
    low = min(max(int(math.floor(z)), 0), bins - 1)
    frac = z - low
    dx = (x - centre_x) / cell
    dy = (y - centre_y) / cell
    for s in range(2):
        a = (low + s) * two_pi / bins
        cf = math.cos(theta - a)
        sf = math.sin(a - theta)
        fwd = dx * math.cos(a) + dy * math.sin(a)  # d.f_a
        left = dy * math.cos(a) - dx * math.sin(a)  # d.l_a
        row0 = 0.5 * (half - 0.5 - fwd - 27.5 * cf - 13.5 * sf)
        col0 = 0.5 * (half - 0.5 - left + 27.5 * sf - 13.5 * cf)
        share = np.float32(1.0 - frac) if s == 0 else np.float32(frac)
        _taps(
            anchors, np.float32(row0), np.float32(col0), np.float32(cf),
            np.float32(sf), share, lo, hi, limit, np.int32(pside), offsets, weights, s,
        )  # fmt: skip
    return low


@njit(inline="always", fastmath=True)
def _pooled_joint(flat, base0, base1, down, offsets, weights, obs_flat, b, w_flat, pooled):
    """The joint layer at each of the window's positions, ReLU and max-pool 3/2 into
    ``pooled`` (P x P x 16), for one particle of element ``b`` whose features are read
    at the taps ``offsets``, ``weights`` from the two bins at ``base0`` and ``base1``.
    Inlined into :func:`fast_log_likelihood`."""
    zero = zeros16()
    for c in range(_POOLED * _POOLED):
        store(pooled, np.uint64(16 * c), zero)
    for p in range(_USED):
        # The pool rows that window row p belongs to (2 i <= p <= 2 i + 2): one or
        # two; when one, both name it (a max is idempotent).
        row_a = np.uint64(min(p // 2, _POOLED - 1) * _POOLED * 16)
        row_b = np.uint64(max((p - 1) // 2, 0) * _POOLED * 16)
        run = zero  # max over this row's anchors of the pool cell in progress
        for q in range(_USED):
            t = p * _USED + q
            at0 = np.uint64(base0 + offsets[0, t])
            at1 = np.uint64(base1 + offsets[1, t])
            f = fma_scalar(zeros8(), weights[0, 0, t], load8(flat, at0))
            f = fma_scalar(f, weights[0, 1, t], load8(flat, at0 + np.uint64(8)))
            f = fma_scalar(f, weights[0, 2, t], load8(flat, at0 + down))
            f = fma_scalar(f, weights[0, 3, t], load8(flat, at0 + down + np.uint64(8)))
            f = fma_scalar(f, weights[1, 0, t], load8(flat, at1))
            f = fma_scalar(f, weights[1, 1, t], load8(flat, at1 + np.uint64(8)))
            f = fma_scalar(f, weights[1, 2, t], load8(flat, at1 + down))
            f = fma_scalar(f, weights[1, 3, t], load8(flat, at1 + down + np.uint64(8)))
            pos = p * _FEATURE_SIDE + q
            obs = load16(obs_flat, np.uint64((b * 196 + pos) * 16))
            joint = matvec(obs, f, w_flat, np.uint64(pos * 128))
            run = vmax(run, joint)  # starting from 0: the ReLU
            if q % 2 == 0 and q > 0:  # pool column q / 2 - 1 is complete
                o = np.uint64((q // 2 - 1) * 16)
                store(pooled, row_a + o, vmax(load16(pooled, row_a + o), run))
                store(pooled, row_b + o, vmax(load16(pooled, row_b + o), run))
                run = vmax(zero, joint)  # column q also opens the next cell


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
    if volume.shape[4] != 8 or obs_half.shape[2] != 16 or weight.shape[1] != 8:
        raise ShapeError("fast_log_likelihood: expected F = 8 features and 16 joint channels")
    batch, particles = states.shape[0], states.shape[1]
    bins = volume.shape[1] - 1
    pside = volume.shape[2]
    half = pside  # S / 2 in cells: the lattice side S is 2 P
    out = np.empty((batch, particles), dtype=np.float32)
    flat = volume.reshape(-1)
    obs_flat = obs_half.reshape(-1)
    w_flat = weight.reshape(-1)
    dense_flat = dense.reshape(-1)
    lo = np.float32(ring)
    hi = np.float32(pside - 1 - ring)
    limit = np.int32(pside - 2)
    down = np.uint64(pside * 8)  # one lattice row further, in floats
    anchors = np.empty((2, _USED * _USED), dtype=np.float32)
    for t in range(_USED * _USED):
        anchors[0, t] = t // _USED
        anchors[1, t] = t % _USED
    total = batch * particles
    for chunk in prange((total + _CHUNK - 1) // _CHUNK):
        pooled = np.empty(_POOLED * _POOLED * 16, dtype=np.float32)
        offsets = np.empty((2, _USED * _USED), dtype=np.int32)
        weights = np.empty((2, 4, _USED * _USED), dtype=np.float32)
        for n in range(chunk * _CHUNK, min(total, (chunk + 1) * _CHUNK)):
            b = n // particles
            k = n - b * particles
            u = rows[b]
            x, y, theta = states[b, k, 0], states[b, k, 1], states[b, k, 2]
            low = _particle_taps(
                anchors, x, y, theta, centre[u, 0], centre[u, 1], cell, bins, half, lo, hi,
                limit, pside, offsets, weights,
            )  # fmt: skip
            base0 = (u * (bins + 1) + low) * pside * pside * 8
            _pooled_joint(
                flat, base0, base0 + pside * pside * 8, down, offsets, weights, obs_flat, b,
                w_flat, pooled,
            )  # fmt: skip
            acc = zeros16()
            for c in range(_POOLED * _POOLED):
                at = np.uint64(16 * c)
                acc = muladd(acc, load16(pooled, at), load16(dense_flat, at))
            out[b, k] = np.float32(dense_bias) + lane_sum(acc)
    return out
