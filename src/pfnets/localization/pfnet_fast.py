"""The fast PF-net's observation model (``PFNetConfig(map_features="global")``).

The faithful PF-net (:mod:`~pfnets.localization.pfnet`) runs its map branch on
every particle's local map, every step. This variant runs a translation-equivariant
map branch (:class:`~pfnets.localization.map_features.GlobalMapBranch`) once per
map at ``orientation_bins`` headings into a feature volume
(:func:`~pfnets.localization.map_features.feature_volume`); per particle and step
it only samples its 14 x 14 feature window from the volume and applies one
pointwise joint layer (an untied 1x1 layer, 24 -> 16 at each of the 14 x 14
positions: 196 x 8 x 16 MACs per particle instead of 144 x 200 x 16), max-pool
3/2 'valid' (6 x 6) and the dense output. Layers: ``map_branch``,
``observation_branch``, ``joint1``, ``dense`` (the state-dict keys of every fast
model file).

Backends (``PFNetConfig.backend``) of the per-particle part:

- ``"torch"``: :func:`~pfnets.localization.map_features.sample_windows` (the core's
  window sampling, once per group of elements that share a map) and
  :func:`~pfnets.localization.pfnet_core.pointwise_head`, differentiable, any device;
- ``"numba"``: the same in one fused CPU kernel
  (:func:`~pfnets.localization.fast_kernels.fast_log_likelihood`), no gradient,
  equal to torch up to float rounding (~5e-6); a call that needs a gradient
  (grad mode on and the states, the volume or a parameter requiring one) or
  whose states are not on the CPU raises :class:`~pfnets.errors.ConfigError`;
- ``"auto"`` (default): numba when the states are on the CPU and no gradient is
  required, torch otherwise (training differentiates; evaluation under
  ``torch.no_grad()`` takes the kernel).

Shapes: B batch, K particles. Units: metres, radians.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from torch import Tensor

from pfnets.errors import ConfigError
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
    kernel_arguments,
    sample_windows,
)
from pfnets.localization.maps import MapBatch
from pfnets.localization.model import register_model
from pfnets.localization.pfnet_base import PFNetBase, PFNetConfig, PFNetObservationBase
from pfnets.localization.pfnet_core import (
    FAST_POOLED_SIDE,
    FEATURE_SIDE,
    JOINT_CHANNELS,
    MAP_FEATURE_CHANNELS,
    OBS_FEATURE_CHANNELS,
)

__all__ = ["FastPFNet", "FastPFNetObservation", "BoundFastObservation"]


class FastPFNetObservation(PFNetObservationBase):
    """The fast PF-net's observation model: log f(o | s) from a feature volume (see the module).

    Call as ``model(states (B, K, 3), observation, volume) -> (B, K)`` with a volume
    from :meth:`feature_volume`, or bind the maps once: ``model.bind(maps)(states,
    obs)``. ``observation`` as the faithful :class:`~pfnets.localization.pfnet.PFNetObservation`'s.
    """

    def __init__(self, config: PFNetConfig | None = None) -> None:
        config = config or PFNetConfig(map_features="global")
        if config.map_features != "global":
            raise ConfigError(
                f"map_features: FastPFNetObservation is the fast variant ('global'), got "
                f"{config.map_features!r} (the faithful one is pfnet.PFNetObservation)"
            )
        # The pointwise joint layer: 24 -> 16 at each of the 14 x 14 positions.
        joint = LocallyConnected2d(
            MAP_FEATURE_CHANNELS + OBS_FEATURE_CHANNELS,
            JOINT_CHANNELS,
            (FEATURE_SIDE, FEATURE_SIDE),
            1,
        )
        self.joint1: LocallyConnected2d
        self.map_branch: GlobalMapBranch
        pooled = FAST_POOLED_SIDE * FAST_POOLED_SIDE * JOINT_CHANNELS
        branch = GlobalMapBranch(config.map_channel_count, config.merge_convs)
        super().__init__(config, branch, {"joint1": joint}, pooled)

    def bind(self, maps: MapBatch) -> BoundFastObservation:
        """This model with a map batch attached: ``bound(states, observation) -> (B, K)``.

        The map is prepared and the feature volume computed on first use, once (see
        :class:`BoundFastObservation`; without gradients, kept per house for later
        batches).
        """
        return BoundFastObservation(self, maps)

    def feature_volume(self, prepared: PreparedMap, map_size: Tensor) -> FeatureVolume:
        """The map features at every heading bin (once per map; differentiable)."""
        return feature_volume(self.map_branch, prepared, map_size, self.config.orientation_bins)

    def pointwise_halves(self, observation_features: Tensor) -> tuple[Tensor, Tensor]:
        """The joint layer's map half (196, 8, 16) and its observation half plus bias,
        once per element, (196, B, 16) (:func:`~.pfnet_core.pointwise_halves`)."""
        return core.pointwise_halves(self.joint1.weight, self.joint1.bias, observation_features)

    def joint_features(self, windows: Tensor, observation_features: Tensor) -> Tensor:
        """The torch backend's joint part: windows (B*K, 8, 14, 14) sampled from a feature
        volume, observation features (B, 16, 14, 14) -> (B, K)."""
        batch = observation_features.shape[0]
        map_weight, obs_half = self.pointwise_halves(observation_features)
        out = core.pointwise_head(windows, obs_half, map_weight, self.dense.weight, self.dense.bias)
        return out.view(batch, -1)

    def fused_joint(
        self, volume: FeatureVolume, states: Tensor, observation_features: Tensor
    ) -> Tensor:
        """The numba backend: window sampling and :meth:`joint_features` in one kernel
        (:func:`~.map_features.fused_log_likelihood`; CPU, no gradient): (B, K)."""
        return fused_log_likelihood(self.joint1, self.dense, volume, states, observation_features)

    def kernel_arguments(
        self, volume: FeatureVolume, states: Tensor, observation_features: Tensor
    ) -> tuple[Any, ...]:
        """The arguments of :func:`~pfnets.localization.fast_kernels.fast_log_likelihood`
        for this call, as :meth:`fused_joint` passes them."""
        return kernel_arguments(self.joint1, self.dense, volume, states, observation_features)

    def backend_for(self, states: Tensor, volume: FeatureVolume) -> str:
        """``"torch"`` or ``"numba"``: what ``config.backend`` selects for this call
        (:func:`~.map_features.choose_backend`; ``"numba"`` where a gradient is needed,
        or off the CPU, raises :class:`~pfnets.errors.ConfigError`)."""
        return choose_backend(self.config.backend, states, volume, self.parameters())

    def forward(
        self, states: Tensor, observation: Tensor | Mapping[str, Tensor], volume: FeatureVolume
    ) -> Tensor:
        """Log-likelihoods (B, K) of ``observation`` for particles ``states`` (B, K, 3),
        their map features read from ``volume`` (:meth:`feature_volume`)."""
        batch = len(volume.index) if volume.index is not None else volume.volume.shape[0]
        obs = self.checked_features(states, observation, batch)
        if self.backend_for(states, volume) == "numba":
            return self.scaled(self.fused_joint(volume, states, obs))
        return self.scaled(self.joint_features(sample_windows(volume, states), obs))


class BoundFastObservation(BoundVolumeObservation):
    """A :class:`FastPFNetObservation` with a prepared map batch: ``(states, observation)
    -> (B, K)``, the :class:`~pfnets.filtering.ObservationModel` to give a ParticleFilter
    (the feature volume's cache: :class:`~.map_features.BoundVolumeObservation`)."""

    model: FastPFNetObservation


@register_model
class FastPFNet(PFNetBase):
    """The fast PF-net, kind ``pfnet-fast`` (``map_features="global"``): PF-net's
    transition with :class:`FastPFNetObservation`. Its weights have the faithful kind's
    layout of names; model files of kind ``pfnet`` with ``map_features="global"``
    (written before this kind existed) load as this kind."""

    kind = "pfnet-fast"
    kind_version = 1
    title = "PF-net (fast)"
    observation: FastPFNetObservation

    @classmethod
    def default_config(cls) -> PFNetConfig:
        """The paper's RGB setting with map features once per map."""
        return PFNetConfig(map_features="global")

    def make_observation(self, config: PFNetConfig) -> FastPFNetObservation:
        """The fast observation model."""
        return FastPFNetObservation(config)
