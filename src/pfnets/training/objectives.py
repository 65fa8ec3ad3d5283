"""Training objectives, registered by name with one signature.

An objective maps one BPTT segment (:class:`ObjectiveContext`: the weighted belief of each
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
  bandwidths (``mixture_bandwidth_xy`` m, ``mixture_bandwidth_theta_deg``);
- ``obs_nce``: a per-frame discriminative loss on the observation model alone
  (not in the paper): at every step, the true pose is scored against
  ``nce_near`` poses drawn around it (``nce_sigma_xy`` m, ``nce_sigma_theta_deg``)
  and ``nce_far`` poses uniform over the map's extent, and the loss is the
  softmax cross-entropy of the true pose among them (InfoNCE). It teaches the
  likelihood to rank poses across the whole house, which global localization
  needs and the tracking loss never shows it, at the cost of one observation
  model call per step on 1 + near + far poses (PF-net's observation features
  are not recomputed: the segment's readings carry the filter's).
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
    from pfnets.localization import LocalizationModel, MapBatch

__all__ = [
    "ObjectiveContext",
    "Objective",
    "register_objective",
    "objective_names",
    "get_objective",
    "parse_objectives",
    "total_objective",
]


@dataclass
class ObjectiveContext:
    """One truncated-BPTT segment of S steps, as an objective sees it.

    Attributes:
        beliefs: the belief of each step after weighting by its observation and
            before any resampling (the one the estimate is taken from), S items of
            states (B, K, 3) and log-weights (B, K).
        targets: (B, S, 3) true poses.
        model: the model being trained.
        maps: the batch's maps.
        observations: the segment's readings {sensor: (B, S, ...)} as the filter's
            steps got them: with what the model precomputed for the segment
            (:meth:`~pfnets.localization.model.LocalizationModel.segment_observations`,
            e.g. PF-net's observation features), which ``observation_model`` reuses.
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
    #: The filter's observation model bound to ``maps`` (reused, not rebuilt, by
    #: objectives that score poses of their own).
    observation_model: Callable[[Tensor, Any], Tensor] | None = None


#: ``objective(segment) -> scalar Tensor`` (to minimize).
Objective = Callable[[ObjectiveContext], Tensor]

_OBJECTIVES: dict[str, Objective] = {}


def register_objective(name: str) -> Callable[[Objective], Objective]:
    """Decorator: register ``fn(segment) -> scalar`` as the objective ``name``."""

    def add(fn: Objective) -> Objective:
        if name in _OBJECTIVES and _OBJECTIVES[name] is not fn:
            raise ConfigError(f"objective {name!r} is already registered")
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


def total_objective(items: tuple[str, ...], segment: ObjectiveContext) -> Tensor:
    """The weighted sum of the objectives ``items`` on ``segment`` (a scalar)."""
    terms = [weight * get_objective(name)(segment) for name, weight in parse_objectives(items)]
    total = terms[0]
    for term in terms[1:]:
        total = total + term
    return total


def _per_step(segment: ObjectiveContext, loss: Callable[[Belief, Tensor], Tensor]) -> Tensor:
    """``loss(belief, target (B, 3)) -> (B,)`` for every step, averaged over batch and steps."""
    values = [loss(b, segment.targets[:, i]) for i, b in enumerate(segment.beliefs)]
    return torch.stack(values, 1).mean()


@register_objective("pose_mse")
def pose_mse(segment: ObjectiveContext) -> Tensor:
    """The paper's loss (eq. 9) on the weighted mean, beta from the config."""
    beta = segment.config.beta
    return _per_step(
        segment, lambda b, target: losses.pose_mse(b.states, b.log_weights, target, beta=beta)
    )


@register_objective("mixture_nll")
def mixture_nll(segment: ObjectiveContext) -> Tensor:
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


def nce_candidates(
    truth: Tensor,
    maps: MapBatch,
    near: int,
    far: int,
    sigma_xy: float,
    sigma_theta: float,
    generator: torch.Generator | None = None,
) -> Tensor:
    """The true poses (B, 3) followed by ``near`` + ``far`` negatives: (B, 1 + near + far, 3).

    Near: truth + N(0, diag(sigma_xy, sigma_xy, sigma_theta)) (metres, radians);
    far: uniform over each map's valid extent and uniform in heading.
    """
    b = truth.shape[0]
    kw: dict[str, Any] = {"generator": generator, "device": truth.device, "dtype": truth.dtype}
    scale = torch.tensor([sigma_xy, sigma_xy, sigma_theta], device=truth.device, dtype=truth.dtype)
    close = truth[:, None, :] + torch.randn(b, near, 3, **kw) * scale
    extent = maps.size.flip(-1).to(truth.dtype) * maps.resolution.to(truth.dtype)[:, None]
    u = torch.rand(b, far, 3, **kw)
    spread = torch.cat(
        [
            maps.origin.to(truth.dtype)[:, None, :] + u[..., :2] * extent[:, None, :],
            (u[..., 2:] * 2 - 1) * math.pi,
        ],
        -1,
    )
    out = torch.cat([truth[:, None, :], close, spread], 1)
    return torch.cat(
        [out[..., :2], torch.remainder(out[..., 2:] + math.pi, 2 * math.pi) - math.pi], -1
    )


def nce_loss(log_likelihood: Tensor) -> Tensor:
    """(B, 1 + N) scores, the true pose first -> (B,) softmax cross-entropy of the true pose."""
    return torch.logsumexp(log_likelihood, 1) - log_likelihood[:, 0]


def nce_top1(log_likelihood: Tensor) -> Tensor:
    """(B, 1 + N) scores, the true pose first -> (B,) bool: the true pose scores at least
    as high as every candidate."""
    return log_likelihood[:, 0] >= log_likelihood[:, 1:].max(1).values


@register_objective("obs_nce")
def obs_nce(segment: ObjectiveContext) -> Tensor:
    """Per-frame InfoNCE of the true pose against near and far poses (see the module)."""
    cfg = segment.config
    bound = segment.observation_model or segment.model.observation_model(segment.maps)
    values = []
    for i in range(segment.targets.shape[1]):
        states = nce_candidates(
            segment.targets[:, i],
            segment.maps,
            cfg.nce_near,
            cfg.nce_far,
            cfg.nce_sigma_xy,
            math.radians(cfg.nce_sigma_theta_deg),
            segment.generator,
        )
        reading = {k: v[:, i] for k, v in segment.observations.items()}
        values.append(nce_loss(bound(states, reading)))
    return torch.stack(values, 1).mean()
