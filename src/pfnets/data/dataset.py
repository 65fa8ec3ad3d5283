"""Read trajectory datasets as a PyTorch Dataset that streams from the HDF5 files.

Only an index (file, trajectory, first step) lives in memory; each item reads
its own slices from disk, and each house's map is read once per worker and
kept in a small cache. File handles are opened lazily in the process that
reads (so ``DataLoader`` workers never share an h5py handle across a fork):
maps and handles live in per-process caches (:class:`~pfnets.data.cache.ProcessCache`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch

from pfnets.data.beliefs import BELIEF_SUPPORTS, DEFAULT_SUPPORT, TASKS, initial_particles
from pfnets.data.cache import ProcessCache
from pfnets.data.config import SPLITS
from pfnets.data.files import GENERATION, DatasetError, generation_of, open_house_file
from pfnets.data.layout import HOUSE_GLOB, house_files
from pfnets.errors import ConfigError, check_count
from pfnets.world.house_maps import (
    MAP_CHANNELS,
    ROBOT_RADIUS,
    FreeSpace,
    map_channel_count,
    room_type_planes,
)
from pfnets.world.plan import FloorPlan
from pfnets.world.sensors import SENSOR_NAMES

__all__ = [
    "TrajectoryDataset",
    "MAP_CHANNELS",
    "BELIEF_ROBOT_RADIUS",
    "BELIEF_RESOLUTION",
    "collate_trajectories",
    "split_files",
]


def split_files(root: str | Path, split: str) -> list[Path]:
    """The house files of ``split`` under ``root``, sorted; raises DatasetError when none."""
    if split not in SPLITS:
        raise ConfigError(f"split: expected one of {SPLITS}, got {split!r}")
    folder = Path(root) / split
    files = house_files(folder)
    if not files:
        raise DatasetError(f"{folder}: no house files ({HOUSE_GLOB}); generate the dataset first")
    return files


#: The robot's free space that the room tasks' initial beliefs sample: a robot of 20 cm
#: radius, on a 5 cm grid.
BELIEF_ROBOT_RADIUS = ROBOT_RADIUS
BELIEF_RESOLUTION = 0.05


class TrajectoryDataset(torch.utils.data.Dataset):
    """Trajectories (or segments of them) of one split, with maps and sensor frames.

    Args:
        root: the dataset directory (``pfnets data generate --out``).
        split: "train", "valid" or "test".
        sensors: which of :data:`~pfnets.world.sensors.SENSOR_NAMES` to return.
        map_channels: which of :data:`MAP_CHANNELS` to stack into ``map``.
        segment_length: cut each trajectory into consecutive segments of this many
            steps (a remainder shorter than it is dropped); None for whole trajectories.
        room_ids: also return the map's room-id image.
        map_cache: house maps (and plans with free spaces, for :meth:`initial_particles`)
            kept per process.
        generation: the house generator generation the files must come from (default
            this pfnets' :data:`~pfnets.data.files.GENERATION`; None reads any): a
            dataset of older houses raises a one-line DatasetError naming both.

    Items are those of :class:`~pfnets.data.protocol.Dataset`, every sensor of
    :data:`~pfnets.world.sensors.SENSOR_NAMES` available; ``house`` indexes :attr:`files`.
    """

    def __init__(
        self,
        root: str | Path,
        split: str,
        sensors: tuple[str, ...] = ("rgb",),
        map_channels: tuple[str, ...] = ("walls",),
        segment_length: int | None = None,
        room_ids: bool = False,
        map_cache: int = 8,
        generation: str | None = GENERATION,
    ) -> None:
        bad = [s for s in sensors if s not in SENSOR_NAMES]
        if bad:
            raise ConfigError(f"sensors: unknown {bad}; expected some of {list(SENSOR_NAMES)}")
        bad = [c for c in map_channels if c not in MAP_CHANNELS]
        if bad or not map_channels:
            raise ConfigError(
                f"map_channels: expected a non-empty subset of {list(MAP_CHANNELS)}, got "
                f"{list(map_channels)}"
            )
        if segment_length is not None:
            check_count("segment_length", segment_length)
        self.root = Path(root)
        self.split = split
        self.sensors = tuple(sensors)
        self.map_channels = tuple(map_channels)
        self.segment_length = segment_length
        self.with_room_ids = room_ids
        self.files = split_files(root, split)
        self._index: list[tuple[int, int, int]] = []
        self.steps: list[int] = []
        for h, path in enumerate(self.files):
            with open_house_file(path, self.sensors) as f:
                n, t = f["poses"].shape[:2]
                made_by = generation_of(f)
            if generation is not None and made_by != generation:
                raise DatasetError(
                    f"{path}: houses of generator {made_by}, this pfnets trains and evaluates "
                    f"on {generation} houses; regenerate the dataset (pfnets data generate)"
                )
            self.steps.append(t)
            seg = t if segment_length is None else segment_length
            for k in range(n):
                for start in range(0, t - seg + 1, seg):
                    self._index.append((h, k, start))
        # Handles are never evicted (close() closes them); a forked worker opens its own.
        self._handles: ProcessCache[int, h5py.File] = ProcessCache()
        self._maps: ProcessCache[int, dict[str, Any]] = ProcessCache(map_cache)
        self._beliefs: ProcessCache[tuple[int, str], tuple[FloorPlan, FreeSpace]] = ProcessCache(
            map_cache
        )

    def __len__(self) -> int:
        return len(self._index)

    @property
    def channels(self) -> int:
        """Number of map channels C (``rooms`` counts 8)."""
        return map_channel_count(self.map_channels)

    def _file(self, h: int) -> h5py.File:
        return self._handles.get(h, lambda: open_house_file(self.files[h], self.sensors))

    def house_map(self, h: int) -> dict[str, Any]:
        """The map of house ``h``: ``map`` (C, H, W), ``map_size``, ``map_resolution``,
        ``map_origin``, and ``room_ids`` (H, W) when the dataset was asked for them."""
        return self._maps.get(h, lambda: self._read_map(h))

    def _read_map(self, h: int) -> dict[str, Any]:
        f = self._file(h)
        try:
            layers = [
                room_type_planes(f["map/room_types"][()])
                if name == "rooms"
                else f[f"map/{name}"][()][None]
                for name in self.map_channels
            ]
            stacked = np.concatenate(layers).astype(np.float32)
            entry = {
                "map": torch.from_numpy(stacked),
                "map_size": torch.tensor(stacked.shape[-2:], dtype=torch.int64),
                "map_resolution": torch.tensor(float(f.attrs["map_resolution"])),
                "map_origin": torch.from_numpy(np.asarray(f.attrs["map_origin"], np.float32)),
            }
            if self.with_room_ids:
                entry["room_ids"] = torch.from_numpy(f["map/room_ids"][()].astype(np.int64))
        except (OSError, KeyError) as e:
            raise DatasetError(f"{self.files[h]}: unreadable map ({e})") from None
        return entry

    def plan(self, h: int) -> FloorPlan:
        """The floor plan of house ``h`` (rooms, doors, furniture)."""
        f = self._file(h)
        return FloorPlan.from_json(bytes(f["plan"][()]).decode())

    def houses_of_items(self) -> list[int]:
        """The house (file number) of every item, in item order."""
        return [h for h, _, _ in self._index]

    def initial_particles(
        self,
        task: str,
        house: int,
        pose: np.ndarray,
        k: int,
        rng: np.random.Generator,
        support: str | None = None,
    ) -> np.ndarray:
        """K particles (K, 3) of ``task``'s initial belief for a robot at ``pose`` (3,)
        (m, m, rad) in house ``house``: :func:`~pfnets.data.beliefs.initial_particles` with
        the house's plan and, for the room tasks, the belief's ``support``
        (:data:`~pfnets.data.beliefs.BELIEF_SUPPORTS`; None: ``rooms``) on a
        :data:`BELIEF_RESOLUTION` grid, built once per house: ``free``, the free space of
        a robot of :data:`BELIEF_ROBOT_RADIUS`; ``rooms``, every cell of the rooms off the
        map's walls, fixtures and furniture included."""
        if task == "tracking" or task not in TASKS:  # no plan needed (or the task's error)
            return initial_particles(task, pose, k, rng)
        support = support or DEFAULT_SUPPORT
        if support not in BELIEF_SUPPORTS:
            raise ConfigError(
                f"belief_support: expected one of {list(BELIEF_SUPPORTS)}, got {support!r}"
            )
        plan, free = self._beliefs.get((house, support), lambda: self._support(house, support))
        return initial_particles(task, pose, k, rng, plan, free)

    def _support(self, h: int, support: str) -> tuple[FloorPlan, FreeSpace]:
        plan = self.plan(h)
        if support == "rooms":  # the room-id mask: no robot radius, furniture included
            cells = FreeSpace.from_plan(
                plan, robot_radius=0.0, resolution=BELIEF_RESOLUTION,
                include_furniture=False, connected=False,
            )  # fmt: skip
            return plan, cells
        free = FreeSpace.from_plan(
            plan, robot_radius=BELIEF_ROBOT_RADIUS, resolution=BELIEF_RESOLUTION
        )
        return plan, free

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        if not 0 <= i < len(self._index):
            raise IndexError(f"index {i} out of range for {len(self._index)} items")
        h, k, start = self._index[i]
        stop = start + (self.segment_length or self.steps[h])
        f = self._file(h)
        try:
            item: dict[str, torch.Tensor] = dict(self.house_map(h))
            item["poses"] = torch.from_numpy(f["poses"][k, start:stop])
            item["odometry"] = torch.from_numpy(f["odometry"][k, start:stop])
            for name in self.sensors:
                data = f[name][k, start:stop]
                if name == "depth":
                    data = data.astype(np.float32) / 1000.0
                item[name] = torch.from_numpy(np.ascontiguousarray(data))
        except (OSError, KeyError, ValueError) as e:
            raise DatasetError(f"{self.files[h]}: unreadable trajectory {k} ({e})") from None
        item["house"] = torch.tensor(h)
        item["trajectory"] = torch.tensor(k)
        item["start"] = torch.tensor(start)
        return item

    def attrs(self, h: int) -> dict[str, Any]:
        """The file attributes of house ``h`` (config and sensors parsed from JSON)."""
        f = self._file(h)
        out = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in f.attrs.items()}
        out["config"] = json.loads(out["config"])
        out["sensors"] = json.loads(out["sensors"])
        return out

    def close(self) -> None:
        """Close every file handle this process opened (files reopen on the next read)."""
        for f in self._handles.values():
            f.close()
        self._handles.clear()


def collate_trajectories(items: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """Stack items into a batch, zero-padding maps (and room ids with -1) to the largest H, W.

    Padding goes on the top and right, so every map keeps its origin.
    """
    out: dict[str, torch.Tensor] = {}
    for key in items[0]:
        values = [it[key] for it in items]
        if key in ("map", "room_ids"):
            h = max(v.shape[-2] for v in values)
            w = max(v.shape[-1] for v in values)
            fill = -1 if key == "room_ids" else 0
            padded = values[0].new_full((len(values), *values[0].shape[:-2], h, w), fill)
            for b, v in enumerate(values):
                padded[b, ..., : v.shape[-2], : v.shape[-1]] = v
            out[key] = padded
        else:
            out[key] = torch.stack(values)
    return out
