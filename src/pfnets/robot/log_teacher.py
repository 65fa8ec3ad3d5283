"""Self-training labels: a classical filter's poses as the learned filter's teacher.

A user at a new site has the map and raw logs, not a SLAM-corrected trajectory. The
likelihood field tracks such logs to a few centimetres (``docs/realworld.md``), so its
estimates can stand in for the corrected poses when the learned filter is fine-tuned on
a log's first part (:func:`~pfnets.robot.log_finetune.finetune_log` with ``teacher=``).

The teacher reads no corrected pose: it runs on a copy of the log whose scan poses are
NaN (:meth:`~pfnets.io.carmen.CarmenLog.with_poses`), localizing globally (a raw log
gives no start in the map's frame). Its particle spread is each label's uncertainty:
a scan where the teacher's position spread is above ``max_spread`` is not trained on.
Before the teacher first settles, its poses are the first settled one carried back by
the odometry, as the filter moves its particles (they start the scale choice's tracking
and are not trained on unless they too are settled).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from pfnets.errors import ConfigError
from pfnets.geometry import compose, relative
from pfnets.io import CarmenLog, OccupancyMap
from pfnets.localization.classical import scan_filter_kinds
from pfnets.robot.log_localization import localize_log
from pfnets.robot.log_run import LocalizeConfig

__all__ = ["TeacherConfig", "teach"]


@dataclass(frozen=True)
class TeacherConfig:
    """The teacher of a self-training fine-tune.

    Attributes:
        model: the classical filter (``likelihood-field`` or ``beam``).
        max_spread: metres: scans whose teacher position spread (the square root of the
            belief's x and y variances summed) is above are not trained on.
        particles: the teacher's K at its global start (None: ``pfnets localize``'s).
        seed: seeds the teacher's draws.
    """

    model: str = "likelihood-field"
    max_spread: float = 0.1
    particles: int | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        if self.model not in scan_filter_kinds():
            raise ConfigError(
                f"teacher: expected a classical filter, one of {list(scan_filter_kinds())}, "
                f"got {self.model!r}"
            )
        if not self.max_spread > 0:
            raise ConfigError(f"teacher_spread: expected metres > 0, got {self.max_spread}")


def teach(
    log: CarmenLog,
    grid: OccupancyMap,
    scans: int,
    config: TeacherConfig = TeacherConfig(),  # noqa: B008 (immutable)
    progress: bool = True,
) -> tuple[CarmenLog, np.ndarray, dict]:
    """The teacher's labels for the first ``scans`` scans of ``log`` on ``grid``.

    Returns (those scans as a log whose poses are the teacher's, counted as the truth;
    (scans,) bool: the scans settled enough to train on; a record: the teacher's
    settings, the scans it settled on, its median spread (m), its ms per scan). Raises
    :class:`ConfigError` when the teacher never settles.
    """
    blind = log.head(scans).with_poses(None)
    teacher = LocalizeConfig(
        model=config.model, init="global", particles=config.particles, seed=config.seed
    )
    run = localize_log(blind, grid, teacher, progress=progress)
    spread = np.sqrt(run.covariances[:, 0, 0] + run.covariances[:, 1, 1])
    keep = spread <= config.max_spread
    if not keep.any():
        raise ConfigError(
            f"teacher: the {config.model} filter never settled on {log.path.name}'s first "
            f"{scans} scans (its position spread stays above {config.max_spread} m, the "
            f"least {spread.min():.2f} m): no labels to train on"
        )
    first = int(np.argmax(keep))
    poses = run.estimates.copy()
    odometry = blind.odometry_at_scans()
    back = relative(np.broadcast_to(odometry[first], (first, 3)), odometry[:first])
    poses[:first] = compose(np.broadcast_to(poses[first], (first, 3)), back)
    record = {
        **asdict(config),
        "scans": scans,
        "settled_scans": int(keep.sum()),
        "first_settled_scan": first,
        "median_spread_m": float(np.median(spread[keep])),
        "ms_per_scan": run.metrics["ms_per_scan"],
        "particles_at_start": teacher.particle_count,
    }
    if not math.isfinite(record["median_spread_m"]):
        raise ConfigError(f"teacher: the {config.model} filter's spread is not finite")
    return blind.with_poses(poses), keep, record
