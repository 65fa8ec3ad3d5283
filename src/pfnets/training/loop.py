"""The training loop of ``pfnets train``: epochs, validation, checkpoints, resume.

Reproducible and resumable: the data order of epoch e comes from a generator
seeded by (seed, e) and every random draw of batch i of epoch e from one seeded
by (seed, e, i), so a checkpoint only holds the model, the optimizer, the
schedule, the position and the logs, and ``--resume`` continues exactly where
the run stopped (a resumed run ends with the same weights as an uninterrupted
one). Checkpoints are written atomically at the end of every epoch and every
``checkpoint_minutes``.

Under ``torchrun`` (:mod:`~pfnets.training.distributed`) each of N ranks reads
its share of every global batch of N * ``batch_size``, gradients are averaged
over the ranks before each update, rank r's draws come from a generator seeded
by (seed, e, i, r), and only rank 0 reads and writes the run's files.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from pfnets.config import ConfigError
from pfnets.data import Dataset, collate_trajectories, open_dataset
from pfnets.localization import LocalizationModel, model_class, model_kinds
from pfnets.runtime import EPOCH_ORDER_STREAM, VALIDATION_EPOCH, seeded_generator
from pfnets.training import distributed
from pfnets.training.checkpoints import RunFiles, RunState, restore, resumed_config
from pfnets.training.config import HFTrainConfig, LSTMTrainConfig, TrainConfig
from pfnets.training.distributed import Ranks
from pfnets.training.engine import limits_reached
from pfnets.training.step import TRAJECTORY_STREAM, optimizer_step, run_batch, trajectory_states
from pfnets.training.trainers import register_trainer
from pfnets.training.transfer import freeze_layers, frozen_to_eval, stage_record, transfer_weights

__all__ = ["train", "evaluate_loss", "build_model", "model_kind"]


def model_kind(model_config: Any) -> str:
    """The registered kind a model config builds: the config's own ``kind`` when it has
    one (PF-net's: ``pfnet`` or ``pfnet-fast`` by ``map_features``), else the kind whose
    ``config_class`` it is (``floorplan-depth`` for a
    :class:`~pfnets.localization.FloorplanDepthConfig`)."""
    kind = getattr(model_config, "kind", None)
    if isinstance(kind, str):
        return kind
    kinds = [k for k in model_kinds() if model_class(k).config_class is type(model_config)]
    if len(kinds) != 1:
        raise ConfigError(
            f"model: {type(model_config).__name__} is the config of {kinds or 'no'} registered "
            f"kind; expected exactly one"
        )
    return kinds[0]


def build_model(config: TrainConfig) -> LocalizationModel:
    """A fresh model of ``config.model``'s kind (:func:`model_kind`), as the registry builds
    it (seeded by ``torch.manual_seed`` beforehand)."""
    return model_class(model_kind(config.model))(config.model)


class _EpochSampler(torch.utils.data.Sampler[int]):
    """The indices of one epoch in a seeded order, from a start position (for resume).

    With ``houses`` (the house of each index) and ``group`` > 0, the order is made
    of runs of ``group`` trajectories of one house (each house's trajectories
    shuffled and cut into runs, the runs shuffled; a house's last short run is
    dropped), so that a batch of a multiple of ``group`` holds whole runs and a
    model that computes something once per map (the global map features) does it
    once per run.

    With ``world_size`` > 1 the order (from ``start``, up to ``limit``) is that of
    the global batches of ``world_size * batch_size`` and this sampler yields
    rank ``rank``'s share of each (:func:`~pfnets.training.distributed.rank_share`).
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
        batch_size: int = 1,
        rank: int = 0,
        world_size: int = 1,
    ) -> None:
        g = torch.Generator()
        g.manual_seed(
            int(np.random.SeedSequence([seed, epoch, EPOCH_ORDER_STREAM]).generate_state(1)[0])
        )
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
        if world_size > 1:
            self.order = distributed.rank_share(self.order, batch_size, rank, world_size)

    def __iter__(self) -> Iterator[int]:
        return iter(self.order)

    def __len__(self) -> int:
        return len(self.order)


def _to(batch: dict[str, torch.Tensor], device: torch.device) -> dict[str, torch.Tensor]:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


class _Indexed(torch.utils.data.Dataset[dict[str, torch.Tensor]]):
    """A dataset's items with their index (``"index"``), for per-trajectory seeds."""

    def __init__(self, dataset: Dataset) -> None:
        self.dataset = dataset

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return {**self.dataset[i], "index": torch.tensor(i)}


def _initial(
    batch: dict[str, torch.Tensor], index: torch.Tensor, config: TrainConfig, *key: int
) -> torch.Tensor | None:
    """The initial belief drawn per trajectory from (``key``, item ``index``) when
    ``config.trajectory_seeds``, else None (drawn from the batch's generator)."""
    if not config.trajectory_seeds:
        return None
    keys = [(*key, int(i), TRAJECTORY_STREAM) for i in index.tolist()]
    return trajectory_states(batch["poses"][:, 0], config, keys)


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

    def __init__(
        self,
        config: TrainConfig,
        out: Path,
        state: dict[str, Any] | None,
        ranks: Ranks | None = None,
    ) -> None:
        self.config = config
        self.files = RunFiles(out)
        self.ranks = ranks if ranks is not None else Ranks()
        self.device = self.ranks.use_device(config.device)
        # The same seed on every rank: the same initial weights (and the broadcast
        # below makes sure of it whatever a device's initialization does).
        torch.manual_seed(config.seed)
        self.model = build_model(config).to(self.device)
        # A stage of a staged recipe: start from other models' weights (a resumed run's
        # own weights then replace them), keep some layers fixed.
        self.sources = transfer_weights(self.model, config.init_from)
        trained = freeze_layers(self.model, config.freeze)
        self.optimizer = torch.optim.RMSprop(
            trained, lr=config.lr, alpha=config.rmsprop_decay, eps=1e-10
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
        self.ranks.broadcast_module(self.model)
        sync = self.ranks.average_gradients if self.ranks.active else None
        self.step = optimizer_step(self.model, self.optimizer, config.l2, sync)
        self.started = self.last_checkpoint = time.perf_counter()
        self.elapsed_before = self.run.elapsed_s
        self.batches_this_run = 0

    def checkpoint(self, export: bool = False) -> None:
        """Write the checkpoint (rank 0), with ``export`` the model file too; every rank
        calls it at the same batch."""
        self.ranks.check_in_sync(self.model)
        self.run.elapsed_s = self.elapsed()
        if self.ranks.is_main:
            self.files.write_checkpoint(
                self.config, self.model, self.optimizer, self.scheduler, self.run
            )
            if export:
                self.files.write_model(self.model, self.config, self.run, self.stages())
        self.last_checkpoint = time.perf_counter()

    def elapsed(self) -> float:
        return self.elapsed_before + time.perf_counter() - self.started

    def loader(self, dataset: Dataset, n_batches: int) -> torch.utils.data.DataLoader:
        """The rest of this epoch's batches (this rank's share), in the epoch's seeded order."""
        c, run, ranks = self.config, self.run, self.ranks
        global_batch = c.batch_size * ranks.world_size
        sampler = _EpochSampler(
            len(dataset),
            c.seed,
            run.epoch,
            run.position * global_batch,
            n_batches * global_batch,
            houses=dataset.houses_of_items() if c.house_group else None,
            group=c.house_group,
            batch_size=c.batch_size,
            rank=ranks.rank,
            world_size=ranks.world_size,
        )
        return torch.utils.data.DataLoader(
            _Indexed(dataset),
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
        index = batch.pop("index")
        batch = _to(batch, self.device)
        initial = _initial(batch, index, c, c.seed, run.epoch)
        # Rank r's draws (belief, noise, resampling) come from (seed, epoch, batch, r):
        # distinct per rank and rebuilt exactly on resume; a single process keeps the key
        # (seed, epoch, batch) of the runs before distributed training.
        rank = (self.ranks.rank,) if self.ranks.active else ()
        gen = seeded_generator(self.device, c.seed, run.epoch, run.position, *rank)
        amp = c.amp and self.device.type == "cuda"
        with torch.autocast(self.device.type, torch.bfloat16, enabled=amp):
            stats = run_batch(self.model, batch, c, gen, step=self._counted_step, initial=initial)
        if self.ranks.active:
            # The log shows the global batch: the mean over ranks of equal-sized batches.
            loss, sq = self.ranks.mean([stats["loss"], stats["rmse_cm"] ** 2])
            stats = {"loss": loss, "rmse_cm": math.sqrt(sq)}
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

    def stages(self) -> list[dict[str, Any]]:
        """The model file's record of the stages that made it (this run last)."""
        run = self.run
        return stage_record(
            "end-to-end", self.sources, self.config.freeze, epochs=run.epoch,
            global_step=run.global_step, elapsed_s=round(self.elapsed(), 1),
            chosen=_best_selection(run),
        )  # fmt: skip

    def select(self) -> dict[str, Any] | None:
        """A one-room validation check (``config.select_trajectories``; rank 0 only): the
        row logged in ``run.selections``, and ``best.pt`` written when it is the best."""
        c = self.config
        if not c.select_trajectories or not self.ranks.is_main:
            return None
        from pfnets.evaluate import evaluate, task_config

        task = task_config(
            "one-room", max_trajectories=c.select_trajectories, split="valid",
            device=self.device.type,
        )  # fmt: skip
        metrics = evaluate(self.model, c.select_data or c.data, task, progress=False)
        self.model.train()
        frozen_to_eval(self.model, c.freeze)
        run = self.run
        row = {
            "epoch": run.epoch, "batch": run.position, "global_step": run.global_step,
            "success": metrics["success_rate"], "rmse_cm": round(metrics["rmse_cm"], 2),
            "seconds": round(metrics["seconds"], 1),
        }  # fmt: skip
        run.selections.append(row)
        if _best_selection(run) is row:
            self.files.write_best(self.model, c, run, self.stages())
        return row

    def train_epoch(self, train_set: Dataset, n_batches: int, writer: Any, progress: bool) -> bool:
        """The rest of this epoch's batches (logged, checked, checkpointed when due);
        returns whether the run's limits stopped it (every rank at the same batch)."""
        c, run = self.config, self.run
        self.model.train()
        frozen_to_eval(self.model, c.freeze)
        loader = self.loader(train_set, n_batches)
        desc = f"epoch {run.epoch + 1}/{c.epochs}"
        bar = tqdm(loader, total=len(loader), disable=not (progress and self.ranks.is_main),
                   desc=desc)  # fmt: skip
        stop = False
        for batch in bar:
            row = self.train_batch(batch)
            run.history.append(row)
            self.batches_this_run += 1
            if c.select_every and run.position % c.select_every == 0:
                self.select()
            if writer is not None:
                writer.add_scalar("train/loss", row["loss"], run.global_step)
                writer.add_scalar("train/rmse_cm", row["rmse_cm"], run.global_step)
            bar.set_postfix(loss=f"{row['loss']:.4f}", rmse=f"{row['rmse_cm']:.1f}cm",
                            s_per_batch=f"{row['seconds']:.2f}")  # fmt: skip
            # The limits count this process's batches and time (not the resumed run's).
            stop = limits_reached(c, self.batches_this_run, time.perf_counter() - self.started)
            due = time.perf_counter() - self.last_checkpoint > 60 * c.checkpoint_minutes
            # Each rank has its own clock: stop and checkpoint when any rank says so, all
            # at the same batch (a rank that stopped alone would leave the others waiting).
            stop, due = self.ranks.any(stop, due)
            if stop:
                break
            if due:
                self.checkpoint()
        bar.close()
        return stop

    def validate(self, valid_set: Dataset, writer: Any) -> dict[str, float]:
        """The epoch's validation loss and (unless one just ran) its one-room check."""
        c, run = self.config, self.run
        valid = evaluate_loss(
            self.model, valid_set, c, self.device, c.max_valid_batches, self.ranks
        )
        if not (c.select_every and run.position % c.select_every == 0):
            self.select()  # every epoch ends with a check (unless one just ran)
        if writer is not None:
            writer.add_scalar("valid/loss", valid["loss"], run.global_step)
            writer.add_scalar("valid/rmse_cm", valid["rmse_cm"], run.global_step)
        return valid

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
        self.checkpoint(export=True)
        return row


def _best_selection(run: RunState) -> dict[str, Any] | None:
    """The best one-room check so far: the highest success, then the lowest RMSE (the
    earliest of equals); None before the first."""
    if not run.selections:
        return None
    return max(run.selections, key=lambda row: (row["success"], -row["rmse_cm"]))


def _datasets(config: TrainConfig, model: LocalizationModel) -> tuple[Dataset, ...]:
    kwargs = {"sensors": model.sensors, "map_channels": model.map_channels}
    # House files or the authors' TFRecords, whichever the folder holds.
    return tuple(open_dataset(config.data, s, **kwargs) for s in ("train", "valid"))


def _batches_per_epoch(config: TrainConfig, train_set: Dataset, world_size: int = 1) -> int:
    """Optimizer-stepping (global) batches per epoch: of ``world_size * batch_size``."""
    global_batch = config.batch_size * world_size
    n = len(train_set) // global_batch
    if config.max_batches is not None:
        n = min(n, config.max_batches)
    if n < 1:
        ranks = f" ({world_size} ranks x {config.batch_size})" if world_size > 1 else ""
        raise ConfigError(
            f"{config.data}: {len(train_set)} training trajectories, fewer than one batch of "
            f"{global_batch}{ranks}"
        )
    return n


@register_trainer(TrainConfig, LSTMTrainConfig, HFTrainConfig)
def train(
    config: TrainConfig,
    out: str | Path,
    resume: bool = False,
    progress: bool = True,
    resume_overrides: Sequence[str] = (),
) -> dict[str, Any]:
    """Train a model end to end through its filter; writes ``out/checkpoint.pt``,
    ``out/model.pt``, ``out/log.csv``, ``out/epochs.csv``, ``out/config.json`` (and
    TensorBoard events when asked).

    The model is ``config.model``'s kind (:func:`build_model`): PF-net's with a
    :class:`TrainConfig`; a subclass whose ``model`` field is another kind's config
    trains that kind (:class:`~pfnets.training.config.HFTrainConfig`, ``kind: hf-net``:
    the HF network).

    With ``resume`` the run continues from ``out/checkpoint.pt``: its config wins
    except for the stopping limits ``stop_after_batches`` / ``max_minutes`` of
    ``config`` and the ``key=value`` items of ``resume_overrides``, which may name
    only :data:`~pfnets.training.config.RESUMABLE_KEYS` (e.g. ``epochs=6`` to extend
    a finished run). Returns a summary (position, steps, time, epoch log).

    Launched by ``torchrun`` on several ranks (or with ``distributed=on``) every
    rank calls this with the same arguments; see :mod:`~pfnets.training.distributed`.
    """
    ranks = distributed.setup(config.distributed)
    try:
        return _train(config, Path(out), resume, progress, resume_overrides, ranks)
    finally:
        ranks.close()


def _train(
    config: TrainConfig,
    out: Path,
    resume: bool,
    progress: bool,
    resume_overrides: Sequence[str],
    ranks: Ranks,
) -> dict[str, Any]:
    files = RunFiles(out)
    state = None
    if resume:

        def read() -> dict[str, Any]:
            checkpoint = files.read_checkpoint()
            ranks.check_layout(out)
            return checkpoint

        # Rank 0 reads and sends: the other machines need not see the run directory.
        state = ranks.from_main(read)
        config = resumed_config(state, config, resume_overrides)
    elif ranks.is_main:
        files.check_fresh()  # before anything is written
    writer = None
    if ranks.is_main:
        writer = _summary_writer(config, out, state["global_step"] if state is not None else None)
        out.mkdir(parents=True, exist_ok=True)
    t = _Trainer(config, out, state, ranks)
    if ranks.is_main:
        files.write_config(config)
        ranks.write_layout(out, config.batch_size)
    train_set, valid_set = _datasets(config, t.model)
    n_batches = _batches_per_epoch(config, train_set, ranks.world_size)
    run, stopped = t.run, False
    while run.epoch < config.epochs and not stopped:
        stopped = t.train_epoch(train_set, n_batches, writer, progress)
        if stopped and run.position < n_batches:
            # A run stopped by its limits still leaves a model file of its weights (a
            # resumed run overwrites it), so that `max_minutes` runs can be evaluated.
            t.checkpoint(export=True)
            break
        t.end_epoch(t.validate(valid_set, writer))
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
    dataset: Dataset,
    config: TrainConfig,
    device: torch.device,
    max_batches: int | None = None,
    ranks: Ranks | None = None,
) -> dict[str, float]:
    """Mean objective and position RMSE (cm) on ``dataset`` with the training belief
    (fixed seeds, so every epoch is scored on the same draws).

    With ``ranks`` of several processes, rank r scores the batches i = r mod N
    (reading no others) and the sums are all-reduced: every rank gets the result
    one process of the same ``batch_size`` would.
    """
    ranks = ranks if ranks is not None else Ranks()
    model.eval()
    size, total = config.batch_size, len(dataset)
    batches = [list(range(j, min(j + size, total))) for j in range(0, total, size)]
    numbered = list(enumerate(batches[:max_batches]))[ranks.rank :: ranks.world_size]
    loader = torch.utils.data.DataLoader(
        _Indexed(dataset),
        batch_sampler=[items for _, items in numbered],
        collate_fn=collate_trajectories,
        num_workers=0,
    )
    loss, sq, n = 0.0, 0.0, 0
    for (i, _), batch in zip(numbered, loader, strict=True):
        index = batch.pop("index")
        batch = _to(batch, device)
        initial = _initial(batch, index, config, config.seed, VALIDATION_EPOCH)
        gen = seeded_generator(device, config.seed, VALIDATION_EPOCH, i)
        stats = run_batch(model, batch, config, gen, initial=initial)
        b = batch["poses"].shape[0]
        loss += stats["loss"] * b
        sq += (stats["rmse_cm"] / 100) ** 2 * b
        n += b
    total_loss, total_sq, count = ranks.sum([loss, sq, n])
    model.train()
    frozen_to_eval(model, config.freeze)
    return {
        "loss": total_loss / max(count, 1),
        "rmse_cm": 100 * math.sqrt(total_sq / max(count, 1)),
    }
