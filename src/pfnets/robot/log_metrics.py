"""The metrics of a localization run over a log (:func:`run_metrics`) and the check of a
log's raw odometry (:func:`check_odometry`).

Where the log carries corrected poses (a SLAM result, as the Radish logs), the
estimate is scored against them:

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
"""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

import numpy as np

from pfnets.geometry import relative, wrap_angle
from pfnets.io.carmen import CarmenLog
from pfnets.robot.log_mapping import scan_indices
from pfnets.robot.log_run import LocalizeConfig, LocalizeResult

__all__ = ["check_odometry", "run_metrics"]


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


def run_metrics(r: LocalizeResult, config: LocalizeConfig, log: CarmenLog) -> dict[str, Any]:
    """The metrics (a JSON-able dict, see the module's docstring) of ``r``, the run of
    ``config`` over ``log``."""
    out: dict[str, Any] = {
        "log": str(log.path),
        "scans": len(r.estimates),
        "model": config.model,
        "init": config.init,
        "particles": config.particle_count,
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
    else:
        out.update(_truth_metrics(r.estimates, r.odometry, r.truth, config))
    return out


def _truth_metrics(
    estimates: np.ndarray, odometry: np.ndarray, truth: np.ndarray, config: LocalizeConfig
) -> dict[str, Any]:
    """The scores of ``estimates`` (N, 3) and of the raw ``odometry`` (N, 3) against the
    log's corrected poses ``truth`` (N, 3): errors in metres and degrees, scans as indices."""
    n = len(estimates)
    error = np.hypot(*(estimates[:, :2] - truth[:, :2]).T)
    heading = np.abs(wrap_angle(estimates[:, 2] - truth[:, 2]))
    odo_error = np.hypot(*(odometry[:, :2] - truth[:, :2]).T)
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
    return {
        "mean_error_m": float(error[scored].mean()),
        "p95_error_m": float(np.percentile(error[scored], 95)),
        "max_error_m": float(error[scored].max()),
        "mean_heading_error_deg": float(np.degrees(heading[scored].mean())),
        "converged_at_scan": converged,
        "first_under_radius_at_scan": first_under,
        "share_under_radius_after": (
            None
            if first_under is None
            else float((error[first_under:] < config.converge_radius).mean())
        ),
        "scored_scans": int(scored.sum()),
        "odometry_mean_error_m": float(odo_error.mean()),
        "odometry_final_error_m": float(odo_error[-1]),
        "note": (
            f"errors against the log's corrected poses over the {config.score}-numbered "
            f"scans{since} (a map from `pfnets map build` uses the even-numbered scans)"
        ),
    }
