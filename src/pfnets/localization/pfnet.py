"""PF-net for localization: the transition model and the observation model (paper section 4).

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
kind ``pfnet`` that joins both models.
Shapes: B batch, K particles; poses (x m, y m, theta rad) in the world frame.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from pfnets.filtering.belief import check_shape
from pfnets.geometry import wrap_angle
from pfnets.localization.layers import (
    LayerNorm2d,
    LocallyConnected2d,
    ParallelConv,
    as_channels_last,
    init_kernel,
    max_pool_same,
)
from pfnets.localization.local_maps import LOCAL_MAP_CELL, PreparedMap, local_maps, prepare_map
from pfnets.localization.map_features import (
    FeatureVolume,
    GlobalMapBranch,
    feature_volume,
    sample_windows,
)
from pfnets.localization.model import FilterSettings, LocalizationModel, MapBatch, register_model
from pfnets.localization.observations import check_sensor, encode_observation, sensor_channels
from pfnets.world.maps import map_channel_count as _count_channels

__all__ = [
    "MAP_MODES",
    "PFNetConfig",
    "PFNetTransition",
    "PFNetObservation",
    "BoundObservation",
    "SeededTransition",
    "PFNet",
    "build_pfnet",
    "map_channel_count",
]

MAP_MODES: dict[str, tuple[str, ...]] = {
    "walls": ("walls",),
    "walls+doors": ("walls", "doors"),
    "walls+rooms": ("walls", "rooms"),
    "walls+doors+rooms": ("walls", "doors", "rooms"),
}
"""Map mode -> the dataset's ``map_channels`` (``TrajectoryDataset(map_channels=...)``)."""

_LOCAL_SIZE = 28  # local map cells (paper), giving 14x14 map features
_FEATURES = 14  # side of the map and observation feature grids


def map_channel_count(mode: str) -> int:
    """Channels of a map mode: walls 1, walls+doors 2, walls+rooms 9, walls+doors+rooms 10."""
    if mode not in MAP_MODES:
        raise ValueError(f"unknown map mode {mode!r}; expected one of {list(MAP_MODES)}")
    return _count_channels(MAP_MODES[mode])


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
        lidar_fov_deg, lidar_max: the LIDAR's field of view (degrees) and max range (m).
        merge_convs: in the map branch, run parallel convolutions of equal dilation as
            one convolution with zero-padded kernels (faster, equal up to rounding).
        channels_last: run both branches in channels-last memory (faster, equal up to
            rounding).
        chunk_size: particles per block of the per-particle computation (cache
            blocking; None: all at once). Results do not depend on it.
        bf16: run the per-particle convolutions and matmuls under bfloat16 autocast
            (AMX on this CPU): an opt-in inference fast path, not the faithful float32
            one (log-likelihoods differ by ~1e-2; see the tests for the bound).
        map_features: ``"local"`` (the paper's: the map branch on every particle's
            local map, every step) or ``"global"`` (the fast variant,
            :mod:`~pfnets.localization.map_features`: a translation-equivariant map
            branch run once per map at ``orientation_bins`` headings, its features
            sampled per particle). The two are different networks (their layer
            norms differ); a model file records which.
        orientation_bins: headings of the global map features (360 / bins degrees apart).
        observation_width: the observation branch's first-layer filters as a share of
            the paper's 384 (1.0); 0.25 costs ~4x less to train.
    """

    sensor: str = "rgb"
    map_mode: str = "walls"
    sigma_t: float = 0.0
    sigma_r: float = 0.0
    learn_sigmas: bool = False
    depth_max: float = 10.0
    lidar_fov_deg: float = 60.0
    lidar_max: float = 10.0
    merge_convs: bool = True
    channels_last: bool = True
    chunk_size: int | None = 64
    bf16: bool = False
    map_features: str = "local"
    orientation_bins: int = 16
    observation_width: float = 1.0

    def __post_init__(self) -> None:
        check_sensor(self.sensor)
        map_channel_count(self.map_mode)
        if self.sigma_t < 0 or self.sigma_r < 0:
            raise ValueError(
                f"sigmas must be >= 0, got sigma_t={self.sigma_t}, sigma_r={self.sigma_r}"
            )
        if self.learn_sigmas and (self.sigma_t <= 0 or self.sigma_r <= 0):
            raise ValueError(
                "learn_sigmas needs initial sigma_t > 0 and sigma_r > 0 (softplus cannot "
                f"reach 0), got sigma_t={self.sigma_t}, sigma_r={self.sigma_r}"
            )
        if self.chunk_size is not None and self.chunk_size < 1:
            raise ValueError(f"chunk_size must be None or >= 1, got {self.chunk_size}")
        if self.map_features not in ("local", "global"):
            raise ValueError(f"map_features must be 'local' or 'global', got {self.map_features!r}")
        if not 0 < self.observation_width <= 4:
            raise ValueError(f"observation_width must be in (0, 4], got {self.observation_width}")
        if self.orientation_bins < 1:
            raise ValueError(f"orientation_bins must be >= 1, got {self.orientation_bins}")
        if self.depth_max <= 0 or self.lidar_max <= 0 or not 0 < self.lidar_fov_deg <= 360:
            raise ValueError("depth_max and lidar_max must be > 0 and lidar_fov_deg in (0, 360]")

    @property
    def observation_channels(self) -> int:
        """Channels of the observation image (rgb 3, depth 1, rgbd 4, lidar 1)."""
        return sensor_channels(self.sensor)

    @property
    def map_channels(self) -> int:
        """Channels of the map (walls 1, +doors 2, +rooms 9, all 10)."""
        return map_channel_count(self.map_mode)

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
            raise ValueError(f"sigmas must be >= 0, got sigma_t={sigma_t}, sigma_r={sigma_r}")
        self.learn_sigmas = learn_sigmas
        self.generator = generator
        if learn_sigmas:
            if sigma_t <= 0 or sigma_r <= 0:
                raise ValueError(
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
        self.norm1 = LayerNorm2d(64, 28, 28)
        self.conv2 = ParallelConv(64, [(4, 3, 1), (4, 5, 1)], merge)
        self.norm2 = LayerNorm2d(8, 14, 14)

    def forward(self, x: Tensor) -> Tensor:
        x = max_pool_same(self.norm1(self.conv1(x)))
        return self.norm2(self.conv2(x))


class _ObservationBranch(nn.Module):
    """Observation image (B, C, 56, 56) -> observation features (B, 16, 14, 14).

    ``width`` scales the first layer's filters (the paper's 128, 128, 64, 64 at 1).
    """

    def __init__(self, channels: int, merge: bool, width: float = 1.0) -> None:
        super().__init__()
        specs1 = [
            (max(1, round(f * width)), k, d)
            for f, k, d in [(128, 3, 1), (128, 5, 1), (64, 5, 2), (64, 5, 4)]
        ]
        wide = sum(f for f, _, _ in specs1)
        self.conv1 = ParallelConv(channels, specs1, merge)
        self.norm1 = LayerNorm2d(wide, 28, 28)
        self.conv2 = ParallelConv(wide, [(16, 3, 1)], merge)
        self.norm2 = LayerNorm2d(16, 14, 14)

    def forward(self, x: Tensor) -> Tensor:
        x = self.norm1(max_pool_same(self.conv1(x)))
        return self.norm2(max_pool_same(self.conv2(x)))


class PFNetObservation(nn.Module):
    """PF-net's observation model: log f(o | s) for K particles on a map (see the module).

    Call as ``model(states (B, K, 3), observation, prepared) -> (B, K)`` with a map
    from :meth:`prepare_map`, or bind the map once: ``model.bind(...)(states, obs)``.
    ``observation``: the sensor's tensor or a dict with the dataset's keys (see
    :mod:`pfnets.localization.observations`). Parameters (rgb, walls): ~1.7 M.
    """

    def __init__(self, config: PFNetConfig | None = None) -> None:
        super().__init__()
        self.config = config = config or PFNetConfig()
        self.map_branch: nn.Module = (
            GlobalMapBranch(config.map_channels, config.merge_convs)
            if config.map_features == "global"
            else _MapBranch(config.map_channels, config.merge_convs)
        )
        # Merging does not pay on the observation branch (3 input channels; measured).
        self.observation_branch = _ObservationBranch(
            config.observation_channels, merge=False, width=config.observation_width
        )
        grid = (_FEATURES, _FEATURES)
        self.joint_layers: list[LocallyConnected2d]
        if config.map_features == "global":
            # The fast variant's joint layer: one untied 1x1 layer (24 -> 16 at each of
            # the 14 x 14 positions), so its per-particle part is 196 x 8 x 16 MACs
            # instead of 144 x 200 x 16; then max-pool 3/2 'valid' (6 x 6) and dense.
            self.joint1 = LocallyConnected2d(24, 16, grid, 1)
            self.joint_layers = [self.joint1]
            pooled = 6 * 6 * 16
        else:
            # The two joint layers on the concatenated 8 map + 16 observation channels.
            self.joint3 = LocallyConnected2d(24, 8, grid, 3)
            self.joint5 = LocallyConnected2d(24, 8, (_FEATURES + 2, _FEATURES + 2), 5)
            self.joint_layers = [self.joint3, self.joint5]
            pooled = 5 * 5 * 16
        self.dense = nn.Linear(pooled, 1)
        init_kernel(self.dense.weight, pooled)
        nn.init.zeros_(self.dense.bias)

    def extra_repr(self) -> str:
        return f"sensor={self.config.sensor!r}, map_mode={self.config.map_mode!r}"

    def kernels(self) -> list[nn.Parameter]:
        """The convolution, locally-connected and dense weights (what the paper's L2 covers)."""
        out: list[nn.Parameter] = []
        for branch in (self.map_branch, self.observation_branch):
            for conv in (branch.conv1, branch.conv2):
                out.extend(conv.weights)
        return [*out, *(layer.weight for layer in self.joint_layers), self.dense.weight]

    # ----------------------------------------------------------------------------- maps
    def prepare_map(self, maps: MapBatch) -> PreparedMap:
        """Check, scale and filter a map batch once (:func:`~.local_maps.prepare_map`)."""
        if maps.channels != self.config.map_channels:
            raise ValueError(
                f"expected map (B, {self.config.map_channels}, H, W) for map mode "
                f"{self.config.map_mode}, got {tuple(maps.map.shape)}"
            )
        return prepare_map(maps.map, maps.size, maps.resolution, maps.origin, LOCAL_MAP_CELL)

    def bind(self, maps: MapBatch) -> BoundObservation:
        """This model with a map batch attached: ``bound(states, observation) -> (B, K)``.

        ``maps``: map (B, C, H, W) in {0, 1}, size (B, 2) int (valid H, W),
        resolution (B,) m/pixel, origin (B, 2) m, e.g. ``MapBatch.from_batch(batch)``
        of a dataset batch. The map is prepared here, once; the global variant's
        feature volume is computed on first use (see :class:`BoundObservation`).
        """
        return BoundObservation(self, self.prepare_map(maps), maps.size)

    def feature_volume(self, prepared: PreparedMap, map_size: Tensor) -> FeatureVolume:
        """The global variant's map features at every heading bin (once per map)."""
        if self.config.map_features != "global":
            raise ValueError("feature_volume needs map_features='global'")
        return feature_volume(self.map_branch, prepared, map_size, self.config.orientation_bins)

    # ------------------------------------------------------------------------- branches
    def encode(self, observation: Tensor | Mapping[str, Tensor]) -> Tensor:
        """The sensor reading as the (B, C, 56, 56) image in [-1, 1] (checked)."""
        c = self.config
        return encode_observation(
            c.sensor,
            observation,
            depth_max=c.depth_max,
            lidar_fov=math.radians(c.lidar_fov_deg),
            lidar_max=c.lidar_max,
        )

    def observation_features(self, observation: Tensor | Mapping[str, Tensor]) -> Tensor:
        """(B, 16, 14, 14): the observation branch, once per batch element."""
        image = self.encode(observation).to(self.dense.weight.dtype)
        if self.config.channels_last:
            image = as_channels_last(image)
        return self.observation_branch(image)

    def local_maps(self, prepared: PreparedMap, states: Tensor) -> Tensor:
        """(B*K, C, 28, 28) local maps, particle-major, in the map branch's memory format."""
        batch, particles = states.shape[:2]
        stacked = local_maps(prepared, states, _LOCAL_SIZE, stacked=True)  # (B, C, K*28, 28)
        stacked = stacked.to(self.dense.weight.dtype)
        channels = stacked.shape[1]
        size = _LOCAL_SIZE
        if channels == 1:  # (B, 1, K*28, 28) is already (B*K, 1, 28, 28) in both formats
            return stacked.reshape(batch * particles, 1, size, size)
        maps = stacked.reshape(batch, channels, particles, size, size)
        if self.config.channels_last:
            maps = maps.permute(0, 2, 3, 4, 1).reshape(batch * particles, size, size, channels)
            return maps.permute(0, 3, 1, 2)
        return maps.transpose(1, 2).reshape(batch * particles, channels, size, size)

    def map_features(self, local_maps: Tensor) -> Tensor:
        """(N, C, 28, 28) local maps -> (N, 8, 14, 14) map features (the map branch)."""
        if self.config.channels_last:
            local_maps = as_channels_last(local_maps)
        return self.map_branch(local_maps)

    def _pointwise_halves(self, observation_features: Tensor) -> tuple[Tensor, Tensor]:
        """The global variant's joint layer split by input: its map half (196, 8, 16) and
        its observation half plus bias, once per element, (196, B, 16)."""
        weight = self.joint1.weight.reshape(_FEATURES * _FEATURES, 24, 16)
        obs_cols = observation_features.flatten(2).permute(2, 0, 1)  # (196, B, 16)
        return weight[:, :8], torch.baddbmm(self.joint1.bias[:, None, :], obs_cols, weight[:, 8:])

    def fused_joint(
        self, volume: FeatureVolume, states: Tensor, observation_features: Tensor
    ) -> Tensor:
        """:func:`sample_windows` and :meth:`joint_features` in one numba kernel (CPU,
        no gradient; :mod:`~pfnets.localization.fast_kernels`): (B, K)."""
        from pfnets.localization.fast_kernels import fast_log_likelihood
        from pfnets.localization.map_features import _RING

        batch = states.shape[0]
        map_weight, obs_half = self._pointwise_halves(observation_features)
        rows = volume.index if volume.index is not None else torch.arange(batch)
        out = fast_log_likelihood(
            volume.channels_last(),
            volume.centre.float().numpy(),
            rows.numpy().astype(np.int64),
            states.float().contiguous().numpy(),
            obs_half.transpose(0, 1).float().contiguous().numpy(),
            map_weight.float().contiguous().numpy(),
            self.dense.weight.reshape(6, 6, 16).float().contiguous().numpy(),
            float(self.dense.bias),
            float(volume.cell),
            _RING,
        )
        return torch.from_numpy(out).to(states.dtype)

    def _joint_weights(self, channels: slice) -> tuple[Tensor, Tensor]:
        """Both joint layers as one 5x5 layer on ``channels`` of the padded input.

        Returns the weight (P, c*25, 16) (3x3 kernel zero-padded to 5x5, outputs
        0..7 from the 3x3 layer, 8..15 from the 5x5 one) and the bias (P, 16).
        """
        w3 = F.pad(self.joint3.weight[:, channels], (0, 0, 1, 1, 1, 1))
        weight = torch.cat([w3, self.joint5.weight[:, channels]], -1)
        bias = torch.cat([self.joint3.bias, self.joint5.bias], -1)
        return weight.reshape(weight.shape[0], -1, 16), bias

    def observation_half(self, observation_features: Tensor) -> Tensor:
        """(P=144, B, 16): the joint layers' sum over the 16 observation channels, plus bias.

        Computed once per batch element; every particle of the element shares it.
        """
        weight, bias = self._joint_weights(slice(8, 24))
        cols = LocallyConnected2d.patches(F.pad(observation_features, (1, 1, 1, 1)), 5)
        return torch.baddbmm(bias[:, None, :], cols, weight)

    def head(self, map_features: Tensor, observation_half: Tensor, map_weight: Tensor) -> Tensor:
        """The rest of the joint part for N particles: (N, 8, 14, 14), (P, N, 16) -> (N,).

        ``observation_half`` holds each particle's row of :meth:`observation_half`;
        ``map_weight`` is the map channels' joint weight (P, 200, 16).
        """
        n = map_features.shape[0]
        cols = LocallyConnected2d.patches(F.pad(map_features, (1, 1, 1, 1)), 5)  # (P, N, 200)
        out = torch.bmm(cols, map_weight).add_(observation_half).relu_()  # (P, N, 16)
        # (P, N, 16) -> (N, 16, 12, 12) for pooling; then flatten as (h, w, c).
        side = math.isqrt(out.shape[0])
        out = out.view(side, side, n, 16).permute(2, 3, 0, 1)
        pooled = F.max_pool2d(out, 3, 2)  # 'valid': (N, 16, 5, 5)
        return self.dense(pooled.permute(0, 2, 3, 1).reshape(n, -1)).view(n)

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
        map_weight, _ = self._joint_weights(slice(0, 8))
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

    def joint_features(self, map_features: Tensor, observation_features: Tensor) -> Tensor:
        """The global variant's joint part: map features (B*K, 8, 14, 14) sampled from a
        feature volume, observation features (B, 16, 14, 14) -> (B, K).

        ``relu(W_p [m_p; o_p] + b_p)`` at each of the 196 positions p, max-pool 3/2,
        dense. The observation half ``W_p^o o_p + b_p`` is computed once per batch
        element; per particle only the 8 map channels are multiplied.
        """
        batch = observation_features.shape[0]
        total = map_features.shape[0]
        particles = total // batch
        map_weight, obs_half = self._pointwise_halves(observation_features)
        obs_half = obs_half.repeat_interleave(particles, 1)  # (196, B*K, 16)
        cols = map_features.flatten(2).permute(2, 0, 1)  # (196, B*K, 8)
        out = torch.baddbmm(obs_half, cols, map_weight).relu_()
        out = out.view(_FEATURES, _FEATURES, total, 16).permute(2, 3, 0, 1)
        pooled = F.max_pool2d(out, 3, 2)  # 'valid': (B*K, 16, 6, 6)
        return self.dense(pooled.permute(0, 2, 3, 1).reshape(total, -1)).view(batch, particles)

    # -------------------------------------------------------------------------- forward
    def forward(
        self,
        states: Tensor,
        observation: Tensor | Mapping[str, Tensor],
        prepared: PreparedMap,
        volume: FeatureVolume | None = None,
    ) -> Tensor:
        """Log-likelihoods (B, K) of ``observation`` for particles ``states`` (B, K, 3).

        The global variant reads its map features from ``volume`` (from
        :meth:`feature_volume`; computed here when None).
        """
        check_shape("states", states, (prepared.batch_size, None, 3), "(B, K, 3)")
        if prepared.channels != self.config.map_channels:
            raise ValueError(
                f"expected a map with {self.config.map_channels} channels for map mode "
                f"{self.config.map_mode}, got {prepared.channels}"
            )
        obs = self.observation_features(observation)
        if obs.shape[0] != states.shape[0]:
            raise ValueError(
                f"observation batch {obs.shape[0]} does not match states batch {states.shape[0]}"
            )
        if self.config.map_features == "global":
            if volume is None:
                raise ValueError("the global map-feature variant needs a feature volume")
            if not torch.is_grad_enabled() and states.device.type == "cpu":
                return self.fused_joint(volume, states, obs)
            return self.joint_features(sample_windows(volume, states), obs)
        return self.joint(self.local_maps(prepared, states), obs)


class BoundObservation(nn.Module):
    """A :class:`PFNetObservation` with a prepared map batch: ``(states, observation) -> (B, K)``.

    The :class:`~pfnets.filtering.ObservationModel` to give a ParticleFilter. The
    model is a submodule (its parameters are this module's); the prepared map is a
    plain attribute, not state: bind again for the next map batch.

    The global variant's feature volume is computed at the first call and reused
    until a backward pass goes through it (its graph is then freed) or the map
    branch's parameters change (an optimizer step updates them in place): each
    truncated-BPTT segment of training differentiates through a volume of the
    current weights. Without gradients (evaluation) one volume serves every step.
    """

    def __init__(
        self, model: PFNetObservation, prepared: PreparedMap, map_size: Tensor | None = None
    ) -> None:
        super().__init__()
        self.model = model
        self.prepared = prepared
        self.map_size = map_size
        self._volume: FeatureVolume | None = None
        self._key: tuple[Any, ...] | None = None

    def volume(self) -> FeatureVolume | None:
        """The feature volume of the current weights (global variant), else None."""
        if self.model.config.map_features != "global":
            return None
        if self.map_size is None:
            raise ValueError("the global variant needs the maps' sizes: bind with a MapBatch")
        params = list(self.model.map_branch.parameters())
        key = (torch.is_grad_enabled(), *((id(p), p._version) for p in params))
        if self._volume is None or key != self._key:
            volume = self._unique_volume()
            if volume.volume.requires_grad:
                # A backward pass through it frees its graph: the next call computes a
                # new one (each truncated-BPTT segment gets its own).
                volume.volume.register_hook(self._forget)
            self._volume, self._key = volume, key
        return self._volume

    def _forget(self, grad: Tensor) -> None:
        self._volume = None

    def _unique_volume(self) -> FeatureVolume:
        """The volume computed once per distinct map of the batch (runs of one house)."""
        prep, size = self.prepared, self.map_size
        assert size is not None
        first: list[int] = []
        index: list[int] = []
        for b in range(prep.batch_size):
            for u, f in enumerate(first):
                if (
                    torch.equal(size[b], size[f])
                    and torch.equal(prep.origin[b], prep.origin[f])
                    and torch.equal(prep.resolution[b], prep.resolution[f])
                    and torch.equal(prep.maps[b], prep.maps[f])
                ):
                    index.append(u)
                    break
            else:
                index.append(len(first))
                first.append(b)
        if len(first) == prep.batch_size:
            return self.model.feature_volume(prep, size)
        pick = torch.tensor(first, device=size.device)
        sub = PreparedMap(prep.maps[pick], prep.resolution[pick], prep.origin[pick], prep.cell)
        vol = self.model.feature_volume(sub, size[pick])
        return FeatureVolume(
            vol.volume, vol.centre, vol.cell, vol.bins, torch.tensor(index, device=size.device)
        )

    def forward(self, states: Tensor, observation: Tensor | Mapping[str, Tensor]) -> Tensor:
        """states (B, K, 3), one step's observation -> log-likelihoods (B, K)."""
        return self.model(states, observation, self.prepared, self.volume())


@register_model
class PFNet(LocalizationModel):
    """PF-net, the :class:`~pfnets.localization.model.LocalizationModel` of kind ``pfnet``:
    its two models, ``transition`` and ``observation``, built from one config.

    ``generator`` is the transition noise's default random source (None: torch's
    global one); :meth:`particle_filter` takes a generator per run instead.
    ``state_dict()`` holds both models' parameters (``transition.*``,
    ``observation.*``).
    """

    kind = "pfnet"
    kind_version = 1
    config_class = PFNetConfig

    def __init__(
        self, config: PFNetConfig | None = None, generator: torch.Generator | None = None
    ) -> None:
        super().__init__()
        self.config = config = config or PFNetConfig()
        self.transition = PFNetTransition(
            config.sigma_t, config.sigma_r, config.learn_sigmas, generator
        )
        self.observation = PFNetObservation(config)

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
        own = noise is None or (self.config.learn_sigmas and not settings.force_noise)
        if own:
            transition = self.transition
        else:
            device = self.transition.raw_sigmas.device
            transition = PFNetTransition(*noise).to(device)
        return transition.seeded(generator)

    def observation_model(self, maps: MapBatch) -> BoundObservation:
        """The observation model bound to ``maps`` (prepared once)."""
        return self.observation.bind(maps)

    def regularized_parameters(self) -> list[Tensor]:
        """Every convolution, locally-connected and dense kernel (the paper's L2)."""
        return list(self.observation.kernels())


def build_pfnet(
    config: PFNetConfig | None = None,
    *,
    generator: torch.Generator | None = None,
    **overrides: Any,
) -> PFNet:
    """PF-net from a config, with field overrides: ``build_pfnet(sensor="depth")``."""
    config = config or PFNetConfig()
    return PFNet(replace(config, **overrides) if overrides else config, generator)
