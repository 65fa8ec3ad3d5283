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
from pfnets.world.depth_scan import DepthScanConfig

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
    #: The LIDAR (:mod:`pfnets.world.depth_scan`, made from the depth frame): beams over
    #: ``lidar_fov_deg`` (at most the camera's), the height band above the floor whose
    #: points make the scan, and the range read where a beam has none.
    lidar_beams: int = 54
    lidar_fov_deg: float = 60.0
    lidar_min_height: float = 0.1
    lidar_max_height: float = 2.0
    lidar_max: float = 10.0
    #: The height of the planar scanner (:class:`~pfnets.world.lidar.GridLidar`, a laser
    #: cast in one horizontal plane, as a robot's): not the datasets' LIDAR.
    lidar_height: float = 0.3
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
        if self.lidar_fov_deg > self.fov_deg:
            raise ConfigError(
                f"SensorConfig.lidar_fov_deg: the LIDAR is made from the camera's depth frame, "
                f"so it sees at most the camera's {self.fov_deg} degrees, got {self.lidar_fov_deg}"
            )
        self.depth_scan  # noqa: B018 (validates the band and the range)

    @property
    def depth_scan(self) -> DepthScanConfig:
        """The LIDAR's layout as :func:`~pfnets.world.depth_scan.depth_to_scan` takes it."""
        return DepthScanConfig(
            self.lidar_beams, self.lidar_fov_deg, self.lidar_min_height, self.lidar_max_height,
            self.lidar_max,
        )  # fmt: skip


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
