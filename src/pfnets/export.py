"""Export a trained PF-net's observation model to TorchScript or ONNX, for a robot without pfnets.

A robot's particle filter needs PF-net's observation model: the log-likelihood
``log f(o | s; M)`` of one observation image o for each of K particle poses s on
a map M. Both variants share one interface (``docs/export.md``)::

    features, frame = m.map_features(map, map_size, map_resolution, map_origin)  # once per map
    log_lik = m.log_likelihood(features, frame, states, observation)              # every step
    log_lik = m(map, map_size, map_resolution, map_origin, states, observation)   # both at once

- faithful: ``features`` is the prepared map (B, C, H, W) and ``frame`` (B, 3) its
  (origin x m, origin y m, resolution m/pixel);
- fast: ``features`` is the feature volume (B, 8, bins + 1, P, P) and ``frame``
  the lattices' (centre x m, centre y m, cell m).

The export modules wrap :mod:`~pfnets.localization.pfnet_core`, the functions the
eager models run, with the model's weights; the convolutional branches are traced
(their inner sizes are fixed by the architecture). Formats:

- ``torchscript`` (``.pt``): the whole interface scripted into one file, loadable
  by ``torch.jit.load`` or libtorch's ``torch::jit::load``; no shape of the example
  inputs is baked in;
- ``onnx`` (``.onnx``): the per-step ``log_likelihood`` graph (dynamic B, K and
  map/lattice size) for onnxruntime; the once-per-map ``map_features`` has
  shapes that depend on input values (the box filter's width on the resolution,
  the lattice side on the map's extent), which torch's ONNX exporter cannot
  capture: compute it with :func:`map_features` (or the TorchScript file).

Both run the torch path in float32 (``bf16`` is ignored; the numba kernel is a CPU
shortcut neither format can hold). Shapes: B batch, K particles, C map channels.
Units: metres, radians; map pixels in {0, 1}; images in the sensor's units.
"""

from __future__ import annotations

import contextlib
import json
import math
import warnings
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

import pfnets
from pfnets.atomic import atomic_path, atomic_write_text
from pfnets.errors import ConfigError, ModelFileError, PfnetsError
from pfnets.localization import pfnet_core as core
from pfnets.localization.layers import as_channels_last
from pfnets.localization.model import LocalizationModel, MapBatch
from pfnets.localization.observations import IMAGE_SIZE
from pfnets.localization.pfnet import ObservationModel, PFNet, PFNetObservation
from pfnets.localization.pfnet_fast import FastPFNetObservation
from pfnets.world.maps import MapConfig

__all__ = [
    "EXPORT_FORMAT", "EXPORT_VERSION", "METADATA_FILE", "EXPORT_SENSORS", "FORMATS",
    "export_format", "export_observation_model", "load_metadata", "map_features",
    "check_export", "example_maps", "example_inputs", "eager_log_likelihood", "export_main",
]  # fmt: skip

EXPORT_FORMAT = "pfnets.export.observation"
EXPORT_VERSION = 1
#: Name of the metadata JSON inside the file (TorchScript ``_extra_files``, ONNX
#: ``metadata_props``); also written beside it as ``<file>.json``.
METADATA_FILE = "pfnets_export.json"
#: Sensors whose encoding the exports hold (LIDAR scan rasterization is not exportable).
EXPORT_SENSORS = ("rgb", "depth", "rgbd")
#: Export format -> its file suffix.
FORMATS = {"torchscript": ".pt", "onnx": ".onnx"}
_UNITS = {"rgb": "rgb 0..255", "depth": "depth m", "rgbd": "rgb 0..255 + depth m"}


# ------------------------------------------------------------ input checks (scripted)
def _check_shape(name: str, tensor: Tensor, expected: list[int], what: str) -> None:
    """Raise ValueError unless ``tensor`` has ``expected`` shape (-1 matches any size)."""
    ok = tensor.dim() == len(expected)
    if ok:
        for i in range(len(expected)):
            if expected[i] >= 0 and expected[i] != tensor.shape[i]:
                ok = False
    if not ok:
        want = "(" + ", ".join(["*" if e < 0 else str(e) for e in expected]) + ")"
        got = "(" + ", ".join([str(s) for s in tensor.shape]) + ")"
        raise ValueError("expected " + name + " of shape " + what + " = " + want + ", got " + got)


def _check_maps(map: Tensor, size: Tensor, res: Tensor, origin: Tensor, channels: int) -> None:
    """The checks of ``MapBatch`` and ``prepare_map``, as one-line errors."""
    _check_shape("map ({0, 1})", map, [-1, channels, -1, -1], "(B, C, H, W)")
    batch, height, width = map.shape[0], map.shape[2], map.shape[3]
    if not map.is_floating_point():
        raise ValueError("expected a floating-point map in {0, 1}, got an integer tensor")
    _check_shape("map_size (H, W pixels)", size, [batch, 2], "(B, 2)")
    if size.is_floating_point():
        raise ValueError("expected an integer map_size (B, 2) in pixels, got a float tensor")
    _check_shape("map_resolution (m/pixel)", res, [batch], "(B,)")
    _check_shape("map_origin (x, y m)", origin, [batch, 2], "(B, 2)")
    if bool(((size[:, 0] > height) | (size[:, 1] > width) | (size < 1).any(1)).any()):
        raise ValueError(
            "map_size must be within 1..(H, W) = (" + str(height) + ", " + str(width) + ")"
        )
    if not bool((res > 0).all()):
        raise ValueError("map_resolution must be > 0 m/pixel")


# ------------------------------------------------------------------------ the modules
class _Branch(nn.Module):
    """A branch in the memory format the eager model runs it in."""

    def __init__(self, branch: nn.Module, channels_last: bool) -> None:
        super().__init__()
        self.branch = branch
        self.channels_last = channels_last

    def forward(self, x: Tensor) -> Tensor:
        return self.branch(as_channels_last(x) if self.channels_last else x)


@contextlib.contextmanager
def _jit_quietly() -> Iterator[None]:
    """Silence torch.jit's deprecation warnings (torch >= 2.13 points to torch.export,
    which cannot capture this model's value-dependent shapes: the warning is known)."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", r".*torch\.jit", DeprecationWarning)
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        yield


def _branch(branch: nn.Module, channels_last: bool, example: Tensor, trace: bool) -> nn.Module:
    """The branch wrapped in its memory format, traced for TorchScript (its one Python
    branch, ``as_channels_last`` on one channel, depends only on the fixed channel count)."""
    module = _Branch(branch, channels_last)
    if not trace:
        return module
    with _jit_quietly():
        return torch.jit.trace(module, example, check_trace=False)


class _Export(nn.Module):
    """What both variants' export modules share: the observation encoding and branch,
    the dense output, the metadata and the input checks. ``trace``: trace the
    branches (TorchScript); else keep them as modules (ONNX traces the whole)."""

    def __init__(self, obs: ObservationModel, metadata: str, trace: bool) -> None:
        super().__init__()
        config = obs.config
        self.metadata_json = metadata
        self.map_channels = config.map_channels
        self.sensor = config.sensor
        self.channels = config.observation_channels
        self.depth_scale = 2.0 / config.depth_max
        self.units = _UNITS[config.sensor]
        # TorchScript reads no module-level numbers: the constants become attributes.
        self.image_size, self.cell = IMAGE_SIZE, core.LOCAL_MAP_CELL
        self.lattice_chunk, self.map_feature_channels = core.LATTICE_CHUNK, core.MAP_FEATURES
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

    def prepared(self, map: Tensor, map_size: Tensor, map_resolution: Tensor) -> Tensor:
        """:func:`~.pfnet_core.prepare_map` of checked inputs, float32."""
        size = map_size.to(map.device)
        return core.prepare_map(map.to(torch.float32), size, map_resolution, self.cell)

    def check_step(self, frame: Tensor, states: Tensor, batch: int) -> Tensor:
        """Checked ``states`` (B, K, 3) as float32 (``frame`` (B, 3) checked too)."""
        _check_shape("frame (from map_features)", frame, [batch, 3], "(B, 3)")
        _check_shape("states (x m, y m, theta rad)", states, [batch, -1, 3], "(B, K, 3)")
        if states.shape[1] < 1:
            raise ValueError("expected at least one particle in states (B, K, 3), got K = 0")
        return states.to(frame.device, torch.float32)


class _FaithfulExport(_Export):
    """The faithful observation model: prepared map, per-particle local maps and branch."""

    def __init__(self, obs: PFNetObservation, metadata: str, trace: bool) -> None:
        super().__init__(obs, metadata, trace)
        config = obs.config
        # Particles per block of the map branch (cache blocking, as the eager model);
        # 0: one block (ONNX, whose graph cannot loop over a dynamic count).
        self.chunk = (config.chunk_size or 1 << 30) if trace else 0
        example = torch.zeros(3, config.map_channels, core.LOCAL_MAP_SIZE, core.LOCAL_MAP_SIZE)
        self.map_branch = _branch(obs.map_branch, config.channels_last, example, trace)
        half = slice(core.MAP_FEATURES, core.MAP_FEATURES + core.OBS_FEATURES)
        map_weight, bias = obs.joint_weights(slice(0, core.MAP_FEATURES))
        self.register_buffer("map_weight", map_weight.detach().clone())  # (144, 200, 16)
        self.register_buffer("obs_weight", obs.joint_weights(half)[0].detach().clone())
        self.register_buffer("joint_bias", bias.detach().clone())  # (144, 16)

    @torch.jit.export
    def map_features(
        self, map: Tensor, map_size: Tensor, map_resolution: Tensor, map_origin: Tensor
    ) -> tuple[Tensor, Tensor]:
        """Once per map: the prepared map (B, C, H, W) and its frame (B, 3)."""
        _check_maps(map, map_size, map_resolution, map_origin, self.map_channels)
        prepared = self.prepared(map, map_size, map_resolution)
        res = map_resolution.to(prepared.device, prepared.dtype)
        return prepared, torch.cat(
            [map_origin.to(prepared.device, prepared.dtype), res[:, None]], 1
        )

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

    def forward(
        self, map: Tensor, size: Tensor, res: Tensor, origin: Tensor, states: Tensor, obs: Tensor
    ) -> Tensor:
        """:meth:`map_features` then :meth:`log_likelihood`: (B, K)."""
        features, frame = self.map_features(map, size, res, origin)
        return self.log_likelihood(features, frame, states, obs)


class _FastExport(_Export):
    """The fast observation model: feature volume once per map, windows per particle."""

    def __init__(self, obs: FastPFNetObservation, metadata: str, trace: bool) -> None:
        super().__init__(obs, metadata, trace)
        self.bins = obs.config.orientation_bins
        # Traced on a 48-cell lattice; the trace keeps its side dynamic (tested).
        example = torch.zeros(2, obs.config.map_channels, 48, 48)
        self.map_branch = _branch(obs.map_branch, False, example, trace)
        self.register_buffer("joint_weight", obs.joint1.weight.detach().clone())
        self.register_buffer("joint_bias", obs.joint1.bias.detach().clone())

    @torch.jit.export
    def map_features(
        self, map: Tensor, map_size: Tensor, map_resolution: Tensor, map_origin: Tensor
    ) -> tuple[Tensor, Tensor]:
        """Once per map: the feature volume (B, 8, bins + 1, P, P) and its frame (B, 3)."""
        _check_maps(map, map_size, map_resolution, map_origin, self.map_channels)
        prepared = self.prepared(map, map_size, map_resolution)
        res = map_resolution.to(prepared.device, prepared.dtype)
        origin = map_origin.to(prepared.device, prepared.dtype)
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

    def forward(
        self, map: Tensor, size: Tensor, res: Tensor, origin: Tensor, states: Tensor, obs: Tensor
    ) -> Tensor:
        """:meth:`map_features` then :meth:`log_likelihood`: (B, K)."""
        features, frame = self.map_features(map, size, res, origin)
        return self.log_likelihood(features, frame, states, obs)


# ------------------------------------------------------------------------- public API
def _observation_of(model: LocalizationModel | ObservationModel) -> ObservationModel:
    """The PF-net observation model of ``model`` (a PFNet or its observation model)."""
    if isinstance(model, PFNet):
        return model.observation
    if isinstance(model, ObservationModel):
        return model
    kind = f" of kind {model.kind!r}" if isinstance(model, LocalizationModel) else ""
    raise PfnetsError(
        f"model: export needs a PF-net (kind 'pfnet'), got {type(model).__name__}{kind}"
    )


def _float32_copy(obs: ObservationModel) -> ObservationModel:
    """A float32, eval-mode, gradient-free copy on the torch backend (bf16 off)."""
    twin = type(obs)(replace(obs.config, bf16=False, backend="torch"))
    twin.load_state_dict(obs.state_dict())
    twin = twin.cpu().float().eval()
    twin.requires_grad_(False)
    return twin


def _module(obs: ObservationModel, metadata: str, trace: bool) -> _Export:
    cls = _FastExport if isinstance(obs, FastPFNetObservation) else _FaithfulExport
    with torch.no_grad():
        return cls(obs, metadata, trace).eval()  # type: ignore[arg-type]


def _metadata(obs: ObservationModel, maps: MapBatch | None, source: str | None, fmt: str) -> str:
    """What a robot needs to know to feed the exported model, as JSON."""
    c, fast = obs.config, isinstance(obs, FastPFNetObservation)
    features = (
        f"(B, 8, {c.orientation_bins + 1}, P, P) float32 feature volume"
        if fast
        else f"(B, {c.map_channels}, H, W) float32 prepared map (+1 wall, -1 free, 0 outside)"
    )
    frame = "(B, 3) float32: " + (
        "lattice centre x m, centre y m, lattice cell m"
        if fast
        else "map origin x m, origin y m, resolution m/pixel"
    )
    image = {"rgb": "RGB 0..255 (uint8 or float)", "depth": "depth, metres"}
    methods = {
        "map_features": "(map, map_size, map_resolution, map_origin) -> (features, frame)",
        "log_likelihood": "(features, frame, states, observation) -> (B, K)",
        "forward": "(map, map_size, map_resolution, map_origin, states, observation) -> (B, K)",
        "metadata": "() -> this JSON",
    }
    if fmt == "onnx":  # the graph is log_likelihood; map_features comes from pfnets
        methods = {"graph": methods["log_likelihood"]}
    meta = {
        "format": EXPORT_FORMAT,
        "version": EXPORT_VERSION,
        "file_format": fmt,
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
        "local_map": {"cells": core.LOCAL_MAP_SIZE, "cell_m": core.LOCAL_MAP_CELL},
        "map_resolution_m": {
            # The box filter adapts to any resolution; the data generator's maps are 2 cm.
            "trained": MapConfig().resolution,
            "example": None
            if maps is None
            else sorted({round(float(r), 6) for r in maps.resolution}),
        },
        "inputs": {
            "map": f"(B, {c.map_channels}, H, W) float, 1 = {'/'.join(c.dataset_map_channels)}, "
            "0 = free; row 0 is the bottom (lowest y), zero-padded on top and right",
            "map_size": "(B, 2) int64, the valid (H, W) pixels of each map",
            "map_resolution": "(B,) float, metres per pixel",
            "map_origin": "(B, 2) float, metres: world (x, y) of pixel (0, 0)'s lower-left corner",
            "states": "(B, K, 3) float: particle poses x m, y m, theta rad (world frame), any K",
            "observation": f"(B, {c.observation_channels}, {IMAGE_SIZE}, {IMAGE_SIZE}) "
            + image.get(c.sensor, "RGB 0..255 in channels 0..2, depth metres in channel 3"),
        },
        "outputs": {
            "map_features": [features, frame],
            "log_likelihood": "(B, K) float32, unnormalized log-likelihood log f(o | s) "
            "(softmax over K gives the particles' observation weights)",
        },
        "methods": methods,
    }
    return json.dumps(meta, indent=1)


def export_format(path: str | Path, format: str | None = None) -> str:
    """The format to write ``path`` in: ``format``, or the one its suffix names
    (:data:`FORMATS`). A suffix of the other format, or no format and no known
    suffix, is a :class:`~pfnets.errors.ConfigError`."""
    suffix = Path(path).suffix.lower()
    named = next((f for f, s in FORMATS.items() if s == suffix), None)
    if format is not None and format not in FORMATS:
        raise ConfigError(f"format: expected one of {list(FORMATS)}, got {format!r}")
    if format is None and named is None:
        raise ConfigError(f"out: {path} has no .pt or .onnx suffix; pass --format")
    if format is not None and named is not None and named != format:
        raise ConfigError(f"out: {path} names a {named} file, but --format is {format}")
    return format or str(named)


def map_features(
    model: LocalizationModel | ObservationModel, maps: MapBatch
) -> tuple[Tensor, Tensor]:
    """``(features, frame)`` of ``maps`` as the export's ``map_features`` computes them
    (what an ONNX file's graph reads): float32, no gradient."""
    module = _module(_float32_copy(_observation_of(model)), "", trace=False)
    with torch.no_grad():
        return module.map_features(maps.map, maps.size, maps.resolution, maps.origin)


@torch.no_grad()
def eager_log_likelihood(
    model: LocalizationModel | ObservationModel, maps: MapBatch, states: Tensor, observation: Tensor
) -> Tensor:
    """The eager model's log-likelihoods (B, K) on the torch backend, float32, no grad:
    the reference an export is checked against."""
    return _float32_copy(_observation_of(model)).bind(maps)(states.float(), observation)


def _save_onnx(module: _Export, path: Path, text: str, example: tuple[Tensor, ...]) -> None:
    """The ``log_likelihood`` graph of ``module`` as ONNX, dynamic in B, K and the map's
    (or lattice's) size, the metadata JSON in its ``metadata_props``."""
    import onnx

    class Step(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.inner = module

        def forward(self, features: Tensor, frame: Tensor, states: Tensor, obs: Tensor) -> Tensor:
            return self.inner.log_likelihood(features, frame, states, obs)

    b, k, h, w = (torch.export.Dim(n) for n in ("B", "K", "H", "W"))
    space = {0: b, 3: h, 4: w} if isinstance(module, _FastExport) else {0: b, 2: h, 3: w}
    dims = {"features": space, "frame": {0: b}, "states": {0: b, 1: k}, "obs": {0: b}}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        program = torch.onnx.export(
            Step(), example, dynamo=True, dynamic_shapes=dims, verbose=False, optimize=False,
            input_names=["features", "frame", "states", "observation"],
            output_names=["log_likelihood"],
        )  # fmt: skip
    with atomic_path(path) as tmp:
        program.save(str(tmp))
        proto = onnx.load(str(tmp))
        onnx.helper.set_model_props(proto, {METADATA_FILE: text})
        onnx.save(proto, str(tmp))


def _onnx_session(path: str | Path) -> Any:
    try:
        import onnxruntime
    except ImportError:
        raise PfnetsError(
            "onnx: onnxruntime is not installed (pip install 'pfnets[export]')"
        ) from None
    return onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])


def _file_outputs(
    model: LocalizationModel | ObservationModel,
    path: Path,
    fmt: str,
    maps: MapBatch,
    states: Tensor,
    observation: Tensor,
) -> list[Tensor]:
    """The file's log-likelihoods (B, K): TorchScript's one call and its two steps;
    ONNX's graph on the features of :func:`map_features`."""
    if fmt == "onnx":
        features, frame = map_features(model, maps)
        feed = [features, frame, states.float(), observation.float()]
        names = [i.name for i in _onnx_session(path).get_inputs()]
        out = _onnx_session(path).run(
            None, {n: t.numpy() for n, t in zip(names, feed, strict=True)}
        )
        return [torch.from_numpy(np.asarray(out[0]))]
    with _jit_quietly():
        m = torch.jit.load(str(path), map_location="cpu")
    with torch.no_grad():
        whole = m(maps.map, maps.size, maps.resolution, maps.origin, states, observation)
        features, frame = m.map_features(maps.map, maps.size, maps.resolution, maps.origin)
        return [whole, m.log_likelihood(features, frame, states, observation)]


def _max_abs_diff(got: Tensor, ref: Tensor) -> float:
    if got.shape != ref.shape:
        raise PfnetsError(f"export: output shape {tuple(got.shape)}, eager {tuple(ref.shape)}")
    diff = (got.float().cpu() - ref.float().cpu()).abs().max()
    return float(diff) if bool(torch.isfinite(diff)) else math.inf


def export_observation_model(
    model: LocalizationModel | ObservationModel,
    maps: MapBatch | None,
    path: str | Path,
    format: str | None = None,
    *,
    source: str | None = None,
    atol: float = 1e-4,
) -> Path:
    """Write ``model``'s observation model as a TorchScript or ONNX file.

    Args:
        model: a PF-net (either variant) or its observation model; image sensors only
            (:data:`EXPORT_SENSORS`). It is not changed (a float32 copy is exported).
        maps: example maps, or None. When given, the file is checked on them (8
            random particles per element, a random observation) against the eager
            model before it is kept, and their resolution is recorded.
        path: the file to write, atomically, with the metadata JSON inside it
            (:data:`METADATA_FILE`) and beside it as ``<path>.json``.
        format: ``"torchscript"`` or ``"onnx"``; None: from the suffix
            (:func:`export_format`, which also refuses a contradicting suffix).
        source: where the model came from (a shipped name or a file), for the metadata.
        atol: the largest difference from the eager model the check accepts.
    """
    path = Path(path)
    fmt = export_format(path, format)
    obs = _observation_of(model)
    if obs.config.sensor not in EXPORT_SENSORS:
        raise PfnetsError(
            f"model: sensor {obs.config.sensor!r} cannot be exported (its scan rasterization is "
            f"not exportable); exportable sensors: {list(EXPORT_SENSORS)}"
        )
    if maps is not None and maps.channels != obs.config.map_channels:
        raise PfnetsError(
            f"maps: the model reads {obs.config.map_channels} map channels "
            f"({obs.config.map_mode}), got {maps.channels}"
        )
    twin = _float32_copy(obs)
    text = _metadata(twin, maps, source, fmt)
    check_maps = maps if maps is not None else example_maps(channels=obs.config.map_channels)
    states, observation = example_inputs(twin, check_maps, 8)
    # Written beside the target first, kept only if it agrees with the model.
    scratch = path.with_name(path.name + ".check" + path.suffix)
    try:
        if fmt == "onnx":
            module = _module(twin, text, trace=False)
            features, frame = module.map_features(*check_maps.as_batch().values())
            _save_onnx(module, scratch, text, (features, frame, states, observation))
        else:
            with _jit_quietly():
                scripted = torch.jit.script(_module(twin, text, trace=True))
            with atomic_path(scratch) as tmp, _jit_quietly():
                torch.jit.save(scripted, str(tmp), _extra_files={METADATA_FILE: text})
        if maps is not None:
            ref = eager_log_likelihood(twin, maps, states, observation)
            outs = _file_outputs(twin, scratch, fmt, maps, states, observation)
            diff = max(_max_abs_diff(got, ref) for got in outs)
            if not diff <= atol:
                raise PfnetsError(
                    f"export: the {fmt} file differs from the eager model by {diff:.3g} > {atol:g}"
                )
        scratch.replace(path)
    finally:
        scratch.unlink(missing_ok=True)
    atomic_write_text(path.with_name(path.name + ".json"), text + "\n")
    return path


def load_metadata(path: str | Path) -> dict[str, Any]:
    """The metadata JSON stored inside an exported file (TorchScript: readable with
    ``torch.jit.load(path, _extra_files={"pfnets_export.json": ""})``; ONNX: the model's
    ``metadata_props``)."""
    text = ""
    try:
        if export_format(path) == "onnx":
            import onnx

            props = onnx.load(str(path), load_external_data=False).metadata_props
            text = next((p.value for p in props if p.key == METADATA_FILE), "")
        else:
            extra = {METADATA_FILE: ""}
            with _jit_quietly():
                torch.jit.load(str(path), map_location="cpu", _extra_files=extra)
            text = extra[METADATA_FILE]
    except ConfigError:
        raise
    except Exception as e:  # torch and onnx raise several types for a missing or foreign file
        raise ModelFileError(f"{path}: not an export file ({str(e).splitlines()[0]})") from None
    if not text:
        raise ModelFileError(f"{path}: not a pfnets observation-model export (no metadata)")
    return json.loads(text)


def check_export(
    model: LocalizationModel | ObservationModel,
    path: str | Path,
    maps: MapBatch,
    states: Tensor,
    observation: Tensor,
    atol: float = 1e-4,
) -> float:
    """The largest |log-likelihood difference| of the file at ``path`` from the eager model.

    TorchScript: its one-call ``forward`` and its two-step ``map_features`` /
    ``log_likelihood``; ONNX: its graph (onnxruntime) on :func:`map_features`; each
    compared with :func:`eager_log_likelihood` on ``maps``, ``states`` (B, K, 3) and
    ``observation`` (B, C, 56, 56). Raises :class:`~pfnets.errors.PfnetsError` when the
    difference exceeds ``atol`` (or is not finite); returns it otherwise.
    """
    path = Path(path)
    fmt = load_metadata(path).get("file_format", "torchscript")
    ref = eager_log_likelihood(model, maps, states, observation)
    outs = _file_outputs(model, path, fmt, maps, states, observation)
    diff = max(_max_abs_diff(got, ref) for got in outs)
    if not diff <= atol:
        raise PfnetsError(f"{path}: differs from the eager model by {diff:.3g} > {atol:g}")
    return diff


def example_maps(
    batch: int = 2, height: int = 100, width: int = 120, resolution: float = 0.02, channels: int = 1
) -> MapBatch:
    """Simple maps for checks: a closed room with a partition wall, (B, channels, H, W)
    (every channel the walls). Element b is the room shrunk by 10 b pixels on each
    axis (zero-padded), so the batch also exercises ``map_size``. Origin (0, 0)."""
    maps = torch.zeros(batch, channels, height, width)
    sizes = []
    for b in range(batch):
        h, w = max(height - 10 * b, 20), max(width - 10 * b, 20)
        room = maps[b, :, :h, :w]
        room[:, :6], room[:, -6:], room[:, :, :6], room[:, :, -6:] = 1.0, 1.0, 1.0, 1.0
        room[:, : h // 2, w // 2 - 3 : w // 2 + 3] = 1.0  # a partition from the bottom wall
        sizes.append((h, w))
    sizes_t = torch.tensor(sizes, dtype=torch.int64)
    return MapBatch(maps, sizes_t, torch.full((batch,), resolution), torch.zeros(batch, 2))


def example_inputs(
    model: LocalizationModel | ObservationModel,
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
    noise = torch.rand(batch, config.observation_channels, IMAGE_SIZE, IMAGE_SIZE, generator=g)
    rgb, depth = (noise * 255).round(), noise * config.depth_max
    observation = {"rgb": rgb, "depth": depth}.get(config.sensor)
    if observation is None:  # rgbd
        observation = torch.cat([rgb[:, :3], depth[:, 3:]], 1)
    return torch.cat([xy, theta], -1), observation


def export_main(
    model_ref: str,
    out: str,
    *,
    format: str | None = None,
    check: bool = False,
    particles: int = 50,
    seed: int = 0,
) -> dict[str, Any]:
    """What ``pfnets export --model NAME_OR_PATH --out FILE [--format F] [--check]`` does.

    Loads the model (a shipped name or a model file), exports it to ``out`` in
    ``format`` (None: from the suffix; verified on :func:`example_maps` first), and
    with ``check`` measures the file against the eager model on those maps with
    ``particles`` and 7 particles. Returns a summary: ``path``, ``format``,
    ``metadata`` (the sidecar's path), ``variant``, ``sensor`` and, with ``check``,
    ``max_abs_diff`` {K: difference}.
    """
    from pfnets.evaluate import resolve_model
    from pfnets.localization.model import load_model

    fmt = export_format(out, format)  # before loading anything: a bad name fails fast
    model, _ = load_model(resolve_model(model_ref))
    maps = example_maps()
    path = export_observation_model(model, maps, out, fmt, source=model_ref)
    obs = _observation_of(model)
    summary: dict[str, Any] = {
        "path": str(path),
        "format": fmt,
        "metadata": str(path.with_name(path.name + ".json")),
        "variant": "fast" if isinstance(obs, FastPFNetObservation) else "faithful",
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
