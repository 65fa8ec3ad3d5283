"""Benchmarks of ``pfnets.filtering``: resampling and one filter step at K = 100,000.

Run ``pfnets bench --only filtering`` (or ``python -m pfnets.bench.filtering
[--quick]``); it prints JSON. :func:`run_benchmarks` returns the same dictionary.
Times are wall-clock medians over repeated calls after a warm-up, on the CPU
with torch's current thread count; "ns_per_particle" divides by B * K.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

import torch

from pfnets.bench.common import machine_info, time_call
from pfnets.filtering import Belief, ParticleFilter, resampling

BATCH = 8
PARTICLES = 100_000
STATE_DIM = 3


def _per_particle(timing: dict[str, float], batch: int, particles: int) -> dict[str, Any]:
    return {
        **timing,
        "batch": batch,
        "particles": particles,
        "ns_per_particle": timing["median_s"] / (batch * particles) * 1e9,
    }


def random_belief(batch: int, particles: int, seed: int = 0) -> Belief:
    g = torch.Generator().manual_seed(seed)
    states = torch.randn(batch, particles, STATE_DIM, generator=g)
    return Belief(states, torch.randn(batch, particles, generator=g))


def bench_resampler(
    resampler: resampling.Resampler, batch: int, particles: int, repeats: int
) -> dict[str, Any]:
    """Time ``resampler(belief)`` for a random float32 belief (B, K, 3)."""
    belief = random_belief(batch, particles)
    g = torch.Generator().manual_seed(1)
    return _per_particle(time_call(lambda: resampler(belief, g), repeats), batch, particles)


def random_walk_filter(scale: float = 0.1, seed: int = 2) -> ParticleFilter:
    """Random-walk transition and Gaussian observation of the full state, resampling every step."""
    g = torch.Generator().manual_seed(seed)

    def transition(states: torch.Tensor, control: torch.Tensor) -> torch.Tensor:
        noise = torch.randn(states.shape, generator=g, dtype=states.dtype)
        return states + control[:, None, :] + scale * noise

    def observation(states: torch.Tensor, observed: torch.Tensor) -> torch.Tensor:
        return -0.5 * ((states - observed[:, None, :]) / 0.5).square().sum(-1)

    return ParticleFilter(transition, observation, resampler=resampling.Systematic())


def bench_filter_step(batch: int, particles: int, repeats: int) -> dict[str, Any]:
    """Time one ``step`` (predict, update, systematic resampling) of :func:`random_walk_filter`."""
    pf = random_walk_filter()
    belief = random_belief(batch, particles)
    control = torch.full((batch, STATE_DIM), 0.1)
    observed = torch.zeros(batch, STATE_DIM)
    g = torch.Generator().manual_seed(3)
    with torch.no_grad():
        timing = time_call(lambda: pf.step(belief, control, observed, generator=g), repeats)
    return _per_particle(timing, batch, particles)


def run_benchmarks(quick: bool = False) -> dict[str, Any]:
    """Run every benchmark; ``quick`` takes fewer repeats (same sizes). JSON-able."""
    repeats = 3 if quick else 15
    sizes = {"batch": BATCH, "particles": PARTICLES}
    resamplers: dict[str, resampling.Resampler] = {
        "systematic": resampling.Systematic(),
        "multinomial": resampling.Multinomial(),
        "stratified": resampling.Stratified(),
        "residual": resampling.Residual(),
        "soft_0.5": resampling.Soft(0.5),
    }
    return {
        "machine": machine_info(),
        "quick": quick,
        "resampling": {
            name: bench_resampler(r, repeats=repeats, **sizes) for name, r in resamplers.items()
        },
        "filter_step": bench_filter_step(repeats=repeats, **sizes),
        "filter_step_single_sequence": bench_filter_step(1, PARTICLES, repeats),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats")
    args = parser.parse_args()
    print(json.dumps(run_benchmarks(quick=args.quick), indent=2))


if __name__ == "__main__":
    main()
