"""The on-disk format of a trajectory dataset: one HDF5 file per house.

What one house file holds (where it sits under the dataset root:
:mod:`pfnets.data.layout`), format ``pfnets.trajectories``, version
:data:`FORMAT_VERSION`, N trajectories of T steps, S-pixel images, n LIDAR beams::

    attrs       format, format_version, generator, config (JSON), seed, split,
                house_index, house_seed, sensors (JSON list), map_resolution (m),
                map_origin (x, y in m), complete (written last)
    plan        uint8 (bytes,)      the FloorPlan as JSON (walls, doors, rooms, furniture)
    map/walls   uint8 (H, W)        1 where a wall is
    map/doors   uint8 (H, W)        1 where a door opening is
    map/room_types uint8 (H, W)     bit i set <=> room category i (multi-hot at doors)
    map/room_ids   int16 (H, W)     room id, -1 outside every room
    poses       float32 (N, T, 3)   true pose (x m, y m, theta rad)
    odometry    float32 (N, T, 3)   measured motion t -> t+1, robot frame at t
    odometry_true float32 (N, T, 3) the exact motion t -> t+1
    rgb         uint8 (N, T, 3, S, S)
    depth       uint16 (N, T, 1, S, S)  planar depth in millimetres
    lidar       float32 (N, T, n)   metres, walls and furniture
    lidar_w     float32 (N, T, n)   metres, walls only

Only the sensors named in ``sensors`` are present. Image datasets are chunked
one trajectory per chunk and gzip-compressed, so reading one trajectory reads
one chunk. Files are written to a temporary name and renamed into place, and
``complete`` is the last thing written, so a file that opens as complete was
written whole.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from pfnets.atomic import atomic_path, atomic_write_text
from pfnets.errors import DatasetError

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "GENERATION",
    "generation_of",
    "DatasetError",
    "HouseRecord",
    "write_house_file",
    "open_house_file",
    "atomic_write_text",
]

FORMAT = "pfnets.trajectories"
FORMAT_VERSION = 1
#: The house generator's generation: bumped whenever the houses change (what they hold,
#: how they look). Training and evaluation read only datasets of this generation.
GENERATION = "gen5"

_COMPRESSION = {"compression": "gzip", "compression_opts": 4, "shuffle": True}
_MAP_KEYS = ("walls", "doors", "room_types", "room_ids")


@dataclass
class HouseRecord:
    """Everything one house file holds, in memory (for writing)."""

    attrs: dict[str, Any]
    plan_json: str
    maps: dict[str, np.ndarray]
    arrays: dict[str, np.ndarray]


def write_house_file(path: str | Path, record: HouseRecord) -> int:
    """Write ``record`` to ``path`` atomically; returns the bytes written.

    The bytes depend only on the record: no timestamps are stored.
    """
    path = Path(path)
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w", libver=("earliest", "v110")) as f:
            f.attrs["format"] = FORMAT
            f.attrs["format_version"] = FORMAT_VERSION
            for key, value in record.attrs.items():
                f.attrs[key] = value
            f.create_dataset(
                "plan",
                data=np.frombuffer(record.plan_json.encode(), dtype=np.uint8),
                track_times=False,
                **_COMPRESSION,
            )
            maps = f.create_group("map")
            for key in _MAP_KEYS:
                maps.create_dataset(key, data=record.maps[key], track_times=False, **_COMPRESSION)
            for key, value in record.arrays.items():
                chunks = (1, *value.shape[1:]) if value.shape[0] else None
                f.create_dataset(key, data=value, chunks=chunks, track_times=False, **_COMPRESSION)
            f.attrs["complete"] = 1
    return path.stat().st_size


def open_house_file(path: str | Path, sensors: tuple[str, ...] = ()) -> h5py.File:
    """Open a house file read-only after checking that it is one of ours, whole, with ``sensors``.

    Raises:
        DatasetError: naming the file and what is wrong with it.
    """
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"{path}: file not found")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise DatasetError(f"{path}: not a readable HDF5 file ({_first_line(e)})") from None
    try:
        fmt = f.attrs.get("format")
        if fmt != FORMAT:
            raise DatasetError(f"{path}: not a pfnets trajectory file (format={fmt!r})")
        version = int(f.attrs.get("format_version", -1))
        if version != FORMAT_VERSION:
            raise DatasetError(
                f"{path}: format version {version}, this pfnets reads {FORMAT_VERSION}"
            )
        if int(f.attrs.get("complete", 0)) != 1:
            raise DatasetError(f"{path}: incomplete file (its writer was interrupted)")
        missing = [k for k in ("poses", "odometry", "plan", "map/walls") if k not in f]
        missing += [s for s in sensors if s not in f]
        if missing:
            have = json.loads(f.attrs.get("sensors", "[]"))
            raise DatasetError(f"{path}: missing {missing} (sensors in file: {have})")
    except DatasetError:
        f.close()
        raise
    except (OSError, KeyError, ValueError) as e:
        f.close()
        raise DatasetError(f"{path}: unreadable ({_first_line(e)})") from None
    return f


def generation_of(f: h5py.File) -> str:
    """The generator generation (``gen3``, ``gen4``...) that wrote the open house file ``f``,
    from its ``generator`` attribute (``pfnets-VERSION/GENERATION``)."""
    version = str(f.attrs.get("generator", ""))
    return version.rsplit("/", 1)[-1] if "/" in version else "unknown"


def _first_line(e: BaseException) -> str:
    text = str(e).strip()
    return text.splitlines()[0] if text else type(e).__name__
