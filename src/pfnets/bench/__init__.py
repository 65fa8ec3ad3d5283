"""Benchmarks (``pfnets bench``): timings of this machine, reported, never asserted.

Each benchmark returns a JSON-able dict; :func:`run_bench` adds the machine,
the torch version and the thread count so that figures can be compared.
Modules: :mod:`~pfnets.bench.generation` (dataset generation),
:mod:`~pfnets.bench.filtering` (resampling and filter steps at K = 100,000).
"""

from __future__ import annotations

from pfnets.bench.common import machine_info, time_call

__all__ = ["machine_info", "time_call", "run_bench", "BENCHMARKS"]

BENCHMARKS: tuple[str, ...] = ("generation", "filtering")


def run_bench(quick: bool = False, only: list[str] | None = None) -> dict:
    """Run the benchmarks named in ``only`` (default: all) and return their figures."""
    names = only or list(BENCHMARKS)
    out: dict = {"machine": machine_info()}
    if "generation" in names:
        from pfnets.bench.generation import bench_generation

        out["generation"] = bench_generation(houses=2 if quick else 4)
    if "filtering" in names:
        from pfnets.bench.filtering import run_benchmarks

        result = run_benchmarks(quick=quick)
        result.pop("machine", None)
        out["filtering"] = result
    return out
