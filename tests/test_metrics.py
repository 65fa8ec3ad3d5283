"""Evaluation metrics on hand-made estimates, against hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pfnets.metrics import localization_metrics, position_errors


def test_metrics_on_hand_made_estimates():
    # Two trajectories of 4 steps. Trajectory 0 is off by 3-4-5 triangles (0.5 m) at every
    # step; trajectory 1 is exact except 2 m off in x at step 0.
    poses = np.zeros((2, 4, 3))
    est = np.zeros((2, 4, 3))
    est[0, :, 0], est[0, :, 1] = 0.3, 0.4
    est[1, 0, 0] = 2.0
    m = localization_metrics(est, poses, success_window=3)
    # squared errors: 4 x 0.25 + 4.0 + 3 x 0 = 5.0 over 8 entries
    assert m["rmse_cm"] == pytest.approx(100 * math.sqrt(5.0 / 8))
    # per trajectory: 0.5 and sqrt(4 / 4) = 1.0
    assert m["mean_rmse_cm"] == pytest.approx(100 * 0.75)
    # both are below 1 m over the last 3 steps
    assert m["success_rate"] == 1.0
    assert m["error_per_step_cm"] == pytest.approx([125.0, 25.0, 25.0, 25.0])
    assert m["trajectories"] == 2 and m["steps"] == 4


def test_success_needs_every_step_of_the_window():
    poses = np.zeros((3, 100, 3))
    est = np.zeros((3, 100, 3))
    est[0, :75, 0] = 5.0  # wrong early, right for the last 25 steps: success
    est[1, 80, 0] = 1.0  # exactly 1 m once in the window: not "below 1 m"
    est[2, 99, 1] = 0.99  # 99 cm at the last step: success
    m = localization_metrics(est, poses)
    assert m["success_rate"] == pytest.approx(2 / 3)
    assert m["success_window"] == 25


def test_heading_error_wraps():
    poses = np.zeros((1, 2, 3))
    poses[..., 2] = math.pi - 0.05
    est = np.zeros((1, 2, 3))
    est[..., 2] = -math.pi + 0.05
    assert localization_metrics(est, poses)["heading_rmse_deg"] == pytest.approx(math.degrees(0.1))


def test_bad_shapes():
    with pytest.raises(ValueError, match=r"\(N, T, 3\)"):
        position_errors(np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="alike"):
        position_errors(np.zeros((2, 3, 3)), np.zeros((2, 4, 3)))
