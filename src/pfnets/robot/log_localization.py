"""Localize along a recorded robot log on a map: ``pfnets localize``.

:func:`localize_log` runs a :class:`~pfnets.robot.localizer.Localizer` over a CARMEN log:
the log's raw odometry (:meth:`~pfnets.io.carmen.CarmenLog.motions`) moves the
particles, every scan weighs them. The filter is one of the classical ones
(``beam``, ``likelihood-field``) set up for the log's scan layout, or a trained
model file. Where the log carries corrected poses (a SLAM result, as the Radish
logs), the estimate is scored against them:

- ``mean_error_m``, ``p95_error_m``: position error over the odd-numbered scans (a
  map built by ``pfnets map build`` uses the even-numbered ones, so the scored
  scans are not the ones the map was made of); with a global initial belief, from
  ``converged_at_scan`` on;
- ``converged_at_scan``: the first scan from which the error stays under
  ``converge_radius`` to the end of the log (None if it never does);
  ``first_under_radius_at_scan`` the first scan under it and
  ``share_under_radius_after`` the share of the scans from there on that are (a
  short excursion later on does not hide that the pose was found);
- ``ms_per_scan``: mean wall time of one update (motion, scan, resampling) after the
  first; ``first_scan_ms`` the first's, which pays the one-off costs (a learned
  model's map features).

:func:`write_outputs` writes the trajectory (CSV), a plot over the map (PNG) and the
report (JSON).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from pfnets.atomic import atomic_path, atomic_write_csv, atomic_write_text
from pfnets.errors import ConfigError, LogFileError, check_count
from pfnets.geometry import relative, wrap_angle
from pfnets.io.carmen import CarmenLog
from pfnets.io.rosmap import OccupancyMap
from pfnets.localization.classical import CLASSICAL_KINDS
from pfnets.localization.model import LocalizationModel
from pfnets.localization.sectors import SectorView, sector_offsets, sector_scans
from pfnets.robot.localizer import Localizer
from pfnets.robot.log_mapping import scan_indices
from pfnets.world.house_maps import MapConfig

__all__ = [
    "check_odometry",
    "LocalizeConfig",
    "LocalizeResult",
    "LogModel",
    "localize_log",
    "localize_model",
    "scan_ranges",
    "scan_layout",
    "write_outputs",
]


#: A learned model's motion noise per scan (sigma_t m, sigma_r rad): per scan, not per
#: simulated step, as the logs' scans are ~0.75 m apart.
LEARNED_NOISE = (0.1, math.radians(5.0))

#: metres: a global run narrows its likelihood (sigma_hit 0.3 -> 0.1) once the belief's
#: position spread sqrt(var_x + var_y) falls under this.
NARROW_SPREAD = 0.5

#: The rate of the running average of the scans' log evidence that relocalization
#: compares each scan with.
EVIDENCE_RATE = 0.02


@dataclass(frozen=True)
class LocalizeConfig:
    """How :func:`localize_log` filters a log.

    Attributes:
        model: ``beam``, ``likelihood-field`` or a model file's path.
        init: ``tracking`` (a Gaussian around the first scan's pose with
            ``init_std``) or ``global`` (uniform over the map's free space).
        particles: K (None: 2,000 for tracking, 100,000 for global: with 20,000 the
            ACES building's look-alike blocks trap 2 of 5 seeds).
        shrink_to: a global run thins its belief to this many particles once it has
            gathered (its position spread under ``NARROW_SPREAD``; None: keep K).
        beams: use about this many of the scan's beams, evenly spaced.
        max_range: readings at or past this (metres) count as "no return".
        z_hit, z_rand: the likelihood field's mixture weights (a heavier random part
            than ROS's 0.95 / 0.05: real scans see people, glass and clutter the map
            lacks; the beam model keeps ROS's defaults).
        sigma_hit: the classical models' hit noise, metres (None: 0.1 for tracking;
            for global 0.3 until the belief's position spread falls under
            ``NARROW_SPREAD``, then 0.1: a likelihood that broad keeps the few
            particles near the true pose of a 20,000-particle uniform belief alive
            through the first scans, where 0.1 m collapses the belief onto a wrong
            place, and the narrow one tracks more closely once the pose is found).
        combine: how beam likelihoods combine: ``product``, as tuned on the real logs (the
            simulated houses' tuned ``amcl`` is the classical models' own default).
        alphas: the odometry noise (AMCL's alpha1..alpha4).
        init_std: tracking's initial spread (m, m, rad).
        resample_ess: resample when ESS < this x K.
        converge_radius: metres, for ``converged_at_scan``.
        score: the scans scored: ``odd`` (default), ``even`` or ``all``.
        sectors: a learned LIDAR model's views of the scan, heading offsets in degrees
            (:class:`~pfnets.localization.sectors.SectorView`); None: the views a
            fine-tuned model was trained with, else the fewest of its field of view that
            tile the scan's (60-degree views of a 180-degree scan: 60, 0, -60); (0,): the
            view ahead only.
        score_from: scans before this one are not scored (a model fine-tuned on the
            log's first scans, :mod:`~pfnets.robot.log_finetune`, is scored on the rest).
        seed: seeds every draw.
        keep_on_map: metres: particles farther than this from the map's known-free
            space get zero weight (None: off; :class:`~pfnets.robot.localizer.Localizer`).
        motion_outliers, outlier_std: the share of particles per scan whose odometry
            translation is scaled by U(-1, 2) and that take an extra jump of
            ``outlier_std`` (m, m, rad): the freiburg-079 log's odometry reports
            forward motion for stretches of up to 20 scans where the robot backs up,
            and without them the filter loses the robot there for good.
        max_speed, max_turn_rate: m/s and rad/s: an odometry increment faster than
            either (over the scans' timestamps) is flagged as one no robot makes
            (:func:`check_odometry`).
        relocalize: (drop, scans): the likelihood field, once gathered, starts a global
            localization afresh (K = 100,000 -> ``shrink_to``, as ``init`` global) when
            ``scans`` scans in a row each have a log evidence (``Localizer.log_evidence``)
            more than ``drop`` below the running average of the scans before them: the
            robot was kidnapped, or the belief settled on a wrong place. None: off. (The
            drop is in the likelihood field's log-likelihood units; the beam model and
            learned models never relocalize.) Tuned on the shipped logs: (60, 5) came
            back 6-10 scans after a 5 m kidnap on each and never fired without one.
        recovery: (alpha_slow, alpha_fast) of AMCL's random-particle injection, or None
            (off by default: on freiburg-079 with a global start it injected at a
            look-alike place in 2 of 5 seeds and lost the robot for 1,500 scans).
        overrides: further ``key=value`` settings of the classical model
            (:class:`~pfnets.localization.classical.ClassicalConfig`), e.g. ``z_rand=0.1``.
    """

    model: str = "likelihood-field"
    init: str = "tracking"
    particles: int | None = None
    shrink_to: int | None = 2000
    beams: int = 60
    max_range: float = 30.0
    z_hit: float = 0.5
    z_rand: float = 0.5
    sigma_hit: float | None = None
    combine: str = "product"
    alphas: tuple[float, float, float, float] = (0.02, 0.01, 0.02, 0.01)
    init_std: tuple[float, float, float] = (0.1, 0.1, 0.05)
    resample_ess: float = 0.5
    converge_radius: float = 0.5
    score: str = "odd"
    score_from: int = 0
    sectors: tuple[float, ...] | None = None
    seed: int = 0
    keep_on_map: float | None = 0.3
    motion_outliers: float = 0.05
    outlier_std: tuple[float, float, float] = (0.05, 0.05, 0.05)
    recovery: tuple[float, float] | None = None
    relocalize: tuple[float, int] | None = (60.0, 5)
    max_speed: float = 2.0
    max_turn_rate: float = 3.0
    overrides: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.relocalize is not None and not (
            self.relocalize[0] > 0 and int(self.relocalize[1]) == self.relocalize[1] >= 1
        ):
            raise ConfigError(
                f"relocalize: expected (drop > 0, scans >= 1) or None, got {self.relocalize}"
            )
        if not (self.max_speed > 0 and self.max_turn_rate > 0):
            raise ConfigError(
                f"max_speed, max_turn_rate: expected > 0, got {self.max_speed}, "
                f"{self.max_turn_rate}"
            )
        if self.init not in ("tracking", "global"):
            raise ConfigError(f"init: expected tracking or global, got {self.init!r}")
        if self.score not in ("odd", "even", "all"):
            raise ConfigError(f"score: expected odd, even or all, got {self.score!r}")
        if self.sectors is not None and not len(self.sectors):
            raise ConfigError("sectors: expected at least one view offset (degrees), or None")
        if not (int(self.score_from) == self.score_from >= 0):
            raise ConfigError(f"score_from: expected a scan index >= 0, got {self.score_from}")
        for name in ("particles", "shrink_to"):
            if getattr(self, name) is not None:
                check_count(name, getattr(self, name))
        if (
            self.beams < 1
            or not self.max_range > 0
            or (self.sigma_hit is not None and not self.sigma_hit > 0)
        ):
            raise ConfigError(
                f"beams, max_range, sigma_hit: expected >= 1, > 0, > 0, got {self.beams}, "
                f"{self.max_range}, {self.sigma_hit}"
            )

    @property
    def particle_count(self) -> int:
        """K for this run."""
        if self.particles is not None:
            return self.particles
        return 2000 if self.init == "tracking" else 100000

    @property
    def hit_sigma(self) -> float:
        """sigma_hit for this run, metres."""
        if self.sigma_hit is not None:
            return self.sigma_hit
        return 0.1 if self.init == "tracking" else 0.3


@dataclass
class LocalizeResult:
    """What :func:`localize_log` measured; arrays over the log's N scans."""

    estimates: np.ndarray  # (N, 3)
    covariances: np.ndarray  # (N, 3, 3)
    ess: np.ndarray  # (N,)
    seconds: np.ndarray  # (N,) per update
    odometry: np.ndarray  # (N, 3) raw dead reckoning
    truth: np.ndarray | None  # (N, 3) corrected poses, if the log has them
    timestamps: np.ndarray  # (N,)
    metrics: dict[str, Any] = field(default_factory=dict)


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
            (position spread under ``NARROW_SPREAD``), or None to keep ``model``.
    """

    model: LocalizationModel
    ranges: np.ndarray
    grid: OccupancyMap
    transition_noise: tuple[float, float] | None = None
    narrowed: LocalizationModel | None = None


def localize_model(config: LocalizeConfig, log: CarmenLog, grid: OccupancyMap) -> LogModel:
    """The model of ``config.model`` set up for ``log`` on ``grid``.

    A classical kind: the filter for the log's scan layout (every
    ``round(n / config.beams)``-th of its n beams, AMCL's motion with
    ``config.alphas``), reading :func:`scan_ranges` on ``grid``; a default global run
    narrows it to the tracking sigma_hit once the belief has gathered. A model file
    (a LIDAR PF-net trained in simulation): its own beam layout (:func:`model_scans`)
    on ``grid`` at its training resolution, with ``LEARNED_NOISE``.
    """
    from pfnets.evaluate import resolve_model
    from pfnets.localization.model import load_model

    ranges = scan_ranges(log, config)
    n_beams = ranges.shape[1]
    # The one place the model's name is read: a classical kind or a model file.
    if config.model in CLASSICAL_KINDS:
        model = _classical_for_log(config, log, n_beams)
        narrow = config.init == "global" and config.sigma_hit is None
        tracking = replace(config, init="tracking")
        narrowed = _classical_for_log(tracking, log, n_beams) if narrow else None
        return LogModel(model, ranges, grid, narrowed=narrowed)
    model, extra = load_model(resolve_model(config.model))
    if tuple(model.sensors) not in (("lidar",), ("lidar_w",)):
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
    )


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
    from pfnets.localization.classical import classical_model

    fov, _ = scan_layout(log)
    a1, a2, a3, a4 = config.alphas
    mixture = {"z_hit": config.z_hit, "z_rand": config.z_rand}
    return classical_model(
        config.model,
        config.overrides,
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


def localize_log(
    log: CarmenLog,
    grid: OccupancyMap,
    config: LocalizeConfig = LocalizeConfig(),  # noqa: B008 (immutable)
    progress: bool = True,
) -> LocalizeResult:
    """Filter ``log`` on ``grid`` with ``config``; returns the estimates and metrics."""
    if len(log.scans) < 2:
        raise LogFileError(f"{log.path}: needs at least 2 scans, got {len(log.scans)}")
    if config.score_from >= len(log.scans):
        raise ConfigError(
            f"score_from: {config.score_from} is past the log's last scan ({len(log.scans) - 1})"
        )
    setup = localize_model(config, log, grid)
    sensor = setup.model.sensors[0]
    motions = log.motions()
    truth = log.poses() if log.corrected else None
    k = config.particle_count
    loc = Localizer(
        setup.model,
        setup.grid,
        particles=k,
        transition_noise=setup.transition_noise,
        resample_ess=config.resample_ess,
        seed=config.seed,
        keep_on_map=config.keep_on_map,
        motion_outliers=config.motion_outliers,
        outlier_std=config.outlier_std,
        recovery=config.recovery,
    )
    if config.init == "tracking":
        loc.initialize(log.scans[0].pose, config.init_std)
    else:
        loc.initialize_global()
    n = len(log.scans)
    est, cov = np.zeros((n, 3)), np.zeros((n, 3, 3))
    ess, secs = np.zeros(n), np.zeros(n)
    narrowed, narrowed_at = setup.narrowed, None
    # The drop is in the likelihood field's nats (60 beams): the beam model's and a learned
    # model's evidence swing on other scales (the beam model relocalized 20 times on
    # freiburg-079 with no kidnap), so only the likelihood field is watched.
    relocalize = config.relocalize if config.model == "likelihood-field" else None
    average, low, relocalized = None, 0, []
    for t in tqdm(range(n), desc=f"localize {log.path.name}", disable=not progress, leave=False):
        e = loc.update(motions[t] if t else None, {sensor: setup.ranges[t]})
        est[t], cov[t], ess[t], secs[t] = e.pose, e.covariance, e.ess, e.seconds
        spread = math.sqrt(e.covariance[0, 0] + e.covariance[1, 1])
        if narrowed is not None and spread < NARROW_SPREAD:
            loc.set_model(narrowed)
            if config.shrink_to is not None and config.shrink_to < loc.particles:
                loc.resample(config.shrink_to)
            narrowed, narrowed_at = None, t
        if relocalize is None or narrowed is not None or loc.log_evidence is None:
            continue  # only a gathered belief is watched
        drop, scans = relocalize
        evidence = loc.log_evidence
        if average is not None and evidence < average - drop:
            low += 1
        else:
            low = 0
            average = (
                evidence if average is None else average + EVIDENCE_RATE * (evidence - average)
            )
        if low >= scans:  # lost: a global localization afresh, as --init global
            start = replace(config, init="global", particles=None)
            fresh = localize_model(start, log, grid)
            loc.particles = start.particle_count
            loc.set_model(fresh.model)
            loc.initialize_global()
            narrowed = fresh.narrowed or setup.model
            average, low = None, 0
            relocalized.append(t)
    result = LocalizeResult(
        est,
        cov,
        ess,
        secs,
        log.odometry_at_scans(),
        truth,
        np.array([s.timestamp for s in log.scans]),
    )
    result.metrics = _metrics(result, config, k, log)
    result.metrics["relocalized_at_scans"] = relocalized
    if config.init == "global":
        result.metrics["narrowed_at_scan"] = narrowed_at
        result.metrics["particles_after_narrowing"] = loc.particles
    return result


def check_odometry(
    log: CarmenLog, odometry: np.ndarray, max_speed: float = 2.0, max_turn_rate: float = 3.0
) -> dict[str, Any]:
    """What the recovered raw odometry (N, 3) of ``log``'s scans looks like.

    - ``implausible``: the increments between scans faster than ``max_speed`` (m/s) or
      turning faster than ``max_turn_rate`` (rad/s) over the scans' timestamps, each
      with its scan, its line in the file, speed and turn rate (the first 50; the
      count in ``implausible_count``). Increments whose timestamps do not advance
      (logs that print them too coarsely, e.g. MIT CSAIL's) cannot be timed: their
      count is ``untimed_increments``.
    - With corrected poses (``log.corrected``): ``path_length_m`` (of the corrected
      path), the odometry's final position and heading errors, and ``drift_percent``,
      the final position error per 100 m travelled.
    """
    ts = np.array([s.timestamp for s in log.scans], np.float64)
    dt = np.diff(ts)
    moves = relative(odometry[:-1], odometry[1:])  # (N - 1, 3), robot frame
    trans = np.hypot(moves[:, 0], moves[:, 1])
    turn = np.abs(moves[:, 2])
    timed = dt > 0
    speed = np.where(timed, trans / np.where(timed, dt, 1.0), 0.0)
    rate = np.where(timed, turn / np.where(timed, dt, 1.0), 0.0)
    bad = np.nonzero(timed & ((speed > max_speed) | (rate > max_turn_rate)))[0] + 1
    out: dict[str, Any] = {
        "max_speed_m_s": max_speed,
        "max_turn_rate_rad_s": max_turn_rate,
        "implausible_count": int(len(bad)),
        "implausible": [
            {
                "scan": int(t),
                "line": int(log.scans[t].line),
                "speed_m_s": round(float(speed[t - 1]), 3),
                "turn_rate_rad_s": round(float(rate[t - 1]), 3),
            }
            for t in bad[:50]
        ],
        "untimed_increments": int((~timed).sum()),
    }
    if log.corrected:
        truth = log.poses()
        path = float(np.hypot(*np.diff(truth[:, :2], axis=0).T).sum())
        final = float(np.hypot(*(odometry[-1, :2] - truth[-1, :2])))
        heading = float(np.degrees(abs(wrap_angle(odometry[-1, 2] - truth[-1, 2]))))
        out.update(
            path_length_m=path,
            odometry_final_error_m=final,
            odometry_final_heading_error_deg=heading,
            drift_percent=100 * final / path if path > 0 else None,
        )
    return out


def _metrics(r: LocalizeResult, config: LocalizeConfig, k: int, log: CarmenLog) -> dict:
    n = len(r.estimates)
    out: dict[str, Any] = {
        "log": str(log.path),
        "scans": n,
        "model": config.model,
        "init": config.init,
        "particles": k,
        # The first update pays one-off costs (a learned model's map features of the
        # whole map: 5.6 s for the ACES map at 2 cm): reported apart, not in the mean
        # (a log has at least 2 scans, localize_log checks).
        "ms_per_scan": float(r.seconds[1:].mean() * 1e3),
        "ms_per_scan_median": float(np.median(r.seconds[1:]) * 1e3),
        "first_scan_ms": float(r.seconds[0] * 1e3),
        "skipped_lines": log.skipped_lines,
        "config": asdict(config),
        "odometry_check": check_odometry(log, r.odometry, config.max_speed, config.max_turn_rate),
    }
    if r.truth is None:
        out["note"] = "the log has no corrected poses: no error reported"
        return out
    error = np.hypot(*(r.estimates[:, :2] - r.truth[:, :2]).T)
    heading = np.abs((r.estimates[:, 2] - r.truth[:, 2] + math.pi) % (2 * math.pi) - math.pi)
    odo_error = np.hypot(*(r.odometry[:, :2] - r.truth[:, :2]).T)
    # The first scan from which the error stays within the radius to the end.
    outside = np.nonzero(error >= config.converge_radius)[0]
    converged = 0 if not len(outside) else (int(outside[-1]) + 1 if outside[-1] + 1 < n else None)
    under = np.nonzero(error < config.converge_radius)[0]
    first_under = int(under[0]) if len(under) else None
    chosen = np.zeros(n, bool)
    chosen[scan_indices(n, config.score)] = True
    chosen[: config.score_from] = False
    scored = chosen.copy()
    if converged is not None and config.init == "global":  # tracking scores from the start
        scored[:converged] = False
    if not scored.any():  # converged at the very end: no chosen scan after it
        scored = chosen
    since = " from convergence on" if converged and config.init == "global" else ""
    out.update(
        mean_error_m=float(error[scored].mean()),
        p95_error_m=float(np.percentile(error[scored], 95)),
        max_error_m=float(error[scored].max()),
        mean_heading_error_deg=float(np.degrees(heading[scored].mean())),
        converged_at_scan=converged,
        first_under_radius_at_scan=first_under,
        share_under_radius_after=(
            None
            if first_under is None
            else float((error[first_under:] < config.converge_radius).mean())
        ),
        scored_scans=int(scored.sum()),
        odometry_mean_error_m=float(odo_error.mean()),
        odometry_final_error_m=float(odo_error[-1]),
        note=(
            f"errors against the log's corrected poses over the {config.score}-numbered "
            f"scans{since} (a map from `pfnets map "
            f"build` uses the even-numbered scans)"
        ),
    )
    return out


def write_outputs(
    result: LocalizeResult, grid: OccupancyMap, out: str | Path, stem: str = "localize"
) -> dict[str, Path]:
    """Write ``<stem>.csv`` (one row per scan), ``<stem>.png`` (the map with the corrected
    path, the odometry and the estimate; beside it the position error of the estimate
    and of the odometry over the scans, the unscored ones before ``score_from`` shaded)
    and ``<stem>.json`` (the metrics) into ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for t, (e, c) in enumerate(zip(result.estimates, result.covariances, strict=True)):
        row: dict[str, Any] = {
            "scan": t,
            "timestamp": result.timestamps[t],
            "x": e[0],
            "y": e[1],
            "theta": e[2],
            "var_x": c[0, 0],
            "var_y": c[1, 1],
            "var_theta": c[2, 2],
            "ess": result.ess[t],
            "ms": result.seconds[t] * 1e3,
        }
        if result.truth is not None:
            g = result.truth[t]
            row.update(
                truth_x=g[0],
                truth_y=g[1],
                truth_theta=g[2],
                error_m=float(np.hypot(e[0] - g[0], e[1] - g[1])),
            )
        rows.append(row)
    paths = {k: out / f"{stem}.{k}" for k in ("csv", "png", "json")}
    atomic_write_csv(paths["csv"], rows)
    fig, (ax, err) = plt.subplots(1, 2, figsize=(13, 6), gridspec_kw={"width_ratios": [1.6, 1]})
    shown = np.where(grid.walls, 1.0, np.where(grid.free, 0.0, 0.25))
    ax.imshow(shown, origin="lower", extent=grid.extent, cmap="gray_r", vmin=0, vmax=1)
    if result.truth is not None:
        ax.plot(*result.truth[:, :2].T, color="tab:green", lw=1.2, label="corrected (truth)")
    ax.plot(*result.odometry[:, :2].T, color="tab:orange", lw=0.8, label="raw odometry")
    check = result.metrics.get("odometry_check", {})
    flagged = [f["scan"] for f in check.get("implausible", [])]
    if flagged:
        ax.plot(*result.odometry[flagged, :2].T, "x", color="tab:red", ms=6,
                label=f"implausible odometry ({check['implausible_count']})")  # fmt: skip
    ax.plot(*result.estimates[:, :2].T, color="tab:blue", lw=0.8, ls="--", label="estimate")
    # The view: the map's known cells and the true path (raw odometry may wander far off).
    known = np.argwhere(grid.walls | grid.free)
    if len(known):
        lo = grid.origin[:2] + known.min(0)[::-1] * grid.resolution
        hi = grid.origin[:2] + (known.max(0)[::-1] + 1) * grid.resolution
        if result.truth is not None:
            lo = np.minimum(lo, result.truth[:, :2].min(0))
            hi = np.maximum(hi, result.truth[:, :2].max(0))
        ax.set_xlim(lo[0] - 1, hi[0] + 1)
        ax.set_ylim(lo[1] - 1, hi[1] + 1)
    m = result.metrics
    title = f"{Path(m['log']).name}: {m['model']}, {m['init']}, K = {m['particles']}"
    if "mean_error_m" in m:
        title += f"\nmean error {m['mean_error_m']:.3f} m, p95 {m['p95_error_m']:.3f} m"
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="upper left", bbox_to_anchor=(0, -0.12), ncol=4, fontsize=8)
    ax.set_aspect("equal")
    # The position error over the log (log scale): where the filter strays and recovers.
    if result.truth is not None:
        scans = np.arange(len(result.estimates))
        off = np.hypot(*(result.estimates[:, :2] - result.truth[:, :2]).T)
        odo = np.hypot(*(result.odometry[:, :2] - result.truth[:, :2]).T)
        err.semilogy(scans, np.maximum(odo, 1e-3), color="tab:orange", lw=0.8, label="raw odometry")
        err.semilogy(scans, np.maximum(off, 1e-3), color="tab:blue", lw=0.8, label="estimate")
        start = int(m.get("config", {}).get("score_from", 0))
        if start:
            err.axvspan(0, start, color="0.85", label="not scored")
        err.set_xlabel("scan")
        err.set_ylabel("position error (m)")
        err.legend(fontsize=8)
        err.grid(True, which="both", alpha=0.3)
    else:
        err.axis("off")
    with atomic_path(paths["png"]) as tmp:
        fig.savefig(tmp, dpi=90, format="png", bbox_inches="tight")
    plt.close(fig)
    atomic_write_text(paths["json"], json.dumps(m, indent=2) + "\n")
    return paths
