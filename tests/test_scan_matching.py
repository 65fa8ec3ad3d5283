"""Laser odometry (pfnets.robot.scan_matching): ICP recovers a known motion, the ACES
log's scans give its motions to centimetres, and a log with still odometry warns."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from tests_support import carmen_head

from pfnets.errors import ConfigError
from pfnets.geometry import relative, wrap_angle
from pfnets.io import read_carmen, read_ros_map
from pfnets.robot.log_localization import LocalizeConfig, localize_log
from pfnets.robot.scan_matching import best_match, match_scans, scan_odometry, still_odometry

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "radish"


def _room_points(rng: np.random.Generator) -> np.ndarray:
    """(M, 2) points on the walls of an L-shaped room (metres, the world frame)."""
    walls = [((0, 0), (8, 0)), ((8, 0), (8, 3)), ((8, 3), (3, 3)), ((3, 3), (3, 6)),
             ((3, 6), (0, 6)), ((0, 6), (0, 0)), ((5, 1), (6, 1))]  # fmt: skip
    pts = [np.linspace(a, b, int(40 * math.dist(a, b))) for a, b in walls]
    return np.concatenate(pts) + rng.normal(0, 0.005, (sum(len(p) for p in pts), 2))


def _seen_from(points: np.ndarray, pose: tuple[float, float, float]) -> np.ndarray:
    """``points`` in the frame of ``pose`` (x, y, theta)."""
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    return (points - (x, y)) @ np.array([[c, -s], [s, c]])


@pytest.mark.parametrize("motion", [(0.3, 0.05, 0.05), (1.0, 0.2, 0.4)])
def test_icp_recovers_a_known_motion(motion):
    rng = np.random.default_rng(0)
    world = _room_points(rng)
    a = (2.0, 1.5, 0.2)
    c = math.cos(a[2])
    b = (a[0] + c * motion[0] - math.sin(a[2]) * motion[1],
         a[1] + math.sin(a[2]) * motion[0] + c * motion[1], a[2] + motion[2])  # fmt: skip
    previous, current = _seen_from(world, a), _seen_from(world, b)
    pose = best_match(previous, current, np.zeros(3))
    assert pose[:2] == pytest.approx(motion[:2], abs=0.02)
    assert wrap_angle(pose[2] - motion[2]) == pytest.approx(0, abs=math.radians(0.5))
    # From the true motion as the guess, plain ICP stays there.
    same, share = match_scans(previous, current, motion)
    assert same[:2] == pytest.approx(motion[:2], abs=0.02) and share > 0.9


def test_the_aces_scans_give_its_motions_and_still_odometry_is_caught(tmp_path):
    log = read_carmen(carmen_head(EXAMPLES / "aces-corrected.log.gz", tmp_path / "a.log", 80))
    motions = scan_odometry(log)
    poses = log.poses()
    truth = relative(poses[:-1], poses[1:])
    error = np.hypot(*(motions[1:, :2] - truth[:, :2]).T)
    assert error.mean() < 0.1 and np.percentile(error, 90) < 0.2  # full log: 0.07 mean
    assert not still_odometry(log.motions()) and still_odometry(np.zeros((10, 3)))
    # A log whose odometry never moves: the run warns and points to --odometry scans.
    frozen = replace(log, scans=[replace(s, odometry=log.scans[0].odometry) for s in log.scans],
                     odometry=np.repeat(log.odometry[:1], len(log.odometry), 0))  # fmt: skip
    grid = read_ros_map(EXAMPLES / "aces.yaml")
    run = localize_log(frozen, grid, LocalizeConfig(particles=300), progress=False)
    assert any("--odometry scans" in w for w in run.metrics["warnings"])
    fixed = localize_log(frozen, grid, LocalizeConfig(particles=300, odometry="scans"),
                         progress=False)  # fmt: skip
    assert fixed.metrics["mean_error_m"] < run.metrics["mean_error_m"]
    assert not any("--odometry scans" in w for w in fixed.metrics["warnings"])
    with pytest.raises(ConfigError, match="odometry: expected log or scans"):
        LocalizeConfig(odometry="wheels")
