"""Belief: construction, shape checks, normalization, ESS, (circular) mean, degenerate weights."""

from __future__ import annotations

import math

import pytest
import torch

from pfnets.filtering import Belief, DegenerateBeliefError
from pfnets.geometry import wrap_angle


def test_uniform_by_default_and_normalized() -> None:
    belief = Belief(torch.zeros(2, 4, 3))
    assert (belief.batch_size, belief.num_particles, belief.state_dim) == (2, 4, 3)
    assert torch.allclose(belief.log_weights, torch.full((2, 4), -math.log(4)))
    raw = Belief(
        torch.zeros(2, 4, 3), torch.tensor([[0.0, 1.0, 2.0, 3.0], [5.0, 5.0, 5.0, -math.inf]])
    )
    normalized = raw.normalized()
    assert torch.allclose(torch.logsumexp(normalized.log_weights, -1), torch.zeros(2), atol=1e-6)
    assert torch.allclose(normalized.weights(), raw.weights())
    assert torch.allclose(normalized.weights()[1], torch.tensor([1 / 3, 1 / 3, 1 / 3, 0.0]))
    # huge log-weights do not overflow
    huge = Belief(torch.zeros(1, 2, 1), torch.tensor([[1000.0, 1000.0]])).normalized()
    assert torch.allclose(huge.log_weights, torch.full((1, 2), -math.log(2)))


def test_bad_shapes_raise_with_both_shapes() -> None:
    with pytest.raises(
        ValueError, match=r"states of shape \(B, K, D\) = \(\*, \*, \*\), got \(4, 3\)"
    ):
        Belief(torch.zeros(4, 3))
    with pytest.raises(ValueError, match=r"log_weights of shape \(B, K\) = \(2, 4\), got \(2, 5\)"):
        Belief(torch.zeros(2, 4, 3), torch.zeros(2, 5))
    with pytest.raises(TypeError, match="floating-point states"):
        Belief(torch.zeros(2, 4, 3, dtype=torch.long))
    with pytest.raises(TypeError, match="torch.Tensor"):
        Belief([[[0.0]]])  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="K=0"):
        Belief(torch.zeros(2, 0, 3))


def test_ess() -> None:
    log_weights = torch.log(
        torch.tensor([[0.25, 0.25, 0.25, 0.25], [1.0, 0.0, 0.0, 0.0], [0.5, 0.5, 0.0, 0.0]])
    )
    ess = Belief(torch.zeros(3, 4, 1), log_weights + 7.0).ess()  # unnormalized input
    assert torch.allclose(ess, torch.tensor([4.0, 1.0, 2.0]))
    # many tiny weights: no underflow
    tiny = Belief(torch.zeros(1, 1000, 1), torch.full((1, 1000), -800.0)).ess()
    assert torch.allclose(tiny, torch.tensor([1000.0]))


def test_weighted_mean_of_linear_dimensions() -> None:
    states = torch.tensor([[[0.0, 10.0], [2.0, 20.0]]])
    belief = Belief(states, torch.log(torch.tensor([[0.75, 0.25]])))
    assert torch.allclose(belief.mean(), torch.tensor([[0.5, 12.5]]))


def test_circular_mean_at_the_seam() -> None:
    """Angles either side of +-pi average to the seam, not to 0; result in [-pi, pi)."""
    states = torch.tensor([[[1.0, math.pi - 0.1], [3.0, -math.pi + 0.1]]], dtype=torch.float64)
    belief = Belief(states)
    mean = belief.mean(angular=1)
    assert mean[0, 0] == pytest.approx(2.0)
    assert abs(wrap_angle(mean[0, 1] - math.pi)) < 1e-12
    assert -math.pi <= mean[0, 1] < math.pi
    assert belief.mean()[0, 1] == pytest.approx(0.0)  # the naive mean is wrong here
    weighted = Belief(states, torch.log(torch.tensor([[0.75, 0.25]], dtype=torch.float64)))
    want = math.atan2(
        0.75 * math.sin(math.pi - 0.1) + 0.25 * math.sin(-math.pi + 0.1),
        0.75 * math.cos(math.pi - 0.1) + 0.25 * math.cos(-math.pi + 0.1),
    )
    assert weighted.mean(angular=[-1])[0, 1].item() == pytest.approx(want)
    # the wrapped result stays in [-pi, pi) for a cloud exactly at pi
    at_pi = Belief(torch.tensor([[[math.pi], [math.pi]]], dtype=torch.float64)).mean(angular=0)
    assert at_pi.item() == pytest.approx(-math.pi)
    with pytest.raises(IndexError, match="out of range"):
        belief.mean(angular=2)


def test_circular_mean_gradient_is_finite_and_linear_dims_are_spared() -> None:
    """Linear dims never pass through atan2, even where sin and cos sums vanish."""
    states = torch.tensor([[[0.0, 0.3], [math.pi, 0.5]]], dtype=torch.float64, requires_grad=True)
    log_weights = torch.zeros(1, 2, dtype=torch.float64, requires_grad=True)
    mean = Belief(states, log_weights).mean(angular=1)
    grads = torch.autograd.grad(mean.sum(), (states, log_weights))
    assert all(torch.isfinite(g).all() for g in grads)
    assert torch.autograd.gradcheck(
        lambda s, w: Belief(s, w).mean(angular=1), (states, log_weights)
    )


def test_degenerate_weights_raise_or_reset() -> None:
    dead = torch.tensor([[-math.inf, -math.inf], [0.0, 1.0]])
    with pytest.raises(DegenerateBeliefError, match=r"all log-weights are -inf .* \[0\]"):
        Belief(torch.zeros(2, 2, 1), dead).normalized()
    reset = Belief(torch.zeros(2, 2, 1), dead).normalized(on_degenerate="uniform")
    assert torch.allclose(reset.log_weights[0], torch.full((2,), -math.log(2)))
    assert torch.allclose(reset.weights()[1], torch.softmax(dead[1], 0))
    for bad in (math.nan, math.inf):
        with pytest.raises(DegenerateBeliefError, match=r"NaN or \+inf .* \[1\]"):
            Belief(torch.zeros(2, 2, 1), torch.tensor([[0.0, 0.0], [0.0, bad]])).normalized()
    with pytest.raises(ValueError, match="on_degenerate"):
        Belief(torch.zeros(2, 2, 1)).normalized(on_degenerate="nan")  # type: ignore[arg-type]


def test_detach_and_to() -> None:
    states = torch.zeros(1, 3, 2, requires_grad=True)
    belief = Belief(states * 2)
    assert not belief.detach().states.requires_grad
    assert belief.to(torch.float64).log_weights.dtype == torch.float64
    assert "K=3" in repr(belief)
