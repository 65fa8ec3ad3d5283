"""``pfnets.training``: train a localization model, by role.

- :mod:`~pfnets.training.trainers`: the registry of trainers, a training config's
  ``kind`` -> its config class and trainer (:func:`trainer_for`; ``pfnets train``).
- :mod:`~pfnets.training.engine`: the epoch engine of the trainers that take one
  optimizer step per batch (:func:`run_epochs`, the cosine learning rate).
- :mod:`~pfnets.training.config`: :class:`TrainConfig`, end to end through the
  filter, the paper's recipe by default (``docs/training.md``); :class:`LSTMTrainConfig`
  (``kind: lstm-net``) and :class:`HFTrainConfig` (``kind: hf-net``), the same for the
  LSTM and HF network baselines.
- :mod:`~pfnets.training.objectives`: the objectives, registered by name with one
  signature (``pose_mse``, the paper's eq. 9; ``mixture_nll``).
- :mod:`~pfnets.training.step`: one batch in truncated-BPTT segments
  (:func:`run_batch`), the step that ``pfnets bench`` times.
- :mod:`~pfnets.training.checkpoints`: the run directory's files (checkpoint,
  exported model, logs, config), all written atomically.
- :mod:`~pfnets.training.loop`: :func:`train`, a whole filter of any kind end to
  end, resumable exactly.
- :mod:`~pfnets.training.frames`: :func:`train_frames`, an observation model per
  frame with its config's loss (ray NLL: ``kind: floorplan-depth``; NCE against
  candidate poses: ``kind: pfnet-frames``), on the engine;
  :mod:`~pfnets.training.scoring`: the NCE loss's pieces (also the log fine-tuning's).
"""

from pfnets.training.checkpoints import RunFiles, RunState, resumed_config
from pfnets.training.config import RESUMABLE_KEYS, HFTrainConfig, LSTMTrainConfig, TrainConfig
from pfnets.training.engine import EpochPlan, cosine_lr, run_epochs
from pfnets.training.frames import FrameTrainConfig, PFNetFrameConfig, train_frames
from pfnets.training.loop import build_model, evaluate_loss, model_kind, train
from pfnets.training.objectives import (
    ObjectiveContext,
    get_objective,
    objective_names,
    parse_objectives,
    register_objective,
    total_objective,
)
from pfnets.training.step import initial_states, optimizer_step, run_batch, train_settings
from pfnets.training.trainers import config_kind, register_trainer, trainer_for, trainer_kinds

__all__ = [
    "EpochPlan",
    "FrameTrainConfig",
    "HFTrainConfig",
    "LSTMTrainConfig",
    "PFNetFrameConfig",
    "RESUMABLE_KEYS",
    "RunFiles",
    "RunState",
    "ObjectiveContext",
    "TrainConfig",
    "build_model",
    "config_kind",
    "cosine_lr",
    "evaluate_loss",
    "get_objective",
    "initial_states",
    "model_kind",
    "objective_names",
    "optimizer_step",
    "parse_objectives",
    "register_objective",
    "register_trainer",
    "resumed_config",
    "run_batch",
    "run_epochs",
    "total_objective",
    "train",
    "train_frames",
    "train_settings",
    "trainer_for",
    "trainer_kinds",
]
