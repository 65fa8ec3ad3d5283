"""The fast PF-net's fused kernel: its vector helpers, and the kernel against the torch path
on the cases the plain comparison in ``test_map_features.py`` leaves out (elements that
share a map, particles on and off the heading bins, a particle count that is not a
multiple of the kernel's chunk)."""

from __future__ import annotations

import math

import numpy as np
import torch
from numba import njit

from pfnets.bench.pfnet import random_map, random_observation
from pfnets.localization import MapBatch, PFNetConfig, build_pfnet
from pfnets.localization.fast_kernels import (
    fma_scalar,
    lane_sum,
    load8,
    load16,
    matvec,
    muladd,
    store,
    vmax,
    zeros8,
    zeros16,
)
from pfnets.localization.map_features import sample_windows


@njit
def _helpers(a: np.ndarray, w: np.float32, mat: np.ndarray, out: np.ndarray) -> np.float32:
    """out[16:24] = w * a[32:40] =: x; out[0:16] = max(a[0:16] + x @ mat (8 x 16),
    a[16:32]) =: top; returns sum(top * a[0:16]). Indices signed and unsigned."""
    x = fma_scalar(zeros8(), w, load8(a, np.uint64(32)))
    store(out, 16, x)
    joint = matvec(load16(a, 0), x, mat, np.uint64(0))
    top = vmax(joint, load16(a, np.uint64(16)))
    store(out, np.uint64(0), top)
    return lane_sum(muladd(zeros16(), top, load16(a, 0)))


def test_vector_helpers_match_numpy() -> None:
    rng = np.random.default_rng(0)
    a = rng.normal(size=48).astype(np.float32)
    mat = rng.normal(size=128).astype(np.float32)
    w = np.float32(0.7)
    out = np.zeros(24, dtype=np.float32)
    total = _helpers(a, w, mat, out)
    x = w * a[32:40]
    top = np.maximum(a[0:16] + x @ mat.reshape(8, 16), a[16:32])
    np.testing.assert_allclose(out[16:24], x, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(out[0:16], top, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(total, float(top @ a[0:16]), rtol=1e-5, atol=1e-5)


def test_fused_kernel_matches_torch_with_shared_maps_and_headings_on_bins() -> None:
    torch.manual_seed(7)
    net = build_pfnet(PFNetConfig(map_features="global", orientation_bins=16)).eval()
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.05 * torch.randn_like(p))
    two = random_map(2, 320, seed=8)
    maps = MapBatch(  # elements 0 and 2 share a map: one volume row
        two.map[[0, 1, 0]], two.size[[0, 1, 0]], two.resolution[[0, 1, 0]], two.origin[[0, 1, 0]]
    )
    obs = random_observation("rgb", 3, seed=8)
    g = torch.Generator().manual_seed(9)
    k = 45  # 135 particles: the last chunk of 32 is partly filled
    xy = 0.5 + 5.4 * torch.rand(3, k, 2, generator=g)
    theta = torch.rand(3, k, 1, generator=g) * 14 - 7  # several turns, both signs
    theta[:, :10, 0] = torch.arange(10) * 2 * math.pi / 16  # exactly on bins
    states = torch.cat([xy, theta], -1)
    bound = net.observation_model(maps)
    with torch.inference_mode():
        assert bound.volume().index is not None
        fused = bound(states, obs)  # the numba kernel
    with torch.no_grad():
        features = bound.model.checked_features(states, obs, 3)
        reference = bound.model.joint_features(sample_windows(bound.volume(), states), features)
    assert fused.shape == (3, k)
    assert torch.allclose(fused, reference, atol=1e-4, rtol=1e-4), float(
        (fused - reference).abs().max()
    )


def test_kernel_benchmark_runs_small() -> None:
    """``pfnets bench --only pfnet``'s kernel figure: one entry per K, from the kernel."""
    from pfnets.bench.pfnet import bench_fast_kernel

    result = bench_fast_kernel(ks=(20, 33), map_side=200, repeats=1, warmup=0)
    assert set(result["ms_per_step"]) == {20, 33} and min(result["ms_per_step"].values()) > 0
    assert result["numba_threads"] >= 1
