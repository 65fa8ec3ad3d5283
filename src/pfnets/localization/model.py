"""One interface for every localization method: :class:`LocalizationModel`.

PF-net, Odometry-NF and every later method (classical particle filters, a fast
PF-net, the histogram-filter and LSTM baselines) implement it, and training,
evaluation, the demo and the scripts use nothing else:

- what it reads: :attr:`~LocalizationModel.sensors` (dataset sensor names) and
  :attr:`~LocalizationModel.map_channels` (dataset map channel names);
- how it filters a task: :meth:`~LocalizationModel.particle_filter` on a
  :class:`MapBatch` with :class:`FilterSettings` (resampling, the task's
  transition noise, what to do when every particle is ruled out) and a
  generator for its random draws;
- how it scores poses alone: :meth:`~LocalizationModel.observation_model`;
- how one robot's belief moves and is weighed online, on NumPy arrays:
  :meth:`~LocalizationModel.online_motion`, :meth:`~LocalizationModel.online_scorer`
  (what :class:`~pfnets.robot.localizer.Localizer` runs);
- how it is saved and loaded: :func:`save_model` / :func:`load_model`. A model
  file records the model's ``kind`` and the version of that kind's layout; the
  registry (:func:`register_model`) maps kinds to classes, so a file of an
  unknown kind or version is a one-line :class:`~pfnets.errors.ModelFileError`.

Shapes: B batch, K particles, T time; poses (x m, y m, theta rad), world frame.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np
import torch
from torch import Tensor, nn

import pfnets
from pfnets.atomic import atomic_torch_save
from pfnets.config import ConfigError, from_dict, to_dict
from pfnets.errors import InputTypeError, ModelFileError, ShapeError, check_shape
from pfnets.filtering import ParticleFilter, Resampler, Systematic

__all__ = [
    "MapBatch",
    "FilterSettings",
    "LocalizationModel",
    "register_model",
    "model_kinds",
    "model_class",
    "save_model",
    "load_model",
    "model_from_blob",
    "shifted_controls",
    "MODEL_FORMAT",
    "MODEL_FILE_VERSION",
    "CHECKPOINT_FORMAT",
]

MODEL_FORMAT = "pfnets.model"
CHECKPOINT_FORMAT = "pfnets.checkpoint"
#: Version of the model-file layout: 2 adds ``kind`` and ``kind_version``. Version 1
#: files (no kind: always PF-net) are still read.
MODEL_FILE_VERSION = 2

#: The dataset batch keys of the four map tensors, in :class:`MapBatch` field order.
_MAP_KEYS = ("map", "map_size", "map_resolution", "map_origin")


@dataclass(frozen=True)
class MapBatch:
    """A batch of global maps: the four tensors that always travel together.

    Attributes:
        map: (B, C, H, W) float in {0, 1}, zero-padded to the batch's largest map.
        size: (B, 2) int64, each map's own (H, W) in pixels (padding excluded).
        resolution: (B,) metres per pixel.
        origin: (B, 2) metres, the world (x, y) of the lower-left corner of pixel
            (row 0, column 0); row 0 is the bottom row.
    """

    map: Tensor
    size: Tensor
    resolution: Tensor
    origin: Tensor

    def __post_init__(self) -> None:
        check_shape("map", self.map, (None, None, None, None), "(B, C, H, W)")
        b = self.map.shape[0]
        check_shape("map_size", self.size, (b, 2), "(B, 2)")
        check_shape("map_resolution", self.resolution, (b,), "(B,)")
        check_shape("map_origin", self.origin, (b, 2), "(B, 2)")

    @classmethod
    def from_batch(cls, batch: Mapping[str, Tensor]) -> MapBatch:
        """The maps of a dataset batch (keys ``map``, ``map_size``, ``map_resolution``,
        ``map_origin``, as :func:`~pfnets.data.dataset.collate_trajectories` gives them)."""
        missing = [k for k in _MAP_KEYS if k not in batch]
        if missing:
            raise ConfigError(
                f"batch has no {missing}; expected the dataset keys {list(_MAP_KEYS)}"
            )
        return cls(*(batch[k] for k in _MAP_KEYS))

    @classmethod
    def from_grid(
        cls, walls: np.ndarray, resolution: float, origin: tuple[float, float]
    ) -> MapBatch:
        """A one-map batch of the walls channel from a (H, W) grid (True or 1 where a wall
        is), ``resolution`` metres per pixel and the ``origin`` (x, y) metres of pixel (0, 0)'s
        lower-left corner, row 0 at the bottom: e.g. an ``OccupancyMap``'s ``walls``, which
        the classical filters and the LIDAR PF-nets read."""
        if walls.ndim != 2:
            raise ShapeError(f"walls: expected a (H, W) grid, got {walls.shape}")
        return cls(
            torch.from_numpy(np.asarray(walls, np.float32))[None, None],
            torch.tensor([list(walls.shape)], dtype=torch.int64),
            torch.tensor([resolution], dtype=torch.float32),
            torch.tensor([list(origin)], dtype=torch.float32),
        )

    def as_batch(self) -> dict[str, Tensor]:
        """The four tensors under their dataset batch keys."""
        return dict(
            zip(_MAP_KEYS, (self.map, self.size, self.resolution, self.origin), strict=True)
        )

    def expand(self, m: int) -> MapBatch:
        """A one-map batch as a batch of ``m`` views of that map (no copy)."""
        if self.batch_size != 1:
            raise ShapeError(f"expand: expected a one-map batch, got {self.batch_size} maps")
        return MapBatch(
            self.map.expand(m, -1, -1, -1),
            self.size.expand(m, -1),
            self.resolution.expand(m),
            self.origin.expand(m, -1),
        )

    def to(self, device: torch.device | str) -> MapBatch:
        """The same maps on ``device``."""
        return MapBatch(
            *(t.to(device) for t in (self.map, self.size, self.resolution, self.origin))
        )

    @property
    def batch_size(self) -> int:
        """B."""
        return self.map.shape[0]

    @property
    def channels(self) -> int:
        """C."""
        return self.map.shape[1]


@dataclass(frozen=True)
class FilterSettings:
    """How a task runs a model's particle filter (the model decides what it can honour).

    Attributes:
        resampler: the resampler, or None never to resample (the paper's training).
        resample_every: resample every n-th step (None: every step, when resampling).
        transition_noise: (sigma_t m, sigma_r rad) the task asks for (the paper
            localizes with 4 cm and 5 degrees), or None for the model's own. A model
            that learned its noise keeps it unless ``force_noise``.
        force_noise: apply ``transition_noise`` even to a model that learned its own.
        on_degenerate: ``"raise"`` or ``"uniform"`` when every particle of a batch
            element is ruled out (see :class:`~pfnets.filtering.ParticleFilter`).
    """

    resampler: Resampler | None = None
    resample_every: int | None = None
    transition_noise: tuple[float, float] | None = None
    force_noise: bool = False
    on_degenerate: Literal["raise", "uniform"] = "raise"

    @classmethod
    def for_task(
        cls, resample: bool, sigma_t: float, sigma_r_deg: float, force_noise: bool = False
    ) -> FilterSettings:
        """Evaluation settings: systematic resampling every step when ``resample``, the
        given transition noise (metres, degrees), a lost track reset to uniform weights."""
        return cls(
            resampler=Systematic() if resample else None,
            resample_every=1 if resample else None,
            transition_noise=(sigma_t, math.radians(sigma_r_deg)),
            force_noise=force_noise,
            on_degenerate="uniform",
        )


def shifted_controls(odometry: Tensor) -> Tensor:
    """Controls for ``ParticleFilter.run`` from dataset odometry (B, T, 3).

    The filter applies ``controls[:, t]`` before ``observations[:, t]``, while
    ``odometry[:, t]`` is the motion from step t to t+1: so step 0 gets no motion
    and step t the odometry of t-1.
    """
    return torch.cat([torch.zeros_like(odometry[:, :1]), odometry[:, :-1]], 1)


class LocalizationModel(nn.Module):
    """Base class of every localization method (see the module docstring).

    Subclasses set ``kind`` (the name in model files), ``kind_version`` (the layout
    of their state in a file), ``config_class`` (a frozen dataclass) and
    ``self.config``, are built as ``cls(config)``, and implement
    :meth:`transition_model` and :meth:`observation_model`; most inherit
    :meth:`particle_filter`, which joins the two.
    """

    kind: ClassVar[str]
    kind_version: ClassVar[int] = 1
    config_class: ClassVar[type]
    config: Any
    #: The state dimensions that are angles (the heading), averaged as angles.
    angular: ClassVar[tuple[int, ...]] = (2,)

    # ----------------------------------------------------------------- what it reads
    @property
    def sensors(self) -> tuple[str, ...]:
        """The dataset sensors it reads (``TrajectoryDataset(sensors=...)``)."""
        raise NotImplementedError

    @property
    def map_channels(self) -> tuple[str, ...]:
        """The dataset map channels it reads (``TrajectoryDataset(map_channels=...)``)."""
        return ("walls",)

    def observations(self, batch: Mapping[str, Tensor]) -> dict[str, Tensor] | None:
        """The sensor sequences it reads, from a dataset batch: {name: (B, T, ...)}.

        None for a model that reads no sensor: its filter then skips the update.
        """
        if not self.sensors:
            return None
        return {name: batch[name] for name in self.sensors}

    def segment_observations(self, observations: dict[str, Tensor]) -> dict[str, Tensor]:
        """The readings of S steps {name: (B, S, ...)} as :meth:`observation_model` is to
        get them in training, where the S steps are filtered together (one truncated-BPTT
        segment, ``ParticleFilter.run_truncated``'s ``prepare_observations``); by default
        unchanged. A model whose per-frame encoding does not depend on the particles adds
        it here, computed once on the B * S frames with the current parameters, for the
        filter's steps and every objective of the segment to share.
        """
        return observations

    # ------------------------------------------------------------------- its filter
    def transition_model(
        self, settings: FilterSettings, generator: torch.Generator | None = None
    ) -> Callable[[Tensor, Tensor], Tensor]:
        """``transition(states (B, K, 3), control (B, 3)) -> (B, K, 3)`` for ``settings``,
        drawing its noise from ``generator`` (the model itself is left unchanged)."""
        raise NotImplementedError

    def observation_model(self, maps: MapBatch) -> Callable[[Tensor, Any], Tensor]:
        """``observation(states (B, K, 3), one step's readings) -> log-likelihood (B, K)``
        on ``maps`` (prepared once here)."""
        raise NotImplementedError

    def particle_filter(
        self,
        maps: MapBatch,
        settings: FilterSettings = FilterSettings(),  # noqa: B008 (immutable)
        generator: torch.Generator | None = None,
    ) -> ParticleFilter:
        """A ParticleFilter of this model on ``maps`` for ``settings``.

        ``generator`` feeds the transition noise (pass the same one to
        ``ParticleFilter.run`` for the resampling draws).
        """
        return self.assemble_filter(
            settings, generator, self.observation_model(maps), settings.resampler
        )

    def assemble_filter(
        self,
        settings: FilterSettings,
        generator: torch.Generator | None,
        observation: Callable[[Tensor, Any], Tensor],
        resampler: Resampler | None,
    ) -> ParticleFilter:
        """The ParticleFilter of this model's transition for ``settings`` with the given
        observation model and resampler (for subclasses that wrap either)."""
        return ParticleFilter(
            self.transition_model(settings, generator),
            observation,
            resampler=resampler,
            resample_every=settings.resample_every,
            angular=self.angular,
            on_degenerate=settings.on_degenerate,
        )

    # ------------------------------------------------------- online: one robot, NumPy
    def online_motion(
        self, settings: FilterSettings, rng: np.random.Generator
    ) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
        """``motion(states (K, 3) float32, odometry (3,) float64) -> (K, 3) float32``: one
        robot's particles (no batch) moved by the odometry (dx m, dy m, dtheta rad in the
        robot frame at the previous pose), with the noise of ``settings``.

        Every draw comes from ``rng``. By default :meth:`transition_model` on a batch of
        one; its torch noise comes from a ``torch.Generator`` seeded here by one draw
        ``rng.integers(2**63)``, so the NumPy generator stays the single seeded source.
        A model with a compiled motion overrides this.
        """
        generator = torch.Generator().manual_seed(int(rng.integers(2**63)))
        transition = self.transition_model(settings, generator)

        def motion(states: np.ndarray, odometry: np.ndarray) -> np.ndarray:
            with torch.no_grad():
                moved = transition(
                    torch.from_numpy(states)[None], torch.from_numpy(odometry).float()[None]
                )
            return np.ascontiguousarray(moved[0].numpy(), dtype=np.float32)

        return motion

    def online_scorer(self, maps: MapBatch) -> Callable[[np.ndarray, Any], np.ndarray]:
        """``score(states (K, 3) float32, reading) -> (K,) float64`` log-likelihoods of one
        robot's particles on the one map of ``maps`` (B = 1), ``reading`` one step's
        observation without the batch dimension (arrays, or a dict {sensor: frame}).

        By default :meth:`observation_model` on a batch of one (prepared once here). A
        model with a compiled observation model overrides this.
        """
        observation = self.observation_model(maps)

        def score(states: np.ndarray, reading: Any) -> np.ndarray:
            with torch.no_grad():
                ll = observation(torch.from_numpy(states)[None], _batch_of_one(reading))
            return ll[0].double().numpy()

        return score

    # ----------------------------------------------------------------------- training
    def regularized_parameters(self) -> list[Tensor]:
        """The weights an L2 penalty covers (the paper: every kernel); none by default."""
        return []

    # ---------------------------------------------------------------------- files
    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> LocalizationModel:
        """A fresh model from a config dict (as a model file stores it)."""
        return cls(from_dict(cls.config_class, dict(config)))


def _batch_of_one(reading: Any) -> Any:
    """One reading with a batch dimension of 1 added (arrays, or dicts of them), float32."""
    if isinstance(reading, Mapping):
        return {k: _batch_of_one(v) for k, v in reading.items()}
    return torch.as_tensor(np.asarray(reading, np.float32))[None]


_REGISTRY: dict[str, type[LocalizationModel]] = {}


def register_model(cls: type[LocalizationModel]) -> type[LocalizationModel]:
    """Class decorator: make ``cls`` loadable from model files of kind ``cls.kind``."""
    kind = getattr(cls, "kind", None)
    if not isinstance(kind, str) or not kind:
        raise InputTypeError(f"{cls.__name__} needs a class attribute kind (a non-empty string)")
    if kind in _REGISTRY and _REGISTRY[kind] is not cls:
        raise ConfigError(f"model kind {kind!r} is already registered by {_REGISTRY[kind]}")
    _REGISTRY[kind] = cls
    return cls


def model_kinds() -> tuple[str, ...]:
    """The registered model kinds, sorted."""
    return tuple(sorted(_REGISTRY))


def model_class(kind: str) -> type[LocalizationModel]:
    """The class registered for ``kind``; an unknown kind lists the known ones."""
    if kind not in _REGISTRY:
        raise ModelFileError(f"unknown model kind {kind!r}; known kinds: {list(model_kinds())}")
    return _REGISTRY[kind]


def save_model(
    path: str | Path, model: LocalizationModel, extra: dict[str, Any] | None = None
) -> Path:
    """Write ``model`` (kind, config, weights) and ``extra`` to ``path`` atomically."""
    path = Path(path)
    blob = {
        "format": MODEL_FORMAT,
        "version": MODEL_FILE_VERSION,
        "kind": model.kind,
        "kind_version": model.kind_version,
        "pfnets": pfnets.__version__,
        "config": to_dict(model.config),
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "extra": extra or {},
    }
    atomic_torch_save(blob, path)
    return path


def model_from_blob(
    blob: Mapping[str, Any], source: str | Path
) -> tuple[LocalizationModel, dict[str, Any]]:
    """Rebuild the model of a loaded model file or training checkpoint ``blob``.

    ``source`` names the file in errors. Returns (model, the file's ``extra`` dict).
    """
    fmt = blob.get("format")
    if fmt not in (MODEL_FORMAT, CHECKPOINT_FORMAT):
        raise ModelFileError(f"{source}: not a pfnets model or checkpoint")
    if fmt == CHECKPOINT_FORMAT:
        kind = blob.get("kind", "pfnet")
        kind_version = blob.get("kind_version", 1)
        config, state, extra = blob["model_config"], blob["model"], {"checkpoint": True}
    else:
        version = blob.get("version")
        if version not in (1, MODEL_FILE_VERSION):
            raise ModelFileError(
                f"{source}: model file version {version!r} is not one this pfnets reads "
                f"(1, {MODEL_FILE_VERSION})"
            )
        # Version 1 files predate kinds: every one of them is a PF-net.
        kind = blob.get("kind", "pfnet") if version > 1 else "pfnet"
        kind_version = blob.get("kind_version", 1) if version > 1 else 1
        config, state, extra = blob["config"], blob["state_dict"], blob.get("extra", {})
    try:
        cls = model_class(kind)
    except ModelFileError as e:
        raise ModelFileError(f"{source}: {e}") from None
    if kind_version != cls.kind_version:
        raise ModelFileError(
            f"{source}: {kind} model layout version {kind_version!r}; this pfnets reads "
            f"version {cls.kind_version}"
        )
    try:
        model = cls.from_config(config)
    except ConfigError as e:
        raise ModelFileError(f"{source}: bad model config ({e})") from None
    try:
        model.load_state_dict(state)
    except RuntimeError as e:
        raise ModelFileError(
            f"{source}: weights do not match the model config ({str(e).splitlines()[0]})"
        ) from None
    return model, dict(extra)


def load_model(
    path: str | Path, device: str | torch.device = "cpu"
) -> tuple[LocalizationModel, dict[str, Any]]:
    """Load a model file (or the model inside a training checkpoint), in eval mode.

    Returns (model, the file's ``extra`` dict). A missing, unreadable or foreign
    file, an unknown kind or version, or weights that do not fit the config raise
    :class:`~pfnets.errors.ModelFileError` naming the file.
    """
    path = Path(path)
    if not path.exists():
        raise ModelFileError(f"{path}: model file not found")
    try:
        # Checkpoints hold optimizer state and history: plain containers only.
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises many types for a foreign or truncated file
        raise ModelFileError(
            f"{path}: not a readable model file ({str(e).splitlines()[0]})"
        ) from None
    if not isinstance(blob, dict):
        raise ModelFileError(f"{path}: not a pfnets model or checkpoint")
    model, extra = model_from_blob(blob, path)
    return model.to(device).eval(), extra
