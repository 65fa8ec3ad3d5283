"""Classical Monte-Carlo localization with the observation models of ROS AMCL.

- :class:`BeamModelPF` (kind ``beam``): the beam model. Each beam's reading z is
  scored against the range z* ray cast in the map from the particle:
  ``z_hit exp(-(z - z*)^2 / 2 sigma_hit^2) + z_short lambda e^(-lambda z) [z < z*]
  + z_max [z = max] + z_rand / max``.
- :class:`LikelihoodFieldPF` (kind ``likelihood-field``): each beam's endpoint is
  scored by its distance d to the nearest wall: ``z_hit exp(-d^2 / 2 sigma_hit^2)
  + z_rand / max``, distances precomputed once per map (capped at
  ``max_obstacle_dist``); max-range readings are skipped.

Beams combine as a product (``combine="product"``, the textbook) or as AMCL does
(``"amcl"``: 1 + sum p^3). Any scan layout: ``beams`` over ``fov_deg`` (beam 0
leftmost, at +fov/2 - half a beam, as the simulated LIDARs), up to ``max_range``.
The map is the walls channel: the walls-only map is what LIDAR-W sees; with
``lidar`` the furniture is missing from it, as in the paper.

Motion: the paper's (the task's sigma_t, sigma_r; default) or AMCL's odometry
model (``motion="amcl"``, alpha1..alpha4: rotation noise from rotation and
translation, translation noise from translation and rotation). Resampling:
the task's (systematic every step on the localization tasks).

Shapes: states (B, K, 3) (x m, y m, theta rad); one step's scan (B, n) metres.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch
from scipy import ndimage
from torch import Tensor, nn

from pfnets import raycast
from pfnets.errors import ConfigError, ShapeError, check_shape
from pfnets.filtering import Injection, KLDSampling, LikelihoodMonitor, ParticleFilter
from pfnets.geometry import scan_angles
from pfnets.localization.classical import kernels
from pfnets.localization.maps import InteriorSampler, MapBatch
from pfnets.localization.model import (
    FilterSettings,
    LocalizationModel,
    built_kinds,
    model_class,
    register_model,
)
from pfnets.localization.motion import AMCLOdometryMotion
from pfnets.localization.observations import SCAN_SENSORS
from pfnets.world.sensor_config import SensorConfig

__all__ = [
    "ClassicalConfig",
    "BeamConfig",
    "LikelihoodFieldConfig",
    "BeamModelPF",
    "LikelihoodFieldPF",
    "ScanObservation",
    "scan_filter_kinds",
    "InteriorSampler",
    "scan_angles",
]


@dataclass(frozen=True)
class ClassicalConfig:
    """A classical particle filter's sensor, observation model and motion model.

    Attributes:
        sensor: the scan it reads, ``lidar_w`` (walls only) or ``lidar``.
        beams, fov_deg, max_range: the scan layout (54 beams over 60 degrees, 10 m:
            the simulated LIDAR's).
        beam_step: use every ``beam_step``-th beam (AMCL's ``max_beams``).
        z_hit, z_short, z_max, z_rand, sigma_hit (m), lambda_short (1/m): the beam
            model (ROS 1 defaults but sigma_hit); the likelihood field uses z_hit, z_rand,
            sigma_hit. Each kind's own config (:class:`BeamConfig`,
            :class:`LikelihoodFieldConfig`) sets sigma_hit and ``combine`` to what was
            tuned on the simulated houses; ``sigma_hit=0.2 combine=product`` gives the
            ROS / textbook model.
        max_obstacle_dist: the likelihood field's distance cap, metres.
        combine: ``product`` (sum of log p) or ``amcl`` (log(1 + sum p^3)).
        motion: ``paper`` (the task's noise) or ``amcl`` (alpha1..alpha4).
        alpha1..alpha4: AMCL's odometry noise (rot from rot, rot from trans, trans
            from trans, trans from rot).
        inject, alpha_slow, alpha_fast: random-particle injection
            (:mod:`pfnets.filtering.recovery`).
        kld, kld_min, kld_max: KLD-sampling, an adaptive particle count.
    """

    sensor: str = "lidar_w"
    beams: int = SensorConfig.lidar_beams
    fov_deg: float = SensorConfig.lidar_fov_deg
    max_range: float = SensorConfig.lidar_max
    beam_step: int = 1
    z_hit: float = 0.95
    z_short: float = 0.1
    z_max: float = 0.05
    z_rand: float = 0.05
    sigma_hit: float = 0.2
    lambda_short: float = 0.1
    max_obstacle_dist: float = 2.0
    combine: str = "product"
    motion: str = "paper"
    alpha1: float = 0.2
    alpha2: float = 0.2
    alpha3: float = 0.2
    alpha4: float = 0.2
    #: Random-particle injection when the likelihood drops (AMCL's recovery), on the
    #: tasks that resample; injected particles are uniform over the map's interior.
    inject: bool = False
    alpha_slow: float = 0.001
    alpha_fast: float = 0.1
    #: KLD-sampling on the tasks that resample: the particle count adapts between
    #: ``kld_min`` and ``kld_max`` (bins 0.5 m x 0.5 m x 10 degrees, AMCL's error 0.01
    #: and quantile 0.99); the task's K is only the initial count.
    kld: bool = False
    kld_min: int = 100
    kld_max: int = 5000

    def __post_init__(self) -> None:
        if self.sensor not in SCAN_SENSORS:
            raise ConfigError(f"sensor: expected one of {list(SCAN_SENSORS)}, got {self.sensor!r}")
        if self.beams < 1 or self.beam_step < 1:
            raise ConfigError(
                f"beams and beam_step: expected >= 1, got {self.beams}, {self.beam_step}"
            )
        if not (0 < self.fov_deg <= 360 and self.max_range > 0):
            raise ConfigError(
                f"fov_deg must be in (0, 360] and max_range > 0, got {self.fov_deg}, "
                f"{self.max_range}"
            )
        if self.combine not in ("product", "amcl"):
            raise ConfigError(f"combine: expected product or amcl, got {self.combine!r}")
        if self.motion not in ("paper", "amcl"):
            raise ConfigError(f"motion: expected paper or amcl, got {self.motion!r}")
        positive = ("sigma_hit", "lambda_short", "max_obstacle_dist")
        weights = ("z_hit", "z_short", "z_max", "z_rand", "alpha1", "alpha2", "alpha3", "alpha4")
        bad = [n for n in positive if not getattr(self, n) > 0]
        bad += [n for n in weights if not getattr(self, n) >= 0]
        if bad:
            raise ConfigError(f"{', '.join(bad)}: expected sigma/lambda/distance > 0, weights >= 0")
        if not 1 <= self.kld_min <= self.kld_max:
            raise ConfigError(
                f"kld_min, kld_max: expected 1 <= kld_min <= kld_max, got {self.kld_min}, "
                f"{self.kld_max}"
            )
        if not 0 < self.alpha_slow < self.alpha_fast <= 1:
            raise ConfigError(
                f"alpha_slow, alpha_fast: expected 0 < alpha_slow < alpha_fast <= 1, got "
                f"{self.alpha_slow}, {self.alpha_fast}"
            )
        if (self.z_rand <= 0 or self.z_max <= 0) and self.combine == "product":
            raise ConfigError(
                "z_rand, z_max: must be > 0 with combine=product (a log of 0 otherwise), got "
                f"{self.z_rand}, {self.z_max}"
            )


@dataclass(frozen=True)
class BeamConfig(ClassicalConfig):
    """The beam model's defaults: sigma_hit 1.2 m and AMCL's combination, tuned on the
    simulated houses' valid split (80.1 % one-room on LIDAR-W over the 820 test
    trajectories; ROS's 0.2 m with the product reached 42.5 % on 40 of them)."""

    sigma_hit: float = 1.2
    combine: str = "amcl"


@dataclass(frozen=True)
class LikelihoodFieldConfig(ClassicalConfig):
    """The likelihood field's defaults: sigma_hit 0.4 m and AMCL's combination, tuned on
    the simulated houses' valid split (80.6 % one-room on LIDAR-W, 820 test trajectories)."""

    sigma_hit: float = 0.4
    combine: str = "amcl"


class _MapGrids:
    """Per map of a batch, cropped to the map's own size and computed once per bind: the
    ray caster's wall distance grid in pixels (``raycast.distance_grid``, uint8) and
    the likelihood field's per-beam score (float32, see ``kernels``)."""

    def __init__(self, maps: MapBatch, config: ClassicalConfig, field: bool) -> None:
        c = config
        self.dist: list[np.ndarray] = []
        self.field: list[np.ndarray] = []
        self.origin = maps.origin.detach().cpu().double().numpy()
        self.resolution = maps.resolution.detach().cpu().double().numpy()
        for b, grid in enumerate(maps.wall_grids()):
            if not field:
                self.dist.append(raycast.distance_grid(grid))
                continue
            # Distance from each pixel centre to the nearest wall pixel centre, pixels.
            d = ndimage.distance_transform_edt(~grid) if grid.any() else np.full(grid.shape, 1e6)
            self.field.append(np.ascontiguousarray(self.score(d * self.resolution[b], c)))
        self.outside = float(self.score(np.array(c.max_obstacle_dist), c))

    @staticmethod
    def score(distance: np.ndarray, c: ClassicalConfig) -> np.ndarray:
        """The field's per-beam score at ``distance`` metres: log p (product) or p (amcl)."""
        d = np.minimum(distance, c.max_obstacle_dist)
        p = c.z_hit * np.exp(-(d**2) / (2 * c.sigma_hit**2)) + c.z_rand / c.max_range
        return (np.log(p) if c.combine == "product" else p).astype(np.float32)


class ScanObservation(nn.Module):
    """A classical observation model bound to a map batch: ``(states, scans) -> (B, K)``.

    ``model``: ``beam`` or ``field``. ``scans``: the sensor's (B, n) ranges in metres,
    or a dict holding them under the sensor's name.
    """

    def __init__(self, config: ClassicalConfig, model: Literal["beam", "field"], maps: MapBatch):
        super().__init__()
        self.config, self.model = config, model
        self.grids = _MapGrids(maps, config, field=model == "field")
        angles = scan_angles(config.beams, config.fov_deg)[:: config.beam_step]
        self.cos_b = np.cos(angles).astype(np.float32)
        self.sin_b = np.sin(angles).astype(np.float32)
        self.batch_size = maps.batch_size

    def forward(self, states: Tensor, scans: Tensor | dict[str, Tensor]) -> Tensor:
        """states (B, K, 3), one step's scans (B, n) -> log-likelihoods (B, K)."""
        c = self.config
        scan: Tensor = self.scan_of(scans)
        check_shape("states", states, (self.batch_size, None, 3), "(B, K, 3)")
        check_shape(f"{c.sensor} scans", scan, (self.batch_size, c.beams), "(B, beams)")
        pose = states.detach().cpu().float().numpy()
        ranges = scan.detach().cpu().float().numpy()
        out = np.empty(pose.shape[:2], np.float32)
        for b in range(self.batch_size):  # one map per batch element: a compiled call each
            self.score(b, np.ascontiguousarray(pose[b]), ranges[b], out[b])
        return torch.from_numpy(out).to(states.device, states.dtype)

    def scan_of(self, reading: Any) -> Any:
        """The sensor's scan(s) in ``reading``: the scans themselves, or a dict holding them
        under the sensor's name."""
        if not isinstance(reading, Mapping):
            return reading
        if self.config.sensor not in reading:
            raise ConfigError(
                f"the {self.model} model needs observation[{self.config.sensor!r}], "
                f"got keys {sorted(reading)}"
            )
        return reading[self.config.sensor]

    def score(self, b: int, states: np.ndarray, scan: np.ndarray, out: np.ndarray) -> None:
        """NumPy form for one map: ``states`` (K, 3) float32 contiguous on map ``b``, the
        full ``scan`` (beams,) metres -> log-likelihoods into ``out`` (K,) float32."""
        c, g = self.config, self.grids
        if scan.shape != (c.beams,):  # the kernels do not check bounds
            raise ShapeError(f"{c.sensor} scan: expected ({c.beams},) ranges, got {scan.shape}")
        ranges = np.ascontiguousarray(scan[:: c.beam_step], dtype=np.float32)
        combine = 0 if c.combine == "product" else 1
        args = (g.origin[b, 0], g.origin[b, 1], g.resolution[b], states, self.cos_b, self.sin_b,
                ranges, c.max_range)  # fmt: skip
        if self.model == "beam":
            kernels.beam_log_likelihood(g.dist[b], *args, c.z_hit, c.z_short, c.z_max,
                                        c.z_rand, c.sigma_hit, c.lambda_short, combine,
                                        out)  # fmt: skip
        else:
            kernels.field_log_likelihood(g.field[b], *args, g.outside, combine, out)


class _ClassicalPF(LocalizationModel):
    """The classical filters' shared part: sensors, motion, config; no parameters."""

    config_class = ClassicalConfig
    observation_kind: Literal["beam", "field"]
    learned = False

    def __init__(self, config: ClassicalConfig | None = None) -> None:
        super().__init__()
        self.config = config or self.config_class()
        kernels.warm_up()

    @property
    def sensors(self) -> tuple[str, ...]:
        """The scan it reads (``lidar_w`` or ``lidar``)."""
        return (self.config.sensor,)

    def transition_model(
        self, settings: FilterSettings, generator: torch.Generator | None = None
    ) -> Callable[[Tensor, Tensor], Tensor]:
        """The paper's motion with the task's noise, or AMCL's odometry model."""
        c = self.config
        if c.motion == "amcl":
            return AMCLOdometryMotion((c.alpha1, c.alpha2, c.alpha3, c.alpha4), generator)
        return super().transition_model(settings, generator)

    def observation_model(self, maps: MapBatch) -> ScanObservation:
        """The observation model on ``maps`` (distance transforms computed here, once)."""
        return ScanObservation(self.config, self.observation_kind, maps)

    def online_motion(
        self, settings: FilterSettings, rng: np.random.Generator
    ) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
        """AMCL's motion as the compiled ``kernels.amcl_motion`` (standard normals
        ``rng.standard_normal((K, 3), float32)`` per call); the paper's motion as the
        base class runs it."""
        c = self.config
        if c.motion != "amcl":
            return super().online_motion(settings, rng)
        alphas = (c.alpha1, c.alpha2, c.alpha3, c.alpha4)

        def motion(states: np.ndarray, odometry: np.ndarray) -> np.ndarray:
            eps = rng.standard_normal(states.shape, dtype=np.float32)
            out = np.empty_like(states)
            dx, dy, dtheta = odometry
            kernels.amcl_motion(states, dx, dy, dtheta, *alphas, eps, out)
            return out

        return motion

    def online_scorer(self, maps: MapBatch) -> Callable[[np.ndarray, Any], np.ndarray]:
        """The compiled :meth:`ScanObservation.score` on the one map of ``maps``; the
        reading is the scan (beams,) metres or a dict holding it under the sensor's name."""
        if maps.batch_size != 1:  # before the distance transforms are built
            raise ShapeError(f"maps: expected one map, got a batch of {maps.batch_size}")
        observation = self.observation_model(maps)

        def score(states: np.ndarray, reading: Any) -> np.ndarray:
            out = np.empty(len(states), np.float32)
            scan = np.asarray(observation.scan_of(reading), np.float32)
            observation.score(0, states, scan, out)
            return out.astype(np.float64)

        return score

    def particle_filter(
        self,
        maps: MapBatch,
        settings: FilterSettings = FilterSettings(),  # noqa: B008 (immutable)
        generator: torch.Generator | None = None,
    ) -> ParticleFilter:
        """The task's filter; on a task that resamples, ``kld`` adapts the particle count
        and ``inject`` adds random particles over the map's interior when the
        likelihood drops."""
        observation: nn.Module = self.observation_model(maps)
        c = self.config
        # The model's own KLD-sampling, else the task's (FilterSettings.kld_max), not both.
        resampler = settings.resampler if c.kld else settings.resampler_for()
        if c.kld and resampler is not None:
            bins = (0.5, 0.5, math.radians(10.0))
            resampler = KLDSampling(resampler, bins, 0.01, 2.326, c.kld_min, c.kld_max, (2,))
        if (c.inject or settings.inject) and resampler is not None:
            observation = LikelihoodMonitor(observation)
            resampler = Injection(
                resampler,
                InteriorSampler(maps),
                observation,
                self.config.alpha_slow,
                self.config.alpha_fast,
            )
        return self.assemble_filter(settings, generator, observation, resampler)

    def extra_repr(self) -> str:
        return repr(self.config)


@register_model
class BeamModelPF(_ClassicalPF):
    """Monte-Carlo localization with AMCL's beam model (kind ``beam``)."""

    config_class = BeamConfig

    kind = "beam"
    observation_kind = "beam"


def scan_filter_kinds() -> tuple[str, ...]:
    """The registered kinds that filter a laser scan as built, with a
    :class:`ClassicalConfig` (``beam``, ``likelihood-field``): what a log or a LIDAR
    task can run without a model file, set by ``ClassicalConfig`` fields."""
    return tuple(
        k for k in built_kinds() if issubclass(model_class(k).config_class, ClassicalConfig)
    )


@register_model
class LikelihoodFieldPF(_ClassicalPF):
    """Monte-Carlo localization with AMCL's likelihood field (kind ``likelihood-field``)."""

    config_class = LikelihoodFieldConfig

    kind = "likelihood-field"
    observation_kind = "field"
