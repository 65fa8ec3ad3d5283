"""The differentiable particle filter: model protocols, ``step``, ``run`` and truncated BPTT.

One step of the filter at time t, for every batch element and particle at once:

1. predict (paper eq. 2): ``s_t^k ~ T(s_t | u_t, s_{t-1}^k)``, by the transition model,
   which must sample by reparameterization (``s + sigma * noise``) for gradients to
   flow to its parameters; skipped when the control is None;
2. update (eq. 3-4): ``log w_t^k = log w_{t-1}^k + log f_t^k - log eta``, with the
   observation model's log-likelihood ``log f_t^k = log Z(o_t | s_t^k)`` and
   ``log eta`` the logsumexp over k; skipped when the observation is None;
3. estimate: the weighted mean of the updated belief (section 2), circular on the
   angle dimensions. It is taken before resampling: the same expectation with
   lower variance, and with a gradient w.r.t. the weights that hard resampling
   would otherwise cut;
4. resample (eq. 5-8) as scheduled (:class:`~pfnets.filtering.resampling.Schedule`),
   per batch element.

Gradients reach the transition model through the states (reparameterized
samples) and the observation model through the log-weights, across time, except
where a hard resampler replaces the weights by constants (see
:mod:`pfnets.filtering.resampling` for what each resampler lets through).

Shapes: B batch, K particles, T time, D state; controls and observations are
tensors (B, T, ...) or tuples, lists or dicts of them, passed to the models one
step (B, ...) at a time. The filter holds no belief: beliefs are values passed in
and returned, so one filter serves any K and any number of sequences.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol, runtime_checkable

import torch
from torch import Tensor, nn

from pfnets.errors import ConfigError, InputTypeError, ShapeError, check_count, check_shape
from pfnets.filtering.belief import (
    Belief,
    DegenerateBeliefError,
    OnDegenerate,
    normalize_log_weights,
)
from pfnets.filtering.resampling import Resampler, Schedule, Systematic

__all__ = [
    "TransitionModel",
    "ObservationModel",
    "ParticleFilter",
    "RunOutput",
    "Segment",
    "StepRecord",
]


@runtime_checkable
class TransitionModel(Protocol):
    """``transition(states, control) -> states``: states (B, K, D), control (B, ...) -> (B, K, D).

    Samples the next state of every particle (paper eq. 2). Draw the noise as an
    input (``s + scale * torch.randn(..., generator=g)``) so that the gradient flows
    to the model's parameters (the reparameterization trick, section 3).
    """

    def __call__(self, states: Tensor, control: Any, /) -> Tensor: ...


@runtime_checkable
class ObservationModel(Protocol):
    """``observation(states, observation) -> log_likelihood``: (B, K, D), (B, ...) -> (B, K).

    The log-likelihood ``log Z(o_t | s_t^k)`` of the observation for every particle
    (paper eq. 3), up to a constant per batch element (it cancels on normalization).
    -inf rules a particle out; NaN and +inf are errors.
    """

    def __call__(self, states: Tensor, observation: Any, /) -> Tensor: ...


@dataclass(frozen=True)
class StepRecord:
    """What happened at step ``t``, handed to each ``run`` callback.

    ``weighted``: the belief after the observation update, before resampling;
    ``belief``: the belief after resampling (what :meth:`ParticleFilter.step` returns);
    ``resampled``: (B,) bool, where resampling happened; ``estimate``: (B, D).
    """

    t: int
    weighted: Belief
    belief: Belief
    resampled: Tensor
    estimate: Tensor


class RunOutput(NamedTuple):
    """``estimates`` (B, T, D), and ``beliefs`` (the T beliefs ``step`` returned) or None."""

    estimates: Tensor
    beliefs: list[Belief] | None


@dataclass(frozen=True)
class Segment:
    """One segment [start, stop) of a truncated-BPTT run.

    ``estimates`` (B, stop - start, D); ``beliefs`` as in :class:`RunOutput`;
    ``final``: the belief after the segment's last step, still attached to the graph;
    ``observations``: the segment's observations (B, stop - start, ...) as its steps
    got them (after ``run_truncated``'s ``prepare_observations``), or None.
    """

    start: int
    stop: int
    estimates: Tensor
    beliefs: list[Belief] | None
    final: Belief
    observations: Any = None


Sequenced = Tensor | Mapping[str, Any] | Sequence[Any]


def _at_time(data: Any, index: int | slice) -> Any:
    """``data[:, index]`` on every tensor of a tensor, tuple, list or dict (nested)."""
    if isinstance(data, Tensor):
        return data[:, index]
    if isinstance(data, Mapping):
        return {key: _at_time(value, index) for key, value in data.items()}
    if isinstance(data, (tuple, list)):
        return type(data)(_at_time(value, index) for value in data)
    raise InputTypeError(
        f"expected a tensor (B, T, ...) or a tuple, list or dict of them, got {type(data).__name__}"
    )


def _leaves(data: Any) -> list[Tensor]:
    if isinstance(data, Tensor):
        return [data]
    if isinstance(data, Mapping):
        return [leaf for value in data.values() for leaf in _leaves(value)]
    if isinstance(data, (tuple, list)):
        return [leaf for value in data for leaf in _leaves(value)]
    raise InputTypeError(
        f"expected a tensor (B, T, ...) or a tuple, list or dict of them, got {type(data).__name__}"
    )


def _sequence_length(batch_size: int, **sequences: Any) -> int:
    """T shared by every tensor (B, T, ...) in ``sequences`` (None entries are skipped)."""
    lengths: dict[str, int] = {}
    for name, data in sequences.items():
        if data is None:
            continue
        for leaf in _leaves(data):
            if leaf.dim() < 2 or leaf.shape[0] != batch_size:
                raise ShapeError(
                    f"expected {name} of shape (B, T, ...) with B={batch_size}, "
                    f"got {tuple(leaf.shape)}"
                )
            lengths.setdefault(name, leaf.shape[1])
            if leaf.shape[1] != lengths[name]:
                raise ShapeError(f"tensors in {name} differ in length T: {tuple(leaf.shape)}")
    if not lengths:
        raise ConfigError("run needs controls or observations (B, T, ...), got neither")
    if len(set(lengths.values())) > 1:
        raise ShapeError(f"controls and observations differ in length T: {lengths}")
    return next(iter(lengths.values()))


def _check_finite(what: str, states: Tensor) -> None:
    if not torch.isfinite(states).all():
        bad = (~torch.isfinite(states)).flatten(1).any(-1).nonzero().flatten().tolist()
        raise DegenerateBeliefError(
            f"{what} non-finite (NaN or inf) states in batch elements {bad}"
        )


class ParticleFilter(nn.Module):
    """A differentiable particle filter over any state space.

    Args:
        transition: a :class:`TransitionModel`, e.g. an ``nn.Module`` (registered as a
            submodule, so its parameters are this module's).
        observation: an :class:`ObservationModel`, likewise.
        resampler: a :class:`~pfnets.filtering.resampling.Resampler`, or None to
            never resample (the paper's training setting). Default systematic.
        resample_every: resample at steps t = n-1, 2n-1, ... (default: every step).
        resample_ess: instead, resample the batch elements whose ESS / K falls
            below this fraction (e.g. 0.5) after the update.
        angular: the state dimensions that are angles in radians (e.g. ``(2,)`` for
            (x, y, theta)); the estimate uses their circular mean.
        on_degenerate: a batch element whose particles all get likelihood zero
            (log -inf) raises :class:`~pfnets.filtering.belief.DegenerateBeliefError`
            (``"raise"``), or has its weights reset to uniform (``"uniform"``, the
            states are kept: a lost track, not a NaN). NaN or +inf log-likelihoods and
            non-finite states always raise.
    """

    def __init__(
        self,
        transition: TransitionModel,
        observation: ObservationModel,
        *,
        resampler: Resampler | None = Systematic(),  # noqa: B008 (immutable)
        resample_every: int | None = None,
        resample_ess: float | None = None,
        angular: int | Sequence[int] = (),
        on_degenerate: OnDegenerate = "raise",
    ) -> None:
        super().__init__()
        if resampler is not None and not isinstance(resampler, Resampler):
            raise InputTypeError(
                f"resampler must be callable as a Resampler or None, got {resampler!r}"
            )
        if on_degenerate not in ("raise", "uniform"):
            raise ConfigError(f"on_degenerate must be 'raise' or 'uniform', got {on_degenerate!r}")
        self.transition = transition
        self.observation = observation
        self.resampler = resampler
        self.schedule = Schedule(every=resample_every, ess_threshold=resample_ess)
        self.angular = (angular,) if isinstance(angular, int) else tuple(angular)
        self.on_degenerate: OnDegenerate = on_degenerate

    def extra_repr(self) -> str:
        return (
            f"resampler={self.resampler!r}, schedule={self.schedule!r}, "
            f"angular={self.angular}, on_degenerate={self.on_degenerate!r}"
        )

    def predict(self, belief: Belief, control: Any) -> Belief:
        """Move every particle by the transition model (eq. 2); weights unchanged."""
        states = self.transition(belief.states, control)
        check_shape("transition output", states, tuple(belief.states.shape), "(B, K, D)")
        _check_finite("transition model returned", states)
        return Belief(states, belief.log_weights)

    def update(self, belief: Belief, observation: Any) -> Belief:
        """Reweight by the observation model (eq. 3-4); returns normalized log-weights."""
        log_likelihood = self.observation(belief.states, observation)
        check_shape(
            "observation model output (log-likelihood)",
            log_likelihood,
            (belief.batch_size, belief.num_particles),
            "(B, K)",
        )
        invalid = torch.isnan(log_likelihood) | torch.isposinf(log_likelihood)
        if invalid.any():
            bad = invalid.any(-1).nonzero().flatten().tolist()
            raise DegenerateBeliefError(
                f"observation model returned NaN or +inf log-likelihoods in batch elements {bad}"
            )
        log_weights = belief.log_weights + log_likelihood
        return Belief(belief.states, normalize_log_weights(log_weights, self.on_degenerate))

    def estimate(self, belief: Belief) -> Tensor:
        """The state estimate (B, D): the weighted mean, circular on ``angular`` dims."""
        return belief.mean(self.angular)

    def resample(
        self, belief: Belief, t: int = 0, generator: torch.Generator | None = None
    ) -> tuple[Belief, Tensor]:
        """Resample where the schedule says so at step ``t``; returns (belief, resampled (B,)).

        With a per-element (ESS) schedule every element is resampled and the result
        kept only where due, so no Python loop runs over the batch.
        """
        if self.resampler is None:
            return belief, self._mask(belief, False)
        due = self.schedule.due(belief, t)
        if not isinstance(due, Tensor):
            return (self.resampler(belief, generator) if due else belief), self._mask(belief, due)
        if not due.any():
            return belief, due
        resampled = self.resampler(belief, generator)
        if due.all():
            return resampled, due
        states = torch.where(due[:, None, None], resampled.states, belief.states)
        log_weights = torch.where(due[:, None], resampled.log_weights, belief.log_weights)
        return Belief(states, log_weights), due

    @staticmethod
    def _mask(belief: Belief, value: bool) -> Tensor:
        return torch.full(
            (belief.batch_size,), value, dtype=torch.bool, device=belief.states.device
        )

    def _step(
        self,
        belief: Belief,
        control: Any,
        observation: Any,
        t: int,
        generator: torch.Generator | None,
    ) -> StepRecord:
        if control is not None:
            belief = self.predict(belief, control)
        if observation is not None:
            belief = self.update(belief, observation)
        estimate = self.estimate(belief)
        resampled, mask = self.resample(belief, t, generator)
        return StepRecord(t, belief, resampled, mask, estimate)

    def step(
        self,
        belief: Belief,
        control: Any = None,
        observation: Any = None,
        *,
        t: int = 0,
        generator: torch.Generator | None = None,
    ) -> Belief:
        """One filter step: predict with ``control`` (B, ...), update with ``observation``
        (B, ...), then resample as scheduled (``t`` is the step's index, for
        ``resample_every``). Either input may be None to skip that part.
        """
        return self._step(belief, control, observation, t, generator).belief

    def _scan(
        self,
        belief: Belief,
        controls: Sequenced | None,
        observations: Sequenced | None,
        t0: int,
        generator: torch.Generator | None,
        return_beliefs: bool,
        callbacks: Sequence[Callable[[StepRecord], None]],
    ) -> tuple[Tensor, list[Belief] | None, Belief]:
        length = _sequence_length(belief.batch_size, controls=controls, observations=observations)
        _check_finite("the initial belief has", belief.states)
        estimates: list[Tensor] = []
        beliefs: list[Belief] | None = [] if return_beliefs else None
        for i in range(length):
            record = self._step(
                belief,
                None if controls is None else _at_time(controls, i),
                None if observations is None else _at_time(observations, i),
                t0 + i,
                generator,
            )
            for callback in callbacks:
                callback(record)
            estimates.append(record.estimate)
            if beliefs is not None:
                beliefs.append(record.belief)
            belief = record.belief
        return torch.stack(estimates, 1), beliefs, belief

    def run(
        self,
        belief: Belief,
        controls: Sequenced | None = None,
        observations: Sequenced | None = None,
        *,
        t0: int = 0,
        generator: torch.Generator | None = None,
        return_beliefs: bool = False,
        callbacks: Sequence[Callable[[StepRecord], None]] = (),
    ) -> RunOutput:
        """Filter a sequence: at each t, predict with ``controls[:, t]``, then update with
        ``observations[:, t]``, estimate, and resample as scheduled.

        Args:
            belief: the initial belief b_0 (B, K, D).
            controls, observations: (B, T, ...) each (or tuples/dicts of such), or None.
            t0: the index of the first step (continues a ``resample_every`` schedule).
            generator: the random source of resampling.
            return_beliefs: also return the belief after every step (memory: T beliefs).
            callbacks: called with a :class:`StepRecord` after every step, e.g. to
                accumulate a loss or log the ESS without storing every belief.

        Returns:
            ``RunOutput(estimates, beliefs)``: estimates (B, T, D), estimate t being
            the mean after the update with ``observations[:, t]``; ``beliefs`` the list
            of the T beliefs after each step (``beliefs[-1]`` continues the run), or
            None.
        """
        estimates, beliefs, _ = self._scan(
            belief, controls, observations, t0, generator, return_beliefs, callbacks
        )
        return RunOutput(estimates, beliefs)

    def forward(
        self,
        belief: Belief,
        controls: Sequenced | None = None,
        observations: Sequenced | None = None,
        **kwargs: Any,
    ) -> RunOutput:
        """``filter(...)`` is :meth:`run`."""
        return self.run(belief, controls, observations, **kwargs)

    def run_truncated(
        self,
        belief: Belief,
        controls: Sequenced | None = None,
        observations: Sequenced | None = None,
        *,
        segment_length: int,
        generator: torch.Generator | None = None,
        return_beliefs: bool = False,
        callbacks: Sequence[Callable[[StepRecord], None]] = (),
        prepare_observations: Callable[[Any], Any] | None = None,
    ) -> Iterator[Segment]:
        """Truncated backpropagation through time: yield the run one segment at a time.

        The sequence is cut into segments of ``segment_length`` steps (the last may be
        shorter). Each :class:`Segment` is computed when the iterator is advanced, from
        the previous segment's final belief detached from the graph, so gradients stay
        within a segment and the models' current parameters are used::

            for seg in pf.run_truncated(b0, u, o, segment_length=4):
                loss = losses.pose_mse(...)  # on seg.estimates / targets[:, seg.start:seg.stop]
                opt.zero_grad(); loss.backward(); opt.step()

        ``prepare_observations``, when given, maps each segment's window of
        observations (B, S, ...) to what the observation model gets for those S
        steps (sliced per step as any observations are), when the segment starts:
        e.g. a learned per-frame encoding that does not depend on the particles,
        computed once for all B * S frames with the parameters of that moment. The
        result is the segment's ``observations``, for losses that reuse it.
        """
        check_count("segment_length", segment_length)
        length = _sequence_length(belief.batch_size, controls=controls, observations=observations)

        def segments(belief: Belief) -> Iterator[Segment]:
            for start in range(0, length, segment_length):
                stop = min(start + segment_length, length)
                window = slice(start, stop)
                seen = None if observations is None else _at_time(observations, window)
                if seen is not None and prepare_observations is not None:
                    seen = prepare_observations(seen)
                estimates, beliefs, final = self._scan(
                    belief,
                    None if controls is None else _at_time(controls, window),
                    seen,
                    start,
                    generator,
                    return_beliefs,
                    callbacks,
                )
                yield Segment(start, stop, estimates, beliefs, final, seen)
                belief = final.detach()

        return segments(belief)
