"""Training objectives, registered by name with one signature.

An objective maps one BPTT segment (:class:`Segment`: the weighted belief of each
step, the true poses, the model, its maps and readings, the config) to a scalar
to minimize. A config lists the objectives it trains with and their weights
(``objectives=pose_mse`` or ``objectives=pose_mse:1,mixture_nll:0.1``), and the
loop minimizes the weighted sum plus the L2 penalty: a new objective is one
function with :func:`register_objective`, not an edit of the loop.

Registered here:

- ``pose_mse``: the paper's loss (eq. 9), the squared error of the weighted mean
  ``dx^2 + dy^2 + beta * wrap(dtheta)^2`` (metres, radians; ``beta`` of the
  config, 0.36), averaged over batch and steps;
- ``mixture_nll``: the "probabilistic loss" of Jonschkowski et al. (2018), the
  negative log-density of the true pose under the particle mixture with fixed
  bandwidths (``mixture_bandwidth_xy`` m, ``mixture_bandwidth_theta_deg``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import torch
from torch import Tensor

from pfnets.errors import ConfigError
from pfnets.filtering import Belief, losses

if TYPE_CHECKING:
    from pfnets.localization.model import LocalizationModel, MapBatch

__all__ = [
    "Segment",
    "Objective",
    "register_objective",
    "objective_names",
    "get_objective",
    "parse_objectives",
    "total_objective",
]


@dataclass
class Segment:
    """One truncated-BPTT segment of S steps, as an objective sees it.

    Attributes:
        beliefs: the belief of each step after weighting by its observation and
            before any resampling (the one the estimate is taken from), S items of
            states (B, K, 3) and log-weights (B, K).
        targets: (B, S, 3) true poses.
        model: the model being trained.
        maps: the batch's maps.
        observations: the segment's readings {sensor: (B, S, ...)}.
        config: the training config (objective parameters live there).
        generator: the batch's random source, for objectives that sample.
    """

    beliefs: list[Belief]
    targets: Tensor
    model: LocalizationModel
    maps: MapBatch
    observations: dict[str, Tensor]
    config: Any
    generator: torch.Generator | None = None


#: ``objective(segment) -> scalar Tensor`` (to minimize).
Objective = Callable[[Segment], Tensor]

_OBJECTIVES: dict[str, Objective] = {}


def register_objective(name: str) -> Callable[[Objective], Objective]:
    """Decorator: register ``fn(segment) -> scalar`` as the objective ``name``."""

    def add(fn: Objective) -> Objective:
        if name in _OBJECTIVES and _OBJECTIVES[name] is not fn:
            raise ValueError(f"objective {name!r} is already registered")
        _OBJECTIVES[name] = fn
        return fn

    return add


def objective_names() -> tuple[str, ...]:
    """The registered objective names, sorted."""
    return tuple(sorted(_OBJECTIVES))


def get_objective(name: str) -> Objective:
    """The objective ``name``; an unknown name lists the registered ones."""
    if name not in _OBJECTIVES:
        raise ConfigError(
            f"objectives: unknown {name!r}; expected one of {list(objective_names())}"
        )
    return _OBJECTIVES[name]


def parse_objectives(items: tuple[str, ...]) -> list[tuple[str, float]]:
    """``("pose_mse", "mixture_nll:0.1")`` -> [(name, weight)], checked (weight 1 by default)."""
    if not items:
        raise ConfigError("objectives: expected at least one, e.g. pose_mse")
    out: list[tuple[str, float]] = []
    for item in items:
        name, _, weight = item.partition(":")
        name = name.strip()
        get_objective(name)
        try:
            value = float(weight) if weight else 1.0
        except ValueError:
            raise ConfigError(f"objectives: {item!r}: expected name or name:weight") from None
        if not math.isfinite(value) or value <= 0:
            raise ConfigError(f"objectives: {item!r}: the weight must be a number > 0")
        if name in (n for n, _ in out):
            raise ConfigError(f"objectives: {name!r} is listed twice")
        out.append((name, value))
    return out


def total_objective(items: tuple[str, ...], segment: Segment) -> Tensor:
    """The weighted sum of the objectives ``items`` on ``segment`` (a scalar)."""
    terms = [weight * get_objective(name)(segment) for name, weight in parse_objectives(items)]
    total = terms[0]
    for term in terms[1:]:
        total = total + term
    return total


def _per_step(segment: Segment, loss: Callable[[Belief, Tensor], Tensor]) -> Tensor:
    """``loss(belief, target (B, 3)) -> (B,)`` for every step, averaged over batch and steps."""
    values = [loss(b, segment.targets[:, i]) for i, b in enumerate(segment.beliefs)]
    return torch.stack(values, 1).mean()


@register_objective("pose_mse")
def pose_mse(segment: Segment) -> Tensor:
    """The paper's loss (eq. 9) on the weighted mean, beta from the config."""
    beta = segment.config.beta
    return _per_step(
        segment, lambda b, target: losses.pose_mse(b.states, b.log_weights, target, beta=beta)
    )


@register_objective("mixture_nll")
def mixture_nll(segment: Segment) -> Tensor:
    """Jonschkowski et al.'s mixture negative log-likelihood of the true pose."""
    cfg = segment.config
    bandwidth = (
        cfg.mixture_bandwidth_xy,
        cfg.mixture_bandwidth_xy,
        math.radians(cfg.mixture_bandwidth_theta_deg),
    )
    return _per_step(
        segment,
        lambda b, target: losses.mixture_nll(
            b.states, b.log_weights, target, bandwidth=bandwidth, angular=2
        ),
    )
