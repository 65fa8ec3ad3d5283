"""run_bench's assembly of the benchmarks' figures (the benchmarks themselves stubbed)."""

from __future__ import annotations

import pytest

import pfnets.bench
from pfnets.bench import BENCHMARKS, run_bench


@pytest.fixture
def stubbed(monkeypatch) -> list[tuple[str, dict]]:
    """Every benchmark replaced by a stub that records its call and returns its kwargs."""
    calls: list[tuple[str, dict]] = []

    def stub(module: str, name: str, extra: dict) -> None:
        def run(**kwargs):
            calls.append((name, kwargs))
            return {**extra, "called_with": kwargs}

        monkeypatch.setattr(f"pfnets.bench.{module}.{name}", run)

    stub("pfnet", "bench_observation", {"ms_per_particle_step": 1.0, "volume_s": 2.0})
    stub("pfnet", "bench_fast_kernel", {"ms_per_step": 3.0})
    stub("pfnet", "bench_train_iteration", {"train_iteration_s": 4.0})
    stub("pfnet", "bench_bf16", {"bf16_train_speedup": 5.0})
    stub("pfnet", "bench_fast_train", {"train_iteration_s": 6.0})
    stub("classical", "bench_classical", {"beam_evals_per_s": 7, "likelihood_field_evals_per_s": 8})
    stub("generation", "bench_generation", {})
    names = ("localizer_ms_per_update", "localize_ms_per_scan", "learned_ms_per_update")
    stub("realworld", "bench_realworld", dict.fromkeys(names, 9.0))
    stub("filtering", "run_benchmarks", {"machine": "dropped"})
    stub("baselines", "bench_baselines", {"one_room": {"hf-net": {"s_per_trajectory": 10.0}}})
    stub("evaluation", "bench_evaluation", {"one_room": {}})
    monkeypatch.setattr(pfnets.bench, "machine_info", lambda: {"cpu": "stub"})
    return calls


def test_every_benchmark_in_its_order(stubbed):
    out = run_bench(quick=True, profile=True)
    assert list(out) == [
        "machine",
        "ms_per_particle_step",
        "fast_ms_per_particle_step",
        "fast_volume_s",
        "fast_kernel_ms_per_step",
        "train_iteration_s",
        "pfnet",
        "beam_evals_per_s",
        "likelihood_field_evals_per_s",
        "classical",
        "generation",
        "localizer_ms_per_update",
        "localize_ms_per_scan",
        "learned_ms_per_update",
        "realworld",
        "bf16_train_speedup",
        "bf16",
        "fast_train_iteration_s",
        "fast_train",
        "one_room_s_per_trajectory",
        "baselines",
        "evaluation",
        "filtering",
    ]
    assert list(out["pfnet"]) == [
        "observation",
        "fast_observation",
        "fast_kernel",
        "train_iteration",
    ]
    assert out["fast_train_iteration_s"] == 6.0 and out["train_iteration_s"] == 4.0
    assert out["generation"] == {"called_with": {"houses": 2, "profile": True}}
    assert out["filtering"] == {"called_with": {"quick": True}}
    assert [name for name, _ in stubbed] == [
        "bench_observation",
        "bench_observation",
        "bench_fast_kernel",
        "bench_train_iteration",
        "bench_classical",
        "bench_generation",
        "bench_realworld",
        "bench_bf16",
        "bench_fast_train",
        "bench_baselines",
        "bench_evaluation",
        "run_benchmarks",
    ]
    assert out["one_room_s_per_trajectory"] == {"hf-net": 10.0}
    assert out["baselines"]["called_with"] == {"steps": 3}
    assert out["evaluation"]["called_with"] == {"trajectories": 16}


def test_only_the_named_benchmarks(stubbed):
    out = run_bench(only=["generation", "bf16"])
    assert list(out) == ["machine", "generation", "bf16_train_speedup", "bf16"]
    assert out["generation"]["called_with"] == {"houses": 4, "profile": False}
    assert [kwargs for _, kwargs in stubbed] == [{"houses": 4, "profile": False}, {"repeats": 2}]


def test_every_listed_benchmark_runs(stubbed):
    for name in BENCHMARKS:
        assert len(run_bench(only=[name])) > 1, name


def test_the_evaluation_benchmark_says_when_it_has_no_data(tmp_path):
    from pfnets.bench.evaluation import bench_evaluation

    out = bench_evaluation(tmp_path / "none")
    assert "no " in out["skipped"] and "pfnets data generate" in out["skipped"]
