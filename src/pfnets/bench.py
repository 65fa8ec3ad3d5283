"""Benchmarks (``pfnets bench``): timings of this machine, reported, never asserted.

Each benchmark returns a JSON-able dict; :func:`run_bench` adds the machine,
the torch version and the thread count so that figures can be compared.
"""

from __future__ import annotations

import os
import platform
import tempfile
import time
from dataclasses import replace

__all__ = ["machine_info", "bench_generation", "run_bench"]


def machine_info() -> dict:
    """CPU model, core count, Python, torch version and torch's thread count."""
    import torch

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
    }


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


def run_bench(quick: bool = False, only: list[str] | None = None) -> dict:
    """Run the benchmarks named in ``only`` (default: all) and return their figures."""
    names = only or ["generation", "filtering"]
    out: dict = {"machine": machine_info()}
    if "generation" in names:
        out["generation"] = bench_generation(houses=2 if quick else 4)
    if "filtering" in names:
        from pfnets.filtering.bench import bench_filtering

        out["filtering"] = bench_filtering(quick=quick)
    return out
