"""The fast PF-net: map features once per map, sampled per particle.

Reference for every comparison: the same map branch run per particle on its own
local map widened by the receptive margin (``GlobalMapBranch.window_features``),
the computation the feature volume replaces.
"""

from __future__ import annotations

import math

import pytest
import torch

from pfnets.bench.pfnet import random_map, random_observation
from pfnets.errors import ConfigError
from pfnets.localization import FastPFNetObservation, PFNetConfig, PFNetObservation, build_pfnet
from pfnets.localization.local_maps import LOCAL_MAP_CELL, prepare_map
from pfnets.localization.map_features import (
    GlobalMapBranch,
    feature_volume,
    reference_windows,
    sample_windows,
)

BINS = 16


@pytest.fixture(scope="module")
def setup():
    torch.manual_seed(0)
    maps = random_map(1, 400)  # 8 m x 8 m, walls every 3 m, clutter
    prepared = prepare_map(maps.map, maps.size, maps.resolution, maps.origin, LOCAL_MAP_CELL)
    branch = GlobalMapBranch(1)
    with torch.no_grad():
        for p in branch.parameters():  # away from the init's zero biases and unit scales
            p.add_(0.1 * torch.randn_like(p))
        volume = feature_volume(branch, prepared, maps.size, BINS)
    return maps, prepared, branch, volume


def _on_lattice(volume, i0: int, j0: int, k: int) -> torch.Tensor:
    """A pose whose local map's cell (0, 0) is lattice cell (i0, j0) of bin k (even i0, j0)."""
    theta = 2 * math.pi * k / BINS
    fwd = torch.tensor([math.cos(theta), math.sin(theta)])
    left = torch.tensor([-math.sin(theta), math.cos(theta)])
    s, c = volume.side, volume.cell
    xy = volume.centre[0] + fwd * (s / 2 - i0 - 28.0) * c + left * (s / 2 - j0 - 14.0) * c
    return torch.tensor([[[float(xy[0]), float(xy[1]), theta]]])


def _relative_rms(a: torch.Tensor, ref: torch.Tensor) -> float:
    return float((a - ref).square().mean().sqrt() / ref.std())


def test_volume_equals_per_particle_branch_on_lattice_and_bins(setup) -> None:
    _, prepared, branch, volume = setup
    s = volume.side
    for i0, j0, k in [
        (s // 2 - 10, s // 2 - 14, 0),
        (s // 2 - 20, s // 2 - 6, 3),
        (s // 2 - 4, s // 2 - 30, 9),
        (s // 2 - 16, s // 2 - 16, 12),
    ]:
        states = _on_lattice(volume, i0, j0, k)
        with torch.no_grad():
            got = sample_windows(volume, states)
            ref = branch.window_features(reference_windows(prepared, states))
        assert ref.abs().max() > 0.5  # the features are not trivially zero
        assert torch.allclose(got, ref, atol=2e-4), float((got - ref).abs().max())


@pytest.mark.parametrize(
    ("offset", "tolerance"),
    [(0.0, 0.25), (0.25, 0.32), (0.5, 0.34)],  # measured 0.19, 0.25, 0.26
)
def test_volume_close_to_per_particle_branch_anywhere(setup, offset, tolerance) -> None:
    """Off the lattice (positions uniform in the map) on the bins' headings, a quarter
    and half way between bins: relative RMS error of the 14 x 14 x 8 windows.

    The error is the interpolation of 32 cm features (on a bin) plus that of the
    heading between bins; for this untrained network with perturbed weights it
    stays under the stated bounds, and the windows of poses 0.5 m away differ
    from the reference by more (0.37 on the bins).
    """
    _, prepared, branch, volume = setup
    g = torch.Generator().manual_seed(1)
    xy = 1 + torch.rand(1, 300, 2, generator=g) * 6
    theta = (torch.randint(0, BINS, (1, 300, 1), generator=g) + offset) * 2 * math.pi / BINS
    states = torch.cat([xy, theta], -1)
    with torch.no_grad():
        got = sample_windows(volume, states)
        ref = branch.window_features(reference_windows(prepared, states))
        shifted = branch.window_features(
            reference_windows(prepared, states + torch.tensor([0.5, 0.0, 0.0]))
        )
    error = _relative_rms(got, ref)
    assert error < tolerance
    assert _relative_rms(shifted, ref) > 1.4 * error  # the measure tells a wrong window


def test_shared_maps_give_the_same_windows(setup) -> None:
    """Elements sharing a map read one volume row; the windows do not change."""
    maps, *_ = setup
    net = build_pfnet(PFNetConfig(map_features="global", orientation_bins=4)).eval()
    two = type(maps)(
        maps.map.repeat(2, 1, 1, 1),
        maps.size.repeat(2, 1),
        maps.resolution.repeat(2),
        maps.origin.repeat(2, 1),
    )
    g = torch.Generator().manual_seed(2)
    states = torch.cat(
        [1 + 6 * torch.rand(2, 20, 2, generator=g), torch.rand(2, 20, 1, generator=g) * 6.3 - 3.15],
        -1,
    )
    with torch.no_grad():
        bound = net.observation_model(two)
        shared = bound.volume()
        assert shared.index is not None and shared.volume.shape[0] == 1
        alone = net.observation.feature_volume(bound.prepared, two.size)
        assert alone.index is None and alone.volume.shape[0] == 2
        assert torch.allclose(
            sample_windows(shared, states), sample_windows(alone, states), atol=1e-5
        )


def test_fused_kernel_matches_torch_path() -> None:
    torch.manual_seed(3)
    net = build_pfnet(PFNetConfig(map_features="global", orientation_bins=8)).eval()
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.05 * torch.randn_like(p))
    maps = random_map(2, 300, seed=4)
    obs = random_observation("rgb", 2, seed=4)
    g = torch.Generator().manual_seed(5)
    states = torch.cat(
        [6 * torch.rand(2, 50, 2, generator=g), torch.rand(2, 50, 1, generator=g) * 12 - 6], -1
    )
    bound = net.observation_model(maps)
    with torch.inference_mode():
        fused = bound(states, obs)  # no autograd: the numba kernel
    with torch.enable_grad():
        torch_path = bound(states.requires_grad_(), obs)
        torch_path.sum().backward()  # and the torch path differentiates w.r.t. the poses
    assert states.grad is not None and states.grad.abs().sum() > 0
    assert torch.allclose(fused, torch_path.detach(), atol=1e-4, rtol=1e-4)


def test_volume_is_recomputed_after_an_update_and_reused_otherwise() -> None:
    torch.manual_seed(6)
    net = build_pfnet(PFNetConfig(map_features="global", orientation_bins=4))
    maps = random_map(1, 200)
    bound = net.observation_model(maps)
    first = bound.volume()
    assert bound.volume() is first
    opt = torch.optim.SGD(net.parameters(), lr=0.1)
    states = torch.rand(1, 5, 3) * 3
    bound(states, random_observation("rgb", 1)).sum().backward()
    opt.step()
    second = bound.volume()
    assert second is not first
    assert not torch.allclose(second.volume, first.volume)


def test_global_variant_rejects_bad_settings() -> None:
    with pytest.raises(ValueError, match="map_features"):
        PFNetConfig(map_features="tiled")
    with pytest.raises(ValueError, match="orientation_bins"):
        PFNetConfig(map_features="global", orientation_bins=0)
    with pytest.raises(ValueError, match="observation_width"):
        PFNetConfig(observation_width=0)


# ------------------------------------------------------------------ backends (config)
def _backend_setup(backend: str):
    torch.manual_seed(7)
    net = build_pfnet(map_features="global", orientation_bins=8, backend=backend).eval()
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.05 * torch.randn_like(p))
    maps = random_map(2, 300, seed=8)
    g = torch.Generator().manual_seed(9)
    states = torch.cat(
        [6 * torch.rand(2, 40, 2, generator=g), torch.rand(2, 40, 1, generator=g) * 12 - 6], -1
    )
    return net, net.observation_model(maps), states, random_observation("rgb", 2, seed=8)


def _spy_kernel(monkeypatch) -> list[int]:
    """Count the calls of the numba kernel (and still run it)."""
    from pfnets.localization import fast_kernels

    calls: list[int] = []
    kernel = fast_kernels.fast_log_likelihood

    def counted(*args):
        calls.append(1)
        return kernel(*args)

    monkeypatch.setattr(fast_kernels, "fast_log_likelihood", counted)
    return calls


@pytest.mark.parametrize("grad", [False, True])
def test_backend_selects_what_it_says(monkeypatch, grad: bool) -> None:
    """torch: never the kernel; numba: always (refused with a gradient); auto: the kernel
    exactly when on the CPU and no gradient is required. The grad mode alone never
    overrides an explicit setting."""
    calls = _spy_kernel(monkeypatch)
    results = {}
    for backend in ("torch", "numba", "auto"):
        net, bound, states, obs = _backend_setup(backend)
        volume = bound.volume()
        before = len(calls)
        with torch.set_grad_enabled(grad):
            if backend == "numba" and grad:
                with pytest.raises(ConfigError, match="'numba' computes no gradient"):
                    bound(states, obs)
                continue
            results[backend] = bound(states, obs).detach()
            chosen = net.observation.backend_for(states, volume)
        used = "numba" if len(calls) > before else "torch"
        expected = {"torch": "torch", "numba": "numba", "auto": "torch" if grad else "numba"}
        assert used == chosen == expected[backend], (backend, grad)
    # The backends agree to float rounding.
    for backend, got in results.items():
        assert (got - results["torch"]).abs().max() < 1e-5, backend


def test_auto_takes_the_kernel_with_grad_mode_on_but_nothing_to_differentiate(monkeypatch):
    calls = _spy_kernel(monkeypatch)
    net, bound, states, obs = _backend_setup("auto")
    net.requires_grad_(False)
    with torch.enable_grad():
        bound(states, obs)
        assert len(calls) == 1
        bound(states.clone().requires_grad_(), obs)  # a gradient w.r.t. the poses: torch
    assert len(calls) == 1


def test_backend_settings_are_checked() -> None:
    with pytest.raises(ConfigError, match="backend must be one of"):
        PFNetConfig(map_features="global", backend="cuda")
    with pytest.raises(ConfigError, match="needs map_features='global'"):
        PFNetConfig(backend="numba")  # the faithful variant has no kernel
    assert PFNetConfig().backend == "auto"


def test_each_variant_is_its_own_class() -> None:
    fast = build_pfnet(PFNetConfig(map_features="global")).observation
    faithful = build_pfnet(PFNetConfig()).observation
    assert isinstance(fast, FastPFNetObservation) and not isinstance(fast, PFNetObservation)
    assert isinstance(faithful, PFNetObservation) and not isinstance(faithful, FastPFNetObservation)
    assert hasattr(fast, "joint1") and not hasattr(fast, "joint3")
    assert hasattr(faithful, "joint3") and not hasattr(faithful, "joint1")
    with pytest.raises(ConfigError, match="faithful variant"):
        PFNetObservation(PFNetConfig(map_features="global"))
    with pytest.raises(ConfigError, match="fast variant"):
        FastPFNetObservation(PFNetConfig())


def test_parameter_order_is_the_model_files_and_checkpoints_order() -> None:
    """Optimizer checkpoints index parameters by position: both classes register the map
    branch, the observation branch, the joint layers and the dense layer in that order."""
    for config, joints in (
        (PFNetConfig(), ["joint3", "joint5"]),
        (PFNetConfig(map_features="global"), ["joint1"]),
    ):
        names = [n.split(".")[1] for n, _ in build_pfnet(config).named_parameters()]
        order = list(dict.fromkeys(n for n in names if n))
        assert order == ["map_branch", "observation_branch", *joints, "dense"]
