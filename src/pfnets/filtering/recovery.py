"""Recovery and adaptive particle counts: random-particle injection (Thrun et al.'s Augmented MCL,
as ROS AMCL runs it with ``recovery_alpha_slow`` / ``recovery_alpha_fast``).

The filter keeps two exponential averages of the observation's mean likelihood
``w_avg`` (per batch element), a slow one and a fast one::

    w_slow += alpha_slow (w_avg - w_slow)      w_fast += alpha_fast (w_avg - w_fast)

When the recent likelihood falls below the long-run one (the particles no longer
explain the readings: the robot was kidnapped, or the belief converged on the
wrong place), each resampled particle is replaced, with probability
``max(0, 1 - w_fast / w_slow)``, by a state drawn from ``sample`` (e.g. uniform
over the map's free space). The averages are kept in log space, so
log-likelihoods of any scale (a product over many beams) work.

- :class:`LikelihoodMonitor` wraps an observation model and records each step's
  log mean likelihood; :class:`Injection` is a resampler (any base) that reads
  it. Both belong to one filter run: make a pair per ``particle_filter``.
- :class:`KLDSampling` resamples to an adaptive particle count (Fox's
  KLD-sampling): few particles for a concentrated belief, many for a spread one.

Shapes: B batch, K particles, D state.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import torch
from torch import Tensor, nn

from pfnets.errors import ConfigError, check_count
from pfnets.filtering.belief import Belief
from pfnets.geometry import wrap_angle

__all__ = ["LikelihoodMonitor", "Injection", "KLDSampling", "kld_sample_size"]

#: ``sample(batch, n, generator) -> states (B, n, D)``: where injected particles come from.
StateSampler = Callable[[int, int, "torch.Generator | None"], Tensor]


class LikelihoodMonitor(nn.Module):
    """An observation model that also records ``log_mean_likelihood`` (B,) of its last call.

    ``log w_avg = logsumexp_k(log f_k) - log K``: the mean likelihood over the
    particles (AMCL's ``w_avg`` after a resampled, uniform belief).
    """

    def __init__(self, observation: Callable[[Tensor, Any], Tensor]) -> None:
        super().__init__()
        self.observation = observation
        self.log_mean_likelihood: Tensor | None = None

    def forward(self, states: Tensor, observation: Any) -> Tensor:
        """states (B, K, D), one step's observation -> log-likelihoods (B, K)."""
        log_likelihood = self.observation(states, observation)
        k = log_likelihood.shape[-1]
        self.log_mean_likelihood = torch.logsumexp(log_likelihood.detach().double(), -1) - math.log(
            k
        )
        return log_likelihood


class Injection:
    """A resampler that injects random particles when the likelihood drops (module docs).

    Args:
        base: the resampler of the kept particles (e.g. ``Systematic()``).
        sample: ``sample(B, n, generator) -> (B, n, D)`` states to inject.
        monitor: the :class:`LikelihoodMonitor` around this filter's observation model.
        alpha_slow, alpha_fast: the averages' rates, ``0 <= alpha_slow < alpha_fast <= 1``
            (AMCL's suggested 0.001 and 0.1).
    """

    def __init__(
        self,
        base: Any,
        sample: StateSampler,
        monitor: LikelihoodMonitor,
        alpha_slow: float = 0.001,
        alpha_fast: float = 0.1,
    ) -> None:
        if not 0 < alpha_slow < alpha_fast <= 1:
            raise ConfigError(
                f"expected 0 < alpha_slow < alpha_fast <= 1, got {alpha_slow}, {alpha_fast}"
            )
        self.base, self.sample, self.monitor = base, sample, monitor
        self.alpha_slow, self.alpha_fast = alpha_slow, alpha_fast
        self.log_w_slow: Tensor | None = None
        self.log_w_fast: Tensor | None = None

    def __repr__(self) -> str:
        return (
            f"Injection(base={self.base!r}, alpha_slow={self.alpha_slow}, "
            f"alpha_fast={self.alpha_fast})"
        )

    @staticmethod
    def _average(log_w: Tensor | None, log_x: Tensor, alpha: float) -> Tensor:
        """log(w + alpha (x - w)) from log w and log x (the first value starts the average)."""
        if log_w is None:
            return log_x
        return torch.logaddexp(log_w + math.log1p(-alpha), log_x + math.log(alpha))

    def injection_probability(self) -> Tensor | None:
        """(B,) the chance that a resampled particle is replaced, after the last update."""
        if self.log_w_slow is None or self.log_w_fast is None:
            return None
        return (1 - torch.exp(self.log_w_fast - self.log_w_slow)).clamp_min(0)

    def __call__(
        self,
        belief: Belief,
        generator: torch.Generator | None = None,
        *,
        num_particles: int | None = None,
    ) -> Belief:
        """Resample with ``base``, then replace particles at the current injection rate."""
        log_x = self.monitor.log_mean_likelihood
        if log_x is not None:
            self.log_w_slow = self._average(self.log_w_slow, log_x, self.alpha_slow)
            self.log_w_fast = self._average(self.log_w_fast, log_x, self.alpha_fast)
        out = self.base(belief, generator, num_particles=num_particles)
        p = self.injection_probability()
        if p is None or not bool((p > 0).any()):
            return out
        b, n, _ = out.states.shape
        device = out.states.device
        u = torch.rand((b, n), generator=generator, device=device, dtype=torch.float64)
        replace = u < p.to(device)[:, None]
        fresh = self.sample(b, n, generator).to(out.states.dtype)
        states = torch.where(replace[..., None], fresh, out.states)
        return Belief(states, out.log_weights)


def kld_sample_size(bins: Tensor, epsilon: float, z: float) -> Tensor:
    """Fox's KLD bound: particles needed so that, with probability 1 - delta (``z`` its
    upper standard-normal quantile), the KL divergence between the sample-based and the
    true (binned) belief stays under ``epsilon``, for ``bins`` (B,) occupied bins."""
    k = (bins.double() - 1).clamp_min(1)
    a = 2 / (9 * k)
    n = k / (2 * epsilon) * (1 - a + a.sqrt() * z) ** 3
    return torch.where(bins > 1, n.ceil(), torch.ones_like(n))


class KLDSampling:
    """Resampling to an adaptive particle count (KLD-sampling, Fox 2003), as ROS AMCL does.

    The belief is resampled to ``max_particles`` with ``base``; the bins of size
    ``bin_size`` (one per state dimension, e.g. 0.5 m, 0.5 m, 10 degrees) that
    those particles occupy are counted, the KLD bound gives the count n a belief
    that spread needs, clamped to ``[min_particles, max_particles]``, and the
    belief is resampled to n with ``base``. A concentrated belief gets few
    particles, a spread one many. Batches stay rectangular: every element gets the
    largest n of the batch (with B = 1, a robot's filter, it is exactly its own).

    Args:
        base: the resampler (e.g. ``Systematic()``).
        bin_size: (D,) bin sides in state units.
        epsilon, z: the bound's error and the quantile of its confidence (AMCL:
            ``kld_err`` 0.01, ``kld_z`` 0.99 -> z = 2.326).
        min_particles, max_particles: the count's bounds (AMCL: 100, 5,000).
        angular: state dimensions that are angles (wrapped before binning).
    """

    def __init__(
        self,
        base: Any,
        bin_size: tuple[float, ...],
        epsilon: float = 0.01,
        z: float = 2.326,
        min_particles: int = 100,
        max_particles: int = 5000,
        angular: tuple[int, ...] = (),
    ) -> None:
        check_count("min_particles", min_particles)
        if max_particles < min_particles:
            raise ConfigError(
                f"expected 1 <= min_particles <= max_particles, got {min_particles}, "
                f"{max_particles}"
            )
        if epsilon <= 0 or any(b <= 0 for b in bin_size):
            raise ConfigError(f"epsilon and bin sizes must be > 0, got {epsilon}, {bin_size}")
        self.base, self.bin_size, self.epsilon, self.z = base, tuple(bin_size), epsilon, z
        self.min_particles, self.max_particles = min_particles, max_particles
        self.angular = tuple(angular)
        self.last_size: int | None = None

    def __repr__(self) -> str:
        return (
            f"KLDSampling(base={self.base!r}, bin_size={self.bin_size}, epsilon={self.epsilon}, "
            f"particles={self.min_particles}..{self.max_particles})"
        )

    def occupied_bins(self, states: Tensor) -> Tensor:
        """(B,) distinct bins among states (B, K, D)."""
        s = states.detach().double()
        if self.angular:
            idx = list(self.angular)
            s = s.clone()
            s[..., idx] = wrap_angle(s[..., idx])
        cells = torch.floor(s / s.new_tensor(self.bin_size)).long()
        cells = cells - cells.amin(1, keepdim=True)  # >= 0 per element
        span = cells.amax((0, 1)) + 1
        key = torch.zeros(cells.shape[:2], dtype=torch.long, device=cells.device)
        for d in range(cells.shape[-1]):  # mixed radix: one integer per bin
            key = key * span[d] + cells[..., d]
        key, _ = torch.sort(key, -1)
        return 1 + (key[:, 1:] != key[:, :-1]).sum(-1)

    def __call__(
        self,
        belief: Belief,
        generator: torch.Generator | None = None,
        *,
        num_particles: int | None = None,
    ) -> Belief:
        """Resample to the KLD count (``num_particles``, when given, wins)."""
        if num_particles is None:
            spread = self.base(belief, generator, num_particles=self.max_particles)
            n = kld_sample_size(self.occupied_bins(spread.states), self.epsilon, self.z)
            num_particles = int(n.max().clamp(self.min_particles, self.max_particles))
        self.last_size = num_particles
        return self.base(belief, generator, num_particles=num_particles)
