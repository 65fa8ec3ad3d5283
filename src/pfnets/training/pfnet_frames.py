"""Per-frame training of PF-net's observation model (a stage of the staged recipe).

End-to-end training gets one pose error per trajectory step through the whole
filter; this stage scores single frames instead. Each training frame's true pose
is scored by the observation model against ``nce_near`` poses drawn around it and
``nce_far`` poses uniform over the house's map, and the loss is the softmax
cross-entropy of the true pose (the per-frame InfoNCE of the ``obs_nce`` objective,
:func:`~pfnets.training.objectives.nce_loss`, here without the filter): the
measurement model trained alone, as the differentiable particle filter of
Jonschkowski et al. (2018) does before training end to end.

Batches hold frames of one house (its map prepared once per batch). With the map
side frozen (``freeze: [map_branch]``) the fast PF-net's feature volume of every
house is computed once and cached for the whole run: a batch then only runs the
observation branch on its frames and the per-particle head. Starting weights and
frozen layers: :mod:`~pfnets.training.transfer` (``init_from``, ``freeze``); the
model file's ``extra["stages"]`` records the stages that made it.

Reproducible and resumable as the other trainers: the batch order of epoch e comes
from a generator seeded by (seed, e), the candidate poses of batch i from one
seeded by (seed, e, i); a resumed run ends with the same weights as an
uninterrupted one. Validation (after each epoch, on ``valid_frames`` frames spread
over the valid split, with fixed draws): the loss, the share of frames whose true
pose scores above every candidate (``top1``) and the share of near candidates it
scores above (``near_rank``). Run files as :mod:`~pfnets.training.frames`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
from torch import Tensor

from pfnets.atomic import atomic_torch_save, atomic_write_csv, atomic_write_text
from pfnets.config import ConfigError, to_dict, to_json
from pfnets.data.dataset import TrajectoryDataset
from pfnets.data.frames import Frames, frame_readings, load_frames
from pfnets.errors import check_count
from pfnets.evaluate import spread_indices
from pfnets.localization import FastPFNetObservation, PFNetBase, PFNetConfig, build_pfnet
from pfnets.localization.map_features import FeatureVolume
from pfnets.localization.model import CHECKPOINT_FORMAT, MapBatch, save_model
from pfnets.runtime import DEVICES, VALIDATION_EPOCH, resolve_device, seeded_generator
from pfnets.training.checkpoints import RunState, restore
from pfnets.training.frames import frame_summary, resumed_checkpoint, run_frame_epochs
from pfnets.training.objectives import nce_candidates, nce_loss
from pfnets.training.transfer import (
    check_front_end,
    check_layers,
    freeze_layers,
    frozen_to_eval,
    stage_record,
    transfer_weights,
)

__all__ = [
    "PFNET_FRAME_KIND",
    "PFNET_FRAME_RESUMABLE",
    "PFNetFrameConfig",
    "train_pfnet_frames",
    "frame_batches",
    "HouseScorer",
]

#: The ``kind`` key of this trainer's config (``pfnets train`` dispatches on it).
PFNET_FRAME_KIND = "pfnet-frames"

#: Settings that may change on resume (how long and how often, not what a batch computes).
PFNET_FRAME_RESUMABLE = ("epochs", "max_minutes", "stop_after_batches", "checkpoint_minutes")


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


class HouseScorer:
    """Scores poses of frames of one house at a time: ``scorer(h, states (M, K, 3),
    readings) -> (M, K)`` log-likelihoods, with the house maps of ``dataset`` read
    (and prepared) once per house.

    For the fast PF-net whose map branch has no trainable parameter the feature
    volume of each house is computed once (without gradient) and kept: ``cached``
    says so. Otherwise the volume (or the faithful model's local maps) is computed
    at every call, with the current weights.
    """

    def __init__(self, model: PFNetBase, dataset: TrajectoryDataset, device: torch.device) -> None:
        self.model, self.dataset, self.device = model, dataset, device
        obs = model.observation
        self.fast = isinstance(obs, FastPFNetObservation)
        self.cached = self.fast and not any(p.requires_grad for p in obs.map_branch.parameters())
        self._maps: dict[int, MapBatch] = {}
        self._volumes: dict[int, FeatureVolume] = {}

    def maps(self, h: int, m: int = 1) -> MapBatch:
        """House ``h``'s map as a batch of ``m`` (views of one map)."""
        if h not in self._maps:
            entry = self.dataset.house_map(h)
            self._maps[h] = MapBatch(
                entry["map"][None].to(self.device),
                entry["map_size"][None].to(self.device),
                entry["map_resolution"][None].to(self.device),
                entry["map_origin"][None].to(self.device),
            )
        return self._maps[h].expand(m)

    def volume(self, h: int) -> FeatureVolume:
        """House ``h``'s feature volume of the current weights (cached when frozen)."""
        if self.cached and h in self._volumes:
            return self._volumes[h]
        obs = cast(FastPFNetObservation, self.model.observation)  # self.fast: the fast kind
        maps = self.maps(h)
        with torch.set_grad_enabled(torch.is_grad_enabled() and not self.cached):
            volume = obs.feature_volume(obs.prepare_map(maps), maps.size)
        if self.cached:
            self._volumes[h] = volume
        return volume

    def __call__(self, h: int, states: Tensor, readings: dict[str, Tensor]) -> Tensor:
        m = states.shape[0]
        if not self.fast:
            return self.model.observation_model(self.maps(h, m))(states, readings)
        v = self.volume(h)
        index = torch.zeros(m, dtype=torch.long, device=states.device)
        shared = FeatureVolume(v.volume, v.centre, v.cell, v.bins, index)
        return self.model.observation(states, readings, shared)


def _loss(
    config: PFNetFrameConfig,
    scorer: HouseScorer,
    frames: Frames,
    index: np.ndarray,
    generator: torch.Generator,
) -> tuple[Tensor, Tensor]:
    """The batch's mean loss and its (M, 1 + near + far) scores, true pose first."""
    device = scorer.device
    h = int(frames.house[index[0]])
    data = frames.subset(index)
    readings = frame_readings(data, scorer.model.sensors, device)
    truth = torch.from_numpy(data["poses"]).to(device)
    candidates = nce_candidates(
        truth,
        scorer.maps(h, len(index)),
        config.nce_near,
        config.nce_far,
        config.nce_sigma_xy,
        math.radians(config.nce_sigma_theta_deg),
        generator,
    )
    scores = scorer(h, candidates, readings)
    return nce_loss(scores).mean(), scores


@torch.no_grad()
def _validate(
    config: PFNetFrameConfig, scorer: HouseScorer, frames: Frames, pick: np.ndarray
) -> dict[str, float]:
    """Loss, top1 and near_rank (see the module) on the frames ``pick``, fixed draws."""
    model = scorer.model
    was_training = model.training
    model.eval()
    losses, top1, near = [], [], []
    # Frames of one house per call: group the picked frames by house, in order.
    for i, h in enumerate(np.unique(frames.house[pick])):
        index = pick[frames.house[pick] == h]
        g = seeded_generator("cpu", config.seed, VALIDATION_EPOCH, i)
        loss, scores = _loss(config, scorer, frames, index, g)
        losses.append(float(loss) * len(index))
        top1.append((scores[:, :1] >= scores[:, 1:].max(1, keepdim=True).values).sum().item())
        near_scores = scores[:, 1 : 1 + config.nce_near]
        near.append((scores[:, :1] > near_scores).float().mean(1).sum().item())
    model.train(was_training)
    frozen_to_eval(model, config.freeze)
    n = len(pick)
    return {"loss": sum(losses) / n, "top1": sum(top1) / n, "near_rank": sum(near) / n}


def train_pfnet_frames(
    config: PFNetFrameConfig,
    out: str | Path,
    resume: bool = False,
    progress: bool = True,
    resume_overrides: tuple[str, ...] = (),
) -> dict[str, Any]:
    """Train PF-net's observation model per frame (see the module); returns a summary.

    With ``resume`` the run continues from ``out/checkpoint.pt`` (its config, changed
    only by ``resume_overrides`` of :data:`PFNET_FRAME_RESUMABLE` and by the stopping
    limits of ``config``).
    """
    out = Path(out)
    state: dict[str, Any] | None = None
    if resume:
        limits = (
            f"max_minutes={config.max_minutes}",
            f"stop_after_batches={config.stop_after_batches}",
        )
        config, state = resumed_checkpoint(
            out, PFNET_FRAME_KIND, PFNetFrameConfig, PFNET_FRAME_RESUMABLE,
            (*resume_overrides, *limits),
        )  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(config.seed)
    device = resolve_device(config.device)
    model = build_pfnet(config.model).to(device)
    if state is None:
        sources = transfer_weights(model, config.init_from)
    else:
        sources = state["sources"]
    trained = freeze_layers(model, config.freeze)
    optimizer = torch.optim.AdamW(trained, lr=config.lr, weight_decay=config.weight_decay)
    run = RunState()
    if state is not None:
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        run = restore(state)
    atomic_write_text(out / "config.json", to_json(config) + "\n")

    sensors, channels = model.sensors, model.map_channels
    train_set = load_frames(config.data, "train", sensors, config.max_houses, progress)
    train_maps = TrajectoryDataset(config.data, "train", sensors, channels, map_cache=0)
    scorer = HouseScorer(model, train_maps, device)
    valid: tuple[HouseScorer, Frames, np.ndarray] | None = None
    if config.valid_frames:
        valid_set = load_frames(config.data, "valid", sensors, config.max_houses, progress)
        valid_maps = TrajectoryDataset(config.data, "valid", sensors, channels, map_cache=0)
        pick = np.asarray(spread_indices(len(valid_set), config.valid_frames))
        valid = (HouseScorer(model, valid_maps, device), valid_set, pick)
    # frame_batches' count: each house's full batches.
    per_epoch = int((np.bincount(train_set.house) // config.batch_size).sum())
    if per_epoch == 0:
        raise ConfigError(f"batch_size={config.batch_size}: more than any house's training frames")
    if config.epoch_batches is not None:
        per_epoch = min(per_epoch, config.epoch_batches)

    def save(final_epoch: bool) -> None:
        atomic_torch_save(
            {"format": CHECKPOINT_FORMAT, "trainer": PFNET_FRAME_KIND, "config": to_dict(config),
             "sources": sources, "model": model.state_dict(),
             "optimizer": optimizer.state_dict(), **run.as_dict()},
            out / "checkpoint.pt",
        )  # fmt: skip
        atomic_write_csv(out / "log.csv", run.history)
        if final_epoch:
            atomic_write_csv(out / "epochs.csv", run.epochs)
            stages = stage_record(
                PFNET_FRAME_KIND, sources, config.freeze, epochs=run.epoch,
                global_step=run.global_step, elapsed_s=round(run.elapsed_s, 1),
            )  # fmt: skip
            save_model(out / "model.pt", model, {"stages": stages, "epochs": run.epochs})

    def epoch_batches(epoch: int) -> list[np.ndarray]:
        g = seeded_generator("cpu", config.seed, epoch)
        return frame_batches(train_set.house, config.batch_size, g)[:per_epoch]

    def batch_loss(index: np.ndarray, g: torch.Generator) -> Tensor:
        return _loss(config, scorer, train_set, index, g)[0]

    validate = None if valid is None else (lambda: _validate(config, *valid))
    model.train()
    frozen_to_eval(model, config.freeze)
    run_frame_epochs(
        config, run, optimizer, per_epoch, epoch_batches, batch_loss, validate, save,
        progress=progress,
    )  # fmt: skip
    return frame_summary(run)
