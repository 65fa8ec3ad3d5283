"""Losses: eq. 9 (weighted-mean squared error with wrapped angle term) and the mixture NLL."""

from __future__ import annotations

import math

import pytest
import torch
from scipy import stats

from pfnets.filtering import losses


def test_weighted_mse_is_the_error_of_the_weighted_mean() -> None:
    g = torch.Generator().manual_seed(0)
    states = torch.randn(4, 6, 2, generator=g, dtype=torch.float64)
    log_weights = torch.randn(4, 6, generator=g, dtype=torch.float64)
    target = torch.randn(4, 2, generator=g, dtype=torch.float64)
    mean = (torch.softmax(log_weights, -1)[..., None] * states).sum(1)
    want = ((mean - target) ** 2 * torch.tensor([1.0, 0.5], dtype=torch.float64)).sum(-1)
    got = losses.weighted_mse(states, log_weights, target, scale=(1.0, 0.5))
    assert got.shape == (4,) and torch.allclose(got, want)
    uniform = losses.weighted_mse(states, None, target)
    assert torch.allclose(uniform, ((states.mean(1) - target) ** 2).sum(-1))


def test_pose_mse_wraps_the_angle_error() -> None:
    """Particles at pi - 0.05, target at -pi + 0.05: an error of 0.1 rad, not 2 pi - 0.1."""
    states = torch.tensor([[[1.0, 2.0, math.pi - 0.05], [1.0, 4.0, math.pi - 0.05]]])
    target = torch.tensor([[0.0, 3.0, -math.pi + 0.05]])
    loss = losses.pose_mse(states, None, target)
    assert loss.item() == pytest.approx(1.0 + losses.PAPER_BETA * 0.1**2, rel=1e-5)
    assert losses.pose_mse(states, None, target, beta=0.0).item() == pytest.approx(1.0)
    with pytest.raises(ValueError, match=r"\(\.\.\., K, 3\)"):
        losses.pose_mse(states[..., :2], None, target[..., :2])


def test_mixture_nll_matches_scipy() -> None:
    """One particle: the Gaussian NLL; two: -log of the weighted density sum."""
    states = torch.tensor([[[0.0, 1.0], [2.0, -1.0]]], dtype=torch.float64)
    target = torch.tensor([[0.5, 0.2]], dtype=torch.float64)
    sigma = (0.3, 0.8)
    log_weights = torch.log(torch.tensor([[0.3, 0.7]], dtype=torch.float64))
    got = losses.mixture_nll(states, log_weights, target, bandwidth=sigma)
    density = sum(
        w * stats.norm.pdf(0.5, s[0], sigma[0]) * stats.norm.pdf(0.2, s[1], sigma[1])
        for w, s in zip((0.3, 0.7), ((0.0, 1.0), (2.0, -1.0)), strict=True)
    )
    assert got.item() == pytest.approx(-math.log(density))
    far = losses.mixture_nll(states, log_weights, target + 1e3, bandwidth=0.1)
    assert torch.isfinite(far).all()  # logsumexp: no log(0)


def test_mixture_nll_wraps_angles() -> None:
    states = torch.tensor([[[math.pi - 0.05]]], dtype=torch.float64)
    target = torch.tensor([[-math.pi + 0.05]], dtype=torch.float64)
    got = losses.mixture_nll(states, None, target, bandwidth=0.2, angular=0)
    assert got.item() == pytest.approx(-stats.norm.logpdf(0.1, 0.0, 0.2))


def test_losses_broadcast_over_time_and_gradcheck() -> None:
    g = torch.Generator().manual_seed(1)
    states = torch.randn(2, 3, 5, 3, generator=g, dtype=torch.float64, requires_grad=True)
    log_weights = torch.randn(2, 3, 5, generator=g, dtype=torch.float64, requires_grad=True)
    target = torch.randn(2, 3, 3, generator=g, dtype=torch.float64)
    assert losses.pose_mse(states, log_weights, target).shape == (2, 3)
    assert torch.autograd.gradcheck(
        lambda s, w: losses.pose_mse(s, w, target), (states, log_weights)
    )
    assert torch.autograd.gradcheck(
        lambda s, w: losses.mixture_nll(s, w, target, bandwidth=(0.5, 0.5, 0.3), angular=2),
        (states, log_weights),
    )


def test_bad_input_raises() -> None:
    states = torch.zeros(2, 5, 3)
    with pytest.raises(ValueError, match=r"target of shape \(\.\.\., D\) = \(2, 3\), got \(2, 2\)"):
        losses.weighted_mse(states, None, torch.zeros(2, 2))
    with pytest.raises(
        ValueError, match=r"log_weights of shape \(\.\.\., K\) = \(2, 5\), got \(2, 4\)"
    ):
        losses.weighted_mse(states, torch.zeros(2, 4), torch.zeros(2, 3))
    with pytest.raises(ValueError, match=r"scale of shape \(D,\)"):
        losses.weighted_mse(states, None, torch.zeros(2, 3), scale=(1.0, 2.0))
    with pytest.raises(ValueError, match="bandwidth must be positive"):
        losses.mixture_nll(states, None, torch.zeros(2, 3), bandwidth=0.0)
    with pytest.raises(ValueError, match="all log-weights are -inf"):
        losses.pose_mse(states, torch.full((2, 5), -math.inf), torch.zeros(2, 3))
