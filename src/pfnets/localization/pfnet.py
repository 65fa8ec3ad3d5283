"""The paper's PF-net for localization (section 4), kind ``pfnet``: the faithful network.

What both PF-net kinds share (config, transition, observation branch, dense
output) is :mod:`~pfnets.localization.pfnet_base`; the fast variant
(``map_features="global"``) is :mod:`~pfnets.localization.pfnet_fast`. The tensor
code of both (maps, local maps, windows, joint layers, head) is
:mod:`~pfnets.localization.pfnet_core`, written once and shared with the export
modules (:mod:`~pfnets.localization.pfnet_export`).

The layers, conventions and our departures from the authors' code are written
out in ``docs/network.md``; the summary:

Transition: the paper's (eq. 2, :class:`~pfnets.localization.motion.PFNetTransition`).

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

Binding: a map batch (:class:`~pfnets.localization.maps.MapBatch`) is prepared
(scaled, filtered) once by :meth:`PFNetObservation.bind`, which returns a
:class:`BoundObservation`, a plain ``observation(states, observation) ->
log_likelihood`` model for :class:`~pfnets.filtering.ParticleFilter`.
:class:`PFNet` is the :class:`~pfnets.localization.model.LocalizationModel` of
kind ``pfnet`` (the faithful network) that joins both models; the fast one is the kind
``pfnet-fast`` (:class:`~pfnets.localization.pfnet_fast.FastPFNet`), and
:func:`~pfnets.localization.pfnet_base.build_pfnet` picks the kind of a config.
Shapes: B batch, K particles; poses (x m, y m, theta rad) in the world frame.
"""

from __future__ import annotations

import contextlib
from collections.abc import Mapping

import torch
from torch import Tensor, nn

from pfnets.errors import ConfigError
from pfnets.localization import pfnet_core as core
from pfnets.localization.layers import (
    LayerNorm2d,
    LocallyConnected2d,
    ParallelConv,
    as_channels_last,
    max_pool_same,
)
from pfnets.localization.local_maps import PreparedMap
from pfnets.localization.maps import MapBatch
from pfnets.localization.model import register_model
from pfnets.localization.pfnet_base import PFNetBase, PFNetConfig, PFNetObservationBase
from pfnets.localization.pfnet_core import (
    FEATURE_SIDE,
    JOINT_CHANNELS,
    LOCAL_MAP_SIZE,
    MAP_FEATURE_CHANNELS,
    OBS_FEATURE_CHANNELS,
    POOLED_SIDE,
)

__all__ = ["PFNetObservation", "BoundObservation", "PFNet"]


class _MapBranch(nn.Module):
    """Local map (N, C, 28, 28) -> map features (N, 8, 14, 14)."""

    def __init__(self, channels: int, merge: bool) -> None:
        super().__init__()
        specs1 = [(24, 3, 1), (16, 5, 1), (8, 7, 1), (8, 7, 2), (8, 7, 3)]
        self.conv1 = ParallelConv(channels, specs1, merge)
        self.norm1 = LayerNorm2d(64, LOCAL_MAP_SIZE, LOCAL_MAP_SIZE)
        self.conv2 = ParallelConv(64, [(4, 3, 1), (4, 5, 1)], merge)
        self.norm2 = LayerNorm2d(MAP_FEATURE_CHANNELS, FEATURE_SIDE, FEATURE_SIDE)

    def forward(self, x: Tensor) -> Tensor:
        x = max_pool_same(self.norm1(self.conv1(x)))
        return self.norm2(self.conv2(x))


class PFNetObservation(PFNetObservationBase):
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
        inputs, half = MAP_FEATURE_CHANNELS + OBS_FEATURE_CHANNELS, JOINT_CHANNELS // 2
        self.joint3: LocallyConnected2d
        self.joint5: LocallyConnected2d
        super().__init__(
            config,
            _MapBranch(config.map_channel_count, config.merge_convs),
            {
                "joint3": LocallyConnected2d(inputs, half, (FEATURE_SIDE, FEATURE_SIDE), 3),
                "joint5": LocallyConnected2d(inputs, half, (FEATURE_SIDE + 2, FEATURE_SIDE + 2), 5),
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

    def map_branch_features(self, local_maps: Tensor) -> Tensor:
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
        weight, bias = self.joint_weights(
            slice(MAP_FEATURE_CHANNELS, MAP_FEATURE_CHANNELS + OBS_FEATURE_CHANNELS)
        )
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
        map_weight, _ = self.joint_weights(slice(0, MAP_FEATURE_CHANNELS))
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
                    self.map_branch_features(local_maps[i : i + chunk]),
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
class PFNet(PFNetBase):
    """PF-net, kind ``pfnet``: the faithful network (``map_features="local"``,
    :class:`PFNetObservation`) with the paper's transition (see
    :class:`~pfnets.localization.pfnet_base.PFNetBase`)."""

    kind = "pfnet"
    kind_version = 1
    title = "PF-net"
    observation: PFNetObservation

    def make_observation(self, config: PFNetConfig) -> PFNetObservation:
        """The faithful observation model."""
        return PFNetObservation(config)
