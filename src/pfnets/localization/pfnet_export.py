"""PF-net's observation models as exportable modules: weights as buffers, code from the core.

:class:`FaithfulExport` and :class:`FastExport` hold a float32 copy of a model's
weights and compute with :mod:`~pfnets.localization.pfnet_core` only, so that
``torch.jit.script`` compiles them whole (TorchScript) and ``torch.onnx.export``
traces their ``log_likelihood`` (ONNX); :mod:`pfnets.export` writes and checks the
files. Their interface (``docs/export.md``)::

    features, frame = m.map_features(map, map_size, map_resolution, map_origin)  # once per map
    log_lik = m.log_likelihood(features, frame, states, observation)              # every step
    log_lik = m(map, map_size, map_resolution, map_origin, states, observation)   # both at once

- faithful: ``features`` is the prepared map (B, C, H, W) (walls +1, free -1,
  outside 0, box-filtered to the 16 cm cell), ``frame`` (B, 3) its (origin x m,
  origin y m, resolution m/pixel); each step cuts every particle's local map;
- fast: ``features`` is the feature volume (B, 8, bins + 1, P, P), ``frame`` the
  lattices' (centre x m, centre y m, cell m); each step only samples it.

The convolutional branches are traced for TorchScript (their inner sizes are
fixed by the architecture; a trace keeps the batch and the lattice side dynamic)
and kept as modules for ONNX. Input checks are one-line pfnets errors (a
``torch.jit.Error`` once scripted). Shapes: B batch, K particles, C map channels.
"""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING

import torch
from torch import Tensor, nn

from pfnets.errors import ConfigError, InputTypeError, ShapeError
from pfnets.localization import pfnet_core as core
from pfnets.localization.layers import as_channels_last
from pfnets.localization.observations import IMAGE_SIZE
from pfnets.localization.pfnet import PFNetObservation
from pfnets.localization.pfnet_base import PFNetObservationBase
from pfnets.localization.pfnet_fast import FastPFNetObservation

__all__ = ["ExportModule", "FaithfulExport", "FastExport", "export_module", "SENSOR_UNITS"]

#: What an observation image holds, per sensor (the exports' input checks and metadata).
SENSOR_UNITS = {"rgb": "rgb 0..255", "depth": "depth m", "rgbd": "rgb 0..255 + depth m"}


# ------------------------------------------------------------ input checks (scripted)
def _check_shape(name: str, tensor: Tensor, expected: list[int], what: str) -> None:
    """Raise ShapeError unless ``tensor`` has ``expected`` shape (-1 matches any size)."""
    ok = tensor.dim() == len(expected)
    if ok:
        for i in range(len(expected)):
            if expected[i] >= 0 and expected[i] != tensor.shape[i]:
                ok = False
    if not ok:
        want = "(" + ", ".join(["*" if e < 0 else str(e) for e in expected]) + ")"
        got = "(" + ", ".join([str(s) for s in tensor.shape]) + ")"
        raise ShapeError("expected " + name + " of shape " + what + " = " + want + ", got " + got)


def _check_maps(map: Tensor, size: Tensor, res: Tensor, origin: Tensor, channels: int) -> None:
    """The checks of ``MapBatch`` and ``prepare_map``, as one-line errors."""
    _check_shape("map ({0, 1})", map, [-1, channels, -1, -1], "(B, C, H, W)")
    batch, height, width = map.shape[0], map.shape[2], map.shape[3]
    if not map.is_floating_point():
        raise InputTypeError("expected a floating-point map in {0, 1}, got an integer tensor")
    _check_shape("map_size (H, W pixels)", size, [batch, 2], "(B, 2)")
    if size.is_floating_point():
        raise InputTypeError("expected an integer map_size (B, 2) in pixels, got a float tensor")
    _check_shape("map_resolution (m/pixel)", res, [batch], "(B,)")
    _check_shape("map_origin (x, y m)", origin, [batch, 2], "(B, 2)")
    if bool(((size[:, 0] > height) | (size[:, 1] > width) | (size < 1).any(1)).any()):
        raise ConfigError(
            "map_size must be within 1..(H, W) = (" + str(height) + ", " + str(width) + ")"
        )
    if not bool((res > 0).all()):
        raise ConfigError("map_resolution must be > 0 m/pixel")


# ------------------------------------------------------------------------ the modules
class _Branch(nn.Module):
    """A branch in the memory format the eager model runs it in."""

    def __init__(self, branch: nn.Module, channels_last: bool) -> None:
        super().__init__()
        self.branch = branch
        self.channels_last = channels_last

    def forward(self, x: Tensor) -> Tensor:
        return self.branch(as_channels_last(x) if self.channels_last else x)


def _branch(branch: nn.Module, channels_last: bool, example: Tensor, trace: bool) -> nn.Module:
    """The branch wrapped in its memory format, traced for TorchScript (its one Python
    branch, ``as_channels_last`` on one channel, depends only on the fixed channel count)."""
    module = _Branch(branch, channels_last)
    if not trace:
        return module
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # torch.jit's deprecation and tracer notes
        return torch.jit.trace(module, example, check_trace=False)


class ExportModule(nn.Module):
    """What both variants' export modules share: the observation encoding and branch,
    the dense output, the metadata and the input checks. ``trace``: trace the
    branches (TorchScript); else keep them as modules (ONNX traces the whole)."""

    if TYPE_CHECKING:
        # For type checkers only: TorchScript reads a module's class annotations (and
        # rejects postponed ones such as these).
        dense_weight: Tensor  # buffers (register_buffer)
        dense_bias: Tensor

        # Each variant defines these two (the interface of the module docstring).
        def map_features(
            self, map: Tensor, map_size: Tensor, map_resolution: Tensor, map_origin: Tensor
        ) -> tuple[Tensor, Tensor]: ...

        def log_likelihood(
            self, features: Tensor, frame: Tensor, states: Tensor, observation: Tensor
        ) -> Tensor: ...

    def __init__(self, obs: PFNetObservationBase, metadata: str, trace: bool) -> None:
        super().__init__()
        config = obs.config
        self.metadata_json = metadata
        self.map_channels = config.map_channel_count
        self.sensor = config.sensor
        self.channels = config.observation_channels
        self.depth_scale = 2.0 / config.depth_max
        self.units = SENSOR_UNITS[config.sensor]
        # TorchScript reads no module-level numbers: the constants become attributes.
        self.image_size, self.cell = IMAGE_SIZE, core.LOCAL_MAP_CELL
        self.lattice_chunk, self.map_feature_channels = (
            core.LATTICE_CHUNK,
            core.MAP_FEATURE_CHANNELS,
        )
        example = torch.zeros(2, self.channels, IMAGE_SIZE, IMAGE_SIZE)
        self.observation_branch = _branch(
            obs.observation_branch, config.channels_last, example, trace
        )
        self.register_buffer("dense_weight", obs.dense.weight.detach().clone())
        self.register_buffer("dense_bias", obs.dense.bias.detach().clone())

    @torch.jit.export
    def metadata(self) -> str:
        """The export's metadata JSON (kind, sensor, input shapes and units)."""
        return self.metadata_json

    def observation_features(self, observation: Tensor, batch: int) -> Tensor:
        """(B, C, 56, 56) in the sensor's units -> (B, 16, 14, 14): the encoding of
        ``encode_observation`` for image sensors, then the observation branch."""
        size = [batch, self.channels, self.image_size, self.image_size]
        _check_shape("observation (" + self.units + ")", observation, size, "(B, C, H, W)")
        x = observation.to(torch.float32)
        if self.sensor == "rgb":
            x = x / 127.5 - 1.0
        elif self.sensor == "depth":
            x = x * self.depth_scale - 1.0
        else:
            x = torch.cat([x[:, :3] / 127.5 - 1.0, x[:, 3:] * self.depth_scale - 1.0], 1)
        return self.observation_branch(x)

    def prepared(
        self, map: Tensor, map_size: Tensor, map_resolution: Tensor, map_origin: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        """The maps checked, then :func:`~.pfnet_core.prepare_map`: the prepared map
        (B, C, H, W) float32 with the resolution (B,) and origin (B, 2) in its dtype."""
        _check_maps(map, map_size, map_resolution, map_origin, self.map_channels)
        size = map_size.to(map.device)
        prepared = core.prepare_map(map.to(torch.float32), size, map_resolution, self.cell)
        res = map_resolution.to(prepared.device, prepared.dtype)
        return prepared, res, map_origin.to(prepared.device, prepared.dtype)

    def check_step(self, frame: Tensor, states: Tensor, batch: int) -> Tensor:
        """Checked ``states`` (B, K, 3) as float32 (``frame`` (B, 3) checked too)."""
        _check_shape("frame (from map_features)", frame, [batch, 3], "(B, 3)")
        _check_shape("states (x m, y m, theta rad)", states, [batch, -1, 3], "(B, K, 3)")
        if states.shape[1] < 1:
            raise ShapeError("expected at least one particle in states (B, K, 3), got K = 0")
        return states.to(frame.device, torch.float32)

    def forward(
        self, map: Tensor, size: Tensor, res: Tensor, origin: Tensor, states: Tensor, obs: Tensor
    ) -> Tensor:
        """The variant's ``map_features`` then ``log_likelihood``: (B, K)."""
        features, frame = self.map_features(map, size, res, origin)
        return self.log_likelihood(features, frame, states, obs)


class FaithfulExport(ExportModule):
    """The faithful observation model: prepared map, per-particle local maps and branch."""

    if TYPE_CHECKING:  # buffers, for type checkers only (see ExportModule)
        map_weight: Tensor
        obs_weight: Tensor
        joint_bias: Tensor

    def __init__(self, obs: PFNetObservation, metadata: str, trace: bool) -> None:
        super().__init__(obs, metadata, trace)
        config = obs.config
        # Particles per block of the map branch (cache blocking, as the eager model);
        # 0: one block (ONNX, whose graph cannot loop over a dynamic count).
        self.chunk = (config.chunk_size or 1 << 30) if trace else 0
        example = torch.zeros(3, config.map_channel_count, core.LOCAL_MAP_SIZE, core.LOCAL_MAP_SIZE)
        self.map_branch = _branch(obs.map_branch, config.channels_last, example, trace)
        half = slice(
            core.MAP_FEATURE_CHANNELS, core.MAP_FEATURE_CHANNELS + core.OBS_FEATURE_CHANNELS
        )
        map_weight, bias = obs.joint_weights(slice(0, core.MAP_FEATURE_CHANNELS))
        self.register_buffer("map_weight", map_weight.detach().clone())  # (144, 200, 16)
        self.register_buffer("obs_weight", obs.joint_weights(half)[0].detach().clone())
        self.register_buffer("joint_bias", bias.detach().clone())  # (144, 16)

    @torch.jit.export
    def map_features(
        self, map: Tensor, map_size: Tensor, map_resolution: Tensor, map_origin: Tensor
    ) -> tuple[Tensor, Tensor]:
        """Once per map: the prepared map (B, C, H, W) and its frame (B, 3)."""
        prepared, res, origin = self.prepared(map, map_size, map_resolution, map_origin)
        return prepared, torch.cat([origin, res[:, None]], 1)

    @torch.jit.export
    def log_likelihood(
        self, features: Tensor, frame: Tensor, states: Tensor, observation: Tensor
    ) -> Tensor:
        """Every step: log-likelihoods (B, K) of ``observation`` for ``states`` (B, K, 3)."""
        what = "features (the prepared map, from map_features)"
        _check_shape(what, features, [-1, self.map_channels, -1, -1], "(B, C, H, W)")
        batch = features.shape[0]
        states = self.check_step(frame, states, batch)
        obs = self.observation_features(observation, batch)
        particles = states.shape[1]
        stacked = core.sample_local_maps(features, frame[:, 2], frame[:, :2], states)
        local = core.particle_major(stacked, particles, False)  # (B*K, C, 28, 28)
        obs_half = core.observation_half(obs, self.obs_weight, self.joint_bias)  # (144, B, 16)
        element = torch.div(
            torch.arange(local.shape[0], device=states.device), particles, rounding_mode="floor"
        )
        if self.chunk <= 0:
            rows = obs_half.index_select(1, element)
            out = core.head(
                self.map_branch(local), rows, self.map_weight, self.dense_weight, self.dense_bias
            )
            return out.view(batch, particles)
        parts: list[Tensor] = []
        for start in range(0, local.shape[0], self.chunk):
            rows = obs_half.index_select(1, element[start : start + self.chunk])
            branch = self.map_branch(local[start : start + self.chunk])
            parts.append(
                core.head(branch, rows, self.map_weight, self.dense_weight, self.dense_bias)
            )
        return torch.cat(parts).view(batch, particles)


class FastExport(ExportModule):
    """The fast observation model: feature volume once per map, windows per particle."""

    if TYPE_CHECKING:  # buffers, for type checkers only (see ExportModule)
        joint_weight: Tensor
        joint_bias: Tensor

    def __init__(self, obs: FastPFNetObservation, metadata: str, trace: bool) -> None:
        super().__init__(obs, metadata, trace)
        self.bins = obs.config.orientation_bins
        # Traced on a 48-cell lattice; the trace keeps its side dynamic (tested).
        example = torch.zeros(2, obs.config.map_channel_count, 48, 48)
        self.map_branch = _branch(obs.map_branch, False, example, trace)
        self.register_buffer("joint_weight", obs.joint1.weight.detach().clone())
        self.register_buffer("joint_bias", obs.joint1.bias.detach().clone())

    @torch.jit.export
    def map_features(
        self, map: Tensor, map_size: Tensor, map_resolution: Tensor, map_origin: Tensor
    ) -> tuple[Tensor, Tensor]:
        """Once per map: the feature volume (B, 8, bins + 1, P, P) and its frame (B, 3)."""
        prepared, res, origin = self.prepared(map, map_size, map_resolution, map_origin)
        cell = self.cell
        centre, side = core.lattice_geometry(res, origin, map_size.to(prepared.device), cell)
        lattices = core.rotated_lattices(prepared, res, origin, centre, side, self.bins, cell)
        parts: list[Tensor] = []
        for start in range(0, lattices.shape[0], self.lattice_chunk):
            parts.append(self.map_branch(lattices[start : start + self.lattice_chunk]))
        volume = core.stack_volume(torch.cat(parts), self.bins)
        return volume, torch.cat([centre, torch.full_like(centre[:, :1], cell)], 1)

    @torch.jit.export
    def log_likelihood(
        self, features: Tensor, frame: Tensor, states: Tensor, observation: Tensor
    ) -> Tensor:
        """Every step: log-likelihoods (B, K) of ``observation`` for ``states`` (B, K, 3)."""
        what = "features (the feature volume, from map_features)"
        expected = [-1, self.map_feature_channels, self.bins + 1, -1, -1]
        _check_shape(what, features, expected, "(B, 8, bins + 1, P, P)")
        batch = features.shape[0]
        states = self.check_step(frame, states, batch)
        obs = self.observation_features(observation, batch)
        windows = core.sample_windows(features, frame[:, :2], states, self.bins)
        map_weight, obs_half = core.pointwise_halves(self.joint_weight, self.joint_bias, obs)
        out = core.pointwise_head(windows, obs_half, map_weight, self.dense_weight, self.dense_bias)
        return out.view(batch, states.shape[1])


def export_module(
    obs: PFNetObservation | FastPFNetObservation, metadata: str, trace: bool
) -> ExportModule:
    """The export module of ``obs`` (a float32 eval copy, see ``pfnets.export``), in eval
    mode; ``trace``: trace its branches (for TorchScript)."""
    with torch.no_grad():
        if isinstance(obs, FastPFNetObservation):
            return FastExport(obs, metadata, trace).eval()
        return FaithfulExport(obs, metadata, trace).eval()
