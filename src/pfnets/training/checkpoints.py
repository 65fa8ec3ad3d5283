"""A training run's files: the checkpoint, the exported model, the logs and the config.

The checkpoint holds everything a resumed run needs and nothing it can rebuild:
the model's kind, config and weights, the optimizer and schedule, the position
(epoch, batch within it, optimizer steps), the logs so far and the time spent.
Every random draw of the run is rebuilt from (seed, epoch, batch), so the
position is enough to continue exactly. Every file is written atomically.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import torch

from pfnets.atomic import atomic_torch_save, atomic_write_csv, atomic_write_text
from pfnets.config import ConfigError, apply_overrides, from_dict, to_dict
from pfnets.localization.model import CHECKPOINT_FORMAT, LocalizationModel, save_model
from pfnets.training.config import RESUMABLE_KEYS, TrainConfig

__all__ = ["RunState", "RunFiles", "resumed_config", "restore", "legacy_config"]


@dataclass
class RunState:
    """Where a run stands: position, logs and time (what a checkpoint adds to the weights)."""

    epoch: int = 0
    position: int = 0
    global_step: int = 0
    history: list[dict[str, Any]] = field(default_factory=list)
    epochs: list[dict[str, Any]] = field(default_factory=list)
    elapsed_s: float = 0.0
    #: The one-room validation checks of ``select_trajectories`` (one row each).
    selections: list[dict[str, Any]] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        """The checkpoint's entries of this state (:func:`restore` reads them back)."""
        return {"epoch": self.epoch, "position": self.position, "global_step": self.global_step,
                "history": self.history, "epochs": self.epochs, "elapsed_s": self.elapsed_s,
                "selections": self.selections}  # fmt: skip


@dataclass(frozen=True)
class RunFiles:
    """The files of the run directory ``out``."""

    out: Path

    @property
    def checkpoint(self) -> Path:
        """``checkpoint.pt``: model, optimizer, schedule, position, logs."""
        return self.out / "checkpoint.pt"

    @property
    def model(self) -> Path:
        """``model.pt``: the model after the last finished epoch (a model file)."""
        return self.out / "model.pt"

    @property
    def best(self) -> Path:
        """``best.pt``: the model of the best one-room validation check (``select_*``)."""
        return self.out / "best.pt"

    def check_fresh(self) -> None:
        """Refuse to start a new run in a directory that holds one (its ``config.json`` or
        checkpoint): a run is continued with ``resume``, never overwritten."""
        held = [p.name for p in (self.out / "config.json", self.checkpoint) if p.exists()]
        if held:
            raise ConfigError(
                f"out: {self.out} holds a run ({held[0]}); continue it (resume, pfnets train "
                f"--resume) or name another directory"
            )

    def read_checkpoint(self) -> dict[str, Any]:
        """The checkpoint as saved; a missing or foreign one is a one-line error."""
        path = self.checkpoint
        if not path.exists():
            raise ConfigError(f"resume: no checkpoint at {path}")
        try:
            state = torch.load(path, map_location="cpu", weights_only=False)
        except Exception as e:  # a truncated or foreign file
            raise ConfigError(f"{path}: unreadable checkpoint ({str(e).splitlines()[0]})") from None
        if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
            raise ConfigError(f"{path}: not a pfnets training checkpoint")
        return state

    def write_checkpoint(
        self,
        config: TrainConfig,
        model: LocalizationModel,
        optimizer: torch.optim.Optimizer,
        scheduler: Any,
        run: RunState,
    ) -> None:
        """Write the checkpoint and the CSV logs (``log.csv``, ``epochs.csv``)."""
        blob = {
            "format": CHECKPOINT_FORMAT,
            "config": to_dict(config),
            "kind": model.kind,
            "kind_version": model.kind_version,
            "model_config": to_dict(model.config),
            "model": model.state_dict(),
            "optimizer": optimizer.state_dict(),
            "scheduler": scheduler.state_dict(),
            **run.as_dict(),
        }
        atomic_torch_save(blob, self.checkpoint)
        atomic_write_csv(self.out / "log.csv", run.history)
        atomic_write_csv(self.out / "epochs.csv", run.epochs)

    def write_model(
        self,
        model: LocalizationModel,
        config: TrainConfig,
        run: RunState,
        stages: list[dict[str, Any]] | None = None,
    ) -> None:
        """Export the model (``model.pt``) with the training config, the epoch log and the
        record of the ``stages`` that made it (:func:`~.transfer.stage_record`)."""
        extra = {"train_config": to_dict(config), "epochs": run.epochs}
        if stages is not None:
            extra["stages"] = stages
        save_model(self.model, model, extra)

    def write_best(self, model: LocalizationModel, config: TrainConfig, run: RunState,
                   stages: list[dict[str, Any]]) -> None:  # fmt: skip
        """Export the model as ``best.pt``, with the checks so far (``selections``)."""
        extra = {"train_config": to_dict(config), "selections": run.selections, "stages": stages}
        save_model(self.best, model, extra)

    def write_config(self, config: TrainConfig) -> None:
        """``config.json``: the config this process runs with."""
        atomic_write_text(
            self.out / "config.json", json.dumps(to_dict(config), indent=1, sort_keys=True)
        )


def legacy_config(values: dict[str, Any]) -> dict[str, Any]:
    """A saved config dict in today's keys: ``loss`` (mse / mixture, before objectives
    were registered) becomes ``objectives``."""
    values = dict(values)
    loss = values.pop("loss", None)
    if loss is not None:
        values["objectives"] = ["pose_mse" if loss == "mse" else "mixture_nll"]
    return values


def restore(state: dict[str, Any]) -> RunState:
    """The run state of a loaded checkpoint."""
    return RunState(
        state["epoch"],
        state["position"],
        state["global_step"],
        state["history"],
        state["epochs"],
        state["elapsed_s"],
        state.get("selections", []),
    )


def resumed_config(
    state: dict[str, Any], config: TrainConfig, overrides: Sequence[str]
) -> TrainConfig:
    """The checkpoint's config (read as ``config``'s class) with this process's stopping
    limits and the ``key=value`` overrides of
    :data:`~pfnets.training.config.RESUMABLE_KEYS`; any other key is an error."""
    for item in overrides:
        key = item.split("=", 1)[0].strip()
        if key not in RESUMABLE_KEYS:
            raise ConfigError(
                f"resume: {key!r} cannot change when a run is resumed (the checkpoint's "
                f"value is kept); these can: {', '.join(RESUMABLE_KEYS)}"
            )
    saved = from_dict(type(config), legacy_config(state["config"]))
    resumed = replace(
        saved, stop_after_batches=config.stop_after_batches, max_minutes=config.max_minutes
    )
    return apply_overrides(resumed, overrides)
