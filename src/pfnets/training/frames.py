"""Per-frame training of an observation model: one trainer, the loss a parameter.

End-to-end training (:mod:`~pfnets.training.loop`) gets one pose error per
trajectory step through the whole filter; a per-frame trainer scores single frames
instead, many optimizer steps per minute, each frame a supervised example (the
measurement model trained alone, as the differentiable particle filter of
Jonschkowski et al. (2018) does before training end to end). :func:`train_frames`
runs either config, each with its loss (a :class:`FrameObjective`):

- ``kind: floorplan-depth`` (:class:`FrameTrainConfig`, :class:`RayObjective`): the
  floor-plan-depth model's
  :class:`~pfnets.localization.ray_net.RayNet` learns the scan a walls-only
  LIDAR reads from the frame's pose (``lidar_w``, used at training time only) from
  the image alone, with the negative log-likelihood of its predicted Laplace (or
  Gaussian) per ray (:func:`~pfnets.localization.ray_nll`), on shuffled frames of
  the training split. Augmentation: a frame mirrored left-right with its scan
  reversed is another valid frame (the rays are symmetric about the heading), drawn
  with probability 1/2 per frame (``flip``); RGB frames get a random brightness and
  contrast (``jitter``). Validation: the ray errors (:func:`ray_errors`).
- ``kind: pfnet-frames`` (:class:`PFNetFrameConfig`, :class:`NCEObjective`, a stage
  of the staged recipe): each frame's true pose is scored by PF-net's observation
  model against ``nce_near`` poses drawn around it and ``nce_far`` poses uniform
  over the house's map, and the loss is the softmax cross-entropy of the true pose
  (the per-frame InfoNCE of the ``obs_nce`` objective,
  :func:`~pfnets.training.objectives.nce_loss`, here without the filter). Batches
  hold frames of one house (:func:`frame_batches`); with the map side frozen
  (``freeze: [map_branch]``) the fast PF-net's feature volume of every house is
  computed once and cached for the whole run
  (:class:`~pfnets.training.scoring.HouseScorer`). Starting
  weights and frozen layers: :mod:`~pfnets.training.transfer` (``init_from``,
  ``freeze``); the model file's ``extra["stages"]`` records the stages that made
  it. Validation (fixed draws, on ``valid_frames`` frames spread over the valid
  split): the loss, the share of frames whose true pose scores above every
  candidate (``top1``) and the share of near candidates it scores above
  (``near_rank``). The log fine-tuning (:mod:`~pfnets.robot.log_finetune`) is this
  loss on a log's frames.

Reproducible and resumable as ``pfnets train``: the loop is
:func:`~pfnets.training.engine.run_epochs` (the batch order of epoch e from a
generator seeded by (seed, e), every draw of batch i from one seeded by (seed, e,
i)), so the checkpoint (weights, optimizer, position, logs; written atomically
every ``checkpoint_minutes`` and at the end of every epoch) is enough to continue
exactly: a resumed run ends with the same weights as an uninterrupted one. Run
files: ``checkpoint.pt``, ``model.pt`` (the weights after the last epoch),
``config.json``, ``log.csv`` (the training loss), ``epochs.csv`` (validation per
epoch).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from torch import Tensor, nn

from pfnets.atomic import atomic_torch_save, atomic_write_csv, atomic_write_text
from pfnets.config import ConfigError, apply_overrides, from_dict, to_dict, to_json
from pfnets.data import spread_indices
from pfnets.data.dataset import TrajectoryDataset
from pfnets.data.frames import Frames, frame_readings, load_frames
from pfnets.errors import check_count
from pfnets.localization import (
    FloorplanDepthConfig,
    FloorplanDepthPF,
    LocalizationModel,
    PFNetConfig,
    build_pfnet,
    ray_nll,
    save_model,
)
from pfnets.localization.model import CHECKPOINT_FORMAT
from pfnets.runtime import DEVICES, VALIDATION_EPOCH, resolve_device, seeded_generator
from pfnets.training.checkpoints import RunFiles, RunState, restore
from pfnets.training.engine import EpochPlan, run_epochs
from pfnets.training.objectives import nce_top1
from pfnets.training.scoring import Candidates, HouseScorer, dataset_maps, nce_frame_loss
from pfnets.training.trainers import register_trainer
from pfnets.training.transfer import (
    check_front_end,
    check_layers,
    freeze_layers,
    frozen_to_eval,
    stage_record,
    transfer_weights,
)

__all__ = [
    "FRAME_KIND",
    "FRAME_RESUMABLE",
    "PFNET_FRAME_KIND",
    "FrameObjective",
    "FrameTrainConfig",
    "NCEObjective",
    "PFNetFrameConfig",
    "RayObjective",
    "frame_batches",
    "ray_errors",
    "train_frames",
]

#: The ``kind`` of the floor-plan-depth model's per-frame config.
FRAME_KIND = "floorplan-depth"

#: The ``kind`` of PF-net's per-frame config.
PFNET_FRAME_KIND = "pfnet-frames"

#: Settings that may change on resume (how long and how often, not what a batch computes).
FRAME_RESUMABLE = ("epochs", "max_minutes", "stop_after_batches", "checkpoint_minutes")

#: The scan the floor-plan-depth network learns to predict.
TARGET = "lidar_w"


@dataclass(frozen=True)
class FrameTrainConfig:
    """Per-frame training settings of the floor-plan-depth model (``configs/``)."""

    #: Always ``floorplan-depth`` (how ``pfnets train`` tells this config from the others).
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


def _fast_lidar_w() -> PFNetConfig:
    return PFNetConfig(
        sensor="lidar_w", map_features="global", orientation_bins=16, observation_width=0.25
    )


@dataclass(frozen=True)
class PFNetFrameConfig:
    """Per-frame training settings of PF-net's observation model (``configs/``)."""

    #: Always ``pfnet-frames`` (how ``pfnets train`` tells this config from the others).
    kind: str = PFNET_FRAME_KIND
    model: PFNetConfig = field(default_factory=_fast_lidar_w)
    #: Model files or shipped names whose matching weights start the run, in order.
    init_from: tuple[str, ...] = ()
    #: Layers kept fixed (:data:`~pfnets.training.transfer.LAYERS`).
    freeze: tuple[str, ...] = ()
    data: str = "data/small"
    epochs: int = 1
    #: Frames per batch, all of one house.
    batch_size: int = 32
    lr: float = 3e-4
    weight_decay: float = 0.0
    #: The learning rate follows a cosine from ``lr`` to 0 over ``epochs``.
    cosine: bool = True
    nce_near: int = 32
    nce_far: int = 32
    nce_sigma_xy: float = 0.5
    nce_sigma_theta_deg: float = 30.0
    seed: int = 0
    device: str = "auto"
    #: Read only the first houses of each split (None: all).
    max_houses: int | None = None
    #: Batches per epoch (None: every full batch of every house). Fewer: the first ones of
    #: each epoch's shuffled order, so a short stage still sees all houses, and the cosine
    #: runs over the batches actually trained.
    epoch_batches: int | None = None
    #: Validation frames (spread over the valid split; 0: no validation).
    valid_frames: int = 2000
    log_every: int = 50
    max_minutes: float | None = None
    stop_after_batches: int | None = None
    checkpoint_minutes: float = 10.0

    def __post_init__(self) -> None:
        if self.kind != PFNET_FRAME_KIND:
            raise ConfigError(f"kind: expected {PFNET_FRAME_KIND!r}, got {self.kind!r}")
        if self.epoch_batches is not None:
            check_count("epoch_batches", self.epoch_batches)
        for name in ("epochs", "batch_size", "log_every", "nce_near"):
            check_count(name, getattr(self, name))
        if self.nce_far < 0 or self.valid_frames < 0:
            raise ConfigError(
                f"nce_far, valid_frames: expected >= 0, got {self.nce_far}, {self.valid_frames}"
            )
        if not (self.lr > 0 and self.weight_decay >= 0):
            raise ConfigError(
                f"lr, weight_decay: expected lr > 0 and weight_decay >= 0, got {self.lr}, "
                f"{self.weight_decay}"
            )
        if self.device not in DEVICES:
            raise ConfigError(f"device: expected one of {list(DEVICES)}, got {self.device!r}")
        check_layers(self.freeze)
        check_front_end(self.model.front_end, self.freeze)


#: A per-frame config (:func:`train_frames` runs either).
FrameConfig = FrameTrainConfig | PFNetFrameConfig


class FrameObjective(Protocol):
    """What :func:`train_frames` trains with: a model, its frames, its loss, its records.

    Built as ``cls(config, device, checkpoint)`` (the checkpoint None for a new run) after
    ``torch.manual_seed(config.seed)``: it makes the model (on ``device``) and chooses
    the parameters to train; the trainer then restores a resumed run's weights and reads
    the frames (:meth:`load`).
    """

    @property
    def loss_name(self) -> str:
        """The training log's name of the loss."""
        ...

    @property
    def model(self) -> LocalizationModel:
        """The model trained."""
        ...

    @property
    def trained(self) -> list[nn.Parameter]:
        """The parameters the optimizer trains."""
        ...

    @property
    def validate(self) -> Callable[[], dict[str, float]] | None:
        """The end-of-epoch validation, set by :meth:`load` (None: none)."""
        ...

    def load(self, progress: bool) -> int:
        """Read the frames; returns the batches per epoch."""
        ...

    def batches(self, epoch: int) -> Sequence[np.ndarray]:
        """Epoch ``epoch``'s batches of frame indices, in order."""
        ...

    def loss(self, index: np.ndarray, generator: torch.Generator) -> Tensor:
        """The mean loss of the frames ``index``, every draw from ``generator``."""
        ...

    def train_mode(self) -> None:
        """Put the model in training mode (frozen layers aside)."""
        ...

    def record(self) -> dict[str, Any]:
        """The checkpoint's entries beyond the weights, optimizer, config and position."""
        ...

    def file_extra(self, run: RunState) -> dict[str, Any]:
        """The model file's ``extra`` after ``run``."""
        ...


@register_trainer(FrameTrainConfig, PFNetFrameConfig)
def train_frames(
    config: FrameConfig,
    out: str | Path,
    resume: bool = False,
    progress: bool = True,
    resume_overrides: tuple[str, ...] = (),
) -> dict[str, Any]:
    """Train an observation model per frame with its config's loss (see the module);
    returns where the run stands, its time and its epochs.

    With ``resume`` the run continues from ``out/checkpoint.pt`` (its config, changed
    only by ``resume_overrides`` of :data:`FRAME_RESUMABLE` and by the stopping limits
    of ``config``).
    """
    out = Path(out)
    state: dict[str, Any] | None = None
    if resume:
        config, state = _resumed(out, config, resume_overrides)
    else:
        RunFiles(out).check_fresh()  # before anything is written
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(config.seed)
    device = resolve_device(config.device)
    objective: FrameObjective
    if isinstance(config, FrameTrainConfig):
        objective = RayObjective(config, device, state)
    else:
        objective = NCEObjective(config, device, state)
    model = objective.model
    optimizer = torch.optim.AdamW(objective.trained, lr=config.lr, weight_decay=config.weight_decay)
    run = RunState()
    if state is not None:
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        run = restore(state)
    atomic_write_text(out / "config.json", to_json(config) + "\n")
    per_epoch = objective.load(progress)

    def save(final_epoch: bool) -> None:
        atomic_torch_save(
            {"format": CHECKPOINT_FORMAT, "trainer": config.kind, "config": to_dict(config),
             **objective.record(), "model": model.state_dict(),
             "optimizer": optimizer.state_dict(), **run.as_dict()},
            out / "checkpoint.pt",
        )  # fmt: skip
        atomic_write_csv(out / "log.csv", run.history)
        if final_epoch:
            atomic_write_csv(out / "epochs.csv", run.epochs)
            save_model(out / "model.pt", model, objective.file_extra(run))

    objective.train_mode()
    run_epochs(
        EpochPlan.of(config), run, optimizer, per_epoch, objective.batches, objective.loss,
        objective.validate, save, loss_name=objective.loss_name, progress=progress,
    )  # fmt: skip
    return {"epoch": run.epoch, "position": run.position, "global_step": run.global_step,
            "elapsed_s": round(run.elapsed_s, 1), "epochs": run.epochs}  # fmt: skip


def _resumed(
    out: Path, config: FrameConfig, overrides: tuple[str, ...]
) -> tuple[FrameConfig, dict[str, Any]]:
    """The config of the per-frame run in ``out`` (with ``overrides`` of
    :data:`FRAME_RESUMABLE` and ``config``'s stopping limits) and its checkpoint;
    one-line errors for a missing or foreign checkpoint and an override of another key."""
    files = RunFiles(out)
    state = files.read_checkpoint()  # missing, unreadable or foreign: one line
    if state.get("trainer") != config.kind:
        raise ConfigError(
            f"{files.checkpoint}: not a checkpoint of a per-frame ({config.kind}) run"
        )
    bad = [o for o in overrides if o.split("=", 1)[0].strip() not in FRAME_RESUMABLE]
    if bad:
        raise ConfigError(f"resume: {bad} cannot change in a resumed run; only {FRAME_RESUMABLE}")
    limits = (
        f"max_minutes={config.max_minutes}",
        f"stop_after_batches={config.stop_after_batches}",
    )
    saved = from_dict(type(config), state["config"])
    return apply_overrides(saved, (*overrides, *limits)), state


# The floor-plan-depth model: ray NLL.


def _batch(model: FloorplanDepthPF, frames: dict[str, np.ndarray]) -> tuple[Tensor, ...]:
    """A batch of stored frames -> the encoded images (M, C, 56, 56) and target scans (M, n),
    on the model's device."""
    device = model.net.head.weight.device
    reading = frame_readings(frames, model.sensors, device)
    return model.encode(reading), torch.from_numpy(frames[TARGET]).to(device)


def _augment(
    config: FrameTrainConfig, image: Tensor, target: Tensor, g: torch.Generator
) -> tuple[Tensor, Tensor]:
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


class RayObjective:
    """The floor-plan-depth model's loss (:class:`FrameObjective`): the ray NLL of the
    LIDAR-W scan predicted from a camera frame, on shuffled frames of any house."""

    loss_name = "nll"

    def __init__(
        self, config: FrameTrainConfig, device: torch.device, state: dict[str, Any] | None
    ) -> None:
        if config.amp and device.type != "cuda":
            raise ConfigError(f"amp: bf16 autocast is for CUDA, the run is on {device}")
        self.config, self.device = config, device
        self.model = FloorplanDepthPF(config.model).to(device)
        self.trained = list(self.model.parameters())
        self.validate: Callable[[], dict[str, float]] | None = None

    def load(self, progress: bool) -> int:
        """Read the training frames and the validation frames (spread over the split)."""
        c = self.config
        sensors = (*c.model.sensors, TARGET)
        self.frames = load_frames(c.data, "train", sensors, c.max_houses, progress)
        if c.valid_frames:
            valid = load_frames(c.data, "valid", sensors, c.max_houses, progress)
            pick = _spread(len(valid), c.valid_frames)
            valid_set = Frames(valid.subset(pick), valid.house[pick])
            self.validate = lambda: ray_errors(self.model, valid_set)
        self.per_epoch = len(self.frames) // c.batch_size
        if self.per_epoch == 0:
            raise ConfigError(
                f"batch_size={c.batch_size}: more than the {len(self.frames)} training frames"
            )
        return self.per_epoch

    def batches(self, epoch: int) -> list[np.ndarray]:
        """The training frames in a seeded order, cut into batches (the rest dropped)."""
        g = seeded_generator("cpu", self.config.seed, epoch)
        order = np.asarray(torch.randperm(len(self.frames), generator=g))
        size = self.config.batch_size
        return [np.sort(order[i * size : (i + 1) * size]) for i in range(self.per_epoch)]

    def loss(self, index: np.ndarray, generator: torch.Generator) -> Tensor:
        """The mean ray NLL of the (augmented) frames ``index``."""
        image, target = _batch(self.model, self.frames.subset(index))
        image, target = _augment(self.config, image, target, generator)
        with torch.autocast(self.device.type, torch.bfloat16, enabled=self.config.amp):
            mean, scale = self.model.net(image)
        return ray_nll(mean.float(), scale.float(), target, self.config.model.density).mean()

    def train_mode(self) -> None:
        """The whole network trains."""
        self.model.train()

    def record(self) -> dict[str, Any]:
        """Nothing beyond the common entries."""
        return {}

    def file_extra(self, run: RunState) -> dict[str, Any]:
        """The epochs' validation rows and the optimizer steps."""
        return {"epochs": run.epochs, "global_step": run.global_step}


# PF-net's observation model: the true pose against candidate poses (NCE).


def frame_batches(
    house: np.ndarray, batch_size: int, generator: torch.Generator
) -> list[np.ndarray]:
    """One epoch's batches of frame indices: each house's frames (``house`` (N,), the
    house of each frame) shuffled and cut into batches of ``batch_size`` (a house's
    last short batch dropped), the batches shuffled; all draws from ``generator``."""
    batches: list[np.ndarray] = []
    for h in np.unique(house):
        frames = np.flatnonzero(house == h)
        frames = frames[np.asarray(torch.randperm(len(frames), generator=generator))]
        batches.extend(
            np.sort(frames[i : i + batch_size])
            for i in range(0, len(frames) - batch_size + 1, batch_size)
        )
    order = torch.randperm(len(batches), generator=generator).tolist()
    return [batches[i] for i in order]


class NCEObjective:
    """PF-net's observation loss (:class:`FrameObjective`): each frame's true pose against
    its candidate poses, batches of one house."""

    loss_name = "loss"

    def __init__(
        self, config: PFNetFrameConfig, device: torch.device, state: dict[str, Any] | None
    ) -> None:
        self.config, self.device = config, device
        self.model = build_pfnet(config.model).to(device)
        # A new run starts from init_from (a resumed one's own weights replace them).
        if state is None:
            self.sources = transfer_weights(self.model, config.init_from)
        else:
            self.sources = state["sources"]
        self.trained = freeze_layers(self.model, config.freeze)
        sigma_theta = math.radians(config.nce_sigma_theta_deg)
        self.candidates = Candidates(
            config.nce_near, config.nce_far, config.nce_sigma_xy, sigma_theta
        )
        self.validate: Callable[[], dict[str, float]] | None = None

    def load(self, progress: bool) -> int:
        """Read the training frames, the validation frames and the houses' maps."""
        c, model = self.config, self.model
        sensors, channels = model.sensors, model.map_channels
        self.frames = load_frames(c.data, "train", sensors, c.max_houses, progress)
        train_maps = TrajectoryDataset(c.data, "train", sensors, channels, map_cache=0)
        self.scorer = HouseScorer(model, dataset_maps(train_maps, self.device), self.device)
        if c.valid_frames:
            valid = load_frames(c.data, "valid", sensors, c.max_houses, progress)
            valid_maps = TrajectoryDataset(c.data, "valid", sensors, channels, map_cache=0)
            pick = np.asarray(spread_indices(len(valid), c.valid_frames))
            scorer = HouseScorer(model, dataset_maps(valid_maps, self.device), self.device)
            self.validate = lambda: self._validate(scorer, valid, pick)
        # frame_batches' count: each house's full batches.
        per_epoch = int((np.bincount(self.frames.house) // c.batch_size).sum())
        if per_epoch == 0:
            raise ConfigError(f"batch_size={c.batch_size}: more than any house's training frames")
        self.per_epoch = per_epoch if c.epoch_batches is None else min(per_epoch, c.epoch_batches)
        return self.per_epoch

    def batches(self, epoch: int) -> list[np.ndarray]:
        """The first ``per_epoch`` of the epoch's :func:`frame_batches`."""
        g = seeded_generator("cpu", self.config.seed, epoch)
        return frame_batches(self.frames.house, self.config.batch_size, g)[: self.per_epoch]

    def loss(self, index: np.ndarray, generator: torch.Generator) -> Tensor:
        """The mean NCE loss of the frames ``index``."""
        return nce_frame_loss(self.scorer, self.frames, index, self.candidates, generator)[0]

    @torch.no_grad()
    def _validate(self, scorer: HouseScorer, frames: Frames, pick: np.ndarray) -> dict[str, float]:
        """Loss, top1 and near_rank (see the module) on the frames ``pick``, fixed draws."""
        c, model = self.config, self.model
        was_training = model.training
        model.eval()
        losses, top1, near = [], [], []
        # Frames of one house per call: group the picked frames by house, in order.
        for i, h in enumerate(np.unique(frames.house[pick])):
            index = pick[frames.house[pick] == h]
            g = seeded_generator("cpu", c.seed, VALIDATION_EPOCH, i)
            loss, scores = nce_frame_loss(scorer, frames, index, self.candidates, g)
            losses.append(float(loss) * len(index))
            top1.append(nce_top1(scores).sum().item())
            near_scores = scores[:, 1 : 1 + c.nce_near]
            near.append((scores[:, :1] > near_scores).float().mean(1).sum().item())
        model.train(was_training)
        frozen_to_eval(model, c.freeze)
        n = len(pick)
        return {"loss": sum(losses) / n, "top1": sum(top1) / n, "near_rank": sum(near) / n}

    def train_mode(self) -> None:
        """The model trains, its frozen layers in eval mode."""
        self.model.train()
        frozen_to_eval(self.model, self.config.freeze)

    def record(self) -> dict[str, Any]:
        """The starting weights' records (the model file's stages are rebuilt from them)."""
        return {"sources": self.sources}

    def file_extra(self, run: RunState) -> dict[str, Any]:
        """The stages that made the model (its sources', then this one) and the epochs."""
        stages = stage_record(
            PFNET_FRAME_KIND, self.sources, self.config.freeze, epochs=run.epoch,
            global_step=run.global_step, elapsed_s=round(run.elapsed_s, 1),
        )  # fmt: skip
        return {"stages": stages, "epochs": run.epochs}
