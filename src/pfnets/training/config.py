"""The training config: the paper's recipe by default (``docs/training.md``)."""

from __future__ import annotations

from dataclasses import dataclass, field

from pfnets.errors import ConfigError, check_count
from pfnets.localization import HFNetConfig, LSTMNetConfig, PFNetConfig
from pfnets.runtime import DEVICES
from pfnets.training.distributed import MODES
from pfnets.training.objectives import parse_objectives
from pfnets.training.transfer import check_front_end, check_layers

__all__ = [
    "TrainConfig",
    "LSTMTrainConfig",
    "LSTM_KIND",
    "HFTrainConfig",
    "HF_KIND",
    "RESUMABLE_KEYS",
]

#: Settings that may change when a run is resumed: they decide how long it runs and
#: how it is logged, not what one batch computes, so the run stays the same run.
#: (``epochs=N`` extends a finished run; the lr schedule continues as configured.)
RESUMABLE_KEYS: tuple[str, ...] = (
    "epochs",
    "max_minutes",
    "stop_after_batches",
    "checkpoint_minutes",
    "max_valid_batches",
    "select_every",
    "workers",
    "distributed",
)


@dataclass(frozen=True)
class TrainConfig:
    """Training settings; the defaults are the paper's."""

    #: The model's config; its kind is the one trained (``training.loop.build_model``).
    model: PFNetConfig = field(default_factory=PFNetConfig)
    #: Dataset directory (``pfnets data generate --out``); ``--data`` overrides it.
    data: str = "data/small"
    epochs: int = 12
    #: Trajectories per batch *per rank*: a run on N ranks (torchrun) takes optimizer
    #: steps on global batches of N * batch_size (the torchrun convention).
    batch_size: int = 24
    particles: int = 30
    #: Steps per truncated-BPTT segment (the paper: 4).
    bptt_steps: int = 4
    lr: float = 1e-4
    lr_decay: float = 0.5
    lr_decay_epochs: int = 4
    rmsprop_decay: float = 0.9
    #: L2 penalty 0.5 * l2 * sum(w^2) on the model's kernels.
    l2: float = 4e-6
    #: The objectives and their weights, ``name`` or ``name:weight``
    #: (:mod:`pfnets.training.objectives`): ``pose_mse`` (paper eq. 9), ``mixture_nll``.
    objectives: tuple[str, ...] = ("pose_mse",)
    #: pose_mse: weight of the squared heading error (rad^2) against position (m^2).
    beta: float = 0.36
    #: mixture_nll: the mixture's bandwidths.
    mixture_bandwidth_xy: float = 0.25
    mixture_bandwidth_theta_deg: float = 15.0
    #: obs_nce: negatives per step near the truth and uniform over the map, and the
    #: spread of the near ones.
    nce_near: int = 32
    nce_far: int = 32
    nce_sigma_xy: float = 0.5
    nce_sigma_theta_deg: float = 30.0
    #: Batches made of runs of this many trajectories of one house (0: any mix);
    #: ``batch_size`` must be a multiple. The global map features are then computed
    #: once per run instead of once per trajectory.
    house_group: int = 0
    #: Soft-resampling in training with this alpha (paper eqs. 7-8); None: never resample.
    soft_resampling_alpha: float | None = None
    #: The tracking belief of training: centre ~ N(truth, S), particles ~ N(centre, S).
    init_sigma_xy: float = 0.3
    init_sigma_theta_deg: float = 30.0
    seed: int = 0
    #: Draw each trajectory's initial belief from a generator seeded by (seed, epoch,
    #: item) instead of from its batch's: the draws of a trajectory then do not depend
    #: on the batch or the rank it lands in, so without other draws (no transition
    #: noise, no resampling, no sampling objective: the paper's recipe) N ranks of
    #: batch B compute the update of one process of batch N * B.
    trajectory_seeds: bool = False
    #: Several processes (``docs/training.md``): "auto" (when launched by torchrun
    #: with WORLD_SIZE > 1), "on" (always join torchrun's process group), "off".
    distributed: str = "auto"
    #: "auto" (CUDA when available), "cpu" or "cuda".
    device: str = "auto"
    #: bf16 autocast (CUDA only: on this CPU it is slower for training).
    amp: bool = False
    #: DataLoader worker processes.
    workers: int = 1
    checkpoint_minutes: float = 5.0
    #: Also write TensorBoard events (needs the optional extra ``pfnets[tensorboard]``).
    tensorboard: bool = False
    #: Cap on training batches per epoch (None: all), for quick runs.
    max_batches: int | None = None
    #: Cap on validation batches (None: all).
    max_valid_batches: int | None = None
    #: Stop (with a checkpoint) after this many training batches in this process
    #: (None: run to the end); the run can be continued with ``--resume``.
    stop_after_batches: int | None = None
    #: Stop (with a checkpoint) after this many minutes in this process (None: no limit).
    max_minutes: float | None = None
    #: Model files or shipped names whose matching weights start the run, in order
    #: (:mod:`~pfnets.training.transfer`; a stage of a staged recipe). They must stay
    #: where they are while the run may be resumed: the model file's record of its
    #: stages is read from them.
    init_from: tuple[str, ...] = ()
    #: Layers kept fixed (:data:`~pfnets.training.transfer.LAYERS`), e.g. ``[map_branch]``.
    freeze: tuple[str, ...] = ()
    #: Checkpoint choice by one-room validation: every ``select_every`` batches (None:
    #: at the end of each epoch only) the model localizes ``select_trajectories``
    #: trajectories of the valid split of ``select_data`` (None: ``data``) from the
    #: one-room belief (K = 1,000, the paper's task); the best (success, then RMSE)
    #: is kept as ``best.pt``. 0: no checks (tracking loss alone can mislead: a model
    #: may track better and localize worse).
    select_trajectories: int = 0
    select_every: int | None = None
    select_data: str | None = None

    def __post_init__(self) -> None:
        for name in (
            "epochs",
            "batch_size",
            "particles",
            "bptt_steps",
            "lr_decay_epochs",
            "nce_near",
            "nce_far",
        ):
            check_count(name, getattr(self, name))
        parse_objectives(self.objectives)
        check_layers(self.freeze)
        if self.select_trajectories < 0 or (
            self.select_every is not None and self.select_every < 1
        ):
            raise ConfigError(
                f"select_trajectories >= 0 and select_every >= 1 (or null) expected, got "
                f"{self.select_trajectories}, {self.select_every}"
            )
        # (A subclass may train another kind, whose config has no front end.)
        check_front_end(getattr(self.model, "front_end", False), self.freeze)
        if self.house_group < 0 or (self.house_group and self.batch_size % self.house_group):
            raise ConfigError(
                f"house_group must be 0 or divide batch_size {self.batch_size}, "
                f"got {self.house_group}"
            )
        if self.soft_resampling_alpha is not None and not 0 <= self.soft_resampling_alpha <= 1:
            raise ConfigError(
                f"soft_resampling_alpha must be in [0, 1], got {self.soft_resampling_alpha}"
            )
        if self.distributed not in MODES:
            raise ConfigError(f"distributed must be one of {list(MODES)}, got {self.distributed!r}")
        if self.device not in DEVICES:
            raise ConfigError(f"device must be one of {list(DEVICES)}, got {self.device!r}")
        if self.lr <= 0 or self.l2 < 0 or self.workers < 0:
            raise ConfigError(
                f"lr must be > 0, l2 >= 0 and workers >= 0, got lr={self.lr}, l2={self.l2}, "
                f"workers={self.workers}"
            )


#: The ``kind`` of the LSTM network's end-to-end config (the model kind it trains).
LSTM_KIND = "lstm-net"


@dataclass(frozen=True)
class LSTMTrainConfig(TrainConfig):
    """End to end training of the LSTM network (``kind: lstm-net``): the paper's recipe of
    :class:`TrainConfig` (its loss, eq. 9, and truncated BPTT) with an
    :class:`~pfnets.localization.LSTMNetConfig` as ``model``."""

    #: Always ``lstm-net`` (how ``pfnets train`` tells this config from the others).
    kind: str = LSTM_KIND
    model: LSTMNetConfig = field(default_factory=LSTMNetConfig)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        if self.kind != LSTM_KIND:
            raise ConfigError(f"kind: expected {LSTM_KIND!r}, got {self.kind!r}")
        super().__post_init__()


#: The ``kind`` of the HF network's end-to-end config.
HF_KIND = "hf-net"


@dataclass(frozen=True)
class HFTrainConfig(TrainConfig):
    """End-to-end training of the HF network (``docs/models.md``): :class:`TrainConfig`'s
    recipe (eq. 9, truncated BPTT) with an :class:`~pfnets.localization.HFNetConfig` model.
    ``particles`` is the tracking belief's count, histogrammed into the grid."""

    #: Always ``hf-net`` (how ``pfnets train`` tells this config from the others).
    kind: str = HF_KIND
    model: HFNetConfig = field(default_factory=HFNetConfig)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.kind != HF_KIND:
            raise ConfigError(f"kind: expected {HF_KIND!r}, got {self.kind!r}")
