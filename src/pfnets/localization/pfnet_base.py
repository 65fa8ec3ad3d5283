"""What the two PF-net kinds share: the config, the observation branch, the dense
output and the LocalizationModel around them (paper section 4).

The kinds are one file each, built on this one: the faithful PF-net
(:mod:`~pfnets.localization.pfnet`, kind ``pfnet``, ``map_features="local"``: the
map branch on every particle's local map) and the fast one
(:mod:`~pfnets.localization.pfnet_fast`, kind ``pfnet-fast``, ``"global"``: map
features once per map). :func:`build_pfnet` picks the kind a config names, from
the registry. The tensor code of both is :mod:`~pfnets.localization.pfnet_core`;
the layers, conventions and our departures from the authors' code are written
out in ``docs/network.md``.

Shapes: B batch, K particles, S steps; poses (x m, y m, theta rad), world frame.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any, cast

import torch
from torch import Tensor, nn

from pfnets.config import from_dict
from pfnets.errors import ConfigError, ShapeError, check_count, check_shape
from pfnets.localization.layers import (
    LayerNorm2d,
    LocallyConnected2d,
    ParallelConv,
    as_channels_last,
    init_kernel,
    max_pool_same,
)
from pfnets.localization.local_maps import PreparedMap, prepare_map
from pfnets.localization.maps import MapBatch
from pfnets.localization.model import FilterSettings, LocalizationModel, model_class
from pfnets.localization.motion import PFNetTransition, SeededTransition
from pfnets.localization.observations import (
    check_sensor,
    encode_observation,
    lidar_image,
    sensor_channels,
)
from pfnets.localization.pfnet_core import FEATURE_SIDE, LOCAL_MAP_CELL, OBS_FEATURE_CHANNELS
from pfnets.localization.ray_net import RayNet
from pfnets.world.house_maps import map_channel_count
from pfnets.world.sensor_config import SensorConfig

__all__ = [
    "MAP_MODES",
    "FRONT_END_SENSORS",
    "BACKENDS",
    "OBSERVATION_FEATURES",
    "PFNetConfig",
    "ObservationBranch",
    "ObservationEncoder",
    "PFNetObservationBase",
    "PFNetBase",
    "build_pfnet",
    "map_mode_channels",
]

MAP_MODES: dict[str, tuple[str, ...]] = {
    "walls": ("walls",),
    "walls+doors": ("walls", "doors"),
    "walls+rooms": ("walls", "rooms"),
    "walls+doors+rooms": ("walls", "doors", "rooms"),
}
"""Map mode -> the dataset's ``map_channels`` (``TrajectoryDataset(map_channels=...)``)."""

OBSERVATION_FEATURES = "observation_features"
"""The key under which a training segment's readings carry their precomputed observation
features (B, S, 16, 14, 14) (:meth:`PFNet.segment_observations`); no sensor's name."""

BACKENDS = ("torch", "numba", "auto")
"""Values of ``PFNetConfig.backend``: where the fast variant's per-particle part runs."""


#: The sensors a ``front_end`` reads (the cameras).
FRONT_END_SENSORS = ("rgb", "depth", "rgbd")


def map_mode_channels(mode: str) -> int:
    """Channels of a map mode: walls 1, walls+doors 2, walls+rooms 9, walls+doors+rooms 10."""
    if mode not in MAP_MODES:
        raise ConfigError(f"unknown map mode {mode!r}; expected one of {list(MAP_MODES)}")
    return map_channel_count(MAP_MODES[mode])


@dataclass(frozen=True)
class PFNetConfig:
    """PF-net's settings; the defaults are the paper's training setting for RGB.

    Attributes:
        sensor: one of ``rgb``, ``depth``, ``rgbd``, ``lidar``, ``lidar_w``.
        map_mode: ``walls``, ``walls+doors``, ``walls+rooms`` or ``walls+doors+rooms``.
        sigma_t: transition noise std on x and y, metres (paper: 0 to train and track,
            0.04 for global localization).
        sigma_r: transition noise std on theta, radians (paper: 0, or 5 degrees).
        learn_sigmas: make sigma_t, sigma_r trainable (softplus-parameterized; both > 0).
        depth_max: metres mapped to +1 by the depth scaling (the sensor's range).
        lidar_beams, lidar_fov_deg, lidar_max: the LIDAR's beam count, field of view
            (degrees) and max range (m), recorded so that a real scan can be resampled to
            the layout the model was trained on (the simulated sensors' by default).
        merge_convs: in the map branch, run parallel convolutions of equal dilation as
            one convolution with zero-padded kernels (faster, equal up to rounding).
        channels_last: run both branches in channels-last memory (faster, equal up to
            rounding).
        chunk_size: particles per block of the per-particle computation (cache
            blocking; None: all at once). Results do not depend on it.
        bf16: run the per-particle convolutions and matmuls under bfloat16 autocast
            (AMX on this CPU): an opt-in inference fast path, not the faithful float32
            one (log-likelihoods differ by ~1e-2; see the tests for the bound).
        map_features: ``"local"`` (the paper's, :class:`PFNetObservation`: the map
            branch on every particle's local map, every step) or ``"global"`` (the
            fast variant, :class:`~pfnets.localization.pfnet_fast.FastPFNetObservation`:
            a translation-equivariant map branch run once per map at
            ``orientation_bins`` headings, its features sampled per particle). The
            two are different networks (their layer norms and joint layers differ);
            a model file records which.
        orientation_bins: headings of the global map features (360 / bins degrees apart).
        observation_width: the observation branch's first-layer filters as a share of
            the paper's 384 (1.0); 0.25 costs ~4x less to train.
        backend: where the fast variant's per-particle part (window sampling and
            joint layer) runs: ``"torch"`` (differentiable, any device), ``"numba"``
            (the fused CPU kernel of :mod:`~pfnets.localization.fast_kernels`, no
            gradient: a call that needs one, or on another device, raises
            ConfigError) or ``"auto"`` (numba on CPU when no gradient is required,
            else torch). The faithful variant runs torch only (``"numba"`` is refused).
        front_end: a camera ``sensor`` (rgb, depth, rgbd) read through a floor-plan-depth
            network (:class:`~pfnets.localization.ray_net.RayNet`, layer
            ``front_end``) that predicts the walls-only LIDAR's scan (``lidar_beams``
            rays over ``lidar_fov_deg``, up to ``lidar_max``) from the image; the
            observation branch then reads that scan as LIDAR-W's top-down image. The
            front end is trained per frame against the LIDAR-W scans (and usually
            frozen after: the rasterization passes no gradient back to it).
        observation_scale: a factor on every log-likelihood the observation model
            gives (1: the network's own). A filter multiplies the likelihoods of
            many correlated frames, so a model trained on single frames can be
            over-confident over a trajectory; the factor is tuned on validation
            trajectories (as the floor-plan-depth model's ``ray_weight``).
    """

    sensor: str = "rgb"
    map_mode: str = "walls"
    sigma_t: float = 0.0
    sigma_r: float = 0.0
    learn_sigmas: bool = False
    depth_max: float = SensorConfig.depth_max
    lidar_beams: int = SensorConfig.lidar_beams
    lidar_fov_deg: float = SensorConfig.lidar_fov_deg
    lidar_max: float = SensorConfig.lidar_max
    merge_convs: bool = True
    channels_last: bool = True
    chunk_size: int | None = 64
    bf16: bool = False
    map_features: str = "local"
    orientation_bins: int = 16
    observation_width: float = 1.0
    backend: str = "auto"
    front_end: bool = False
    observation_scale: float = 1.0

    def __post_init__(self) -> None:
        check_sensor(self.sensor)
        if self.front_end and self.sensor not in FRONT_END_SENSORS:
            raise ConfigError(
                f"front_end: a floor-plan-depth front end reads a camera, one of "
                f"{list(FRONT_END_SENSORS)}; got sensor {self.sensor!r}"
            )
        map_mode_channels(self.map_mode)
        if self.sigma_t < 0 or self.sigma_r < 0:
            raise ConfigError(
                f"sigmas must be >= 0, got sigma_t={self.sigma_t}, sigma_r={self.sigma_r}"
            )
        if self.learn_sigmas and (self.sigma_t <= 0 or self.sigma_r <= 0):
            raise ConfigError(
                "learn_sigmas needs initial sigma_t > 0 and sigma_r > 0 (softplus cannot "
                f"reach 0), got sigma_t={self.sigma_t}, sigma_r={self.sigma_r}"
            )
        if self.chunk_size is not None:
            check_count("chunk_size", self.chunk_size)
        if self.map_features not in ("local", "global"):
            raise ConfigError(
                f"map_features must be 'local' or 'global', got {self.map_features!r}"
            )
        if not self.observation_scale > 0:
            raise ConfigError(f"observation_scale must be > 0, got {self.observation_scale}")
        if not 0 < self.observation_width <= 4:
            raise ConfigError(f"observation_width must be in (0, 4], got {self.observation_width}")
        check_count("orientation_bins", self.orientation_bins)
        if self.depth_max <= 0 or self.lidar_max <= 0 or not 0 < self.lidar_fov_deg <= 360:
            raise ConfigError(
                "depth_max and lidar_max must be > 0 and lidar_fov_deg in (0, 360], got "
                f"{self.depth_max}, {self.lidar_max}, {self.lidar_fov_deg}"
            )
        if self.backend not in BACKENDS:
            raise ConfigError(f"backend must be one of {list(BACKENDS)}, got {self.backend!r}")
        if self.backend == "numba" and self.map_features != "global":
            raise ConfigError(
                "backend 'numba' is the fast variant's kernel: it needs map_features='global', "
                f"got {self.map_features!r}"
            )

    @property
    def observation_channels(self) -> int:
        """Channels of the observation image (rgb 3, depth 1, rgbd 4, lidar 1; 1 with a
        front end: the predicted scan's top-down image)."""
        return 1 if self.front_end else sensor_channels(self.sensor)

    @property
    def map_channel_count(self) -> int:
        """Channels of the map (walls 1, +doors 2, +rooms 9, all 10)."""
        return map_mode_channels(self.map_mode)

    @property
    def dataset_map_channels(self) -> tuple[str, ...]:
        """The ``map_channels`` argument of ``TrajectoryDataset`` for this map mode."""
        return MAP_MODES[self.map_mode]

    @property
    def kind(self) -> str:
        """The model kind of this config: ``pfnet`` (map features ``local``, the paper's) or
        ``pfnet-fast`` (``global``)."""
        return "pfnet-fast" if self.map_features == "global" else "pfnet"

    @property
    def dataset_sensors(self) -> tuple[str, ...]:
        """The ``sensors`` argument of ``TrajectoryDataset`` for this sensor."""
        return ("rgb", "depth") if self.sensor == "rgbd" else (self.sensor,)


class ObservationBranch(nn.Module):
    """Observation image (B, C, 56, 56) -> observation features (B, 16, 14, 14).

    ``width`` scales the first layer's filters (the paper's 128, 128, 64, 64 at 1).
    Both variants use it.
    """

    def __init__(self, channels: int, merge: bool, width: float = 1.0) -> None:
        super().__init__()
        specs1 = [
            (max(1, round(f * width)), k, d)
            for f, k, d in [(128, 3, 1), (128, 5, 1), (64, 5, 2), (64, 5, 4)]
        ]
        wide = sum(f for f, _, _ in specs1)
        self.conv1 = ParallelConv(channels, specs1, merge)
        self.norm1 = LayerNorm2d(wide, 2 * FEATURE_SIDE, 2 * FEATURE_SIDE)
        self.conv2 = ParallelConv(wide, [(OBS_FEATURE_CHANNELS, 3, 1)], merge)
        self.norm2 = LayerNorm2d(OBS_FEATURE_CHANNELS, FEATURE_SIDE, FEATURE_SIDE)

    def forward(self, x: Tensor) -> Tensor:
        # The max-pool is per channel: pooling each convolution's output before the
        # concatenation gives the same numbers and copies a quarter as much (on a
        # channels-last batch the concatenation interleaves channels, pixel by pixel).
        x = torch.cat([max_pool_same(part) for part in self.conv1.parts(x)], 1)
        return self.norm2(max_pool_same(self.conv2(self.norm1(x))))


class ObservationEncoder(nn.Module):
    """The reading's side of a PF-net observation model, shared by every model built on
    its branches: the map check, the sensor's encoding (through a camera's front end when
    there is one) and the observation branch on one step, S steps or a training segment's
    precomputed features. Subclasses set ``config`` (a :class:`PFNetConfig`),
    ``observation_branch`` and ``front_end``."""

    config: PFNetConfig
    observation_branch: ObservationBranch
    front_end: nn.Module | None

    @property
    def dtype(self) -> torch.dtype:
        """The branches' floating-point type (the images are cast to it)."""
        return next(self.observation_branch.parameters()).dtype

    def prepare_map(self, maps: MapBatch) -> PreparedMap:
        """Check, scale and filter a map batch once (:func:`~.local_maps.prepare_map`)."""
        if maps.channels != self.config.map_channel_count:
            raise ShapeError(
                f"expected map (B, {self.config.map_channel_count}, H, W) for map mode "
                f"{self.config.map_mode}, got {tuple(maps.map.shape)}"
            )
        return prepare_map(maps.map, maps.size, maps.resolution, maps.origin, LOCAL_MAP_CELL)

    def encode(self, observation: Tensor | Mapping[str, Tensor]) -> Tensor:
        """The sensor reading as the (B, C, 56, 56) image in [-1, 1] (checked); with a
        front end, the top-down image (B, 1, 56, 56) of the scan it predicts."""
        c = self.config
        lidar_fov, lidar_max = math.radians(c.lidar_fov_deg), c.lidar_max
        image = encode_observation(
            c.sensor, observation, depth_max=c.depth_max, lidar_fov=lidar_fov, lidar_max=lidar_max
        )
        if self.front_end is None:
            return image
        image = image.to(self.dtype)
        if c.channels_last:
            # The front end's convolutions run ~1.6 x faster on a channels-last image.
            image = as_channels_last(image)
        ranges, _ = self.front_end(image)
        return lidar_image(ranges.clamp(max=lidar_max), lidar_fov, lidar_max)

    def observation_features(self, observation: Tensor | Mapping[str, Tensor]) -> Tensor:
        """(B, 16, 14, 14): the observation branch, once per batch element."""
        image = self.encode(observation).to(self.dtype)
        if self.config.channels_last:
            image = as_channels_last(image)
        return self.observation_branch(image)

    def sequence_features(self, observations: Tensor | Mapping[str, Tensor]) -> Tensor:
        """(B, S, 16, 14, 14): :meth:`observation_features` of S steps of readings
        (B, S, ...) (a tensor or the dataset's dict), in one call on their B * S frames."""
        frames: Tensor | dict[str, Tensor]
        if isinstance(observations, Mapping):
            frames = {k: v.flatten(0, 1) for k, v in observations.items()}
            lead = next(iter(observations.values())).shape[:2]
        else:
            frames, lead = observations.flatten(0, 1), observations.shape[:2]
        return self.observation_features(frames).unflatten(0, lead)

    def step_features(self, observation: Tensor | Mapping[str, Tensor]) -> Tensor:
        """(B, 16, 14, 14) of one step: the precomputed ``observation[OBSERVATION_FEATURES]``
        of a training segment (:meth:`PFNet.segment_observations`) when there, else
        :meth:`observation_features` of the reading."""
        if isinstance(observation, Mapping) and OBSERVATION_FEATURES in observation:
            features = observation[OBSERVATION_FEATURES]
            side, channels = FEATURE_SIDE, OBS_FEATURE_CHANNELS
            check_shape(
                OBSERVATION_FEATURES, features, (None, channels, side, side),
                f"(B, {channels}, {side}, {side})",
            )  # fmt: skip
            return features
        return self.observation_features(observation)


class PFNetObservationBase(ObservationEncoder):
    """What both PF-net observation models share: config, observation branch, dense output.

    Subclasses (:class:`PFNetObservation`, the faithful variant, and
    :class:`~pfnets.localization.pfnet_fast.FastPFNetObservation`) give their map
    branch and joint layers (``joints``: attribute name -> layer) and add ``bind``;
    ``pooled`` is the dense layer's input size.
    """

    joint_layers: list[LocallyConnected2d]
    map_branch: nn.Module

    def __init__(
        self,
        config: PFNetConfig,
        map_branch: nn.Module,
        joints: dict[str, LocallyConnected2d],
        pooled: int,
    ) -> None:
        super().__init__()
        self.config = config
        self.map_branch = map_branch
        # Merging does not pay on the observation branch (3 input channels; measured).
        self.observation_branch = ObservationBranch(
            config.observation_channels, merge=False, width=config.observation_width
        )
        # Registered in this order (map branch, observation branch, joint layers, dense):
        # parameters() keeps the order of the model files and of optimizer checkpoints.
        for name, layer in joints.items():
            self.add_module(name, layer)
        self.joint_layers = list(joints.values())
        self.dense = nn.Linear(pooled, 1)
        init_kernel(self.dense.weight, pooled)
        nn.init.zeros_(self.dense.bias)
        self.front_end: nn.Module | None = None
        if config.front_end:
            self.front_end = RayNet(config.sensor, config.lidar_beams, config.lidar_fov_deg)

    def extra_repr(self) -> str:
        return f"sensor={self.config.sensor!r}, map_mode={self.config.map_mode!r}"

    def bind(self, maps: MapBatch) -> nn.Module:
        """This model with a map batch attached: ``bound(states, observation) -> (B, K)``
        (each variant prepares its maps its own way)."""
        raise NotImplementedError

    def kernels(self) -> list[Tensor]:
        """The convolution, locally-connected and dense weights (what the paper's L2 covers)."""
        out: list[Tensor] = []
        for branch in (self.map_branch, self.observation_branch):
            for conv in (branch.conv1, branch.conv2):
                out.extend(cast(ParallelConv, conv).weights)
        return [*out, *(layer.weight for layer in self.joint_layers), self.dense.weight]

    def scaled(self, log_likelihood: Tensor) -> Tensor:
        """The log-likelihoods times ``config.observation_scale`` (unchanged at 1)."""
        scale = self.config.observation_scale
        return log_likelihood if scale == 1 else log_likelihood * scale

    def checked_features(
        self,
        states: Tensor,
        observation: Tensor | Mapping[str, Tensor],
        batch: int,
        channels: int | None = None,
    ) -> Tensor:
        """:meth:`step_features` after checking ``states`` (batch, K, 3) and, when
        given, the map's ``channels`` against the config (a feature volume made by the
        model's own branch needs no such check)."""
        check_shape("states", states, (batch, None, 3), "(B, K, 3)")
        if channels is not None and channels != self.config.map_channel_count:
            raise ShapeError(
                f"expected a map with {self.config.map_channel_count} channels for map mode "
                f"{self.config.map_mode}, got {channels}"
            )
        obs = self.step_features(observation)
        if obs.shape[0] != states.shape[0]:
            raise ShapeError(
                f"observation batch {obs.shape[0]} does not match states batch {states.shape[0]}"
            )
        return obs


class PFNetBase(LocalizationModel):
    """What both PF-net kinds share: the :class:`~pfnets.localization.model.LocalizationModel`
    of a transition (``transition``) and an observation model (``observation``, given by
    the kind's :meth:`make_observation`), built from one :class:`PFNetConfig`.

    ``generator`` is the transition noise's default random source (None: torch's
    global one); :meth:`particle_filter` takes a generator per run instead.
    ``state_dict()`` holds both models' parameters (``transition.*``,
    ``observation.*``). The kinds: ``pfnet``
    (:class:`~pfnets.localization.pfnet.PFNet`, the faithful network, map features
    ``local``) and ``pfnet-fast`` (:class:`~pfnets.localization.pfnet_fast.FastPFNet`,
    ``global``), with the same layout of weights.
    """

    config_class = PFNetConfig

    def __init__(
        self, config: PFNetConfig | None = None, generator: torch.Generator | None = None
    ) -> None:
        super().__init__()
        self.config = config = config or self.default_config()
        if config.kind != self.kind:
            raise ConfigError(
                f"map_features: the kind {self.kind} is not map_features="
                f"{config.map_features!r} (build_pfnet picks the kind of a config)"
            )
        self.transition = PFNetTransition(
            config.sigma_t, config.sigma_r, config.learn_sigmas, generator
        )
        self.observation = self.make_observation(config)

    def make_observation(self, config: PFNetConfig) -> PFNetObservationBase:
        """The kind's observation model for ``config``."""
        raise NotImplementedError

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> LocalizationModel:
        """A fresh model of a file's config; files of kind ``pfnet`` written before the fast
        PF-net had its own kind (``map_features="global"``) become that kind (same weights)."""
        parsed = from_dict(PFNetConfig, dict(config))
        legacy = cls.kind == "pfnet" and parsed.kind != cls.kind
        return model_class(parsed.kind)(parsed) if legacy else cls(parsed)

    @property
    def sensors(self) -> tuple[str, ...]:
        """The dataset sensors of ``config.sensor`` (``rgbd``: rgb and depth)."""
        return self.config.dataset_sensors

    @property
    def map_channels(self) -> tuple[str, ...]:
        """The dataset map channels of ``config.map_mode``."""
        return self.config.dataset_map_channels

    def transition_model(
        self, settings: FilterSettings, generator: torch.Generator | None = None
    ) -> SeededTransition:
        """The model's own transition, or one with the task's fixed noise.

        The task's ``transition_noise`` replaces the configured sigmas (the paper
        trains with 0 and localizes with 4 cm, 5 degrees), except that learned
        sigmas are kept unless ``settings.force_noise``.
        """
        noise = settings.transition_noise
        if noise is None or (self.config.learn_sigmas and not settings.force_noise):
            transition = self.transition
        else:
            device = self.transition.raw_sigmas.device
            transition = PFNetTransition(*noise).to(device)
        return transition.seeded(generator)

    def observation_model(self, maps: MapBatch) -> nn.Module:
        """The observation model bound to ``maps`` (prepared once)."""
        return self.observation.bind(maps)

    def segment_observations(self, observations: dict[str, Tensor]) -> dict[str, Tensor]:
        """The readings (B, S, ...) with their observation features (B, S, 16, 14, 14)
        added under :data:`OBSERVATION_FEATURES`: the observation branch run once on the
        segment's B * S frames, with the current weights, instead of once per step for the
        filter and again for each objective that scores poses (``obs_nce``). The same
        numbers: the branch treats every frame alone (its layer norms are per frame)."""
        features = self.observation.sequence_features(observations)
        return {**observations, OBSERVATION_FEATURES: features}

    def regularized_parameters(self) -> list[Tensor]:
        """Every convolution, locally-connected and dense kernel (the paper's L2)."""
        return list(self.observation.kernels())


def build_pfnet(
    config: PFNetConfig | None = None,
    *,
    generator: torch.Generator | None = None,
    **overrides: Any,
) -> PFNetBase:
    """PF-net from a config, with field overrides: ``build_pfnet(sensor="depth")``; the
    kind its ``map_features`` says (``local``: ``pfnet``, ``global``: ``pfnet-fast``),
    looked up in the registry."""
    config = config or PFNetConfig()
    config = replace(config, **overrides) if overrides else config
    model = model_class(config.kind)(config, generator)
    return cast(PFNetBase, model)
