"""The ray network: a camera frame read as the scan a walls-only LIDAR would see.

:class:`RayNet` predicts, for each of ``rays`` directions across the camera's field
of view, the distance to the nearest wall of the floor plan and a scale (its
uncertainty); :func:`ray_nll` is the per-ray negative log-likelihood it is
trained with. Two kinds read cameras through it: the floor-plan-depth localizer
(:mod:`~pfnets.localization.floorplan_depth`, its whole observation model) and the
PF-net with a front end (``PFNetConfig.front_end``, the predicted scan drawn as
LIDAR-W's top-down image).

Shapes: images (B, C, 56, 56) in [-1, 1]; rays (B, rays) metres, ray 0 at
+fov/2 - half a ray (left), as the simulated LIDARs.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor, nn
from torch.nn import functional as F

from pfnets.errors import ConfigError
from pfnets.geometry import scan_angles
from pfnets.localization.observations import IMAGE_SIZE, sensor_channels
from pfnets.sampling import inverse_softplus
from pfnets.world.sensor_config import SensorConfig

__all__ = ["RayNet", "ray_nll", "column_resampler", "DENSITIES"]

#: The ray densities of :func:`ray_nll`.
DENSITIES = ("laplace", "gaussian")


def column_resampler(rays: int, fov_deg: float, camera_fov_deg: float, columns: int) -> Tensor:
    """(rays, columns): linear interpolation from image columns to ray directions.

    Ray j at angle a (:func:`~pfnets.geometry.scan_angles`, left positive) crosses the
    image plane at ``x = (1 - tan(a) / tan(camera_fov / 2)) / 2`` of the width from the
    left edge; column c's centre lies at ``(c + 1/2) / columns``.
    """
    angles = scan_angles(rays, fov_deg)
    x = (1 - np.tan(angles) / math.tan(math.radians(camera_fov_deg) / 2)) / 2
    u = np.clip(x * columns - 0.5, 0, columns - 1)
    lo = np.minimum(np.floor(u).astype(int), columns - 2)
    frac = u - lo
    out = np.zeros((rays, columns), np.float32)
    out[np.arange(rays), lo] = 1 - frac
    out[np.arange(rays), lo + 1] += frac
    return torch.from_numpy(out)


def _conv(cin: int, cout: int, stride: tuple[int, int]) -> list[nn.Module]:
    return [nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU()]


class _Context(nn.Module):
    """A residual 1-D convolution along the image columns (dilated: wide context)."""

    def __init__(self, channels: int, dilation: int) -> None:
        super().__init__()
        self.conv = nn.Conv1d(channels, channels, 3, padding=dilation, dilation=dilation)
        self.norm = nn.BatchNorm1d(channels)

    def forward(self, x: Tensor) -> Tensor:
        return x + F.relu(self.norm(self.conv(x)))


class RayNet(nn.Module):
    """Camera image (B, C, 56, 56) in [-1, 1] -> predicted rays: mean and scale (B, rays) m.

    The image is halved in height three times at full width (each column keeps its
    own features: a ray's answer lies in its column), the heights of each column
    are flattened into one vector (the row of the floor's edge is the cue to its
    distance, so the rows are not pooled away), then dilated 1-D convolutions along
    the columns give each column the context of its neighbours (a wall behind a
    chair continues on either side), and the columns are interpolated to the rays'
    directions. About 0.3 M parameters at ``width`` 32.

    Args:
        sensor: the camera it reads (``rgb`` 3 channels, ``depth`` 1, ``rgbd`` 4).
        rays, fov_deg: the predicted scan's layout (rays over fov_deg degrees).
        camera_fov_deg: the camera's horizontal field of view, degrees.
        width: the base channel count.
        min_scale: the smallest predicted scale, metres.
    """

    def __init__(
        self,
        sensor: str,
        rays: int = SensorConfig.lidar_beams,
        fov_deg: float = SensorConfig.lidar_fov_deg,
        camera_fov_deg: float = SensorConfig.fov_deg,
        width: int = 32,
        min_scale: float = 0.02,
    ) -> None:
        super().__init__()
        w = width
        self.min_scale = min_scale
        self.image = nn.Sequential(
            *_conv(sensor_channels(sensor), w, (2, 1)),
            *_conv(w, 2 * w, (2, 1)),
            *_conv(2 * w, 2 * w, (2, 1)),
        )
        rows = IMAGE_SIZE // 8
        self.columns = nn.Sequential(
            nn.Conv1d(2 * w * rows, 4 * w, 1, bias=False), nn.BatchNorm1d(4 * w), nn.ReLU()
        )
        self.context = nn.Sequential(*(_Context(4 * w, d) for d in (1, 2, 4, 8)))
        self.head = nn.Conv1d(4 * w, 2, 1)
        # Start near the typical wall distance (2.5 m) with a wide scale (1 m).
        start = torch.tensor([inverse_softplus(2.5), inverse_softplus(1.0)])
        self.head.bias = nn.Parameter(start)
        resample = column_resampler(rays, fov_deg, camera_fov_deg, IMAGE_SIZE)
        self.register_buffer("resample", resample, persistent=False)

    def forward(self, image: Tensor) -> tuple[Tensor, Tensor]:
        """(B, C, 56, 56) -> mean (B, rays) m and scale (B, rays) m (>= min_scale)."""
        x = self.image(image)  # (B, 2w, 7, 56)
        x = self.context(self.columns(x.flatten(1, 2)))
        raw = self.head(x) @ self.resample.T  # (B, 2, rays)
        mean = F.softplus(raw[:, 0])
        scale = F.softplus(raw[:, 1]) + self.min_scale
        return mean, scale


def ray_nll(mean: Tensor, scale: Tensor, target: Tensor, density: str = "laplace") -> Tensor:
    """Per-ray negative log-likelihood (B, rays) of the ``target`` ranges (B, rays) m under
    the predicted Laplace (``|t - m| / s + log 2s``) or Gaussian
    (``(t - m)^2 / 2s^2 + log s + log(2 pi) / 2``) of ``mean``, ``scale`` (B, rays) m."""
    if density == "laplace":
        return (target - mean).abs() / scale + torch.log(2 * scale)
    if density == "gaussian":
        return 0.5 * ((target - mean) / scale).square() + scale.log() + 0.5 * math.log(2 * math.pi)
    raise ConfigError(f"density: expected one of {list(DENSITIES)}, got {density!r}")
