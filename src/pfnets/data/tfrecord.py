"""Read the PF-net authors' House3D TFRecord files without TensorFlow.

:class:`TFRecordTrajectoryDataset` is a PyTorch Dataset whose items have the keys,
dtypes, shapes, units and conventions of :class:`~pfnets.data.dataset.TrajectoryDataset`
(the HDF5 reader): both implement :class:`~pfnets.data.protocol.Dataset`, so training,
evaluation and :func:`~pfnets.data.dataset.collate_trajectories` take either. It
stands on three modules, one job each (all need the ``tfrecord`` extra):
:mod:`~pfnets.data.records` (the framing and its CRC-32C),
:mod:`~pfnets.data.example` (``tf.train.Example`` on ``protobuf``) and
:mod:`~pfnets.data.house3d` (the authors' schema: its constants, a writer, images).

The conversion from the authors' conventions (``docs/tfrecord.md``):

- The authors' map images are indexed ``image[x, y]`` (image row = x). Our maps
  are (C, H, W) = (channel, y, x) with row 0 at the bottom, so every map image
  is transposed once: ``map[c, y, x] = image[x, y]``.
- The authors place pixel i's value at coordinate i (their spatial transformer
  interpolates between integer coordinates and their room sampler rounds with
  ``rint``), so pixel i covers [i - 1/2, i + 1/2). Poses are therefore the
  authors' pixel coordinates times the resolution (2 cm), and the map origin
  (the lower-left corner of pixel (0, 0)) is (-res/2, -res/2).
- Wall and door images hold 255 on walls (doors) and 0 elsewhere. The authors'
  reader inverts them (``255 - img``) only so that zero padding reads as an
  obstacle, and their network undoes it (``1 - 2 x / 255``). Our channels are 1
  on walls (doors): pixels of at least half the full scale.
- ``map_roomtype`` is a 16-bit image, bit i = room category i. Our ``rooms``
  channels are bits 0..7, in the file's order (the authors' categories, not
  :data:`~pfnets.world.plan.ROOM_CATEGORIES`).
- ``states`` and ``odometry`` are float32 (T, 3): x, y in pixels, theta in
  radians; odometry is the robot-frame motion t -> t+1 (the authors' transition
  model rotates it by the particle's heading). x, y are scaled to metres and
  angles wrapped to [-pi, pi).
- ``rgb`` frames come back as uint8 RGB (the authors' OpenCV reader fed BGR),
  depth frames as float32 ``value * depth_scale`` metres, both resized to
  ``image_size`` when the file's frames are another size.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from pfnets.data.beliefs import initial_particles
from pfnets.data.cache import ProcessCache
from pfnets.data.example import FeatureValue, decode_example
from pfnets.data.house3d import (
    HOUSE3D_RESOLUTION,
    TFRECORD_SENSORS,
    decode_gray,
    decode_image,
    full_scale,
)
from pfnets.data.layout import TFRECORD_GLOBS, is_tfrecord
from pfnets.data.records import index_tfrecord, read_record
from pfnets.errors import ConfigError, DatasetError, check_count
from pfnets.geometry import wrap_angle
from pfnets.sampling import uniform_free_poses
from pfnets.world.house_maps import MAP_CHANNELS, map_channel_count

__all__ = ["TFRecordTrajectoryDataset", "tfrecord_files"]


def tfrecord_files(path: str | Path) -> list[Path]:
    """The TFRecord files ``path`` names: the file itself, or a folder's ``*.tfrecord`` and
    ``*.tfrecords`` files, sorted. Raises DatasetError when there are none."""
    path = Path(path)
    if path.is_file():
        return [path]
    files = sorted(p for p in path.glob("*") if is_tfrecord(p) and p.is_file())
    if not files:
        raise DatasetError(f"{path}: no TFRecord files ({TFRECORD_GLOBS})")
    return files


class TFRecordTrajectoryDataset(torch.utils.data.Dataset):
    """Trajectories (or segments of them) of the authors' TFRecord files, as pfnets items.

    Construction reads only the record headers (one pass over each file); each item
    reads, checks and decodes its own record. Each record carries its own map, so a
    record is its own "house": ``house`` is the record's number over all the files,
    ``trajectory`` its index in its file (``records[house]`` = (file number, offset,
    length, index in file)).

    Args:
        paths: TFRecord files, or folders of them (see :func:`tfrecord_files`).
        sensors: which of :data:`~pfnets.data.house3d.TFRECORD_SENSORS` to return.
        map_channels: which of :data:`~pfnets.world.house_maps.MAP_CHANNELS` to stack into ``map``
            (``doors`` needs ``map_door``, ``rooms`` ``map_roomtype`` in the records).
        segment_length: cut each trajectory into consecutive segments of this many steps
            (a remainder shorter than it is dropped); None for whole trajectories.
        room_ids: also return the map's room-id image (needs ``map_roomid``).
        steps: use the first ``steps`` steps of every record (the authors' ``trajlen``);
            None: as many as the first record has. A record with fewer raises.
        resolution: metres per map pixel (the authors' maps: 2 cm).
        depth_scale: metres per unit of the depth images. The default, 0.1, maps the
            authors' depth scaling (``2 v / 100 - 1``) onto pfnets' (``2 d / depth_max - 1``
            with the default ``depth_max`` = 10 m).
        image_size: frames of another size are resized (bilinear) to this many pixels.
        verify: check every record's data CRC when it is read.
        map_cache: decoded maps kept per process.

    Items are those of :class:`~pfnets.data.protocol.Dataset` (``rgb`` and ``depth`` only;
    ``map_origin`` = (-res/2, -res/2); ``room_ids`` the file's ids).
    """

    def __init__(
        self,
        paths: str | Path | Sequence[str | Path],
        sensors: tuple[str, ...] = ("rgb",),
        map_channels: tuple[str, ...] = ("walls",),
        segment_length: int | None = None,
        room_ids: bool = False,
        steps: int | None = None,
        resolution: float = HOUSE3D_RESOLUTION,
        depth_scale: float = 0.1,
        image_size: int = 56,
        verify: bool = True,
        map_cache: int = 8,
    ) -> None:
        bad = [s for s in sensors if s not in TFRECORD_SENSORS]
        if bad:
            raise ConfigError(
                f"sensors: {bad} are not in the authors' files; expected some of "
                f"{list(TFRECORD_SENSORS)}"
            )
        bad = [c for c in map_channels if c not in MAP_CHANNELS]
        if bad or not map_channels:
            raise ConfigError(
                f"map_channels: expected a non-empty subset of {list(MAP_CHANNELS)}, got "
                f"{list(map_channels)}"
            )
        for name, value in (("segment_length", segment_length), ("steps", steps)):
            if value is not None:
                check_count(name, value)
        if resolution <= 0 or depth_scale <= 0 or image_size < 1:
            raise ConfigError(
                "resolution, depth_scale and image_size must be positive, got "
                f"{resolution}, {depth_scale}, {image_size}"
            )
        if isinstance(paths, str | Path):
            paths = [paths]
        self.files: list[Path] = [f for p in paths for f in tfrecord_files(p)]
        self.sensors = tuple(sensors)
        self.map_channels = tuple(map_channels)
        self.segment_length = segment_length
        self.with_room_ids = room_ids
        self.resolution = float(resolution)
        self.depth_scale = float(depth_scale)
        self.image_size = int(image_size)
        self.verify = verify
        #: (file number, data offset, data length, index in the file) of every record.
        self.records: list[tuple[int, int, int, int]] = []
        for h, path in enumerate(self.files):
            found = index_tfrecord(path)
            if not found:
                raise DatasetError(f"{path}: no records (empty file)")
            self.records += [(h, off, n, i) for i, (off, n) in enumerate(found)]
        if steps is None:
            steps = len(self._states(self._example(0), 0, "states"))
            if steps < 1:
                raise DatasetError(f"{self.files[0]}: record 0: feature 'states' is empty")
        self.steps_per_trajectory = steps
        seg = steps if segment_length is None else segment_length
        self._index = [
            (r, start) for r in range(len(self.records)) for start in range(0, steps - seg + 1, seg)
        ]
        self._maps: ProcessCache[int, dict[str, torch.Tensor]] = ProcessCache(map_cache)

    def __len__(self) -> int:
        return len(self._index)

    @property
    def channels(self) -> int:
        """Number of map channels C (``rooms`` counts 8)."""
        return map_channel_count(self.map_channels)

    def _where(self, r: int, feature: str | None = None) -> str:
        h, _, _, i = self.records[r]
        return f"{self.files[h]}: record {i}" + (f": feature {feature!r}" if feature else "")

    def _example(self, r: int) -> dict[str, FeatureValue]:
        h, offset, length, i = self.records[r]
        data = read_record(self.files[h], offset, length, i, self.verify)
        try:
            return decode_example(data)
        except DatasetError as e:
            raise DatasetError(f"{self._where(r)}: {e}") from None

    def _feature(self, ex: dict[str, FeatureValue], r: int, name: str) -> FeatureValue:
        if name not in ex:
            have = ", ".join(sorted(ex)) or "none"
            raise DatasetError(f"{self._where(r, name)}: missing (the record has: {have})")
        return ex[name]

    def _bytes(self, ex: dict[str, FeatureValue], r: int, name: str) -> list[bytes]:
        value = self._feature(ex, r, name)
        if not isinstance(value, list) or not value:
            kind = "an empty bytes_list" if isinstance(value, list) else "not a bytes_list"
            raise DatasetError(f"{self._where(r, name)}: {kind}")
        return value

    def _states(self, ex: dict[str, FeatureValue], r: int, name: str) -> np.ndarray:
        """A (T, 3) float64 feature: one entry of raw float32 bytes (the authors'), or a
        float_list."""
        value = self._feature(ex, r, name)
        if isinstance(value, np.ndarray) and value.dtype.kind == "f" and value.size % 3 == 0:
            return value.astype(np.float64).reshape(-1, 3)
        if not isinstance(value, list) or len(value) != 1:
            raise DatasetError(
                f"{self._where(r, name)}: expected one entry of float32 (T, 3) bytes"
            )
        if len(value[0]) % 12:
            raise DatasetError(
                f"{self._where(r, name)}: {len(value[0])} bytes, not float32 (T, 3) (a multiple "
                "of 12)"
            )
        return np.frombuffer(value[0], "<f4").astype(np.float64).reshape(-1, 3)

    def _map_image(self, ex: dict[str, FeatureValue], r: int, name: str) -> np.ndarray:
        """The feature's map image in pfnets' layout (H, W) = (y, x): the authors' [x, y]
        transposed."""
        image = decode_gray(self._bytes(ex, r, name)[0], self._where(r, name))
        return np.ascontiguousarray(image.T)

    def _house_map(self, r: int, ex: dict[str, FeatureValue]) -> dict[str, torch.Tensor]:
        """The map entries of an item of record ``r`` (whose Example is ``ex``), cached."""
        return self._maps.get(r, lambda: self._decode_map(r, ex))

    def _decode_map(self, r: int, ex: dict[str, FeatureValue]) -> dict[str, torch.Tensor]:
        walls = self._map_image(ex, r, "map_wall")
        shape = walls.shape
        layers: list[np.ndarray] = []
        for name in self.map_channels:
            feature = {"walls": "map_wall", "doors": "map_door", "rooms": "map_roomtype"}[name]
            img = walls if name == "walls" else self._map_image(ex, r, feature)
            if img.shape != shape:
                raise DatasetError(
                    f"{self._where(r, feature)}: map of {img.shape[1]} x {img.shape[0]} pixels, "
                    f"map_wall has {shape[1]} x {shape[0]}"
                )
            if name == "rooms":
                bits = np.arange(MAP_CHANNELS["rooms"], dtype=np.int64)
                layers.append((img.astype(np.int64)[None] >> bits[:, None, None]) & 1)
            else:  # 255 on walls (doors); anti-aliased grey splits at half the full scale
                layers.append((img >= (full_scale(img) + 1) // 2)[None])
        stacked = np.concatenate(layers).astype(np.float32)
        res = self.resolution
        entry = {
            "map": torch.from_numpy(stacked),
            "map_size": torch.tensor(shape, dtype=torch.int64),
            "map_resolution": torch.tensor(res),
            "map_origin": torch.tensor([-res / 2, -res / 2], dtype=torch.float32),
        }
        if self.with_room_ids:
            entry["room_ids"] = torch.from_numpy(self._room_ids(r, ex, shape))
        return entry

    def _room_ids(self, r: int, ex: dict[str, FeatureValue], shape: tuple[int, ...]) -> np.ndarray:
        ids = self._map_image(ex, r, "map_roomid")
        if ids.shape != shape:
            raise DatasetError(
                f"{self._where(r, 'map_roomid')}: map of {ids.shape[1]} x {ids.shape[0]} pixels, "
                f"map_wall has {shape[1]} x {shape[0]}"
            )
        return ids.astype(np.int64)

    def _frames(
        self, ex: dict[str, FeatureValue], r: int, name: str, start: int, stop: int
    ) -> torch.Tensor:
        """Frames ``start:stop`` of ``rgb`` (T, 3, S, S) uint8 or ``depth`` (T, 1, S, S) m."""
        frames = self._bytes(ex, r, name)
        if len(frames) < stop:
            raise DatasetError(
                f"{self._where(r, name)}: {len(frames)} frames, the dataset reads "
                f"{self.steps_per_trajectory} steps"
            )
        s = self.image_size
        out: list[np.ndarray] = []
        for t in range(start, stop):
            where = f"{self._where(r, name)}: frame {t}"
            if name == "rgb":
                img = decode_image(frames[t], where).convert("RGB")
                if img.size != (s, s):
                    img = img.resize((s, s), Image.Resampling.BILINEAR)
                out.append(np.asarray(img, np.uint8).transpose(2, 0, 1))
            else:
                d = decode_gray(frames[t], where).astype(np.float32)
                if d.shape != (s, s):
                    d = np.asarray(Image.fromarray(d).resize((s, s), Image.Resampling.BILINEAR))
                out.append((d * np.float32(self.depth_scale))[None])
        return torch.from_numpy(np.stack(out))

    def houses_of_items(self) -> list[int]:
        """The house (here: record number) of every item, in item order."""
        return [r for r, _ in self._index]

    def plan(self, h: int) -> None:
        """The authors' files hold no floor plan: None (room beliefs come from
        :meth:`initial_particles` and the room-id image instead)."""
        return None

    def room_ids(self, h: int) -> np.ndarray:
        """The room-id image (H, W) int64 of record ``h`` in pfnets' layout (row = y)."""
        ex = self._example(h)
        shape = self._map_image(ex, h, "map_wall").shape
        return self._room_ids(h, ex, shape)

    def initial_particles(
        self,
        task: str,
        house: int,
        pose: np.ndarray,
        k: int,
        rng: np.random.Generator,
        support: str | None = None,
    ) -> np.ndarray:
        """K initial particles (K, 3) for a robot at ``pose`` (3,) (m, m, rad) in record
        ``house``, for ``tracking`` (as :func:`~pfnets.data.beliefs.initial_particles`) or
        ``one-room``: uniform over the pixels whose room id is the id at the pose (the
        authors' sampler, support ``rooms``; None means it), headings uniform in
        [-pi, pi). The files hold no plan, so no robot's free space: support ``free`` is
        a ConfigError."""
        if support not in (None, "rooms"):
            raise ConfigError(
                f"belief_support: the authors' files give the room-id mask only (rooms), got "
                f"{support!r}"
            )
        if task == "tracking":
            return initial_particles(task, pose, k, rng)
        if task != "one-room":
            raise ConfigError(f"task {task}: the authors' files support tracking and one-room only")
        ids = self.room_ids(house)
        res = self.resolution
        u, v = np.floor((np.asarray(pose[:2], np.float64) + res / 2) / res).astype(np.int64)
        if not (0 <= v < ids.shape[0] and 0 <= u < ids.shape[1]):
            raise DatasetError(f"{self._where(house, 'map_roomid')}: the pose lies off the map")
        # The files' pixel centres lie on multiples of res: the pixel grid starts at -res/2.
        return uniform_free_poses(ids == ids[v, u], k, rng, res, (-res / 2, -res / 2))

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        if not 0 <= i < len(self._index):
            raise IndexError(f"index {i} out of range for {len(self._index)} items")
        r, start = self._index[i]
        stop = start + (self.segment_length or self.steps_per_trajectory)
        ex = self._example(r)
        item: dict[str, torch.Tensor] = dict(self._house_map(r, ex))
        res = self.resolution
        states = self._states(ex, r, "states")
        if len(states) < self.steps_per_trajectory:
            raise DatasetError(
                f"{self._where(r, 'states')}: {len(states)} steps, the dataset reads "
                f"{self.steps_per_trajectory} (steps={self.steps_per_trajectory})"
            )
        odometry = self._states(ex, r, "odometry")
        if len(odometry) < stop:
            raise DatasetError(
                f"{self._where(r, 'odometry')}: {len(odometry)} steps, states has {len(states)}"
            )
        for key, rows in (("poses", states), ("odometry", odometry)):
            out = rows[start:stop].copy()
            out[:, :2] *= res  # pixels -> metres
            out[:, 2] = wrap_angle(out[:, 2])
            item[key] = torch.from_numpy(out.astype(np.float32))
        for name in self.sensors:
            item[name] = self._frames(ex, r, name, start, stop)
        item["house"] = torch.tensor(r)
        item["trajectory"] = torch.tensor(self.records[r][3])
        item["start"] = torch.tensor(start)
        return item

    def close(self) -> None:
        """Nothing to close: every read opens and closes its file."""
