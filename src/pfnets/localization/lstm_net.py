"""The paper's LSTM network baseline, kind ``lstm-net`` (Karkus et al. 2018, section 5).

The paper, whole: "The LSTM network relies on its hidden state vector to represent
the belief. We used a network architecture based on local maps, similar to the PF-net
observation model. Outputs are relative state estimates that are updated with the
odometry." It is trained end to end with PF-net's loss (eq. 9) and truncated BPTT.

Here, per trajectory and step t (one estimate per trajectory, no particles):

1. the estimate is moved by the odometry u_t: the paper's motion without noise
   (:class:`~pfnets.localization.motion.PFNetTransition` with both sigmas 0);
2. the map at the moved estimate and the reading o_t are joined as the fast PF-net's
   observation model joins them, with its layers and names (``observation.*``):
   ``map_branch`` (:class:`~pfnets.localization.map_features.GlobalMapBranch`, on the
   estimate's local map widened by its receptive margin,
   :meth:`~pfnets.localization.map_features.GlobalMapBranch.window_features`: what the
   fast PF-net's feature volume samples for a particle there), ``observation_branch``
   (:class:`~pfnets.localization.pfnet_base.ObservationBranch`, with the camera's
   ``front_end`` when configured), ``joint1`` (the pointwise joint layer, map
   channels first) and its max-pool: 6 x 6 x 16 = 576 features;
3. an LSTM cell (``lstm``) reads those features and the odometry u_t; a linear layer
   of its output (``correction``) gives a relative correction (dx, dy in the estimate's
   frame, dtheta), composed onto the estimate. The layer starts at zero, so an
   untrained net is dead reckoning, exactly.

The initial state comes from the initial belief every method gets, particles (B, K, 3):
the estimate starts at their weighted mean (circular in the heading) and their spread
(the standard deviations of x, y and the wrapped heading) sets the LSTM's hidden and
cell state through a learned linear layer (``initial``; the hidden half through tanh).

The net runs behind the filter interface (:meth:`LSTMNet.particle_filter`:
:class:`LSTMNetFilter`, a :class:`~pfnets.filtering.ParticleFilter` whose step is the
net's), so evaluation, the end-to-end trainer and the objectives use it as any other
kind. Its beliefs are :class:`LSTMBelief`: one particle per trajectory at the estimate,
weight 1, carrying the LSTM's (h, c), so that a truncated-BPTT segment's final belief,
detached, carries the hidden state into the next segment exactly as a particle
filter's belief is carried. The task's transition noise and resampling do not apply
(the net is deterministic: one estimate, nothing to resample); it scores no poses, so
it has no observation model (``obs_nce`` and the online localizer do not apply).

Weight names shared with the fast PF-net (``observation.map_branch.*``,
``observation.observation_branch.*``, ``observation.joint1.*``,
``observation.front_end.*``): ``init_from`` (:mod:`~pfnets.training.transfer`) starts
an LSTM net from a staged model's trained map side, per-frame encoder and front end.

Shapes: B batch, K particles, H hidden size; poses (x m, y m, theta rad), world frame.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from pfnets.errors import ConfigError, ShapeError, check_count, check_shape
from pfnets.filtering import Belief, ParticleFilter, StepRecord
from pfnets.geometry import compose
from pfnets.localization.layers import LocallyConnected2d
from pfnets.localization.local_maps import PreparedMap
from pfnets.localization.map_features import GlobalMapBranch, reference_windows
from pfnets.localization.maps import MapBatch
from pfnets.localization.model import FilterSettings, LocalizationModel, register_model
from pfnets.localization.motion import PFNetTransition, SeededTransition
from pfnets.localization.pfnet_base import (
    OBSERVATION_FEATURES,
    ObservationBranch,
    ObservationEncoder,
    PFNetConfig,
)
from pfnets.localization.pfnet_core import (
    FAST_POOLED_SIDE,
    FEATURE_SIDE,
    JOINT_CHANNELS,
    MAP_FEATURE_CHANNELS,
    OBS_FEATURE_CHANNELS,
)
from pfnets.localization.ray_net import RayNet
from pfnets.world.sensor_config import SensorConfig

__all__ = ["LSTMNetConfig", "LSTMNetEncoder", "LSTMBelief", "LSTMNetFilter", "LSTMNet"]

#: The joined features of one step: the pooled joint layer, 6 x 6 x 16.
JOINED_FEATURES = FAST_POOLED_SIDE * FAST_POOLED_SIDE * JOINT_CHANNELS
#: The odometry (dx, dy, dtheta) the LSTM reads beside them.
CONTROL_FEATURES = 3


@dataclass(frozen=True)
class LSTMNetConfig:
    """The LSTM network's settings.

    Attributes:
        sensor: one of ``rgb``, ``depth``, ``rgbd``, ``lidar``, ``lidar_w``.
        map_mode: ``walls``, ``walls+doors``, ``walls+rooms`` or ``walls+doors+rooms``.
        hidden_size: the LSTM's hidden (and cell) state size.
        observation_width: the observation branch's first-layer filters as a share of
            the paper's 384 (1.0); the staged recipe's models use 0.25 (to load their
            encoder with ``init_from`` the widths must match).
        front_end: a camera read through a floor-plan-depth network that predicts the
            walls-only LIDAR's scan, as ``PFNetConfig.front_end`` (frozen in training).
        depth_max, lidar_beams, lidar_fov_deg, lidar_max: the sensors' ranges and
            layout, as PF-net's.
        merge_convs, channels_last: PF-net's exact speed levers of the branches.

    The branches' settings are checked as PF-net's (:attr:`branches`).
    """

    sensor: str = "rgb"
    map_mode: str = "walls"
    hidden_size: int = 128
    observation_width: float = 1.0
    front_end: bool = False
    depth_max: float = SensorConfig.depth_max
    lidar_beams: int = SensorConfig.lidar_beams
    lidar_fov_deg: float = SensorConfig.lidar_fov_deg
    lidar_max: float = SensorConfig.lidar_max
    merge_convs: bool = True
    channels_last: bool = True

    def __post_init__(self) -> None:
        check_count("hidden_size", self.hidden_size)
        _ = self.branches  # PF-net's checks of the shared settings

    @property
    def branches(self) -> PFNetConfig:
        """The fast PF-net config of the same branches (sensor, map, widths, ranges)."""
        return PFNetConfig(
            sensor=self.sensor,
            map_mode=self.map_mode,
            map_features="global",
            observation_width=self.observation_width,
            front_end=self.front_end,
            depth_max=self.depth_max,
            lidar_beams=self.lidar_beams,
            lidar_fov_deg=self.lidar_fov_deg,
            lidar_max=self.lidar_max,
            merge_convs=self.merge_convs,
            channels_last=self.channels_last,
        )


class LSTMNetEncoder(ObservationEncoder):
    """One step's input to the LSTM: the map at the estimate and the reading, joined.

    ``encoder(prepared, estimate (B, 3), observation) -> (B, 576)``. Its layers are the
    fast PF-net observation model's of the same names (see the module): ``map_branch``,
    ``observation_branch``, ``joint1`` and, with a camera front end, ``front_end``; the
    reading's encoding and branch are :class:`~.pfnet_base.ObservationEncoder`'s.
    """

    def __init__(self, config: LSTMNetConfig) -> None:
        super().__init__()
        self.config = branches = config.branches
        self.map_branch = GlobalMapBranch(branches.map_channel_count, branches.merge_convs)
        # Merging does not pay on the observation branch (PF-net's measurement).
        self.observation_branch = ObservationBranch(
            branches.observation_channels, merge=False, width=branches.observation_width
        )
        self.joint1 = LocallyConnected2d(
            MAP_FEATURE_CHANNELS + OBS_FEATURE_CHANNELS,
            JOINT_CHANNELS,
            (FEATURE_SIDE, FEATURE_SIDE),
            1,
        )
        self.front_end: nn.Module | None = None
        if branches.front_end:
            self.front_end = RayNet(branches.sensor, branches.lidar_beams, branches.lidar_fov_deg)

    def extra_repr(self) -> str:
        return f"sensor={self.config.sensor!r}, map_mode={self.config.map_mode!r}"

    def map_features(self, prepared: PreparedMap, estimate: Tensor) -> Tensor:
        """(B, 8, 14, 14): the map branch on each estimate's local map (widened by the
        branch's receptive margin, so no feature sees the window's padding)."""
        windows = reference_windows(prepared, estimate[:, None].to(prepared.maps.dtype))
        return self.map_branch.window_features(windows.to(self.joint1.weight.dtype))

    def forward(
        self, prepared: PreparedMap, estimate: Tensor, observation: Tensor | Mapping[str, Tensor]
    ) -> Tensor:
        """(B, 576): the joint layer on [map features; observation features], ReLU,
        max-pool 3/2 'valid', flattened."""
        observed = self.step_features(observation)
        if observed.shape[0] != estimate.shape[0]:
            raise ShapeError(
                f"observation batch {observed.shape[0]} does not match the estimates' "
                f"batch {estimate.shape[0]}"
            )
        joined = torch.cat([self.map_features(prepared, estimate), observed], 1)
        pooled = F.max_pool2d(self.joint1(joined), 3, 2)  # (B, 16, 6, 6)
        return pooled.flatten(1)

    def kernels(self) -> list[Tensor]:
        """The convolution and joint-layer weights (PF-net's L2 covers the same)."""
        out: list[Tensor] = []
        for branch in (self.map_branch, self.observation_branch):
            for conv in (branch.conv1, branch.conv2):
                out.extend(conv.weights)
        return [*out, self.joint1.weight]


class LSTMBelief(Belief):
    """The LSTM net's belief: one particle per trajectory at the estimate (B, 1, 3), weight
    1, and the LSTM's ``memory`` (h, c), (B, H) each.

    A :class:`~pfnets.filtering.Belief` to everything that reads beliefs (the
    objectives' weighted mean is the estimate); :meth:`detach` cuts the memory from the
    graph too, so a truncated-BPTT run carries it into the next segment.
    """

    __slots__ = ("memory",)

    memory: tuple[Tensor, Tensor]

    def __init__(self, states: Tensor, memory: tuple[Tensor, Tensor]) -> None:
        check_shape("states", states, (None, 1, 3), "(B, 1, 3)")
        super().__init__(states)
        h, c = memory
        check_shape("memory h", h, (states.shape[0], None), "(B, H)")
        check_shape("memory c", c, tuple(h.shape), "(B, H)")
        self.memory = (h, c)

    @property
    def estimate(self) -> Tensor:
        """(B, 3): the pose estimate."""
        return self.states[:, 0]

    def detach(self) -> LSTMBelief:
        """The same belief, estimate and memory, cut from the autograd graph."""
        h, c = self.memory
        return LSTMBelief(self.states.detach(), (h.detach(), c.detach()))

    def to(self, *args: Any, **kwargs: Any) -> LSTMBelief:
        """Move or cast the estimate and the memory (:meth:`torch.Tensor.to`'s arguments)."""
        h, c = self.memory
        moved = (h.to(*args, **kwargs), c.to(*args, **kwargs))
        return LSTMBelief(self.states.to(*args, **kwargs), moved)

    def __repr__(self) -> str:
        b, h = self.memory[0].shape
        return f"LSTMBelief(B={b}, H={h}, dtype={self.states.dtype}, device={self.states.device})"


_NO_OBSERVATION_MODEL = (
    "lstm-net scores no poses: it has no observation model (train it with pose_mse or "
    "mixture_nll, not obs_nce; it localizes through its filter, not online)"
)


def _scores_no_poses(states: Tensor, observation: Any) -> Tensor:
    raise ConfigError(_NO_OBSERVATION_MODEL)


class LSTMNetFilter(ParticleFilter):
    """The LSTM net behind the filter interface: ``run``, ``run_truncated`` and ``step`` of
    :class:`~pfnets.filtering.ParticleFilter`, each step the net's (see the module).

    A step's belief is an :class:`LSTMBelief`; a plain belief of K particles (the task's
    initial belief) is first turned into one (:meth:`LSTMNet.initial_belief`), so ``run``
    starts from particles as every method does and continues from an LSTMBelief
    (``beliefs[-1]``, a segment's ``final``). ``transition`` is the noise-free motion;
    there is no observation model (``observation`` raises) and nothing is resampled.
    """

    def __init__(self, net: LSTMNet, prepared: PreparedMap, transition: SeededTransition) -> None:
        super().__init__(transition, _scores_no_poses, resampler=None, angular=net.angular)
        self.net = net
        self.prepared = prepared

    def _step(
        self,
        belief: Belief,
        control: Any,
        observation: Any,
        t: int,
        generator: torch.Generator | None,
    ) -> StepRecord:
        state = belief if isinstance(belief, LSTMBelief) else self.net.initial_belief(belief)
        if control is not None:
            state = LSTMBelief(self.predict(state, control).states, state.memory)
        if observation is not None:
            state = self.net.correct(self.prepared, state, control, observation)
        return StepRecord(t, state, state, self._mask(state, False), state.estimate)


@register_model
class LSTMNet(LocalizationModel):
    """The LSTM network baseline, kind ``lstm-net`` (see the module).

    Layers: ``observation`` (:class:`LSTMNetEncoder`: ``map_branch``,
    ``observation_branch``, ``joint1``, ``front_end``), ``initial`` (the particles'
    spread -> the LSTM's initial state), ``lstm`` (an ``nn.LSTMCell``), ``correction``
    (hidden state -> relative correction, zero at first).
    """

    kind = "lstm-net"
    kind_version = 1
    title = "LSTM network"
    config_class = LSTMNetConfig
    config: LSTMNetConfig

    def __init__(self, config: LSTMNetConfig | None = None) -> None:
        super().__init__()
        self.config = config = config or LSTMNetConfig()
        hidden = config.hidden_size
        self.observation = LSTMNetEncoder(config)
        self.initial = nn.Linear(3, 2 * hidden)
        self.lstm = nn.LSTMCell(JOINED_FEATURES + CONTROL_FEATURES, hidden)
        self.correction = nn.Linear(hidden, 3)
        nn.init.zeros_(self.correction.weight)
        nn.init.zeros_(self.correction.bias)

    @property
    def sensors(self) -> tuple[str, ...]:
        """The dataset sensors of ``config.sensor`` (``rgbd``: rgb and depth)."""
        return self.config.branches.dataset_sensors

    @property
    def map_channels(self) -> tuple[str, ...]:
        """The dataset map channels of ``config.map_mode``."""
        return self.config.branches.dataset_map_channels

    # ------------------------------------------------------------------- its filter
    def transition_model(
        self, settings: FilterSettings, generator: torch.Generator | None = None
    ) -> SeededTransition:
        """Dead reckoning: the paper's motion without noise, whatever the task asks."""
        device = self.correction.weight.device
        return PFNetTransition().to(device).seeded(generator)

    def observation_model(self, maps: MapBatch) -> Any:
        """None to give: the LSTM net scores no poses (a ConfigError says so)."""
        raise ConfigError(_NO_OBSERVATION_MODEL)

    def particle_filter(
        self,
        maps: MapBatch,
        settings: FilterSettings = FilterSettings(),  # noqa: B008 (immutable)
        generator: torch.Generator | None = None,
    ) -> LSTMNetFilter:
        """The net on ``maps`` (prepared once) behind the filter interface
        (:class:`LSTMNetFilter`); ``settings``' noise and resampling do not apply."""
        prepared = self.observation.prepare_map(maps)
        return LSTMNetFilter(self, prepared, self.transition_model(settings, generator))

    def initial_belief(self, belief: Belief) -> LSTMBelief:
        """The net's belief from particles (B, K, 3): the estimate at their weighted mean
        (circular in the heading), the LSTM's state from their spread (the standard
        deviations of x, y and the heading, wrapped about its mean) by ``initial``."""
        estimate = belief.mean(self.angular)
        variance = belief.covariance(self.angular).diagonal(dim1=-2, dim2=-1)
        spread = variance.clamp_min(1e-12).sqrt().to(self.initial.weight.dtype)
        h, c = self.initial(spread).chunk(2, -1)
        return LSTMBelief(estimate[:, None], (torch.tanh(h), c))

    def correct(
        self,
        prepared: PreparedMap,
        belief: LSTMBelief,
        control: Tensor | None,
        observation: Tensor | Mapping[str, Tensor],
    ) -> LSTMBelief:
        """One LSTM step on the moved estimate: features of the map there and of the
        reading, with the odometry ``control`` (B, 3) (None: no motion), update (h, c);
        the correction (dx, dy in the estimate's frame, dtheta) composed onto it."""
        estimate = belief.estimate
        features = self.observation(prepared, estimate, observation)
        if control is None:
            motion = features.new_zeros(features.shape[0], CONTROL_FEATURES)
        else:
            check_shape("control (odometry)", control, (estimate.shape[0], 3), "(B, 3)")
            motion = control.to(features.dtype)
        h, c = self.lstm(torch.cat([features, motion], 1), belief.memory)
        correction = self.correction(h).to(estimate.dtype)
        return LSTMBelief(compose(estimate, correction)[:, None], (h, c))

    def segment_observations(self, observations: dict[str, Tensor]) -> dict[str, Tensor]:
        """The readings (B, S, ...) with their observation features (B, S, 16, 14, 14)
        added under ``OBSERVATION_FEATURES``: the observation branch once on the segment's
        B * S frames with the current weights (as PF-net's), not once per step."""
        features = self.observation.sequence_features(observations)
        return {**observations, OBSERVATION_FEATURES: features}

    def regularized_parameters(self) -> list[Tensor]:
        """The convolution, joint-layer, LSTM and linear kernels (the paper's L2)."""
        lstm = [self.lstm.weight_ih, self.lstm.weight_hh]
        return [*self.observation.kernels(), *lstm, self.initial.weight, self.correction.weight]
