"""Localization metrics as the paper reports them.

Convention: estimates and true poses are (N, T, 3) arrays of (x, y, theta)
in metres and radians; errors are position errors, Euclidean in x, y.
"""

from __future__ import annotations

import numpy as np

from pfnets.errors import ShapeError
from pfnets.geometry import wrap_angle

__all__ = ["position_errors", "localization_metrics"]


def position_errors(estimates: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """Position error (N, T) in metres between estimates and true poses (N, T, 3)."""
    estimates, poses = np.asarray(estimates), np.asarray(poses)
    if estimates.shape != poses.shape or estimates.ndim != 3 or estimates.shape[-1] != 3:
        raise ShapeError(
            f"expected estimates and poses (N, T, 3) alike, got {estimates.shape} and {poses.shape}"
        )
    return np.linalg.norm(estimates[..., :2] - poses[..., :2], axis=-1)


def localization_metrics(
    estimates: np.ndarray,
    poses: np.ndarray,
    success_window: int = 25,
    success_threshold: float = 1.0,
) -> dict:
    """The paper's metrics over N trajectories of T steps.

    Returns a JSON-able dict:
        ``rmse_cm``: sqrt of the mean squared position error over every trajectory
        and step (the paper's "RMSE"), centimetres; ``mean_rmse_cm``: the mean over
        trajectories of each one's RMSE; ``success_rate`` (0..1): the fraction of
        trajectories whose error is below ``success_threshold`` metres at every one
        of the last ``success_window`` steps; ``error_per_step_cm`` (T,): mean error
        at each step; ``heading_rmse_deg``: RMSE of the wrapped heading error;
        ``trajectories`` N and ``steps`` T.
    """
    err = position_errors(estimates, poses)
    n, t = err.shape
    if n == 0 or t == 0:
        raise ShapeError("expected at least one trajectory of at least one step")
    window = min(success_window, t)
    per_traj = np.sqrt((err**2).mean(axis=1))
    dth = wrap_angle(np.asarray(estimates)[..., 2] - np.asarray(poses)[..., 2])
    return {
        "trajectories": int(n),
        "steps": int(t),
        "rmse_cm": float(100 * np.sqrt((err**2).mean())),
        "mean_rmse_cm": float(100 * per_traj.mean()),
        "success_rate": float((err[:, t - window :] < success_threshold).all(axis=1).mean()),
        "success_window": int(window),
        "error_per_step_cm": (100 * err.mean(axis=0)).round(2).tolist(),
        "heading_rmse_deg": float(np.degrees(np.sqrt((dth**2).mean()))),
    }
