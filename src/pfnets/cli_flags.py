"""The words of the ``pfnets`` command's flags, for :mod:`pfnets.cli`: argparse types that
check a flag's text before any work starts, the names and defaults its help lists, and
the sorting of ``key=value`` items by the config each key belongs to.

The names (tasks, splits, models, ...) and the defaults are read from the modules that
own them, and only when help is shown or a flag is checked: building the parser imports
neither torch nor numba. The types name no flag: argparse prefixes their message with
``argument --flag:``.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import importlib
import inspect
import os
import tempfile
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any, TypeVar

from pfnets.errors import ConfigError

T = TypeVar("T")


def attribute(module: str, name: str) -> Any:
    """``module.name``, imported now."""
    return getattr(importlib.import_module(module), name)


class Owned(Sequence[str]):
    """Names another module defines, computed when first read: argparse reads them as
    ``choices``, ``str()`` lists them in help text (``none`` when there are none)."""

    def __init__(self, load: Callable[[], Iterable[str]]) -> None:
        self.load = load

    @functools.cached_property
    def names(self) -> tuple[str, ...]:
        return tuple(self.load())

    # Sequence also declares a slice overload; argparse only ever indexes with an int.
    def __getitem__(self, index: int) -> str:  # type: ignore[override]
        return self.names[index]

    def __len__(self) -> int:
        return len(self.names)

    def __str__(self) -> str:
        return ", ".join(self.names) or "none"


def names_of(module: str, name: str) -> Owned:
    """The names ``module.name`` holds (or returns, when it is a function)."""

    def load() -> Iterable[str]:
        value = attribute(module, name)
        return value() if callable(value) else value

    return Owned(load)


def _shipped_that(accepts: Callable[[Any], bool]) -> Owned:
    """The shipped models' names that ``accepts`` (given a ShippedModel) takes."""
    return Owned(lambda: [m.name for m in attribute("pfnets.shipped", "shipped_models")().values()
                          if accepts(m)])  # fmt: skip


def _is_pfnet(kind: str) -> bool:
    from pfnets.localization import PFNetBase, model_class

    return issubclass(model_class(kind), PFNetBase)


def _is_laser_pfnet(model: Any) -> bool:
    """A LIDAR PF-net: the learned model ``localize_log`` and ``finetune_log`` take."""
    from pfnets.localization import reads_one_scan

    return reads_one_scan(model.sensors) and _is_pfnet(model.kind)


def _is_exportable(model: Any) -> bool:
    """What ``export_observation_model`` takes (a PF-net it does not refuse)."""
    from pfnets.export.observation import export_refusal

    return _is_pfnet(model.kind) and export_refusal(model.config) is None


def _scan_filters() -> tuple[str, ...]:
    """The kinds used as built that filter a laser scan (ClassicalConfig's kinds)."""
    from pfnets.localization import scan_filter_kinds

    return scan_filter_kinds()


TASKS = names_of("pfnets.data.beliefs", "TASKS")
SPLITS = names_of("pfnets.data.config", "SPLITS")
PRESETS = names_of("pfnets.data.config", "PRESETS")
DEVICES = names_of("pfnets.runtime", "DEVICES")
SHIPPED_MODELS = names_of("pfnets.shipped", "shipped_names")
BUILT_KINDS = names_of("pfnets.localization.model", "built_kinds")
LASER_MODELS = _shipped_that(_is_laser_pfnet)
EXPORTABLE_MODELS = _shipped_that(_is_exportable)
SCAN_FILTERS = Owned(_scan_filters)


# ----------------------------------------------------------------------- defaults


def default_of(owner: Any, name: str) -> Any:
    """The default of ``name`` in ``owner``: a dataclass's field or a function's parameter."""
    if dataclasses.is_dataclass(owner):
        return next(f.default for f in dataclasses.fields(owner) if f.name == name)
    return inspect.signature(owner).parameters[name].default


def words(value: Any, joiner: str = ",") -> str:
    """A value as help shows it: ``60,5`` for a tuple (``joiner`` between), ``none`` for None."""
    if isinstance(value, tuple):
        return joiner.join(words(v) for v in value)
    if isinstance(value, float):
        return f"{value:g}"
    return "none" if value is None else str(value)


class Shown:
    """Help text computed when help is shown."""

    def __init__(self, compute: Callable[[], str]) -> None:
        self.compute = compute

    def __str__(self) -> str:
        return self.compute()


def defaults_of(module: str, owner: str) -> Callable[..., Shown]:
    """``(name, joiner=",")`` -> the default of ``module.owner``'s ``name``, as help shows it."""
    return lambda name, joiner=",": Shown(
        lambda: words(default_of(attribute(module, owner), name), joiner)
    )


EVAL = defaults_of("pfnets.evaluate", "EvalConfig")
LOCALIZE = defaults_of("pfnets.robot.log_localization", "LocalizeConfig")
FINETUNE = defaults_of("pfnets.robot.log_finetune", "FinetuneConfig")
TEACHER = defaults_of("pfnets.robot.log_teacher", "TeacherConfig")
MAPPING = defaults_of("pfnets.robot.log_mapping", "MappingConfig")
GENERATE = defaults_of("pfnets.data.generate", "generate_dataset")
DEMO = defaults_of("pfnets.demo", "run_demo")
CLASSICAL = defaults_of("pfnets.localization", "ClassicalConfig")
WRITE_MAP = defaults_of("pfnets.io", "write_ros_map")
FINETUNE_LOG = defaults_of("pfnets.robot.log_finetune", "finetune_log")


def per_task(name: str) -> Shown:
    """The paper's value of EvalConfig's ``name`` for each task."""

    def compute() -> str:
        tasks = attribute("pfnets.evaluate", "TASK_DEFAULTS").items()
        return "per task: " + ", ".join(f"{t} {words(values[name])}" for t, values in tasks)

    return Shown(compute)


def by_init(prop: str, then: object = "") -> Shown:
    """LocalizeConfig's ``prop`` (a property) for each ``--init``, then ``then``."""

    def compute() -> str:
        config = attribute("pfnets.robot.log_localization", "LocalizeConfig")
        values = (f"{words(getattr(config(init=i), prop))} {i}" for i in ("tracking", "global"))
        return "; ".join(values) + str(then)

    return Shown(compute)


def localize_particles() -> Shown:
    """LocalizeConfig's K for each ``--init``, and what a global run thins its belief to."""
    thinned = Shown(lambda: f", thinned to {LOCALIZE('shrink_to')} once the belief has gathered")
    return by_init("particle_count", thinned)


def score_start() -> Shown:
    """Where a localization is scored from when LocalizeConfig's score_from is None (its
    default): scan 0, or past the scans a fine-tuned model was trained on."""
    return Shown(lambda: "0, or for a model fine-tuned on this log the first scan it was not "
                 "trained on")  # fmt: skip


def recovery_rates() -> Shown:
    """ClassicalConfig's rates of AMCL's recovery (alpha_slow, alpha_fast)."""
    return Shown(lambda: f"{CLASSICAL('alpha_slow')}, {CLASSICAL('alpha_fast')}")


def resolutions() -> Shown:
    """MappingConfig's resolution and the range it takes."""
    mapping = "pfnets.robot.log_mapping"
    return Shown(lambda: "{}; from {} to {}".format(
        MAPPING("resolution"), *attribute(mapping, "RESOLUTIONS")))  # fmt: skip


# ------------------------------------------------------------------ key=value items


def fields_of(config: type) -> tuple[str, ...]:
    """The field names of the dataclass ``config``."""
    return tuple(f.name for f in dataclasses.fields(config))


def split_overrides(items: Sequence[str], *configs: type) -> tuple[list[str], ...]:
    """``key=value`` items sorted by the config (a dataclass) each key belongs to: one list
    per config; a key of none of them is a ConfigError listing every config's keys."""
    keys = [set(fields_of(c)) for c in configs]
    out: tuple[list[str], ...] = tuple([] for _ in configs)
    for item in items:
        key = item.split("=", 1)[0].strip()
        owner = next((i for i, names in enumerate(keys) if key.split(".")[0] in names), None)
        if owner is None and "=" in item:
            valid = "; ".join(
                f"{c.__name__}: {sorted(k)}" for c, k in zip(configs, keys, strict=True)
            )
            raise ConfigError(f"unknown config key {key!r}; valid keys: {valid}")
        out[owner or 0].append(item)  # an item without '=' is reported by apply_overrides
    return out


# -------------------------------------------------------------------------- types


class Off:
    """``off`` as a flag's value: the setting switched off (None), unlike a flag not given."""


OFF = Off()


def integer(minimum: int) -> Callable[[str], int]:
    """An argparse type: an integer >= ``minimum``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {value}")
        return value

    return parse


def number(bound: str = "") -> Callable[[str], float]:
    """An argparse type: a number, ``"> 0"`` or ``">= 0"`` when ``bound`` says so."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if bound and not (value > 0 if bound == "> 0" else value >= 0):
            raise argparse.ArgumentTypeError(f"expected a number {bound}, got {value}")
        return value

    return parse


def off_or(parse: Callable[[str], T]) -> Callable[[str], T | Off]:
    """An argparse type: ``off`` (:data:`OFF`) or what ``parse`` reads."""
    return lambda text: OFF if text.strip().lower() == "off" else parse(text)


def drop_scans(text: str) -> tuple[float, int]:
    """An argparse type: ``DROP,SCANS`` (a number > 0, an integer >= 1)."""
    drop, comma, scans = text.partition(",")
    if not comma:
        raise argparse.ArgumentTypeError(f"expected DROP,SCANS (e.g. 60,5) or off, got {text!r}")
    return number("> 0")(drop), integer(1)(scans)


def views(text: str) -> tuple[float, ...] | None:
    """An argparse type: ``auto`` (None), ``ahead`` ((0,)) or heading offsets in degrees."""
    word = text.strip().lower()
    if word in ("auto", "ahead"):
        return None if word == "auto" else (0.0,)
    try:
        return tuple(float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected auto, ahead or degrees like 60,0,-60, got {text!r}"
        ) from None


def numbers(text: str) -> tuple[float, ...]:
    """An argparse type: numbers > 0, comma-separated."""
    return tuple(number("> 0")(x) for x in text.split(","))


def share(text: str) -> float:
    """An argparse type: a share in [0, 1)."""
    value = number(">= 0")(text)
    if not value < 1:
        raise argparse.ArgumentTypeError(f"expected a share in [0, 1), got {value}")
    return value


def shard(text: str) -> tuple[int, int]:
    """An argparse type: ``I/N`` (:func:`pfnets.data.generate.parse_shard`)."""
    try:
        parsed: tuple[int, int] = attribute("pfnets.data.generate", "parse_shard")(text)
    except ConfigError as e:
        raise argparse.ArgumentTypeError(str(e).removeprefix("--shard: ")) from None
    return parsed


def writable_output(text: str, directory: bool) -> str:
    """``text`` when pfnets can write there: a directory (``directory``) or a file.

    Checked before any work starts, by creating (and removing) a probe directory in
    the nearest folder that exists: every pfnets file is written to a temporary name
    beside its target and renamed, so that folder's permission is what counts.
    Raises ConfigError naming the path otherwise.
    """
    path = Path(text)
    if path.exists() and path.is_dir() != directory:
        found = "exists and is not a directory" if directory else "is a directory, not a file"
        raise ConfigError(f"out: {text} {found}")
    existing = path if directory else path.parent
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise ConfigError(f"out: {text} cannot be created: {existing} is not a directory")
    try:
        probe = tempfile.mkdtemp(prefix=".pfnets-probe-", dir=existing)
    except OSError as e:
        raise ConfigError(f"out: {text} cannot be created ({existing}: {e.strerror})") from None
    os.rmdir(probe)
    return text


def output(directory: bool) -> Callable[[str], str]:
    """An argparse type: a path pfnets can write (see :func:`writable_output`)."""

    def parse(text: str) -> str:
        try:
            return writable_output(text, directory)
        except ConfigError as e:
            raise argparse.ArgumentTypeError(str(e).removeprefix("out: ")) from None

    return parse
