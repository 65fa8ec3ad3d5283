"""Export a trained PF-net's observation model to TorchScript or ONNX, for a robot without pfnets.

What a robot's filter needs is PF-net's observation model, the log-likelihood
``log f(o | s; M)`` of one observation image o for each of K particle poses s on
a map M. Both variants export one interface (``docs/export.md``)::

    features, frame = m.map_features(map, map_size, map_resolution, map_origin)  # once per map
    log_lik = m.log_likelihood(features, frame, states, observation)              # every step

``features``: the prepared map (B, C, H, W) (faithful) or the feature volume
(B, 8, bins + 1, P, P) (fast); ``frame`` (B, 3) places it in the world. The
export modules (:mod:`~pfnets.localization.pfnet_export`) compute with
:mod:`~pfnets.localization.pfnet_core`, the code the eager models run.

- ``torchscript`` (``.pt``): the whole interface, scripted (``torch.jit.load``,
  libtorch's ``torch::jit::load``); no shape of the example inputs is baked in.
- ``onnx`` (``.onnx``): the per-step ``log_likelihood`` graph, dynamic in B, K and
  the map (lattice) size. ``map_features`` has shapes that depend on input
  values (the box filter's width, the lattice side), which torch's ONNX exporter
  cannot capture: :func:`map_features` (or the TorchScript file) computes it.

Both run the torch path in float32 (``bf16`` is ignored). Shapes: B batch, K
particles, C map channels. Units: metres, radians; images in the sensor's units.
"""

from __future__ import annotations

import contextlib
import json
import math
import warnings
import zipfile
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
from pfnets.localization.model import LocalizationModel, MapBatch
from pfnets.localization.observations import IMAGE_SIZE
from pfnets.localization.pfnet import ObservationModel, PFNet, PFNetObservation
from pfnets.localization.pfnet_export import ExportModule, FastExport, export_module
from pfnets.localization.pfnet_fast import FastPFNetObservation
from pfnets.world.house_maps import MapConfig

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


@contextlib.contextmanager
def _jit_quietly() -> Iterator[None]:
    """Silence torch.jit's deprecation warnings (torch >= 2.13 points to torch.export,
    which cannot capture this model's value-dependent shapes: the warning is known)."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", r".*torch\.jit", DeprecationWarning)
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        yield


# ------------------------------------------------------------------------- public API
def _observation_of(
    model: LocalizationModel | ObservationModel,
) -> PFNetObservation | FastPFNetObservation:
    """The PF-net observation model of ``model`` (a PFNet or its observation model)."""
    if isinstance(model, PFNet):
        return model.observation
    if isinstance(model, (PFNetObservation, FastPFNetObservation)):  # the two variants
        return model
    kind = f" of kind {model.kind!r}" if isinstance(model, LocalizationModel) else ""
    raise PfnetsError(
        f"model: export needs a PF-net (kind 'pfnet' or 'pfnet-fast'), got "
        f"{type(model).__name__}{kind}"
    )


def _float32_copy(
    obs: PFNetObservation | FastPFNetObservation,
) -> PFNetObservation | FastPFNetObservation:
    """A float32, eval-mode, gradient-free copy on the torch backend (bf16 off)."""
    twin = type(obs)(replace(obs.config, bf16=False, backend="torch"))
    twin.load_state_dict(obs.state_dict())
    twin = twin.cpu().float().eval()
    twin.requires_grad_(False)
    return twin


def _metadata(obs: ObservationModel, maps: MapBatch | None, source: str | None, fmt: str) -> str:
    """What a robot needs to know to feed the exported model, as JSON (``docs/export.md``)."""
    c, fast = obs.config, isinstance(obs, FastPFNetObservation)
    features = (
        f"(B, 8, {c.orientation_bins + 1}, P, P) feature volume; frame (B, 3): lattice "
        "centre x m, y m, cell m"
        if fast
        else f"(B, {c.map_channels}, H, W) prepared map (+1 wall, -1 free, 0 outside); "
        "frame (B, 3): origin x m, y m, resolution m/pixel"
    )
    image = {"rgb": "RGB 0..255", "depth": "depth m"}.get(c.sensor, "RGB 0..255 + depth m")
    kind = "pfnet-fast" if fast else "pfnet"
    model: dict[str, Any] = {"kind": kind, "variant": "fast" if fast else "faithful"}
    for key in ("map_features", "sensor", "map_mode", "orientation_bins", "depth_max"):
        model[key] = getattr(c, key)
    model["map_channels"] = list(c.dataset_map_channels)
    model["parameters"] = sum(p.numel() for p in obs.parameters())
    example = None if maps is None else sorted({round(float(r), 6) for r in maps.resolution})
    meta = {
        "format": EXPORT_FORMAT,
        "version": EXPORT_VERSION,
        "file_format": fmt,
        "pfnets": pfnets.__version__,
        "torch": torch.__version__,
        "source": source,
        "model": model,
        "dtype": "float32",
        "image_size": IMAGE_SIZE,
        "local_map": {"cells": core.LOCAL_MAP_SIZE, "cell_m": core.LOCAL_MAP_CELL},
        # The box filter adapts to any resolution; the data generator's maps are 2 cm.
        "map_resolution_m": {"trained": MapConfig().resolution, "example": example},
        "inputs": {
            "map": f"(B, {c.map_channels}, H, W) float, 1 = {'/'.join(c.dataset_map_channels)}, "
            "0 = free; row 0 is the bottom (lowest y), zero-padded on top and right",
            "map_size": "(B, 2) int64, the valid (H, W) pixels of each map",
            "map_resolution": "(B,) float, metres per pixel",
            "map_origin": "(B, 2) float, metres: world (x, y) of pixel (0, 0)'s lower-left corner",
            "states": "(B, K, 3) float: particle poses x m, y m, theta rad (world frame), any K",
            "observation": f"(B, {c.observation_channels}, {IMAGE_SIZE}, {IMAGE_SIZE}) {image}",
        },
        "outputs": {
            "map_features": features,
            "log_likelihood": "(B, K) float32 unnormalized log f(o | s) (softmax over K: weights)",
        },
        # ONNX holds the per-step graph only: its features come from pfnets' map_features.
        "graph": "(features, frame, states, observation) -> log_likelihood"
        if fmt == "onnx"
        else None,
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
        raise ConfigError(f"out: {path} is named as {named} ({suffix}), but --format is {format}")
    return format or str(named)


def map_features(
    model: LocalizationModel | ObservationModel, maps: MapBatch
) -> tuple[Tensor, Tensor]:
    """``(features, frame)`` of ``maps`` as the export's ``map_features`` computes them
    (what an ONNX file's graph reads): float32, no gradient."""
    module = export_module(_float32_copy(_observation_of(model)), "", trace=False)
    with torch.no_grad():
        return module.map_features(maps.map, maps.size, maps.resolution, maps.origin)


@torch.no_grad()
def eager_log_likelihood(
    model: LocalizationModel | ObservationModel, maps: MapBatch, states: Tensor, observation: Tensor
) -> Tensor:
    """The eager model's log-likelihoods (B, K) on the torch backend, float32, no grad:
    the reference an export is checked against."""
    return _float32_copy(_observation_of(model)).bind(maps)(states.float(), observation)


def _save_onnx(module: ExportModule, path: Path, text: str, example: tuple[Tensor, ...]) -> None:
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
    space = {0: b, 3: h, 4: w} if isinstance(module, FastExport) else {0: b, 2: h, 3: w}
    dims = {"features": space, "frame": {0: b}, "states": {0: b, 1: k}, "obs": {0: b}}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        program = torch.onnx.export(
            Step(), example, dynamo=True, dynamic_shapes=dims, verbose=False, optimize=False,
            input_names=["features", "frame", "states", "observation"],
            output_names=["log_likelihood"],
        )  # fmt: skip
    with atomic_path(path) as tmp:
        # dynamo=True always returns a program (the stub's None is the legacy exporter's).
        program.save(str(tmp))  # type: ignore[union-attr]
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
            module = export_module(twin, text, trace=False)
            features, frame = module.map_features(*check_maps.as_batch().values())
            _save_onnx(module, scratch, text, (features, frame, states, observation))
        else:
            with _jit_quietly():
                scripted = torch.jit.script(export_module(twin, text, trace=True))
            with atomic_path(scratch) as tmp, _jit_quietly():
                torch.jit.save(scripted, str(tmp), _extra_files={METADATA_FILE: text})
        if maps is not None:
            check_export(twin, scratch, maps, states, observation, atol)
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
        if not zipfile.is_zipfile(path):  # a TorchScript file is a zip archive, ONNX is not
            import onnx

            props = onnx.load(str(path), load_external_data=False).metadata_props
            text = next((p.value for p in props if p.key == METADATA_FILE), "")
        else:
            extra = {METADATA_FILE: ""}
            with _jit_quietly():
                torch.jit.load(str(path), map_location="cpu", _extra_files=extra)
            text = extra[METADATA_FILE]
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
    """The largest |log-likelihood difference| of the file at ``path`` from the eager model
    (:func:`eager_log_likelihood`) on ``maps``, ``states`` (B, K, 3), ``observation``.

    TorchScript: its one call and its two steps (``map_features``, ``log_likelihood``);
    ONNX: its graph in onnxruntime on :func:`map_features`. A difference above ``atol``
    (or not finite) raises :class:`~pfnets.errors.PfnetsError`.
    """
    ref = eager_log_likelihood(model, maps, states, observation)
    if load_metadata(path)["file_format"] == "onnx":
        session = _onnx_session(path)
        feed = [*map_features(model, maps), states.float(), observation.float()]
        names = [i.name for i in session.get_inputs()]
        got = session.run(None, {n: t.numpy() for n, t in zip(names, feed, strict=True)})[0]
        outs = [torch.from_numpy(np.asarray(got))]
    else:
        with _jit_quietly():
            m = torch.jit.load(str(path), map_location="cpu")
        with torch.no_grad():
            maps_in = (maps.map, maps.size, maps.resolution, maps.origin)
            features, frame = m.map_features(*maps_in)
            stepped = m.log_likelihood(features, frame, states, observation)
            outs = [m(*maps_in, states, observation), stepped]
    diff = max(_max_abs_diff(got, ref) for got in outs)
    if not diff <= atol:
        raise PfnetsError(f"{path}: differs from the eager model by {diff:.3g} > {atol:g}")
    return diff


def example_maps(
    batch: int = 2,
    height: int = 100,
    width: int = 120,
    resolution: float = MapConfig.resolution,
    channels: int = 1,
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

    Exports the model (a shipped name or a file) to ``out`` (verified on
    :func:`example_maps`); ``check`` measures the file on them at K = ``particles`` and 7.
    Returns ``path``, ``format``, ``metadata`` (the sidecar), ``variant``, ``sensor``
    and, with ``check``, ``max_abs_diff`` {K: difference}.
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
