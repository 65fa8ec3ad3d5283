"""The ONNX side of the export: the per-step graph written with torch's dynamo exporter,
run with onnxruntime (both in the optional ``export`` extra)."""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from pfnets.atomic import atomic_path
from pfnets.errors import PfnetsError
from pfnets.export.files import METADATA_FILE
from pfnets.localization.pfnet_export import ExportModule, FastExport

__all__ = ["save_onnx", "run_onnx"]


def save_onnx(module: ExportModule, path: Path, text: str, example: tuple[Tensor, ...]) -> None:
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


def _session(path: str | Path) -> Any:
    """An onnxruntime CPU session of the file at ``path``."""
    try:
        import onnxruntime
    except ImportError:
        raise PfnetsError(
            "onnx: onnxruntime is not installed (pip install 'pfnets[export]')"
        ) from None
    return onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])


def run_onnx(path: str | Path, inputs: list[Tensor]) -> Tensor:
    """The graph of the file at ``path`` run in onnxruntime on ``inputs`` (features,
    frame, states, observation): the log-likelihoods (B, K)."""
    session = _session(path)
    names = [i.name for i in session.get_inputs()]
    got = session.run(None, {n: t.numpy() for n, t in zip(names, inputs, strict=True)})[0]
    return torch.from_numpy(np.asarray(got))
