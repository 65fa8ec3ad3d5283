"""Random-particle injection (Augmented MCL) recovers a kidnapped robot."""

from __future__ import annotations

import pytest
import torch

from pfnets.filtering import Belief, Injection, LikelihoodMonitor, ParticleFilter, Systematic

SIDE = 10.0  # the world: a 10 m x 10 m square


def _uniform(batch: int, n: int, generator: torch.Generator | None) -> torch.Tensor:
    return torch.rand(batch, n, 2, generator=generator) * SIDE


def _gaussian_sensor(states: torch.Tensor, position: torch.Tensor) -> torch.Tensor:
    """log N(position; state, 0.5^2 I) up to a constant: (B, K)."""
    return -0.5 * ((states - position[:, None, :]) / 0.5).square().sum(-1)


def _still(states: torch.Tensor, control: torch.Tensor) -> torch.Tensor:
    return states + 0.05 * torch.randn(states.shape, generator=_still.g)


def _run(inject: bool, steps: int = 40, seed: int = 0):
    """The robot stands at (8, 8); every particle starts at (2, 2): it was kidnapped."""
    _still.g = torch.Generator().manual_seed(seed)
    g = torch.Generator().manual_seed(seed + 1)
    monitor = LikelihoodMonitor(_gaussian_sensor)
    resampler = Injection(Systematic(), _uniform, monitor, 0.01, 0.3) if inject else Systematic()
    pf = ParticleFilter(_still, monitor, resampler=resampler, resample_every=1)
    truth = torch.tensor([[8.0, 8.0]]).expand(3, 2)
    states = torch.tensor([2.0, 2.0]) + 0.2 * torch.randn(3, 300, 2, generator=g)
    # First steps with the robot where the particles are (the filter is confident),
    # then the robot is carried to (8, 8).
    where = torch.cat([torch.full((3, 10, 2), 2.0), truth[:, None].expand(3, steps, 2)], 1)
    estimates, _ = pf.run(Belief(states), None, where, generator=g)
    return estimates, resampler


def test_injection_recovers_a_kidnapped_robot():
    lost, _ = _run(inject=False)
    found, injection = _run(inject=True)
    error = lambda e: (e[:, -5:] - torch.tensor([8.0, 8.0])).norm(dim=-1).max()  # noqa: E731
    assert float(error(lost)) > 4.0  # plain MCL stays where its particles were
    assert float(error(found)) < 0.5  # every batch element found the robot again
    # Once the particles explain the readings again, injection stops.
    assert float(injection.injection_probability().max()) < 0.05


def test_injection_is_quiet_while_the_track_holds():
    monitor = LikelihoodMonitor(_gaussian_sensor)
    inj = Injection(Systematic(), _uniform, monitor, 0.01, 0.3)
    belief = Belief(torch.full((2, 50, 2), 5.0))
    for _ in range(5):
        monitor(belief.states, torch.full((2, 2), 5.0))
        out = inj(Belief(belief.states, torch.zeros(2, 50)), torch.Generator().manual_seed(0))
    assert torch.equal(out.states, belief.states)  # nothing injected
    assert float(inj.injection_probability().max()) == pytest.approx(0.0, abs=1e-9)


def test_bad_rates():
    with pytest.raises(ValueError, match="alpha_slow < alpha_fast"):
        Injection(Systematic(), _uniform, LikelihoodMonitor(_gaussian_sensor), 0.5, 0.1)


def test_kld_sampling_uses_fewer_particles_once_the_belief_is_concentrated():
    from pfnets.filtering import KLDSampling
    from pfnets.filtering.recovery import kld_sample_size

    kld = KLDSampling(Systematic(), (0.5, 0.5), epsilon=0.05, min_particles=50,
                      max_particles=8000)  # fmt: skip
    g = torch.Generator().manual_seed(0)
    spread = Belief(torch.rand(1, 2000, 2, generator=g) * SIDE)  # 400 bins occupied
    tight = Belief(torch.full((1, 2000, 2), 5.25) + 0.05 * torch.randn(1, 2000, 2, generator=g))
    n_spread = kld(spread, g).num_particles
    n_tight = kld(tight, g).num_particles
    assert n_tight == 50 < n_spread  # one bin: the minimum
    bins = int(kld.occupied_bins(kld.base(spread, g, num_particles=8000).states))
    assert 380 <= bins <= 400
    assert n_spread == pytest.approx(
        float(kld_sample_size(torch.tensor([bins]), 0.05, 2.326)), rel=0.05
    )
    # Fox's bound grows with the bins, towards linear (k / 2 epsilon); one bin needs one.
    assert kld_sample_size(torch.tensor([1]), 0.05, 2.326).item() == 1
    sizes = kld_sample_size(torch.tensor([10, 100, 1000]), 0.05, 2.326)
    assert sizes[0] < sizes[1] < sizes[2] and 8 < float(sizes[2] / sizes[1]) < 10


def test_a_filter_with_kld_sampling_shrinks_as_it_converges():
    from pfnets.filtering import KLDSampling

    _still.g = torch.Generator().manual_seed(3)
    g = torch.Generator().manual_seed(4)
    kld = KLDSampling(Systematic(), (0.5, 0.5), epsilon=0.05, min_particles=50,
                      max_particles=3000)  # fmt: skip
    pf = ParticleFilter(_still, _gaussian_sensor, resampler=kld, resample_every=1)
    belief = Belief(torch.rand(1, 3000, 2, generator=g) * SIDE)
    sizes = []
    for _ in range(6):
        belief = pf.step(belief, torch.zeros(1, 2), torch.tensor([[7.0, 3.0]]), generator=g)
        sizes.append(belief.num_particles)
    assert sizes[-1] < sizes[0] / 2 and sizes[-1] <= 400  # a few bins of 0.5 m
    assert float((belief.mean() - torch.tensor([7.0, 3.0])).norm()) < 0.3
