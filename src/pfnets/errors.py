"""The error types of pfnets: every one names the value and what was expected.

Library code raises these (never a bare assert, never a message naming a
command-line flag); :mod:`pfnets.cli` adds the flag when it reports one. All
derive from :class:`PfnetsError`, itself a ``ValueError``, so callers that
catch ``ValueError`` keep working.
"""

from __future__ import annotations

import numbers
import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import torch

__all__ = [
    "PfnetsError",
    "ConfigError",
    "DatasetError",
    "ModelFileError",
    "MapFileError",
    "LogFileError",
    "ShapeError",
    "InputTypeError",
    "check_count",
    "check_shape",
]


class PfnetsError(ValueError):
    """Base of pfnets' errors: a bad value, file or setting, named in the message."""


class ConfigError(PfnetsError):
    """A bad config key or value; the message names the key and what was expected."""


class DatasetError(PfnetsError):
    """A dataset file that is missing, truncated, foreign or inconsistent; names the file."""


class ModelFileError(PfnetsError):
    """A model file that is missing, foreign, of an unknown kind or version; names the file."""


class MapFileError(PfnetsError):
    """A map file (ROS map_server YAML or its image) that is missing or malformed; names
    the file (and the YAML field or the line)."""


class LogFileError(PfnetsError):
    """A robot log (CARMEN) that is missing or malformed; names the file and the line."""


class ShapeError(PfnetsError):
    """An array or tensor argument of the wrong shape (or dtype); the message names the
    argument, the expected shape in the project's letters (B, K, T, D, H, W) and the
    actual one: ``states: expected (B, K, 3), got (2, 5)``."""


class InputTypeError(PfnetsError, TypeError):
    """An argument of the wrong type (a NumPy array where a tensor is expected, an integer
    dtype where floats are); also a :class:`TypeError`, as Python's own type checks are."""


def check_count(name: str, value: int, minimum: int = 1) -> int:
    """``value`` if it is an integer >= ``minimum``, else a :class:`ConfigError` naming
    ``name``: the one check of every count (particles, steps, batch size, workers), so the
    same bad count is the same error wherever it is given."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise ConfigError(f"{name}: expected an integer >= {minimum}, got {value!r}")
    return value


def check_shape(name: str, tensor: torch.Tensor, expected: Sequence[int | None], what: str) -> None:
    """Raise ``ShapeError`` unless ``tensor`` has ``expected`` shape (``None`` matches any size).

    ``what`` names the axes, e.g. ``"(B, K, D)"``; the message carries both shapes. A
    non-tensor raises ``InputTypeError``.
    """
    # torch is not imported here: a tensor argument means torch is loaded already, and
    # processes that never use it (dataset generation's workers) skip its import (~2 s).
    torch = sys.modules.get("torch")
    if torch is None or not isinstance(tensor, torch.Tensor):
        raise InputTypeError(
            f"expected {name} to be a torch.Tensor {what}, got {type(tensor).__name__}"
        )
    shape = tuple(tensor.shape)
    if len(shape) != len(expected) or any(
        e is not None and e != s for e, s in zip(expected, shape, strict=False)
    ):
        want = "(" + ", ".join("*" if e is None else str(e) for e in expected) + ")"
        raise ShapeError(f"expected {name} of shape {what} = {want}, got {shape}")
