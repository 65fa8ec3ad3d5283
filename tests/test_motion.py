"""Random trajectories: collision-free, odometry consistent with poses, the paper's statistics."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tests_support import clearance

from pfnets.geometry import compose
from pfnets.world.house_maps import FreeSpace
from pfnets.world.motion import MotionConfig, random_trajectory

RADIUS = 0.2


@pytest.fixture(scope="module")
def free(room_plan):
    return FreeSpace.from_plan(room_plan, robot_radius=RADIUS, resolution=0.02)


def test_no_pose_inside_an_obstacle(room_plan, free):
    rng = np.random.default_rng(0)
    for _ in range(20):
        traj = random_trajectory(free, 50, rng)
        # The collision grid is 2 cm: allow one cell of discretization.
        assert clearance(room_plan, traj.poses[:, :2]).min() >= RADIUS - 0.03


def test_odometry_composed_onto_pose_gives_next_pose(free):
    traj = random_trajectory(free, 60, np.random.default_rng(1))
    nxt = compose(traj.poses[:-1], traj.odometry[:-1])
    assert np.allclose(nxt[:, :2], traj.poses[1:, :2], atol=1e-9)
    dth = (nxt[:, 2] - traj.poses[1:, 2] + math.pi) % (2 * math.pi) - math.pi
    assert np.abs(dth).max() < 1e-9
    assert np.array_equal(traj.odometry, traj.odometry_true)  # no noise by default


def test_motion_statistics_match_the_paper(make_room):
    # A 30 m x 30 m empty hall: moves are almost never blocked, so the paper's rates show.
    hall = FreeSpace.from_plan(make_room(30.0, 30.0, furniture=False), RADIUS, resolution=0.05)
    rng = np.random.default_rng(2)
    # 10 steps of at most 0.8 m from the centre never reach a wall 15 m away.
    starts = [np.array([15.0, 15.0, rng.uniform(-3, 3)]) for _ in range(300)]
    odo = np.concatenate([random_trajectory(hall, 10, rng, start=s).odometry_true for s in starts])
    forward = odo[:, 0] > 0
    turns = odo[~forward, 2]
    assert np.all(np.abs(odo[forward, 1]) < 1e-9) and np.all(odo[forward, 2] == 0)
    assert odo[forward, 0].min() >= 0.2 and odo[forward, 0].max() <= 0.8
    assert np.abs(turns).min() >= math.radians(15) - 1e-9
    assert np.abs(turns).max() <= math.radians(60) + 1e-9
    # Binomial standard error of the forward rate: sqrt(0.8 * 0.2 / n).
    se = math.sqrt(0.16 / len(odo))
    assert abs(forward.mean() - 0.8) < 4 * se
    assert abs(np.mean(turns > 0) - 0.5) < 4 * math.sqrt(0.25 / len(turns))


def test_blocked_forward_move_turns_instead(free):
    # 0.3 m from the x = 6 wall, facing it: no forward move of >= 20 cm is free.
    start = np.array([5.5, 2.0, 0.0])
    traj = random_trajectory(free, 30, np.random.default_rng(3), start=start)
    first_forward = np.flatnonzero(traj.odometry_true[:, 0] > 0)
    assert traj.odometry_true[0, 0] == 0.0 and traj.odometry_true[0, 2] != 0.0
    heading_at = traj.poses[first_forward[0], 2] if len(first_forward) else None
    assert heading_at is None or abs(math.cos(heading_at)) < 0.99


def test_odometry_noise_is_stated_and_only_in_measurements(free):
    cfg = MotionConfig(noise_trans=0.1, noise_rot=0.1, noise_rot_floor=0.01)
    traj = random_trajectory(free, 200, np.random.default_rng(4), cfg)
    err = traj.odometry - traj.odometry_true
    assert np.abs(err).max() > 0
    assert np.allclose(
        compose(traj.poses[:-1], traj.odometry_true[:-1])[:, :2], traj.poses[1:, :2], atol=1e-9
    )
    assert abs(err[:, 2].std() - 0.01 - 0.1 * np.abs(traj.odometry_true[:, 2]).mean()) < 0.02


def test_deterministic_for_a_seed(free):
    a = random_trajectory(free, 30, np.random.default_rng(5))
    b = random_trajectory(free, 30, np.random.default_rng(5))
    assert np.array_equal(a.poses, b.poses)


def test_bad_motion_config():
    with pytest.raises(ValueError, match="p_forward"):
        MotionConfig(p_forward=1.5)
    with pytest.raises(ValueError, match="noise_trans"):
        MotionConfig(noise_trans=-1)
