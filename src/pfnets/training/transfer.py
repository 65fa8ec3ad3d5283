"""Stages of training: start from other models' weights, keep layers fixed.

A staged recipe (``docs/training.md``) trains PF-net in steps, each its own run of
``pfnets train``: the map side taken from a trained walls-only model, the camera's
front end from a floor-plan-depth model, the observation model per frame, then end
to end. Two settings of both trainers make the steps:

- ``init_from``: model files (or shipped model names) whose weights start the run:
  every tensor whose name and shape match the new model's is copied, in the order
  given (a later source overwrites an earlier one). A floor-plan-depth model's
  network (``net.*``) becomes a PF-net's camera front end (``observation.front_end.*``).
- ``freeze``: PF-net layers kept fixed (:data:`LAYERS`): not given to the optimizer,
  not covered by the L2 penalty, bitwise unchanged by the run.

What each run started from is recorded: the run's ``config.json`` names the
sources, and its model file's ``extra["stages"]`` lists every earlier stage (the
sources' own ``stages``) followed by this one, so a shipped model says how it was made.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import nn

from pfnets.errors import ConfigError
from pfnets.localization import LocalizationModel, open_model

__all__ = [
    "LAYERS",
    "check_layers",
    "check_front_end",
    "transfer_weights",
    "freeze_layers",
    "frozen_to_eval",
    "stage_record",
]

#: The layers ``freeze`` may name (PF-net's; ``joint`` is every joint layer, ``front_end``
#: the camera front end of ``PFNetConfig.front_end``, ``transition`` the learned sigmas).
LAYERS = ("map_branch", "observation_branch", "joint", "dense", "front_end", "transition")

#: A source of another kind -> how its weight names map onto a PF-net's.
_RENAMES = {"floorplan-depth": ("net.", "observation.front_end.")}


def check_layers(layers: Sequence[str], field: str = "freeze") -> tuple[str, ...]:
    """``layers`` if each is one of :data:`LAYERS`, else a one-line ConfigError."""
    bad = [name for name in layers if name not in LAYERS]
    if bad:
        raise ConfigError(f"{field}: unknown layer(s) {bad}; expected names from {list(LAYERS)}")
    return tuple(layers)


def check_front_end(front_end: bool, freeze: Sequence[str]) -> None:
    """A camera front end must be frozen: its predicted scan reaches the observation
    branch through a rasterization that passes no gradient, so training could not
    change it, and its batch normalization would drift in train mode."""
    if front_end and "front_end" not in freeze:
        raise ConfigError(
            "freeze: a model with model.front_end=true must freeze front_end (train the "
            "front end per frame as a floor-plan-depth model and load it with init_from)"
        )


def _layer_of(name: str) -> str | None:
    """The :data:`LAYERS` entry a state-dict key belongs to (None: none of them)."""
    if name.startswith("transition."):
        return "transition"
    parts = name.split(".")
    if parts[0] != "observation" or len(parts) < 2:
        return None
    if parts[1].startswith("joint"):
        return "joint"
    return parts[1] if parts[1] in LAYERS else None


def transfer_weights(model: LocalizationModel, sources: Sequence[str]) -> list[dict[str, Any]]:
    """Copy into ``model`` every tensor of each source model file whose (renamed) name and
    shape match; returns one record per source: its path, kind, the copied names'
    count and layers, and the source's own ``stages``. A source that matches nothing
    raises ConfigError (it was surely not meant)."""
    records: list[dict[str, Any]] = []
    own = model.state_dict()
    for source in sources:
        other = open_model(source)
        extra = other.file_extra
        old, new = _RENAMES.get(other.kind, ("", ""))
        copied: list[str] = []
        with torch.no_grad():
            for key, value in other.state_dict().items():
                name = new + key[len(old) :] if old and key.startswith(old) else key
                if name in own and own[name].shape == value.shape:
                    own[name].copy_(value)
                    copied.append(name)
        if not copied:
            raise ConfigError(
                f"init_from: {source} ({other.kind}) has no weight of this model's names and shapes"
            )
        layers = sorted({_layer_of(n) or n.split(".")[0] for n in copied})
        records.append(
            {
                "source": str(source),
                "kind": other.kind,
                "tensors": len(copied),
                "layers": layers,
                "stages": list(extra.get("stages", [])),
            }
        )
    return records


def freeze_layers(model: nn.Module, layers: Sequence[str]) -> list[nn.Parameter]:
    """Set ``requires_grad=False`` on the parameters of ``layers``; returns the parameters
    left to train (the optimizer's). A named layer the model lacks (``front_end``
    without one), or nothing left to train, raises ConfigError."""
    check_layers(layers)
    frozen: set[str | None] = set()
    trained: list[nn.Parameter] = []
    for name, parameter in model.named_parameters():
        layer = _layer_of(name)
        if layer in layers:
            parameter.requires_grad_(False)
            frozen.add(layer)
        elif parameter.requires_grad:
            trained.append(parameter)
    missing = sorted(set(layers) - frozen)
    if missing:
        raise ConfigError(f"freeze: the model has no layer {missing}")
    if not trained:
        raise ConfigError(f"freeze: {list(layers)} leaves nothing to train")
    return trained


def frozen_to_eval(model: nn.Module, layers: Sequence[str]) -> None:
    """Put the modules of the frozen ``layers`` in eval mode (call after ``model.train()``):
    a frozen front end's batch normalization then uses its stored statistics and
    leaves them unchanged."""
    for name, module in model.named_modules():
        if _layer_of(name + ".") in layers:
            module.eval()


def stage_record(
    trainer: str, sources: list[dict[str, Any]], freeze: Sequence[str], **details: Any
) -> list[dict[str, Any]]:
    """The ``stages`` list of a model file: the sources' earlier stages (in source order),
    then this run (its trainer, what it started from, what it kept fixed, ``details``)."""
    earlier = [stage for s in sources for stage in s["stages"]]
    this = {
        "trainer": trainer,
        "init_from": [{k: s[k] for k in ("source", "kind", "layers")} for s in sources],
        "freeze": list(freeze),
        **details,
    }
    return [*earlier, this]
