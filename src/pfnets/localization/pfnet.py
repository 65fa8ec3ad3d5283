"""PF-net for localization: the transition model and the faithful observation model (section 4).

This module holds the paper's PF-net (``map_features="local"``), the config of
both variants, and what they share (transition, observation branch, dense
output: :class:`ObservationModel`); the fast variant (``map_features="global"``)
is :mod:`~pfnets.localization.pfnet_fast`. The tensor code of both (maps, local
maps, windows, joint layers, head) is :mod:`~pfnets.localization.pfnet_core`,
written once and shared with the export modules
(:mod:`~pfnets.localization.pfnet_export`).

The layers, conventions and our departures from the authors' code are written
out in ``docs/network.md``; the summary:

Transition (paper eq. 2), per particle, odometry
u = (dx, dy, dtheta) in the robot frame::

    theta' = theta + N(0, sigma_r)
    (x, y) += R(theta') (dx, dy) + N(0, sigma_t^2 I)
    theta  = wrap(theta' + dtheta)

Observation: the log-likelihood
``log f(o | s)`` of a 56 x 56 observation image o for a particle s is a network
of the particle's local map (:mod:`~pfnets.localization.local_maps`) and of o::

    map branch    local map 28x28xC_m -> convs 24@3, 16@5, 8@7, 8@7 d2, 8@7 d3 -> LN, ReLU
                  -> maxpool 3/2 'same' -> convs 4@3, 4@5 -> LN, ReLU        -> 14x14x8
    obs branch    image 56x56xC_o -> convs 128@3, 128@5, 64@5 d2, 64@5 d4 -> maxpool 3/2
                  -> LN, ReLU -> conv 16@3 -> maxpool 3/2 -> LN, ReLU        -> 14x14x16
    joint         concat 14x14x24 -> locally connected 8@3 'valid' (12x12x8) and
                  8@5 on the input padded by 1 (12x12x8), ReLU -> concat 12x12x16
                  -> maxpool 3/2 'valid' -> 5x5x16 -> dense 1 (linear)        -> log f

Exact speed-ups (``docs/network.md``, performance notes), all without loops over particles:

- the observation branch runs once per batch element and step, not per particle;
- the locally-connected layers are linear in their input, so the part of their
  sum over the 16 observation channels is computed once per batch element and
  broadcast over the K particles; only the 8 map channels are per particle. The
  two layers run as one: the 3x3 'valid' window is the centre of the 5x5 window
  on the input padded by 1, so a zero-padded 3x3 kernel beside the 5x5 kernel
  gives both outputs from one im2col and one batched matmul;
- all local maps come from one ``grid_sample`` call per batch.

Other levers, exact up to float rounding (tested): channels-last memory for the
per-particle map branch (oneDNN's fast layout; ~3x), parallel convolutions of
equal dilation merged into one (~10 %), and cache blocking: the per-particle part
runs on blocks of ``chunk_size`` particles (no loop over single particles), so its
~0.3 MB of intermediates per particle stay in cache (~2.5x). ``bf16=True`` is an
opt-in inference fast path (bfloat16 autocast, ~2x; not the faithful path).

LayerNorm: each sample normalized over (H, W, C), with a scale and shift per
element: that is the authors' "about 1.7 million parameters" (TF1's
``tf.contrib.layers.layer_norm`` would learn one per channel, ~1.03 M in all).
Initialization as TF1's variance scaling (truncated normal, std sqrt(1/fan_in)).

Binding: a map batch (:class:`~pfnets.localization.model.MapBatch`) is prepared
(scaled, filtered) once by :meth:`PFNetObservation.bind`, which returns a
:class:`BoundObservation`, a plain ``observation(states, observation) ->
log_likelihood`` model for :class:`~pfnets.filtering.ParticleFilter`.
:class:`PFNet` is the :class:`~pfnets.localization.model.LocalizationModel` of
kind ``pfnet`` (the faithful network) that joins both models; the fast one is the kind
``pfnet-fast`` (:class:`~pfnets.localization.pfnet_fast.FastPFNet`), and
:func:`build_pfnet` picks the kind of a config.
Shapes: B batch, K particles; poses (x m, y m, theta rad) in the world frame.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from pfnets.config import from_dict
from pfnets.errors import ConfigError, ShapeError, check_count, check_shape
from pfnets.geometry import wrap_angle
from pfnets.localization import pfnet_core as core
from pfnets.localization.layers import (
    LayerNorm2d,
    LocallyConnected2d,
    ParallelConv,
    as_channels_last,
    init_kernel,
    max_pool_same,
)
from pfnets.localization.local_maps import PreparedMap, prepare_map
from pfnets.localization.model import FilterSettings, LocalizationModel, MapBatch, register_model
from pfnets.localization.observations import (
    check_sensor,
    encode_observation,
    lidar_image,
    sensor_channels,
)
from pfnets.localization.pfnet_core import (
    FEATURES,
    JOINT_CHANNELS,
    LOCAL_MAP_CELL,
    LOCAL_MAP_SIZE,
    MAP_FEATURES,
    OBS_FEATURES,
    POOLED_SIDE,
)
from pfnets.world.house_maps import map_channel_count
from pfnets.world.sensor_config import SensorConfig

if TYPE_CHECKING:
    from pfnets.localization.map_features import GlobalMapBranch
    from pfnets.localization.pfnet_fast import BoundFastObservation, FastPFNetObservation

__all__ = [
    "MAP_MODES",
    "FRONT_END_SENSORS",
    "PFNetConfig",
    "PFNetTransition",
    "ObservationBranch",
    "ObservationModel",
    "PFNetObservation",
    "BoundObservation",
    "SeededTransition",
    "PFNet",
    "build_pfnet",
    "map_mode_channels",
    "BACKENDS",
    "OBSERVATION_FEATURES",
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
            network (:class:`~pfnets.localization.floorplan_depth.RayNet`, layer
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
    def map_channels(self) -> int:
        """Channels of the map (walls 1, +doors 2, +rooms 9, all 10)."""
        return map_mode_channels(self.map_mode)

    @property
    def dataset_map_channels(self) -> tuple[str, ...]:
        """The ``map_channels`` argument of ``TrajectoryDataset`` for this map mode."""
        return MAP_MODES[self.map_mode]

    @property
    def dataset_sensors(self) -> tuple[str, ...]:
        """The ``sensors`` argument of ``TrajectoryDataset`` for this sensor."""
        return ("rgb", "depth") if self.sensor == "rgbd" else (self.sensor,)


def _inverse_softplus(x: float) -> float:
    return x + math.log(-math.expm1(-x))


def _drop_fixed_sigmas(state_dict: dict[str, Any], prefix: str, *_: Any) -> None:
    """Ignore ``raw_sigmas`` in checkpoints of fixed-sigma models (saved before it stopped
    being persistent): the configured sigmas win."""
    state_dict.pop(prefix + "raw_sigmas", None)


class PFNetTransition(nn.Module):
    """The paper's odometry motion model: ``transition(states (B, K, 3), control (B, 3))``.

    Noise order as the authors' code: heading noise first, then the odometry
    translation rotated by the *noisy* heading plus isotropic position noise, then
    the odometry rotation; theta wrapped to [-pi, pi). Reparameterized
    (``s + sigma * eps``), so gradients reach learned sigmas. With both sigmas 0 and
    not learned, it is the exact composition ``pfnets.geometry.compose(s, u)``.

    Args:
        sigma_t: std of the x and y noise, metres.
        sigma_r: std of the heading noise, radians.
        learn_sigmas: trainable sigmas, ``sigma = softplus(raw)``.
        generator: the random source of the noise (None: torch's global one).
    """

    def __init__(
        self,
        sigma_t: float = 0.0,
        sigma_r: float = 0.0,
        learn_sigmas: bool = False,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        if sigma_t < 0 or sigma_r < 0:
            raise ConfigError(f"sigmas must be >= 0, got sigma_t={sigma_t}, sigma_r={sigma_r}")
        self.learn_sigmas = learn_sigmas
        self.generator = generator
        if learn_sigmas:
            if sigma_t <= 0 or sigma_r <= 0:
                raise ConfigError(
                    f"learn_sigmas needs sigma_t > 0 and sigma_r > 0, got {sigma_t}, {sigma_r}"
                )
            raw = [_inverse_softplus(sigma_t), _inverse_softplus(sigma_r)]
            self.raw_sigmas = nn.Parameter(torch.tensor(raw, dtype=torch.float32))
        else:
            # Not persistent: a checkpoint trained with sigma = 0 must not overwrite the
            # sigmas configured for evaluation (the paper localizes with 4 cm, 5 deg).
            self.register_buffer("raw_sigmas", torch.tensor([sigma_t, sigma_r]), persistent=False)
            self._register_load_state_dict_pre_hook(_drop_fixed_sigmas)

    @property
    def sigmas(self) -> Tensor:
        """(sigma_t m, sigma_r rad), shape (2,)."""
        return F.softplus(self.raw_sigmas) if self.learn_sigmas else self.raw_sigmas

    def extra_repr(self) -> str:
        sigma_t, sigma_r = self.sigmas.tolist()
        return f"sigma_t={sigma_t:.4g} m, sigma_r={sigma_r:.4g} rad, learn={self.learn_sigmas}"

    def seeded(self, generator: torch.Generator | None) -> SeededTransition:
        """This model drawing its noise from ``generator`` (this module is not changed)."""
        return SeededTransition(self, generator)

    def forward(
        self, states: Tensor, control: Tensor, generator: torch.Generator | None = None
    ) -> Tensor:
        """states (B, K, 3), control (B, 3) robot-frame odometry -> new states (B, K, 3).

        ``generator`` (default: the one given at construction) draws the noise.
        """
        check_shape("states", states, (None, None, 3), "(B, K, 3)")
        check_shape("control (odometry)", control, (states.shape[0], 3), "(B, 3)")
        control = control.to(states.dtype)[:, None, :]  # (B, 1, 3)
        x, y, theta = states.unbind(-1)
        dx, dy, dtheta = control.unbind(-1)
        noisy = self.learn_sigmas or bool((self.raw_sigmas != 0).any())
        if noisy:
            sigma_t, sigma_r = self.sigmas.to(states.device, states.dtype).unbind()
            eps = torch.randn(
                states.shape,
                generator=generator if generator is not None else self.generator,
                dtype=states.dtype,
                device=states.device,
            )
            theta = theta + sigma_r * eps[..., 2]
        cos, sin = torch.cos(theta), torch.sin(theta)
        x = x + dx * cos - dy * sin
        y = y + dx * sin + dy * cos
        if noisy:
            x = x + sigma_t * eps[..., 0]
            y = y + sigma_t * eps[..., 1]
        return torch.stack([x, y, wrap_angle(theta + dtheta)], -1)


class SeededTransition(nn.Module):
    """A :class:`PFNetTransition` bound to a generator: ``(states, control) -> states``.

    What a filter gets, so that a run's noise comes from its own generator without
    setting (and forgetting to restore) an attribute of the shared model. The
    transition is a submodule: its learned sigmas are this module's parameters.
    """

    def __init__(self, transition: PFNetTransition, generator: torch.Generator | None) -> None:
        super().__init__()
        self.transition = transition
        self.generator = generator

    def forward(self, states: Tensor, control: Tensor) -> Tensor:
        """states (B, K, 3), control (B, 3) -> new states (B, K, 3)."""
        return self.transition(states, control, generator=self.generator)


class _MapBranch(nn.Module):
    """Local map (N, C, 28, 28) -> map features (N, 8, 14, 14)."""

    def __init__(self, channels: int, merge: bool) -> None:
        super().__init__()
        specs1 = [(24, 3, 1), (16, 5, 1), (8, 7, 1), (8, 7, 2), (8, 7, 3)]
        self.conv1 = ParallelConv(channels, specs1, merge)
        self.norm1 = LayerNorm2d(64, LOCAL_MAP_SIZE, LOCAL_MAP_SIZE)
        self.conv2 = ParallelConv(64, [(4, 3, 1), (4, 5, 1)], merge)
        self.norm2 = LayerNorm2d(MAP_FEATURES, FEATURES, FEATURES)

    def forward(self, x: Tensor) -> Tensor:
        x = max_pool_same(self.norm1(self.conv1(x)))
        return self.norm2(self.conv2(x))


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
        self.norm1 = LayerNorm2d(wide, 2 * FEATURES, 2 * FEATURES)
        self.conv2 = ParallelConv(wide, [(OBS_FEATURES, 3, 1)], merge)
        self.norm2 = LayerNorm2d(OBS_FEATURES, FEATURES, FEATURES)

    def forward(self, x: Tensor) -> Tensor:
        x = self.norm1(max_pool_same(self.conv1(x)))
        return self.norm2(max_pool_same(self.conv2(x)))


class ObservationModel(nn.Module):
    """What both PF-net observation models share: config, observation branch, dense output.

    Subclasses (:class:`PFNetObservation`, the faithful variant, and
    :class:`~pfnets.localization.pfnet_fast.FastPFNetObservation`) give their map
    branch and joint layers (``joints``: attribute name -> layer) and add ``bind``;
    ``pooled`` is the dense layer's input size.
    """

    joint_layers: list[LocallyConnected2d]
    map_branch: _MapBranch | GlobalMapBranch

    def __init__(
        self,
        config: PFNetConfig,
        map_branch: _MapBranch | GlobalMapBranch,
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
            # Imported here: floorplan_depth builds on this module's transition.
            from pfnets.localization.floorplan_depth import FloorplanDepthConfig, RayNet

            self.front_end = RayNet(
                FloorplanDepthConfig(
                    sensor=config.sensor,
                    rays=config.lidar_beams,
                    fov_deg=config.lidar_fov_deg,
                    max_range=config.lidar_max,
                    depth_max=config.depth_max,
                )
            )

    def extra_repr(self) -> str:
        return f"sensor={self.config.sensor!r}, map_mode={self.config.map_mode!r}"

    def kernels(self) -> list[Tensor]:
        """The convolution, locally-connected and dense weights (what the paper's L2 covers)."""
        out: list[Tensor] = []
        for branch in (self.map_branch, self.observation_branch):
            for conv in (branch.conv1, branch.conv2):
                out.extend(conv.weights)
        return [*out, *(layer.weight for layer in self.joint_layers), self.dense.weight]

    def scaled(self, log_likelihood: Tensor) -> Tensor:
        """The log-likelihoods times ``config.observation_scale`` (unchanged at 1)."""
        scale = self.config.observation_scale
        return log_likelihood if scale == 1 else log_likelihood * scale

    def prepare_map(self, maps: MapBatch) -> PreparedMap:
        """Check, scale and filter a map batch once (:func:`~.local_maps.prepare_map`)."""
        if maps.channels != self.config.map_channels:
            raise ShapeError(
                f"expected map (B, {self.config.map_channels}, H, W) for map mode "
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
        ranges, _ = self.front_end(image.to(self.dense.weight.dtype))
        return lidar_image(ranges.clamp(max=lidar_max), lidar_fov, lidar_max)

    def observation_features(self, observation: Tensor | Mapping[str, Tensor]) -> Tensor:
        """(B, 16, 14, 14): the observation branch, once per batch element."""
        image = self.encode(observation).to(self.dense.weight.dtype)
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
            check_shape(
                OBSERVATION_FEATURES, features, (None, OBS_FEATURES, FEATURES, FEATURES),
                f"(B, {OBS_FEATURES}, {FEATURES}, {FEATURES})",
            )  # fmt: skip
            return features
        return self.observation_features(observation)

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
        if channels is not None and channels != self.config.map_channels:
            raise ShapeError(
                f"expected a map with {self.config.map_channels} channels for map mode "
                f"{self.config.map_mode}, got {channels}"
            )
        obs = self.step_features(observation)
        if obs.shape[0] != states.shape[0]:
            raise ShapeError(
                f"observation batch {obs.shape[0]} does not match states batch {states.shape[0]}"
            )
        return obs


class PFNetObservation(ObservationModel):
    """The faithful PF-net's observation model: log f(o | s) for K particles (see the module).

    Call as ``model(states (B, K, 3), observation, prepared) -> (B, K)`` with a map
    from :meth:`prepare_map`, or bind the map once: ``model.bind(maps)(states, obs)``.
    ``observation``: the sensor's tensor or a dict with the dataset's keys (see
    :mod:`pfnets.localization.observations`). Parameters (rgb, walls): ~1.7 M.
    Its layers: ``map_branch`` (per particle, layer norms over each 28 x 28 local
    map), ``observation_branch``, ``joint3`` and ``joint5`` (locally connected),
    ``dense``. The fast variant is
    :class:`~pfnets.localization.pfnet_fast.FastPFNetObservation`.
    """

    def __init__(self, config: PFNetConfig | None = None) -> None:
        config = config or PFNetConfig()
        if config.map_features != "local":
            raise ConfigError(
                f"map_features: PFNetObservation is the faithful variant ('local'), got "
                f"{config.map_features!r} (the fast one is pfnet_fast.FastPFNetObservation)"
            )
        # The two joint layers on the concatenated 8 map + 16 observation channels.
        inputs, half = MAP_FEATURES + OBS_FEATURES, JOINT_CHANNELS // 2
        self.joint3: LocallyConnected2d
        self.joint5: LocallyConnected2d
        super().__init__(
            config,
            _MapBranch(config.map_channels, config.merge_convs),
            {
                "joint3": LocallyConnected2d(inputs, half, (FEATURES, FEATURES), 3),
                "joint5": LocallyConnected2d(inputs, half, (FEATURES + 2, FEATURES + 2), 5),
            },
            POOLED_SIDE * POOLED_SIDE * JOINT_CHANNELS,
        )

    def bind(self, maps: MapBatch) -> BoundObservation:
        """This model with a map batch attached: ``bound(states, observation) -> (B, K)``.

        ``maps``: map (B, C, H, W) in {0, 1}, size (B, 2) int (valid H, W),
        resolution (B,) m/pixel, origin (B, 2) m, e.g. ``MapBatch.from_batch(batch)``
        of a dataset batch. The map is prepared here, once.
        """
        return BoundObservation(self, self.prepare_map(maps))

    def local_maps(self, prepared: PreparedMap, states: Tensor) -> Tensor:
        """(B*K, C, 28, 28) local maps, particle-major, in the map branch's memory format."""
        stacked = core.sample_local_maps(
            prepared.maps, prepared.resolution, prepared.origin, states, LOCAL_MAP_SIZE,
            prepared.cell,
        )  # fmt: skip
        stacked = stacked.to(self.dense.weight.dtype)
        return core.particle_major(stacked, states.shape[1], self.config.channels_last)

    def map_features(self, local_maps: Tensor) -> Tensor:
        """(N, C, 28, 28) local maps -> (N, 8, 14, 14) map features (the map branch)."""
        if self.config.channels_last:
            local_maps = as_channels_last(local_maps)
        return self.map_branch(local_maps)

    def joint_weights(self, channels: slice) -> tuple[Tensor, Tensor]:
        """Both joint layers as one 5x5 layer on ``channels`` of the padded input:
        weight (P, c*25, 16) and bias (P, 16) (:func:`~.pfnet_core.joint_weights`)."""
        j3, j5 = self.joint3, self.joint5
        return core.joint_weights(
            j3.weight, j3.bias, j5.weight, j5.bias, channels.start, channels.stop
        )

    def observation_half(self, observation_features: Tensor) -> Tensor:
        """(P=144, B, 16): the joint layers' sum over the 16 observation channels, plus bias.

        Computed once per batch element; every particle of the element shares it.
        """
        weight, bias = self.joint_weights(slice(MAP_FEATURES, MAP_FEATURES + OBS_FEATURES))
        return core.observation_half(observation_features, weight, bias)

    def head(self, map_features: Tensor, observation_half: Tensor, map_weight: Tensor) -> Tensor:
        """The rest of the joint part for N particles: (N, 8, 14, 14), (P, N, 16) -> (N,)
        (:func:`~.pfnet_core.head`; ``map_weight`` the map channels' weight (P, 200, 16))."""
        return core.head(
            map_features, observation_half, map_weight, self.dense.weight, self.dense.bias
        )

    def joint(self, local_maps: Tensor, observation_features: Tensor) -> Tensor:
        """Local maps (B*K, C, 28, 28), observation features (B, 16, 14, 14) -> (B, K).

        The per-particle part (map branch and the map half of the joint layers) runs
        in blocks of ``config.chunk_size`` particles: intermediates of ~0.3 MB per
        particle then stay in cache instead of streaming through memory, and the
        result does not depend on the block size (each particle is independent).
        """
        batch = observation_features.shape[0]
        total = local_maps.shape[0]
        particles = total // batch
        obs_half = self.observation_half(observation_features)  # (P, B, 16)
        map_weight, _ = self.joint_weights(slice(0, MAP_FEATURES))
        element = torch.arange(total, device=local_maps.device) // particles
        chunk = self.config.chunk_size or total
        # Opt-in inference fast path: the per-particle convolutions and matmuls in bf16.
        # (Not ``autocast(enabled=False)`` otherwise: that would switch off a caller's AMP.)
        fast = (
            torch.autocast(local_maps.device.type, torch.bfloat16)
            if self.config.bf16
            else contextlib.nullcontext()
        )
        with fast:
            out = [
                self.head(
                    self.map_features(local_maps[i : i + chunk]),
                    obs_half.index_select(1, element[i : i + chunk]),
                    map_weight,
                ).to(obs_half.dtype)
                for i in range(0, total, chunk)
            ]
        return (out[0] if len(out) == 1 else torch.cat(out)).view(batch, particles)

    def forward(
        self, states: Tensor, observation: Tensor | Mapping[str, Tensor], prepared: PreparedMap
    ) -> Tensor:
        """Log-likelihoods (B, K) of ``observation`` for particles ``states`` (B, K, 3)."""
        obs = self.checked_features(states, observation, prepared.batch_size, prepared.channels)
        return self.scaled(self.joint(self.local_maps(prepared, states), obs))


class BoundObservation(nn.Module):
    """A :class:`PFNetObservation` with a prepared map batch: ``(states, observation) -> (B, K)``.

    The :class:`~pfnets.filtering.ObservationModel` to give a ParticleFilter. The
    model is a submodule (its parameters are this module's); the prepared map is a
    plain attribute, not state: bind again for the next map batch.
    """

    def __init__(self, model: PFNetObservation, prepared: PreparedMap) -> None:
        super().__init__()
        self.model = model
        self.prepared = prepared

    def forward(self, states: Tensor, observation: Tensor | Mapping[str, Tensor]) -> Tensor:
        """states (B, K, 3), one step's observation -> log-likelihoods (B, K)."""
        return self.model(states, observation, self.prepared)


@register_model
class PFNet(LocalizationModel):
    """PF-net, the :class:`~pfnets.localization.model.LocalizationModel` of kind ``pfnet``:
    its two models, ``transition`` and ``observation``, built from one config.

    ``generator`` is the transition noise's default random source (None: torch's
    global one); :meth:`particle_filter` takes a generator per run instead.
    ``state_dict()`` holds both models' parameters (``transition.*``,
    ``observation.*``). This kind is the faithful network (``map_features="local"``,
    :class:`PFNetObservation`); the fast one (``"global"``) is the kind ``pfnet-fast``,
    :class:`~pfnets.localization.pfnet_fast.FastPFNet`, with the same layout of weights.
    """

    kind = "pfnet"
    kind_version = 1
    config_class = PFNetConfig
    #: The ``map_features`` of this kind's config.
    map_features = "local"

    def __init__(
        self, config: PFNetConfig | None = None, generator: torch.Generator | None = None
    ) -> None:
        super().__init__()
        self.config = config = config or PFNetConfig(map_features=self.map_features)
        if config.map_features != self.map_features:
            raise ConfigError(
                f"map_features: the kind {self.kind} is map_features={self.map_features!r}, "
                f"got {config.map_features!r} (build_pfnet picks the kind of a config)"
            )
        self.transition = PFNetTransition(
            config.sigma_t, config.sigma_r, config.learn_sigmas, generator
        )
        self.observation: PFNetObservation | FastPFNetObservation = self._observation(config)

    def _observation(self, config: PFNetConfig) -> PFNetObservation | FastPFNetObservation:
        return PFNetObservation(config)

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> LocalizationModel:
        """A fresh model of a file's config; files of kind ``pfnet`` written before the fast
        PF-net had its own kind (``map_features="global"``) become that kind (same weights)."""
        parsed = from_dict(PFNetConfig, dict(config))
        return build_pfnet(parsed) if cls is PFNet else cls(parsed)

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

    def observation_model(self, maps: MapBatch) -> BoundObservation | BoundFastObservation:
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
) -> PFNet:
    """PF-net from a config, with field overrides: ``build_pfnet(sensor="depth")``; the
    kind its ``map_features`` says (``local``: :class:`PFNet`, ``global``:
    :class:`~pfnets.localization.pfnet_fast.FastPFNet`)."""
    config = config or PFNetConfig()
    config = replace(config, **overrides) if overrides else config
    if config.map_features == "global":
        # Imported here: pfnet_fast builds on this module's config and base classes.
        from pfnets.localization.pfnet_fast import FastPFNet

        return FastPFNet(config, generator)
    return PFNet(config, generator)
