"""The particle belief: weighted samples of the state, kept as log-weights.

A belief at time t approximates the posterior by K weighted particles
(paper eq. 1)::

    b_t(s) ~ < s_t^k, w_t^k >_{k=1..K},   sum_k w_t^k = 1.

Shapes: B batch, K particles, D state. ``states`` is (B, K, D) in the state's
own units (metres and radians for poses); ``log_weights`` is (B, K), natural
log, not necessarily normalized. Weights are never stored raw: normalizing is
``log_w - logsumexp(log_w)``, which neither underflows nor overflows.

K is a property of the belief, not of any model, so the same filter can run
with K = 30 in training and K = 1,000 in evaluation (paper section 3).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Literal

import torch
from torch import Tensor

from pfnets.errors import ConfigError, InputTypeError, PfnetsError, ShapeError, check_shape
from pfnets.filtering.numerics import exp_floor, exp_flushed, logsumexp
from pfnets.geometry import wrap_angle

__all__ = ["Belief", "DegenerateBeliefError", "OnDegenerate"]

OnDegenerate = Literal["raise", "uniform"]
"""What to do with a batch element whose weights are all zero (log-weights all -inf):
``"raise"`` a :class:`DegenerateBeliefError`, or reset its weights to ``"uniform"``."""


class DegenerateBeliefError(PfnetsError):
    """Raised when a belief's weights cannot be normalized (all -inf, NaN or +inf)."""


def angular_index(angular: int | Sequence[int], dim: int) -> list[int]:
    """The sorted, distinct state dimensions (in [0, D)) listed in ``angular``.

    Negative indices count from the end, as in Python; out-of-range ones raise ``IndexError``.
    """
    indices = [angular] if isinstance(angular, int) else list(angular)
    for i in indices:
        if not -dim <= i < dim:
            raise IndexError(f"angular dimension {i} out of range for states with D={dim}")
    return sorted({i % dim for i in indices})


def normalize_log_weights(log_weights: Tensor, on_degenerate: OnDegenerate = "raise") -> Tensor:
    """``log_weights - logsumexp(log_weights)`` over the last axis (K), checked.

    ``log_weights`` is (..., K); batch elements in error messages index the
    flattened leading axes.

    A batch element whose log-weights contain NaN or +inf always raises
    :class:`DegenerateBeliefError`. One whose log-weights are all -inf (every
    particle ruled out) raises too, or with ``on_degenerate="uniform"`` is reset to
    uniform weights ``-log K``, with zero gradient: that recovery is the filter's
    "lost track" reset and keeps the states as they are.
    """
    if on_degenerate not in ("raise", "uniform"):
        raise ConfigError(f"on_degenerate must be 'raise' or 'uniform', got {on_degenerate!r}")
    num_particles = log_weights.shape[-1]
    invalid = torch.isnan(log_weights) | torch.isposinf(log_weights)
    if invalid.any():
        bad = invalid.reshape(-1, num_particles).any(-1)
        raise DegenerateBeliefError(
            "log-weights contain NaN or +inf in batch elements "
            f"{bad.nonzero().flatten().tolist()}; check the observation model's output"
        )
    dead = torch.isneginf(log_weights).all(-1, keepdim=True)
    any_dead = bool(dead.any())
    if any_dead and on_degenerate == "raise":
        raise DegenerateBeliefError(
            "all log-weights are -inf (every particle has zero weight) in batch elements "
            f"{dead.reshape(-1).nonzero().flatten().tolist()}; pass on_degenerate='uniform' "
            "to reset such elements to uniform weights instead"
        )
    if any_dead:
        # Zero the dead rows first so that neither value nor gradient is NaN.
        log_weights = torch.where(dead, torch.zeros_like(log_weights), log_weights)
    # Shifting by the (constant) maximum first keeps float32 exact for large log-weights.
    shifted = log_weights - log_weights.detach().amax(-1, keepdim=True)
    # The largest is 0 now: terms below exp_floor add nothing a float can show, and
    # clamping them keeps exp off its slow path (pfnets.filtering.numerics).
    floor = exp_floor(shifted.dtype)
    normalized = shifted - torch.logsumexp(shifted.clamp(min=floor), -1, keepdim=True)
    if any_dead:
        normalized = torch.where(
            dead, torch.full_like(normalized, -math.log(num_particles)), normalized
        )
    return normalized


class Belief:
    """K weighted particles per batch element: ``states`` (B, K, D), ``log_weights`` (B, K).

    ``log_weights=None`` means uniform weights ``log(1/K)``. The log-weights need not
    be normalized; :meth:`normalized` returns a belief whose weights sum to one.
    A belief is a value: methods return new beliefs and never modify this one.

    The constructor checks shapes, dtypes and devices (``ShapeError``/``InputTypeError``);
    every method that uses the weights raises :class:`DegenerateBeliefError` instead
    of returning NaN when they are NaN, +inf or all -inf.
    """

    __slots__ = ("states", "log_weights")

    states: Tensor
    log_weights: Tensor

    def __init__(self, states: Tensor, log_weights: Tensor | None = None) -> None:
        check_shape("states", states, (None, None, None), "(B, K, D)")
        if not states.is_floating_point():
            raise InputTypeError(f"expected floating-point states, got {states.dtype}")
        batch, num_particles, _ = states.shape
        if num_particles == 0:
            raise ShapeError("a belief needs at least one particle, got K=0")
        if log_weights is None:
            log_weights = states.new_full((batch, num_particles), -math.log(num_particles))
        else:
            check_shape("log_weights", log_weights, (batch, num_particles), "(B, K)")
            if not log_weights.is_floating_point():
                raise InputTypeError(
                    f"expected floating-point log_weights, got {log_weights.dtype}"
                )
            if log_weights.device != states.device:
                raise ConfigError(
                    f"states and log_weights must be on one device, got {states.device} "
                    f"and {log_weights.device}"
                )
        self.states = states
        self.log_weights = log_weights

    @property
    def batch_size(self) -> int:
        """B."""
        return self.states.shape[0]

    @property
    def num_particles(self) -> int:
        """K."""
        return self.states.shape[1]

    @property
    def state_dim(self) -> int:
        """D."""
        return self.states.shape[2]

    def normalized(self, on_degenerate: OnDegenerate = "raise") -> Belief:
        """The same belief with log-weights normalized by logsumexp (weights sum to 1).

        Raises :class:`DegenerateBeliefError` on NaN/+inf log-weights, and on all -inf
        log-weights unless ``on_degenerate="uniform"`` (reset to uniform weights).
        """
        return Belief(self.states, normalize_log_weights(self.log_weights, on_degenerate))

    def weights(self) -> Tensor:
        """Normalized weights w (B, K): ``softmax(log_weights)``, weights under 3.2e-38
        as 0 (:func:`~pfnets.filtering.numerics.exp_flushed`); differentiable."""
        return exp_flushed(normalize_log_weights(self.log_weights))

    def ess(self) -> Tensor:
        """Effective sample size (B,): ``1 / sum_k w_k^2`` in [1, K], from normalized weights.

        Computed as ``exp(-logsumexp(2 log w))`` so tiny weights do not underflow.
        """
        log_w = normalize_log_weights(self.log_weights)
        return torch.exp(-logsumexp(2.0 * log_w, -1))

    def mean(self, angular: int | Sequence[int] = ()) -> Tensor:
        """Weighted mean (B, D): ``sum_k w_k s_k`` (the paper's estimate, section 2).

        Dimensions listed in ``angular`` (radians) use the circular mean
        ``atan2(sum_k w_k sin s_k, sum_k w_k cos s_k)``, wrapped to [-pi, pi), so
        particles on both sides of the +-pi seam average to the seam, not to 0. The
        circular mean is undefined (and its gradient NaN) when the weighted unit
        vectors sum to exactly zero, e.g. two equal particles pi apart.
        Differentiable w.r.t. states and log-weights.
        """
        w = self.weights().unsqueeze(-1)
        linear = (w * self.states).sum(1)
        index = angular_index(angular, self.state_dim)
        if not index:
            return linear
        # Only the angle dimensions go through atan2: elsewhere its gradient could be NaN.
        idx = torch.tensor(index, device=self.states.device)
        angles = self.states.index_select(-1, idx)
        sin = (w * torch.sin(angles)).sum(1)
        cos = (w * torch.cos(angles)).sum(1)
        return linear.index_copy(-1, idx, wrap_angle(torch.atan2(sin, cos)))

    def covariance(self, angular: int | Sequence[int] = ()) -> Tensor:
        """Weighted covariance (B, D, D) about :meth:`mean`: ``sum_k w_k r_k r_k^T`` with
        residuals ``r_k = s_k - mean``, wrapped to [-pi, pi) in the ``angular``
        dimensions (so a heading spread across the +-pi seam stays small). The
        weighted (biased) form, as AMCL reports it. Differentiable."""
        residuals = self.states - self.mean(angular).unsqueeze(1)
        index = angular_index(angular, self.state_dim)
        if index:
            idx = torch.tensor(index, device=self.states.device)
            residuals = residuals.index_copy(-1, idx, wrap_angle(residuals.index_select(-1, idx)))
        w = self.weights().unsqueeze(-1)
        return torch.einsum("bki,bkj->bij", w * residuals, residuals)

    def detach(self) -> Belief:
        """The same belief cut from the autograd graph (for truncated backpropagation)."""
        return Belief(self.states.detach(), self.log_weights.detach())

    def to(self, *args: Any, **kwargs: Any) -> Belief:
        """Move or cast both tensors, with the arguments of :meth:`torch.Tensor.to`."""
        return Belief(self.states.to(*args, **kwargs), self.log_weights.to(*args, **kwargs))

    def __repr__(self) -> str:
        b, k, d = self.states.shape
        where = f"dtype={self.states.dtype}, device={self.states.device}"
        return f"Belief(B={b}, K={k}, D={d}, {where})"
