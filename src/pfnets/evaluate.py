"""Evaluate a localization model and Odometry-NF with the paper's protocol (``pfnets evaluate``).

Any :class:`~pfnets.localization.model.LocalizationModel` is evaluated through
its own filter (``model.particle_filter``); this module never knows whether it
is a network or a classical filter. The protocol is written out in
``docs/evaluation.md``. Tasks: ``tracking`` (Gaussian initial belief,
K = 300, no resampling, no transition noise, the first 24 steps) and the room
tasks ``one-room``, ``two-rooms``, ``all-rooms`` (uniform over the rooms' free
space, K = 1,000 (3,000 for all rooms), systematic resampling every step,
sigma_t = 4 cm, sigma_r = 5 deg, 100 steps). Odometry-NF, the belief moved by
odometry alone, runs on the same trajectories from the same initial particles,
so every result has it beside the model.

Outputs in ``--out``: ``metrics.json`` (machines), ``metrics.md`` (people),
``error_over_time.png`` and ``examples.png`` (true path red, particles black,
estimate green, as the paper's Figure 5).
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from pfnets.atomic import atomic_write_text
from pfnets.config import apply_overrides, to_dict
from pfnets.data import Dataset, collate_trajectories, open_dataset, spread_indices
from pfnets.data.beliefs import BELIEF_SUPPORTS, TASKS
from pfnets.errors import ConfigError, check_count
from pfnets.filtering import Belief
from pfnets.localization import (
    FilterSettings,
    LocalizationModel,
    MapBatch,
    OdometryNF,
    model_class,
    model_kinds,
    open_model,
    shifted_controls,
)
from pfnets.metrics import localization_metrics
from pfnets.runtime import FILTER_STREAM, resolve_device, seeded_generator

__all__ = [
    "EvalConfig",
    "TASK_DEFAULTS",
    "task_config",
    "eval_config_from",
    "method_name",
    "evaluate",
    "filter_trajectories",
    "filter_batches",
    "worker_jobs",
    "TrajectoryBatches",
]


@dataclass(frozen=True)
class EvalConfig:
    """How to evaluate; :func:`task_config` fills in the paper's defaults per task."""

    task: str = "tracking"
    particles: int = 300
    #: Steps of each trajectory to filter (None: all).
    steps: int | None = 24
    #: Systematic resampling every step when True.
    resample: bool = False
    #: The task's transition noise: metres on x and y, degrees on the heading.
    sigma_t: float = 0.0
    sigma_r_deg: float = 0.0
    #: Apply sigma_t / sigma_r_deg even to a model that learned its own noise (by
    #: default such a model keeps what it learned).
    force_noise: bool = False
    batch_size: int = 8
    seed: int = 0
    #: Evaluate only this many trajectories, evenly spread over the split so that
    #: every house is represented (None: all); see :func:`spread_indices`.
    max_trajectories: int | None = None
    split: str = "test"
    device: str = "auto"
    #: Where a room task's initial positions may lie: ``rooms`` (the rooms' room-id mask,
    #: fixtures and furniture included: the authors' sampler), ``free`` (the robot's free
    #: space), or None, the dataset's own (pfnets' files since gen5 and the authors'
    #: TFRecords: rooms).
    belief_support: str | None = None
    #: Past the paper (tasks that resample): resample only where ESS / K falls below
    #: this share (None: every step) ...
    resample_ess: float | None = None
    #: ... and KLD-sampling: each resampling draws 100 to ``kld_max`` particles, as many
    #: as the belief's spread needs (None: always ``particles``).
    kld_max: int | None = None
    #: ... and random-particle injection when the likelihood drops (AMCL's recovery).
    inject: bool = False

    def __post_init__(self) -> None:
        if self.task not in TASKS:
            raise ConfigError(f"task: expected one of {list(TASKS)}, got {self.task!r}")
        if self.belief_support not in (None, *BELIEF_SUPPORTS):
            raise ConfigError(
                f"belief_support: expected one of {list(BELIEF_SUPPORTS)} (or none: the "
                f"dataset's own), got {self.belief_support!r}"
            )
        check_count("particles", self.particles)
        check_count("batch_size", self.batch_size)
        if self.resample_ess is not None and not 0 < self.resample_ess <= 1:
            raise ConfigError(f"resample_ess: expected a share in (0, 1], got {self.resample_ess}")
        if self.kld_max is not None:
            check_count("kld_max", self.kld_max)
        if self.steps is not None:
            check_count("steps", self.steps)
        if not (self.sigma_t >= 0 and self.sigma_r_deg >= 0):
            raise ConfigError(
                f"sigma_t, sigma_r_deg: expected values >= 0, got {self.sigma_t}, "
                f"{self.sigma_r_deg}"
            )

    @property
    def filter_settings(self) -> FilterSettings:
        """What the task asks of a model's filter (resampling, transition noise)."""
        return FilterSettings.for_task(
            self.resample, self.sigma_t, self.sigma_r_deg, self.force_noise,
            self.resample_ess, self.kld_max, self.inject,
        )  # fmt: skip


TASK_DEFAULTS: dict[str, dict[str, Any]] = {
    "tracking": {
        "particles": 300,
        "steps": 24,
        "resample": False,
        "sigma_t": 0.0,
        "sigma_r_deg": 0.0,
    },
    "one-room": {
        "particles": 1000,
        "steps": 100,
        "resample": True,
        "sigma_t": 0.04,
        "sigma_r_deg": 5.0,
    },
    "two-rooms": {
        "particles": 1000,
        "steps": 100,
        "resample": True,
        "sigma_t": 0.04,
        "sigma_r_deg": 5.0,
    },
    "all-rooms": {
        "particles": 3000,
        "steps": 100,
        "resample": True,
        "sigma_t": 0.04,
        "sigma_r_deg": 5.0,
    },
}


def task_config(task: str, **overrides: Any) -> EvalConfig:
    """The paper's settings for ``task``, with explicit (non-None) overrides.

    ``resample``, ``sigma_t`` and ``sigma_r_deg`` override the task's filter
    settings like any other field (``pfnets evaluate --no-resample --sigma-t 0``).
    """
    if task not in TASK_DEFAULTS:
        raise ConfigError(f"task: expected one of {list(TASKS)}, got {task!r}")
    values = {**TASK_DEFAULTS[task], **{k: v for k, v in overrides.items() if v is not None}}
    return EvalConfig(task=task, **values)


def eval_config_from(task: str | None, items: Sequence[str] = (), **flags: Any) -> EvalConfig:
    """The :class:`EvalConfig` of settings given as ``pfnets evaluate`` takes them.

    The task (a ``task=`` item wins over ``task``) picks every other field's default
    (:func:`task_config`), so it is read first; then ``flags`` apply (field values,
    None: not given), then the other ``key=value`` ``items``. A transition noise asked
    for explicitly (``sigma_t`` or ``sigma_r_deg``, as a flag or an item) is applied even
    to a model that learned its own (``force_noise``), unless an item sets
    ``force_noise`` itself.
    """
    keys = [item.split("=", 1)[0].strip() for item in items]
    rest = []
    for key, item in zip(keys, items, strict=True):
        if key == "task" and "=" in item:
            task = item.split("=", 1)[1].strip()
        else:
            rest.append(item)
    if task is None:
        raise ConfigError(f"task: required, one of {list(TASKS)}")
    config = apply_overrides(task_config(task, **flags), rest)
    noise = ("sigma_t", "sigma_r_deg")
    asked = any(flags.get(k) is not None or k in keys for k in noise)
    if asked and "force_noise" not in keys:
        config = replace(config, force_noise=True)
    return config


@torch.no_grad()
def filter_trajectories(
    model: LocalizationModel,
    batch: dict[str, Tensor],
    states: Tensor,
    config: EvalConfig,
    generator: torch.Generator,
    return_beliefs: bool = False,
) -> tuple[Tensor, list[Belief] | None]:
    """Run ``model``'s own filter over one batch with the task's settings.

    ``states`` (B, K, 3) is the initial belief; ``generator`` draws the transition
    noise and the resampling. Returns estimates (B, T, 3) and, when asked, the
    belief after every step.
    """
    pf = model.particle_filter(MapBatch.from_batch(batch), config.filter_settings, generator)
    out = pf.run(
        Belief(states),
        shifted_controls(batch["odometry"]),
        model.observations(batch),
        generator=generator,
        return_beliefs=return_beliefs,
    )
    return out.estimates, out.beliefs


def _trim(batch: dict[str, Tensor], steps: int | None) -> dict[str, Tensor]:
    if steps is None:
        return batch
    keys = {"poses", "odometry", "rgb", "depth", "lidar", "lidar_w"}
    return {k: (v[:, :steps] if k in keys else v) for k, v in batch.items()}


def _initial_beliefs(
    ds: Dataset, config: EvalConfig, batch: dict[str, Tensor], indices: list[int]
) -> Tensor:
    """(B, K, 3) float32 initial particles of the task for the trajectories ``indices`` of
    ``batch``, trajectory i's drawn from ``default_rng([seed, i])`` by the dataset (which
    knows its houses' plans, free space or room-id images)."""
    c = config
    init = []
    for row, i in enumerate(indices):
        house = int(batch["house"][row])
        pose = batch["poses"][row, 0].double().cpu().numpy()
        rng = np.random.default_rng([c.seed, i])
        init.append(ds.initial_particles(c.task, house, pose, c.particles, rng, c.belief_support))
    return torch.as_tensor(np.stack(init), dtype=torch.float32, device=batch["poses"].device)


@dataclass
class TrajectoryBatches:
    """The batches of one evaluation as they are filtered: each method's estimates, the
    true poses (numpy, float64) and the seconds the model's filter took."""

    net: LocalizationModel
    odometry_nf: LocalizationModel
    ds: Dataset
    config: EvalConfig
    device: torch.device
    estimates: list[np.ndarray] = field(default_factory=list)
    odometry: list[np.ndarray] = field(default_factory=list)
    truth: list[np.ndarray] = field(default_factory=list)
    filter_seconds: float = 0.0

    def filter(self, indices: list[int], first: int, example: dict[str, Any]) -> None:
        """Filter the trajectories ``indices`` (the batch at ``first`` of the selection)
        with the model and Odometry-NF; the first batch fills ``example``."""
        config, device = self.config, self.device
        batch = _trim(collate_trajectories([self.ds[i] for i in indices]), config.steps)
        batch = {k: v.to(device) for k, v in batch.items()}
        states = _initial_beliefs(self.ds, config, batch, indices)
        tick = time.perf_counter()
        estimates, beliefs = filter_trajectories(
            self.net, batch, states, config,
            seeded_generator(device, config.seed, first, FILTER_STREAM),
            return_beliefs=first == 0,
        )  # fmt: skip
        self.filter_seconds += time.perf_counter() - tick
        odo, _ = filter_trajectories(
            self.odometry_nf,
            batch,
            states,
            config,
            seeded_generator(device, config.seed, first, FILTER_STREAM),
        )
        if beliefs is not None:  # the first batch's (return_beliefs)
            example.update(
                {
                    "batch": {k: v[:1].cpu() for k, v in batch.items()},
                    # A list: the count may change between steps (KLD-sampling).
                    "particles": [b.states[0].cpu() for b in beliefs],
                    # A histogram's cells carry unequal mass (a particle filter's weights
                    # after resampling are equal): the plots draw a point by its weight.
                    "weights": [torch.softmax(b.log_weights[0], -1).cpu() for b in beliefs],
                    "estimates": estimates[0].cpu(),
                    "odometry_nf": odo[0].cpu(),
                    "plan": self.ds.plan(int(batch["house"][0])),
                }
            )
        self.estimates.append(estimates.cpu().double().numpy())
        self.odometry.append(odo.cpu().double().numpy())
        self.truth.append(batch["poses"].cpu().double().numpy())


def _clipped(config: EvalConfig, steps: int) -> EvalConfig:
    """``config`` as run on trajectories of ``steps`` steps: ``steps`` past their length
    filters them whole."""
    if config.steps is not None and config.steps > steps:
        return replace(config, steps=steps)
    return config


def _load(model: str | Path | LocalizationModel, device: torch.device) -> LocalizationModel:
    net = model if isinstance(model, LocalizationModel) else open_model(model)
    return net.to(device).eval()


_WORKER: dict[str, Any] = {}


def _worker_start(
    model: str | Path | LocalizationModel, data: str | Path, config: EvalConfig
) -> None:
    """A worker process's model and dataset, loaded once; one thread (the workers share
    the cores)."""
    torch.set_num_threads(1)
    net = _load(model, torch.device("cpu"))
    ds = open_dataset(data, config.split, sensors=net.sensors, map_channels=net.map_channels)
    _WORKER["batches"] = (net, ds, config)


def _worker_filter(job: list[tuple[int, list[int]]]) -> dict[str, Any]:
    """Filter a job's batches ``(first, indices)`` in a worker: what :class:`TrajectoryBatches`
    gathers, and the example when the job holds the first batch."""
    net, ds, config = _WORKER["batches"]
    runs = TrajectoryBatches(net, OdometryNF(), ds, config, torch.device("cpu"))
    example: dict[str, Any] = {}
    for first, indices in job:
        runs.filter(indices, first, example)
    return {"estimates": runs.estimates, "odometry": runs.odometry, "truth": runs.truth,
            "filter_seconds": runs.filter_seconds, "example": example}  # fmt: skip


def worker_jobs(plan: Sequence[Any], job_batches: int, workers: int) -> list[list[Any]]:
    """``plan`` cut into consecutive jobs of ``job_batches`` items, the last
    ``workers`` x ``job_batches`` items into jobs of one: the workers take jobs in
    order as they finish, so the run ends when the last job does, and one-item jobs at
    the end leave a worker idle for at most one batch rather than one whole job."""
    tail = max(len(plan) - workers * job_batches, 0)
    head = tail - tail % job_batches
    jobs = [list(plan[i : i + job_batches]) for i in range(0, head, job_batches)]
    return jobs + [[item] for item in plan[head:]]


def filter_batches(
    runs: TrajectoryBatches,
    plan: Sequence[tuple[int, list[int]]],
    example: dict[str, Any],
    *,
    workers: int = 1,
    model: str | Path | LocalizationModel | None = None,
    data: str | Path | None = None,
    bar: Any = None,
    job_batches: int = 4,
) -> None:
    """``runs.filter`` of every batch ``(first, indices)`` of ``plan``, in order; with
    ``workers`` > 1 by that many spawned processes of one thread each, each loading
    ``model`` and ``data`` once (what ``runs`` was made from) and taking jobs of
    ``job_batches`` consecutive batches (a house's trajectories follow one another, so a
    worker's model keeps each house's map features across them:
    :class:`~pfnets.localization.map_features.VolumeCache`; the last ones one batch
    each: :func:`worker_jobs`), gathered in ``plan``'s order: the
    same numbers as one process of one thread (a batch's random streams depend on its
    position only; other thread counts round sums differently, which resampling can
    turn into other particle sets).
    ``bar`` (tqdm) counts the trajectories done."""
    if workers <= 1:
        for first, indices in plan:
            runs.filter(indices, first, example)
            if bar is not None:
                bar.update(len(indices))
        return
    if model is None or data is None:
        raise ConfigError("workers: worker processes need the model and the data they load")
    import multiprocessing
    import os
    from concurrent.futures import ProcessPoolExecutor

    check_count("job_batches", job_batches)
    jobs = worker_jobs(plan, job_batches, workers)
    # A spawned worker reads its thread counts from the environment when it imports
    # numba and torch (a forked one would inherit the parent's OpenMP state).
    saved = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "NUMBA_NUM_THREADS")}
    os.environ.update({k: "1" for k in saved})
    try:
        with ProcessPoolExecutor(
            workers, multiprocessing.get_context("spawn"), _worker_start,
            (model, data, runs.config),
        ) as pool:  # fmt: skip
            for job, done in zip(jobs, pool.map(_worker_filter, jobs), strict=True):
                runs.estimates += done["estimates"]
                runs.odometry += done["odometry"]
                runs.truth += done["truth"]
                runs.filter_seconds += done["filter_seconds"]
                example.update(done["example"])
                if bar is not None:
                    bar.update(sum(len(indices) for _, indices in job))
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def evaluate(
    model: str | Path | LocalizationModel,
    data: str | Path,
    config: EvalConfig,
    out: str | Path | None = None,
    progress: bool = True,
    example: dict[str, Any] | None = None,
    workers: int = 1,
) -> dict[str, Any]:
    """Evaluate ``model`` (a path, a shipped name, or a model) and Odometry-NF on ``data``.

    ``example``, when given, is filled with the first trajectory's batch, particles
    per step and estimates (what the Figure 5 plots draw). ``workers`` > 1 filters the
    batches in that many processes of one thread each (CPU only; the numbers of one
    thread).

    Returns the metrics dict that ``metrics.json`` holds: ``task``, ``particles``,
    ``trajectories``, ``rmse_cm``, ``mean_rmse_cm``, ``success_rate``, per-step
    errors, the same under ``odometry_nf``, and the settings. ``config.steps`` past the
    trajectories' length filters them whole: the settings record the steps filtered,
    and ``steps_asked`` the number asked for.
    """
    check_count("workers", workers)
    device = resolve_device(config.device)
    if workers > 1 and device.type != "cpu":
        raise ConfigError(f"workers: {workers} worker processes run on the CPU only, not {device}")
    net, odometry_nf = _load(model, device), OdometryNF().to(device)
    # House files or the authors' TFRecords, whichever the folder holds.
    ds = open_dataset(data, config.split, sensors=net.sensors, map_channels=net.map_channels)
    selected = spread_indices(len(ds), config.max_trajectories)
    if not selected:
        raise ConfigError(f"{data}: no trajectories to evaluate in split {config.split}")
    from tqdm import tqdm

    example = {} if example is None else example
    start = time.perf_counter()
    runs = TrajectoryBatches(net, odometry_nf, ds, config, device)
    desc = f"{config.task} K={config.particles}"
    plan = [
        (first, selected[first : first + config.batch_size])
        for first in range(0, len(selected), config.batch_size)
    ]
    with tqdm(total=len(selected), disable=not progress, desc=desc, unit="traj") as bar:
        filter_batches(runs, plan, example, workers=workers, model=model, data=data, bar=bar)
    poses = np.concatenate(runs.truth)
    metrics = localization_metrics(np.concatenate(runs.estimates), poses)
    filtered = _clipped(config, poses.shape[1])
    particle_steps = len(selected) * poses.shape[1] * config.particles
    metrics.update(
        {
            "task": config.task,
            "particles": config.particles,
            "model": "(in memory)" if isinstance(model, LocalizationModel) else str(model),
            "model_kind": net.kind,
            "model_config": to_dict(net.config),
            "data": str(data),
            "split": config.split,
            "config": to_dict(filtered),
            **({"steps_asked": config.steps} if filtered != config else {}),
            "seconds": round(time.perf_counter() - start, 2),
            "ms_per_particle_step": round(1000 * runs.filter_seconds / particle_steps, 5),
            "odometry_nf": localization_metrics(np.concatenate(runs.odometry), poses),
        }
    )
    if out is not None:
        write_report(metrics, example, Path(out))
    return metrics


def method_name(metrics: dict[str, Any]) -> str:
    """How reports name the evaluated method: PF-net, or the model's kind."""
    kind = metrics.get("model_kind", "pfnet")
    title = model_class(kind).title if kind in model_kinds() else None
    return title or kind


def metrics_markdown(metrics: dict[str, Any]) -> str:
    """The headline numbers of the model and Odometry-NF as a Markdown table."""
    asked = metrics.get("steps_asked")
    head = (
        f"{metrics['task']}, K = {metrics['particles']}, {metrics['trajectories']} "
        f"trajectories of {metrics['steps']} steps ({metrics['split']} split"
        + (f"; {asked} steps asked, the trajectories have {metrics['steps']})" if asked else ")")
    )
    rows = [(method_name(metrics), metrics), ("Odometry-NF", metrics["odometry_nf"])]
    lines = [head, "", "| method | RMSE (cm) | mean RMSE (cm) | success (%) |", "|---|---|---|---|"]
    for name, m in rows:
        lines.append(
            f"| {name} | {m['rmse_cm']:.1f} | {m['mean_rmse_cm']:.1f} | "
            f"{100 * m['success_rate']:.1f} |"
        )
    return "\n".join(lines) + "\n"


def write_report(metrics: dict[str, Any], example: dict[str, Any], out: Path) -> None:
    """``metrics.json``, ``metrics.md``, ``error_over_time.png`` and ``examples.png``."""
    from pfnets.viz import plot_error_over_time, plot_localization

    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "metrics.json", json.dumps(metrics, indent=1) + "\n")
    atomic_write_text(out / "metrics.md", metrics_markdown(metrics))
    plot_error_over_time(metrics, out / "error_over_time.png")
    if example:
        plot_localization(
            example,
            out / "examples.png",
            title=f"{method_name(metrics)}, {metrics['task']}, K = {metrics['particles']}",
        )
