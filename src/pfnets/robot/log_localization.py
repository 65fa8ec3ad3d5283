"""Localize along a recorded robot log on a map: ``pfnets localize``.

:func:`localize_log` runs a :class:`~pfnets.robot.localizer.Localizer` over a CARMEN log:
the log's raw odometry (:meth:`~pfnets.io.carmen.CarmenLog.motions`) moves the
particles, every scan weighs them. The filter is one of the classical ones
(``beam``, ``likelihood-field``) set up for the log's scan layout, or a trained
model file (:func:`localize_model`). After each scan a
:class:`~pfnets.robot.relocalization.Relocalization` says whether a global run narrows
its likelihood or a lost belief starts afresh. Where the log carries corrected poses
(a SLAM result, as the Radish logs), the estimate is scored against them
(:mod:`~pfnets.robot.log_metrics`).

:func:`write_outputs` writes the trajectory (CSV), a plot over the map (PNG,
:func:`~pfnets.viz.plot_log_localization`) and the report (JSON).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from tqdm import tqdm

from pfnets.errors import ConfigError, LogFileError
from pfnets.filtering import numpy_belief
from pfnets.io.carmen import CarmenLog
from pfnets.io.rosmap import OccupancyMap
from pfnets.localization import MapBatch, scan_filter_kinds
from pfnets.robot.localizer import Localizer
from pfnets.robot.log_fit import fit_warnings, scan_fit
from pfnets.robot.log_metrics import check_odometry, run_metrics
from pfnets.robot.log_models import (
    LogModel,
    finetuned_scans,
    learned_views,
    localize_model,
    model_scans,
    scan_layout,
    scan_ranges,
)
from pfnets.robot.log_outputs import particle_cloud, write_outputs
from pfnets.robot.log_proposal import initialize_global, matched_proposal, set_scan
from pfnets.robot.log_run import LocalizeConfig, LocalizeResult
from pfnets.robot.relocalization import Decision, Relocalization
from pfnets.robot.scan_matching import scan_odometry, still_odometry

# The set-up of models for a log lives in log_models; its names stay importable here.
__all__ = [
    "check_odometry",
    "finetuned_scans",
    "learned_views",
    "LocalizeConfig",
    "LocalizeResult",
    "LogModel",
    "localize_log",
    "localize_model",
    "model_scans",
    "scan_ranges",
    "scan_layout",
    "write_outputs",
]


def localize_log(
    log: CarmenLog,
    grid: OccupancyMap,
    config: LocalizeConfig = LocalizeConfig(),  # noqa: B008 (immutable)
    progress: bool = True,
    cloud: int = 0,
    kidnap: tuple[int, tuple[float, float, float]] | None = None,
) -> LocalizeResult:
    """Filter ``log`` on ``grid`` with ``config``; returns the estimates and metrics.

    ``cloud``: also keep up to this many particles of each scan's belief (drawn by their
    weights, systematically, so that no random draw of the filter's changes) in the
    result's ``particles``, as AMCL's ``/particlecloud`` shows them.

    ``kidnap``: (scan, (dx m, dy m, dtheta rad)): just before that scan every particle
    is moved by the offset in the world frame, as if the robot had been carried off
    (the belief is now wrong, the scans go on): a test of relocalization."""
    if len(log.scans) < 2:
        raise LogFileError(f"{log.path}: needs at least 2 scans, got {len(log.scans)}")
    if config.score_from is not None and config.score_from >= len(log.scans):
        raise ConfigError(
            f"score_from: {config.score_from} is past the log's last scan ({len(log.scans) - 1})"
        )
    setup = localize_model(config, log, grid)
    if config.score_from is None:  # a model fine-tuned on this log is scored on the rest
        config = replace(config, score_from=setup.trained_scans)
    motions = log.motions() if config.odometry == "log" else scan_odometry(log, config.max_range)
    loc = _localizer(setup, config, log)
    n = len(log.scans)
    est, cov = np.zeros((n, 3)), np.zeros((n, 3, 3))
    ess, secs = np.zeros(n), np.zeros(n)
    switch = _Switching(config, log, grid, setup, loc)
    clouds: list[np.ndarray] = []
    for t in tqdm(range(n), desc=f"localize {log.path.name}", disable=not progress, leave=False):
        scan = {switch.reading.model.sensors[0]: switch.reading.ranges[t]}
        if kidnap is not None and t == kidnap[0] and loc.states is not None:
            loc.states = loc.states + np.asarray(kidnap[1], np.float32)
        set_scan(loc, log, t)
        e = loc.update(motions[t] if t else None, scan)
        est[t], cov[t], ess[t], secs[t] = e.pose, e.covariance, e.ess, e.seconds
        if cloud:
            clouds.append(particle_cloud(loc, cloud))
        switch.after(t, math.sqrt(e.covariance[0, 0] + e.covariance[1, 1]))
    truth, stamps = log.poses() if log.corrected else None, [s.timestamp for s in log.scans]
    result = LocalizeResult(est, cov, ess, secs, log.odometry_at_scans(), truth,
                            np.array(stamps), particles=clouds if cloud else None)  # fmt: skip
    result.metrics = run_metrics(result, config, log)
    fit = scan_fit(log, grid, est)  # the run's own evidence: warns where scoring cannot
    result.metrics.update(fit=fit, warnings=fit_warnings(fit, "the map"))
    if config.odometry == "log" and still_odometry(motions):
        result.metrics["warnings"].append(
            "the log's odometry is still for most scans (no motion between them): try "
            "--odometry scans --scan-match 0.1 (laser odometry, and particles drawn where "
            "each scan fits the map)"
        )
    result.metrics["relocalized_at_scans"] = switch.relocalized
    if switch.handed_back:
        result.metrics["handed_back_at_scans"] = switch.handed_back
    if config.init == "global":
        result.metrics["narrowed_at_scan"] = switch.narrowed_at
        result.metrics["particles_after_narrowing"] = loc.particles
    return result


def _localizer(setup: LogModel, config: LocalizeConfig, log: CarmenLog) -> Localizer:
    """The localizer of ``setup`` with ``config``'s settings and initial belief (for
    ``init`` tracking around the first scan's pose)."""
    loc = Localizer(
        setup.model,
        setup.grid,
        particles=config.particle_count,
        transition_noise=setup.transition_noise,
        resample_ess=config.resample_ess,
        seed=config.seed,
        keep_on_map=config.keep_on_map,
        motion_outliers=config.motion_outliers,
        outlier_std=config.outlier_std,
        recovery=config.recovery,
        proposal=matched_proposal(config, log, setup.grid),
    )
    if config.init == "tracking":
        loc.initialize(log.scans[0].pose, config.init_std)
    else:
        initialize_global(loc, config, log, setup.grid)
    return loc


#: Scans a learned run, relocalized by the likelihood field, tracks with the narrowed
#: likelihood field (not relocalizing again) before the learned model takes over again.
HAND_BACK = 20


class _Switching:
    """The models a run over a log switches between, after each scan (``after``).

    A classical run: a global start narrows its likelihood once gathered; a lost
    likelihood field (evidence in nats) localizes afresh. A learned run is watched on its
    evidence's running spread and (``relocalize_field``) on the likelihood field's
    evidence of its belief, in nats; lost, it localizes afresh with the likelihood field
    (K = 100,000), which narrows, is watched as a classical run is (so a look-alike place
    it settled on is left again) and, after :data:`HAND_BACK` steady scans, hands the
    belief back to the learned model, thinned to its K."""

    def __init__(
        self, config: LocalizeConfig, log: CarmenLog, grid: OccupancyMap, setup: LogModel,
        loc: Localizer,
    ) -> None:  # fmt: skip
        self.config, self.log, self.grid, self.setup, self.loc = config, log, grid, setup, loc
        self.learned = config.model not in scan_filter_kinds()
        # The beam model's evidence swings too much to watch (it relocalized 20 times on
        # freiburg-079 with no kidnap).
        self.policy = Relocalization(
            config.relocalize_learned if self.learned else
            config.relocalize if config.model == "likelihood-field" else None,
            narrowing=setup.narrowed is not None, in_spreads=self.learned,
        )  # fmt: skip
        # The setup whose scans are read; the model (and setup) a narrowing switches to.
        self.reading, self.narrow_setup = setup, setup
        self.narrow_to = setup.narrowed or setup.model
        self.narrowed_at: int | None = None
        self.relocalized: list[int] = []
        self.handed_back: list[int] = []
        self.steady: int | None = None  # a learned run's scans in the narrowed field
        self.field: LogModel | None = None
        if self.learned and config.relocalize_field is not None:
            self.field = localize_model(LocalizeConfig(), log, grid)
            g = self.field.grid
            self.field_score = self.field.model.online_scorer(
                MapBatch.from_grid(g.walls, g.resolution, g.origin)
            )
            self.field_policy = Relocalization(config.relocalize_field)

    def field_evidence(self, t: int) -> float | None:
        """The likelihood field's log evidence of scan ``t`` under the belief (nats)."""
        states, log_w = self.loc.states, self.loc.log_weights
        if self.field is None or states is None or log_w is None:
            return None
        scan = {self.field.model.sensors[0]: self.field.ranges[t]}
        return numpy_belief.log_sum_exp(log_w + self.field_score(states, scan))

    def after(self, t: int, spread: float) -> None:
        """Act on scan ``t``'s belief (its position spread, metres) and evidence."""
        decision = self.policy.step(spread, self.loc.log_evidence)
        if self.field is not None and self.steady is None:  # the learned model in charge
            if self.field_policy.step(spread, self.field_evidence(t)) is Decision.RELOCALIZE:
                decision = Decision.RELOCALIZE
        if decision is Decision.NARROW:
            self.loc.set_model(self.narrow_to, self.narrow_setup.grid)
            self.reading = self.narrow_setup
            self._thin(self.config.shrink_to)
            self.narrowed_at = t
            if self.steady is not None:
                self.steady = 0
        elif decision is Decision.RELOCALIZE:
            self.reading = fresh = _start_global(self.loc, self.config, self.log, self.grid, t)
            self.narrow_to, self.narrow_setup = fresh.narrowed or fresh.model, fresh
            if self.learned:  # watched as a likelihood-field run until handed back
                self.policy = Relocalization(LocalizeConfig().relocalize, narrowing=True)
                self.steady = -1  # counting starts at the narrowing
            self.relocalized.append(t)
        elif self.steady is not None and self.steady >= 0:
            self.steady += 1
            if self.steady >= HAND_BACK:
                self.loc.set_model(self.setup.model, self.setup.grid)
                self.reading, self.steady = self.setup, None
                self._thin(self.config.particle_count)
                self.policy = Relocalization(self.config.relocalize_learned, in_spreads=True)
                if self.field is not None:
                    self.field_policy = Relocalization(self.config.relocalize_field)
                self.handed_back.append(t)

    def _thin(self, keep: int | None) -> None:
        if keep is not None and keep < self.loc.particles:
            self.loc.resample(keep)


def _start_global(
    loc: Localizer, config: LocalizeConfig, log: CarmenLog, grid: OccupancyMap, scan: int
) -> LogModel:
    """Start ``loc`` on a global localization afresh, as ``init`` global does (its K, its
    model, its global belief from scan ``scan``; for a learned model, the likelihood
    field's); returns that run's setup."""
    start = replace(config, init="global", particles=None)
    if config.model not in scan_filter_kinds():  # the classical settings at their defaults
        default = LocalizeConfig()
        start = replace(
            default, init="global", seed=config.seed, keep_on_map=config.keep_on_map,
            global_start=config.global_start,
        )  # fmt: skip
    fresh = localize_model(start, log, grid)
    loc.particles = start.particle_count
    loc.set_model(fresh.model, fresh.grid)
    initialize_global(loc, start, log, fresh.grid, scan)
    return fresh
