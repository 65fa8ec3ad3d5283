"""Per-frame training of the floor-plan-depth model: camera frames against LIDAR-W ranges.

Each simulated frame carries the scan a walls-only LIDAR reads from the same pose
(``lidar_w``: the floor plan's ray depths across the camera's view). The
:class:`~pfnets.localization.floorplan_depth.RayNet` learns to predict it from the
image alone, frame by frame, on shuffled frames of the training split, with the
negative log-likelihood of its predicted Laplace (or Gaussian) per ray
(:func:`~pfnets.localization.floorplan_depth.ray_nll`): many optimizer steps per
minute, each frame a supervised example, where end-to-end training of a filter
gets one pose error per trajectory step. LIDAR-W is used at training time only.

Augmentation: a frame mirrored left-right with its scan reversed is another
valid frame (the rays are symmetric about the heading), drawn with probability
1/2 per frame (``flip``); RGB frames get a random brightness and contrast
(``jitter``).

Reproducible and resumable as ``pfnets train``: the frame order of epoch e comes
from a generator seeded by (seed, e), every draw of batch i from one seeded by
(seed, e, i), so the checkpoint (weights, optimizer, position, logs; written
atomically every ``checkpoint_minutes`` and at the end of every epoch) is enough
to continue exactly: a resumed run ends with the same weights as an
uninterrupted one. Run files: ``checkpoint.pt``, ``model.pt`` (the weights after
the last epoch), ``config.json``, ``log.csv`` (training NLL), ``epochs.csv``
(validation ray errors per epoch).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml
from tqdm import tqdm

from pfnets.atomic import atomic_torch_save, atomic_write_csv, atomic_write_text
from pfnets.config import ConfigError, apply_overrides, from_dict, to_dict, to_json
from pfnets.data.frames import Frames, frame_readings, load_frames
from pfnets.errors import check_count
from pfnets.localization import FloorplanDepthConfig, FloorplanDepthPF, ray_nll
from pfnets.localization.model import CHECKPOINT_FORMAT, save_model
from pfnets.runtime import DEVICES, resolve_device, seeded_generator
from pfnets.training.checkpoints import RunState, restore

__all__ = [
    "FrameTrainConfig",
    "train_frames",
    "ray_errors",
    "config_kind",
    "FRAME_KIND",
    "FRAME_RESUMABLE",
    "frame_summary",
    "cosine_lr",
    "resumed_checkpoint",
    "run_frame_epochs",
]

#: The ``kind`` key of a per-frame training config (``pfnets train`` dispatches on it).
FRAME_KIND = "floorplan-depth"

#: Settings that may change on resume (how long and how often, not what a batch computes).
FRAME_RESUMABLE = ("epochs", "max_minutes", "stop_after_batches", "checkpoint_minutes")

#: The scan the network learns to predict.
TARGET = "lidar_w"


@dataclass(frozen=True)
class FrameTrainConfig:
    """Per-frame training settings of the floor-plan-depth model (``configs/``)."""

    #: Always ``floorplan-depth`` (how ``pfnets train`` tells this config from PF-net's).
    kind: str = FRAME_KIND
    model: FloorplanDepthConfig = field(default_factory=FloorplanDepthConfig)
    data: str = "data/small"
    epochs: int = 6
    batch_size: int = 128
    lr: float = 2e-3
    #: AdamW's decoupled weight decay.
    weight_decay: float = 1e-4
    #: The learning rate follows a cosine from ``lr`` to 0 over ``epochs``.
    cosine: bool = True
    flip: bool = True
    #: RGB: brightness and contrast drawn in [1 - jitter, 1 + jitter] per frame.
    jitter: float = 0.2
    seed: int = 0
    #: ``auto`` (CUDA when there is one), ``cpu`` or ``cuda``; the draws (frame order,
    #: mirroring, jitter) are made on the CPU either way.
    device: str = "auto"
    #: CUDA only: the network's forward pass under bfloat16 autocast.
    amp: bool = False
    #: Read only the first houses of each split (None: all).
    max_houses: int | None = None
    #: Validation frames (evenly spread over the valid split; 0: no validation).
    valid_frames: int = 4800
    log_every: int = 50
    max_minutes: float | None = None
    stop_after_batches: int | None = None
    checkpoint_minutes: float = 10.0

    def __post_init__(self) -> None:
        if self.kind != FRAME_KIND:
            raise ConfigError(f"kind: expected {FRAME_KIND!r}, got {self.kind!r}")
        for name in ("epochs", "batch_size", "log_every"):
            check_count(name, getattr(self, name))
        if not (self.lr > 0 and self.weight_decay >= 0 and 0 <= self.jitter < 1):
            raise ConfigError(
                f"lr, weight_decay, jitter: expected lr > 0, weight_decay >= 0, 0 <= jitter < 1; "
                f"got {self.lr}, {self.weight_decay}, {self.jitter}"
            )
        if self.valid_frames < 0:
            raise ConfigError(f"valid_frames: expected >= 0, got {self.valid_frames}")
        if self.device not in DEVICES:
            raise ConfigError(f"device: expected one of {list(DEVICES)}, got {self.device!r}")


def config_kind(
    config: str | Path | None, resumed: str | Path | None, overrides: Sequence[str] = ()
) -> str | None:
    """The ``kind`` of the training config ``pfnets train`` is given: a ``kind=`` override,
    else the YAML file ``config``'s top-level ``kind``, else (resuming) that of the run
    directory's ``config.json``; None when there is none (PF-net end to end)."""
    for item in overrides:
        key, _, value = item.partition("=")
        if key.strip() == "kind":
            return value.strip()
    data: Any = None
    try:
        if config is not None:
            data = yaml.safe_load(Path(config).read_text())
        elif resumed is not None:
            data = json.loads((Path(resumed) / "config.json").read_text())
    except (OSError, ValueError, yaml.YAMLError):
        return None  # the config's loader names the file and what is wrong with it
    kind = data.get("kind") if isinstance(data, dict) else None
    return kind if isinstance(kind, str) else None


def _batch(model: FloorplanDepthPF, frames: dict[str, np.ndarray]) -> tuple[torch.Tensor, ...]:
    """A batch of stored frames -> the encoded images (M, C, 56, 56) and target scans (M, n),
    on the model's device."""
    device = model.net.head.weight.device
    reading = frame_readings(frames, model.sensors, device)
    return model.encode(reading), torch.from_numpy(frames[TARGET]).to(device)


def _augment(
    config: FrameTrainConfig, image: torch.Tensor, target: torch.Tensor, g: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """Mirror half the frames (image and scan), jitter the RGB channels' brightness."""
    m, device = image.shape[0], image.device
    if config.flip:
        mirror = (torch.rand(m, generator=g) < 0.5).to(device)
        image = torch.where(mirror[:, None, None, None], image.flip(-1), image)
        target = torch.where(mirror[:, None], target.flip(-1), target)
    if config.jitter > 0 and config.model.sensor in ("rgb", "rgbd"):
        j = config.jitter
        gain = (1 + (torch.rand(m, 1, 1, 1, generator=g) * 2 - 1) * j).to(device)
        shift = ((torch.rand(m, 1, 1, 1, generator=g) * 2 - 1) * j).to(device)
        rgb = ((image[:, :3] + 1) * gain - 1 + shift).clamp(-1, 1)
        image = torch.cat([rgb, image[:, 3:]], 1)
    return image, target


@torch.no_grad()
def ray_errors(model: FloorplanDepthPF, frames: Frames, batch_size: int = 256) -> dict[str, float]:
    """The predicted rays against the LIDAR-W scans of ``frames``, in eval mode: mean NLL,
    mean and median absolute error (m), share of rays within 0.25 m and 0.5 m, and the
    mean predicted scale (m)."""
    was_training = model.training
    model.eval()
    nll, err, scale = [], [], []
    for i in range(0, len(frames), batch_size):
        image, target = _batch(model, frames.subset(np.arange(i, min(len(frames), i + batch_size))))
        mean, s = model.net(image)
        nll.append(ray_nll(mean, s, target, model.config.density).flatten())
        err.append((mean - target).abs().flatten())
        scale.append(s.flatten())
    model.train(was_training)
    e = torch.cat(err)
    return {
        "nll": float(torch.cat(nll).mean()),
        "abs_error_m": float(e.mean()),
        "median_error_m": float(e.median()),
        "within_0.25m": float((e < 0.25).float().mean()),
        "within_0.5m": float((e < 0.5).float().mean()),
        "mean_scale_m": float(torch.cat(scale).mean()),
    }


def _spread(n: int, k: int) -> np.ndarray:
    return np.unique(np.linspace(0, n - 1, min(n, k)).round().astype(int))


def cosine_lr(config: Any, epoch: int, position: int, per_epoch: int) -> float:
    """A per-frame config's learning rate at batch ``position`` of ``epoch``: ``config.lr``,
    or with ``config.cosine`` a cosine from it to 0 over ``config.epochs``."""
    if not config.cosine:
        return float(config.lr)
    progress = (epoch + position / per_epoch) / config.epochs
    return float(config.lr * 0.5 * (1 + math.cos(math.pi * min(progress, 1.0))))


def frame_summary(run: RunState) -> dict[str, Any]:
    """What the per-frame trainers return: where the run stands, its time and epochs."""
    return {"epoch": run.epoch, "position": run.position, "global_step": run.global_step,
            "elapsed_s": round(run.elapsed_s, 1), "epochs": run.epochs}  # fmt: skip


def resumed_checkpoint(
    out: Path, trainer: str, config_class: type[Any], resumable: tuple[str, ...],
    overrides: tuple[str, ...],
) -> tuple[Any, dict[str, Any]]:  # fmt: skip
    """The config (with ``overrides`` of the ``resumable`` keys) and the checkpoint of the
    per-frame run of ``trainer`` in ``out``; one-line errors for a missing or foreign
    checkpoint and for an override of another key."""
    path = out / "checkpoint.pt"
    if not path.exists():
        raise ConfigError(f"resume: no checkpoint at {path}")
    state = torch.load(path, map_location="cpu", weights_only=False)
    if state.get("format") != CHECKPOINT_FORMAT or state.get("trainer") != trainer:
        raise ConfigError(f"{path}: not a checkpoint of a per-frame ({trainer}) run")
    bad = [o for o in overrides if o.split("=", 1)[0].strip() not in resumable]
    if bad:
        raise ConfigError(f"resume: {bad} cannot change in a resumed run; only {resumable}")
    config = apply_overrides(from_dict(config_class, state["config"]), overrides)
    return config, state


def run_frame_epochs(
    config: Any,
    run: RunState,
    optimizer: torch.optim.Optimizer,
    per_epoch: int,
    epoch_batches: Callable[[int], Sequence[np.ndarray]],
    batch_loss: Callable[[np.ndarray, torch.Generator], torch.Tensor],
    validate: Callable[[], dict[str, float]] | None,
    save: Callable[[bool], None],
    loss_name: str = "loss",
    progress: bool = True,
) -> None:
    """The loop both per-frame trainers share: from ``run`` to ``config.epochs``.

    Batch i of epoch e is ``epoch_batches(e)[i]`` (frame indices); its loss is
    ``batch_loss(index, g)`` with ``g`` seeded by (seed, e, i), so a resumed run draws
    what an uninterrupted one does; the learning rate is :func:`cosine_lr`'s. The
    mean loss is logged (as ``loss_name``) every ``log_every`` batches; each epoch ends
    with ``validate()`` (its figures as ``valid_*``) and ``save(True)`` (checkpoint and
    model file); ``save(False)`` (checkpoint only) every ``checkpoint_minutes`` and
    after the last epoch; a stop within an epoch (``max_minutes``,
    ``stop_after_batches``) ends with ``save(True)``, so that a stopped run leaves a
    model file of its weights (a resumed run overwrites it).
    """
    start = time.monotonic() - run.elapsed_s
    last_save = time.monotonic()
    batches_run, stopped = 0, False

    def checkpoint(final_epoch: bool) -> None:
        nonlocal last_save
        run.elapsed_s = time.monotonic() - start
        save(final_epoch)
        last_save = time.monotonic()

    while run.epoch < config.epochs and not stopped:
        order = epoch_batches(run.epoch)
        desc = f"epoch {run.epoch}"
        bar = tqdm(total=per_epoch, initial=run.position, disable=not progress, desc=desc)
        running, count = 0.0, 0
        while run.position < per_epoch:
            g = seeded_generator("cpu", config.seed, run.epoch, run.position)
            for group in optimizer.param_groups:
                group["lr"] = cosine_lr(config, run.epoch, run.position, per_epoch)
            loss = batch_loss(order[run.position], g)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            run.position, run.global_step = run.position + 1, run.global_step + 1
            batches_run += 1
            running, count = running + float(loss.detach()), count + 1
            bar.update(1)
            elapsed = time.monotonic() - start
            if run.position % config.log_every == 0:
                run.history.append(
                    {"epoch": run.epoch, "batch": run.position, "global_step": run.global_step,
                     loss_name: round(running / count, 5), "elapsed_s": round(elapsed, 1)}
                )  # fmt: skip
                bar.set_postfix({loss_name: f"{running / count:.3f}"})
                running, count = 0.0, 0
            stopped = (config.max_minutes is not None and elapsed >= 60 * config.max_minutes) or (
                config.stop_after_batches is not None and batches_run >= config.stop_after_batches
            )
            if stopped:
                break
            if time.monotonic() - last_save >= 60 * config.checkpoint_minutes:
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


def train_frames(
    config: FrameTrainConfig,
    out: str | Path,
    resume: bool = False,
    progress: bool = True,
    resume_overrides: tuple[str, ...] = (),
) -> dict[str, Any]:
    """Train a floor-plan-depth model per frame (see the module); returns a summary.

    With ``resume`` the run continues from ``out/checkpoint.pt`` (its config, changed
    only by ``resume_overrides`` of :data:`FRAME_RESUMABLE` and by the stopping limits
    of ``config``).
    """
    out = Path(out)
    state: dict[str, Any] | None = None
    if resume:
        limits = (
            f"max_minutes={config.max_minutes}",
            f"stop_after_batches={config.stop_after_batches}",
        )
        config, state = resumed_checkpoint(
            out, FRAME_KIND, FrameTrainConfig, FRAME_RESUMABLE, (*resume_overrides, *limits)
        )
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(config.seed)
    device = resolve_device(config.device)
    if config.amp and device.type != "cuda":
        raise ConfigError(f"amp: bf16 autocast is for CUDA, the run is on {device}")
    model = FloorplanDepthPF(config.model).to(device)
    optimizer = torch.optim.AdamW(
        model.parameters(), lr=config.lr, weight_decay=config.weight_decay
    )
    run = RunState()
    if state is not None:
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        run = restore(state)
    atomic_write_text(out / "config.json", to_json(config) + "\n")

    sensors = (*config.model.sensors, TARGET)
    train_set = load_frames(config.data, "train", sensors, config.max_houses, progress)
    valid_set = None
    if config.valid_frames:
        valid_all = load_frames(config.data, "valid", sensors, config.max_houses, progress)
        pick = _spread(len(valid_all), config.valid_frames)
        valid_set = Frames(valid_all.subset(pick), valid_all.house[pick])
    per_epoch = len(train_set) // config.batch_size
    if per_epoch == 0:
        raise ConfigError(
            f"batch_size={config.batch_size}: more than the {len(train_set)} training frames"
        )

    def save(final_epoch: bool) -> None:
        atomic_torch_save(
            {"format": CHECKPOINT_FORMAT, "trainer": FRAME_KIND, "config": to_dict(config),
             "model": model.state_dict(), "optimizer": optimizer.state_dict(), **run.as_dict()},
            out / "checkpoint.pt",
        )  # fmt: skip
        atomic_write_csv(out / "log.csv", run.history)
        if final_epoch:
            atomic_write_csv(out / "epochs.csv", run.epochs)
            extra = {"epochs": run.epochs, "global_step": run.global_step}
            save_model(out / "model.pt", model, extra)

    def epoch_batches(epoch: int) -> list[np.ndarray]:
        g = seeded_generator("cpu", config.seed, epoch)
        order = np.asarray(torch.randperm(len(train_set), generator=g))
        size = config.batch_size
        return [np.sort(order[i * size : (i + 1) * size]) for i in range(per_epoch)]

    def batch_loss(index: np.ndarray, g: torch.Generator) -> torch.Tensor:
        image, target = _batch(model, train_set.subset(index))
        image, target = _augment(config, image, target, g)
        with torch.autocast(device.type, torch.bfloat16, enabled=config.amp):
            mean, scale = model.net(image)
        return ray_nll(mean.float(), scale.float(), target, config.model.density).mean()

    validate = None if valid_set is None else (lambda: ray_errors(model, valid_set))
    model.train()
    run_frame_epochs(
        config, run, optimizer, per_epoch, epoch_batches, batch_loss, validate, save,
        loss_name="nll", progress=progress,
    )  # fmt: skip
    return frame_summary(run)
