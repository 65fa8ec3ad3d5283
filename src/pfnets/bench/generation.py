"""Dataset generation throughput (``pfnets bench --only generation``)."""

from __future__ import annotations

import tempfile
import time
from dataclasses import replace

__all__ = ["bench_generation"]


def bench_generation(
    houses: int = 4,
    trajectories_per_house: int = 40,
    steps: int = 24,
    workers: int = 2,
    profile: bool = False,
) -> dict:
    """Dataset generation throughput with every sensor, in trajectory steps per second.

    Makes ``houses`` training houses of ``trajectories_per_house`` trajectories of
    ``steps`` steps (the paper preset holds 225 per house) in a temporary
    directory, with ``workers`` processes, and reports the end-to-end rate
    (house generation, rendering, ray casting, compression and writing).

    ``profile`` adds ``stages``: for each stage of :func:`~pfnets.data.generate.generate_unit`
    its ``seconds`` (summed over the workers), ``ms_per_step`` and ``share`` of the
    workers' time; ``other`` is what no stage covers (the trajectory loop itself,
    the workers' start-up).
    """
    from pfnets.data.config import SplitConfig, preset
    from pfnets.data.generate import generate_dataset
    from pfnets.timing import StageTimes

    config = replace(
        preset("tiny"),
        train=SplitConfig(houses, houses * trajectories_per_house, steps),
        valid=SplitConfig(0, 0, 1),
        test=SplitConfig(0, 0, 1),
    )
    with tempfile.TemporaryDirectory(prefix="pfnets-bench-") as tmp:
        start = time.perf_counter()
        times = StageTimes() if profile else None
        summary = generate_dataset(
            tmp, config, seed=12345, workers=workers, progress=False, times=times
        )
        seconds = time.perf_counter() - start
    result = {
        "houses": houses,
        "steps": summary["steps"],
        "workers": workers,
        "seconds": round(seconds, 2),
        "steps_per_s": round(summary["steps"] / seconds, 1),
        "bytes_per_step": summary["bytes_per_step"],
        "sensors": list(config.sensors),
    }
    if times is not None:
        result["stages"] = _stage_table(times.seconds, seconds * min(workers, houses), summary)
    return result


def _stage_table(stages: dict[str, float], busy: float, summary: dict) -> dict:
    """Each stage's seconds, ms per step and share of ``busy`` (the workers' seconds)."""
    table = dict(stages)
    table["other"] = max(0.0, busy - sum(stages.values()))
    steps = max(1, summary["steps"])
    return {
        name: {
            "seconds": round(s, 3),
            "ms_per_step": round(1000 * s / steps, 3),
            "share": round(s / busy, 3) if busy > 0 else 0.0,
        }
        for name, s in table.items()
    }
