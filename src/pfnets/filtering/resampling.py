"""Resampling: pluggable objects with one signature, registered by name.

Every resampler is called as ``resampler(belief, generator=None, num_particles=None)``
and returns a new :class:`~pfnets.filtering.belief.Belief` of ``num_particles``
(default: the same K) particles per batch element. Randomness comes only from
``generator`` (a ``torch.Generator`` on the belief's device, or the global RNG).

Hard resampling (paper eq. 5-6) draws ancestor indices a_1..a_N with
``P(a_j = k) = w_k`` in expectation and sets every new weight to 1/N. The four
schemes differ only in the N positions u_j in [0, 1) that are looked up in the
cumulative weights (``a_j = min{k : u_j < sum_{i<=k} w_i}``). The positions are
made in sorted order and counted below each cumulative weight, so resampling
takes O(K + N) memory (never a K x K matrix) and O(K + N) time (O(K log N) for
the two that need a search), and the ancestors come out sorted:

- :class:`Multinomial`: u_j i.i.d. U[0, 1). Count of particle k ~ Binomial(N, w_k).
- :class:`Stratified`: u_j = (j + U_j) / N, one uniform per stratum.
- :class:`Systematic`: u_j = (j + U) / N, a single uniform per batch element.
- :class:`Residual`: floor(N w_k) copies of particle k, the remaining R slots drawn
  multinomially from the residual weights N w_k - floor(N w_k).

All four are unbiased, E[count_k] = N w_k; the last three have lower variance
than multinomial. Systematic and stratified need no search: the number of their
positions below each cumulative weight has a closed form.

Gradients of hard resampling: the new states are copies (a gather) of their
ancestors, so the gradient w.r.t. the ancestors' states flows; the new weights
are constants, so the gradient w.r.t. the old weights (and through them, the
observation model) is zero.

:class:`Soft` is the paper's soft-resampling (eq. 7-8): indices drawn from
``q = alpha w + (1 - alpha) / K``, new weights ``w / q`` (normalized), so the
gradient w.r.t. the old weights is non-zero for alpha < 1. :class:`StopGradient`
(Scibior and Wood, 2021) keeps the forward pass of hard resampling and sets the
gradient of a new log-weight to that of its ancestor's.

Shapes: B batch, K particles in, N particles out, D state.
"""

from __future__ import annotations

import math
import numbers
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, cast, runtime_checkable

import torch
from torch import Tensor

from pfnets.errors import ConfigError, InputTypeError, check_count
from pfnets.filtering.belief import Belief, normalize_log_weights

__all__ = [
    "Resampler",
    "HardResampler",
    "Multinomial",
    "Systematic",
    "Stratified",
    "Residual",
    "Soft",
    "StopGradient",
    "Schedule",
    "get",
    "names",
    "register",
]

# Cumulative sums of 1e5 float32 weights drift by ~1e-5 relative: select in double.
_CDF_DTYPE = torch.float64


@runtime_checkable
class Resampler(Protocol):
    """Anything called as ``resampler(belief, generator=None, num_particles=None) -> Belief``."""

    def __call__(
        self,
        belief: Belief,
        generator: torch.Generator | None = None,
        *,
        num_particles: int | None = None,
    ) -> Belief: ...


def _output_size(belief: Belief, num_particles: int | None) -> int:
    if num_particles is None:
        return belief.num_particles
    return check_count("num_particles", num_particles)


def _uniform(shape: tuple[int, ...], generator: torch.Generator | None, like: Tensor) -> Tensor:
    """U[0, 1) draws in double precision on ``like``'s device."""
    return torch.rand(shape, generator=generator, device=like.device, dtype=_CDF_DTYPE)


def _weights(log_weights: Tensor) -> Tensor:
    """``exp(log_weights)`` in double precision."""
    return torch.exp(log_weights.to(_CDF_DTYPE))


def _cdf(weights: Tensor) -> Tensor:
    """Normalized cumulative sums (B, K) of non-negative weights; the last entry is exactly 1."""
    cdf = torch.cumsum(weights, -1)
    return cdf / cdf[..., -1:]


def _sorted_uniforms(
    num: int, generator: torch.Generator | None, like: Tensor, count: Tensor | None = None
) -> Tensor:
    """Sorted i.i.d. U(0, 1) draws (B, num), in O(num), from exponential spacings.

    With E_1..E_{n+1} i.i.d. Exp(1) and S their running sums, (S_1..S_n) / S_{n+1} are
    the order statistics of n uniforms. With ``count`` (B,) the first ``count[b]``
    entries of row b are such sorted uniforms (n = count[b]) and the rest are >= 1.
    """
    spacings = -torch.log1p(-_uniform((like.shape[0], num + 1), generator, like))  # finite
    sums = torch.cumsum(spacings, -1)
    total = sums[:, num:] if count is None else sums.gather(1, count.unsqueeze(-1))
    return sums[:, :num] / total


def _counts_below(sorted_positions: Tensor, cdf: Tensor) -> Tensor:
    """Cumulative counts n_k = #{j : u_j < cdf_k} (B, K) of sorted positions, n_K forced to N."""
    cumulative = torch.searchsorted(sorted_positions, cdf)
    cumulative[:, -1] = sorted_positions.shape[-1]  # cdf_K = 1 exceeds every position
    return cumulative


def _ancestors_from_counts(cumulative: Tensor, num_particles: int) -> Tensor:
    """Ancestor indices (B, N) from cumulative copy counts ``n_k`` (B, K), non-decreasing.

    Slot j goes to the first k with j < n_k, i.e. index_j = #{k : n_k <= j}: mark each
    n_k with a one and take a running sum, in O(K + N) and with sorted output. Slots
    at or past n_K (none when n_K = N) get K - 1.
    """
    marks = torch.zeros(
        cumulative.shape[0], num_particles + 1, dtype=torch.long, device=cumulative.device
    )
    marks.scatter_add_(1, cumulative.clamp(0, num_particles), torch.ones_like(cumulative))
    return torch.cumsum(marks[:, :num_particles], -1).clamp_(max=cumulative.shape[-1] - 1)


def _gather(values: Tensor, index: Tensor) -> Tensor:
    """``values[b, index[b, j], ...]``: (B, K, ...) and (B, N) -> (B, N, ...); differentiable."""
    batch, size = values.shape[:2]
    offsets = torch.arange(batch, device=index.device).unsqueeze(-1) * size
    flat = values.reshape(batch * size, *values.shape[2:])
    # A row gather from the flattened batch is several times faster than take_along_dim.
    return flat.index_select(0, (index + offsets).flatten()).view(*index.shape, *values.shape[2:])


class HardResampler(ABC):
    """Base of the hard resampling schemes (paper eq. 5-6): ancestors by weight, weights 1/N.

    Subclasses supply :meth:`ancestors`; :class:`Soft` and :class:`StopGradient` reuse it
    with other weights or gradients.
    """

    @abstractmethod
    def ancestors(
        self, log_weights: Tensor, num_particles: int, generator: torch.Generator | None = None
    ) -> Tensor:
        """Ancestor indices (B, N), int64 in [0, K), drawn so that E[count_k] = N w_k.

        ``log_weights`` (B, K) are normalized; only their values are used (no gradient).
        """

    def __call__(
        self,
        belief: Belief,
        generator: torch.Generator | None = None,
        *,
        num_particles: int | None = None,
    ) -> Belief:
        """Resample ``belief`` to N = ``num_particles`` (default K) equally weighted particles."""
        n = _output_size(belief, num_particles)
        log_weights = normalize_log_weights(belief.log_weights)
        index = self.ancestors(log_weights.detach(), n, generator)
        return Belief(_gather(belief.states, index), None)

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"

    def __eq__(self, other: object) -> bool:
        return type(self) is type(other)

    def __hash__(self) -> int:
        return hash(type(self))


class Multinomial(HardResampler):
    """Multinomial resampling: N i.i.d. draws from Categorical(w); count_k ~ Binomial(N, w_k).

    The N uniforms are drawn sorted (exponential spacings), so the ancestors come out
    sorted; O(K log N). Sorting does not change the distribution of the particle set.
    """

    def ancestors(
        self, log_weights: Tensor, num_particles: int, generator: torch.Generator | None = None
    ) -> Tensor:
        positions = _sorted_uniforms(num_particles, generator, log_weights)
        cdf = _cdf(_weights(log_weights))
        return _ancestors_from_counts(_counts_below(positions, cdf), num_particles)


class Stratified(HardResampler):
    """Stratified resampling: positions u_j = (j + U_j) / N, one uniform U_j per stratum.

    O(K + N): the number of positions below cdf_k is ``f + [U_f < N cdf_k - f]`` with
    ``f = floor(N cdf_k)``, so no search is needed.
    """

    def ancestors(
        self, log_weights: Tensor, num_particles: int, generator: torch.Generator | None = None
    ) -> Tensor:
        offsets = _uniform((log_weights.shape[0], num_particles), generator, log_weights)
        scaled = num_particles * _cdf(_weights(log_weights))
        whole = torch.floor(scaled).clamp_(max=num_particles)
        stratum = whole.long().clamp_(max=num_particles - 1)
        partly = (offsets.gather(1, stratum) < scaled - whole) & (whole < num_particles)
        return _ancestors_from_counts(whole.long() + partly.long(), num_particles)


class Systematic(HardResampler):
    """Systematic resampling: positions u_j = (j + U) / N, one U ~ U[0, 1) per batch element.

    count_k is floor(N w_k) or ceil(N w_k): the lowest variance of the four, but the
    counts of neighbouring particles are correlated (order matters). O(K + N): the
    number of positions below cdf_k is ``ceil(N cdf_k - U)``.
    """

    def ancestors(
        self, log_weights: Tensor, num_particles: int, generator: torch.Generator | None = None
    ) -> Tensor:
        offset = _uniform((log_weights.shape[0], 1), generator, log_weights)
        cumulative = torch.ceil(_cdf(_weights(log_weights)).mul_(num_particles).sub_(offset))
        return _ancestors_from_counts(cumulative.long(), num_particles)


class Residual(HardResampler):
    """Residual resampling: floor(N w_k) deterministic copies, the rest multinomial.

    The R = N - sum_k floor(N w_k) remaining slots are drawn i.i.d. from the residual
    weights N w_k - floor(N w_k), normalized. O(K log N); ancestors come out sorted.
    """

    def ancestors(
        self, log_weights: Tensor, num_particles: int, generator: torch.Generator | None = None
    ) -> Tensor:
        scaled = num_particles * _weights(log_weights)  # (B, K), sums to N
        copies = torch.floor(scaled)
        deterministic = torch.cumsum(copies, -1).long()  # (B, K), ends at N - R
        remaining = num_particles - deterministic[:, -1]  # R (B,)
        # The residual weights sum to R; when R = 0 they are all zero and their counts too.
        residual = (scaled - copies).clamp_(min=0.0)
        residual[..., -1] += (residual.sum(-1) <= 0).to(residual.dtype)  # keep the cdf finite
        positions = _sorted_uniforms(num_particles, generator, scaled, count=remaining)
        drawn = torch.searchsorted(positions, _cdf(residual))  # (B, K), ends at R
        drawn = torch.minimum(drawn, remaining.unsqueeze(-1))
        drawn[:, -1] = remaining
        return _ancestors_from_counts(deterministic + drawn, num_particles)


def _log(x: float) -> float:
    """``log(x)`` for x >= 0, with log(0) = -inf."""
    return math.log(x) if x > 0.0 else -math.inf


def _resolve_base(base: HardResampler | str) -> HardResampler:
    resolved = get(base) if isinstance(base, str) else base
    if not isinstance(resolved, HardResampler):
        raise InputTypeError(
            "base must be a hard resampler (Multinomial, Systematic, Stratified, Residual) "
            f"or its name, got {resolved!r}"
        )
    return resolved


@dataclass(frozen=True)
class Soft:
    """Soft-resampling (paper eq. 7-8) with trade-off ``alpha`` in [0, 1].

    Ancestors are drawn by ``base`` (a hard resampler or its name, default
    multinomial as in the paper) from ``q_k = alpha w_k + (1 - alpha) / K`` instead of
    w, and importance-reweighted: ``w'_j = w_{a_j} / q_{a_j}``, then normalized.
    The weighted set keeps the expectation of the old one (E[sum_j w'_j f(s_{a_j})]
    = sum_k w_k f(s_k) up to the O(1/N) bias of self-normalization).

    Gradients: as in hard resampling, the new states are copies of their ancestors
    and pass the gradient back to them. The new weights depend on w through w / q,
    so the gradient w.r.t. the old log-weights (and the observation model) is
    non-zero for alpha < 1; it flows through both numerator and denominator, as in
    the paper. The draw of the indices itself passes no gradient. alpha = 1 is hard
    resampling (w / q = 1, zero weight gradient); alpha = 0 draws uniformly and
    keeps w (the full gradient, but no resampling benefit).
    """

    alpha: float
    base: HardResampler | str = field(default_factory=Multinomial)

    def __post_init__(self) -> None:
        alpha = self.alpha
        if isinstance(alpha, bool) or not isinstance(alpha, numbers.Real):
            raise InputTypeError(f"alpha must be a real number in [0, 1], got {alpha!r}")
        if not 0.0 <= float(alpha) <= 1.0:  # also rejects NaN
            raise ConfigError(f"alpha must be in [0, 1], got {alpha!r}")
        object.__setattr__(self, "alpha", float(alpha))
        object.__setattr__(self, "base", _resolve_base(self.base))

    def __call__(
        self,
        belief: Belief,
        generator: torch.Generator | None = None,
        *,
        num_particles: int | None = None,
    ) -> Belief:
        """Soft-resample ``belief`` to N = ``num_particles`` (default K) weighted particles."""
        n = _output_size(belief, num_particles)
        log_w = normalize_log_weights(belief.log_weights)
        log_alpha = _log(self.alpha)
        log_uniform = _log(1.0 - self.alpha) - math.log(belief.num_particles)
        # log q = log(alpha w + (1 - alpha) / K); exactly log w when alpha = 1.
        log_q = torch.logaddexp(log_w + log_alpha, torch.full_like(log_w, log_uniform))
        index = cast(HardResampler, self.base).ancestors(log_q.detach(), n, generator)
        log_ratio = _gather(log_w - log_q, index)
        return Belief(_gather(belief.states, index), normalize_log_weights(log_ratio))


@dataclass(frozen=True)
class StopGradient:
    """Stop-gradient resampling (Scibior and Wood, 2021) around a hard resampler ``base``.

    Forward pass: exactly ``base`` (uniform weights 1/N, the same particles for the
    same generator state). Backward: new log-weight
    ``log w_{a_j} - stop_gradient(log w_{a_j}) - log N``, whose value is -log N but
    whose gradient is that of the ancestor's log-weight, so the gradient w.r.t. the
    observation model survives resampling without changing what the filter
    computes; Scibior and Wood show this recovers the score-function term of the
    discrete ancestor draw that plain hard resampling drops. States pass the
    gradient back to their ancestors as in hard resampling.
    """

    base: HardResampler | str = field(default_factory=Multinomial)

    def __post_init__(self) -> None:
        object.__setattr__(self, "base", _resolve_base(self.base))

    def __call__(
        self,
        belief: Belief,
        generator: torch.Generator | None = None,
        *,
        num_particles: int | None = None,
    ) -> Belief:
        """Resample ``belief`` to N = ``num_particles`` (default K) particles of weight 1/N."""
        n = _output_size(belief, num_particles)
        log_w = normalize_log_weights(belief.log_weights)
        index = cast(HardResampler, self.base).ancestors(log_w.detach(), n, generator)
        ancestor_log_w = _gather(log_w, index)
        log_weights = ancestor_log_w - ancestor_log_w.detach() - math.log(n)
        return Belief(_gather(belief.states, index), log_weights)


@dataclass(frozen=True)
class Schedule:
    """When to resample, decided per batch element after the weight update of step t.

    ``every=n``: at steps t = n-1, 2n-1, ... (t counted from 0; n = 1 is every step).
    ``ess_threshold=r``: where ESS / K < r (r in [0, 1]; r = 0.5 is the usual choice).
    At most one may be given; neither means every step. "Never" is no resampler.
    """

    every: int | None = None
    ess_threshold: float | None = None

    def __post_init__(self) -> None:
        if self.every is not None and self.ess_threshold is not None:
            raise ConfigError(
                "give at most one of every (resample every n steps) and ess_threshold "
                f"(resample when ESS/K < threshold), got every={self.every!r} and "
                f"ess_threshold={self.ess_threshold!r}"
            )
        if self.every is not None:
            check_count("every", self.every)
        if self.ess_threshold is not None and not 0.0 <= self.ess_threshold <= 1.0:
            raise ConfigError(f"ess_threshold must be in [0, 1], got {self.ess_threshold!r}")

    def due(self, belief: Belief, t: int) -> bool | Tensor:
        """Whether to resample at step ``t``: a bool for all of the batch, or a (B,) bool mask."""
        if self.ess_threshold is not None:
            return belief.ess() < self.ess_threshold * belief.num_particles
        return (t + 1) % (self.every or 1) == 0


_REGISTRY: dict[str, Callable[..., Resampler]] = {
    "multinomial": Multinomial,
    "systematic": Systematic,
    "stratified": Stratified,
    "residual": Residual,
    "soft": Soft,
    "stop_gradient": StopGradient,
}


def names() -> tuple[str, ...]:
    """The registered resampler names, sorted."""
    return tuple(sorted(_REGISTRY))


def get(name: str, **kwargs: Any) -> Resampler:
    """A resampler by name, e.g. ``get("soft", alpha=0.5, base="systematic")``.

    Raises ``ConfigError`` listing the valid names when ``name`` is unknown.
    """
    try:
        factory = _REGISTRY[name]
    except KeyError:
        raise ConfigError(
            f"unknown resampler {name!r}; valid names: {', '.join(names())}"
        ) from None
    return factory(**kwargs)


def register(name: str, factory: Callable[..., Resampler]) -> None:
    """Make ``get(name, **kwargs)`` return ``factory(**kwargs)``; names must be new."""
    if name in _REGISTRY:
        raise ConfigError(f"resampler name {name!r} is already registered")
    _REGISTRY[name] = factory
