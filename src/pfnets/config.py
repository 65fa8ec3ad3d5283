"""Configs as frozen dataclasses: to and from plain dicts, YAML files and ``key=value`` overrides.

One mechanism serves every config in the project (datasets, training): a
nested dataclass is addressed with dotted keys (``train.houses=10``,
``sensor.image_size=64``), values are parsed by the field's declared type, and
an unknown key or a value of the wrong type is a one-line error naming the key.
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from collections.abc import Iterable
from pathlib import Path
from typing import Any, TypeVar

import yaml

from pfnets.errors import ConfigError

__all__ = ["ConfigError", "to_dict", "from_dict", "apply_overrides", "load_yaml", "to_json"]

C = TypeVar("C")


def to_dict(config: Any) -> dict[str, Any]:
    """A nested plain dict of a dataclass (tuples become lists)."""
    return json.loads(to_json(config))


def to_json(config: Any) -> str:
    """Canonical JSON of a dataclass config: sorted keys, no spaces (stable bytes)."""
    return json.dumps(dataclasses.asdict(config), sort_keys=True, separators=(",", ":"))


def _convert(value: Any, annotation: Any, key: str) -> Any:
    """Coerce ``value`` (from YAML/JSON or a command-line string) to ``annotation``."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if isinstance(annotation, type) and dataclasses.is_dataclass(annotation):
        if not isinstance(value, dict):
            raise ConfigError(f"{key}: expected a mapping for {annotation.__name__}, got {value!r}")
        return from_dict(annotation, value, prefix=key + ".")
    if origin in (typing.Union, types.UnionType):
        if value is None or (isinstance(value, str) and value.lower() in ("none", "null")):
            if type(None) in args:
                return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _convert(value, a, key)
            except ConfigError as e:
                errors.append(str(e))
        raise ConfigError(errors[0] if errors else f"{key}: bad value {value!r}")
    if origin is tuple:
        if isinstance(value, str):
            # key=a,b or key=[a,b] on the command line (YAML's flow list).
            text = value.strip()
            text = text[1:-1] if text.startswith("[") and text.endswith("]") else text
            value = [v.strip() for v in text.split(",") if v.strip() != ""]
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{key}: expected a list, got {value!r}")
        item = args[0] if args else str
        return tuple(_convert(v, item, key) for v in value)
    if annotation is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "1", "yes", "false", "0", "no"):
            return value.lower() in ("true", "1", "yes")
        raise ConfigError(f"{key}: expected true or false, got {value!r}")
    if annotation is int:
        try:
            if isinstance(value, float) and not value.is_integer():
                raise ValueError
            return int(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{key}: expected an integer, got {value!r}") from None
    if annotation is float:
        try:
            return float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{key}: expected a number, got {value!r}") from None
    if annotation is str:
        return str(value)
    return value


def from_dict(cls: type[C], data: dict[str, Any], prefix: str = "") -> C:
    """Build ``cls`` from a (partial) nested dict; missing keys keep their defaults."""
    return _merge(cls(), data, prefix)


def _merge(current: Any, changes: dict[str, Any], prefix: str) -> Any:
    """``current`` (a dataclass instance) with the nested ``changes`` applied."""
    hints = typing.get_type_hints(type(current))
    names = {f.name for f in dataclasses.fields(current)}
    unknown = set(changes) - names
    if unknown:
        raise ConfigError(
            f"unknown config key(s) {sorted(prefix + u for u in unknown)}; "
            f"valid keys under '{prefix.rstrip('.')}': {sorted(names)}"
        )
    kwargs = {}
    for name, value in changes.items():
        annotation = hints[name]
        if dataclasses.is_dataclass(annotation) and isinstance(value, dict):
            kwargs[name] = _merge(getattr(current, name), value, prefix + name + ".")
        else:
            kwargs[name] = _convert(value, annotation, prefix + name)
    try:
        return dataclasses.replace(current, **kwargs)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{prefix.rstrip('.') or 'config'}: {e}") from None


def apply_overrides(config: C, overrides: Iterable[str]) -> C:
    """``config`` with ``key=value`` overrides applied (dotted keys for nested configs)."""
    nested: dict[str, Any] = {}
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"override {item!r}: expected key=value")
        key, value = item.split("=", 1)
        parts = key.strip().split(".")
        node = nested
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ConfigError(f"override {item!r}: {p} is not a config section")
        node[parts[-1]] = value.strip()
    return _merge(config, nested, "") if nested else config


def load_yaml(cls: type[C], path: str | Path, base: C | None = None) -> C:
    """Read a YAML config file onto ``base`` (default ``cls()``)."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found") from None
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML ({str(e).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of config keys at the top level")
    try:
        return _merge(base if base is not None else cls(), data, "")
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None
