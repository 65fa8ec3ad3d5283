"""The export files' formats and the metadata JSON every export holds (``docs/export.md``)."""

from __future__ import annotations

import contextlib
import json
import warnings
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch

import pfnets
from pfnets.errors import ConfigError, ModelFileError
from pfnets.localization import FastPFNetObservation, MapBatch, PFNetObservation
from pfnets.localization import pfnet_core as core
from pfnets.localization.observations import IMAGE_SIZE
from pfnets.localization.pfnet_export import SENSOR_UNITS
from pfnets.world.house_maps import MapConfig

__all__ = [
    "EXPORT_FORMAT", "EXPORT_VERSION", "METADATA_FILE", "FORMATS", "export_format",
    "metadata_json", "load_metadata", "jit_quietly",
]  # fmt: skip

EXPORT_FORMAT = "pfnets.export.observation"
EXPORT_VERSION = 1
#: Name of the metadata JSON inside the file (TorchScript ``_extra_files``, ONNX
#: ``metadata_props``); also written beside it as ``<file>.json``.
METADATA_FILE = "pfnets_export.json"
#: Export format -> its file suffix.
FORMATS = {"torchscript": ".pt", "onnx": ".onnx"}


@contextlib.contextmanager
def jit_quietly() -> Iterator[None]:
    """Silence torch.jit's deprecation warnings (torch >= 2.13 points to torch.export,
    which cannot capture this model's value-dependent shapes: the warning is known)."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", r".*torch\.jit", DeprecationWarning)
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        yield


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


def metadata_json(
    obs: PFNetObservation | FastPFNetObservation,
    maps: MapBatch | None,
    source: str | None,
    fmt: str,
) -> str:
    """What a robot needs to know to feed the exported model, as JSON (``docs/export.md``)."""
    c, fast = obs.config, isinstance(obs, FastPFNetObservation)
    units = SENSOR_UNITS[c.sensor]
    features = (
        f"(B, 8, {c.orientation_bins + 1}, P, P) feature volume; frame (B, 3): lattice "
        "centre x m, y m, cell m"
        if fast
        else f"(B, {c.map_channel_count}, H, W) prepared map (+1 wall, -1 free, 0 outside); "
        "frame (B, 3): origin x m, y m, resolution m/pixel"
    )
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
            "map": f"(B, {c.map_channel_count}, H, W) float, "
            f"1 = {'/'.join(c.dataset_map_channels)}, "
            "0 = free; row 0 is the bottom (lowest y), zero-padded on top and right",
            "map_size": "(B, 2) int64, the valid (H, W) pixels of each map",
            "map_resolution": "(B,) float, metres per pixel",
            "map_origin": "(B, 2) float, metres: world (x, y) of pixel (0, 0)'s lower-left corner",
            "states": "(B, K, 3) float: particle poses x m, y m, theta rad (world frame), any K",
            "observation": f"(B, {c.observation_channels}, {IMAGE_SIZE}, {IMAGE_SIZE}) {units}",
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
            with jit_quietly():
                torch.jit.load(str(path), map_location="cpu", _extra_files=extra)
            text = extra[METADATA_FILE]
    except Exception as e:  # torch and onnx raise several types for a missing or foreign file
        raise ModelFileError(f"{path}: not an export file ({str(e).splitlines()[0]})") from None
    if not text:
        raise ModelFileError(f"{path}: not a pfnets observation-model export (no metadata)")
    return json.loads(text)
