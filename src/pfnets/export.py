"""Export a trained PF-net's observation model to TorchScript, for a robot without pfnets.

What a robot's particle filter needs from PF-net is its observation model: the
log-likelihood ``log f(o | s; M)`` of one observation image o for each of K
particle poses s on a map M. :func:`export_observation_model` writes it as one
self-contained TorchScript file (weights, map preparation, local maps or feature
volume sampling, both branches and the joint layers), loadable by
``torch.jit.load`` in Python or ``torch::jit::load`` in C++ (libtorch), with
neither pfnets nor numba installed. Both variants share one interface
(``docs/export.md``)::

    features, frame = m.map_features(map, map_size, map_resolution, map_origin)  # once per map
    log_lik = m.log_likelihood(features, frame, states, observation)              # every step
    log_lik = m(map, map_size, map_resolution, map_origin, states, observation)   # both at once

- faithful (``map_features="local"``): ``features`` is the prepared map (B, C, H, W)
  (scaled to walls +1 / free -1 / outside 0, box-filtered to the 16 cm cell); each
  step cuts every particle's 28 x 28 local map from it and runs the map branch;
- fast (``map_features="global"``): ``features`` is the feature volume
  (B, 8, bins + 1, P, P) of the map branch run once per map and heading bin; each
  step only samples it.

``frame`` (B, 3) float32 tells ``log_likelihood`` where ``features`` lie in the
world: (origin x m, origin y m, resolution m/pixel) for the faithful variant,
(lattice centre x m, centre y m, lattice cell m) for the fast one. A caller passes
it back unchanged.

How it is built: the two convolutional branches are traced (their inner image
sizes are fixed by the architecture, and a trace keeps the batch size and the fast
branch's lattice side dynamic: checked in ``tests/test_export.py``); everything
with a shape or value that depends on the inputs (the number of particles, the
map's size and resolution, the lattice side, the chunk loop) is scripted, so no
shape of the example inputs is baked in. It always runs the pure torch path (the
numba kernel of :mod:`~pfnets.localization.fast_kernels` is a CPU inference
shortcut, not something TorchScript can hold) in float32 (``bf16`` is ignored).
:func:`check_export` measures the file against the eager model.

Shapes: B batch, K particles, C map channels. Units: metres, radians; map
pixels in {0, 1}; images in the sensor's units (rgb 0..255, depth metres).
"""

from __future__ import annotations

import contextlib
import copy
import importlib.util
import json
import math
import warnings
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

import pfnets
from pfnets.atomic import atomic_path, atomic_write_text
from pfnets.errors import ModelFileError, PfnetsError
from pfnets.localization.layers import as_channels_last
from pfnets.localization.local_maps import LOCAL_MAP_CELL, LOCAL_MAP_SIZE, box_filter_taps
from pfnets.localization.map_features import _RING, RECEPTIVE_MARGIN, sample_windows
from pfnets.localization.model import LocalizationModel, MapBatch
from pfnets.localization.observations import IMAGE_SIZE
from pfnets.localization.pfnet import PFNet, PFNetObservation
from pfnets.world.maps import MapConfig

__all__ = [
    "EXPORT_FORMAT",
    "EXPORT_VERSION",
    "METADATA_FILE",
    "EXPORT_SENSORS",
    "export_observation_model",
    "load_metadata",
    "check_export",
    "example_maps",
    "example_inputs",
    "eager_log_likelihood",
    "export_main",
]

EXPORT_FORMAT = "pfnets.export.observation"
EXPORT_VERSION = 1
#: Name of the metadata JSON inside the TorchScript archive (``_extra_files``); the
#: same JSON is written beside the file as ``<file>.json`` and returned by the
#: module's ``metadata()`` method.
METADATA_FILE = "pfnets_export.json"
#: Sensors whose encoding the exported model holds. LIDAR models are not exported:
#: their scan rasterization (:func:`~pfnets.localization.observations.lidar_image`)
#: is not TorchScript.
EXPORT_SENSORS = ("rgb", "depth", "rgbd")

# (TorchScript cannot read module-level ints: the modules keep these as attributes.)
_FEATURES = 14  # side of the map and observation feature windows
_JOINT = 12  # side of the faithful joint layers' output (14 - 3 + 1)
_FAST_CHUNK = 8  # lattices per call of the fast map branch (as feature_volume's default)


# --------------------------------------------------------------------- scripted helpers
# Module-level functions called from the exported modules' methods: torch.jit.script
# compiles them with the methods, so they must stay TorchScript (plain tensor code,
# typed arguments, no dataclasses).


def _shape_text(tensor: Tensor) -> str:
    return "(" + ", ".join([str(s) for s in tensor.shape]) + ")"


def _check_shape(name: str, tensor: Tensor, expected: list[int], what: str) -> None:
    """Raise ValueError unless ``tensor`` has ``expected`` shape (-1 matches any size)."""
    ok = tensor.dim() == len(expected)
    if ok:
        for i in range(len(expected)):
            if expected[i] >= 0 and expected[i] != tensor.shape[i]:
                ok = False
    if not ok:
        want = "(" + ", ".join(["*" if e < 0 else str(e) for e in expected]) + ")"
        raise ValueError(
            "expected " + name + " of shape " + what + " = " + want + ", got "
            + _shape_text(tensor)
        )  # fmt: skip


def _check_maps(
    map: Tensor, map_size: Tensor, map_resolution: Tensor, map_origin: Tensor, channels: int
) -> None:
    """The checks of ``MapBatch`` and ``prepare_map``, as one-line errors."""
    _check_shape("map ({0, 1})", map, [-1, channels, -1, -1], "(B, C, H, W)")
    batch, height, width = map.shape[0], map.shape[2], map.shape[3]
    if not map.is_floating_point():
        raise ValueError("expected a floating-point map in {0, 1}, got an integer tensor")
    _check_shape("map_size (H, W pixels)", map_size, [batch, 2], "(B, 2)")
    if map_size.is_floating_point():
        raise ValueError("expected an integer map_size (B, 2) in pixels, got a float tensor")
    _check_shape("map_resolution (m/pixel)", map_resolution, [batch], "(B,)")
    _check_shape("map_origin (x, y m)", map_origin, [batch, 2], "(B, 2)")
    if bool(((map_size[:, 0] > height) | (map_size[:, 1] > width) | (map_size < 1).any(1)).any()):
        sizes: list[list[int]] = map_size.tolist()
        raise ValueError(
            "map_size must be within 1..(H, W) = (" + str(height) + ", " + str(width)
            + ") of the map tensor, got " + str(sizes)
        )  # fmt: skip
    if not bool((map_resolution > 0).all()):
        resolutions: list[float] = map_resolution.double().tolist()
        raise ValueError("map_resolution must be > 0 m/pixel, got " + str(resolutions))


def _check_states(states: Tensor, batch: int) -> None:
    _check_shape("states (x m, y m, theta rad)", states, [batch, -1, 3], "(B, K, 3)")
    if states.shape[1] < 1:
        raise ValueError("expected at least one particle in states (B, K, 3), got K = 0")


def _check_frame(frame: Tensor, batch: int) -> None:
    _check_shape("frame (from map_features)", frame, [batch, 3], "(B, 3)")


def _prepare_map(map: Tensor, map_size: Tensor, map_resolution: Tensor, cell: float) -> Tensor:
    """``prepare_map`` in TorchScript: (B, C, H, W) {0, 1} -> +1 / -1 / 0, box-filtered.

    The box is ``cell / resolution`` pixels wide for each element (its taps come from
    :func:`~pfnets.localization.local_maps.box_filter_taps`, compiled with this).
    """
    map = map.to(torch.float32)
    batch, channels, height, width = map.shape[0], map.shape[1], map.shape[2], map.shape[3]
    rows = torch.arange(height, device=map.device)
    cols = torch.arange(width, device=map.device)
    size = map_size.to(map.device)
    valid = (rows[None, :, None] < size[:, 0, None, None]) & (
        cols[None, None, :] < size[:, 1, None, None]
    )
    mask = valid[:, None].to(map.dtype)
    scaled = (2.0 * map - 1.0) * mask
    resolution = map_resolution.to(map.device, map.dtype)
    taps = box_filter_taps(cell / resolution.to(torch.float64)).to(map.dtype)  # (B, T)
    if taps.shape[1] > 1:
        groups = batch * channels
        weight = taps.repeat_interleave(channels, 0)[:, None, None, :]  # (B*C, 1, 1, T)
        pad = taps.shape[1] // 2
        planes = scaled.reshape(1, groups, height, width)
        planes = F.conv2d(planes, weight, None, [1, 1], [0, pad], [1, 1], groups)
        planes = F.conv2d(planes, weight.transpose(2, 3), None, [1, 1], [pad, 0], [1, 1], groups)
        # Masked again: the filter bleeds the map into the padding.
        scaled = planes.reshape(batch, channels, height, width) * mask
    return scaled.contiguous()


def _patches(x: Tensor, kernel: int) -> Tensor:
    """im2col as ``LocallyConnected2d.patches``: (N, C, H, W) -> (P, N, C * kernel^2)."""
    n, c = x.shape[0], x.shape[1]
    cols = x.unfold(2, kernel, 1).unfold(3, kernel, 1)
    return cols.permute(2, 3, 0, 1, 4, 5).reshape(-1, n, c * kernel * kernel)


def _column(states: Tensor, i: int) -> Tensor:
    """State component ``i`` of (B, K, 3) as (B, K, 1, 1), to broadcast over a window."""
    return states[:, :, i].reshape(states.shape[0], states.shape[1], 1, 1)


# ------------------------------------------------------------------------ the modules
class _Branch(nn.Module):
    """A branch in the memory format the eager model runs it in (traced, then frozen in)."""

    def __init__(self, branch: nn.Module, channels_last: bool) -> None:
        super().__init__()
        self.branch = branch
        self.channels_last = channels_last

    def forward(self, x: Tensor) -> Tensor:
        if self.channels_last:
            x = as_channels_last(x)
        return self.branch(x)


@contextlib.contextmanager
def _jit_quietly() -> Iterator[None]:
    """Silence torch.jit's deprecation warnings (torch >= 2.13 points to torch.export).

    TorchScript is still what libtorch loads with ``torch::jit::load`` and no compiler,
    and this model's shapes depend on input values (the lattice side on the map's
    extent), which torch.export does not trace: the warning is known, not news.
    """
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", r".*torch\.jit", DeprecationWarning)
        yield


def _trace(branch: nn.Module, example: Tensor) -> torch.jit.ScriptModule:
    """``torch.jit.trace`` of a branch; its one Python branch (``as_channels_last`` on a
    1-channel input) depends only on the channel count, which the model fixes."""
    with _jit_quietly(), warnings.catch_warnings():
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        return torch.jit.trace(branch, example, check_trace=False)


class _Observations(nn.Module):
    """One observation in the sensor's units -> observation features (B, 16, 14, 14).

    The encoding of :func:`~pfnets.localization.observations.encode_observation` for
    image sensors (rgb ``x / 127.5 - 1``, depth ``2 d / depth_max - 1``, rgbd both),
    then the traced observation branch.
    """

    def __init__(self, obs: PFNetObservation) -> None:
        super().__init__()
        config = obs.config
        self.sensor = config.sensor
        self.channels = config.observation_channels
        self.depth_scale = 2.0 / config.depth_max
        self.size = IMAGE_SIZE
        example = torch.zeros(2, self.channels, IMAGE_SIZE, IMAGE_SIZE)
        self.branch = _trace(_Branch(obs.observation_branch, config.channels_last), example)

    def forward(self, observation: Tensor, batch: int) -> Tensor:
        units = "rgb 0..255"
        if self.sensor == "depth":
            units = "depth m"
        elif self.sensor == "rgbd":
            units = "rgb 0..255 + depth m"
        _check_shape(
            "observation (" + units + ")",
            observation,
            [batch, self.channels, self.size, self.size],
            "(B, C, H, W)",
        )
        x = observation.to(torch.float32)
        if self.sensor == "rgb":
            x = x / 127.5 - 1.0
        elif self.sensor == "depth":
            x = x * self.depth_scale - 1.0
        else:
            x = torch.cat([x[:, :3] / 127.5 - 1.0, x[:, 3:] * self.depth_scale - 1.0], 1)
        return self.branch(x)


class _FaithfulExport(nn.Module):
    """The faithful PF-net's observation model (local map branch), for TorchScript."""

    def __init__(self, obs: PFNetObservation, metadata: str) -> None:
        super().__init__()
        config = obs.config
        self.metadata_json = metadata
        self.map_channels = config.map_channels
        self.cell = LOCAL_MAP_CELL
        self.size = LOCAL_MAP_SIZE
        self.joint_side = _JOINT
        # Particles per block of the map branch: cache blocking, as the eager model.
        self.chunk = config.chunk_size or 1 << 30
        self.observations = _Observations(obs)
        example = torch.zeros(3, config.map_channels, LOCAL_MAP_SIZE, LOCAL_MAP_SIZE)
        self.map_branch = _trace(_Branch(obs.map_branch, config.channels_last), example)
        # Both joint layers as one 5x5 layer on the padded input, split by input
        # channels (map 0..7, observation 8..23), as the eager joint() computes them.
        map_weight, bias = obs._joint_weights(slice(0, 8))
        obs_weight, _ = obs._joint_weights(slice(8, 24))
        self.register_buffer("map_weight", map_weight.detach().clone())  # (144, 200, 16)
        self.register_buffer("obs_weight", obs_weight.detach().clone())  # (144, 400, 16)
        self.register_buffer("joint_bias", bias.detach().clone())  # (144, 16)
        self.register_buffer("dense_weight", obs.dense.weight.detach().clone())  # (1, 400)
        self.register_buffer("dense_bias", obs.dense.bias.detach().clone())  # (1,)

    @torch.jit.export
    def metadata(self) -> str:
        """The export's metadata JSON (kind, sensor, input shapes and units)."""
        return self.metadata_json

    @torch.jit.export
    def map_features(
        self, map: Tensor, map_size: Tensor, map_resolution: Tensor, map_origin: Tensor
    ) -> tuple[Tensor, Tensor]:
        """Once per map: the prepared map (B, C, H, W) and its frame (B, 3) =
        (origin x m, origin y m, resolution m/pixel)."""
        _check_maps(map, map_size, map_resolution, map_origin, self.map_channels)
        prepared = _prepare_map(map, map_size, map_resolution, self.cell)
        dtype, device = prepared.dtype, prepared.device
        frame = torch.cat(
            [map_origin.to(device, dtype), map_resolution.to(device, dtype)[:, None]], 1
        )
        return prepared, frame

    def _local_maps(self, prepared: Tensor, frame: Tensor, states: Tensor) -> Tensor:
        """Every particle's 28 x 28 local map, (B*K, C, 28, 28), one grid_sample
        (the spatial transformer of :mod:`~pfnets.localization.local_maps`)."""
        batch, particles = states.shape[0], states.shape[1]
        channels, height, width = prepared.shape[1], prepared.shape[2], prepared.shape[3]
        size, cell = self.size, self.cell
        index = torch.arange(size, dtype=states.dtype, device=states.device)
        forward = ((size - 0.5) - index)[:, None] * cell  # distance ahead of row i
        left = ((size - 1) / 2 - index)[None, :] * cell  # distance left of column j
        x, y, theta = _column(states, 0), _column(states, 1), _column(states, 2)
        cos, sin = torch.cos(theta), torch.sin(theta)
        world_x = x + forward * cos - left * sin  # (B, K, 28, 28)
        world_y = y + forward * sin + left * cos
        scale = 2.0 / frame[:, 2].reshape(batch, 1, 1, 1)
        grid_x = (world_x - frame[:, 0].reshape(batch, 1, 1, 1)) * scale / width - 1.0
        grid_y = (world_y - frame[:, 1].reshape(batch, 1, 1, 1)) * scale / height - 1.0
        grid = torch.stack([grid_x, grid_y], -1).reshape(batch, particles * size, size, 2)
        out = F.grid_sample(prepared, grid, "bilinear", "zeros", False)  # (B, C, K*28, 28)
        out = out.reshape(batch, channels, particles, size, size).transpose(1, 2)
        return out.reshape(batch * particles, channels, size, size)

    def _head(self, map_features: Tensor, obs_rows: Tensor) -> Tensor:
        """Joint layers, max-pool 3/2 'valid', dense: (N, 8, 14, 14), (144, N, 16) -> (N,)."""
        n = map_features.shape[0]
        cols = _patches(F.pad(map_features, [1, 1, 1, 1]), 5)  # (144, N, 200)
        out = torch.bmm(cols, self.map_weight).add_(obs_rows).relu_()  # (144, N, 16)
        out = out.view(self.joint_side, self.joint_side, n, 16).permute(2, 3, 0, 1)
        pooled = F.max_pool2d(out, 3, 2)  # (N, 16, 5, 5)
        flat = pooled.permute(0, 2, 3, 1).reshape(n, -1)  # (h, w, c) order, as the dense
        return F.linear(flat, self.dense_weight, self.dense_bias).view(n)

    @torch.jit.export
    def log_likelihood(
        self, features: Tensor, frame: Tensor, states: Tensor, observation: Tensor
    ) -> Tensor:
        """Every step: log-likelihoods (B, K) of ``observation`` for ``states`` (B, K, 3)."""
        _check_shape(
            "features (the prepared map, from map_features)",
            features,
            [-1, self.map_channels, -1, -1],
            "(B, C, H, W)",
        )
        batch = features.shape[0]
        _check_frame(frame, batch)
        _check_states(states, batch)
        obs = self.observations(observation, batch)  # (B, 16, 14, 14)
        states = states.to(features.device, torch.float32)
        particles = states.shape[1]
        total = batch * particles
        local = self._local_maps(features, frame, states)
        # The joint layers' observation half, once per batch element (see pfnet.py).
        obs_cols = _patches(F.pad(obs, [1, 1, 1, 1]), 5)  # (144, B, 400)
        obs_half = torch.baddbmm(self.joint_bias[:, None, :], obs_cols, self.obs_weight)
        element = torch.div(
            torch.arange(total, device=states.device), particles, rounding_mode="floor"
        )
        out: list[Tensor] = []
        for start in range(0, total, self.chunk):
            stop = min(start + self.chunk, total)
            rows = obs_half.index_select(1, element[start:stop])
            out.append(self._head(self.map_branch(local[start:stop]), rows))
        return torch.cat(out).view(batch, particles)

    def forward(
        self,
        map: Tensor,
        map_size: Tensor,
        map_resolution: Tensor,
        map_origin: Tensor,
        states: Tensor,
        observation: Tensor,
    ) -> Tensor:
        """:meth:`map_features` then :meth:`log_likelihood`: (B, K)."""
        features, frame = self.map_features(map, map_size, map_resolution, map_origin)
        return self.log_likelihood(features, frame, states, observation)


class _FastExport(nn.Module):
    """The fast PF-net's observation model (global map features), for TorchScript."""

    def __init__(self, obs: PFNetObservation, metadata: str) -> None:
        super().__init__()
        config = obs.config
        self.metadata_json = metadata
        self.map_channels = config.map_channels
        self.cell = LOCAL_MAP_CELL
        self.bins = config.orientation_bins
        self.ring = _RING
        self.features = _FEATURES
        self.lattice_chunk = _FAST_CHUNK
        # Lattice half-side beyond the map's half-diagonal: as lattice_geometry.
        self.margin = (RECEPTIVE_MARGIN + 2 * _RING + 2) * LOCAL_MAP_CELL
        self.observations = _Observations(obs)
        # Traced on a 48-cell lattice; the trace keeps its side dynamic (tested).
        example = torch.zeros(2, config.map_channels, 48, 48)
        self.map_branch = _trace(obs.map_branch, example)
        theta = torch.arange(self.bins, dtype=torch.float64) * (2 * math.pi / self.bins)
        fwd = torch.stack([theta.cos(), theta.sin()], -1).float()
        left = torch.stack([-theta.sin(), theta.cos()], -1).float()
        self.register_buffer("bin_forward", fwd)  # (bins, 2) unit vectors of the bins
        self.register_buffer("bin_left", left)
        weight = obs.joint1.weight.detach().reshape(_FEATURES * _FEATURES, 24, 16)
        self.register_buffer("map_weight", weight[:, :8].clone())  # (196, 8, 16)
        self.register_buffer("obs_weight", weight[:, 8:].clone())  # (196, 16, 16)
        self.register_buffer("joint_bias", obs.joint1.bias.detach().clone())  # (196, 16)
        self.register_buffer("dense_weight", obs.dense.weight.detach().clone())  # (1, 576)
        self.register_buffer("dense_bias", obs.dense.bias.detach().clone())  # (1,)

    @torch.jit.export
    def metadata(self) -> str:
        """The export's metadata JSON (kind, sensor, input shapes and units)."""
        return self.metadata_json

    @torch.jit.export
    def map_features(
        self, map: Tensor, map_size: Tensor, map_resolution: Tensor, map_origin: Tensor
    ) -> tuple[Tensor, Tensor]:
        """Once per map: the feature volume (B, 8, bins + 1, P, P) and its frame (B, 3) =
        (lattice centre x m, centre y m, lattice cell m) (``feature_volume``)."""
        _check_maps(map, map_size, map_resolution, map_origin, self.map_channels)
        prepared = _prepare_map(map, map_size, map_resolution, self.cell)
        dtype, device = prepared.dtype, prepared.device
        batch, channels = prepared.shape[0], prepared.shape[1]
        height, width = prepared.shape[2], prepared.shape[3]
        res = map_resolution.to(device, dtype)
        origin = map_origin.to(device, dtype)
        cell, bins = self.cell, self.bins
        # The lattices' common centre and side S: the whole map plus the margin.
        extent = map_size.to(device).flip(-1).to(dtype) * res[:, None]  # (B, 2) m
        centre = origin + extent / 2
        half = float(torch.linalg.vector_norm(extent, 2.0, [-1]).max()) / 2 + self.margin
        side = 2 * int(math.ceil(half / cell))
        offs = (side / 2 - 0.5 - torch.arange(side, dtype=dtype, device=device)) * cell
        fwd, left = self.bin_forward.to(dtype), self.bin_left.to(dtype)
        pts = (
            centre[:, None, None, None, :]
            + offs[None, None, :, None, None] * fwd[None, :, None, None, :]
            + offs[None, None, None, :, None] * left[None, :, None, None, :]
        )  # (B, bins, S, S, 2) world (x, y) of every lattice cell
        size = torch.tensor([float(width), float(height)], dtype=dtype, device=device)
        grid = (pts - origin[:, None, None, None, :]) / res[:, None, None, None, None]
        grid = grid * (2.0 / size) - 1.0
        lattices = F.grid_sample(
            prepared, grid.reshape(batch, bins * side, side, 2), "bilinear", "zeros", False
        )  # (B, C, bins*S, S)
        lattices = lattices.reshape(batch, channels, bins, side, side).transpose(1, 2)
        lattices = lattices.reshape(batch * bins, channels, side, side)
        parts: list[Tensor] = []
        for start in range(0, batch * bins, self.lattice_chunk):
            parts.append(self.map_branch(lattices[start : start + self.lattice_chunk]))
        feats = torch.cat(parts)
        feats = feats.reshape(batch, bins, feats.shape[1], feats.shape[2], feats.shape[3])
        feats = feats.transpose(1, 2)  # (B, F, bins, P, P)
        # Slice ``bins`` repeats slice 0, so that heading interpolation wraps.
        volume = torch.cat([feats, feats[:, :, :1]], 2).contiguous()
        frame = torch.cat([centre, torch.full_like(centre[:, :1], cell)], 1)
        return volume, frame

    def _windows(self, volume: Tensor, frame: Tensor, states: Tensor) -> Tensor:
        """Every particle's 14 x 14 feature window, (B*K, 8, 14, 14): ``sample_windows``
        (bilinear in position, linear between the two nearest heading bins)."""
        batch, particles = states.shape[0], states.shape[1]
        nf, depth, pside = volume.shape[1], volume.shape[2], volume.shape[4]
        side = 2 * pside
        bins, cell, ring, nw = self.bins, self.cell, self.ring, self.features
        # World (x, y) of the window's anchors, relative to the lattices' centre.
        idx = torch.arange(nw, dtype=states.dtype, device=states.device)
        ahead = ((2 * nw - 0.5) - 2 * idx)[:, None] * cell
        aside = ((2 * nw - 1) / 2 - 2 * idx)[None, :] * cell
        x, y, theta = _column(states, 0), _column(states, 1), _column(states, 2)
        cos, sin = theta.cos(), theta.sin()
        pts = torch.stack([x + ahead * cos - aside * sin, y + ahead * sin + aside * cos], -1)
        pts = pts - frame[:, None, None, None, :2]  # (B, K, 14, 14, 2)
        z = torch.remainder(states[:, :, 2], 2 * math.pi) * (bins / (2 * math.pi))  # (B, K)
        low = z.floor().clamp(0, bins - 1)
        frac = z - low
        slots = torch.stack([low, low + 1], -1)  # (B, K, 2)
        angle = slots * (2 * math.pi / bins)
        fwd = torch.stack([angle.cos(), angle.sin()], -1)  # (B, K, 2, 2)
        lft = torch.stack([-angle.sin(), angle.cos()], -1)
        forward = torch.einsum("bkpqd,bksd->bkspq", [pts, fwd])
        leftward = torch.einsum("bkpqd,bksd->bkspq", [pts, lft])
        p = ((side / 2 - 0.5 - forward / cell) / 2).clamp(ring, pside - 1 - ring)
        q = ((side / 2 - 0.5 - leftward / cell) / 2).clamp(ring, pside - 1 - ring)
        # The bins' lattices stacked as one 2-D image: a bilinear read at row
        # slot * P + p never mixes two bins (p stays inside the ring).
        rows = p + slots[:, :, :, None, None] * pside
        image = volume.reshape(batch, nf, depth * pside, pside)
        grid = torch.stack(
            [q * (2.0 / (pside - 1)) - 1, rows * (2.0 / (depth * pside - 1)) - 1], -1
        ).reshape(batch, particles * 2 * nw, nw, 2)
        out = F.grid_sample(image, grid, "bilinear", "zeros", True)  # (B, F, K*2*14, 14)
        out = out.reshape(batch, nf, particles, 2, nw, nw)
        w = frac[:, None, :, None, None]
        blended = out[:, :, :, 0] * (1 - w) + out[:, :, :, 1] * w  # (B, F, K, 14, 14)
        return blended.transpose(1, 2).reshape(batch * particles, nf, nw, nw)

    @torch.jit.export
    def log_likelihood(
        self, features: Tensor, frame: Tensor, states: Tensor, observation: Tensor
    ) -> Tensor:
        """Every step: log-likelihoods (B, K) of ``observation`` for ``states`` (B, K, 3)."""
        _check_shape(
            "features (the feature volume, from map_features)",
            features,
            [-1, 8, self.bins + 1, -1, -1],
            "(B, 8, bins + 1, P, P)",
        )
        batch = features.shape[0]
        _check_frame(frame, batch)
        _check_states(states, batch)
        obs = self.observations(observation, batch)  # (B, 16, 14, 14)
        states = states.to(features.device, torch.float32)
        particles = states.shape[1]
        total = batch * particles
        nw = self.features
        windows = self._windows(features, frame, states)  # (B*K, 8, 14, 14)
        # The pointwise joint layer: its observation half once per element.
        obs_cols = obs.flatten(2).permute(2, 0, 1)  # (196, B, 16)
        obs_half = torch.baddbmm(self.joint_bias[:, None, :], obs_cols, self.obs_weight)
        obs_half = obs_half.repeat_interleave(particles, 1)  # (196, B*K, 16)
        cols = windows.flatten(2).permute(2, 0, 1)  # (196, B*K, 8)
        out = torch.baddbmm(obs_half, cols, self.map_weight).relu_()
        out = out.view(nw, nw, total, 16).permute(2, 3, 0, 1)
        pooled = F.max_pool2d(out, 3, 2)  # (B*K, 16, 6, 6)
        flat = pooled.permute(0, 2, 3, 1).reshape(total, -1)
        return F.linear(flat, self.dense_weight, self.dense_bias).view(batch, particles)

    def forward(
        self,
        map: Tensor,
        map_size: Tensor,
        map_resolution: Tensor,
        map_origin: Tensor,
        states: Tensor,
        observation: Tensor,
    ) -> Tensor:
        """:meth:`map_features` then :meth:`log_likelihood`: (B, K)."""
        features, frame = self.map_features(map, map_size, map_resolution, map_origin)
        return self.log_likelihood(features, frame, states, observation)


# ------------------------------------------------------------------------- public API
def _observation_of(model: LocalizationModel | PFNetObservation) -> PFNetObservation:
    """The PF-net observation model of ``model`` (a PFNet or its observation)."""
    if isinstance(model, PFNet):
        return model.observation
    if isinstance(model, PFNetObservation):
        return model
    raise PfnetsError(
        f"model: export needs a PF-net (kind 'pfnet'), got {type(model).__name__}"
        + (f" of kind {model.kind!r}" if isinstance(model, LocalizationModel) else "")
    )


def _float32_copy(obs: PFNetObservation) -> PFNetObservation:
    """A float32, eval-mode, gradient-free copy (bf16 off: the exported path is float32)."""
    if obs.config.bf16:
        twin = PFNetObservation(replace(obs.config, bf16=False))
        twin.load_state_dict(obs.state_dict())
    else:
        twin = copy.deepcopy(obs)
    twin = twin.cpu().float().eval()
    twin.requires_grad_(False)
    return twin


def _image_description(sensor: str) -> str:
    return {
        "rgb": "RGB image, values 0..255 (uint8 or float)",
        "depth": "depth image, metres",
        "rgbd": "RGB 0..255 in channels 0..2, depth metres in channel 3",
    }[sensor]


def _metadata(obs: PFNetObservation, maps: MapBatch | None, source: str | None) -> dict[str, Any]:
    """What a robot needs to know to feed the exported model (written as JSON)."""
    c = obs.config
    fast = c.map_features == "global"
    resolutions = (
        sorted({round(float(r), 6) for r in maps.resolution.tolist()}) if maps is not None else None
    )
    image = f"(B, {c.observation_channels}, {IMAGE_SIZE}, {IMAGE_SIZE})"
    features = (
        f"(B, 8, {c.orientation_bins + 1}, P, P) float32 feature volume"
        if fast
        else f"(B, {c.map_channels}, H, W) float32 prepared map (+1 wall, -1 free, 0 outside)"
    )
    frame = (
        "(B, 3) float32: lattice centre x m, centre y m, lattice cell m"
        if fast
        else "(B, 3) float32: map origin x m, origin y m, resolution m/pixel"
    )
    return {
        "format": EXPORT_FORMAT,
        "version": EXPORT_VERSION,
        "pfnets": pfnets.__version__,
        "torch": torch.__version__,
        "source": source,
        "model": {
            "kind": "pfnet",
            "variant": "fast" if fast else "faithful",
            "map_features": c.map_features,
            "sensor": c.sensor,
            "map_mode": c.map_mode,
            "map_channels": list(c.dataset_map_channels),
            "orientation_bins": c.orientation_bins if fast else None,
            "depth_max_m": c.depth_max,
            "parameters": sum(p.numel() for p in obs.parameters()),
            "dtype": "float32",
        },
        "image_size": IMAGE_SIZE,
        "local_map": {"cells": LOCAL_MAP_SIZE, "cell_m": LOCAL_MAP_CELL},
        "map_resolution_m": {
            # The box filter adapts to any resolution; the data generator's maps are 2 cm.
            "trained": MapConfig().resolution,
            "example": resolutions,
        },
        "inputs": {
            "map": f"(B, {c.map_channels}, H, W) float, 1 = {'/'.join(c.dataset_map_channels)}, "
            "0 = free; row 0 is the bottom (lowest y), zero-padded on top and right",
            "map_size": "(B, 2) int64, the valid (H, W) pixels of each map",
            "map_resolution": "(B,) float, metres per pixel",
            "map_origin": "(B, 2) float, metres: world (x, y) of pixel (0, 0)'s lower-left corner",
            "states": "(B, K, 3) float: particle poses x m, y m, theta rad (world frame), any K",
            "observation": f"{image} {_image_description(c.sensor)}",
        },
        "outputs": {
            "map_features": [features, frame],
            "log_likelihood": "(B, K) float32, unnormalized log-likelihood log f(o | s) "
            "(softmax over K gives the particles' observation weights)",
        },
        "methods": {
            "map_features": "(map, map_size, map_resolution, map_origin) -> (features, frame)",
            "log_likelihood": "(features, frame, states, observation) -> (B, K)",
            "forward": "(map, map_size, map_resolution, map_origin, states, observation) -> (B, K)",
            "metadata": "() -> this JSON",
        },
    }


def example_maps(
    batch: int = 2, height: int = 100, width: int = 120, resolution: float = 0.02
) -> MapBatch:
    """Simple walls maps for checks: a closed room with a partition wall, (B, 1, H, W).

    Element b is the room shrunk by 10 b pixels on each axis (zero-padded), so the
    batch also exercises ``map_size``. Walls are 6 pixels thick; origin (0, 0).
    """
    maps = torch.zeros(batch, 1, height, width)
    sizes = []
    for b in range(batch):
        h, w = max(height - 10 * b, 20), max(width - 10 * b, 20)
        room = maps[b, 0, :h, :w]
        room[:6], room[-6:], room[:, :6], room[:, -6:] = 1.0, 1.0, 1.0, 1.0
        room[: h // 2, w // 2 - 3 : w // 2 + 3] = 1.0  # a partition from the bottom wall
        sizes.append((h, w))
    return MapBatch(
        maps,
        torch.tensor(sizes, dtype=torch.int64),
        torch.full((batch,), resolution),
        torch.zeros(batch, 2),
    )


def example_inputs(
    model: LocalizationModel | PFNetObservation,
    maps: MapBatch,
    particles: int,
    generator: torch.Generator | None = None,
) -> tuple[Tensor, Tensor]:
    """Random particle states (B, K, 3) inside each map and a random observation
    (B, C, 56, 56) in the model's sensor units (rgb 0..255, depth 0..depth_max m)."""
    config = _observation_of(model).config
    batch = maps.batch_size
    g = generator if generator is not None else torch.Generator().manual_seed(0)
    extent = maps.size.flip(-1).float() * maps.resolution[:, None]  # (B, 2) m (x, y)
    xy = maps.origin[:, None, :] + torch.rand(batch, particles, 2, generator=g) * extent[:, None]
    theta = (torch.rand(batch, particles, 1, generator=g) * 2 - 1) * math.pi
    states = torch.cat([xy, theta], -1)
    shape = (batch, config.observation_channels, IMAGE_SIZE, IMAGE_SIZE)
    noise = torch.rand(shape, generator=g)
    if config.sensor == "rgb":
        observation = (noise * 255).round()
    elif config.sensor == "depth":
        observation = noise * config.depth_max
    else:
        observation = torch.cat([(noise[:, :3] * 255).round(), noise[:, 3:] * config.depth_max], 1)
    return states, observation


@torch.no_grad()
def eager_log_likelihood(
    model: LocalizationModel | PFNetObservation, maps: MapBatch, states: Tensor, observation: Tensor
) -> Tensor:
    """The eager model's log-likelihoods (B, K) on the pure torch path, float32, no grad.

    The reference an export is checked against: the layers ``PFNetObservation.forward``
    runs, but never the numba kernel (which it would pick on CPU without gradients).
    """
    obs = _float32_copy(_observation_of(model))
    prepared = obs.prepare_map(maps)
    features = obs.observation_features(observation)
    if obs.config.map_features == "global":
        volume = obs.feature_volume(prepared, maps.size)
        return obs.joint_features(sample_windows(volume, states.float()), features)
    return obs.joint(obs.local_maps(prepared, states.float()), features)


def _max_abs_diff(got: Tensor, ref: Tensor) -> float:
    if got.shape != ref.shape:
        raise PfnetsError(f"export: output shape {tuple(got.shape)}, eager {tuple(ref.shape)}")
    diff = (got.float().cpu() - ref.float().cpu()).abs().max()
    return float(diff) if bool(torch.isfinite(diff)) else math.inf


def _script(obs: PFNetObservation, metadata: str) -> torch.jit.ScriptModule:
    """The scripted export module of a float32 eval copy ``obs``."""
    cls = _FastExport if obs.config.map_features == "global" else _FaithfulExport
    with torch.no_grad(), _jit_quietly():
        return torch.jit.script(cls(obs, metadata).eval())


def export_observation_model(
    model: LocalizationModel | PFNetObservation,
    maps: MapBatch | None,
    path: str | Path,
    format: str = "torchscript",
    *,
    source: str | None = None,
    atol: float = 1e-4,
) -> Path:
    """Write ``model``'s observation model as a self-contained TorchScript file.

    Args:
        model: a PF-net (:class:`~pfnets.localization.pfnet.PFNet`, either variant) or
            its :class:`~pfnets.localization.pfnet.PFNetObservation`; image sensors only
            (:data:`EXPORT_SENSORS`). It is not changed (a float32 copy is exported).
        maps: example maps, or None. When given, the export is checked on them (8
            random particles per element, a random observation) against the eager
            model before anything is written, and their resolution is recorded.
        path: the file to write (``.pt`` by convention); written atomically, with the
            metadata JSON beside it as ``<path>.json`` and inside it (``METADATA_FILE``).
        format: ``"torchscript"`` (ONNX is not offered: see ``docs/export.md``).
        source: where the model came from (a shipped name or a file), for the metadata.
        atol: the largest difference from the eager model the check accepts.

    Returns the path. The module's interface is in the module docstring and
    ``docs/export.md``; load it with ``torch.jit.load(path)``.
    """
    if format != "torchscript":
        why = (
            "ONNX export of the scripted map preparation and particle loop is not implemented"
            if importlib.util.find_spec("onnx") is not None
            else "the onnx package is not installed"
        )
        raise PfnetsError(f"format: only 'torchscript' is supported, got {format!r} ({why})")
    obs = _observation_of(model)
    if obs.config.sensor not in EXPORT_SENSORS:
        raise PfnetsError(
            f"model: sensor {obs.config.sensor!r} cannot be exported (its scan rasterization is "
            f"not TorchScript); exportable sensors: {list(EXPORT_SENSORS)}"
        )
    if maps is not None and maps.channels != obs.config.map_channels:
        raise PfnetsError(
            f"maps: the model reads {obs.config.map_channels} map channels "
            f"({obs.config.map_mode}), got {maps.channels}"
        )
    twin = _float32_copy(obs)
    metadata = _metadata(twin, maps, source)
    text = json.dumps(metadata, indent=1)
    scripted = _script(twin, text)
    if maps is not None:
        # Never write a file that disagrees with the model it claims to be.
        states, observation = example_inputs(twin, maps, 8)
        with torch.no_grad():
            got = scripted(maps.map, maps.size, maps.resolution, maps.origin, states, observation)
        diff = _max_abs_diff(got, eager_log_likelihood(twin, maps, states, observation))
        if not diff <= atol:
            raise PfnetsError(
                f"export: the scripted model differs from the eager one by {diff:.3g} > {atol:g}"
            )
    path = Path(path)
    with atomic_path(path) as tmp, _jit_quietly():
        torch.jit.save(scripted, str(tmp), _extra_files={METADATA_FILE: text})
    atomic_write_text(path.with_name(path.name + ".json"), text + "\n")
    return path


def load_metadata(path: str | Path) -> dict[str, Any]:
    """The metadata JSON stored inside an exported file (no pfnets needed to read it:
    ``torch.jit.load(path, _extra_files={"pfnets_export.json": ""})``)."""
    extra = {METADATA_FILE: ""}
    try:
        with _jit_quietly():
            torch.jit.load(str(path), map_location="cpu", _extra_files=extra)
    except Exception as e:  # torch raises several types for a missing or foreign file
        raise ModelFileError(f"{path}: not a TorchScript file ({str(e).splitlines()[0]})") from None
    if not extra[METADATA_FILE]:
        raise ModelFileError(f"{path}: not a pfnets observation-model export (no metadata)")
    return json.loads(extra[METADATA_FILE])


def check_export(
    model: LocalizationModel | PFNetObservation,
    path: str | Path,
    maps: MapBatch,
    states: Tensor,
    observation: Tensor,
    atol: float = 1e-4,
) -> float:
    """The largest |log-likelihood difference| of the file at ``path`` from the eager model.

    Both the one-call ``forward`` and the two-step ``map_features`` /
    ``log_likelihood`` of the loaded file are compared with
    :func:`eager_log_likelihood` (torch path, float32, no grad) on ``maps``,
    ``states`` (B, K, 3) and ``observation`` (B, C, 56, 56). Raises
    :class:`~pfnets.errors.PfnetsError` when the difference exceeds ``atol`` (or is
    not finite); returns it otherwise.
    """
    with _jit_quietly():
        exported = torch.jit.load(str(path), map_location="cpu")
    ref = eager_log_likelihood(model, maps, states, observation)
    with torch.no_grad():
        whole = exported(maps.map, maps.size, maps.resolution, maps.origin, states, observation)
        features, frame = exported.map_features(maps.map, maps.size, maps.resolution, maps.origin)
        stepped = exported.log_likelihood(features, frame, states, observation)
    diff = max(_max_abs_diff(whole, ref), _max_abs_diff(stepped, ref))
    if not diff <= atol:
        raise PfnetsError(f"{path}: differs from the eager model by {diff:.3g} > {atol:g}")
    return diff


def export_main(
    model_ref: str,
    out: str,
    *,
    check: bool = False,
    particles: int = 50,
    seed: int = 0,
) -> dict[str, Any]:
    """What ``pfnets export --model NAME_OR_PATH --out FILE.pt [--check]`` does.

    Loads the model (a shipped name or a model file), exports it to ``out``
    (verified on :func:`example_maps` first), and with ``check`` measures the file
    against the eager model on those maps with ``particles`` and 7 particles.
    Returns a summary: ``path``, ``metadata`` (the sidecar's path), ``variant``,
    ``sensor`` and, with ``check``, ``max_abs_diff`` {K: difference}.
    """
    from pfnets.evaluate import resolve_model
    from pfnets.localization.model import load_model

    model, _ = load_model(resolve_model(model_ref))
    maps = example_maps()
    path = export_observation_model(model, maps, out, source=model_ref)
    obs = _observation_of(model)
    summary: dict[str, Any] = {
        "path": str(path),
        "metadata": str(path.with_name(path.name + ".json")),
        "variant": "fast" if obs.config.map_features == "global" else "faithful",
        "sensor": obs.config.sensor,
    }
    if check:
        g = torch.Generator().manual_seed(seed)
        diffs = {}
        for k in (particles, 7):
            states, observation = example_inputs(model, maps, k, g)
            diffs[k] = check_export(model, path, maps, states, observation)
        summary["max_abs_diff"] = diffs
    return summary
