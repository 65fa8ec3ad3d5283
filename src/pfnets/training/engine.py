"""The epoch engine: batches in a seeded order, one optimizer step each, logs, stops, saves.

:func:`run_epochs` is the loop of every trainer that takes one optimizer step per
batch (the per-frame trainers of :mod:`~pfnets.training.frames`, the log
fine-tuning of :mod:`~pfnets.robot.log_finetune`): from where a run stands
(:class:`~pfnets.training.checkpoints.RunState`) to the end of its last epoch,
with the learning rate of :func:`cosine_lr`, the random draws of batch i of epoch
e from a generator seeded by (seed, e, i) (so that a resumed run draws what an
uninterrupted one does), a log row every ``log_every`` batches, the stopping limits
(:func:`limits_reached`, shared with the end-to-end loop) and the trainer's own
``save``. What a batch computes is the trainer's: ``batch_loss(index, generator)``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from typing import Any, Protocol

import numpy as np
import torch
from tqdm import tqdm

from pfnets.runtime import seeded_generator
from pfnets.training.checkpoints import RunState

__all__ = ["EpochPlan", "Limits", "cosine_lr", "limits_reached", "run_epochs"]


class Limits(Protocol):
    """The stopping limits of a run's config (every trainer config has them)."""

    @property
    def max_minutes(self) -> float | None: ...

    @property
    def stop_after_batches(self) -> int | None: ...


def limits_reached(limits: Limits, batches: int, seconds: float) -> bool:
    """Whether a process that ran ``batches`` batches in ``seconds`` should stop (and save)."""
    return (limits.stop_after_batches is not None and batches >= limits.stop_after_batches) or (
        limits.max_minutes is not None and seconds >= 60 * limits.max_minutes
    )


@dataclass(frozen=True)
class EpochPlan:
    """How :func:`run_epochs` runs: the schedule, the seed, logging, limits, checkpoints.

    Attributes:
        epochs: epochs to the end of the run.
        lr: the (initial) learning rate.
        cosine: the learning rate follows a cosine from ``lr`` to 0 over ``epochs``.
        seed: the first word of every batch generator's key.
        log_every: batches per row of the training log.
        max_minutes: stop after this many minutes of the whole run (resumes included).
        stop_after_batches: stop after this many batches in this process.
        checkpoint_minutes: minutes between mid-epoch ``save(False)`` calls.
    """

    epochs: int
    lr: float
    cosine: bool = True
    seed: int = 0
    log_every: int = 50
    max_minutes: float | None = None
    stop_after_batches: int | None = None
    checkpoint_minutes: float = math.inf

    @classmethod
    def of(cls, config: Any) -> EpochPlan:
        """The plan of a trainer config that has a field of each of these names."""
        return cls(**{f.name: getattr(config, f.name) for f in fields(cls)})


def cosine_lr(plan: EpochPlan, epoch: int, position: int, per_epoch: int) -> float:
    """The learning rate at batch ``position`` of ``epoch`` (of ``per_epoch``): ``plan.lr``,
    or with ``plan.cosine`` a cosine from it to 0 over ``plan.epochs``."""
    if not plan.cosine:
        return float(plan.lr)
    progress = (epoch + position / per_epoch) / plan.epochs
    return float(plan.lr * 0.5 * (1 + math.cos(math.pi * min(progress, 1.0))))


def run_epochs(
    plan: EpochPlan,
    run: RunState,
    optimizer: torch.optim.Optimizer,
    per_epoch: int,
    epoch_batches: Callable[[int], Sequence[np.ndarray]],
    batch_loss: Callable[[np.ndarray, torch.Generator], torch.Tensor],
    validate: Callable[[], dict[str, float]] | None,
    save: Callable[[bool], None],
    loss_name: str = "loss",
    progress: bool = True,
    generator: Callable[[int, int], torch.Generator] | None = None,
) -> None:
    """Train from ``run`` to ``plan.epochs``, one optimizer step per batch.

    Batch i of epoch e is ``epoch_batches(e)[i]`` (frame indices); its loss is
    ``batch_loss(index, g)`` with ``g = generator(e, i)``, by default a CPU generator
    seeded by (seed, e, i). The mean loss is logged (as ``loss_name``) every
    ``log_every`` batches; each epoch ends with ``validate()`` (its figures as
    ``valid_*``) and ``save(True)`` (checkpoint and model file); ``save(False)``
    (checkpoint only) every ``checkpoint_minutes`` and after the last epoch; a stop
    within an epoch (:func:`limits_reached`) ends with ``save(True)``, so that a
    stopped run leaves a model file of its weights (a resumed run overwrites it).
    """
    start = time.monotonic() - run.elapsed_s
    last_save = time.monotonic()
    batches_run, stopped = 0, False

    def checkpoint(final_epoch: bool) -> None:
        nonlocal last_save
        run.elapsed_s = time.monotonic() - start
        save(final_epoch)
        last_save = time.monotonic()

    while run.epoch < plan.epochs and not stopped:
        order = epoch_batches(run.epoch)
        bar = tqdm(
            total=per_epoch, initial=run.position, disable=not progress, desc=f"epoch {run.epoch}"
        )
        running, count = 0.0, 0
        while run.position < per_epoch:
            if generator is None:
                g = seeded_generator("cpu", plan.seed, run.epoch, run.position)
            else:
                g = generator(run.epoch, run.position)
            for group in optimizer.param_groups:
                group["lr"] = cosine_lr(plan, run.epoch, run.position, per_epoch)
            loss = batch_loss(order[run.position], g)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            run.position, run.global_step = run.position + 1, run.global_step + 1
            batches_run += 1
            running, count = running + float(loss.detach()), count + 1
            bar.update(1)
            elapsed = time.monotonic() - start
            if run.position % plan.log_every == 0:
                run.history.append(
                    {"epoch": run.epoch, "batch": run.position, "global_step": run.global_step,
                     loss_name: round(running / count, 5), "elapsed_s": round(elapsed, 1)}
                )  # fmt: skip
                bar.set_postfix({loss_name: f"{running / count:.3f}"})
                running, count = 0.0, 0
            # The limits count this process's batches and the whole run's time.
            stopped = limits_reached(plan, batches_run, elapsed)
            if stopped:
                break
            if time.monotonic() - last_save >= 60 * plan.checkpoint_minutes:
                checkpoint(final_epoch=False)
        bar.close()
        if run.position >= per_epoch:
            row: dict[str, Any] = {"epoch": run.epoch + 1, "global_step": run.global_step}
            if validate is not None:
                row.update({f"valid_{k}": round(v, 5) for k, v in validate().items()})
            row["elapsed_s"] = round(time.monotonic() - start, 1)
            run.epochs.append(row)
            run.epoch, run.position = run.epoch + 1, 0
            checkpoint(final_epoch=True)
    # Stopped within an epoch (an epoch's end resets the position to 0).
    checkpoint(final_epoch=run.position > 0)
