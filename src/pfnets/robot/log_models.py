"""Models set up for one robot log: the classical filters for its scan layout, a trained
model file read with the log's scans (:func:`localize_model`), and the scans as each
reads them (:func:`scan_ranges`, :func:`model_scans`)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from pfnets.errors import ConfigError, LogFileError
from pfnets.io.carmen import CarmenLog
from pfnets.io.rosmap import OccupancyMap
from pfnets.localization import LocalizationModel, open_model, reads_one_scan, scan_filter_kinds
from pfnets.localization.sectors import SectorView, sector_offsets, sector_scans
from pfnets.robot.log_run import LocalizeConfig
from pfnets.world.house_maps import MapConfig

__all__ = [
    "LEARNED_NOISE",
    "LogModel",
    "finetuned_scans",
    "learned_views",
    "localize_model",
    "model_scans",
    "scan_layout",
    "scan_ranges",
]


#: A learned model's motion noise per scan (sigma_t m, sigma_r rad): per scan, not per
#: simulated step, as the logs' scans are ~0.75 m apart.
LEARNED_NOISE = (0.1, math.radians(5.0))


def scan_layout(log: CarmenLog) -> tuple[float, bool]:
    """(fov_deg, reversed) that make the classical filters' beam layout
    (:func:`~pfnets.geometry.scan_angles`: beam 0 leftmost, beams at sector centres)
    coincide with the log's beam angles once each scan is reversed (CARMEN's beam 0
    is the rightmost). Raises LogFileError for a layout that is not evenly spaced
    and symmetric about the heading."""
    angles = log.scans[0].angles
    n = len(angles)
    step = np.diff(angles)
    if n < 2 or not np.allclose(step, step[0], atol=1e-6) or abs(angles[0] + angles[-1]) > 1e-6:
        raise LogFileError(
            f"{log.path}: scan angles must be evenly spaced and symmetric "
            f"about ahead ({n} beams from {angles[0]:.4f} rad)"
        )
    span = float(angles[-1] - angles[0])
    return math.degrees(span) * n / (n - 1), bool(step[0] > 0)


def scan_ranges(log: CarmenLog, config: LocalizeConfig) -> np.ndarray:
    """(N, n) float32 the log's scans as the filters read them: beam 0 leftmost
    (:func:`scan_layout`), "no return" readings (:meth:`CarmenLog.no_return`, as in
    mapping) and readings past ``config.max_range`` set to ``max_range``."""
    ranges = log.ranges().astype(np.float32)
    if scan_layout(log)[1]:
        ranges = ranges[:, ::-1]
    ranges = np.where(ranges >= log.no_return(), np.float32(config.max_range), ranges)
    return np.ascontiguousarray(np.minimum(ranges, np.float32(config.max_range)))


def model_scans(
    ranges: np.ndarray,
    log: CarmenLog,
    model: LocalizationModel,
    offsets_deg: tuple[float, ...] = (0.0,),
) -> np.ndarray:
    """(N, S * b) the log's scans (:func:`scan_ranges`) as a LIDAR PF-net trained in
    simulation reads them: S views of its beam layout (its ``lidar_beams`` beams over
    its ``lidar_fov_deg``, beam 0 leftmost) turned by ``offsets_deg``, each beam the
    nearest real one, capped at its ``lidar_max``
    (:func:`~pfnets.localization.sectors.sector_scans`). (Classical filters read
    :func:`scan_ranges` as they are.)"""
    fov, _ = scan_layout(log)
    c = model.config
    return sector_scans(ranges, fov, offsets_deg, c.lidar_beams, c.lidar_fov_deg, c.lidar_max)


@dataclass(frozen=True)
class LogModel:
    """A model set up for one log: what :func:`localize_log` runs.

    Attributes:
        model: the model.
        ranges: (N, n) float32, the log's scans as the model reads them.
        grid: the map at the resolution the model reads.
        transition_noise: (sigma_t m, sigma_r rad) per scan for a model that takes the
            task's noise (None: its own, as the classical filters' AMCL motion).
        narrowed: the model a global run switches to once its belief has gathered
            (position spread under
            :data:`~pfnets.robot.relocalization.NARROW_SPREAD`), or None to keep ``model``.
        trained_scans: the log's first scans the model was fine-tuned on
            (:func:`finetuned_scans`; 0 for every other model).
    """

    model: LocalizationModel
    ranges: np.ndarray
    grid: OccupancyMap
    transition_noise: tuple[float, float] | None = None
    narrowed: LocalizationModel | None = None
    trained_scans: int = 0


def localize_model(config: LocalizeConfig, log: CarmenLog, grid: OccupancyMap) -> LogModel:
    """The model of ``config.model`` set up for ``log`` on ``grid``.

    A classical kind: the filter for the log's scan layout (every
    ``round(n / config.beams)``-th of its n beams, AMCL's motion with
    ``config.alphas``), reading :func:`scan_ranges` on ``grid``; a default global run
    narrows it to the tracking sigma_hit once the belief has gathered. A model file
    (a LIDAR PF-net trained in simulation): its own beam layout (:func:`model_scans`)
    on ``grid`` at its training resolution, with ``LEARNED_NOISE``.
    """
    classical = config.model in scan_filter_kinds()
    if unused := config.unused(classical):  # refused, as `evaluate` refuses them
        raise ConfigError(f"{', '.join(unused)}: {config.model} does not read them")
    ranges = scan_ranges(log, config)
    n_beams = ranges.shape[1]
    # The one place the model's name is read: a scan filter used as built (the classical
    # filters) or a model file.
    if classical:
        model = _classical_for_log(config, log, n_beams)
        narrow = config.init == "global" and config.sigma_hit is None
        tracking = replace(config, init="tracking")
        narrowed = _classical_for_log(tracking, log, n_beams) if narrow else None
        return LogModel(model, ranges, grid, narrowed=narrowed)
    model = open_model(config.model)
    extra = model.file_extra
    if not reads_one_scan(model.sensors):
        raise ConfigError(
            f"model: {config.model} reads {list(model.sensors)}; a laser log needs a LIDAR "
            f"model (sensor lidar or lidar_w), beam or likelihood-field"
        )
    trained = (extra.get("finetune") or {}).get("views_deg")
    offsets = learned_views(config, log, model, None if trained is None else tuple(trained))
    return LogModel(
        model if offsets == (0.0,) else SectorView(model, offsets),
        model_scans(ranges, log, model, offsets),
        grid.resampled(MapConfig.resolution),
        transition_noise=LEARNED_NOISE,
        trained_scans=finetuned_scans(extra, log),
    )


def finetuned_scans(extra: Mapping[str, Any], log: CarmenLog) -> int:
    """The scans of ``log`` a model was fine-tuned on, from its file's ``extra``:
    ``extra["finetune"]["score_from"]`` when that record names this log's file, else 0
    (a model never trained on the log)."""
    record = extra.get("finetune") or {}
    return int(record.get("score_from", 0)) if record.get("log") == log.path.name else 0


def learned_views(
    config: LocalizeConfig,
    log: CarmenLog,
    model: LocalizationModel,
    trained: tuple[float, ...] | None = None,
) -> tuple[float, ...]:
    """The heading offsets (degrees) of the views a learned LIDAR model reads ``log``'s
    scans in: ``config.sectors``; else ``trained``, the views a model was fine-tuned
    with (its file's ``extra["finetune"]["views_deg"]``); else the fewest of its field
    of view that tile the scan's (:func:`~pfnets.localization.sectors.sector_offsets`)."""
    if config.sectors is not None:
        return tuple(float(o) for o in config.sectors)
    if trained is not None:
        return tuple(float(o) for o in trained)
    return sector_offsets(scan_layout(log)[0], model.config.lidar_fov_deg)


def _classical_for_log(config: LocalizeConfig, log: CarmenLog, n_beams: int) -> LocalizationModel:
    """The classical filter ``config.model`` for the log's scan layout of ``n_beams``."""
    fov, _ = scan_layout(log)
    a1, a2, a3, a4 = config.alphas
    mixture: dict[str, Any] = {"z_hit": config.z_hit, "z_rand": config.z_rand}
    return open_model(
        config.model,
        items=config.overrides,
        **(mixture if config.model == "likelihood-field" else {}),
        sensor="lidar",
        beams=n_beams,
        fov_deg=fov,
        max_range=config.max_range,
        beam_step=max(1, round(n_beams / config.beams)),
        sigma_hit=config.hit_sigma,
        combine=config.combine,
        motion="amcl",
        alpha1=a1,
        alpha2=a2,
        alpha3=a3,
        alpha4=a4,
    )
