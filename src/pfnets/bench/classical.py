"""Timings of the classical observation models: particle-beam evaluations per second.

One observation update of K particles against one scan of the simulated LIDAR
(54 beams) on a generated house's walls-only map (B = 1), the beam model with its
ray casting included, the likelihood field with its distance lookups; the map's distance transforms
(computed once per map, when the model is bound) are timed apart as
``bind_ms``. Particles are uniform over the house's free floor, headings
uniform; the scan is a real ray cast from a free pose. Reported, never asserted.
"""

from __future__ import annotations

import math
from functools import partial
from typing import Any

import numpy as np
import torch

from pfnets.bench.common import time_call
from pfnets.world.sensor_config import SensorConfig

__all__ = ["bench_classical"]

#: The simulated LIDAR's beam count (the scans the benchmark scores).
BEAMS = SensorConfig.lidar_beams


def _house_maps(seed: int) -> tuple[Any, Any]:
    from pfnets.localization import MapBatch
    from pfnets.world.floorplan import generate_floorplan
    from pfnets.world.house_maps import FreeSpace, rasterize

    plan = generate_floorplan(seed)
    m = rasterize(plan)
    h, w = m.walls.shape
    maps = MapBatch(
        torch.from_numpy(m.walls[None, None].astype(np.float32)),
        torch.tensor([[h, w]]),
        torch.tensor([m.resolution]),
        torch.tensor([m.origin], dtype=torch.float32),
    )
    return maps, FreeSpace.from_plan(plan)


def bench_classical(
    ks: tuple[int, ...] = (1000, 10000), repeats: int = 5, seed: int = 0
) -> dict[str, Any]:
    """``beam_evals_per_s`` and ``likelihood_field_evals_per_s`` (particles x beams per
    second, median over ``repeats``) keyed by K, the largest K's at the top level."""
    from pfnets.localization.classical import BeamModelPF, LikelihoodFieldPF

    maps, free = _house_maps(seed)
    rng = np.random.default_rng(seed)
    out: dict[str, Any] = {"map_pixels": list(maps.map.shape[-2:]), "beams": BEAMS}
    for name, cls in (("beam", BeamModelPF), ("likelihood_field", LikelihoodFieldPF)):
        model = cls()
        bind = time_call(partial(model.observation_model, maps), 3, 1)
        observe = model.observation_model(maps)
        rates: dict[int, float] = {}
        for k in ks:
            xy = free.sample(rng, k)
            states = torch.tensor(
                np.concatenate([xy, rng.uniform(-math.pi, math.pi, (k, 1))], 1)[None],
                dtype=torch.float32,
            )
            scan = torch.from_numpy(rng.uniform(0.5, 10.0, (1, BEAMS)).astype(np.float32))
            timing = time_call(partial(observe, states, {"lidar_w": scan}), repeats, 2)
            rates[k] = round(k * BEAMS / timing["median_s"])
        out[name] = {"evals_per_s": rates, "bind_ms": round(1000 * bind["median_s"], 1)}
        out[f"{name}_evals_per_s"] = rates[max(ks)]
    out["torch_threads"] = torch.get_num_threads()
    import numba

    out["numba_threads"] = numba.get_num_threads()
    return out
