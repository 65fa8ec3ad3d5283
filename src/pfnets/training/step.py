"""One training batch: the filter run in truncated-BPTT segments, objectives, updates.

:func:`run_batch` is the training step that ``pfnets train`` runs and that
``pfnets bench`` times: the tracking belief drawn from the batch's generator,
the model's particle filter (soft-resampling when configured), each segment's
objectives, then ``step(loss)`` (backward and an optimizer update, see
:func:`optimizer_step`) before the next segment starts from the detached belief.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import Tensor

from pfnets.data.beliefs import tracking_states
from pfnets.filtering import Belief, resampling
from pfnets.localization.model import FilterSettings, LocalizationModel, MapBatch, shifted_controls
from pfnets.training.config import TrainConfig
from pfnets.training.objectives import Segment, total_objective

__all__ = ["run_batch", "optimizer_step", "train_settings", "initial_states"]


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


def optimizer_step(
    model: LocalizationModel, optimizer: torch.optim.Optimizer, l2: float
) -> Callable[[Tensor], None]:
    """``step(loss)``: backward of ``loss + 0.5 * l2 * sum(kernel^2)``, one optimizer update."""

    def step(loss: Tensor) -> None:
        penalty = sum(w.square().sum() for w in model.regularized_parameters())
        optimizer.zero_grad(set_to_none=True)
        (loss + l2 * 0.5 * penalty).backward()
        optimizer.step()

    return step


def run_batch(
    model: LocalizationModel,
    batch: dict[str, Tensor],
    config: TrainConfig,
    generator: torch.Generator,
    step: Callable[[Tensor], None] | None = None,
) -> dict[str, float]:
    """Filter one batch in BPTT segments; calls ``step(loss)`` after each segment (training).

    Every random draw (initial belief, transition noise, resampling) comes from
    ``generator``. Returns the mean objective and the position RMSE (cm) of the
    estimates.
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
    segments = pf.run_truncated(
        Belief(initial_states(poses[:, 0], config, generator)),
        shifted_controls(batch["odometry"]),
        observations,
        segment_length=config.bptt_steps,
        generator=generator,
        callbacks=[lambda record: weighted.append(record.weighted)],
    )
    for seg in segments:
        target = poses[:, seg.start : seg.stop]
        segment = Segment(
            beliefs=list(weighted),
            targets=target,
            model=model,
            maps=maps,
            observations={k: v[:, seg.start : seg.stop] for k, v in (observations or {}).items()},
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
