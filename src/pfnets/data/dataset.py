"""Read trajectory datasets as a PyTorch Dataset that streams from the HDF5 files.

Only an index (file, trajectory, first step) lives in memory; each item reads
its own slices from disk, and each house's map is read once per worker and
kept in a small cache. File handles are opened lazily in the process that
reads (so ``DataLoader`` workers never share an h5py handle across a fork).
"""

from __future__ import annotations

import json
import os
from collections import OrderedDict
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch
from torch.utils.data import Dataset

from pfnets.data.config import SPLITS
from pfnets.data.files import GENERATION, DatasetError, generation_of, open_house_file
from pfnets.world.maps import MAP_CHANNELS, map_channel_count, room_type_planes
from pfnets.world.plan import FloorPlan
from pfnets.world.sensors import SENSOR_NAMES

__all__ = ["TrajectoryDataset", "MAP_CHANNELS", "collate_trajectories", "split_files"]


def split_files(root: str | Path, split: str) -> list[Path]:
    """The house files of ``split`` under ``root``, sorted; raises DatasetError when none."""
    if split not in SPLITS:
        raise ValueError(f"split: expected one of {SPLITS}, got {split!r}")
    folder = Path(root) / split
    files = sorted(folder.glob("house-*.h5"))
    if not files:
        raise DatasetError(f"{folder}: no house files (house-*.h5); generate the dataset first")
    return files


class TrajectoryDataset(Dataset):
    """Trajectories (or segments of them) of one split, with maps and sensor frames.

    Args:
        root: the dataset directory (``pfnets data generate --out``).
        split: "train", "valid" or "test".
        sensors: which of :data:`~pfnets.world.sensors.SENSOR_NAMES` to return.
        map_channels: which of :data:`MAP_CHANNELS` to stack into ``map``.
        segment_length: cut each trajectory into consecutive segments of this many
            steps (a remainder shorter than it is dropped); None for whole trajectories.
        room_ids: also return the map's room-id image (for room-based initial beliefs).
        generation: the house generator generation the files must come from (default
            this pfnets' :data:`~pfnets.data.files.GENERATION`; None reads any): a
            dataset of older houses raises a one-line DatasetError naming both.

    Items are dicts of tensors:
        ``map`` (C, H, W) float32 in {0, 1}; ``map_size`` (2,) int64 = (H, W), which
        survives the padding of :func:`collate_trajectories`; ``map_resolution`` () m/pixel;
        ``map_origin`` (2,) m; ``poses`` (T, 3) and ``odometry`` (T, 3) float32;
        ``rgb`` (T, 3, S, S) uint8; ``depth`` (T, 1, S, S) float32 metres; ``lidar``
        and ``lidar_w`` (T, n) float32 metres; ``house`` () int64 (index into
        :attr:`files`), ``trajectory`` () and ``start`` () int64; ``room_ids``
        (H, W) int64 when asked for.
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
            raise ValueError(f"sensors: unknown {bad}; expected some of {list(SENSOR_NAMES)}")
        bad = [c for c in map_channels if c not in MAP_CHANNELS]
        if bad or not map_channels:
            raise ValueError(
                f"map_channels: expected a non-empty subset of {list(MAP_CHANNELS)}, got "
                f"{list(map_channels)}"
            )
        if segment_length is not None and segment_length < 1:
            raise ValueError(f"segment_length: expected a positive integer, got {segment_length}")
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
        self._handles: dict[int, h5py.File] = {}
        self._pid = os.getpid()
        self._maps: OrderedDict[int, dict[str, Any]] = OrderedDict()
        self._map_cache = map_cache

    def __len__(self) -> int:
        return len(self._index)

    @property
    def channels(self) -> int:
        """Number of map channels C (``rooms`` counts 8)."""
        return map_channel_count(self.map_channels)

    def _file(self, h: int) -> h5py.File:
        if os.getpid() != self._pid:  # forked into a DataLoader worker: never reuse handles
            self._handles, self._maps, self._pid = {}, OrderedDict(), os.getpid()
        if h not in self._handles:
            self._handles[h] = open_house_file(self.files[h], self.sensors)
        return self._handles[h]

    def house_map(self, h: int) -> dict[str, Any]:
        """The map of house ``h``: ``map`` (C, H, W), ``map_size``, ``map_resolution``,
        ``map_origin``, and ``room_ids`` (H, W) when the dataset was asked for them."""
        if h in self._maps:
            self._maps.move_to_end(h)
            return self._maps[h]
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
        self._maps[h] = entry
        if len(self._maps) > self._map_cache:
            self._maps.popitem(last=False)
        return entry

    def plan(self, h: int) -> FloorPlan:
        """The floor plan of house ``h`` (rooms, doors, furniture)."""
        f = self._file(h)
        return FloorPlan.from_json(bytes(f["plan"][()]).decode())

    def houses_of_items(self) -> list[int]:
        """The house (file number) of every item, in item order."""
        return [h for h, _, _ in self._index]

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
        """Close every open file handle."""
        for f in self._handles.values():
            f.close()
        self._handles = {}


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
