"""Write and check an export of PF-net's observation model (the package's docstring:
:mod:`pfnets.export`)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any, cast

import torch
from torch import Tensor

from pfnets.atomic import atomic_path, atomic_write_text
from pfnets.config import to_dict
from pfnets.errors import PfnetsError
from pfnets.export.files import (
    METADATA_FILE,
    export_format,
    jit_quietly,
    load_metadata,
    metadata_json,
)
from pfnets.localization import (
    IMAGE_SIZE,
    FastPFNetObservation,
    LocalizationModel,
    MapBatch,
    PFNetBase,
    PFNetObservation,
    PFNetObservationBase,
    open_model,
)
from pfnets.localization.pfnet_export import export_module
from pfnets.world.house_maps import MapConfig

__all__ = [
    "EXPORT_SENSORS", "export_refusal", "observation_of", "float32_copy", "map_features",
    "eager_log_likelihood", "export_observation_model", "check_export", "example_maps",
    "example_inputs", "export_main",
]  # fmt: skip

#: Sensors whose encoding the exports hold (LIDAR scan rasterization is not exportable).
EXPORT_SENSORS = ("rgb", "depth", "rgbd")


def export_refusal(config: Mapping[str, Any]) -> str | None:
    """Why a PF-net of model config ``config`` (a dict, as model files and the shipped
    index store it) cannot be exported, or None when it can."""
    if config.get("sensor") not in EXPORT_SENSORS:
        return (
            f"sensor {config.get('sensor')!r} cannot be exported (its scan rasterization is "
            f"not exportable); exportable sensors: {list(EXPORT_SENSORS)}"
        )
    if config.get("front_end") or config.get("observation_scale", 1) != 1:
        return (
            "a PF-net with a camera front end or an observation_scale other than 1 "
            "cannot be exported yet (the export holds the observation branch and joint only)"
        )
    return None


def observation_of(
    model: LocalizationModel | PFNetObservationBase,
) -> PFNetObservation | FastPFNetObservation:
    """The PF-net observation model of ``model`` (a PFNet or its observation model)."""
    if isinstance(model, PFNetBase):
        return cast(PFNetObservation | FastPFNetObservation, model.observation)
    if isinstance(model, (PFNetObservation, FastPFNetObservation)):  # the two variants
        return model
    kind = f" of kind {model.kind!r}" if isinstance(model, LocalizationModel) else ""
    raise PfnetsError(
        f"model: export needs a PF-net (kind 'pfnet' or 'pfnet-fast'), got "
        f"{type(model).__name__}{kind}"
    )


def float32_copy(
    obs: PFNetObservation | FastPFNetObservation,
) -> PFNetObservation | FastPFNetObservation:
    """A float32, eval-mode, gradient-free copy on the torch backend (bf16 off)."""
    twin = type(obs)(replace(obs.config, bf16=False, backend="torch"))
    twin.load_state_dict(obs.state_dict())
    twin = twin.cpu().float().eval()
    twin.requires_grad_(False)
    return twin


def map_features(
    model: LocalizationModel | PFNetObservationBase, maps: MapBatch
) -> tuple[Tensor, Tensor]:
    """``(features, frame)`` of ``maps`` as the export's ``map_features`` computes them
    (what an ONNX file's graph reads): float32, no gradient."""
    module = export_module(float32_copy(observation_of(model)), "", trace=False)
    with torch.no_grad():
        return module.map_features(maps.map, maps.size, maps.resolution, maps.origin)


@torch.no_grad()
def eager_log_likelihood(
    model: LocalizationModel | PFNetObservationBase,
    maps: MapBatch,
    states: Tensor,
    observation: Tensor,
) -> Tensor:
    """The eager model's log-likelihoods (B, K) on the torch backend, float32, no grad:
    the reference an export is checked against."""
    return float32_copy(observation_of(model)).bind(maps)(states.float(), observation)


def _max_abs_diff(got: Tensor, ref: Tensor) -> float:
    if got.shape != ref.shape:
        raise PfnetsError(f"export: output shape {tuple(got.shape)}, eager {tuple(ref.shape)}")
    diff = (got.float().cpu() - ref.float().cpu()).abs().max()
    return float(diff) if bool(torch.isfinite(diff)) else math.inf


def export_observation_model(
    model: LocalizationModel | PFNetObservationBase,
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
    obs = observation_of(model)
    refusal = export_refusal(to_dict(obs.config))
    if refusal is not None:
        raise PfnetsError(f"model: {refusal}")
    if maps is not None and maps.channels != obs.config.map_channel_count:
        raise PfnetsError(
            f"maps: the model reads {obs.config.map_channel_count} map channels "
            f"({obs.config.map_mode}), got {maps.channels}"
        )
    twin = float32_copy(obs)
    text = metadata_json(twin, maps, source, fmt)
    check_maps = maps if maps is not None else example_maps(channels=obs.config.map_channel_count)
    states, observation = example_inputs(twin, check_maps, 8)
    # Written beside the target first, kept only if it agrees with the model.
    scratch = path.with_name(path.name + ".check" + path.suffix)
    try:
        if fmt == "onnx":
            module = export_module(twin, text, trace=False)
            features, frame = module.map_features(*check_maps.as_batch().values())
            from pfnets.export.onnx_graph import save_onnx

            save_onnx(module, scratch, text, (features, frame, states, observation))
        else:
            with jit_quietly():
                scripted = torch.jit.script(export_module(twin, text, trace=True))
            with atomic_path(scratch) as tmp, jit_quietly():
                torch.jit.save(scripted, str(tmp), _extra_files={METADATA_FILE: text})
        if maps is not None:
            check_export(twin, scratch, maps, states, observation, atol)
        scratch.replace(path)
    finally:
        scratch.unlink(missing_ok=True)
    atomic_write_text(path.with_name(path.name + ".json"), text + "\n")
    return path


def check_export(
    model: LocalizationModel | PFNetObservationBase,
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
        from pfnets.export.onnx_graph import run_onnx  # the optional extra, when asked for

        feed = [*map_features(model, maps), states.float(), observation.float()]
        outs = [run_onnx(path, feed)]
    else:
        with jit_quietly():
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
    model: LocalizationModel | PFNetObservationBase,
    maps: MapBatch,
    particles: int,
    generator: torch.Generator | None = None,
) -> tuple[Tensor, Tensor]:
    """Random particle states (B, K, 3) inside each map and a random observation
    (B, C, 56, 56) in the model's sensor units (rgb 0..255, depth 0..depth_max m)."""
    config = observation_of(model).config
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
    fmt = export_format(out, format)  # before loading anything: a bad name fails fast
    model = open_model(model_ref)
    maps = example_maps()
    path = export_observation_model(model, maps, out, fmt, source=model_ref)
    obs = observation_of(model)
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
