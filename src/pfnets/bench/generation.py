"""Dataset generation throughput (``pfnets bench --only generation``)."""

from __future__ import annotations

import tempfile
import time
from dataclasses import replace

__all__ = ["bench_generation"]


def bench_generation(
    houses: int = 4, trajectories_per_house: int = 40, steps: int = 24, workers: int = 2
) -> dict:
    """Dataset generation throughput with every sensor, in trajectory steps per second.

    Makes ``houses`` training houses of ``trajectories_per_house`` trajectories of
    ``steps`` steps (the paper preset holds 225 per house) in a temporary
    directory, with ``workers`` processes, and reports the end-to-end rate
    (house generation, rendering, ray casting, compression and writing).
    """
    from pfnets.data.config import SplitConfig, preset
    from pfnets.data.generate import generate_dataset

    config = replace(
        preset("tiny"),
        train=SplitConfig(houses, houses * trajectories_per_house, steps),
        valid=SplitConfig(0, 0, 1),
        test=SplitConfig(0, 0, 1),
    )
    with tempfile.TemporaryDirectory(prefix="pfnets-bench-") as tmp:
        start = time.perf_counter()
        summary = generate_dataset(tmp, config, seed=12345, workers=workers, progress=False)
        seconds = time.perf_counter() - start
    return {
        "houses": houses,
        "steps": summary["steps"],
        "workers": workers,
        "seconds": round(seconds, 2),
        "steps_per_s": round(summary["steps"] / seconds, 1),
        "bytes_per_step": summary["bytes_per_step"],
        "sensors": list(config.sensors),
    }
