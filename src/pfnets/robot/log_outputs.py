"""What a run over a log leaves behind: its files (:func:`write_outputs`: the trajectory
as CSV, a plot over the map, the report as JSON) and the particle clouds a pose bag
shows (:func:`particle_cloud`)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from pfnets.atomic import atomic_write_csv, atomic_write_text
from pfnets.io.rosmap import OccupancyMap
from pfnets.robot.localizer import Localizer
from pfnets.robot.log_run import LocalizeResult

__all__ = ["particle_cloud", "write_outputs"]


def particle_cloud(loc: Localizer, count: int) -> np.ndarray:
    """Up to ``count`` particles of ``loc``'s belief, (count, 3) x m, y m, theta rad: drawn
    by weight at evenly spaced points of the weights' cumulative sum (no random draw),
    all of them when the belief has no more."""
    states, log_w = loc.states, loc.log_weights
    if states is None or log_w is None:
        raise RuntimeError("particle_cloud: the localizer is not initialized")
    if len(states) <= count:
        return states.astype(np.float64)
    w = np.exp(log_w - log_w.max())
    edges = np.cumsum(w / w.sum())
    picks = np.searchsorted(edges, (np.arange(count) + 0.5) / count)
    return states[np.minimum(picks, len(states) - 1)].astype(np.float64)


def write_outputs(
    result: LocalizeResult, grid: OccupancyMap, out: str | Path, stem: str = "localize"
) -> dict[str, Path]:
    """Write ``<stem>.csv`` (one row per scan), ``<stem>.png`` (the map with the corrected
    path, the odometry and the estimate; beside it the position error of the estimate
    and of the odometry over the scans, the unscored ones before ``score_from`` shaded:
    :func:`~pfnets.viz.plot_log_localization`) and ``<stem>.json`` (the metrics) into
    ``out``."""
    # Lazily: matplotlib is loaded only where a figure is drawn.
    from pfnets.viz import plot_log_localization

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {k: out / f"{stem}.{k}" for k in ("csv", "png", "json")}
    atomic_write_csv(paths["csv"], _trajectory_rows(result))
    plot_log_localization(
        grid, result.estimates, result.odometry, result.truth, result.metrics, paths["png"]
    )
    atomic_write_text(paths["json"], json.dumps(result.metrics, indent=2) + "\n")
    return paths


def _trajectory_rows(result: LocalizeResult) -> list[dict[str, Any]]:
    """The CSV rows of ``result``, one per scan: the estimate (m, m, rad), its variances,
    ESS, the update's ms, and with corrected poses the truth and the position error (m)."""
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
    return rows
