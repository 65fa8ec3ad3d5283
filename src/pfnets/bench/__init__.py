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
(``fast_train_iteration_s``: the training step of ``configs/pfnet-fast-rgb.yaml``),
:mod:`~pfnets.bench.baselines` (``one_room_s_per_trajectory``: a 100-step one-room
trajectory of the fast PF-net, the HF network and the LSTM network, K = 1,000), and
:mod:`~pfnets.bench.evaluation` (``evaluation``: one-room evaluation on a dataset's
trajectories, projected to the 820 of the ``small`` test split), and
:mod:`~pfnets.bench.pfnet`, PF-net's speed: ``ms_per_particle_step`` keyed by K
(RGB, one observation update plus transition), ``fast_kernel_ms_per_step`` keyed by K
(the fast PF-net's fused numba kernel alone, B = 1) and ``train_iteration_s`` (the
real training step of ``pfnets train``: batch 24, K = 30, one 4-step BPTT
segment, forward, backward and the update), both at the top level of the result.
"""

from __future__ import annotations

from collections.abc import Callable

from pfnets.bench.common import machine_info, time_call

__all__ = ["machine_info", "time_call", "run_bench", "stage_lines", "BENCHMARKS"]

BENCHMARKS: tuple[str, ...] = (
    "pfnet",
    "classical",
    "generation",
    "filtering",
    "realworld",
    "bf16",
    "fast-train",
    "baselines",
    "evaluation",
)


def run_bench(quick: bool = False, only: list[str] | None = None, profile: bool = False) -> dict:
    """Run the benchmarks named in ``only`` (default: all) and return their figures.

    ``profile`` adds the generation benchmark's per-stage times (``generation.stages``).
    """
    names = only or list(BENCHMARKS)
    out: dict = {"machine": machine_info()}
    for name, bench in _RUNS.items():
        if name in names:
            out.update(bench(quick, profile))
    return out


def stage_lines(result: dict) -> list[str]:
    """The generation benchmark's per-stage times (``--profile``) as a table's lines, or
    none when the result has none."""
    stages = result.get("generation", {}).get("stages")
    if not stages:
        return []
    lines = [f"{'stage':<14}{'seconds':>9}{'ms/step':>9}{'share':>7}"]
    for name, row in stages.items():
        lines.append(
            f"{name:<14}{row['seconds']:>9.2f}{row['ms_per_step']:>9.3f}{row['share']:>7.1%}"
        )
    return lines


# Each benchmark's entries of the result: its headline figures at the top level, then
# all its figures under its own key. Each imports its module only when it runs.


def _pfnet(quick: bool, profile: bool) -> dict:
    from pfnets.bench.pfnet import bench_fast_kernel, bench_observation, bench_train_iteration
    from pfnets.localization import PFNetConfig

    obs = bench_observation(repeats=3 if quick else 5)
    fast = bench_observation(
        repeats=3 if quick else 5,
        config=PFNetConfig(map_features="global", observation_width=0.25),
    )
    kernel = bench_fast_kernel(repeats=3 if quick else 5)
    train = bench_train_iteration(repeats=1 if quick else 3)
    return {
        "ms_per_particle_step": obs["ms_per_particle_step"],
        "fast_ms_per_particle_step": fast["ms_per_particle_step"],
        "fast_volume_s": fast["volume_s"],
        "fast_kernel_ms_per_step": kernel["ms_per_step"],
        "train_iteration_s": train["train_iteration_s"],
        "pfnet": {
            "observation": obs,
            "fast_observation": fast,
            "fast_kernel": kernel,
            "train_iteration": train,
        },
    }


def _classical(quick: bool, profile: bool) -> dict:
    from pfnets.bench.classical import bench_classical

    result = bench_classical(repeats=3 if quick else 5)
    return {
        "beam_evals_per_s": result["beam_evals_per_s"],
        "likelihood_field_evals_per_s": result["likelihood_field_evals_per_s"],
        "classical": result,
    }


def _generation(quick: bool, profile: bool) -> dict:
    from pfnets.bench.generation import bench_generation

    return {"generation": bench_generation(houses=2 if quick else 4, profile=profile)}


def _realworld(quick: bool, profile: bool) -> dict:
    from pfnets.bench.realworld import bench_realworld

    result = bench_realworld(scans=60 if quick else 200)
    keys = ("localizer_ms_per_update", "localize_ms_per_scan", "learned_ms_per_update")
    return {**{key: result[key] for key in keys}, "realworld": result}


def _bf16(quick: bool, profile: bool) -> dict:
    from pfnets.bench.pfnet import bench_bf16

    result = bench_bf16(repeats=1 if quick else 2)
    return {"bf16_train_speedup": result["bf16_train_speedup"], "bf16": result}


def _evaluation(quick: bool, profile: bool) -> dict:
    from pfnets.bench.evaluation import bench_evaluation

    result = bench_evaluation(trajectories=16 if quick else 32)
    return {"evaluation": result}


def _fast_train(quick: bool, profile: bool) -> dict:
    from pfnets.bench.pfnet import bench_fast_train

    result = bench_fast_train(repeats=1 if quick else 3)
    return {"fast_train_iteration_s": result["train_iteration_s"], "fast_train": result}


def _baselines(quick: bool, profile: bool) -> dict:
    from pfnets.bench.baselines import bench_baselines

    result = bench_baselines(steps=3 if quick else 10)
    per_trajectory = {name: row["s_per_trajectory"] for name, row in result["one_room"].items()}
    return {"one_room_s_per_trajectory": per_trajectory, "baselines": result}


def _filtering(quick: bool, profile: bool) -> dict:
    from pfnets.bench.filtering import run_benchmarks

    result = run_benchmarks(quick=quick)
    result.pop("machine", None)  # run_bench's own
    return {"filtering": result}


#: The benchmarks by name, in the order they run (so the order of the result's keys).
_RUNS: dict[str, Callable[[bool, bool], dict]] = {
    "pfnet": _pfnet,
    "classical": _classical,
    "generation": _generation,
    "realworld": _realworld,
    "bf16": _bf16,
    "fast-train": _fast_train,
    "baselines": _baselines,
    "evaluation": _evaluation,
    "filtering": _filtering,
}
