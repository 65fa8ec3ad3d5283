"""The belief's operations for one robot in NumPy: compiled twins of the torch ones.

An online filter (:class:`~pfnets.robot.localizer.Localizer`) holds one belief of K
particles, no batch, and updates it once per reading: there the torch
operations' per-call overhead dominates, so these kernels (numba) do the same
maths on NumPy arrays:

- :func:`normalize`: ``log_w - logsumexp(log_w)``, as
  :func:`~pfnets.filtering.belief.normalize_log_weights` with
  ``on_degenerate="uniform"`` (all -inf log-weights become uniform, NaN or +inf
  raise :class:`~pfnets.filtering.belief.DegenerateBeliefError`);
- :func:`summarize`: the normalized log-weights with the ESS ``1 / sum w^2``
  (:meth:`Belief.ess <pfnets.filtering.belief.Belief.ess>`), the weighted mean
  (:meth:`Belief.mean <pfnets.filtering.belief.Belief.mean>`, circular in the
  angular dimensions, wrapped to [-pi, pi)) and the weighted covariance about it
  (:meth:`Belief.covariance <pfnets.filtering.belief.Belief.covariance>`, angular
  residuals wrapped);
- :func:`systematic`: the ancestors of systematic resampling for a given uniform
  offset, the same positions ``(j + U) / N`` and counts ``ceil(N cdf_k - U)`` as
  :class:`~pfnets.filtering.resampling.Systematic`.

``tests/test_numpy_belief.py`` holds each equal to its torch twin. Shapes: K
particles in, N out, D state; log-weights float64.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from pfnets.errors import ConfigError, ShapeError, check_count
from pfnets.filtering.belief import DegenerateBeliefError, angular_index

__all__ = ["Summary", "log_sum_exp", "normalize", "summarize", "systematic", "wrap", "warm_up"]


@njit(cache=True, inline="always")
def wrap(a):  # pragma: no cover (compiled)
    """One angle (radians) wrapped to [-pi, pi), as :func:`pfnets.geometry.wrap_angle`."""
    return a - 2.0 * math.pi * math.floor((a + math.pi) / (2.0 * math.pi))


#: fastmath without "ninf" / "nnan": -inf log-weights are data here (ruled-out particles).
_FAST = {"nsz", "arcp", "contract", "afn", "reassoc"}


@njit(fastmath=_FAST, cache=True)
def _normalize(log_w):  # pragma: no cover (compiled)
    """Normalize ``log_w`` (K,) float64 in place; all -inf becomes uniform ``-log K``."""
    k = log_w.shape[0]
    top = -np.inf
    for i in range(k):
        top = max(top, log_w[i])
    if top == -np.inf:
        for i in range(k):
            log_w[i] = -math.log(k)
        top = log_w[0]
    total = 0.0
    for i in range(k):
        total += math.exp(log_w[i] - top)
    shift = top + math.log(total)
    for i in range(k):
        log_w[i] -= shift


@njit(fastmath=_FAST, cache=True)
def _moments(states, log_w, angular, mean, cov):  # pragma: no cover (compiled)
    """The weighted mean (D,) into ``mean`` and covariance (D, D) into ``cov`` of
    ``states`` (K, D) under normalized ``log_w`` (K,); ``angular`` (D,) bool marks the
    dimensions averaged as angles. Returns the ESS ``1 / sum w^2``."""
    k, d = states.shape
    w = np.empty(k)
    sq = 0.0
    for i in range(k):
        w[i] = math.exp(log_w[i])
        sq += w[i] * w[i]
    residual = np.empty((d, k))  # one row per dimension: each loop below runs down a row
    for a in range(d):
        if angular[a]:
            sin = cos = 0.0
            for i in range(k):
                sin += w[i] * math.sin(states[i, a])
                cos += w[i] * math.cos(states[i, a])
            mean[a] = wrap(math.atan2(sin, cos))
            for i in range(k):
                residual[a, i] = wrap(states[i, a] - mean[a])
        else:
            total = 0.0
            for i in range(k):
                total += w[i] * states[i, a]
            mean[a] = total
            for i in range(k):
                residual[a, i] = states[i, a] - mean[a]
    for a in range(d):
        for b in range(a, d):
            total = 0.0
            for i in range(k):
                total += w[i] * residual[a, i] * residual[b, i]
            cov[a, b] = cov[b, a] = total
    return 1.0 / sq


@njit(cache=True)
def _systematic(log_w, offset, out):  # pragma: no cover (compiled)
    """Ancestors (N,) into ``out`` for normalized ``log_w`` (K,): the count of positions
    ``(j + offset) / N`` below cdf_k is ``ceil(N cdf_k - offset)`` (the last forced to
    N), and slot j goes to the first k whose count exceeds j."""
    k = log_w.shape[0]
    n = out.shape[0]
    cdf = np.empty(k)
    total = 0.0
    for i in range(k):
        total += math.exp(log_w[i])
        cdf[i] = total
    j = 0
    for i in range(k):
        count = n if i == k - 1 else min(n, max(0, int(math.ceil(cdf[i] / total * n - offset))))
        while j < count:
            out[j] = i
            j += 1


def _checked(log_weights: np.ndarray) -> np.ndarray:
    """A float64 copy (K,) of ``log_weights``; NaN or +inf raise."""
    log_w = np.array(log_weights, np.float64)
    if log_w.ndim != 1 or not len(log_w):
        raise ShapeError(f"log_weights: expected (K,) with K >= 1, got shape {log_w.shape}")
    if np.isnan(log_w).any() or np.isposinf(log_w).any():
        raise DegenerateBeliefError("log-weights contain NaN or +inf; check the observation model")
    return log_w


def log_sum_exp(x: np.ndarray) -> float | None:
    """log sum exp(x) of (K,) log-values; None when all are -inf."""
    top = float(x.max())
    if not math.isfinite(top):
        return None
    return top + math.log(float(np.exp(x - top).sum()))


def normalize(log_weights: np.ndarray) -> np.ndarray:
    """(K,) float64 ``log_weights - logsumexp(log_weights)``; all -inf -> uniform ``-log K``."""
    log_w = _checked(log_weights)
    _normalize(log_w)
    return log_w


@dataclass(frozen=True)
class Summary:
    """A belief's summary (see the module docstring).

    Attributes:
        log_weights: (K,) float64, normalized.
        mean: (D,) the weighted mean (circular in the angular dimensions).
        covariance: (D, D) the weighted covariance about it (angular residuals wrapped).
        ess: the effective sample size, in [1, K] particles.
    """

    log_weights: np.ndarray
    mean: np.ndarray
    covariance: np.ndarray
    ess: float


def summarize(
    states: np.ndarray, log_weights: np.ndarray, angular: int | Sequence[int] = ()
) -> Summary:
    """Normalize ``log_weights`` (K,) and summarize the belief of ``states`` (K, D);
    ``angular`` lists the dimensions that are angles (radians), as in ``Belief.mean``."""
    if states.ndim != 2 or states.shape[0] != np.shape(log_weights)[0]:
        raise ShapeError(
            f"states, log_weights: expected (K, D) and (K,), got {states.shape}, "
            f"{np.shape(log_weights)}"
        )
    log_w = normalize(log_weights)
    d = states.shape[1]
    mask = np.zeros(d, np.bool_)
    mask[angular_index(angular, d)] = True
    mean, cov = np.empty(d), np.empty((d, d))
    ess = float(_moments(states, log_w, mask, mean, cov))
    return Summary(log_w, mean, cov, ess)


def systematic(log_weights: np.ndarray, offset: float, num_particles: int) -> np.ndarray:
    """(N,) int64 sorted ancestor indices of systematic resampling of normalized
    ``log_weights`` (K,) with the uniform ``offset`` in [0, 1) (N may differ from K)."""
    check_count("num_particles", num_particles)
    if not 0.0 <= offset < 1.0:
        raise ConfigError(f"offset: expected a number in [0, 1), got {offset}")
    out = np.empty(num_particles, np.int64)
    _systematic(np.ascontiguousarray(log_weights, np.float64), float(offset), out)
    return out


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernels on a tiny belief, so that the
    first update of an online filter is not the one that pays for it."""
    log_w = np.zeros(2)
    _normalize(log_w)
    _moments(np.zeros((2, 3), np.float32), log_w, np.array([False, False, True]),
             np.empty(3), np.empty((3, 3)))  # fmt: skip
    _systematic(log_w, 0.5, np.empty(2, np.int64))
