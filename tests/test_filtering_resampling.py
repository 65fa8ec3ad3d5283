"""Resamplers: unbiasedness, variance, soft and stop-gradient semantics, registry, schedule.

Statistical tests draw M independent resamplings at once (the batch axis holds
the M copies of one weighted set) with fixed seeds; tolerances are 4 Monte-Carlo
standard errors, estimated from the same draws.
"""

from __future__ import annotations

import math

import pytest
import torch

from pfnets.filtering import Belief, DegenerateBeliefError, resampling
from pfnets.filtering.resampling import (
    HardResampler,
    Multinomial,
    Residual,
    Schedule,
    Soft,
    StopGradient,
    Stratified,
    Systematic,
)

HARD = [Multinomial(), Systematic(), Stratified(), Residual()]
HARD_IDS = [type(r).__name__ for r in HARD]

# Skewed weights with a zero, a tiny one and N w_k not all integers.
WEIGHTS = torch.tensor(
    [0.30, 0.0, 0.17, 0.05, 0.001, 0.119, 0.21, 0.08, 0.07, 0.0], dtype=torch.float64
)
WEIGHTS = WEIGHTS / WEIGHTS.sum()
DRAWS = 20_000  # M


def replicated_belief(weights: torch.Tensor, copies: int) -> Belief:
    """M copies of a weighted set whose particle k has the state k (so counts can be read)."""
    k = weights.shape[0]
    states = torch.arange(k, dtype=torch.float64).expand(copies, k).unsqueeze(-1).contiguous()
    return Belief(states, weights.log().expand(copies, k).contiguous())


def ancestor_counts(belief: Belief, num_particles_in: int) -> torch.Tensor:
    """(M, K) number of copies of each original particle in a resampled belief."""
    index = belief.states[..., 0].round().long()
    ones = torch.ones_like(belief.states[..., 0])
    return torch.zeros(index.shape[0], num_particles_in, dtype=ones.dtype).scatter_add_(
        1, index, ones
    )


@pytest.mark.parametrize("resampler", HARD + [StopGradient()], ids=HARD_IDS + ["StopGradient"])
@pytest.mark.parametrize("num_particles", [10, 7])
def test_resamplers_are_unbiased(resampler: resampling.Resampler, num_particles: int) -> None:
    """E[count_k] / N = w_k within 4 standard errors over M draws, for N = K and N < K.

    (Soft-resampling is unbiased only up to its O(1/N) self-normalization bias:
    see test_soft_resampling_keeps_the_expectation.)
    """
    k = WEIGHTS.shape[0]
    belief = replicated_belief(WEIGHTS, DRAWS)
    out = resampler(belief, torch.Generator().manual_seed(1), num_particles=num_particles)
    assert out.states.shape == (DRAWS, num_particles, 1)
    index = out.states[..., 0].round().long()
    mass = torch.zeros(DRAWS, k, dtype=torch.float64).scatter_add_(1, index, out.weights())
    mean, standard_error = mass.mean(0), (mass.var(0) / DRAWS).sqrt()
    assert torch.all((mean - WEIGHTS).abs() <= 4 * standard_error + 1e-9), (mean, WEIGHTS)
    assert torch.all(mass[:, WEIGHTS == 0] == 0), "a zero-weight particle was chosen"


def test_low_variance_resamplers_beat_multinomial() -> None:
    """sum_k Var(count_k): multinomial matches N sum_k w_k (1 - w_k); the others are far lower."""
    n = WEIGHTS.shape[0]
    belief = replicated_belief(WEIGHTS, DRAWS)
    theory = (n * WEIGHTS * (1 - WEIGHTS)).sum().item()
    variance = {}
    for resampler in HARD:
        counts = ancestor_counts(resampler(belief, torch.Generator().manual_seed(2)), n)
        variance[type(resampler).__name__] = counts.var(0).sum().item()
    # Var of a sample variance ~ 2 var^2 / M per particle: 5 % is > 4 standard errors here.
    assert variance["Multinomial"] == pytest.approx(theory, rel=0.05)
    for name in ("Systematic", "Stratified", "Residual"):
        assert variance[name] < 0.5 * variance["Multinomial"], variance


@pytest.mark.parametrize("resampler", HARD, ids=HARD_IDS)
def test_hard_resampling_output(resampler: HardResampler) -> None:
    """Uniform log-weights -log N, states copied from ancestors, reproducible with a seed."""
    g = torch.Generator().manual_seed(3)
    belief = Belief(torch.randn(4, 50, 3, generator=g), torch.randn(4, 50, generator=g))
    first = resampler(belief, torch.Generator().manual_seed(4), num_particles=20)
    again = resampler(belief, torch.Generator().manual_seed(4), num_particles=20)
    assert torch.equal(first.states, again.states)
    assert torch.allclose(first.log_weights, torch.full((4, 20), -math.log(20)))
    # every new state is one of the old states of the same batch element
    matches = (first.states[:, :, None, :] == belief.states[:, None, :, :]).all(-1).any(-1)
    assert matches.all()


def test_resampling_large_k_is_linear_memory() -> None:
    """K = 200,000 in float32 (a K x K matrix would need 160 GB); degenerate weights work."""
    k = 200_000
    log_weights = torch.full((2, k), -math.inf)
    log_weights[0, 7] = 0.0  # all mass on one particle
    log_weights[1] = 0.0
    states = torch.arange(k, dtype=torch.float32).expand(2, k).unsqueeze(-1)
    out = Systematic()(Belief(states, log_weights), torch.Generator().manual_seed(5))
    assert torch.all(out.states[0] == 7)
    assert torch.equal(out.states[1, :, 0], states[1, :, 0])  # uniform: one copy each


def test_soft_alpha_one_is_hard_resampling() -> None:
    """Soft(1, base) draws the same ancestors as base and gives uniform weights, zero gradient."""
    g = torch.Generator().manual_seed(6)
    log_likelihood = torch.randn(3, 40, generator=g, requires_grad=True)
    belief = Belief(torch.randn(3, 40, 2, generator=g), log_likelihood)
    for base in HARD:
        soft = Soft(1.0, base=base)(belief, torch.Generator().manual_seed(7))
        hard = base(belief, torch.Generator().manual_seed(7))
        assert torch.equal(soft.states, hard.states)
        assert torch.allclose(soft.log_weights, hard.log_weights)
        (gradient,) = torch.autograd.grad(soft.mean().sum(), log_likelihood, allow_unused=True)
        assert gradient is None or torch.all(gradient == 0)


@pytest.mark.parametrize("alpha", [0.0, 0.5, 0.9])
def test_soft_gradient_is_finite_and_non_zero(alpha: float) -> None:
    """alpha < 1: the estimate after resampling depends on the likelihoods (paper eq. 8)."""
    g = torch.Generator().manual_seed(8)
    log_likelihood = (2 * torch.randn(2, 30, generator=g, dtype=torch.float64)).requires_grad_()
    states = torch.randn(2, 30, 2, generator=g, dtype=torch.float64)
    out = Soft(alpha)(Belief(states, log_likelihood), torch.Generator().manual_seed(9))
    (gradient,) = torch.autograd.grad(out.mean().sum(), log_likelihood)
    assert torch.isfinite(gradient).all()
    assert gradient.abs().sum() > 1e-3
    hard = Multinomial()(Belief(states, log_likelihood), torch.Generator().manual_seed(9))
    assert not hard.log_weights.requires_grad  # hard resampling: constant weights


@pytest.mark.parametrize("alpha", [0.0, 0.3, 0.8])
def test_soft_resampling_keeps_the_expectation(alpha: float) -> None:
    """E[sum_j w'_j f(s_{a_j})] = sum_k w_k f(s_k), f(s) = s and s^2, within 4 standard errors.

    N = K = 5,000 and M = 100 copies: the O(1/N) bias of self-normalization is far
    below the standard error (~ sqrt(M / N) of it).
    """
    g = torch.Generator().manual_seed(10)
    k, copies = 5_000, 100
    states = torch.randn(k, 1, generator=g, dtype=torch.float64)
    log_weights = -0.5 * (states[:, 0] - 1.0) ** 2 / 0.3  # peaked: ESS/K about 0.35
    belief = Belief(states.expand(copies, k, 1), log_weights.expand(copies, k))
    out = Soft(alpha)(belief, torch.Generator().manual_seed(11))
    for power in (1, 2):
        exact = (torch.softmax(log_weights, 0) * states[:, 0] ** power).sum()
        estimates = (out.weights() * out.states[..., 0] ** power).sum(-1)  # (M,)
        standard_error = estimates.std() / math.sqrt(copies)
        assert abs(estimates.mean() - exact) <= 4 * standard_error, (power, estimates.mean(), exact)


def test_stop_gradient_forward_is_hard_and_gradient_survives() -> None:
    """Forward identical to base; d log w'_j = d log w_{a_j} (value -log N)."""
    g = torch.Generator().manual_seed(12)
    log_likelihood = torch.randn(2, 20, generator=g, dtype=torch.float64, requires_grad=True)
    belief = Belief(torch.randn(2, 20, 1, generator=g, dtype=torch.float64), log_likelihood)
    out = StopGradient(base=Systematic())(belief, torch.Generator().manual_seed(13))
    hard = Systematic()(belief, torch.Generator().manual_seed(13))
    assert torch.equal(out.states, hard.states)
    assert torch.allclose(out.log_weights, hard.log_weights)
    # Gradient of new log-weight j w.r.t. the old log-likelihoods = that of log softmax at a_j.
    index = out.states[..., 0]  # states are distinct, so recover ancestors by matching
    ancestors = (index[:, :, None] == belief.states[:, None, :, 0]).double().argmax(-1)
    (got,) = torch.autograd.grad(out.log_weights[0, 0], log_likelihood)
    (want,) = torch.autograd.grad(
        torch.log_softmax(log_likelihood, -1)[0, ancestors[0, 0]], log_likelihood
    )
    assert torch.allclose(got, want)


@pytest.mark.parametrize("alpha", [-0.1, 1.5, math.nan, math.inf])
def test_soft_alpha_outside_unit_interval_raises(alpha: float) -> None:
    with pytest.raises(ValueError, match="alpha must be in"):
        Soft(alpha)


def test_bad_arguments_raise() -> None:
    with pytest.raises(TypeError, match="alpha must be a real number"):
        Soft("0.5")  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="base must be a hard resampler"):
        Soft(0.5, base=Soft(0.5))  # type: ignore[arg-type]
    belief = Belief(torch.zeros(1, 4, 1))
    with pytest.raises(ValueError, match="num_particles: expected an integer >= 1"):
        Systematic()(belief, num_particles=0)
    with pytest.raises(DegenerateBeliefError, match="all log-weights are -inf"):
        Systematic()(Belief(torch.zeros(1, 4, 1), torch.full((1, 4), -math.inf)))


def test_registry_by_name() -> None:
    assert set(resampling.names()) == {
        "multinomial",
        "systematic",
        "stratified",
        "residual",
        "soft",
        "stop_gradient",
    }
    assert resampling.get("systematic") == Systematic()
    assert resampling.get("soft", alpha=0.5, base="residual") == Soft(0.5, base=Residual())
    assert resampling.get("stop_gradient", base="stratified") == StopGradient(Stratified())
    with pytest.raises(ValueError, match="valid names: multinomial, residual, soft") as info:
        resampling.get("sytematic")
    assert "'sytematic'" in str(info.value)
    with pytest.raises(ValueError, match="already registered"):
        resampling.register("systematic", Systematic)


def test_schedule() -> None:
    belief = Belief(torch.zeros(2, 10, 1), torch.tensor([[0.0] * 10, [0.0] + [-9.0] * 9]))
    assert [Schedule().due(belief, t) for t in range(3)] == [True, True, True]
    assert [Schedule(every=3).due(belief, t) for t in range(6)] == [
        False,
        False,
        True,
        False,
        False,
        True,
    ]
    mask = Schedule(ess_threshold=0.5).due(belief, 0)
    assert isinstance(mask, torch.Tensor) and mask.tolist() == [False, True]
    with pytest.raises(ValueError, match="at most one of every"):
        Schedule(every=2, ess_threshold=0.5)
    with pytest.raises(ValueError, match="every: expected an integer >= 1"):
        Schedule(every=0)
    with pytest.raises(ValueError, match="ess_threshold must be in"):
        Schedule(ess_threshold=1.5)


@pytest.mark.parametrize("num_particles", [1, 50, 64, 200])
def test_counting_schemes_match_their_positions(num_particles: int) -> None:
    """Systematic and stratified count positions in closed form: the ancestors must be the
    cdf inverted at their textbook positions (j + U) / N and (j + U_j) / N, U drawn from
    the same seed, including zero-weight particles at both ends."""
    g = torch.Generator().manual_seed(14)
    log_weights = torch.randn(6, 64, generator=g, dtype=torch.float64) * 3
    log_weights[:, :3] = -math.inf
    log_weights[:, -5:] = -math.inf
    log_weights[0, 10:] = -math.inf  # every stratum in very few particles
    log_weights = torch.log_softmax(log_weights, -1)
    cdf = torch.cumsum(log_weights.exp(), -1)
    cdf = cdf / cdf[:, -1:]
    strata = torch.arange(num_particles, dtype=torch.float64)
    for resampler, shape in ((Systematic(), (6, 1)), (Stratified(), (6, num_particles))):
        got = resampler.ancestors(log_weights, num_particles, torch.Generator().manual_seed(15))
        offsets = torch.rand(
            shape, generator=torch.Generator().manual_seed(15), dtype=torch.float64
        )
        want = torch.searchsorted(cdf, (strata + offsets) / num_particles, right=True)
        assert torch.equal(got, want), type(resampler).__name__
        assert torch.all(log_weights.gather(1, got) > -math.inf)
