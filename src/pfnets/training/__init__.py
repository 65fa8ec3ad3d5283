"""``pfnets.training``: train a localization model end to end through its filter.

- :mod:`~pfnets.training.config`: :class:`TrainConfig`, the paper's recipe by
  default (``docs/training.md``).
- :mod:`~pfnets.training.objectives`: the objectives, registered by name with one
  signature (``pose_mse``, the paper's eq. 9; ``mixture_nll``).
- :mod:`~pfnets.training.step`: one batch in truncated-BPTT segments
  (:func:`run_batch`), the step that ``pfnets bench`` times.
- :mod:`~pfnets.training.checkpoints`: the run directory's files (checkpoint,
  exported model, logs, config), all written atomically.
- :mod:`~pfnets.training.loop`: :func:`train`, resumable exactly.
"""

from pfnets.training.checkpoints import RunFiles, RunState, resumed_config
from pfnets.training.config import RESUMABLE_KEYS, TrainConfig
from pfnets.training.loop import build_model, evaluate_loss, train
from pfnets.training.objectives import (
    ObjectiveContext,
    get_objective,
    objective_names,
    parse_objectives,
    register_objective,
    total_objective,
)
from pfnets.training.step import initial_states, optimizer_step, run_batch, train_settings

__all__ = [
    "RESUMABLE_KEYS",
    "RunFiles",
    "RunState",
    "ObjectiveContext",
    "TrainConfig",
    "build_model",
    "evaluate_loss",
    "get_objective",
    "initial_states",
    "objective_names",
    "optimizer_step",
    "parse_objectives",
    "register_objective",
    "resumed_config",
    "run_batch",
    "total_objective",
    "train",
    "train_settings",
]
