"""Errors: every value check in the library raises a typed error of :mod:`pfnets.errors`,
and the same check raises the same type wherever it is made."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from pfnets.errors import (
    ConfigError,
    InputTypeError,
    PfnetsError,
    ShapeError,
    check_count,
    check_shape,
)

SRC = Path(__file__).resolve().parents[1] / "src" / "pfnets"

#: Built-in exceptions that a value check must not raise directly (a pfnets error is a
#: ValueError subclass, so callers catching ValueError keep working).
UNTYPED = {"ValueError", "TypeError", "KeyError", "AssertionError"}


def _raised_name(node: ast.Raise) -> str | None:
    exc = node.exc
    if isinstance(exc, ast.Call):
        exc = exc.func
    return exc.id if isinstance(exc, ast.Name) else None


def _is_control_flow(node: ast.Raise) -> bool:
    """A bare ``raise ValueError`` (no message): a jump to the handler of its ``try``,
    which raises the typed error, not a check of its own."""
    return isinstance(node.exc, ast.Name)


def test_no_untyped_raises_or_asserts_in_src():
    bad = []
    for path in sorted(SRC.rglob("*.py")):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            where = f"{path.relative_to(SRC)}:{getattr(node, 'lineno', 0)}"
            if isinstance(node, ast.Assert):
                bad.append(f"{where} assert (vanishes under python -O)")
            elif isinstance(node, ast.Raise) and _raised_name(node) in UNTYPED:
                if not _is_control_flow(node):
                    bad.append(f"{where} raise {_raised_name(node)}")
    assert not bad, "untyped value checks (use pfnets.errors):\n" + "\n".join(bad)


def test_errors_are_value_errors():
    for t in (ConfigError, ShapeError, InputTypeError):
        assert issubclass(t, PfnetsError) and issubclass(t, ValueError)
    assert issubclass(InputTypeError, TypeError)


@pytest.mark.parametrize("bad", [0, -5, 1.5, "3", True, None])
def test_check_count_refuses(bad):
    with pytest.raises(ConfigError, match=r"particles: expected an integer >= 1"):
        check_count("particles", bad)


def test_check_count_accepts_numpy_integers():
    import numpy as np

    assert check_count("steps", np.int64(3)) == 3
    assert check_count("workers", 0, minimum=0) == 0


# --------------------------------------------- each kind of check raises its own type


def test_shape_checks_raise_shape_error_naming_argument_and_shapes():
    import torch

    from pfnets.filtering import Belief

    with pytest.raises(ShapeError, match=r"^expected states of shape \(B, K, 3\) = \(2, \*, 3\), "
                       r"got \(2, 5\)$"):  # fmt: skip
        check_shape("states", torch.zeros(2, 5), (2, None, 3), "(B, K, 3)")
    with pytest.raises(ShapeError, match="K=0"):
        Belief(torch.zeros(2, 0, 3))


def test_type_checks_raise_input_type_error():
    import numpy as np
    import torch

    from pfnets.filtering import Belief

    with pytest.raises(
        InputTypeError, match=r"states to be a torch\.Tensor \(B, K, D\), got ndarray"
    ):
        Belief(np.zeros((2, 4, 3)))
    with pytest.raises(InputTypeError, match="floating-point states, got torch.int64"):
        Belief(torch.zeros(2, 4, 3, dtype=torch.int64))


def test_missing_dict_keys_are_config_errors_not_key_errors():
    import torch

    from pfnets.localization import MapBatch, encode_observation

    with pytest.raises(ConfigError, match=r"batch has no \['map_origin'\]"):
        MapBatch.from_batch({"map": torch.zeros(1, 1, 4, 4)} | {
            "map_size": torch.tensor([[4, 4]]), "map_resolution": torch.tensor([0.1])})  # fmt: skip
    with pytest.raises(ConfigError, match=r"needs observation\['depth'\], got keys \['rgb'\]"):
        encode_observation("depth", {"rgb": torch.zeros(1, 3, 56, 56)})


def test_counts_and_settings_are_config_errors():
    from pfnets.data.cache import ProcessCache
    from pfnets.filtering.numpy_belief import systematic
    from pfnets.filtering.recovery import KLDSampling
    from pfnets.filtering.resampling import Systematic
    from pfnets.localization import PFNetConfig

    with pytest.raises(ConfigError, match=r"^orientation_bins: expected an integer >= 1, got 0$"):
        PFNetConfig(orientation_bins=0)
    with pytest.raises(ConfigError, match=r"^chunk_size: expected an integer >= 1, got 0$"):
        PFNetConfig(chunk_size=0)
    with pytest.raises(ConfigError, match=r"^capacity: expected an integer >= 0, got -1$"):
        ProcessCache(capacity=-1)
    with pytest.raises(ConfigError, match=r"^offset: expected a number in \[0, 1\), got 1\.0$"):
        systematic(__import__("numpy").zeros(3), 1.0, 3)
    with pytest.raises(ConfigError, match=r"^min_particles: expected an integer >= 1, got 0$"):
        KLDSampling(Systematic(), (0.5, 0.5), min_particles=0)
    with pytest.raises(ConfigError, match=r"lidar_fov_deg in \(0, 360\], got 10\.0, 10\.0, 400$"):
        PFNetConfig(lidar_fov_deg=400)


def test_degenerate_beliefs_are_pfnets_errors():
    import torch

    from pfnets.filtering import DegenerateBeliefError
    from pfnets.filtering.belief import normalize_log_weights

    assert issubclass(DegenerateBeliefError, PfnetsError)
    with pytest.raises(PfnetsError, match="all log-weights are -inf"):
        normalize_log_weights(torch.full((1, 3), float("-inf")))


def test_config_messages_carry_the_values():
    from pfnets.robot.log_mapping import MappingConfig
    from pfnets.world.motion import MotionConfig
    from pfnets.world.sensors import SensorConfig

    # image_size 0 was a ZeroDivisionError in the render_size check.
    with pytest.raises(ConfigError, match=r"^image_size: expected an integer >= 1, got 0$"):
        SensorConfig(image_size=0)
    with pytest.raises(ConfigError, match=r"^lidar_beams: expected an integer >= 1, got 0$"):
        SensorConfig(lidar_beams=0)
    with pytest.raises(ConfigError, match=r"got 0\.6, 0\.5$"):
        MappingConfig(free_thresh=0.6, occupied_thresh=0.5)
    with pytest.raises(ConfigError, match=r"forward_min <= forward_max, got 0\.5, 0\.2$"):
        MotionConfig(forward_min=0.5, forward_max=0.2)
