"""Train PF-net end to end through the particle filter (``pfnets train``).

The paper's recipe is the default (REFERENCE.md, "Loss and training"): loss
eq. 10 on the weighted mean with beta = 0.36 plus L2 4e-6 on the kernels,
RMSProp (decay 0.9) at 1e-4 halved every 4 epochs, batch 24, K = 30, 24-step
trajectories cut into 4-step segments for truncated backpropagation through
time with the belief carried (detached) between segments, a Gaussian tracking
belief, no resampling (soft-resampling as an option).

Reproducible and resumable: every random draw of batch i of epoch e comes from
a generator seeded by (seed, e, i), and the order of epoch e from (seed, e), so
the checkpoint only holds the model, the optimizer, the schedule, the position
and the history; ``--resume`` continues exactly where it stopped. Checkpoints
are written atomically at the end of every epoch and every
``checkpoint_minutes``.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

import pfnets
from pfnets.config import apply_overrides, from_dict, to_dict
from pfnets.data.dataset import TrajectoryDataset, collate_trajectories
from pfnets.filtering import Belief, losses, resampling
from pfnets.geometry import wrap_angle
from pfnets.localization import PFNet, PFNetConfig, build_pfnet

__all__ = [
    "TrainConfig",
    "train",
    "save_model",
    "load_model",
    "tracking_states",
    "shifted_controls",
    "batch_observations",
    "resolve_device",
    "seeded_generator",
]

MODEL_FORMAT = "pfnets.model"
CHECKPOINT_FORMAT = "pfnets.checkpoint"


@dataclass(frozen=True)
class TrainConfig:
    """Training settings; the defaults are the paper's."""

    model: PFNetConfig = field(default_factory=PFNetConfig)
    #: Dataset directory (``pfnets data generate --out``); ``--data`` overrides it.
    data: str = "data/small"
    epochs: int = 12
    batch_size: int = 24
    particles: int = 30
    #: Steps per truncated-BPTT segment (the paper: 4).
    bptt_steps: int = 4
    lr: float = 1e-4
    lr_decay: float = 0.5
    lr_decay_epochs: int = 4
    rmsprop_decay: float = 0.9
    l2: float = 4e-6
    beta: float = 0.36
    #: "mse" (paper eq. 10) or "mixture" (Jonschkowski et al.'s mixture NLL).
    loss: str = "mse"
    mixture_bandwidth_xy: float = 0.25
    mixture_bandwidth_theta_deg: float = 15.0
    #: Soft-resampling in training with this alpha (paper eq. 8-9); None: never resample.
    soft_resampling_alpha: float | None = None
    #: The tracking belief of training: centre ~ N(truth, S), particles ~ N(centre, S).
    init_sigma_xy: float = 0.3
    init_sigma_theta_deg: float = 30.0
    seed: int = 0
    #: "auto" (CUDA when available), "cpu" or "cuda".
    device: str = "auto"
    #: bf16 autocast (CUDA only: on this CPU it is slower for training).
    amp: bool = False
    #: DataLoader worker processes.
    workers: int = 1
    checkpoint_minutes: float = 5.0
    #: Cap on training batches per epoch (None: all), for quick runs.
    max_batches: int | None = None
    #: Cap on validation batches (None: all).
    max_valid_batches: int | None = None
    #: Stop (with a checkpoint) after this many training batches in this process
    #: (None: run to the end); the run can be continued with ``--resume``.
    stop_after_batches: int | None = None
    #: Stop (with a checkpoint) after this many minutes in this process (None: no limit).
    max_minutes: float | None = None

    def __post_init__(self) -> None:
        for name in ("epochs", "batch_size", "particles", "bptt_steps", "lr_decay_epochs"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.loss not in ("mse", "mixture"):
            raise ValueError(f"loss must be 'mse' or 'mixture', got {self.loss!r}")
        if self.soft_resampling_alpha is not None and not 0 <= self.soft_resampling_alpha <= 1:
            raise ValueError(
                f"soft_resampling_alpha must be in [0, 1], got {self.soft_resampling_alpha}"
            )
        if self.device not in ("auto", "cpu", "cuda"):
            raise ValueError(f"device must be auto, cpu or cuda, got {self.device!r}")
        if self.lr <= 0 or self.l2 < 0 or self.workers < 0:
            raise ValueError("lr must be > 0, l2 >= 0 and workers >= 0")


def resolve_device(name: str) -> torch.device:
    """``auto`` -> CUDA when available, else CPU."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("device: cuda was asked for but torch sees no CUDA device")
    return torch.device(name)


def seeded_generator(device: torch.device, *key: int) -> torch.Generator:
    """A torch Generator on ``device`` seeded from the integer ``key`` alone (via SeedSequence)."""
    g = torch.Generator(device=device)
    g.manual_seed(int(np.random.SeedSequence(list(key)).generate_state(1)[0]))
    return g


def tracking_states(
    poses: Tensor,
    k: int,
    generator: torch.Generator | None = None,
    sigma_xy: float = 0.3,
    sigma_theta_deg: float = 30.0,
) -> Tensor:
    """Particles (B, K, 3) of the paper's tracking belief around true poses (B, 3).

    Centre ~ N(pose, S), particles ~ N(centre, S), S = diag(sigma_xy, sigma_xy,
    sigma_theta)^2 (metres, radians); headings wrapped to [-pi, pi).
    """
    scale = poses.new_tensor([sigma_xy, sigma_xy, math.radians(sigma_theta_deg)])
    b = poses.shape[0]
    noise = torch.randn((b, k + 1, 3), generator=generator, device=poses.device, dtype=poses.dtype)
    centre = poses + scale * noise[:, 0]
    states = centre[:, None] + scale * noise[:, 1:]
    return torch.cat([states[..., :2], wrap_angle(states[..., 2:])], -1)


def shifted_controls(odometry: Tensor) -> Tensor:
    """Controls for ``ParticleFilter.run`` from dataset odometry (B, T, 3).

    The filter applies ``controls[:, t]`` before ``observations[:, t]``, while
    ``odometry[:, t]`` is the motion from step t to t+1: so step 0 gets no motion
    and step t the odometry of t-1.
    """
    return torch.cat([torch.zeros_like(odometry[:, :1]), odometry[:, :-1]], 1)


def batch_observations(batch: dict[str, Tensor], config: PFNetConfig) -> dict[str, Tensor]:
    """The sensor sequences PF-net reads, from a dataset batch: {name: (B, T, ...)}."""
    return {name: batch[name] for name in config.dataset_sensors}


def save_model(path: str | Path, net: PFNet, extra: dict[str, Any] | None = None) -> Path:
    """Write the model's weights and config atomically (a ``pfnets.model`` file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    blob = {
        "format": MODEL_FORMAT,
        "version": 1,
        "pfnets": pfnets.__version__,
        "config": to_dict(net.config),
        "state_dict": {k: v.detach().cpu() for k, v in net.state_dict().items()},
        "extra": extra or {},
    }
    _atomic_torch_save(blob, path)
    return path


def _atomic_torch_save(obj: Any, path: Path) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        torch.save(obj, tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def load_model(path: str | Path, device: str | torch.device = "cpu") -> tuple[PFNet, dict]:
    """Load a ``pfnets.model`` file (or the model inside a training checkpoint).

    Returns (model in eval mode, the file's ``extra`` dict). A file that is not a
    pfnets model, or whose weights do not fit its config, raises ValueError
    naming the file.
    """
    path = Path(path)
    if not path.exists():
        raise ValueError(f"{path}: model file not found")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises many types for a foreign or truncated file
        raise ValueError(f"{path}: not a readable model file ({str(e).splitlines()[0]})") from None
    if not isinstance(blob, dict) or blob.get("format") not in (MODEL_FORMAT, CHECKPOINT_FORMAT):
        raise ValueError(f"{path}: not a pfnets model or checkpoint")
    if blob["format"] == CHECKPOINT_FORMAT:
        config, state, extra = blob["model_config"], blob["model"], {"checkpoint": True}
    else:
        config, state, extra = blob["config"], blob["state_dict"], blob.get("extra", {})
    net = build_pfnet(from_dict(PFNetConfig, config))
    try:
        net.load_state_dict(state)
    except RuntimeError as e:
        raise ValueError(
            f"{path}: weights do not match the model config ({str(e).splitlines()[0]})"
        ) from None
    return net.to(device).eval(), extra


class _EpochSampler(torch.utils.data.Sampler[int]):
    """The indices of one epoch in a seeded order, from a start position (for resume)."""

    def __init__(self, n: int, seed: int, epoch: int, start: int, limit: int | None) -> None:
        g = torch.Generator()
        g.manual_seed(int(np.random.SeedSequence([seed, epoch, 17]).generate_state(1)[0]))
        order = torch.randperm(n, generator=g).tolist()
        self.order = order[: limit if limit is not None else n][start:]

    def __iter__(self) -> Iterator[int]:
        return iter(self.order)

    def __len__(self) -> int:
        return len(self.order)


def _loss(config: TrainConfig, belief: Belief, target: Tensor) -> Tensor:
    if config.loss == "mse":
        return losses.pose_mse(belief.states, belief.log_weights, target, beta=config.beta)
    bandwidth = (
        config.mixture_bandwidth_xy,
        config.mixture_bandwidth_xy,
        math.radians(config.mixture_bandwidth_theta_deg),
    )
    return losses.mixture_nll(
        belief.states, belief.log_weights, target, bandwidth=bandwidth, angular=2
    )


def _to(batch: dict[str, Tensor], device: torch.device) -> dict[str, Tensor]:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


def run_batch(
    net: PFNet,
    batch: dict[str, Tensor],
    config: TrainConfig,
    generator: torch.Generator,
    step: Callable[[Tensor], None] | None = None,
) -> dict[str, float]:
    """Filter one batch in BPTT segments; calls ``step(loss)`` after each segment (training).

    Returns the mean loss and the position RMSE (cm) of the estimates.
    """
    poses = batch["poses"]
    b, t = poses.shape[:2]
    states = tracking_states(
        poses[:, 0], config.particles, generator, config.init_sigma_xy, config.init_sigma_theta_deg
    )
    resampler = None
    if config.soft_resampling_alpha is not None:
        resampler = resampling.Soft(config.soft_resampling_alpha, base=resampling.Multinomial())
    pf = net.particle_filter(
        batch["map"],
        batch["map_size"],
        batch["map_resolution"],
        batch["map_origin"],
        resampler=resampler,
    )
    net.transition.generator = generator
    total, sq_err, steps = 0.0, 0.0, 0
    # The loss of step t is taken on the belief after weighting by o_t and before any
    # resampling, like the estimate; soft-resampling's gradient reaches it through the
    # carried weights of the later steps.
    weighted: list[Belief] = []
    segments = pf.run_truncated(
        Belief(states),
        shifted_controls(batch["odometry"]),
        batch_observations(batch, net.config),
        segment_length=config.bptt_steps,
        generator=generator,
        callbacks=[lambda record: weighted.append(record.weighted)],
    )
    for seg in segments:
        target = poses[:, seg.start : seg.stop]
        seg_loss = torch.stack(
            [_loss(config, bel, target[:, i]) for i, bel in enumerate(weighted)], 1
        ).mean()
        weighted.clear()
        if step is not None:
            step(seg_loss)
        n = seg.stop - seg.start
        total += float(seg_loss.detach()) * n
        err = (seg.estimates.detach()[..., :2] - target[..., :2]).square().sum(-1)
        sq_err += float(err.sum())
        steps += n
    return {"loss": total / steps, "rmse_cm": 100 * math.sqrt(sq_err / (steps * b))}


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    if not rows:
        return
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(buf.getvalue())
    os.replace(tmp, path)


def _summary_writer(out: Path, purge_step: int | None):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # tensorboard is optional at run time: CSV logs always exist
        return None
    return SummaryWriter(str(out / "tensorboard"), purge_step=purge_step)


#: Settings that may change when a run is resumed: they decide how long it runs and
#: how it is logged, not what one batch computes, so the run stays the same run.
#: (``epochs=N`` extends a finished run; the lr schedule continues as configured.)
RESUMABLE_KEYS = (
    "epochs",
    "max_minutes",
    "stop_after_batches",
    "checkpoint_minutes",
    "max_valid_batches",
    "workers",
)


def _resumed_config(
    saved: TrainConfig, config: TrainConfig, overrides: Sequence[str]
) -> TrainConfig:
    """The saved run's config with this process's stopping limits and the ``key=value``
    overrides of :data:`RESUMABLE_KEYS`; any other override is an error."""
    for item in overrides:
        key = item.split("=", 1)[0].strip()
        if key not in RESUMABLE_KEYS:
            raise ValueError(
                f"--resume: {key!r} cannot change when a run is resumed (the checkpoint's "
                f"value is kept); these can: {', '.join(RESUMABLE_KEYS)}"
            )
    resumed = replace(
        saved, stop_after_batches=config.stop_after_batches, max_minutes=config.max_minutes
    )
    return apply_overrides(resumed, overrides)


def train(
    config: TrainConfig,
    out: str | Path,
    resume: bool = False,
    progress: bool = True,
    resume_overrides: Sequence[str] = (),
) -> dict[str, Any]:
    """Train PF-net; writes ``out/checkpoint.pt``, ``out/model.pt``, ``out/log.csv``,
    ``out/epochs.csv``, ``out/config.json`` and TensorBoard events. Returns a summary.

    With ``resume`` the run continues from ``out/checkpoint.pt``: its config wins
    except for the stopping limits ``stop_after_batches`` / ``max_minutes`` of
    ``config`` and the ``key=value`` items of ``resume_overrides``, which may name
    only :data:`RESUMABLE_KEYS` (e.g. ``epochs=6`` to extend a finished run).
    """
    from tqdm import tqdm

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path = out / "checkpoint.pt"
    state: dict[str, Any] | None = None
    if resume:
        if not ckpt_path.exists():
            raise ValueError(f"--resume: no checkpoint at {ckpt_path}")
        state = torch.load(ckpt_path, map_location="cpu", weights_only=False)
        if state.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"{ckpt_path}: not a pfnets training checkpoint")
        saved = from_dict(TrainConfig, state["config"])
        config = _resumed_config(saved, config, resume_overrides)
    device = resolve_device(config.device)
    torch.manual_seed(config.seed)
    net = build_pfnet(config.model).to(device)
    optimizer = torch.optim.RMSprop(
        net.parameters(), lr=config.lr, alpha=config.rmsprop_decay, eps=1e-10
    )
    scheduler = torch.optim.lr_scheduler.StepLR(
        optimizer, step_size=config.lr_decay_epochs, gamma=config.lr_decay
    )
    epoch, position, global_step = 0, 0, 0
    history: list[dict[str, Any]] = []
    epochs_log: list[dict[str, Any]] = []
    elapsed = 0.0
    if state is not None:
        net.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        epoch, position, global_step = state["epoch"], state["position"], state["global_step"]
        history, epochs_log, elapsed = state["history"], state["epochs"], state["elapsed_s"]
    (out / "config.json").write_text(json.dumps(to_dict(config), indent=1, sort_keys=True))

    data_kwargs = {
        "sensors": config.model.dataset_sensors,
        "map_channels": config.model.dataset_map_channels,
    }
    train_set = TrajectoryDataset(config.data, "train", **data_kwargs)
    valid_set = TrajectoryDataset(config.data, "valid", **data_kwargs)
    n_batches = len(train_set) // config.batch_size
    if config.max_batches is not None:
        n_batches = min(n_batches, config.max_batches)
    if n_batches < 1:
        raise ValueError(
            f"{config.data}: {len(train_set)} training trajectories, fewer than one batch of "
            f"{config.batch_size}"
        )
    writer = _summary_writer(out, global_step if state is not None else None)
    started = time.perf_counter()
    last_ckpt = started

    def checkpoint() -> None:
        nonlocal last_ckpt
        blob = {
            "format": CHECKPOINT_FORMAT,
            "config": to_dict(config),
            "model_config": to_dict(config.model),
            "model": net.state_dict(),
            "optimizer": optimizer.state_dict(),
            "scheduler": scheduler.state_dict(),
            "epoch": epoch,
            "position": position,
            "global_step": global_step,
            "history": history,
            "epochs": epochs_log,
            "elapsed_s": elapsed + time.perf_counter() - started,
        }
        _atomic_torch_save(blob, ckpt_path)
        _write_csv(out / "log.csv", history)
        _write_csv(out / "epochs.csv", epochs_log)
        last_ckpt = time.perf_counter()

    def optimizer_step(loss: Tensor) -> None:
        nonlocal global_step
        l2 = sum(w.square().sum() for w in net.observation.kernels())
        optimizer.zero_grad(set_to_none=True)
        (loss + config.l2 * 0.5 * l2).backward()
        optimizer.step()
        global_step += 1

    stopped = False
    steps_this_run = 0
    while epoch < config.epochs and not stopped:
        net.train()
        sampler = _EpochSampler(
            len(train_set),
            config.seed,
            epoch,
            position * config.batch_size,
            n_batches * config.batch_size,
        )
        loader = torch.utils.data.DataLoader(
            train_set,
            batch_size=config.batch_size,
            sampler=sampler,
            drop_last=True,
            collate_fn=collate_trajectories,
            num_workers=config.workers,
            persistent_workers=False,
        )
        bar = tqdm(
            loader,
            total=len(loader),
            disable=not progress,
            desc=f"epoch {epoch + 1}/{config.epochs}",
            initial=0,
        )
        for batch in bar:
            tick = time.perf_counter()
            batch = _to(batch, device)
            gen = seeded_generator(device, config.seed, epoch, position)
            with torch.autocast(
                device.type, torch.bfloat16, enabled=config.amp and device.type == "cuda"
            ):
                stats = run_batch(net, batch, config, gen, step=optimizer_step)
            position += 1
            steps_this_run += 1
            row = {
                "epoch": epoch,
                "batch": position,
                "step": global_step,
                "loss": round(stats["loss"], 6),
                "rmse_cm": round(stats["rmse_cm"], 3),
                "lr": scheduler.get_last_lr()[0],
                "seconds": round(time.perf_counter() - tick, 3),
            }
            history.append(row)
            if writer is not None:
                writer.add_scalar("train/loss", stats["loss"], global_step)
                writer.add_scalar("train/rmse_cm", stats["rmse_cm"], global_step)
            bar.set_postfix(
                loss=f"{stats['loss']:.4f}",
                rmse=f"{stats['rmse_cm']:.1f}cm",
                s_per_batch=f"{row['seconds']:.2f}",
            )
            minutes = (time.perf_counter() - started) / 60
            if (
                config.stop_after_batches is not None
                and steps_this_run >= config.stop_after_batches
            ) or (config.max_minutes is not None and minutes >= config.max_minutes):
                stopped = True
                break
            if time.perf_counter() - last_ckpt > 60 * config.checkpoint_minutes:
                checkpoint()
        bar.close()
        if stopped and position < n_batches:
            checkpoint()
            break
        valid = evaluate_loss(net, valid_set, config, device, config.max_valid_batches)
        epochs_log.append(
            {
                "epoch": epoch + 1,
                "train_loss": float(np.mean([r["loss"] for r in history if r["epoch"] == epoch])),
                "valid_loss": round(valid["loss"], 6),
                "valid_rmse_cm": round(valid["rmse_cm"], 3),
                "lr": scheduler.get_last_lr()[0],
                "elapsed_s": round(elapsed + time.perf_counter() - started, 1),
            }
        )
        if writer is not None:
            writer.add_scalar("valid/loss", valid["loss"], global_step)
            writer.add_scalar("valid/rmse_cm", valid["rmse_cm"], global_step)
        scheduler.step()
        epoch, position = epoch + 1, 0
        checkpoint()
        save_model(out / "model.pt", net, {"train_config": to_dict(config), "epochs": epochs_log})
    if writer is not None:
        writer.close()
    return {
        "out": str(out),
        "epoch": epoch,
        "position": position,
        "global_step": global_step,
        "finished": epoch >= config.epochs,
        "elapsed_s": round(elapsed + time.perf_counter() - started, 1),
        "epochs": epochs_log,
    }


@torch.no_grad()
def evaluate_loss(
    net: PFNet,
    dataset: TrajectoryDataset,
    config: TrainConfig,
    device: torch.device,
    max_batches: int | None = None,
) -> dict[str, float]:
    """Mean loss and position RMSE (cm) on ``dataset`` with the training belief (fixed seed)."""
    net.eval()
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
        stats = run_batch(net, batch, config, seeded_generator(device, config.seed, 10**6, i))
        b = batch["poses"].shape[0]
        loss += stats["loss"] * b
        sq += (stats["rmse_cm"] / 100) ** 2 * b
        n += b
    net.train()
    return {"loss": loss / max(n, 1), "rmse_cm": 100 * math.sqrt(sq / max(n, 1))}
