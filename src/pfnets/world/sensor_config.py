"""The sensors' layout, without the renderer: :class:`SensorConfig` (the simulated camera
and LIDAR every dataset and model default takes), the sensor names, one step's frame.

Kept apart from :mod:`pfnets.world.sensors` (which imports pybullet) so that the
localization models can read the layout they default to without loading the renderer.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pfnets.errors import ConfigError, check_count
from pfnets.geometry import scan_angles

__all__ = ["SensorConfig", "SensorFrame", "SENSOR_NAMES", "lidar_angles"]

#: Sensor names a dataset can hold.
SENSOR_NAMES: tuple[str, ...] = ("rgb", "depth", "lidar", "lidar_w")


@dataclass(frozen=True)
class SensorConfig:
    """Camera and LIDAR parameters (metres, degrees where named ``_deg``)."""

    image_size: int = 56
    #: Render at this size, then average-pool down to ``image_size`` (anti-aliasing).
    render_size: int = 56
    fov_deg: float = 60.0
    camera_height: float = 1.2
    near: float = 0.05
    depth_max: float = 10.0
    lidar_beams: int = 54
    lidar_fov_deg: float = 60.0
    lidar_height: float = 0.3
    lidar_max: float = 10.0
    #: Light: ambient and diffuse coefficients of pybullet's tiny renderer for a room with
    #: the default :class:`~pfnets.world.plan.Light` (a room's own light scales them).
    light_ambient: float = 0.55
    light_diffuse: float = 0.45

    def __post_init__(self) -> None:
        check_count("image_size", self.image_size)  # before the modulo, which 0 would break
        check_count("lidar_beams", self.lidar_beams)
        if self.render_size % self.image_size != 0:
            raise ConfigError(
                f"SensorConfig.render_size must be a multiple of image_size={self.image_size}, "
                f"got {self.render_size}"
            )


@dataclass
class SensorFrame:
    """One step's readings: rgb (S, S, 3) uint8, depth (S, S) float32 m, lidar and
    lidar_w (n,) float32 m. Fields not asked for are None."""

    rgb: np.ndarray | None = None
    depth: np.ndarray | None = None
    lidar: np.ndarray | None = None
    lidar_w: np.ndarray | None = None


def lidar_angles(config: SensorConfig) -> np.ndarray:
    """Beam directions relative to the heading, radians (n,), from +fov/2 down to -fov/2
    (:func:`pfnets.geometry.scan_angles` of the config's beams and field of view)."""
    return scan_angles(config.lidar_beams, config.lidar_fov_deg)
