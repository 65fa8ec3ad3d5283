"""The floor-plan-depth localizer (kind ``floorplan-depth``): a camera read as a scan.

The observation model of F3Loc (Chen et al., CVPR 2024) and UnLoc (2025) on pfnets'
particle filter. An image network (:class:`RayNet`) reads one camera frame (RGB,
depth or both) and predicts, for each of ``rays`` directions across the camera's
field of view, the distance to the nearest wall of the floor plan and a scale
(its uncertainty): the scan a walls-only LIDAR would read (LIDAR-W), which every
simulated frame carries and which the network is trained to predict, frame by
frame (:mod:`pfnets.training.frames`), with the Laplace (or Gaussian) negative
log-likelihood. The floor plan sees no furniture, and neither does the target:
the network learns to look past the chairs.

A particle's log-likelihood compares the predicted rays with the rays cast in
the map from the particle (the beam model's compiled ray casting on the map's
distance grid, :func:`~pfnets.localization.ray_kernels.ray_log_likelihood`):
per ray, ``log((1 - z_rand) f(z* | mean, s) + z_rand / max_range)`` with
``s = sqrt(scale^2 + scale_floor^2)``, the sum over rays times ``ray_weight``
(neighbouring rays err together, so their product is tempered). The network's
scale is its error at the true pose; ``scale_floor`` adds, in quadrature, the
rays' spread over the particles near it (a particle 0.2 m and 5 degrees off reads
a wall 3 m away about 0.3 m off), as the beam model's ``sigma_hit`` does. Motion:
the paper's, with the task's noise. The image network runs once per step and batch
element, not per particle, so a step costs one small network call and K ray casts.

Shapes: images (B, C, 56, 56) as the datasets store them (see
:mod:`~pfnets.localization.observations`); predicted rays (B, rays) metres, ray 0
at +fov/2 - half a ray (left), as the simulated LIDARs; states (B, K, 3).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor, nn

from pfnets import raycast
from pfnets.errors import ConfigError, check_shape
from pfnets.geometry import scan_angles
from pfnets.localization import ray_kernels
from pfnets.localization.maps import MapBatch
from pfnets.localization.model import LocalizationModel, register_model
from pfnets.localization.observations import encode_observation
from pfnets.localization.ray_net import DENSITIES, RayNet
from pfnets.world.sensor_config import SensorConfig

__all__ = ["FloorplanDepthConfig", "RayObservation", "FloorplanDepthPF"]

_CAMERA_SENSORS = ("rgb", "depth", "rgbd")


@dataclass(frozen=True)
class FloorplanDepthConfig:
    """The floor-plan-depth model: its camera, its rays, its network and its likelihood.

    Attributes:
        sensor: the camera it reads: ``rgb``, ``depth`` or ``rgbd``.
        rays, fov_deg, max_range: the predicted scan's layout (the simulated LIDAR-W's:
            54 rays over 60 degrees, up to 10 m).
        camera_fov_deg: the camera's horizontal field of view (the simulated camera's).
        depth_max: the depth encoding's range, metres (as the datasets clip depth).
        width: the network's base channel count.
        density: ``laplace`` or ``gaussian``, in training and in the likelihood.
        min_scale: the smallest predicted scale, metres.
        z_rand: the likelihood's uniform floor against rays the network got wrong.
        ray_weight: the factor on the sum of the rays' log-likelihoods.
        scale_floor: metres added in quadrature to the predicted scale in the
            likelihood (not in training); 0 uses the network's scale as it is.
    """

    sensor: str = "depth"
    rays: int = SensorConfig.lidar_beams
    fov_deg: float = SensorConfig.lidar_fov_deg
    max_range: float = SensorConfig.lidar_max
    camera_fov_deg: float = SensorConfig.fov_deg
    depth_max: float = SensorConfig.depth_max
    width: int = 32
    density: str = "laplace"
    min_scale: float = 0.02
    z_rand: float = 0.05
    ray_weight: float = 0.5
    scale_floor: float = 0.0

    def __post_init__(self) -> None:
        if self.sensor not in _CAMERA_SENSORS:
            raise ConfigError(
                f"sensor: the floor-plan-depth model reads a camera, one of "
                f"{list(_CAMERA_SENSORS)}; got {self.sensor!r}"
            )
        if self.density not in DENSITIES:
            raise ConfigError(f"density: expected one of {list(DENSITIES)}, got {self.density!r}")
        if self.rays < 1 or self.width < 1:
            raise ConfigError(f"rays, width: expected >= 1, got {self.rays}, {self.width}")
        if not (0 < self.fov_deg <= self.camera_fov_deg < 180):
            raise ConfigError(
                f"fov_deg, camera_fov_deg: expected 0 < fov_deg <= camera_fov_deg < 180 (the "
                f"rays within the camera's view), got {self.fov_deg}, {self.camera_fov_deg}"
            )
        positive = ("max_range", "depth_max", "min_scale", "ray_weight")
        bad = [n for n in positive if not getattr(self, n) > 0]
        if self.scale_floor < 0:
            bad.append("scale_floor")
        if bad or not 0 < self.z_rand < 1:
            raise ConfigError(
                f"{', '.join(bad) or 'z_rand'}: expected max_range, depth_max, min_scale, "
                f"ray_weight > 0, scale_floor >= 0 and 0 < z_rand < 1"
            )

    @property
    def sensors(self) -> tuple[str, ...]:
        """The dataset sensors the camera's frames come from."""
        return ("rgb", "depth") if self.sensor == "rgbd" else (self.sensor,)


class RayObservation(nn.Module):
    """The floor-plan-depth observation model bound to a map batch:
    ``(states (B, K, 3), one step's frames) -> (B, K)`` log-likelihoods.

    The map's distance grids for the ray caster are built once here. The result
    carries no gradient (the rays are cast by a compiled kernel); the network is
    trained per frame instead.
    """

    def __init__(self, model: FloorplanDepthPF, maps: MapBatch) -> None:
        super().__init__()
        self.model = model
        self.batch_size = maps.batch_size
        self.dist = [raycast.distance_grid(grid) for grid in maps.wall_grids()]
        self.origin = maps.origin.detach().cpu().double().numpy()
        self.resolution = maps.resolution.detach().cpu().double().numpy()
        c = model.config
        angles = scan_angles(c.rays, c.fov_deg)
        self.cos_b = np.cos(angles).astype(np.float32)
        self.sin_b = np.sin(angles).astype(np.float32)

    def forward(self, states: Tensor, observation: Tensor | Mapping[str, Tensor]) -> Tensor:
        """states (B, K, 3), one step's frames -> log-likelihoods (B, K)."""
        check_shape("states", states, (self.batch_size, None, 3), "(B, K, 3)")
        with torch.no_grad():
            mean, scale = self.model.predict(observation)
        out = self.score(
            states.detach().cpu().float().numpy(),
            mean.cpu().float().numpy(),
            scale.cpu().float().numpy(),
        )
        return torch.from_numpy(out).to(states.device, states.dtype)

    def score(self, states: np.ndarray, mean: np.ndarray, scale: np.ndarray) -> np.ndarray:
        """NumPy form: states (B, K, 3), predicted rays mean and scale (B, rays) metres ->
        log-likelihoods (B, K) float32."""
        c = self.model.config
        out = np.empty(states.shape[:2], np.float32)
        gaussian = int(c.density == "gaussian")
        if c.scale_floor > 0:
            scale = np.sqrt(np.square(scale) + np.float32(c.scale_floor) ** 2)
        for b in range(states.shape[0]):  # one map per batch element: a compiled call each
            ray_kernels.ray_log_likelihood(
                self.dist[b], self.origin[b, 0], self.origin[b, 1], self.resolution[b],
                np.ascontiguousarray(states[b], np.float32), self.cos_b, self.sin_b,
                np.ascontiguousarray(mean[b], np.float32),
                np.ascontiguousarray(scale[b], np.float32), c.max_range, c.z_rand, gaussian,
                c.ray_weight, out[b],
            )  # fmt: skip
        return out


@register_model
class FloorplanDepthPF(LocalizationModel):
    """Monte-Carlo localization with the floor-plan-depth observation model (see the
    module), kind ``floorplan-depth``; its parameters are the :class:`RayNet`'s."""

    kind = "floorplan-depth"
    kind_version = 1
    config_class = FloorplanDepthConfig

    def __init__(self, config: FloorplanDepthConfig | None = None) -> None:
        super().__init__()
        self.config = config or FloorplanDepthConfig()
        c = self.config
        self.net = RayNet(c.sensor, c.rays, c.fov_deg, c.camera_fov_deg, c.width, c.min_scale)
        ray_kernels.warm_up()

    @property
    def sensors(self) -> tuple[str, ...]:
        """The dataset sensors it reads (``rgb`` and ``depth`` for ``rgbd``)."""
        return self.config.sensors

    def encode(self, observation: Tensor | Mapping[str, Tensor]) -> Tensor:
        """One step's frames (or the sensor's tensor) -> the (B, C, 56, 56) image in [-1, 1]."""
        image = encode_observation(self.config.sensor, observation, depth_max=self.config.depth_max)
        return image.to(self.net.head.weight.dtype)

    def predict(self, observation: Tensor | Mapping[str, Tensor]) -> tuple[Tensor, Tensor]:
        """One step's frames -> the predicted rays' mean and scale (B, rays), metres."""
        return self.net(self.encode(observation))

    def observation_model(self, maps: MapBatch) -> RayObservation:
        """The observation model on ``maps`` (the distance grids built here, once)."""
        return RayObservation(self, maps)

    def regularized_parameters(self) -> list[Tensor]:
        """The convolution kernels."""
        return [m.weight for m in self.net.modules() if isinstance(m, (nn.Conv1d, nn.Conv2d))]

    def extra_repr(self) -> str:
        return repr(self.config)
