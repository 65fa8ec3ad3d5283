"""One training batch: the filter run in truncated-BPTT segments, objectives, updates.

:func:`run_batch` is the training step that ``pfnets train`` runs and that
``pfnets bench`` times: the tracking belief drawn from the batch's generator,
the model's particle filter (soft-resampling when configured), each segment's
objectives, then ``step(loss)`` (backward and an optimizer update, see
:func:`optimizer_step`) before the next segment starts from the detached belief.
At the start of each segment the model may encode its readings once for all the
segment's frames (``LocalizationModel.segment_observations``: PF-net's observation
branch on B * S frames), with the weights of that segment; the filter's steps and
the objectives share the result.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import torch
from torch import Tensor

from pfnets.data.beliefs import tracking_states
from pfnets.filtering import Belief, resampling
from pfnets.localization import FilterSettings, LocalizationModel, MapBatch, shifted_controls
from pfnets.runtime import seeded_generator
from pfnets.training.config import TrainConfig
from pfnets.training.objectives import ObjectiveContext, total_objective

__all__ = [
    "run_batch",
    "optimizer_step",
    "train_settings",
    "initial_states",
    "trajectory_states",
    "TRAJECTORY_STREAM",
]

#: The last word of a trajectory's seed key (seed, epoch, item, TRAJECTORY_STREAM):
#: batch keys are (seed, epoch, batch[, rank]) and SeedSequence pads short keys with
#: zeros, so this word (far above any rank) keeps the two kinds of key apart.
TRAJECTORY_STREAM = 0xFFFF_FFFF


def train_settings(config: TrainConfig) -> FilterSettings:
    """The filter of training: the model's own transition, soft-resampling when configured."""
    if config.soft_resampling_alpha is None:
        return FilterSettings()
    return FilterSettings(
        resampler=resampling.Soft(config.soft_resampling_alpha, base=resampling.Multinomial())
    )


def initial_states(poses: Tensor, config: TrainConfig, generator: torch.Generator) -> Tensor:
    """The training belief (B, K, 3) around the first true poses (B, 3)."""
    return tracking_states(
        poses,
        config.particles,
        lambda shape: torch.randn(
            shape, generator=generator, device=poses.device, dtype=poses.dtype
        ),
        config.init_sigma_xy,
        config.init_sigma_theta_deg,
    )


def trajectory_states(poses: Tensor, config: TrainConfig, keys: Sequence[Sequence[int]]) -> Tensor:
    """The training belief (B, K, 3) around the first true poses (B, 3), trajectory b's
    drawn from a CPU generator seeded by ``keys[b]`` (``TrainConfig.trajectory_seeds``).

    Drawn on the CPU whatever the device, so that a trajectory's belief is the same
    on every device and in every batch it may be part of.
    """
    noise = torch.stack(
        [
            torch.randn((config.particles + 1, 3), generator=seeded_generator("cpu", *key))
            for key in keys
        ]
    ).to(device=poses.device, dtype=poses.dtype)

    # tracking_states asks for one draw of shape (B, K + 1, 3): exactly ``noise``.
    return tracking_states(
        poses,
        config.particles,
        lambda _shape: noise,
        config.init_sigma_xy,
        config.init_sigma_theta_deg,
    )


def optimizer_step(
    model: LocalizationModel,
    optimizer: torch.optim.Optimizer,
    l2: float,
    sync: Callable[[LocalizationModel], None] | None = None,
) -> Callable[[Tensor], None]:
    """``step(loss)``: backward of ``loss + 0.5 * l2 * sum(kernel^2)``, one optimizer update.

    ``sync(model)``, when given, runs between the backward and the update: the
    gradient all-reduce of distributed training
    (:meth:`~pfnets.training.distributed.Ranks.average_gradients`), so that the
    update (and any gradient clipping, which would go after it) sees the gradient
    of the global batch.
    """

    def step(loss: Tensor) -> None:
        penalty = sum(w.square().sum() for w in model.regularized_parameters())
        optimizer.zero_grad(set_to_none=True)
        (loss + l2 * 0.5 * penalty).backward()
        if sync is not None:
            sync(model)
        optimizer.step()

    return step


def run_batch(
    model: LocalizationModel,
    batch: dict[str, Tensor],
    config: TrainConfig,
    generator: torch.Generator,
    step: Callable[[Tensor], None] | None = None,
    initial: Tensor | None = None,
) -> dict[str, float]:
    """Filter one batch in BPTT segments; calls ``step(loss)`` after each segment (training).

    Every random draw (initial belief, transition noise, resampling) comes from
    ``generator``, except the initial particles (B, K, 3) when ``initial`` gives
    them (:func:`trajectory_states`). Returns the mean objective and the position
    RMSE (cm) of the estimates.
    """
    poses = batch["poses"]
    b = poses.shape[0]
    maps = MapBatch.from_batch(batch)
    pf = model.particle_filter(maps, train_settings(config), generator)
    observations = model.observations(batch)
    total, sq_err, steps = 0.0, 0.0, 0
    # The objective of step t is taken on the belief after weighting by o_t and before
    # any resampling, like the estimate; soft-resampling's gradient reaches it through
    # the carried weights of the later steps.
    weighted: list[Belief] = []
    if initial is None:
        initial = initial_states(poses[:, 0], config, generator)
    segments = pf.run_truncated(
        Belief(initial),
        shifted_controls(batch["odometry"]),
        observations,
        segment_length=config.bptt_steps,
        generator=generator,
        callbacks=[lambda record: weighted.append(record.weighted)],
        # Per-frame features (PF-net's observation branch) once per segment on all its
        # frames, with the weights of that segment, shared by the filter and objectives.
        prepare_observations=model.segment_observations,
    )
    for seg in segments:
        target = poses[:, seg.start : seg.stop]
        segment = ObjectiveContext(
            beliefs=list(weighted),
            targets=target,
            model=model,
            maps=maps,
            observations=seg.observations or {},
            config=config,
            generator=generator,
            observation_model=pf.observation,
        )
        seg_loss = total_objective(config.objectives, segment)
        weighted.clear()
        if step is not None:
            step(seg_loss)
        n = seg.stop - seg.start
        total += float(seg_loss.detach()) * n
        err = (seg.estimates.detach()[..., :2] - target[..., :2]).square().sum(-1)
        sq_err += float(err.sum())
        steps += n
    return {"loss": total / steps, "rmse_cm": 100 * math.sqrt(sq_err / (steps * b))}
