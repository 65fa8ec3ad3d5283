"""Fine-tune a simulation-trained LIDAR PF-net on the first part of a real log.

A LIDAR PF-net trained in simulated houses reads a real building's scans through a
gap: real scans see people, glass and clutter, the map is a SLAM result with its own
wall thickness and noise. :func:`finetune_on_log` closes it with the per-frame
training of the staged recipe (:mod:`~pfnets.training.frames`) on one log:
each scan of the **training part** (the first ``train_share`` of the log's scans) is
scored at its corrected pose against ``near`` poses drawn around it and ``far``
poses uniform over the map, and the observation model learns to put the true pose
first (softmax cross-entropy, :func:`~pfnets.training.objectives.nce_loss`).

The scans after the training part are never trained on: ``pfnets localize
--score-from S`` scores only from scan ``S`` on, and :func:`finetune_on_log` records
``S`` in the model file (``extra["finetune"]["score_from"]``). The map is the one
``localize`` uses (built from the log's even scans, as every real-log figure here).

The map branch stays frozen (its feature volume of the whole map is computed once,
5-8 s for the shipped maps): the observation branch, the joint layer and the dense
output are trained. The training runs at ``observation_scale`` 1 (the logits the
model was trained with in simulation); the filter's factor is then chosen on the
training part (:func:`choose_scale`), as the shipped models' factor is chosen on a
valid split.

Units: metres, radians.
"""

from __future__ import annotations

import math
import tempfile
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pfnets.atomic import atomic_write_text
from pfnets.data.frames import Frames
from pfnets.errors import ConfigError, check_count
from pfnets.geometry import wrap_angle
from pfnets.io.carmen import CarmenLog
from pfnets.io.rosmap import OccupancyMap
from pfnets.localization import (
    FastPFNetObservation,
    MapBatch,
    PFNetBase,
    build_pfnet,
    open_model,
    reads_one_scan,
    save_model,
)
from pfnets.robot.log_localization import (
    LocalizeConfig,
    finetuned_scans,
    learned_views,
    localize_log,
    model_scans,
    scan_ranges,
)
from pfnets.robot.log_teacher import TeacherConfig, teach
from pfnets.training.checkpoints import RunState
from pfnets.training.engine import EpochPlan, run_epochs
from pfnets.training.objectives import nce_top1
from pfnets.training.scoring import Candidates, HouseScorer, nce_frame_loss
from pfnets.training.transfer import freeze_layers, frozen_to_eval
from pfnets.world.house_maps import MapConfig

__all__ = [
    "FinetuneConfig",
    "SCALES",
    "finetune_log",
    "finetune_on_log",
    "finetuned_scans",
    "training_scans",
    "with_scale",
    "write_card",
]


@dataclass(frozen=True)
class FinetuneConfig:
    """How :func:`finetune_on_log` trains.

    Attributes:
        train_share: the first share of the log's scans trained on (the rest is the
            scored part).
        steps: optimizer steps.
        batch_size: scans per step.
        lr: AdamW's learning rate (cosine to 0 over ``steps``).
        near, far: candidate poses per scan around the true pose and uniform over the map.
        sigma_xy, sigma_theta_deg: the near candidates' spread (m, degrees).
        fine_share: the share of the near candidates drawn at a quarter of that spread
            (the filter's accuracy is decided among poses a few centimetres apart).
        seed: seeds the batches and the candidates.
    """

    train_share: float = 0.3
    steps: int = 400
    batch_size: int = 16
    lr: float = 1e-4
    near: int = 32
    far: int = 16
    sigma_xy: float = 0.5
    sigma_theta_deg: float = 20.0
    fine_share: float = 0.5
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0 < self.train_share < 1:
            raise ConfigError(f"train_share: expected a share in (0, 1), got {self.train_share}")
        for name in ("steps", "batch_size", "near"):
            check_count(name, getattr(self, name))
        if self.far < 0 or not (self.lr > 0 and self.sigma_xy > 0 and self.sigma_theta_deg > 0):
            raise ConfigError(
                f"far, lr, sigma_xy, sigma_theta_deg: expected >= 0, > 0, > 0, > 0, got "
                f"{self.far}, {self.lr}, {self.sigma_xy}, {self.sigma_theta_deg}"
            )
        if not 0 <= self.fine_share <= 1:
            raise ConfigError(f"fine_share: expected a share in [0, 1], got {self.fine_share}")


def training_scans(n: int, train_share: float) -> int:
    """The number of leading scans of an ``n``-scan log that are trained on (>= 1, < n)."""
    return min(n - 1, max(1, int(round(n * train_share))))


def finetune_on_log(
    model: PFNetBase,
    ranges: np.ndarray,
    poses: np.ndarray,
    grid: OccupancyMap,
    config: FinetuneConfig = FinetuneConfig(),  # noqa: B008 (immutable)
    offsets_deg: tuple[float, ...] = (0.0,),
    progress: bool = True,
    keep: np.ndarray | None = None,
) -> tuple[PFNetBase, dict[str, Any]]:
    """Fine-tune a fast LIDAR PF-net on the first ``config.train_share`` of a log.

    Args:
        model: a fast PF-net reading ``lidar`` or ``lidar_w`` (left unchanged: a trained
            copy is returned).
        ranges: (N, S * b) float32 the log's scans as S views of the model's b beams
            (:func:`~pfnets.localization.sectors.sector_scans`), metres.
        poses: (N, 3) the scans' corrected poses (or a teacher's: only those of the
            trained scans are read).
        grid: the map at the model's resolution.
        offsets_deg: the S views' heading offsets: each (scan, view) pair is one training
            frame, at the scan's pose turned by the view's offset
            (:class:`~pfnets.localization.sectors.SectorView`).
        keep: (N,) bool, the scans that may be trained on (None: all of the first part).

    The per-frame NCE loss of the staged recipe
    (:func:`~pfnets.training.scoring.nce_frame_loss`) in the epoch engine
    (:func:`~pfnets.training.engine.run_epochs`): one epoch of ``config.steps`` batches
    of frames drawn (with replacement when there are fewer frames than a batch) from one
    generator seeded by ``config.seed``, the candidates from one torch generator of that
    seed (a run is never resumed), the learning rate a cosine to 0.

    Returns (the trained model, at ``observation_scale`` 1; a summary: the config, the
    training scans, the loss and top-1 share of the first and last 10 % of the steps,
    seconds).
    """
    _check_log_frames(model, ranges, poses, offsets_deg)
    train = training_scans(len(ranges), config.train_share)
    tuned = with_scale(model, 1.0)
    frozen = ("map_branch",)
    optimizer = torch.optim.AdamW(freeze_layers(tuned, frozen), lr=config.lr, weight_decay=0.0)
    tuned.train()
    frozen_to_eval(tuned, frozen)
    used = np.arange(train) if keep is None else np.flatnonzero(np.asarray(keep)[:train])
    if not len(used) or not np.isfinite(poses[used]).all():
        raise ConfigError(f"poses: the {len(used)} scans trained on need finite poses")
    frames = _log_frames(ranges[used], poses[used], offsets_deg, tuned.sensors[0])
    maps = MapBatch.from_grid(grid.walls, grid.resolution, grid.origin)
    start = time.perf_counter()
    scorer = HouseScorer(tuned, lambda _house: maps, torch.device("cpu"))
    fine = int(round(config.near * config.fine_share))
    sigma_theta = math.radians(config.sigma_theta_deg)
    candidates = Candidates(config.near, config.far, config.sigma_xy, sigma_theta, fine)
    rng = np.random.default_rng(config.seed)
    n, size = len(frames), config.batch_size
    picks = [rng.choice(n, size, replace=n < size) for _ in range(config.steps)]
    g = torch.Generator().manual_seed(config.seed)
    losses, top1 = [], []

    def batch_loss(index: np.ndarray, generator: torch.Generator) -> torch.Tensor:
        loss, scores = nce_frame_loss(scorer, frames, index, candidates, generator)
        losses.append(float(loss.detach()))
        top1.append(float(nce_top1(scores).float().mean()))
        return loss

    plan = EpochPlan(epochs=1, lr=config.lr, seed=config.seed, log_every=config.steps)
    run_epochs(
        plan, RunState(), optimizer, config.steps, lambda _epoch: picks, batch_loss, None,
        lambda _final: None, progress=progress, generator=lambda _epoch, _batch: g,
    )  # fmt: skip
    tuned.eval()
    tenth = max(1, config.steps // 10)
    summary = {
        "config": asdict(config),
        "training_scans": train,
        "trained_scans": len(used),
        "views_deg": list(offsets_deg),
        "score_from": train,
        "loss_first": float(np.mean(losses[:tenth])),
        "loss_last": float(np.mean(losses[-tenth:])),
        "top1_first": float(np.mean(top1[:tenth])),
        "top1_last": float(np.mean(top1[-tenth:])),
        "seconds": round(time.perf_counter() - start, 1),
    }
    return tuned, summary


def _check_log_frames(
    model: PFNetBase, ranges: np.ndarray, poses: np.ndarray, offsets_deg: tuple[float, ...]
) -> None:
    """One-line errors for a model that is not a fast PF-net and for scans (N, S * b)
    or poses (N, 3) that do not fit it and the S views."""
    if not isinstance(model, PFNetBase) or not isinstance(model.observation, FastPFNetObservation):
        raise ConfigError(
            f"model: fine-tuning on a log needs a fast PF-net (pfnet-fast), got {model.kind}"
        )
    n = len(ranges)
    if len(poses) != n:
        raise ConfigError(f"poses: expected {n} (one per scan), got {len(poses)}")
    views, beams = len(offsets_deg), model.config.lidar_beams
    if ranges.shape[1] != views * beams:
        raise ConfigError(
            f"ranges: expected {views} views x {beams} beams per scan, got {ranges.shape[1]}"
        )


def _log_frames(
    ranges: np.ndarray, poses: np.ndarray, offsets_deg: tuple[float, ...], sensor: str
) -> Frames:
    """The frames of N scans (N, S * b) at poses (N, 3), one per (scan, view): the view's
    b beams as ``sensor``, seen from the pose turned by its offset; all of one map."""
    n, views = len(ranges), len(offsets_deg)
    frame_poses = np.repeat(np.asarray(poses, np.float64), views, 0)
    frame_poses[:, 2] = wrap_angle(frame_poses[:, 2] + np.tile(np.radians(offsets_deg), n))
    data = {
        sensor: np.ascontiguousarray(ranges.reshape(n * views, -1), np.float32),
        "poses": frame_poses.astype(np.float32),
    }
    return Frames(data, np.zeros(n * views, np.int32))


#: The observation_scale candidates :func:`finetune_log` chooses among on the training part.
SCALES = (0.05, 0.1, 0.2, 0.4, 0.8)


def with_scale(model: PFNetBase, scale: float) -> PFNetBase:
    """A copy of ``model`` with ``observation_scale`` ``scale`` (the same weights)."""
    out = build_pfnet(replace(model.config, observation_scale=scale))
    out.load_state_dict(model.state_dict())
    return out.eval()


def finetune_log(
    model_name: str,
    log: CarmenLog,
    grid: OccupancyMap,
    config: FinetuneConfig = FinetuneConfig(),  # noqa: B008 (immutable)
    localize: LocalizeConfig = LocalizeConfig(),  # noqa: B008 (immutable)
    scales: tuple[float, ...] = SCALES,
    progress: bool = True,
    teacher: TeacherConfig | None = None,
) -> tuple[PFNetBase, dict[str, Any]]:
    """Fine-tune ``model_name`` (a fast LIDAR PF-net file or shipped name) on the first
    ``config.train_share`` of ``log`` (corrected poses needed) and choose its
    ``observation_scale`` among ``scales`` by tracking that same part with ``localize``'s
    settings (K = 1,000 unless ``localize.particles`` says otherwise).

    With ``teacher`` (self-training, :mod:`~pfnets.robot.log_teacher`) no corrected pose
    is read: the log is read through a copy with NaN poses, the labels and the scale
    choice's reference are the teacher's poses, and only the scans it settled on are
    trained on.

    Returns (the model at the chosen scale, the record that goes into its file's
    ``extra["finetune"]``: :func:`finetune_on_log`'s summary, the log's file name, the
    source model, the views and each scale's mean error on the training part).
    """
    if teacher is None and not log.corrected:
        raise ConfigError(
            f"log: {log.path} has no corrected poses to fine-tune on (self-training reads "
            f"none: teacher=likelihood-field, `pfnets finetune --teacher`)"
        )
    if not scales or min(scales) <= 0:
        raise ConfigError(f"scales: expected observation scales > 0, got {list(scales)}")
    if teacher is not None:  # from here on, the log's own poses are NaN: none is read
        log = log.with_poses(None)
    source = open_model(model_name)
    extra = source.file_extra
    if not isinstance(source, PFNetBase) or not reads_one_scan(source.sensors):
        raise ConfigError(f"model: {model_name} is not a LIDAR PF-net ({source.kind})")
    trained = (extra.get("finetune") or {}).get("views_deg")
    offsets = learned_views(localize, log, source, None if trained is None else tuple(trained))
    train = training_scans(len(log.scans), config.train_share)
    if teacher is not None:
        head, keep, taught = teach(log, grid, train, teacher, progress)
        poses = np.concatenate([head.poses(), log.poses()[train:]])
    else:
        head, keep, taught, poses = log.head(train), None, None, log.poses()
    ranges = model_scans(scan_ranges(log, localize), log, source, offsets)
    tuned, summary = finetune_on_log(
        source, ranges, poses, grid.resampled(MapConfig.resolution), config, offsets,
        progress, keep,
    )  # fmt: skip
    track = replace(
        localize, init="tracking", score="all", score_from=0, sectors=offsets,
        particles=localize.particles or 1000,
    )  # fmt: skip
    choice = []
    with tempfile.TemporaryDirectory() as tmp:
        for scale in scales:
            path = save_model(Path(tmp) / "candidate.pt", with_scale(tuned, scale))
            m = localize_log(head, grid, replace(track, model=str(path)), progress=False).metrics
            choice.append({"observation_scale": scale, "train_mean_error_m": m["mean_error_m"]})
    best = min(choice, key=lambda row: row["train_mean_error_m"])["observation_scale"]
    record = {
        **summary,
        "log": log.path.name,
        "source": model_name,
        "scale_choice": choice,
        "observation_scale": best,
        "teacher": taught,
    }
    return with_scale(tuned, best), record


def _labels(record: dict[str, Any]) -> str:
    """Where a fine-tune's labels came from, in a sentence of its card."""
    taught = record.get("teacher")
    if not taught:
        return "the log's corrected (SLAM) poses."
    return (
        f"self-trained: the {taught['model']} filter's poses (a global start, "
        f"K = {taught['particles_at_start']:,}, seed {taught['seed']}), no corrected pose "
        f"read; {record.get('trained_scans', taught['settled_scans'])} of the "
        f"{taught['scans']} scans trained on, those where its position spread was at most "
        f"{taught['max_spread']:g} m (median {taught['median_spread_m']:.3f} m; settled from "
        f"scan {taught['first_settled_scan']})."
    )


def write_card(path: str | Path, record: dict[str, Any]) -> Path:
    """A model card (Markdown) of a fine-tuned model's ``record`` (:func:`finetune_log`),
    written atomically; returns the path."""
    c = record["config"]
    rows = "\n".join(
        f"| {r['observation_scale']:g} | {r['train_mean_error_m']:.3f} |"
        for r in record["scale_choice"]
    )
    text = f"""# Fine-tuned model: `{record["source"]}` on `{record["log"]}`

- **Trained on** the log's first {record["training_scans"]} scans ({c["train_share"]:g} of
  the log), each read as views at {", ".join(f"{o:g}" for o in record["views_deg"])} degrees;
  {c["steps"]} AdamW steps of {c["batch_size"]} frames, lr {c["lr"]:g} (cosine), {c["near"]}
  near poses (half at {c["sigma_xy"]:g} m / {c["sigma_theta_deg"]:g} deg, half at a quarter
  of it) and {c["far"]} far ones per frame; map branch frozen; {record["seconds"]:.0f} s.
- **Loss** {record["loss_first"]:.3f} -> {record["loss_last"]:.3f}; the true pose first
  among its candidates {record["top1_first"]:.0%} -> {record["top1_last"]:.0%} of the frames.
- **Never trained on**: scans {record["score_from"]} to the end. `pfnets localize` with
  this model on this log scores from scan {record["score_from"]} on.
- **Labels**: {_labels(record)}
- **observation_scale** {record["observation_scale"]:g}, the lowest mean error tracking the
  trained scans (K = 1,000) against those labels:

| observation_scale | mean error on the trained scans (m) |
|---|---|
{rows}
"""
    path = Path(path)
    atomic_write_text(path, text)
    return path
