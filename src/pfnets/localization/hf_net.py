"""The histogram-filter network (kind ``hf-net``): the paper's HF baseline.

Karkus, Hsu and Lee (CoRL 2018) compare PF-net with a histogram-filter network
after Jonschkowski and Brock (2016): "HF network represents the belief as a
histogram over discretized states, in this case, a grid with 40 cm x 40 cm cells and
16 orientations. Finer discretization did not produce better results." It is trained
end to end with PF-net's loss (eq. 9, the squared error of the belief's mean pose)
over 4-step truncated-BPTT segments.

Here: the generic histogram filter of :mod:`pfnets.filtering.histogram` on a grid of
``cell`` m cells covering each map, ``orientation_bins`` headings, with

- **motion**: each heading bin's slice shifted by the odometry rotated by the bin's
  heading (linear interpolation), the heading shifted circularly, then a Gaussian
  blur of std ``sigma_t`` m and ``sigma_r`` rad (:func:`~pfnets.filtering.histogram.
  motion_update`); ``learn_sigmas`` learns both (softplus, the PF-net's
  :class:`~pfnets.localization.motion.PFNetTransition` holds them, state-dict key
  ``transition.raw_sigmas``);
- **observation**: a learned log-likelihood of every cell (its centre pose: the
  cell's centre at the bin's heading) from the cell's local map and the reading:
  the fast PF-net's network (:mod:`~pfnets.localization.map_features`), whose
  feature volume is computed once per map at the same ``orientation_bins``
  headings, so a cell's 14 x 14 window is read from its own bin's slice exactly
  (only the positions are interpolated). Same layers and parameter names as the
  kind ``pfnet-fast`` (``observation.map_branch``, ``observation.observation_branch``,
  ``observation.joint1``, ``observation.dense``, ``observation.front_end``): a fast
  PF-net's weights load into it (``init_from``, :mod:`pfnets.training.transfer`) and
  score poses exactly as they did there;
- the **initial belief**: the particles every method starts from, histogrammed into
  the grid; the **estimate**: the belief's mean.

Only the cells that hold mass are scored (the others stay empty whatever their
likelihood); ``prune`` > 0 empties the cells below that share of the mass, an
approximation that keeps them few. Cost: the fast PF-net's per-particle work times
the cells scored, ~N = 16 x 50 x 38 = 30,400 for a 20 m x 15 m map once the belief
has spread: the fused kernel (``backend="auto"`` without gradients) at evaluation,
torch in training, where a step that scores more than ``chunk_size`` cells does so in
blocks recomputed in the backward pass (gradient checkpointing), so that memory does not
grow with the cells.

The model's ``particle_filter`` is a :class:`~pfnets.filtering.histogram.HistogramFilter`
with the particle filter's interface: ``run`` and ``run_truncated`` from particles,
beliefs on the cell centres (states (B, N, 3), log-weights the histogram), the same
outputs. Of a task's :class:`~pfnets.localization.model.FilterSettings` it honours
``on_degenerate``, and ``transition_noise`` only with ``force_noise`` (the blur is the
model's own motion noise, as learned sigmas are a PF-net's); a histogram is never
resampled.

Shapes: B batch, K poses, N cells; poses (x m, y m, theta rad) in the world frame.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor
from torch.utils.checkpoint import checkpoint

from pfnets.config import from_dict
from pfnets.errors import ConfigError
from pfnets.filtering.histogram import HistogramFilter, HistogramGrid
from pfnets.localization import pfnet_core as core
from pfnets.localization.layers import LocallyConnected2d
from pfnets.localization.local_maps import PreparedMap
from pfnets.localization.map_features import (
    BoundVolumeObservation,
    FeatureVolume,
    GlobalMapBranch,
    choose_backend,
    feature_volume,
    fused_log_likelihood,
    needs_gradient,
    sample_windows,
)
from pfnets.localization.maps import MapBatch
from pfnets.localization.model import FilterSettings, LocalizationModel, register_model
from pfnets.localization.motion import PFNetTransition
from pfnets.localization.pfnet_base import (
    OBSERVATION_FEATURES,
    PFNetConfig,
    PFNetObservationBase,
)
from pfnets.localization.pfnet_core import (
    FAST_POOLED_SIDE,
    FEATURE_SIDE,
    JOINT_CHANNELS,
    MAP_FEATURE_CHANNELS,
    OBS_FEATURE_CHANNELS,
)

__all__ = ["HFNetConfig", "HFObservation", "BoundHFObservation", "HFNet"]


@dataclass(frozen=True)
class HFNetConfig(PFNetConfig):
    """The HF network's settings: the fast PF-net's (:class:`PFNetConfig`, same meaning:
    ``sensor``, ``map_mode``, ``observation_width``, ``front_end``, ``observation_scale``,
    ``backend``, ...) with the histogram's own.

    Attributes:
        cell: the grid's cell side, metres (the paper: 0.4).
        orientation_bins: heading bins of the histogram, and of the feature volume
            (the paper: 16).
        sigma_t, sigma_r: the motion update's Gaussian blur, std on x and y (metres)
            and on the heading (radians); ``learn_sigmas`` learns them (both > 0).
        chunk_size: cells scored per block of the torch backend (memory; in training
            each block is recomputed in the backward pass). Results do not depend on it.
        prune: after every update, empty the cells holding less than this share of the
            mass (0: never, the exact filter).
        map_features: always ``"global"`` (the cells are scored from the feature volume).
    """

    sigma_t: float = 0.1
    sigma_r: float = math.radians(5.0)
    map_features: str = "global"
    chunk_size: int | None = 4096
    cell: float = 0.4
    prune: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.map_features != "global":
            raise ConfigError(
                f"map_features: the HF network scores its cells from the fast PF-net's "
                f"feature volume ('global'), got {self.map_features!r}"
            )
        if self.bf16:
            raise ConfigError("bf16: not supported by the HF network (float32 only)")
        if not self.cell > 0:
            raise ConfigError(f"cell: expected a side > 0 metres, got {self.cell}")
        if not 0 <= self.prune < 1:
            raise ConfigError(f"prune: expected a share in [0, 1), got {self.prune}")

    @property
    def kind(self) -> str:
        """``hf-net``."""
        return "hf-net"


class HFObservation(PFNetObservationBase):
    """The HF network's observation model: the fast PF-net's layers (same classes, same
    names: ``map_branch`` a :class:`~pfnets.localization.map_features.GlobalMapBranch`,
    ``observation_branch``, ``joint1`` the pointwise joint layer, ``dense``).

    Call as ``model(states (B, K, 3), observation, volume) -> (B, K)`` with a volume from
    :meth:`feature_volume`, or bind the maps once: ``model.bind(maps)(states, obs)``.
    Its backends are the fast PF-net's, from the shared floor (:mod:`~.map_features`:
    the torch window sampling, the fused kernel, the backend rule); ``tests/test_hf_net.py``
    checks that both kinds score alike.
    """

    map_branch: GlobalMapBranch
    joint1: LocallyConnected2d
    config: HFNetConfig

    def __init__(self, config: HFNetConfig) -> None:
        joint = LocallyConnected2d(
            MAP_FEATURE_CHANNELS + OBS_FEATURE_CHANNELS,
            JOINT_CHANNELS,
            (FEATURE_SIDE, FEATURE_SIDE),
            1,
        )
        branch = GlobalMapBranch(config.map_channel_count, config.merge_convs)
        pooled = FAST_POOLED_SIDE * FAST_POOLED_SIDE * JOINT_CHANNELS
        super().__init__(config, branch, {"joint1": joint}, pooled)

    def bind(self, maps: MapBatch) -> BoundHFObservation:
        """This model with a map batch attached (prepared on first use, once)."""
        return BoundHFObservation(self, maps)

    def feature_volume(self, prepared: PreparedMap, map_size: Tensor) -> FeatureVolume:
        """The map features at every heading bin (once per map; differentiable)."""
        return feature_volume(self.map_branch, prepared, map_size, self.config.orientation_bins)

    def backend_for(self, states: Tensor, volume: FeatureVolume) -> str:
        """``"torch"`` or ``"numba"`` as ``config.backend`` selects (the fast PF-net's rule,
        :func:`~.map_features.choose_backend`)."""
        return choose_backend(self.config.backend, states, volume, self.parameters())

    def forward(
        self, states: Tensor, observation: Tensor | Mapping[str, Tensor], volume: FeatureVolume
    ) -> Tensor:
        """Log-likelihoods (B, K) of ``observation`` at the poses ``states`` (B, K, 3)."""
        batch = len(volume.index) if volume.index is not None else volume.volume.shape[0]
        obs = self.checked_features(states, observation, batch)
        if self.backend_for(states, volume) == "numba":
            return self.scaled(self.fused(volume, states, obs))
        return self.scaled(self.blocks(volume, states, obs))

    def blocks(self, volume: FeatureVolume, states: Tensor, obs: Tensor) -> Tensor:
        """The torch backend on blocks of ``chunk_size`` poses per element (checkpointed
        when a gradient is needed and the call has more than ``chunk_size`` poses in
        all): window sampling, the pointwise joint layer, the head."""
        batch, count = states.shape[:2]
        map_weight, obs_half = core.pointwise_halves(self.joint1.weight, self.joint1.bias, obs)
        dense = self.dense

        def score(block: Tensor) -> Tensor:
            windows = sample_windows(volume, block)
            out = core.pointwise_head(windows, obs_half, map_weight, dense.weight, dense.bias)
            return out.view(batch, -1)

        size = self.config.chunk_size or count
        # A call of more poses than a block keeps no block's intermediates for the
        # backward pass (~48 KB a pose): each is recomputed there (checkpointing).
        recompute = needs_gradient(states, volume, self.parameters()) and batch * count > size
        parts = []
        for start in range(0, count, size):
            block = states[:, start : start + size]
            parts.append(
                checkpoint(score, block, use_reentrant=False) if recompute else score(block)
            )
        return torch.cat(parts, 1)

    def fused(self, volume: FeatureVolume, states: Tensor, obs: Tensor) -> Tensor:
        """The fused CPU kernel, as the fast PF-net calls it (no gradient): (B, K)."""
        return fused_log_likelihood(self.joint1, self.dense, volume, states, obs)


class BoundHFObservation(BoundVolumeObservation):
    """An :class:`HFObservation` with a prepared map batch: ``(states (B, K, 3),
    observation) -> (B, K)``, the observation model the histogram filter asks about its
    cells (and the objectives about poses of their own); the feature volume's cache is
    :class:`~.map_features.BoundVolumeObservation`'s."""

    model: HFObservation


@register_model
class HFNet(LocalizationModel):
    """The HF network, kind ``hf-net`` (see the module): a histogram filter whose
    observation model is the fast PF-net's network, trained end to end.

    ``state_dict()``: ``transition.*`` (the blur's stds, when learned) and
    ``observation.*`` (the fast PF-net's names).
    """

    kind = "hf-net"
    kind_version = 1
    title = "HF network"
    config_class = HFNetConfig
    config: HFNetConfig

    def __init__(self, config: HFNetConfig | None = None) -> None:
        super().__init__()
        self.config = config = config or HFNetConfig()
        if not isinstance(config, HFNetConfig):
            raise ConfigError(
                f"model: the HF network takes an HFNetConfig, got {type(config).__name__}"
            )
        # The blur's stds: the PF-net's transition holds them (learned or fixed).
        self.transition = PFNetTransition(config.sigma_t, config.sigma_r, config.learn_sigmas)
        self.observation = HFObservation(config)

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> LocalizationModel:
        """A fresh model from a config dict (as a model file stores it)."""
        return cls(from_dict(HFNetConfig, dict(config)))

    @property
    def sensors(self) -> tuple[str, ...]:
        """The dataset sensors of ``config.sensor`` (``rgbd``: rgb and depth)."""
        return self.config.dataset_sensors

    @property
    def map_channels(self) -> tuple[str, ...]:
        """The dataset map channels of ``config.map_mode``."""
        return self.config.dataset_map_channels

    def grid(self, maps: MapBatch) -> HistogramGrid:
        """The histogram's grid on ``maps``: ``cell`` m cells from each map's origin over
        its extent, ``orientation_bins`` headings."""
        extent = maps.size.flip(-1).to(maps.resolution.dtype) * maps.resolution[:, None]
        c = self.config
        return HistogramGrid.covering(maps.origin, extent, c.cell, c.orientation_bins)

    def noise(self, settings: FilterSettings) -> Any:
        """The blur's (sigma_t m, sigma_r rad): the model's own (a function: learned
        sigmas are read at every step), or the task's with ``force_noise``."""
        if settings.force_noise and settings.transition_noise is not None:
            return torch.tensor(settings.transition_noise, dtype=torch.float32)
        transition = self.transition
        return lambda: transition.sigmas

    def observation_model(self, maps: MapBatch) -> BoundHFObservation:
        """The observation model bound to ``maps`` (any poses (B, K, 3) -> (B, K))."""
        return self.observation.bind(maps)

    def particle_filter(
        self,
        maps: MapBatch,
        settings: FilterSettings = FilterSettings(),  # noqa: B008 (immutable)
        generator: torch.Generator | None = None,
    ) -> HistogramFilter:
        """The histogram filter on ``maps`` (``generator`` unused: it draws nothing)."""
        return HistogramFilter(
            self.grid(maps),
            self.observation_model(maps),
            noise=self.noise(settings),
            prune=self.config.prune,
            on_degenerate=settings.on_degenerate,
        )

    def segment_observations(self, observations: dict[str, Tensor]) -> dict[str, Tensor]:
        """The readings (B, S, ...) with their observation features added (the branch once
        on the segment's B * S frames, as the PF-nets do)."""
        features = self.observation.sequence_features(observations)
        return {**observations, OBSERVATION_FEATURES: features}

    def regularized_parameters(self) -> list[Tensor]:
        """Every convolution, locally-connected and dense kernel (the paper's L2)."""
        return list(self.observation.kernels())
