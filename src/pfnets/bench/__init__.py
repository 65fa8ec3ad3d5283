"""Benchmarks (``pfnets bench``): timings of this machine, reported, never asserted.

Each benchmark returns a JSON-able dict; :func:`run_bench` adds the machine,
the torch version and the thread count so that figures can be compared.
Modules (outside the model packages, which they only call):
:mod:`~pfnets.bench.generation` (dataset generation),
:mod:`~pfnets.bench.filtering` (resampling and filter steps at K = 100,000),
:mod:`~pfnets.bench.classical` (``beam_evals_per_s``, ``likelihood_field_evals_per_s``:
particles x beams per second of the classical observation models),
:mod:`~pfnets.bench.realworld` (``localizer_ms_per_update`` by model, log and K, and
``localize_ms_per_scan``, on the shipped Radish laser logs; ``learned_ms_per_update``:
the learned filter at K = 1,000 reading the view ahead or three views),
``bf16`` (``bf16_train_speedup``: the fast recipe's training step in float32 over
bfloat16 autocast, with the CPU's bf16 instruction sets), ``fast-train``
(``fast_train_iteration_s``: the training step of ``configs/pfnet-fast-rgb.yaml``), and
:mod:`~pfnets.bench.pfnet`, PF-net's speed: ``ms_per_particle_step`` keyed by K
(RGB, one observation update plus transition), ``fast_kernel_ms_per_step`` keyed by K
(the fast PF-net's fused numba kernel alone, B = 1) and ``train_iteration_s`` (the
real training step of ``pfnets train``: batch 24, K = 30, one 4-step BPTT
segment, forward, backward and the update), both at the top level of the result.
"""

from __future__ import annotations

from pfnets.bench.common import machine_info, time_call

__all__ = ["machine_info", "time_call", "run_bench", "BENCHMARKS"]

BENCHMARKS: tuple[str, ...] = (
    "pfnet",
    "classical",
    "generation",
    "filtering",
    "realworld",
    "bf16",
    "fast-train",
)


def run_bench(quick: bool = False, only: list[str] | None = None, profile: bool = False) -> dict:
    """Run the benchmarks named in ``only`` (default: all) and return their figures.

    ``profile`` adds the generation benchmark's per-stage times (``generation.stages``).
    """
    names = only or list(BENCHMARKS)
    out: dict = {"machine": machine_info()}
    if "pfnet" in names:
        from pfnets.bench.pfnet import (
            bench_fast_kernel,
            bench_observation,
            bench_train_iteration,
        )
        from pfnets.localization.pfnet import PFNetConfig

        obs = bench_observation(repeats=3 if quick else 5)
        fast = bench_observation(
            repeats=3 if quick else 5,
            config=PFNetConfig(map_features="global", observation_width=0.25),
        )
        kernel = bench_fast_kernel(repeats=3 if quick else 5)
        train = bench_train_iteration(repeats=1 if quick else 3)
        out["ms_per_particle_step"] = obs["ms_per_particle_step"]
        out["fast_ms_per_particle_step"] = fast["ms_per_particle_step"]
        out["fast_volume_s"] = fast["volume_s"]
        out["fast_kernel_ms_per_step"] = kernel["ms_per_step"]
        out["train_iteration_s"] = train["train_iteration_s"]
        out["pfnet"] = {
            "observation": obs,
            "fast_observation": fast,
            "fast_kernel": kernel,
            "train_iteration": train,
        }
    if "classical" in names:
        from pfnets.bench.classical import bench_classical

        result = bench_classical(repeats=3 if quick else 5)
        out["beam_evals_per_s"] = result["beam_evals_per_s"]
        out["likelihood_field_evals_per_s"] = result["likelihood_field_evals_per_s"]
        out["classical"] = result
    if "generation" in names:
        from pfnets.bench.generation import bench_generation

        out["generation"] = bench_generation(houses=2 if quick else 4, profile=profile)
    if "realworld" in names:
        from pfnets.bench.realworld import bench_realworld

        result = bench_realworld(scans=60 if quick else 200)
        out["localizer_ms_per_update"] = result["localizer_ms_per_update"]
        out["localize_ms_per_scan"] = result["localize_ms_per_scan"]
        out["learned_ms_per_update"] = result["learned_ms_per_update"]
        out["realworld"] = result
    if "bf16" in names:
        from pfnets.bench.pfnet import bench_bf16

        result = bench_bf16(repeats=1 if quick else 2)
        out["bf16_train_speedup"] = result["bf16_train_speedup"]
        out["bf16"] = result
    if "fast-train" in names:
        from pfnets.bench.pfnet import bench_fast_train

        result = bench_fast_train(repeats=1 if quick else 3)
        out["fast_train_iteration_s"] = result["train_iteration_s"]
        out["fast_train"] = result
    if "filtering" in names:
        from pfnets.bench.filtering import run_benchmarks

        result = run_benchmarks(quick=quick)
        result.pop("machine", None)
        out["filtering"] = result
    return out
