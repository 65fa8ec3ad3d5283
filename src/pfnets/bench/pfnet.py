"""Timings of PF-net on this machine: reported, never asserted.

- :func:`bench_observation`: milliseconds per particle per filter step, for one
  observation-model evaluation (local maps, map branch, joint layers; the
  observation branch once) plus one transition, B = 1, on a realistic map.
- :func:`bench_train_iteration`: seconds for one training iteration of the
  paper's setting, timed on the real training step
  (:func:`pfnets.training.run_batch`): batch 24, K = 30, one 4-step BPTT segment,
  the tracking belief, the model's filter (no resampling), the configured
  objectives plus the L2 penalty, backward and one RMSProp update;
  :func:`bench_fast_train` the same step with the fast RGB recipe's settings
  (``pfnets bench --only fast-train``).
- :func:`bench_fast_kernel`: milliseconds per filter step of the fast PF-net's fused
  numba kernel alone (window reads, joint layer, pool, dense; B = 1), keyed by K.

Each figure is the median of ``repeats`` timed runs after warm-up runs (the
minimum is reported too: on a shared machine it is the better estimate of what
the code costs). Random inputs with fixed seeds; the network is untrained, which
does not change its cost.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import replace
from functools import partial
from typing import Any, cast

import torch

from pfnets.bench.common import cpuinfo_field, time_call
from pfnets.localization import (
    BoundFastObservation,
    FilterSettings,
    MapBatch,
    PFNetConfig,
    build_pfnet,
)
from pfnets.world.house_maps import MapConfig
from pfnets.world.sensor_config import SensorConfig

__all__ = [
    "bench_observation",
    "bench_train_iteration",
    "bench_fast_train",
    "bench_fast_kernel",
    "FAST_RGB_TRAIN",
    "random_map",
    "random_observation",
]


def random_map(batch: int, side: int, channels: int = 1, seed: int = 0) -> MapBatch:
    """A batch of ``side`` x ``side`` maps at 2 cm: a grid of 10 cm walls 3 m apart, plus clutter.

    Map (B, C, side, side), origin (0, 0).
    """
    g = torch.Generator().manual_seed(seed)
    m = (torch.rand(batch, channels, side, side, generator=g) < 0.002).float()
    m[:, 0, ::150, :] = 1
    for offset in range(5):  # walls 5 pixels (10 cm) thick
        m[:, 0, offset::150, :] = 1
        m[:, 0, :, offset::150] = 1
    return MapBatch(
        m,
        torch.tensor([[side, side]] * batch),
        torch.full((batch,), MapConfig.resolution),
        torch.zeros(batch, 2),
    )


def random_observation(
    sensor: str, batch: int, steps: int | None = None, seed: int = 0
) -> dict[str, torch.Tensor]:
    """Random readings of ``sensor`` with the dataset's keys; (B, ...) or (B, T, ...)."""
    g = torch.Generator().manual_seed(seed)
    lead = (batch,) if steps is None else (batch, steps)
    out: dict[str, torch.Tensor] = {}
    if sensor in ("rgb", "rgbd"):
        out["rgb"] = torch.randint(0, 256, (*lead, 3, 56, 56), generator=g, dtype=torch.uint8)
    if sensor in ("depth", "rgbd"):
        out["depth"] = torch.rand(*lead, 1, 56, 56, generator=g) * 10.0
    if sensor in ("lidar", "lidar_w"):
        out[sensor] = 0.5 + torch.rand(*lead, SensorConfig.lidar_beams, generator=g) * 9.5
    return out


@contextmanager
def _threads(threads: int | None) -> Iterator[None]:
    """Run with ``threads`` intra-op threads (None: leave torch's setting), then restore."""
    before = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _time(fn: Callable[[], Any], repeats: int, warmup: int) -> tuple[float, float]:
    """(median, min) seconds of ``fn()`` over ``repeats`` runs after ``warmup`` runs."""
    timing = time_call(fn, repeats, warmup)
    return timing["median_s"], timing["min_s"]


def _uniform_states(batch: int, particles: int, extent: float, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    scale = torch.tensor([extent, extent, 2 * math.pi])
    return torch.rand(batch, particles, 3, generator=g) * scale - torch.tensor([0, 0, math.pi])


def bench_observation(
    ks: Sequence[int] = (300, 1000, 3000),
    sensor: str = "rgb",
    map_side: int = 800,
    repeats: int = 5,
    warmup: int = 2,
    config: PFNetConfig | None = None,
    seed: int = 0,
    threads: int | None = None,
) -> dict[str, Any]:
    """Milliseconds per particle per step of the observation model plus the transition.

    B = 1, a ``map_side``-pixel square map at 2 cm (800: 16 m x 16 m), particles
    uniform over it, ``torch.inference_mode``. Returns ``ms_per_particle_step``
    (median) and ``ms_per_particle_step_min`` keyed by K, ``transition_ms`` per
    step, the settings and the thread count (``threads``: set it for the run).
    For the global map-feature variant (``config.map_features="global"``) the
    per-map feature volume is timed apart (``volume_s``, once per map) and the
    steps read it (the numba kernel, as in evaluation).
    """
    with _threads(threads):
        return _bench_observation(ks, sensor, map_side, repeats, warmup, config, seed)


def _bench_observation(
    ks: Sequence[int],
    sensor: str,
    map_side: int,
    repeats: int,
    warmup: int,
    config: PFNetConfig | None,
    seed: int,
) -> dict[str, Any]:

    config = replace(config or PFNetConfig(), sensor=sensor, sigma_t=0.04, sigma_r=0.087)
    torch.manual_seed(seed)
    net = build_pfnet(config).eval()
    maps = random_map(1, map_side, config.map_channel_count, seed)
    observation = random_observation(sensor, 1, seed=seed)
    control = torch.tensor([[0.3, 0.0, 0.1]])
    median: dict[int, float] = {}
    best: dict[int, float] = {}
    transition: dict[int, float] = {}
    volume_s = None
    with torch.inference_mode():
        bound = net.observation_model(maps)
        if isinstance(bound, BoundFastObservation):  # map_features "global"
            # Once per map (not per step): timed apart, then cached for the steps.
            volume_s = _time(lambda: bound.compute_volume(), 2, 1)[0]
            bound.volume()
        move = net.transition_model(FilterSettings())
        for k in ks:
            states = _uniform_states(1, k, map_side * MapConfig.resolution, seed)

            def step(states: torch.Tensor = states) -> torch.Tensor:
                return bound(move(states, control), observation)

            med, low = _time(step, repeats, warmup)
            median[k], best[k] = 1e3 * med / k, 1e3 * low / k
            transition[k] = 1e3 * _time(partial(move, states, control), 5, 1)[0]
    return {
        "sensor": sensor,
        "map_mode": config.map_mode,
        "map_pixels": [map_side, map_side],
        "batch": 1,
        "ms_per_particle_step": {k: round(v, 4) for k, v in median.items()},
        "ms_per_particle_step_min": {k: round(v, 4) for k, v in best.items()},
        "transition_ms": {k: round(v, 3) for k, v in transition.items()},
        "chunk_size": config.chunk_size,
        "map_features": config.map_features,
        "orientation_bins": config.orientation_bins,
        "volume_s": None if volume_s is None else round(volume_s, 3),
        "torch_threads": torch.get_num_threads(),
    }


def bench_fast_kernel(
    ks: Sequence[int] = (1000, 3000),
    map_side: int = 800,
    repeats: int = 5,
    warmup: int = 2,
    seed: int = 0,
) -> dict[str, Any]:
    """Milliseconds per step of :func:`~pfnets.localization.fast_kernels.fast_log_likelihood`
    alone: the fast PF-net's per-particle work at evaluation (B = 1, ``map_side``-pixel
    map at 2 cm, particles uniform over it, 16 heading bins; the volume and the
    observation features computed before, as a filter step finds them).

    Returns ``ms_per_step`` (median) and ``ms_per_step_min`` keyed by K, and numba's
    thread count (``NUMBA_NUM_THREADS``).
    """
    import numba

    from pfnets.localization.fast_kernels import fast_log_likelihood

    config = PFNetConfig(map_features="global", observation_width=0.25, sensor="rgb")
    torch.manual_seed(seed)
    net = build_pfnet(config).eval()
    median: dict[int, float] = {}
    best: dict[int, float] = {}
    with torch.inference_mode():
        # The fast kind's bound model (map_features="global").
        bound = cast(
            BoundFastObservation,
            net.observation_model(random_map(1, map_side, config.map_channel_count, seed)),
        )
        volume = bound.volume()
        features = bound.model.observation_features(random_observation("rgb", 1, seed=seed))
        for k in ks:
            states = _uniform_states(1, k, map_side * MapConfig.resolution, seed)
            args = bound.model.kernel_arguments(volume, states, features)
            med, low = _time(partial(fast_log_likelihood, *args), repeats, warmup)
            median[k], best[k] = 1e3 * med, 1e3 * low
    return {
        "map_pixels": [map_side, map_side],
        "batch": 1,
        "orientation_bins": config.orientation_bins,
        "ms_per_step": {k: round(v, 3) for k, v in median.items()},
        "ms_per_step_min": {k: round(v, 3) for k, v in best.items()},
        "numba_threads": numba.get_num_threads(),
    }


def bench_train_iteration(
    batch: int = 24,
    particles: int = 30,
    steps: int = 4,
    sensor: str = "rgb",
    map_side: int = 500,
    repeats: int = 3,
    warmup: int = 1,
    config: PFNetConfig | None = None,
    seed: int = 0,
    threads: int | None = None,
    amp: bool = False,
    train: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Seconds per training iteration of ``pfnets train``'s own step (see the module).

    ``batch`` trajectories of ``steps`` steps (one BPTT segment of ``steps``) on
    ``map_side``-pixel maps (500: 10 m x 10 m), K = ``particles``, the paper's
    recipe otherwise (:class:`~pfnets.training.TrainConfig` defaults: no
    resampling, zero transition noise, loss eq. 9 plus L2), or with the
    :class:`~pfnets.training.TrainConfig` fields of ``train`` (e.g. objectives).
    ``threads``: set for the run. ``amp``: the step under bfloat16 autocast on the CPU.
    """
    with _threads(threads):
        return _bench_train_iteration(
            batch, particles, steps, sensor, map_side, repeats, warmup, config, seed, amp,
            dict(train or {}),
        )  # fmt: skip


def _bench_train_iteration(
    batch: int,
    particles: int,
    steps: int,
    sensor: str,
    map_side: int,
    repeats: int,
    warmup: int,
    config: PFNetConfig | None,
    seed: int,
    amp: bool,
    train: dict[str, Any],
) -> dict[str, Any]:
    from pfnets.runtime import seeded_generator
    from pfnets.training import TrainConfig, build_model, optimizer_step, run_batch

    model_config = replace(config or PFNetConfig(), sensor=sensor)
    train_config = TrainConfig(
        model=model_config, batch_size=batch, particles=particles, bptt_steps=steps, seed=seed
    )
    train_config = replace(train_config, **train)
    torch.manual_seed(seed)
    net = build_model(train_config).train()
    optimizer = torch.optim.RMSprop(
        net.parameters(), lr=train_config.lr, alpha=train_config.rmsprop_decay, eps=1e-10
    )
    update = optimizer_step(net, optimizer, train_config.l2)
    extent = map_side * MapConfig.resolution
    odometry = torch.zeros(batch, steps, 3)
    odometry[..., 0] = 0.3
    data = {
        **random_map(batch, map_side, model_config.map_channel_count, seed).as_batch(),
        **random_observation(sensor, batch, steps, seed),
        "poses": _uniform_states(batch, steps, extent, seed),
        "odometry": odometry,
    }

    def iteration() -> None:
        with torch.autocast("cpu", torch.bfloat16, enabled=amp):
            run_batch(net, data, train_config, seeded_generator("cpu", seed), step=update)

    med, low = _time(iteration, repeats, warmup)
    return {
        "sensor": sensor,
        "batch": batch,
        "particles": particles,
        "steps": steps,
        "bptt_steps": train_config.bptt_steps,
        "objectives": list(train_config.objectives),
        "l2": train_config.l2,
        "map_pixels": [map_side, map_side],
        "train_iteration_s": round(med, 3),
        "train_iteration_s_min": round(low, 3),
        "torch_threads": torch.get_num_threads(),
        "bf16_autocast": amp,
    }


#: The training settings of ``configs/pfnet-fast-rgb.yaml`` beside batch, K and segment
#: length: the fast recipe's objectives (the paper's loss and obs_nce) and its optimizer.
FAST_RGB_TRAIN: dict[str, Any] = {
    "objectives": ("pose_mse", "obs_nce"),
    "nce_near": 32,
    "nce_far": 32,
    "nce_sigma_xy": 0.5,
    "nce_sigma_theta_deg": 30.0,
    "lr": 5.0e-4,
    "rmsprop_decay": 0.9,
    "l2": 4.0e-6,
    "init_sigma_xy": 0.3,
    "init_sigma_theta_deg": 30.0,
}


def bench_fast_train(repeats: int = 3) -> dict[str, Any]:
    """The fast RGB recipe's training step as ``configs/pfnet-fast-rgb.yaml`` sets it:
    batch 8, K = 30, one 24-step segment, ``pose_mse`` + ``obs_nce`` (32 near, 32 far
    poses), 16 heading bins, observation width 0.25, on 10 m maps."""
    config = PFNetConfig(map_features="global", orientation_bins=16, observation_width=0.25)
    return bench_train_iteration(
        batch=8, particles=30, steps=24, config=config, repeats=repeats, train=FAST_RGB_TRAIN
    )


def cpu_bf16_features() -> list[str]:
    """This CPU's instruction sets for bfloat16 arithmetic (``/proc/cpuinfo`` flags
    ``avx512_bf16``, ``amx_bf16``, ``amx_tile``); empty: bf16 is emulated in fp32."""
    flags = set((cpuinfo_field("flags") or "").split())
    return [name for name in ("avx512_bf16", "amx_bf16", "amx_tile") if name in flags]


def bench_bf16(repeats: int = 2, sensor: str = "depth") -> dict[str, Any]:
    """The fast recipe's training step (batch 8, K = 30, one 8-step segment, 10 m
    map) in float32 and under bfloat16 autocast: ``bf16_train_speedup`` is
    float32 seconds over bf16 seconds (> 1: bf16 is faster)."""
    config = PFNetConfig(map_features="global", observation_width=0.25)
    runs = {
        name: bench_train_iteration(
            batch=8, steps=8, sensor=sensor, config=config, repeats=repeats, amp=amp
        )
        for name, amp in (("float32", False), ("bfloat16", True))
    }
    speedup = runs["float32"]["train_iteration_s"] / runs["bfloat16"]["train_iteration_s"]
    return {
        "cpu_bf16_features": cpu_bf16_features(),
        "bf16_train_speedup": round(speedup, 3),
        **runs,
    }
