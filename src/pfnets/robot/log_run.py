"""A localization run over a recorded log: what it is set with (:class:`LocalizeConfig`)
and what it gives back (:class:`LocalizeResult`).

:func:`~pfnets.robot.log_localization.localize_log` runs it,
:mod:`~pfnets.robot.log_metrics` scores it; both names are also importable from
:mod:`pfnets.robot.log_localization`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from pfnets.errors import ConfigError, check_count
from pfnets.robot.relocalization import check_relocalize

__all__ = ["LocalizeConfig", "LocalizeResult"]


@dataclass(frozen=True)
class LocalizeConfig:
    """How :func:`~pfnets.robot.log_localization.localize_log` filters a log.

    Attributes:
        model: ``beam``, ``likelihood-field`` or a model file's path.
        init: ``tracking`` (a Gaussian around the first scan's pose with
            ``init_std``) or ``global`` (uniform over the map's free space).
        particles: K (None: 2,000 for tracking, 100,000 for global: with 20,000 the
            ACES building's look-alike blocks trap 2 of 5 seeds).
        shrink_to: a global run thins its belief to this many particles once it has
            gathered (its position spread under ``NARROW_SPREAD``,
            :mod:`~pfnets.robot.relocalization`; None: keep K).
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
        score_from: scans before this one are not scored. None: 0, or, for a model
            fine-tuned on this log's first scans (:mod:`~pfnets.robot.log_finetune`; its
            file names the log), the first scan it never trained on.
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
            (:func:`~pfnets.robot.log_metrics.check_odometry`).
        relocalize: (drop, scans): the likelihood field, once gathered, starts a global
            localization afresh (K = 100,000 -> ``shrink_to``, as ``init`` global) when
            ``scans`` scans in a row each have a log evidence (``Localizer.log_evidence``)
            more than ``drop`` below the running average of the scans before them: the
            robot was kidnapped, or the belief settled on a wrong place. None: off. (The
            drop is in the likelihood field's log-likelihood units; the beam model and
            learned models never relocalize.) Tuned on the shipped logs: (60, 5) came
            back 6-10 scans after a 5 m kidnap on each and never fired without one.
        relocalize_learned: (drop, scans) the same for a learned model, whose evidence
            has no fixed scale (its ``observation_scale`` stretches it): ``drop`` in
            running standard deviations of its evidence. It localizes afresh with the
            likelihood field (K = 100,000, fast), and once that has gathered the learned
            model takes the belief over again, thinned to its K. None: off. (4, 3): on
            the shipped model's evidence over the three shared logs, 3 spreads fired
            falsely on freiburg-079 (scans 60 and 413) and 4 never did.
        relocalize_field: (drop, scans): a learned run also relocalizes (as
            ``relocalize_learned`` does) when the likelihood field's log evidence of its
            belief stays ``drop`` nats below its running average for ``scans`` scans (a
            learned model's own evidence barely moved after a 5 m kidnap on freiburg-079:
            2 spreads). None: off. (48, 6): chosen on the evidence recorded along the
            three shared logs (the runs are the same up to a first firing, so the record
            says exactly where a rule fires): 44 or 45 over 5-6 scans fired on
            freiburg-079 at scan 1,144 without a kidnap (where the learned filter drifted
            1.7 m off), 46-48 over 6 scans fire 5-8 scans after its kidnap, 50-54 only
            after 37 scans; tuned on those logs, not held out.
        recovery: (alpha_slow, alpha_fast) of AMCL's random-particle injection, or None
            (off by default: on freiburg-079 with a global start it injected at a
            look-alike place in 2 of 5 seeds and lost the robot for 1,500 scans).
        odometry: the motion between scans: ``log`` (the log's odometry) or ``scans``
            (laser odometry: each scan matched to the one before it,
            :mod:`~pfnets.robot.scan_matching`, for a log whose odometry is missing or
            frozen; a run on the log's odometry warns when it is still for most scans).
        scan_match: a share of the particles drawn, after each motion, around the pose
            where the scan fits the map best near the belief
            (:class:`~pfnets.robot.map_matching.MatchedProposal`; 0: off): for motion the
            odometry knows badly (Örebro's laser odometry).
        global_start: a global belief ``uniform`` over the free space, or ``search``:
            around the poses of the map where the first scan fits best
            (:func:`~pfnets.robot.log_proposal.initialize_global`), also when a lost run
            localizes afresh. ``search`` converged on the first scan on Örebro (5 of 5
            seeds; uniform: never) and at scan 0 or 1 on the other shared logs, and a
            kidnapped likelihood field on freiburg-079 was back after 7 scans (uniform:
            654; ``scripts/radish_matching.py``, ``scripts/radish_kidnap.py``).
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
    score_from: int | None = None
    sectors: tuple[float, ...] | None = None
    seed: int = 0
    keep_on_map: float | None = 0.3
    motion_outliers: float = 0.05
    outlier_std: tuple[float, float, float] = (0.05, 0.05, 0.05)
    recovery: tuple[float, float] | None = None
    relocalize: tuple[float, int] | None = (60.0, 5)
    relocalize_learned: tuple[float, int] | None = (4.0, 3)
    relocalize_field: tuple[float, int] | None = (48.0, 6)
    max_speed: float = 2.0
    max_turn_rate: float = 3.0
    odometry: str = "log"
    scan_match: float = 0.0
    global_start: str = "search"
    overrides: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        check_relocalize(self.relocalize)
        check_relocalize(self.relocalize_learned, "relocalize_learned")
        check_relocalize(self.relocalize_field, "relocalize_field")
        if not (self.max_speed > 0 and self.max_turn_rate > 0):
            raise ConfigError(
                f"max_speed, max_turn_rate: expected > 0, got {self.max_speed}, "
                f"{self.max_turn_rate}"
            )
        if self.odometry not in ("log", "scans"):
            raise ConfigError(f"odometry: expected log or scans, got {self.odometry!r}")
        if not 0 <= self.scan_match < 1:
            raise ConfigError(f"scan_match: expected a share in [0, 1), got {self.scan_match}")
        if self.global_start not in ("uniform", "search"):
            raise ConfigError(
                f"global_start: expected uniform or search, got {self.global_start!r}"
            )
        if self.init not in ("tracking", "global"):
            raise ConfigError(f"init: expected tracking or global, got {self.init!r}")
        if self.score not in ("odd", "even", "all"):
            raise ConfigError(f"score: expected odd, even or all, got {self.score!r}")
        if self.sectors is not None and not len(self.sectors):
            raise ConfigError("sectors: expected at least one view offset (degrees), or None")
        if self.score_from is not None and not (int(self.score_from) == self.score_from >= 0):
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

    def unused(self, classical: bool) -> list[str]:
        """The settings away from their defaults that the model does not read: a learned
        model (``classical`` False) its own beams, likelihood and motion noise, so none
        of the classical filters' (``beams``, ``z_hit``, ``z_rand``, ``sigma_hit``,
        ``combine``, ``alphas``, ``overrides``); the classical filters read no
        ``sectors``, and the beam model no ``z_hit`` / ``z_rand`` (its mixture is
        ``ClassicalConfig``'s, set by ``overrides``)."""
        if classical:
            names = ["sectors", "relocalize_learned", "relocalize_field"]
            names += ["z_hit", "z_rand", "relocalize"] if self.model == "beam" else []
        else:
            names = ["beams", "z_hit", "z_rand", "sigma_hit", "combine", "alphas", "overrides"]
            names += ["relocalize"]
        defaults = {f.name: f.default for f in fields(self)}
        return [n for n in names if getattr(self, n) != defaults[n]]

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
    """What :func:`~pfnets.robot.log_localization.localize_log` measured; arrays over the
    log's N scans."""

    estimates: np.ndarray  # (N, 3)
    covariances: np.ndarray  # (N, 3, 3)
    ess: np.ndarray  # (N,)
    seconds: np.ndarray  # (N,) per update
    odometry: np.ndarray  # (N, 3) raw dead reckoning
    truth: np.ndarray | None  # (N, 3) corrected poses, if the log has them
    timestamps: np.ndarray  # (N,)
    metrics: dict[str, Any] = field(default_factory=dict)
    #: Per scan, a sample of its particles (K', 3) (``localize_log(cloud=)``); else None.
    particles: list[np.ndarray] | None = None
