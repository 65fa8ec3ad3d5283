"""The training loop of ``pfnets train``: epochs, validation, checkpoints, resume.

Reproducible and resumable: the data order of epoch e comes from a generator
seeded by (seed, e) and every random draw of batch i of epoch e from one seeded
by (seed, e, i), so a checkpoint only holds the model, the optimizer, the
schedule, the position and the logs, and ``--resume`` continues exactly where
the run stopped (a resumed run ends with the same weights as an uninterrupted
one). Checkpoints are written atomically at the end of every epoch and every
``checkpoint_minutes``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pfnets.config import ConfigError
from pfnets.data.dataset import TrajectoryDataset, collate_trajectories
from pfnets.localization.model import LocalizationModel, model_class
from pfnets.runtime import resolve_device, seeded_generator
from pfnets.training.checkpoints import RunFiles, RunState, restore, resumed_config
from pfnets.training.config import TrainConfig
from pfnets.training.step import optimizer_step, run_batch

__all__ = ["train", "evaluate_loss", "build_model"]


def build_model(config: TrainConfig) -> LocalizationModel:
    """A fresh model of the config (seeded by ``torch.manual_seed`` beforehand)."""
    return model_class("pfnet")(config.model)


class _EpochSampler(torch.utils.data.Sampler[int]):
    """The indices of one epoch in a seeded order, from a start position (for resume).

    With ``houses`` (the house of each index) and ``group`` > 0, the order is made
    of runs of ``group`` trajectories of one house (each house's trajectories
    shuffled and cut into runs, the runs shuffled; a house's last short run is
    dropped), so that a batch of a multiple of ``group`` holds whole runs and a
    model that computes something once per map (the global map features) does it
    once per run.
    """

    def __init__(
        self,
        n: int,
        seed: int,
        epoch: int,
        start: int,
        limit: int | None,
        houses: list[int] | None = None,
        group: int = 0,
    ) -> None:
        g = torch.Generator()
        g.manual_seed(int(np.random.SeedSequence([seed, epoch, 17]).generate_state(1)[0]))
        order = torch.randperm(n, generator=g).tolist()
        if group > 0 and houses is not None:
            by_house: dict[int, list[int]] = {}
            for i in order:
                by_house.setdefault(houses[i], []).append(i)
            runs = [
                items[j : j + group]
                for items in by_house.values()
                for j in range(0, len(items) - group + 1, group)
            ]
            order = [i for r in torch.randperm(len(runs), generator=g).tolist() for i in runs[r]]
        self.order = order[: limit if limit is not None else len(order)][start:]

    def __iter__(self) -> Iterator[int]:
        return iter(self.order)

    def __len__(self) -> int:
        return len(self.order)


def _to(batch: dict[str, torch.Tensor], device: torch.device) -> dict[str, torch.Tensor]:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


def _summary_writer(config: TrainConfig, out: Path, purge_step: int | None) -> Any:
    """TensorBoard's writer when ``config.tensorboard`` (the optional extra), else None."""
    if not config.tensorboard:
        return None
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        raise ConfigError(
            "tensorboard=true needs the tensorboard package: pip install 'pfnets[tensorboard]'"
        ) from None
    return SummaryWriter(str(out / "tensorboard"), purge_step=purge_step)


class _Trainer:
    """One process of a run: the model, optimizer and schedule, and where the run stands."""

    def __init__(self, config: TrainConfig, out: Path, state: dict[str, Any] | None) -> None:
        self.config = config
        self.files = RunFiles(out)
        self.device = resolve_device(config.device)
        torch.manual_seed(config.seed)
        self.model = build_model(config).to(self.device)
        self.optimizer = torch.optim.RMSprop(
            self.model.parameters(), lr=config.lr, alpha=config.rmsprop_decay, eps=1e-10
        )
        self.scheduler = torch.optim.lr_scheduler.StepLR(
            self.optimizer, step_size=config.lr_decay_epochs, gamma=config.lr_decay
        )
        self.run = RunState()
        if state is not None:
            self.model.load_state_dict(state["model"])
            self.optimizer.load_state_dict(state["optimizer"])
            self.scheduler.load_state_dict(state["scheduler"])
            self.run = restore(state)
        self.step = optimizer_step(self.model, self.optimizer, config.l2)
        self.started = self.last_checkpoint = time.perf_counter()
        self.elapsed_before = self.run.elapsed_s

    def checkpoint(self) -> None:
        self.run.elapsed_s = self.elapsed()
        self.files.write_checkpoint(
            self.config, self.model, self.optimizer, self.scheduler, self.run
        )
        self.last_checkpoint = time.perf_counter()

    def elapsed(self) -> float:
        return self.elapsed_before + time.perf_counter() - self.started

    def minutes_this_process(self) -> float:
        return (time.perf_counter() - self.started) / 60

    def loader(self, dataset: TrajectoryDataset, n_batches: int) -> torch.utils.data.DataLoader:
        """The rest of this epoch's batches, in the epoch's seeded order."""
        c, run = self.config, self.run
        sampler = _EpochSampler(
            len(dataset),
            c.seed,
            run.epoch,
            run.position * c.batch_size,
            n_batches * c.batch_size,
            houses=dataset.houses_of_items() if c.house_group else None,
            group=c.house_group,
        )
        return torch.utils.data.DataLoader(
            dataset,
            batch_size=c.batch_size,
            sampler=sampler,
            drop_last=True,
            collate_fn=collate_trajectories,
            num_workers=c.workers,
            persistent_workers=False,
        )

    def train_batch(self, batch: dict[str, torch.Tensor]) -> dict[str, Any]:
        """One optimizer-stepping batch at the current position; returns its log row."""
        c, run = self.config, self.run
        tick = time.perf_counter()
        batch = _to(batch, self.device)
        gen = seeded_generator(self.device, c.seed, run.epoch, run.position)
        amp = c.amp and self.device.type == "cuda"
        with torch.autocast(self.device.type, torch.bfloat16, enabled=amp):
            stats = run_batch(self.model, batch, c, gen, step=self._counted_step)
        run.position += 1
        return {
            "epoch": run.epoch,
            "batch": run.position,
            "step": run.global_step,
            "loss": round(stats["loss"], 6),
            "rmse_cm": round(stats["rmse_cm"], 3),
            "lr": self.scheduler.get_last_lr()[0],
            "seconds": round(time.perf_counter() - tick, 3),
        }

    def _counted_step(self, loss: torch.Tensor) -> None:
        self.step(loss)
        self.run.global_step += 1

    def end_epoch(self, valid: dict[str, float]) -> dict[str, Any]:
        """Log the finished epoch, advance the schedule, checkpoint and export the model."""
        run = self.run
        row = {
            "epoch": run.epoch + 1,
            "train_loss": float(
                np.mean([r["loss"] for r in run.history if r["epoch"] == run.epoch])
            ),
            "valid_loss": round(valid["loss"], 6),
            "valid_rmse_cm": round(valid["rmse_cm"], 3),
            "lr": self.scheduler.get_last_lr()[0],
            "elapsed_s": round(self.elapsed(), 1),
        }
        run.epochs.append(row)
        self.scheduler.step()
        run.epoch, run.position = run.epoch + 1, 0
        self.checkpoint()
        self.files.write_model(self.model, self.config, run)
        return row


def _datasets(config: TrainConfig, model: LocalizationModel) -> tuple[TrajectoryDataset, ...]:
    kwargs = {"sensors": model.sensors, "map_channels": model.map_channels}
    return tuple(TrajectoryDataset(config.data, s, **kwargs) for s in ("train", "valid"))


def _batches_per_epoch(config: TrainConfig, train_set: TrajectoryDataset) -> int:
    n = len(train_set) // config.batch_size
    if config.max_batches is not None:
        n = min(n, config.max_batches)
    if n < 1:
        raise ConfigError(
            f"{config.data}: {len(train_set)} training trajectories, fewer than one batch of "
            f"{config.batch_size}"
        )
    return n


def train(
    config: TrainConfig,
    out: str | Path,
    resume: bool = False,
    progress: bool = True,
    resume_overrides: Sequence[str] = (),
) -> dict[str, Any]:
    """Train a model; writes ``out/checkpoint.pt``, ``out/model.pt``, ``out/log.csv``,
    ``out/epochs.csv``, ``out/config.json`` (and TensorBoard events when asked).

    With ``resume`` the run continues from ``out/checkpoint.pt``: its config wins
    except for the stopping limits ``stop_after_batches`` / ``max_minutes`` of
    ``config`` and the ``key=value`` items of ``resume_overrides``, which may name
    only :data:`~pfnets.training.config.RESUMABLE_KEYS` (e.g. ``epochs=6`` to extend
    a finished run). Returns a summary (position, steps, time, epoch log).
    """
    from tqdm import tqdm

    out = Path(out)
    files = RunFiles(out)
    state = files.read_checkpoint() if resume else None
    if state is not None:
        config = resumed_config(state, config, resume_overrides)
    writer = _summary_writer(config, out, state["global_step"] if state is not None else None)
    out.mkdir(parents=True, exist_ok=True)
    t = _Trainer(config, out, state)
    files.write_config(config)
    train_set, valid_set = _datasets(config, t.model)
    n_batches = _batches_per_epoch(config, train_set)
    run, stopped, steps_this_run = t.run, False, 0
    while run.epoch < config.epochs and not stopped:
        t.model.train()
        loader = t.loader(train_set, n_batches)
        desc = f"epoch {run.epoch + 1}/{config.epochs}"
        bar = tqdm(loader, total=len(loader), disable=not progress, desc=desc)
        for batch in bar:
            row = t.train_batch(batch)
            run.history.append(row)
            steps_this_run += 1
            if writer is not None:
                writer.add_scalar("train/loss", row["loss"], run.global_step)
                writer.add_scalar("train/rmse_cm", row["rmse_cm"], run.global_step)
            bar.set_postfix(loss=f"{row['loss']:.4f}", rmse=f"{row['rmse_cm']:.1f}cm",
                            s_per_batch=f"{row['seconds']:.2f}")  # fmt: skip
            limit = config.stop_after_batches
            if (limit is not None and steps_this_run >= limit) or (
                config.max_minutes is not None and t.minutes_this_process() >= config.max_minutes
            ):
                stopped = True
                break
            if time.perf_counter() - t.last_checkpoint > 60 * config.checkpoint_minutes:
                t.checkpoint()
        bar.close()
        if stopped and run.position < n_batches:
            t.checkpoint()
            break
        valid = evaluate_loss(t.model, valid_set, config, t.device, config.max_valid_batches)
        if writer is not None:
            writer.add_scalar("valid/loss", valid["loss"], run.global_step)
            writer.add_scalar("valid/rmse_cm", valid["rmse_cm"], run.global_step)
        t.end_epoch(valid)
    if writer is not None:
        writer.close()
    return {
        "out": str(out),
        "epoch": run.epoch,
        "position": run.position,
        "global_step": run.global_step,
        "finished": run.epoch >= config.epochs,
        "elapsed_s": round(t.elapsed(), 1),
        "epochs": run.epochs,
    }


@torch.no_grad()
def evaluate_loss(
    model: LocalizationModel,
    dataset: TrajectoryDataset,
    config: TrainConfig,
    device: torch.device,
    max_batches: int | None = None,
) -> dict[str, float]:
    """Mean objective and position RMSE (cm) on ``dataset`` with the training belief
    (fixed seeds, so every epoch is scored on the same draws)."""
    model.eval()
    loader = torch.utils.data.DataLoader(
        dataset,
        batch_size=config.batch_size,
        shuffle=False,
        collate_fn=collate_trajectories,
        num_workers=0,
    )
    loss, sq, n = 0.0, 0.0, 0
    for i, batch in enumerate(loader):
        if max_batches is not None and i >= max_batches:
            break
        batch = _to(batch, device)
        stats = run_batch(model, batch, config, seeded_generator(device, config.seed, 10**6, i))
        b = batch["poses"].shape[0]
        loss += stats["loss"] * b
        sq += (stats["rmse_cm"] / 100) ** 2 * b
        n += b
    model.train()
    return {"loss": loss / max(n, 1), "rmse_cm": 100 * math.sqrt(sq / max(n, 1))}
