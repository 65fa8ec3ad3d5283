"""Single frames of a split, for per-frame training: every step of every trajectory.

Per-frame objectives (an image network regressing the LIDAR-W ranges of the same
step, say) need shuffled frames, not trajectories. :func:`load_frames` reads the
sensors of a split into memory once, one house file after another, in their
stored types (RGB uint8 (N, 3, S, S), depth uint16 millimetres (N, S, S), scans
float32 metres (N, n)): the small preset's 96,000 training frames of RGB, depth
and LIDAR-W take 1.5 GB.

Frames are numbered house by house, trajectory by trajectory, step by step;
``house`` gives each frame's house file index (its position in
:func:`~pfnets.data.dataset.split_files`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from pfnets.data.dataset import split_files
from pfnets.data.files import GENERATION, DatasetError, generation_of, open_house_file
from pfnets.world.sensor_config import SENSOR_NAMES

__all__ = ["Frames", "load_frames", "frame_readings"]


@dataclass
class Frames:
    """The frames of a split, in memory.

    Attributes:
        data: sensor name -> its frames as stored: ``rgb`` (N, 3, S, S) uint8,
            ``depth`` (N, S, S) uint16 millimetres, ``lidar`` / ``lidar_w`` (N, n)
            float32 metres; ``poses`` (N, 3) float32 (x m, y m, theta rad).
        house: (N,) int32, the house file index of each frame.
    """

    data: dict[str, np.ndarray]
    house: np.ndarray

    def __len__(self) -> int:
        return len(self.house)

    def subset(self, index: np.ndarray) -> dict[str, np.ndarray]:
        """The frames ``index`` (M,) of every sensor (copies)."""
        return {name: values[index] for name, values in self.data.items()}


def load_frames(
    root: str | Path,
    split: str,
    sensors: tuple[str, ...],
    max_houses: int | None = None,
    progress: bool = False,
) -> Frames:
    """Read every frame of ``split`` under ``root`` for ``sensors`` (and the poses).

    ``max_houses`` reads only the first houses (None: all). Raises DatasetError for a
    file of another generator than this pfnets' or without a sensor asked for.
    """
    bad = [s for s in sensors if s not in SENSOR_NAMES]
    if bad:
        raise DatasetError(f"sensors: unknown {bad}; expected some of {list(SENSOR_NAMES)}")
    files = split_files(root, split)[:max_houses]
    parts: dict[str, list[np.ndarray]] = {name: [] for name in (*sensors, "poses")}
    houses: list[np.ndarray] = []
    for h, path in enumerate(tqdm(files, desc=f"{split} frames", disable=not progress)):
        with open_house_file(path, tuple(sensors)) as f:
            made_by = generation_of(f)
            if made_by != GENERATION:
                raise DatasetError(
                    f"{path}: houses of generator {made_by}, expected {GENERATION}; "
                    "regenerate the dataset (pfnets data generate)"
                )
            n = 0
            for name in parts:
                values = f[name][()]
                n, t = values.shape[:2]
                values = values.reshape(n * t, *values.shape[2:])
                if name == "depth":  # stored (N, T, 1, S, S)
                    values = values[:, 0]
                parts[name].append(values)
            houses.append(np.full(n * t, h, np.int32))
    data = {name: np.concatenate(values) for name, values in parts.items()}
    return Frames(data, np.concatenate(houses))


def frame_readings(
    data: dict[str, np.ndarray], sensors: tuple[str, ...], device: torch.device | str = "cpu"
) -> dict[str, torch.Tensor]:
    """Stored frames of ``sensors`` (``Frames.subset``) as one step's readings, the way a
    dataset batch gives them to a model: rgb (M, 3, S, S) uint8, depth (M, 1, S, S)
    float metres (stored millimetres), scans (M, n) float32 metres; on ``device``."""
    out: dict[str, torch.Tensor] = {}
    for name in sensors:
        values = torch.from_numpy(data[name]).to(device)
        out[name] = values[:, None].float() / 1000.0 if name == "depth" else values
    return out
