"""Errors: every value check in the library raises a typed error of :mod:`pfnets.errors`,
and the same check raises the same type wherever it is made."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from pfnets.errors import ConfigError, InputTypeError, PfnetsError, ShapeError, check_count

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
