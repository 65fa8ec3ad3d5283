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
  unknown kind or version is a one-line :class:`~pfnets.errors.ModelFileError`;
- the one door to a model by name, :func:`open_model`: a registered kind gives a
  fresh model, a shipped name its packaged file (:func:`shipped_models`, read
  from the package's ``models/index.json``, which :func:`write_model_index`
  writes from the files themselves), anything else a path.

Shapes: B batch, K particles, T time; poses (x m, y m, theta rad), world frame.
"""

from __future__ import annotations

import codecs
import json
import math
import zipfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any, ClassVar, Literal

import numpy as np
import torch
from torch import Tensor, nn

import pfnets
from pfnets.atomic import atomic_torch_save, atomic_write_text
from pfnets.config import ConfigError, apply_overrides, from_dict, to_dict
from pfnets.errors import InputTypeError, ModelFileError
from pfnets.filtering import (
    Injection,
    KLDSampling,
    LikelihoodMonitor,
    ParticleFilter,
    Resampler,
    Systematic,
)
from pfnets.localization.maps import InteriorSampler, MapBatch
from pfnets.localization.motion import task_transition
from pfnets.shipped import INDEX_FILE, shipped_dir, shipped_models

__all__ = [
    "FilterSettings",
    "LocalizationModel",
    "register_model",
    "model_kinds",
    "model_class",
    "save_model",
    "load_model",
    "model_from_blob",
    "open_model",
    "model_index",
    "write_model_index",
    "built_kinds",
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
        resample_ess: instead of every ``resample_every`` steps, resample the batch
            elements whose ESS / K falls below this share (adaptive resampling).
        kld_max: KLD-sampling (:class:`~pfnets.filtering.KLDSampling`): each resampling
            draws as many particles as the belief's spread needs, between 100 and
            ``kld_max`` (bins 0.5 m x 0.5 m x 10 degrees, AMCL's bound); None: a fixed K.
        inject: random-particle injection when the likelihood drops (AMCL's recovery,
            :class:`~pfnets.filtering.Injection`; ``alpha_slow`` 0.001, ``alpha_fast``
            0.1), the particles drawn uniform over each map's interior.
    """

    resampler: Resampler | None = None
    resample_every: int | None = None
    transition_noise: tuple[float, float] | None = None
    force_noise: bool = False
    on_degenerate: Literal["raise", "uniform"] = "raise"
    resample_ess: float | None = None
    kld_max: int | None = None
    inject: bool = False

    @classmethod
    def for_task(
        cls,
        resample: bool,
        sigma_t: float,
        sigma_r_deg: float,
        force_noise: bool = False,
        resample_ess: float | None = None,
        kld_max: int | None = None,
        inject: bool = False,
    ) -> FilterSettings:
        """Evaluation settings: systematic resampling when ``resample`` (every step, or
        where ESS / K < ``resample_ess``; to an adaptive count with ``kld_max``), the given
        transition noise (metres, degrees), a lost track reset to uniform weights."""
        return cls(
            resampler=Systematic() if resample else None,
            resample_every=1 if resample and resample_ess is None else None,
            transition_noise=(sigma_t, math.radians(sigma_r_deg)),
            force_noise=force_noise,
            on_degenerate="uniform",
            resample_ess=resample_ess if resample else None,
            kld_max=kld_max if resample else None,
            inject=inject and resample,
        )

    def resampler_for(self) -> Resampler | None:
        """``resampler``, wrapped in KLD-sampling when ``kld_max`` asks for it."""
        if self.resampler is None or self.kld_max is None:
            return self.resampler
        bins = (0.5, 0.5, math.radians(10.0))
        return KLDSampling(self.resampler, bins, 0.01, 2.326, min(100, self.kld_max),
                           self.kld_max, (2,))  # fmt: skip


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
    #: Whether the kind has trained weights (a fresh one is untrained: it is read from a
    #: model file); False for the classical filters and Odometry-NF, used as built.
    learned: ClassVar[bool] = True
    #: How reports name the method (None: by its kind).
    title: ClassVar[str | None] = None
    #: The ``extra`` dict of the model file it was read from (empty for a fresh model).
    file_extra: Mapping[str, Any] = MappingProxyType({})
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
        drawing its noise from ``generator`` (the model itself is left unchanged).

        By default the paper's motion with the task's noise
        (:func:`~pfnets.localization.motion.task_transition`; none when it sets none): a
        kind with a motion model of its own overrides this."""
        return task_transition(settings.transition_noise, generator)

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
        ``ParticleFilter.run`` for the resampling draws). ``settings.kld_max`` and
        ``settings.inject`` wrap the resampler (KLD-sampling, random-particle injection).
        """
        observation: Any = self.observation_model(maps)
        resampler = settings.resampler_for()
        if settings.inject and resampler is not None:
            observation = LikelihoodMonitor(observation)
            resampler = Injection(resampler, InteriorSampler(maps), observation, 0.001, 0.1)
        return self.assemble_filter(settings, generator, observation, resampler)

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
            resample_ess=settings.resample_ess,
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
    def default_config(cls) -> Any:
        """The kind's config when none is given (``config_class()`` unless the kind says)."""
        return cls.config_class()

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
    """Class decorator: make ``cls`` loadable from model files of kind ``cls.kind`` and
    open by that name (:func:`open_model`). Another class of that kind is refused; the
    same class defined again (its module and name unchanged) replaces the earlier one."""
    kind = getattr(cls, "kind", None)
    if not isinstance(kind, str) or not kind:
        raise InputTypeError(f"{cls.__name__} needs a class attribute kind (a non-empty string)")
    old = _REGISTRY.get(kind)
    # A class defined again in its module (a notebook cell or a script run twice)
    # replaces its earlier self; another class may not take a kind.
    same = old is not None and (old.__module__, old.__qualname__) == (
        cls.__module__,
        cls.__qualname__,
    )
    if old is not None and old is not cls and not same:
        raise ConfigError(f"model kind {kind!r} is already registered by {old}")
    _REGISTRY[kind] = cls
    return cls


def model_kinds() -> tuple[str, ...]:
    """The registered model kinds, sorted."""
    return tuple(sorted(_REGISTRY))


def built_kinds() -> tuple[str, ...]:
    """The registered kinds used as built, without a model file (``learned`` False: the
    classical filters, Odometry-NF), sorted."""
    return tuple(k for k in model_kinds() if not _REGISTRY[k].learned)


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
    blob: Mapping[str, Any],
    source: str | Path,
    items: Sequence[str] = (),
    overrides: Mapping[str, Any] | None = None,
) -> tuple[LocalizationModel, dict[str, Any]]:
    """Rebuild the model of a loaded model file or training checkpoint ``blob``, its
    config changed by ``items`` (``key=value``) and ``overrides`` (fields) when given.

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
        if items or overrides:
            changed = _changed(from_dict(cls.config_class, dict(config)), items, overrides or {})
            config = to_dict(changed)
        model = cls.from_config(config)
    except ConfigError as e:
        raise ModelFileError(f"{source}: bad model config ({e})") from None
    try:
        model.load_state_dict(state)
    except RuntimeError as e:
        raise ModelFileError(
            f"{source}: weights do not match the model config ({str(e).splitlines()[0]})"
        ) from None
    model.file_extra = dict(extra)
    return model, model.file_extra


def load_model(
    path: str | Path, device: str | torch.device = "cpu"
) -> tuple[LocalizationModel, dict[str, Any]]:
    """Load a model file (or the model inside a training checkpoint), in eval mode.

    Returns (model, the file's ``extra`` dict). A missing, unreadable or foreign
    file, an unknown kind or version, or weights that do not fit the config raise
    :class:`~pfnets.errors.ModelFileError` naming the file.
    """
    path = Path(path)
    model, extra = model_from_blob(_read_blob(path), path)
    return model.to(device).eval(), extra


def _read_blob(path: Path) -> dict[str, Any]:
    """The dict stored in a model file or checkpoint (one-line errors for anything else)."""
    if not path.exists():
        raise ModelFileError(f"{path}: model file not found")

    def unreadable(why: str) -> ModelFileError:
        return ModelFileError(
            f"{path}: not a readable model file ({why}); a model file is what pfnets train, "
            "finetune or save_model writes"
        )

    # Named before torch reads it: torch warns on a TorchScript file, fails on an empty one.
    what = _foreign_file(path)
    if what is not None:
        raise unreadable(what)
    try:
        # Checkpoints hold optimizer state and history: plain containers only.
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises many types for a foreign or truncated file
        # torch's first sentence only: the rest advises weights_only=False, not for pfnets.
        reason = (str(e).strip().splitlines() or [type(e).__name__])[0].split(". ")[0]
        raise unreadable(reason) from None
    if not isinstance(blob, dict):
        raise ModelFileError(f"{path}: not a pfnets model or checkpoint")
    return blob


def _foreign_file(path: Path) -> str | None:
    """What ``path`` is when it is no model file at all: an empty file, an export
    (TorchScript or ONNX, as ``pfnets export`` writes) or a text file; None otherwise
    (a model file, a checkpoint, or a file torch then fails to read)."""
    if path.stat().st_size == 0:
        return "an empty file"
    if zipfile.is_zipfile(path):
        with zipfile.ZipFile(path) as archive:
            script = any(name.endswith("/constants.pkl") for name in archive.namelist())
        return "a TorchScript export: torch.jit.load reads it" if script else None
    with path.open("rb") as f:
        head = f.read(512)
    # An ONNX file is a protobuf ModelProto: field 1 (ir_version) first, then the producer.
    if path.suffix.lower() == ".onnx" or (head.startswith(b"\x08") and b"pytorch" in head[:32]):
        return "an ONNX export: an ONNX runtime reads it"
    try:  # not final: the 512 bytes may end inside a character
        codecs.getincrementaldecoder("utf-8")().decode(head, final=False)
    except UnicodeDecodeError:
        return None
    return None if b"\x00" in head else "a text file"


def model_index(directory: str | Path | None = None) -> dict[str, dict[str, Any]]:
    """What each ``*.pt`` model file in ``directory`` (default: the package's shipped
    models) is, read from the file itself: {name: {kind, sensors, config}}."""
    folder = Path(directory) if directory is not None else shipped_dir()
    rows = {}
    for path in sorted(folder.glob("*.pt")):
        model, _ = load_model(path)
        rows[path.stem] = {
            "kind": model.kind,
            "sensors": list(model.sensors),
            "config": to_dict(model.config),
        }
    return rows


def write_model_index(directory: str | Path | None = None) -> Path:
    """Write :func:`model_index` of ``directory`` to its ``index.json`` (atomically)."""
    folder = Path(directory) if directory is not None else shipped_dir()
    path = folder / INDEX_FILE
    atomic_write_text(path, json.dumps(model_index(folder), indent=1) + "\n")
    return path


def open_model(
    name: str | Path, items: Sequence[str] = (), *, fresh: bool = False, **overrides: Any
) -> LocalizationModel:
    """The one door to a model by name: a registered kind gives a fresh model of that
    kind, a shipped name (:func:`shipped_models`) its packaged file, anything else a
    model file's path (or a training checkpoint).

    A kind used as built (:func:`built_kinds`: ``beam``, ``likelihood-field``,
    ``odometry-nf``) opens by its name; a kind whose weights are learned (``pfnet``, ...)
    only with ``fresh=True`` (an untrained model, to train), so that a command that
    needs a trained model never runs random weights because it was given a kind.

    ``items`` (``key=value`` strings, dotted for nested fields) and then ``overrides``
    (field values) change the model's config: ``open_model("beam", ["sigma_hit=0.1"],
    sensor="lidar")``, ``open_model("staged-rgb", observation_scale=0.1)``. A file's
    weights are loaded into the changed config; its ``extra`` dict is the model's
    ``file_extra``. Files open in eval mode on the CPU. An unknown name is a
    :class:`~pfnets.errors.ModelFileError` that lists the kinds and shipped names.
    """
    text = str(name)
    if text in _REGISTRY:
        cls = _REGISTRY[text]
        if cls.learned and not fresh:
            raise ModelFileError(
                f"model: {text!r} is a kind whose weights are learned; name a trained model "
                f"(a shipped model {list(shipped_models())} or a model file), or open it "
                "with fresh=True for an untrained one"
            )
        return cls.from_config(to_dict(_changed(cls.default_config(), items, overrides)))
    shipped = shipped_models()
    if text in shipped:
        path = shipped[text].path
        if not path.exists():
            raise ModelFileError(f"model: the shipped model {text!r} is missing at {path}")
    else:
        path = Path(text)
        if not path.exists():
            raise ModelFileError(
                f"model: {text!r} is neither a model kind {list(model_kinds())}, a shipped "
                f"model {list(shipped)} nor a file"
            )
    return model_from_blob(_read_blob(path), path, items, overrides)[0].eval()


def _changed(config: Any, items: Sequence[str], overrides: Mapping[str, Any]) -> Any:
    config = apply_overrides(config, items)
    try:
        return replace(config, **overrides) if overrides else config
    except TypeError as e:  # an unknown field
        raise ConfigError(f"model config: {e}") from None
