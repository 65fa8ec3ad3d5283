"""ParticleFilter: step/run semantics, Kalman agreement, gradients, schedules, TBPTT, bad input.

The linear-Gaussian state-space model below (a 2-D constant-velocity model with
an acceleration control and a noisy position observation) has an exact
posterior, computed by the Kalman filter written in this file.
"""

from __future__ import annotations

import math
import subprocess
import sys
from typing import Any

import pytest
import torch
from torch import Tensor, nn

from pfnets.filtering import (
    Belief,
    DegenerateBeliefError,
    ParticleFilter,
    StepRecord,
    losses,
    resampling,
)

DT = 0.5
A = torch.tensor([[1.0, DT], [0.0, 1.0]], dtype=torch.float64)  # state (position, velocity)
B_CONTROL = torch.tensor([[0.5 * DT**2], [DT]], dtype=torch.float64)  # control: acceleration
Q = torch.tensor([[0.02, 0.0], [0.0, 0.05]], dtype=torch.float64)  # process noise covariance
C = torch.tensor([[1.0, 0.0]], dtype=torch.float64)  # observe the position
R = torch.tensor([[0.3]], dtype=torch.float64)  # observation noise covariance
M0 = torch.tensor([0.0, 1.0], dtype=torch.float64)
P0 = torch.tensor([[1.0, 0.0], [0.0, 0.5]], dtype=torch.float64)


class LinearGaussianTransition(nn.Module):
    """s' = A s + B u + chol(Q) eps: reparameterized, noise from the module's generator."""

    def __init__(self, a: Tensor, b: Tensor, q: Tensor, seed: int) -> None:
        super().__init__()
        self.a = nn.Parameter(a.clone())
        self.b = b
        self.scale_tril = torch.linalg.cholesky(q)
        self.generator = torch.Generator().manual_seed(seed)

    def forward(self, states: Tensor, control: Tensor) -> Tensor:
        noise = torch.randn(states.shape, generator=self.generator, dtype=states.dtype)
        return states @ self.a.T + (control @ self.b.T)[:, None, :] + noise @ self.scale_tril.T


class LinearGaussianObservation(nn.Module):
    """log N(o; C s, R) up to a constant, for every particle: (B, K)."""

    def __init__(self, c: Tensor, r: Tensor) -> None:
        super().__init__()
        self.c = c
        self.log_scale = nn.Parameter(0.5 * torch.log(torch.diagonal(r)).clone())

    def forward(self, states: Tensor, observation: Tensor) -> Tensor:
        residual = observation[:, None, :] - states @ self.c.T
        return (-0.5 * (residual / self.log_scale.exp()) ** 2 - self.log_scale).sum(-1)


def simulate(steps: int, seed: int) -> tuple[Tensor, Tensor]:
    """One trajectory of the model: controls (T, 1), observations (T, 1)."""
    g = torch.Generator().manual_seed(seed)
    state = M0 + torch.linalg.cholesky(P0) @ torch.randn(2, generator=g, dtype=torch.float64)
    controls, observations = [], []
    for t in range(steps):
        control = torch.tensor([math.sin(0.4 * t)], dtype=torch.float64)
        noise = torch.linalg.cholesky(Q) @ torch.randn(2, generator=g, dtype=torch.float64)
        state = A @ state + B_CONTROL @ control + noise
        observation = C @ state + R.sqrt() @ torch.randn(1, generator=g, dtype=torch.float64)
        controls.append(control)
        observations.append(observation)
    return torch.stack(controls), torch.stack(observations)


def kalman_filter(controls: Tensor, observations: Tensor) -> tuple[Tensor, Tensor]:
    """Exact posterior means (T, 2) and covariances (T, 2, 2): predict with u_t, update with o_t."""
    mean, cov = M0, P0
    means, covs = [], []
    for control, observation in zip(controls, observations, strict=True):
        mean = A @ mean + B_CONTROL @ control
        cov = A @ cov @ A.T + Q
        gain = cov @ C.T @ torch.linalg.inv(C @ cov @ C.T + R)
        mean = mean + gain @ (observation - C @ mean)
        cov = (torch.eye(2, dtype=torch.float64) - gain @ C) @ cov
        means.append(mean)
        covs.append(cov)
    return torch.stack(means), torch.stack(covs)


def linear_gaussian_filter(seed: int, **kwargs: Any) -> ParticleFilter:
    return ParticleFilter(
        LinearGaussianTransition(A, B_CONTROL, Q, seed), LinearGaussianObservation(C, R), **kwargs
    )


def prior_belief(batch: int, particles: int, seed: int) -> Belief:
    g = torch.Generator().manual_seed(seed)
    noise = torch.randn(batch, particles, 2, generator=g, dtype=torch.float64)
    return Belief(M0 + noise @ torch.linalg.cholesky(P0).T)


def test_converges_to_kalman_filter() -> None:
    """Mean and variance of the bootstrap filter (systematic resampling) match the Kalman filter.

    R = 24 independent filters run on the same data. Stated tolerances, over T = 15 steps
    and both state dimensions:
    - at K = 10,000 the Monte-Carlo error of the posterior mean is below 4 % of the
      posterior standard deviation (RMS over the R filters and T steps; about 2 / sqrt(K)
      = 2 % is expected, the bootstrap filter's variance being ~4 times that of K i.i.d.
      posterior draws), and its average over the filters is within 4.5 standard errors
      of the Kalman mean (no bias);
    - the posterior variance is within 6 % (RMS relative error; about 2 % expected);
    - the error shrinks with K: at K = 10,000 it is under a third of that at K = 100
      (1/sqrt(K) predicts a tenth).
    """
    steps, replicas = 15, 24
    controls, observations = simulate(steps, seed=0)
    kf_mean, kf_cov = kalman_filter(controls, observations)
    kf_std = torch.diagonal(kf_cov, dim1=-2, dim2=-1).sqrt()  # (T, 2)
    errors = {}
    for particles in (100, 10_000):
        pf = linear_gaussian_filter(seed=particles, resampler=resampling.Systematic())
        means: list[Tensor] = []
        variances: list[Tensor] = []

        def collect(
            record: StepRecord, means: list[Tensor] = means, variances: list[Tensor] = variances
        ) -> None:
            w = record.weighted.weights().unsqueeze(-1)
            mean = (w * record.weighted.states).sum(1)
            means.append(mean)
            variances.append((w * (record.weighted.states - mean[:, None]) ** 2).sum(1))

        estimates, _ = pf.run(
            prior_belief(replicas, particles, seed=particles + 1),
            controls.expand(replicas, steps, 1),
            observations.expand(replicas, steps, 1),
            generator=torch.Generator().manual_seed(particles + 2),
            callbacks=[collect],
        )
        pf_mean, pf_var = torch.stack(means, 1), torch.stack(variances, 1)  # (R, T, 2)
        assert torch.allclose(estimates, pf_mean)
        z = (pf_mean - kf_mean) / kf_std  # error in posterior standard deviations
        errors[particles] = z.square().mean().sqrt()
        if particles == 10_000:
            assert errors[particles] < 0.04, errors
            standard_error = z.std(0) / math.sqrt(replicas)
            assert torch.all(z.mean(0).abs() <= 4.5 * standard_error), z.mean(0) / standard_error
            relative = pf_var / kf_std.square() - 1
            assert relative.square().mean().sqrt() < 0.06, relative.abs().max()
    assert errors[10_000] < errors[100] / 3, errors


def small_problem(
    dtype: torch.dtype = torch.float64, steps: int = 3, dim: int = 1
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """B = 2, K = 5, D = 2: initial states, controls and observations (B, T, dim), targets."""
    g = torch.Generator().manual_seed(20)
    states = torch.randn(2, 5, 2, generator=g, dtype=dtype)
    controls = torch.randn(2, steps, dim, generator=g, dtype=dtype)
    observations = torch.randn(2, steps, dim, generator=g, dtype=dtype)
    targets = torch.randn(2, steps, 2, generator=g, dtype=dtype)
    return states, controls, observations, targets


@pytest.mark.parametrize(
    "resampler",
    [None, resampling.Soft(0.5, base=resampling.Systematic()), resampling.Soft(0.2)],
    ids=["none", "soft-systematic", "soft-multinomial"],
)
def test_loss_gradient_through_run_matches_finite_differences(
    resampler: resampling.Resampler | None,
) -> None:
    """gradcheck (float64) of the eq. 9 loss and the mixture NLL through a whole run,
    w.r.t. the transition matrix, the observation noise and the initial particles."""
    states, controls, observations, targets = small_problem()
    a = A.clone().requires_grad_()
    log_scale = torch.tensor([0.1], dtype=torch.float64, requires_grad=True)
    initial = states.clone().requires_grad_()

    def loss(a: Tensor, log_scale: Tensor, initial: Tensor) -> Tensor:
        # The same model as the modules above, as closures over the gradcheck inputs;
        # the noise is redrawn from the same seed at every evaluation.
        g = torch.Generator().manual_seed(21)
        scale_tril = torch.linalg.cholesky(Q)

        def transition(states: Tensor, control: Tensor) -> Tensor:
            noise = torch.randn(states.shape, generator=g, dtype=states.dtype)
            return states @ a.T + (control @ B_CONTROL.T)[:, None, :] + noise @ scale_tril.T

        def observation(states: Tensor, obs: Tensor) -> Tensor:
            residual = obs[:, None, :] - states @ C.T
            return (-0.5 * (residual / log_scale.exp()) ** 2 - log_scale).sum(-1)

        pf = ParticleFilter(transition, observation, resampler=resampler)
        weighted: list[Belief] = []
        estimates, _ = pf.run(
            Belief(initial),
            controls,
            observations,
            generator=torch.Generator().manual_seed(22),
            callbacks=[lambda record: weighted.append(record.weighted)],
        )
        particles = torch.stack([b.states for b in weighted], 1)  # (B, T, K, D)
        log_weights = torch.stack([b.log_weights for b in weighted], 1)
        mse = losses.weighted_mse(particles, log_weights, targets)
        nll = losses.mixture_nll(particles, log_weights, targets, bandwidth=0.7)
        return mse.mean() + 0.1 * nll.mean() + estimates.square().mean()

    assert torch.autograd.gradcheck(loss, (a, log_scale, initial), eps=1e-6, atol=1e-6)


def shift_transition(states: Tensor, control: Tensor) -> Tensor:
    return states + control[:, None, :]


def gaussian_observation(states: Tensor, observation: Tensor) -> Tensor:
    return -0.5 * ((states - observation[:, None, :]) ** 2).sum(-1)


def test_run_applies_control_before_observation_and_estimates_after_update() -> None:
    """estimate t = mean after moving by controls[:, t] and weighting by observations[:, t]."""
    states, controls, observations, _ = small_problem(torch.float64, dim=2)
    pf = ParticleFilter(shift_transition, gaussian_observation, resampler=resampling.Systematic())
    estimates, beliefs = pf.run(
        Belief(states),
        controls,
        observations,
        generator=torch.Generator().manual_seed(0),
        return_beliefs=True,
    )
    assert estimates.shape == (2, 3, 2) and beliefs is not None and len(beliefs) == 3
    belief, g = Belief(states), torch.Generator().manual_seed(0)
    for t in range(3):
        moved = Belief(belief.states + controls[:, t, None, :], belief.log_weights)
        weighted = Belief(
            moved.states, moved.log_weights + gaussian_observation(moved.states, observations[:, t])
        )
        assert torch.allclose(estimates[:, t], weighted.mean())
        belief = pf.step(belief, controls[:, t], observations[:, t], t=t, generator=g)
        assert torch.equal(belief.states, beliefs[t].states)
    no_resampling = ParticleFilter(shift_transition, gaussian_observation, resampler=None)
    estimates, beliefs = no_resampling.run(
        Belief(states), controls, observations, return_beliefs=True
    )
    assert beliefs is not None
    for t in range(3):
        assert torch.allclose(estimates[:, t], beliefs[t].mean())
        assert torch.allclose(torch.logsumexp(beliefs[t].log_weights, -1), torch.zeros(2).double())


def test_step_skips_missing_control_or_observation() -> None:
    states = torch.randn(2, 4, 2, generator=torch.Generator().manual_seed(1))
    pf = ParticleFilter(shift_transition, gaussian_observation, resampler=None)
    belief = Belief(states)
    assert torch.equal(pf.step(belief).states, states)
    moved = pf.step(belief, control=torch.ones(2, 2))
    assert torch.equal(moved.states, states + 1) and torch.equal(
        moved.log_weights, belief.log_weights
    )
    weighted = pf.step(belief, observation=torch.zeros(2, 2))
    assert torch.equal(weighted.states, states) and not torch.equal(
        weighted.log_weights, belief.log_weights
    )


def test_structured_observations_and_angular_estimate() -> None:
    """Observations may be dicts of (B, T, ...) tensors; angular dims use the circular mean."""

    def observation(states: Tensor, obs: dict[str, Tensor]) -> Tensor:
        return -((states[..., 0] - obs["x"][:, None, 0]) ** 2) * obs["gain"][:, None, 0]

    states = torch.tensor([[[0.0, math.pi - 0.1], [0.0, -math.pi + 0.1]]])
    pf = ParticleFilter(shift_transition, observation, resampler=None, angular=1)
    obs = {"x": torch.zeros(1, 2, 1), "gain": torch.ones(1, 2, 1)}
    estimates, _ = pf.run(Belief(states), torch.zeros(1, 2, 2), obs)
    assert torch.allclose(estimates[..., 1].abs(), torch.full((1, 2), math.pi), atol=1e-5)


def test_ess_schedule_resamples_per_batch_element() -> None:
    """Only the batch element whose ESS/K fell below the threshold is resampled."""
    states = torch.linspace(-3, 3, 50).expand(2, 50).unsqueeze(-1).contiguous()

    def observation(states: Tensor, sharpness: Tensor) -> Tensor:
        return -sharpness[:, None] * states[..., 0] ** 2

    pf = ParticleFilter(
        shift_transition, observation, resampler=resampling.Systematic(), resample_ess=0.5
    )
    records: list[StepRecord] = []
    sharpness = torch.tensor([[0.0], [5.0]])  # element 0 stays uniform, element 1 collapses
    pf.run(Belief(states), observations=sharpness, callbacks=[records.append])
    (record,) = records
    assert record.resampled.tolist() == [False, True]
    assert torch.equal(record.belief.states[0], states[0])
    assert torch.equal(record.belief.log_weights[0], record.weighted.log_weights[0])
    assert torch.allclose(record.belief.log_weights[1], torch.full((50,), -math.log(50)))
    assert record.belief.states[1].abs().max() < 1.5  # survivors are near 0


def test_resample_every_n_steps_continues_across_segments() -> None:
    pf = ParticleFilter(
        shift_transition, gaussian_observation, resampler=resampling.Multinomial(), resample_every=2
    )
    states, controls, observations, _ = small_problem(torch.float32, steps=5, dim=2)
    records: list[StepRecord] = []
    for _ in pf.run_truncated(
        Belief(states), controls, observations, segment_length=3, callbacks=[records.append]
    ):
        pass
    assert [r.t for r in records] == [0, 1, 2, 3, 4]
    assert [bool(r.resampled.all()) for r in records] == [False, True, False, True, False]


def test_truncated_bptt_detaches_between_segments() -> None:
    """Segments reproduce the full run; a segment's gradient reaches only its own inputs."""
    states, controls, observations, _ = small_problem(torch.float64, steps=7, dim=2)
    initial = states.clone().requires_grad_()
    controls.requires_grad_()
    pf = ParticleFilter(shift_transition, gaussian_observation, resampler=None)
    full, _ = pf.run(Belief(initial), controls, observations)
    segments = list(pf.run_truncated(Belief(initial), controls, observations, segment_length=3))
    assert [(s.start, s.stop) for s in segments] == [(0, 3), (3, 6), (6, 7)]
    assert torch.allclose(torch.cat([s.estimates for s in segments], 1), full)
    (first,) = torch.autograd.grad(segments[0].estimates.sum(), initial)
    assert first.abs().sum() > 0
    later, later_controls = torch.autograd.grad(
        segments[1].estimates.sum(), (initial, controls), allow_unused=True
    )
    assert later is None
    assert torch.all(later_controls[:, :3] == 0) and torch.all(later_controls[:, 6:] == 0)
    assert torch.all(later_controls[:, 3:6].abs().sum(-1) > 0)
    with pytest.raises(ValueError, match="segment_length: expected an integer >= 1"):
        pf.run_truncated(Belief(initial), controls, observations, segment_length=0)


def test_truncated_run_prepares_each_segments_observations_when_it_starts() -> None:
    """``prepare_observations`` maps each segment's window (B, S, ...) when the segment
    starts (after the loop's update of the previous one), the observation model gets
    its steps, and the segment carries it."""
    states, controls, observations, _ = small_problem(torch.float64, steps=5, dim=2)
    scale = {"now": 1.0}  # a "parameter" the loop changes between segments
    windows: list[int] = []

    def prepare(window: Tensor) -> Tensor:
        windows.append(window.shape[1])
        return window * scale["now"]

    pf = ParticleFilter(shift_transition, gaussian_observation, resampler=None)
    segments = pf.run_truncated(
        Belief(states), controls, observations, segment_length=2, prepare_observations=prepare
    )
    assert windows == []  # lazily: nothing runs before the first segment is asked for
    seen, estimates = [], []
    for seg in segments:
        seen.append(seg.observations)
        estimates.append(seg.estimates)
        scale["now"] += 1.0  # the update after each segment
    assert windows == [2, 2, 1]
    for i, (start, stop) in enumerate([(0, 2), (2, 4), (4, 5)]):
        assert torch.equal(seen[i], observations[:, start:stop] * (i + 1))
    # The steps used the prepared observations: the estimates of a run on them.
    full = pf.run(Belief(states), controls, torch.cat(seen, 1)).estimates
    assert torch.allclose(torch.cat(estimates, 1), full)
    assert not torch.allclose(full, pf.run(Belief(states), controls, observations).estimates)
    plain = next(iter(pf.run_truncated(Belief(states), controls, observations, segment_length=2)))
    assert torch.equal(plain.observations, observations[:, :2])


def test_nan_likelihood_raises() -> None:
    def observation(states: Tensor, obs: Tensor) -> Tensor:
        out = torch.zeros(states.shape[:2])
        out[1, 2] = math.nan
        return out

    pf = ParticleFilter(shift_transition, observation)
    with pytest.raises(ValueError, match=r"NaN or \+inf log-likelihoods in batch elements \[1\]"):
        pf.step(Belief(torch.zeros(2, 4, 1)), observation=torch.zeros(2, 1))


def test_all_particles_ruled_out_raises_or_resets_to_uniform() -> None:
    """All -inf log-likelihoods: an error by default; on_degenerate='uniform' is a documented
    recovery that keeps the states, sets uniform weights and keeps gradients finite."""
    scale = torch.tensor(1.0, requires_grad=True)

    def observation(states: Tensor, obs: Tensor) -> Tensor:
        log_likelihood = -scale * states[..., 0] ** 2
        ruled_out = obs[:, None, 0].expand_as(log_likelihood) > 0
        return torch.where(ruled_out, torch.full_like(log_likelihood, -math.inf), log_likelihood)

    states = torch.randn(2, 6, 1, generator=torch.Generator().manual_seed(2))
    obs = torch.tensor([[1.0], [0.0]])  # element 0 rules out every particle
    strict = ParticleFilter(shift_transition, observation)
    with pytest.raises(DegenerateBeliefError, match=r"all log-weights are -inf .* \[0\]"):
        strict.step(Belief(states), observation=obs)
    lenient = ParticleFilter(shift_transition, observation, resampler=None, on_degenerate="uniform")
    belief = lenient.step(Belief(states), observation=obs)
    assert torch.equal(belief.states, states)
    assert torch.allclose(belief.log_weights[0], torch.full((6,), -math.log(6)))
    assert torch.isfinite(belief.log_weights).all()
    (gradient,) = torch.autograd.grad(belief.mean().sum(), scale)
    assert torch.isfinite(gradient) and gradient != 0  # element 1 still carries a gradient


def test_bad_model_outputs_and_shapes_raise() -> None:
    belief = Belief(torch.zeros(2, 4, 3))
    wrong_states = ParticleFilter(lambda s, u: s[..., :2], gaussian_observation)
    with pytest.raises(
        ValueError, match=r"transition output of shape \(B, K, D\) = \(2, 4, 3\), got \(2, 4, 2\)"
    ):
        wrong_states.step(belief, control=torch.zeros(2, 3))
    nan_states = ParticleFilter(lambda s, u: s * math.nan, gaussian_observation)
    with pytest.raises(ValueError, match="non-finite"):
        nan_states.step(belief, control=torch.zeros(2, 3))
    wrong_likelihood = ParticleFilter(shift_transition, lambda s, o: torch.zeros(2, 4, 1))
    with pytest.raises(ValueError, match=r"log-likelihood\) of shape \(B, K\)"):
        wrong_likelihood.step(belief, observation=torch.zeros(2, 3))
    pf = ParticleFilter(shift_transition, gaussian_observation)
    with pytest.raises(ValueError, match="differ in length T"):
        pf.run(belief, torch.zeros(2, 5, 3), torch.zeros(2, 4, 3))
    with pytest.raises(ValueError, match=r"with B=2, got \(3, 5, 3\)"):
        pf.run(belief, torch.zeros(3, 5, 3))
    with pytest.raises(ValueError, match="needs controls or observations"):
        pf.run(belief)
    with pytest.raises(ValueError, match="at most one of every"):
        ParticleFilter(shift_transition, gaussian_observation, resample_every=2, resample_ess=0.5)
    with pytest.raises(ValueError, match="on_degenerate"):
        ParticleFilter(shift_transition, gaussian_observation, on_degenerate="ignore")  # type: ignore[arg-type]


def test_filter_is_a_module_with_the_models_parameters() -> None:
    pf = linear_gaussian_filter(seed=0)
    names = {name for name, _ in pf.named_parameters()}
    assert names == {"transition.a", "observation.log_scale"}
    estimates, beliefs = pf(
        prior_belief(1, 8, seed=0),
        torch.zeros(1, 2, 1, dtype=torch.float64),
        torch.zeros(1, 2, 1, dtype=torch.float64),
    )
    assert estimates.shape == (1, 2, 2) and beliefs is None


def test_does_not_import_world_data_or_localization() -> None:
    code = (
        "import sys, pfnets.filtering\n"
        "bad = [m for m in sys.modules if m.startswith(('pfnets.world', 'pfnets.data', "
        "'pfnets.localization'))]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_ess_schedule_with_soft_resampling_and_any_number_of_particles() -> None:
    """Per-element soft-resampling keeps gradients; one filter serves K = 8 and K = 300."""
    pf = ParticleFilter(
        shift_transition, gaussian_observation, resampler=resampling.Soft(0.5), resample_ess=0.9
    )
    for particles in (8, 300):
        g = torch.Generator().manual_seed(particles)
        observations = torch.randn(3, 4, 2, generator=g, dtype=torch.float64).requires_grad_()
        states = 2 * torch.randn(3, particles, 2, generator=g, dtype=torch.float64)
        records: list[StepRecord] = []
        estimates, _ = pf.run(
            Belief(states), observations=observations, generator=g, callbacks=[records.append]
        )
        assert estimates.shape == (3, 4, 2)
        assert any(bool(r.resampled.any()) for r in records)
        (gradient,) = torch.autograd.grad(estimates[:, -1].sum(), observations)
        assert torch.isfinite(gradient).all() and gradient[:, 0].abs().sum() > 0


def test_non_finite_initial_states_raise() -> None:
    states = torch.zeros(2, 3, 1)
    states[1, 0, 0] = math.inf
    pf = ParticleFilter(shift_transition, gaussian_observation)
    with pytest.raises(ValueError, match=r"initial belief has non-finite .* \[1\]"):
        pf.run(Belief(states), observations=torch.zeros(2, 2, 1))


def test_readme_example() -> None:
    """The example of the README's filtering section, verbatim apart from types and asserts."""
    torch.manual_seed(0)

    class RandomWalk(nn.Module):  # transition(states (B, K, D), control (B, D)) -> (B, K, D)
        def __init__(self) -> None:
            super().__init__()
            self.log_scale = nn.Parameter(torch.tensor(-2.0))

        def forward(self, states: Tensor, control: Tensor) -> Tensor:
            noise = torch.randn_like(states)  # reparameterized: gradients reach log_scale
            return states + control[:, None, :] + self.log_scale.exp() * noise

    class GaussianSensor(nn.Module):  # observation(states, obs (B, D)) -> log-likelihood (B, K)
        def forward(self, states: Tensor, obs: Tensor) -> Tensor:
            return -0.5 * ((states - obs[:, None, :]) / 0.5).square().sum(-1)

    B, K, T, D = 4, 500, 12, 2
    truth = torch.cumsum(torch.full((B, T, D), 0.1), dim=1)
    controls = torch.full((B, T, D), 0.1)
    observations = truth + 0.5 * torch.randn(B, T, D)

    pf = ParticleFilter(
        RandomWalk(), GaussianSensor(), resampler=resampling.Soft(0.5), resample_ess=0.5
    )
    belief = Belief(torch.randn(B, K, D))  # log_weights=None: uniform
    estimates, _ = pf.run(belief, controls, observations)  # (B, T, D)
    loss = (estimates - truth).square().sum(-1).mean()
    loss.backward()  # gradients reach the transition's log_scale
    (log_scale,) = pf.parameters()
    assert estimates.shape == (B, T, D) and log_scale.grad is not None

    # Truncated BPTT: 4-step segments, the belief carried (detached) between them.
    optimizer = torch.optim.RMSprop(pf.parameters(), lr=1e-3)
    for segment in pf.run_truncated(belief, controls, observations, segment_length=4):
        loss = (segment.estimates - truth[:, segment.start : segment.stop]).square().sum(-1).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    # Losses on the particles themselves (poses use losses.pose_mse, paper eq. 9):
    record: list[StepRecord] = []
    pf.run(belief, controls, observations, callbacks=[record.append])
    nll = losses.mixture_nll(
        record[-1].weighted.states, record[-1].weighted.log_weights, truth[:, -1], bandwidth=0.3
    )  # (B,)
    assert nll.shape == (B,) and torch.isfinite(nll).all()
    assert torch.isfinite(log_scale).all() and log_scale.item() != -2.0
