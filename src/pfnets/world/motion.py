"""Random collision-free robot trajectories with odometry, as in the paper.

The paper's motion: at each step the robot moves forward with probability
0.8, a distance drawn uniformly from [20 cm, 80 cm], or turns with probability
0.2, an angle drawn uniformly from [15 deg, 60 deg] to either side. A forward
move whose straight path would bring the robot's disc (radius ``robot_radius``)
into a wall or a piece of furniture is replaced by a turn.

Convention: poses (x, y, theta) in metres and radians (``pfnets.geometry``);
odometry ``u_t`` is the motion from pose t to pose t+1 in the robot frame at t,
so ``compose(poses[t], odometry_true[t]) == poses[t+1]``. A trajectory of T
steps is simulated for T+1 poses so that its last odometry is a real motion
too. Measured odometry may carry noise: each component of the true motion gets
zero-mean Gaussian noise with standard deviation ``noise_trans * |d| +
noise_trans_floor`` (x, y) and ``noise_rot * |dtheta| + noise_rot_floor``
(theta); all four are 0 by default (the paper's setting).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from pfnets.errors import ConfigError, check_count
from pfnets.geometry import compose, relative, wrap_angle

__all__ = ["MotionConfig", "Trajectory", "FreeSpaceLike", "random_trajectory"]


class FreeSpaceLike(Protocol):
    """What the generator needs of the free space: a vectorized collision check and a sampler."""

    def is_free(self, xy: np.ndarray) -> np.ndarray:
        """(..., 2) metres -> (...) bool: the robot's centre may be there."""
        ...

    def sample(self, rng: np.random.Generator, n: int, room_id: int | None = None) -> np.ndarray:
        """(n, 2) positions drawn uniformly from the free space."""
        ...


@dataclass(frozen=True)
class MotionConfig:
    """The paper's random motion (metres, degrees where named ``_deg``)."""

    p_forward: float = 0.8
    forward_min: float = 0.2
    forward_max: float = 0.8
    turn_min_deg: float = 15.0
    turn_max_deg: float = 60.0
    #: Spacing of collision checks along a forward move, metres.
    check_step: float = 0.02
    noise_trans: float = 0.0
    noise_trans_floor: float = 0.0
    noise_rot: float = 0.0
    noise_rot_floor: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.p_forward <= 1.0:
            raise ConfigError(f"MotionConfig.p_forward must be in [0, 1], got {self.p_forward}")
        if not 0.0 < self.forward_min <= self.forward_max:
            raise ConfigError(
                "MotionConfig needs 0 < forward_min <= forward_max, got "
                f"{self.forward_min}, {self.forward_max}"
            )
        if not 0.0 < self.turn_min_deg <= self.turn_max_deg:
            raise ConfigError(
                "MotionConfig needs 0 < turn_min_deg <= turn_max_deg, got "
                f"{self.turn_min_deg}, {self.turn_max_deg}"
            )
        for name in ("noise_trans", "noise_trans_floor", "noise_rot", "noise_rot_floor"):
            if getattr(self, name) < 0:
                raise ConfigError(f"MotionConfig.{name} must be >= 0, got {getattr(self, name)}")


@dataclass
class Trajectory:
    """poses (T, 3), odometry (T, 3) as measured, odometry_true (T, 3); float64."""

    poses: np.ndarray
    odometry: np.ndarray
    odometry_true: np.ndarray


def _path_is_free(free: FreeSpaceLike, pose: np.ndarray, distance: float, step: float) -> bool:
    n = max(2, int(math.ceil(distance / step)) + 1)
    s = np.linspace(0.0, distance, n)
    pts = pose[:2] + s[:, None] * np.array([math.cos(pose[2]), math.sin(pose[2])])
    return bool(np.all(free.is_free(pts)))


def random_trajectory(
    free: FreeSpaceLike,
    steps: int,
    rng: np.random.Generator,
    config: MotionConfig = MotionConfig(),
    start: np.ndarray | None = None,
) -> Trajectory:
    """Simulate ``steps`` steps of the paper's random motion in ``free``.

    Args:
        free: the robot's free space (obstacles already grown by its radius).
        steps: T, the number of recorded steps (>= 1).
        rng: the only source of randomness.
        config: motion parameters.
        start: initial pose (3,); drawn uniformly over the free space when None.

    Returns:
        A :class:`Trajectory` whose every pose lies in ``free``.
    """
    check_count("steps", steps)
    if start is None:
        xy = free.sample(rng, 1)[0]
        start = np.array([xy[0], xy[1], rng.uniform(-math.pi, math.pi)])
    pose = np.asarray(start, dtype=np.float64)
    if not free.is_free(pose[None, :2])[0]:
        raise ConfigError(f"start pose {pose.tolist()} is not in the free space")
    poses = [pose]
    for _ in range(steps):
        forward = rng.uniform() < config.p_forward
        distance = rng.uniform(config.forward_min, config.forward_max)
        turn = math.radians(rng.uniform(config.turn_min_deg, config.turn_max_deg))
        side = 1.0 if rng.uniform() < 0.5 else -1.0
        if forward and _path_is_free(free, pose, distance, config.check_step):
            motion = np.array([distance, 0.0, 0.0])
        else:
            motion = np.array([0.0, 0.0, side * turn])
        pose = compose(pose, motion)
        poses.append(pose)
    all_poses = np.stack(poses)
    true = relative(all_poses[:-1], all_poses[1:])
    measured = true.copy()
    if config.noise_trans or config.noise_trans_floor or config.noise_rot or config.noise_rot_floor:
        d = np.linalg.norm(true[:, :2], axis=1, keepdims=True)
        sd_xy = config.noise_trans * d + config.noise_trans_floor
        sd_th = config.noise_rot * np.abs(true[:, 2:]) + config.noise_rot_floor
        measured[:, :2] += sd_xy * rng.standard_normal((steps, 2))
        measured[:, 2:] = wrap_angle(measured[:, 2:] + sd_th * rng.standard_normal((steps, 1)))
    return Trajectory(all_poses[:-1], measured, true)
