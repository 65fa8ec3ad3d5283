"""Sensor readings as PF-net's 56 x 56 observation images, scaled to [-1, 1].

Sensors (paper section 5; encodings in ``docs/network.md``):

- ``rgb``: (B, 3, 56, 56), values 0..255 (uint8 as the datasets store them, or
  float), scaled to ``x / 127.5 - 1``: 3 channels.
- ``depth``: (B, 1, 56, 56) metres in [0, ``depth_max``], scaled to
  ``2 d / depth_max - 1``: 1 channel.
- ``rgbd``: both, rgb first: 4 channels.
- ``lidar`` and ``lidar_w``: (B, n) ranges in metres from the robot's centre,
  beam 0 at +fov/2 (left) to beam n-1 at -fov/2 (right), beam i pointing at
  ``fov/2 - (i + 1/2) fov / n`` (as :func:`pfnets.world.sensors.lidar_angles`).
  Encoded as a 1-channel top-down image in the local map's frame (see
  :mod:`pfnets.localization.local_maps`): 56 x 56 pixels of 8 cm covering the
  same 4.48 m window, robot at the bottom middle facing up. A pixel reads +1
  where a beam's endpoint falls (unless the beam read its maximum range: no
  hit), -1 where the beam nearest its bearing passed through it (free), 0
  elsewhere (unobserved: outside the field of view or behind the hit; ranges
  beyond the window are cut off). Why this encoding: it speaks
  the local map's language (walls +1, free -1, unknown 0) on a grid aligned with
  it, so the network's 14 x 14 observation features line up cell by cell with
  its map features, where the locally-connected layers compare them; for
  LIDAR-W it is literally a partial, egocentric wall map. The rasterization is
  not differentiable, and needs not be: sensor readings are inputs.

An observation is given either as the sensor's tensor above, or as a mapping
with the dataset's keys (``{"rgb": ..., "depth": ...}``, ``{"lidar": ...}``),
which is what a :class:`~pfnets.filtering.ParticleFilter` passes on when the
observations of ``run`` are a dict of (B, T, ...) tensors.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from typing import Any

import torch
from torch import Tensor

from pfnets.errors import ConfigError, InputTypeError, ShapeError, check_shape
from pfnets.localization.local_maps import LOCAL_MAP_CELL, LOCAL_MAP_SIZE
from pfnets.world.sensor_config import SensorConfig

__all__ = [
    "SENSORS",
    "SCAN_SENSORS",
    "reads_one_scan",
    "IMAGE_SIZE",
    "sensor_channels",
    "check_sensor",
    "encode_observation",
    "lidar_image",
]

IMAGE_SIZE = 56
"""The observation image side in pixels."""

SENSORS: dict[str, int] = {"rgb": 3, "depth": 1, "rgbd": 4, "lidar": 1, "lidar_w": 1}
"""Sensor name -> the number of observation-image channels it gives."""

SCAN_SENSORS = ("lidar", "lidar_w")
"""The planar laser scans (ranges per beam): what a real robot's laser gives."""


def reads_one_scan(sensors: tuple[str, ...]) -> bool:
    """Whether a model reading ``sensors`` reads one laser scan alone (a real laser log's
    reading): ``("lidar",)`` or ``("lidar_w",)``."""
    return len(sensors) == 1 and sensors[0] in SCAN_SENSORS


def check_sensor(sensor: str) -> str:
    """``sensor`` if it is one of :data:`SENSORS`, else a ``ConfigError`` listing them."""
    if sensor not in SENSORS:
        raise ConfigError(f"unknown sensor {sensor!r}; expected one of {list(SENSORS)}")
    return sensor


def sensor_channels(sensor: str) -> int:
    """The observation image's channel count for ``sensor``."""
    return SENSORS[check_sensor(sensor)]


def _pick(observation: Any, key: str, sensor: str) -> Tensor:
    if isinstance(observation, Mapping):
        if key not in observation:
            raise ConfigError(
                f"sensor {sensor} needs observation[{key!r}], got keys {sorted(observation)}"
            )
        return observation[key]
    return observation


def _image(x: Tensor, channels: int, sensor: str, what: str) -> Tensor:
    size = IMAGE_SIZE
    check_shape(f"observation for sensor {sensor}", x, (None, channels, size, size), what)
    return x


@functools.lru_cache(maxsize=16)
def _lidar_window(
    size: int, extent: float, fov: float, beams: int, dtype: torch.dtype, device: torch.device
) -> tuple[Tensor, Tensor, Tensor]:
    """The window's fixed geometry for :func:`lidar_image`: per pixel (size, size) its
    distance from the robot (m), the beam nearest its bearing (flat (size * size,) long,
    clamped to the beams) and whether that bearing is in the field of view. The same for
    every scan, so it is computed once per layout (a scan's image costs a gather and a
    scatter). Made as normal tensors even under ``torch.inference_mode`` (the cache
    outlives the call: an inference tensor could not be used in training later)."""
    with torch.inference_mode(False):
        pixel = extent / size
        step = fov / beams
        index = torch.arange(size, dtype=dtype, device=device)
        forward = ((size - 0.5) - index)[:, None] * pixel
        left = ((size - 1) / 2 - index)[None, :] * pixel
        distance = torch.hypot(forward, left)
        beam = torch.floor((fov / 2 - torch.atan2(left, forward)) / step)
        visible = (beam >= 0) & (beam < beams)
        return distance, beam.clamp(0, beams - 1).long().reshape(-1), visible


def lidar_image(
    ranges: Tensor,
    fov: float = math.radians(60.0),
    max_range: float = 10.0,
    size: int = IMAGE_SIZE,
    extent: float = LOCAL_MAP_SIZE * LOCAL_MAP_CELL,
) -> Tensor:
    """LIDAR ranges (B, n) m -> the egocentric top-down image (B, 1, size, size) in {-1, 0, 1}.

    ``extent`` metres of window side (the local map's 4.48 m); pixel (i, j) is centred
    at ``forward = (size - i - 0.5) * extent / size``, ``left = ((size - 1) / 2 - j) *
    extent / size`` from the robot. Free (-1): the pixel centre lies within the field
    of view and closer than the range of the beam nearest its bearing. Hit (+1): the
    pixel holds a beam's endpoint (beams at ``max_range`` hit nothing); every endpoint
    is drawn, so a beam narrower than a pixel at short range is not lost. Else 0.
    """
    if ranges.dim() != 2:
        raise ShapeError(f"ranges: expected lidar ranges (B, n) metres, got {tuple(ranges.shape)}")
    if not ranges.is_floating_point():
        raise InputTypeError(f"ranges: expected float lidar ranges (B, n), got {ranges.dtype}")
    batch, beams = ranges.shape
    pixel = extent / size
    step = fov / beams
    distance, beam, visible = _lidar_window(
        size, float(extent), float(fov), beams, ranges.dtype, ranges.device
    )
    reading = ranges[:, beam].reshape(batch, size, size)
    free = visible & (distance < reading)
    # Endpoints: beam i points at fov/2 - (i + 1/2) * step; scatter +1 into their pixels.
    angle = fov / 2 - (torch.arange(beams, dtype=ranges.dtype, device=ranges.device) + 0.5) * step
    row = (size - 1) - torch.floor(ranges * torch.cos(angle) / pixel)
    col = torch.floor((size / 2) - ranges * torch.sin(angle) / pixel)
    inside = (row >= 0) & (row < size) & (col >= 0) & (col < size) & (ranges < max_range)
    slot = torch.where(inside, row * size + col, torch.full_like(row, size * size)).long()
    hits = torch.zeros(batch, size * size + 1, dtype=ranges.dtype, device=ranges.device)
    hits.scatter_(1, slot, 1.0)  # slot size*size collects the endpoints outside the window
    hit = hits[:, :-1].reshape(batch, size, size) > 0
    image = torch.where(hit, 1.0, torch.where(free, -1.0, 0.0)).to(ranges.dtype)
    return image[:, None]


def encode_observation(
    sensor: str,
    observation: Tensor | Mapping[str, Tensor],
    *,
    depth_max: float = SensorConfig.depth_max,
    lidar_fov: float = math.radians(SensorConfig.lidar_fov_deg),
    lidar_max: float = SensorConfig.lidar_max,
) -> Tensor:
    """One step's sensor reading -> the observation image (B, C, 56, 56) float32 in [-1, 1].

    ``observation`` as the module docstring lists (a tensor, or a mapping with the
    dataset's keys). Raises a one-line ``ShapeError`` naming the expected shape.
    """
    check_sensor(sensor)
    if sensor == "rgb":
        rgb = _image(_pick(observation, "rgb", sensor), 3, sensor, "(B, 3, 56, 56)")
        return rgb.float() / 127.5 - 1.0
    if sensor == "depth":
        depth = _image(_pick(observation, "depth", sensor), 1, sensor, "(B, 1, 56, 56)")
        return depth.float() * (2.0 / depth_max) - 1.0
    if sensor == "rgbd":
        if isinstance(observation, Mapping):
            rgb = _image(_pick(observation, "rgb", sensor), 3, sensor, "rgb (B, 3, 56, 56)")
            depth = _image(_pick(observation, "depth", sensor), 1, sensor, "depth (B, 1, 56, 56)")
        else:
            both = _image(observation, 4, sensor, "(B, 4, 56, 56) = rgb 0..255 + depth m")
            rgb, depth = both[:, :3], both[:, 3:]
        return torch.cat([rgb.float() / 127.5 - 1.0, depth.float() * (2.0 / depth_max) - 1.0], 1)
    ranges = _pick(observation, sensor, sensor)
    check_shape(f"observation for sensor {sensor}", ranges, (None, None), "(B, beams)")
    return lidar_image(ranges.float(), lidar_fov, lidar_max)
