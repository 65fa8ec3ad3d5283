"""Devices and seeds, shared by training, evaluation and the benchmarks.

Every random draw in pfnets comes from a generator seeded by integers alone
(:func:`seeded_generator`), so a run is reproducible and resumable from its
position: the generator of batch i of epoch e is rebuilt from (seed, e, i).
"""

from __future__ import annotations

import numpy as np
import torch

from pfnets.errors import ConfigError

__all__ = [
    "DEVICES",
    "EPOCH_ORDER_STREAM",
    "FILTER_STREAM",
    "VALIDATION_EPOCH",
    "resolve_device",
    "seeded_generator",
]

#: Stream keys: the last element of a seed key, naming what a stream draws, so that two
#: uses of one seed never share draws. Training's epoch order of trajectories:
EPOCH_ORDER_STREAM = 17
#: Evaluation's filter (transition noise, resampling) of the batch starting at item i:
#: ``seeded_generator(device, seed, i, FILTER_STREAM)``.
FILTER_STREAM = 99
#: The "epoch" of validation batches' keys, apart from every real epoch.
VALIDATION_EPOCH = 10**6

#: Accepted device names.
DEVICES: tuple[str, ...] = ("auto", "cpu", "cuda")


def resolve_device(name: str) -> torch.device:
    """``auto`` -> CUDA when available, else CPU; ``cpu``; ``cuda`` (an error without one)."""
    if name not in DEVICES:
        raise ConfigError(f"device: expected one of {list(DEVICES)}, got {name!r}")
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device: cuda was asked for but torch sees no CUDA device")
    return torch.device(name)


def seeded_generator(device: torch.device | str, *key: int) -> torch.Generator:
    """A torch Generator on ``device`` seeded from the integer ``key`` alone (via SeedSequence)."""
    g = torch.Generator(device=device)
    g.manual_seed(int(np.random.SeedSequence(list(key)).generate_state(1)[0]))
    return g
