"""Timings of the learned filters on the one-room task: reported, never asserted.

:func:`bench_baselines`: seconds a one-room trajectory of 100 steps would take for the
fast PF-net, the histogram-filter network (``hf-net``, exact and pruned) and the LSTM
network (``lstm-net``), each untrained (its cost does not depend on its weights) on
the same random maps (:func:`~pfnets.bench.pfnet.random_map`, 14 m x 14 m at 2 cm),
readings and initial beliefs: K = 1,000 particles uniform over a 4 m x 4 m room and
all headings, the paper's one-room setting, in batches of ``batch`` trajectories as
``pfnets evaluate`` filters them (its default, 8). ``steps`` filter steps are timed
(the first, which builds the maps' feature volumes, is timed apart as ``setup_s``)
and scaled to 100 steps of one trajectory. The evaluation's aim for the paper's
tables: all 820 one-room test trajectories in 5 minutes, 0.37 s a trajectory.
"""

from __future__ import annotations

import time
from typing import Any, cast

import torch

from pfnets.bench.pfnet import random_map, random_observation
from pfnets.filtering import Belief
from pfnets.localization import FilterSettings, open_model

__all__ = ["bench_baselines", "ONE_ROOM_BUDGET_S"]

#: Seconds per one-room trajectory that evaluate all 820 in 5 minutes.
ONE_ROOM_BUDGET_S = 300.0 / 820

#: The rows: (name, kind, config overrides).
_ROWS: tuple[tuple[str, str, dict[str, Any]], ...] = (
    ("pfnet-fast", "pfnet-fast", {}),
    ("hf-net", "hf-net", {}),
    ("hf-net, prune 1e-9", "hf-net", {"prune": 1e-9}),
    ("lstm-net", "lstm-net", {}),
)


def _room_belief(batch: int, particles: int, seed: int) -> Belief:
    """K poses uniform over the room [5, 9] m x [5, 9] m and all headings: (B, K, 3)."""
    g = torch.Generator().manual_seed(seed)
    xy = 5.0 + 4.0 * torch.rand(batch, particles, 2, generator=g)
    theta = (torch.rand(batch, particles, 1, generator=g) * 2 - 1) * torch.pi
    return Belief(torch.cat([xy, theta], -1))


def bench_baselines(
    steps: int = 10,
    particles: int = 1000,
    sensor: str = "lidar_w",
    batch: int = 8,
    seed: int = 0,
) -> dict[str, Any]:
    """Per row: ``s_per_trajectory`` (100 steps, scaled from ``steps`` timed ones),
    ``setup_s`` (the first step) and whether it is within :data:`ONE_ROOM_BUDGET_S`."""
    maps = random_map(batch, 700, seed=seed)
    readings = random_observation(sensor, batch, steps + 1, seed=seed)
    # 0.3 m forward and 5 degrees left per step: the belief moves as on a walk.
    controls = torch.tensor([0.3, 0.0, 0.087]).expand(batch, steps + 1, 3).contiguous()
    settings = FilterSettings(transition_noise=(0.04, 0.087))
    rows: dict[str, Any] = {}
    for name, kind, overrides in _ROWS:
        model = open_model(kind, fresh=True, sensor=sensor, **overrides).eval()
        generator = torch.Generator().manual_seed(seed)
        with torch.no_grad():
            pf = model.particle_filter(maps, settings, generator)
            tick = time.perf_counter()
            out = pf.run(
                _room_belief(batch, particles, seed),
                controls[:, :1],
                model.observations({k: v[:, :1] for k, v in readings.items()}),
                generator=generator,
                return_beliefs=True,
            )
            setup = time.perf_counter() - tick
            beliefs = cast(list[Belief], out.beliefs)  # return_beliefs: a list
            tick = time.perf_counter()
            pf.run(
                beliefs[-1],
                controls[:, 1:],
                model.observations({k: v[:, 1:] for k, v in readings.items()}),
                t0=1,
                generator=generator,
            )
            per_step = (time.perf_counter() - tick) / (steps * batch)
        rows[name] = {
            "s_per_trajectory": round(100 * per_step, 3),
            "setup_s": round(setup, 3),
            "within_budget": 100 * per_step <= ONE_ROOM_BUDGET_S,
        }
    return {
        "sensor": sensor,
        "particles": particles,
        "timed_steps": steps,
        "batch": batch,
        "budget_s_per_trajectory": round(ONE_ROOM_BUDGET_S, 3),
        "one_room": rows,
        "threads": torch.get_num_threads(),
    }
