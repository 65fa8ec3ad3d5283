"""The registry of trainers: a training config's ``kind`` -> its config class and trainer.

A trainer registers itself on the config classes it runs (``@register_trainer(A, B)``
on the trainer function): the key is the class's ``kind`` default, or None for a
config without a ``kind`` field (:class:`~pfnets.training.config.TrainConfig`:
end to end through the filter). ``pfnets train`` reads the kind of the config it
is given (:func:`config_kind`) and runs what :func:`trainer_for` answers. Every
trainer is called as ``run(config, out, resume=..., progress=..., resume_overrides=...)``
and returns a summary with ``epoch``, ``global_step`` and ``elapsed_s``.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

import yaml

from pfnets.errors import ConfigError

__all__ = ["Trainer", "config_kind", "register_trainer", "trainer_for", "trainer_kinds"]

#: A trainer: ``run(config, out, resume=False, progress=True, resume_overrides=())``.
Trainer = Callable[..., dict[str, Any]]
T = TypeVar("T", bound=Trainer)

_TRAINERS: dict[str | None, tuple[type[Any], Trainer]] = {}


def register_trainer(*config_classes: type[Any]) -> Callable[[T], T]:
    """Decorator of a trainer function: it runs the configs of ``config_classes``, each
    registered under its ``kind`` default (None without a ``kind`` field)."""

    def register(run: T) -> T:
        for cls in config_classes:
            kind = getattr(cls, "kind", None)
            known = _TRAINERS.get(kind)
            if known is not None and known != (cls, run):
                raise ConfigError(f"trainer kind {kind!r} is already registered by {known[0]}")
            _TRAINERS[kind] = (cls, run)
        return run

    return register


def trainer_kinds() -> tuple[str, ...]:
    """The registered ``kind`` values, sorted (the end-to-end trainer, kind None, aside)."""
    return tuple(sorted(k for k in _TRAINERS if k is not None))


def trainer_for(kind: str | None) -> tuple[type[Any], Trainer]:
    """The config class and trainer of ``kind`` (None: end to end); an unknown kind is a
    one-line error that lists the known ones."""
    if kind not in _TRAINERS:
        raise ConfigError(
            f"kind: expected one of {list(trainer_kinds())} (or none: end to end), got {kind!r}"
        )
    return _TRAINERS[kind]


def config_kind(
    config: str | Path | None, resumed: str | Path | None, overrides: Sequence[str] = ()
) -> str | None:
    """The ``kind`` of the training config ``pfnets train`` is given: a ``kind=`` override,
    else the YAML file ``config``'s top-level ``kind``, else (resuming) that of the run
    directory's ``config.json``; None when there is none (end to end)."""
    for item in overrides:
        key, _, value = item.partition("=")
        if key.strip() == "kind":
            return value.strip()
    data: Any = None
    try:
        if config is not None:
            data = yaml.safe_load(Path(config).read_text())
        elif resumed is not None:
            data = json.loads((Path(resumed) / "config.json").read_text())
    except (OSError, ValueError, yaml.YAMLError):
        return None  # the config's loader names the file and what is wrong with it
    kind = data.get("kind") if isinstance(data, dict) else None
    return kind if isinstance(kind, str) else None
