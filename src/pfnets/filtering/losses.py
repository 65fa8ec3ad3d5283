"""Training losses on a weighted particle set, computed from log-weights.

Shapes: ``states`` (..., K, D), ``log_weights`` (..., K) (not necessarily
normalized; None means uniform), ``target`` (..., D); every loss returns (...),
one value per leading index (e.g. (B,) for one step, (B, T) for stacked steps),
to be averaged by the caller. Units are those of the states (metres, radians).

- :func:`weighted_mse`: the squared error of the weighted mean, paper eq. 9
  generalized: ``sum_d c_d (sum_k w_k delta_kd)^2``, with ``delta_kd = s_kd - s*_d``
  wrapped to [-pi, pi) on angle dimensions. For angles this is the weighted mean
  of the per-particle wrapped errors (as in the authors' code), so it is smooth
  across the +-pi seam and needs no circular mean.
- :func:`pose_mse`: eq. 9 for poses (x, y, theta):
  ``(x - x*)^2 + (y - y*)^2 + beta * wrap(theta - theta*)^2``, beta = 0.36.
- :func:`mixture_nll`: the "probabilistic loss" of Jonschkowski et al. (2018):
  the negative log-density of the true state under the Gaussian mixture
  ``sum_k w_k N(s*; s_k, diag(sigma^2))``, with the fixed ``bandwidth`` sigma.

Both losses are differentiable w.r.t. the states and the log-weights.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor

from pfnets.errors import ConfigError, check_shape
from pfnets.filtering.belief import angular_index, normalize_log_weights
from pfnets.filtering.numerics import exp_flushed, logsumexp
from pfnets.geometry import wrap_angle

__all__ = ["weighted_mse", "pose_mse", "mixture_nll", "PAPER_BETA"]

PAPER_BETA = 0.36
"""The paper's weight of the squared angle error (rad^2) against position (m^2)."""


def _normalized_errors(
    states: Tensor,
    log_weights: Tensor | None,
    target: Tensor,
    angular: int | Sequence[int],
) -> tuple[Tensor, Tensor]:
    """Checked (normalized log-weights (..., K), errors s_k - s* (..., K, D), angles wrapped)."""
    check_shape("states", states, (None,) * max(states.dim(), 2), "(..., K, D)")
    lead, dim = tuple(states.shape[:-2]), states.shape[-1]
    check_shape("target", target, (*lead, dim), "(..., D)")
    if log_weights is None:
        log_weights = states.new_zeros(states.shape[:-1])
    check_shape("log_weights", log_weights, tuple(states.shape[:-1]), "(..., K)")
    errors = states - target.unsqueeze(-2)
    index = angular_index(angular, dim)
    if index:
        idx = torch.tensor(index, device=states.device)
        errors = errors.index_copy(-1, idx, wrap_angle(errors.index_select(-1, idx)))
    return normalize_log_weights(log_weights), errors


def _per_dim(values: float | Sequence[float] | Tensor, dim: int, like: Tensor, name: str) -> Tensor:
    out = torch.as_tensor(values, dtype=like.dtype, device=like.device)
    if out.dim() == 0:
        out = out.expand(dim)
    check_shape(name, out, (dim,), "(D,)")
    return out


def weighted_mse(
    states: Tensor,
    log_weights: Tensor | None,
    target: Tensor,
    *,
    angular: int | Sequence[int] = (),
    scale: float | Sequence[float] | Tensor = 1.0,
) -> Tensor:
    """Scaled squared error of the weighted mean, per leading index: (...).

    ``sum_d scale_d * (sum_k w_k delta_kd)^2`` with ``delta = states - target``,
    wrapped on the ``angular`` dimensions (paper eq. 9 with ``scale = (1, 1, beta)``).
    ``scale`` is a number or one per dimension (D,).
    """
    log_w, errors = _normalized_errors(states, log_weights, target, angular)
    mean_error = (exp_flushed(log_w).unsqueeze(-1) * errors).sum(-2)
    return (_per_dim(scale, states.shape[-1], states, "scale") * mean_error.square()).sum(-1)


def pose_mse(
    states: Tensor,
    log_weights: Tensor | None,
    target: Tensor,
    *,
    beta: float = PAPER_BETA,
) -> Tensor:
    """Paper eq. 9 per leading index (...): ``dx^2 + dy^2 + beta * wrap(dtheta)^2``.

    ``states`` (..., K, 3) and ``target`` (..., 3) are poses (x, y, theta) in metres
    and radians; the errors are those of the weighted mean.
    """
    check_shape("states", states, (None,) * (max(states.dim(), 2) - 1) + (3,), "(..., K, 3)")
    return weighted_mse(states, log_weights, target, angular=2, scale=(1.0, 1.0, beta))


def mixture_nll(
    states: Tensor,
    log_weights: Tensor | None,
    target: Tensor,
    *,
    bandwidth: float | Sequence[float] | Tensor,
    angular: int | Sequence[int] = (),
) -> Tensor:
    """Gaussian-mixture negative log-likelihood of ``target``, per leading index: (...).

    ``-log sum_k w_k prod_d N(delta_kd; 0, bandwidth_d^2)`` (Jonschkowski, Rastogi and
    Brock, 2018), ``delta`` wrapped on angular dimensions (a wrapped Gaussian,
    accurate while bandwidth << pi). ``bandwidth`` (> 0, state units) is a number or
    one per dimension (D,). Computed with logsumexp: finite however far the target.
    """
    log_w, errors = _normalized_errors(states, log_weights, target, angular)
    sigma = _per_dim(bandwidth, states.shape[-1], states, "bandwidth")
    if not bool((sigma > 0).all()):
        raise ConfigError(f"bandwidth must be positive, got {sigma.tolist()}")
    log_kernel = -0.5 * (errors / sigma).square() - torch.log(sigma) - 0.5 * math.log(2 * math.pi)
    return -logsumexp(log_w + log_kernel.sum(-1), -1)
