"""Random trajectories: collision-free, odometry consistent with poses, the paper's statistics,
and the robot's handling of a blocked move (clearance, one-sided manoeuvres, owed turns)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from tests_support import clearance

from pfnets.data.config import preset
from pfnets.data.generate import house_seed, make_house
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
    # Each error over its stated standard deviation is a standard normal draw.
    z = err[:, 2] / (0.1 * np.abs(traj.odometry_true[:, 2]) + 0.01)
    assert abs(z.std() - 1.0) < 0.15 and abs(z.mean()) < 0.2


def is_turn(odometry: np.ndarray) -> np.ndarray:
    """(T,) bool: steps whose true odometry has no translation."""
    return np.hypot(odometry[:, 0], odometry[:, 1]) == 0.0


def test_every_pose_is_free_and_forward_moves_keep_the_clearance(room_plan, free):
    cfg = MotionConfig()
    rng = np.random.default_rng(6)
    for _ in range(10):
        traj = random_trajectory(free, 80, rng, cfg)
        assert free.is_free(traj.poses[:, :2]).all()
        odo = traj.odometry_true
        fwd = np.flatnonzero(~is_turn(odo[:-1]))
        assert len(fwd) > 20
        # The end of each forward move still has `clearance` free ahead of the robot's disc
        # (up to one 2 cm check of discretization).
        end = traj.poses[fwd + 1]
        heading = np.stack([np.cos(end[:, 2]), np.sin(end[:, 2])], axis=1)
        for c in np.linspace(0.0, cfg.clearance - 0.02, 6):
            ahead = end[:, :2] + c * heading
            assert clearance(room_plan, ahead).min() >= RADIUS - 0.03


def test_a_manoeuvre_turns_one_way_until_a_forward_move_fits(free):
    # 0.3 m from the x = 6 wall, facing it: blocked. A manoeuvre's turns are exactly 60 deg
    # (drawn turns are 15-60 deg, 60 with probability 0), all to one side, and end facing
    # a heading where a forward move of 20 cm keeps the clearance.
    cfg = MotionConfig()
    manoeuvres = 0
    for seed in range(40):
        start = np.array([5.5, 2.0, 0.0])
        traj = random_trajectory(free, 12, np.random.default_rng(seed), start=start)
        odo = traj.odometry_true
        first = int(np.flatnonzero(~is_turn(odo))[0])
        assert first >= 1  # no forward move fits at the start
        turns = odo[:first, 2]
        # Every turn before the first move is the manoeuvre's: one side, and after a
        # drawn or aimed first turn (a drawn turn while blocked begins it), 60 deg each.
        assert np.all(np.sign(turns) == np.sign(turns[0]))
        assert np.allclose(np.abs(turns[1:]), math.radians(cfg.manoeuvre_turn_deg), atol=1e-12)
        manoeuvres += int(first >= 2)
        heading = traj.poses[first, 2]
        along = np.arange(0.0, cfg.forward_min + cfg.clearance, 0.02)
        ahead = traj.poses[first, :2] + np.outer(along, [math.cos(heading), math.sin(heading)])
        assert free.is_free(ahead).all()
    assert manoeuvres >= 20  # most need more than one turn


def test_a_manoeuvres_first_turn_faces_the_longest_free_run():
    # Blocked in a small free disc whose only way out is a corridor at +45 deg: of the
    # candidate turns (15-60 deg in 7.5 deg steps, either side) 45 deg left has the longest
    # run, so the manoeuvre's one turn is exactly that, and the robot then drives out.
    res, start = 0.02, np.array([1.0, 1.0, 0.0])
    v, u = np.mgrid[0:200, 0:200]
    xy = np.stack([u + 0.5, v + 0.5], -1) * res - start[:2]
    along = xy @ np.array([1.0, 1.0]) / math.sqrt(2)
    across = xy @ np.array([-1.0, 1.0]) / math.sqrt(2)
    grid = (np.hypot(xy[..., 0], xy[..., 1]) < 0.3) | (
        (along > 0) & (along < 2.8) & (abs(across) < 0.1)
    )
    pocket = FreeSpace(grid, np.zeros(grid.shape, np.int16), (0.0, 0.0), res, RADIUS)
    cfg = MotionConfig(p_forward=1.0)
    traj = random_trajectory(pocket, 3, np.random.default_rng(8), cfg, start=start)
    assert traj.odometry_true[0, 2] == pytest.approx(math.radians(45.0), abs=1e-12)
    assert traj.odometry_true[1, 0] > 0 and is_turn(traj.odometry_true[:1]).all()
    # Without aiming, the 60 deg manoeuvre turn misses the corridor.
    plain = random_trajectory(pocket, 3, np.random.default_rng(8), replace(cfg, aim=False),
                              start=start)  # fmt: skip
    assert abs(plain.odometry_true[0, 2]) == pytest.approx(math.radians(60.0))


def test_a_tight_pocket_drops_the_clearance_after_a_full_circle():
    # A 0.5 m free square: no forward move keeps the clearance, so the robot turns a
    # full circle, then moves without it; it never leaves the square.
    grid = np.ones((25, 25), bool)
    pocket = FreeSpace(grid, np.zeros((25, 25), np.int16), (0.0, 0.0), 0.02, RADIUS)
    traj = random_trajectory(
        pocket, 40, np.random.default_rng(7), start=np.array([0.05, 0.25, 0.0])
    )
    assert pocket.is_free(traj.poses[:, :2]).all()
    moves = ~is_turn(traj.odometry_true)
    assert moves.any() and not moves[:6].any()  # 6 x 60 deg before the first move


def test_the_walk_in_dataset_houses_turns_about_a_fifth_of_its_steps():
    # Two houses of the small preset's test split, seeded as the generator seeds them.
    # The old walk (a blocked move replaced by a random-side turn) turned in 60-65 % of
    # steps there; the paper's sampling alone turns in 20 %. gen4's houses: 24 %; gen5's
    # (1.6x the furniture, much of it in the open) block more moves: 30 % here, 30.9 %
    # over the small preset (results/gen5/stats).
    config = preset("small")
    shares = []
    for index in (0, 1):
        plan = make_house(config, 0, "test", index)
        house = FreeSpace.from_plan(plan, RADIUS, resolution=config.collision_resolution)
        rng = np.random.default_rng(np.random.SeedSequence([house_seed(0, "test", index), 1]))
        for _ in range(10):
            traj = random_trajectory(house, 100, rng, config.motion)
            assert house.is_free(traj.poses[:, :2]).all()
            shares.append(is_turn(traj.odometry_true).mean())
    assert 0.18 <= np.mean(shares) <= 0.33, np.mean(shares)


def test_deterministic_for_a_seed(free):
    a = random_trajectory(free, 30, np.random.default_rng(5))
    b = random_trajectory(free, 30, np.random.default_rng(5))
    assert np.array_equal(a.poses, b.poses)


def test_bad_motion_config():
    with pytest.raises(ValueError, match="p_forward"):
        MotionConfig(p_forward=1.5)
    with pytest.raises(ValueError, match="noise_trans"):
        MotionConfig(noise_trans=-1)
    with pytest.raises(ValueError, match="manoeuvre_turn_deg"):
        MotionConfig(manoeuvre_turn_deg=0.0)
    with pytest.raises(ValueError, match="aim_step_deg"):
        MotionConfig(aim_step_deg=0.0)
    with pytest.raises(ValueError, match="look_ahead"):
        MotionConfig(look_ahead=0.5)
