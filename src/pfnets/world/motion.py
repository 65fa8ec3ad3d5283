"""Random collision-free robot trajectories with odometry: the paper's motion, as a robot.

The paper's motion: at each step the robot moves forward with probability
0.8, a distance drawn uniformly from [20 cm, 80 cm], or turns with probability
0.2, an angle drawn uniformly from [15 deg, 60 deg]. ``free`` is the free space of
the robot's centre (obstacles grown by its radius), and a forward move is
checked along its straight path every ``check_step`` metres. A blocked move is
handled as a robot would (:class:`MotionConfig` holds each rule's field):

- **Clearance.** A forward move keeps ``clearance`` metres free ahead of the
  robot's disc: its centre ends at least radius + ``clearance`` from any
  obstacle straight ahead.
- **Shortening.** A forward move that does not fit is shortened to the longest
  that does (to the ``check_step`` below it) when that is still ``forward_min``
  or more (``shorten``).
- **Manoeuvre.** When not even that fits, the way ahead is blocked: the robot
  turns in place, always to the same side, until a forward move of
  ``forward_min`` fits (with the clearance); each of those steps is a turn.
  Each manoeuvre turn is ``manoeuvre_turn_deg`` (60 deg, the paper's largest
  turn: a robot backing off a wall turns in its largest step; None draws it as
  any turn). The side is the more open one (``open_side``): the side with the
  longer mean free run (capped at ``look_ahead`` metres) over the headings
  15-90 deg to that side. The first turn is aimed (``aim``): of the paper's
  turns, 15-60 deg in steps of ``aim_step_deg`` to either side, the one that
  faces the longest free run, ties going to the larger turn to the more open
  side; the manoeuvre keeps that turn's side. A drawn turn while no forward move fits begins a
  manoeuvre too (``blocked_turns_join``): it turns by its drawn angle to the
  manoeuvre's side, and the manoeuvre goes on from there. A manoeuvre that has
  turned a full circle without room ahead drops the clearance (a tight
  pocket): it ends where any collision-free move fits, and until the next
  manoeuvre a forward move that does not fit with the clearance is tried
  without it; while nothing fits at all the robot goes on turning.
- **Turns owed.** Each manoeuvre turn is owed back (``repay_turns``): while
  the robot owes turns, a drawn turn is made as a forward move of the drawn
  distance instead when one fits, and pays one back. So the turns the robot
  makes for obstacles come out of the paper's p = 0.2 where the house allows,
  instead of adding to it.
- **Drawn turns** are the paper's: the drawn angle to a side drawn evenly.

Every pose lies in the free space: a forward move's every check and its end
are free, and a turn does not move the centre.

Convention: poses (x, y, theta) in metres and radians (``pfnets.geometry``);
odometry ``u_t`` is the motion from pose t to pose t+1 in the robot frame at t,
so ``compose(poses[t], odometry_true[t]) == poses[t+1]``. A turn's true odometry
has no translation at all (its x and y are exactly 0). A trajectory of T steps
is simulated for T+1 poses so that its last odometry is a real motion too.
Measured odometry may carry noise: each component of the true motion gets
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
    """The paper's random motion and the robot's rules for a blocked move.

    Metres, degrees where named ``_deg``. The paper's sampling: ``p_forward``,
    ``forward_min``..``forward_max``, ``turn_min_deg``..``turn_max_deg`` (either side,
    drawn evenly). The rules (the module docstring has them in full): a forward move
    keeps ``clearance`` free ahead of the robot's disc; it is shortened to what fits
    when that is >= ``forward_min`` (``shorten``); when nothing fits, a manoeuvre
    turns ``manoeuvre_turn_deg`` per step, always to one side (the more open one with
    ``open_side``, judged over ``look_ahead``; its first turn aimed at the longest free
    run with ``aim``), until a ``forward_min`` move fits; a
    drawn turn while blocked begins the manoeuvre (``blocked_turns_join``); each
    manoeuvre turn is owed back by the next drawn turn that can be made as a forward
    move instead (``repay_turns``).
    """

    p_forward: float = 0.8
    forward_min: float = 0.2
    forward_max: float = 0.8
    turn_min_deg: float = 15.0
    turn_max_deg: float = 60.0
    #: Spacing of collision checks along a forward move, metres.
    check_step: float = 0.02
    #: Free distance kept ahead of the robot's disc after a forward move, metres (the centre
    #: keeps robot radius + clearance from any obstacle straight ahead).
    clearance: float = 0.5
    #: A forward move that does not fit is shortened to what fits when that is >= forward_min.
    shorten: bool = True
    #: A manoeuvre turns to the more open side (False: a random side).
    open_side: bool = True
    #: Each manoeuvre turn, degrees (None: drawn from [turn_min_deg, turn_max_deg]).
    manoeuvre_turn_deg: float | None = 60.0
    #: Each manoeuvre turn is owed back: the next drawn turn becomes a forward move if one fits.
    repay_turns: bool = True
    #: A drawn turn while no forward move fits begins the manoeuvre (its first turn).
    blocked_turns_join: bool = True
    #: Free runs are measured up to this far, metres (how far the robot looks).
    look_ahead: float = 5.0
    #: A manoeuvre's first turn is aimed: of the paper's turn angles (in steps of
    #: ``aim_step_deg``, either side) the one with the longest free run ahead.
    aim: bool = True
    aim_step_deg: float = 7.5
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
        if self.manoeuvre_turn_deg is not None and not 0.0 < self.manoeuvre_turn_deg <= 180.0:
            raise ConfigError(
                "MotionConfig.manoeuvre_turn_deg must be None or in (0, 180], got "
                f"{self.manoeuvre_turn_deg}"
            )
        if self.aim_step_deg <= 0:
            raise ConfigError(f"MotionConfig.aim_step_deg must be > 0, got {self.aim_step_deg}")
        if self.check_step <= 0:
            raise ConfigError(f"MotionConfig.check_step must be > 0, got {self.check_step}")
        if self.look_ahead < self.forward_max + self.clearance:
            raise ConfigError(
                "MotionConfig.look_ahead must be >= forward_max + clearance, got "
                f"{self.look_ahead} < {self.forward_max + self.clearance}"
            )
        for name in (
            "clearance",
            "noise_trans",
            "noise_trans_floor",
            "noise_rot",
            "noise_rot_floor",
        ):
            if getattr(self, name) < 0:
                raise ConfigError(f"MotionConfig.{name} must be >= 0, got {getattr(self, name)}")


@dataclass
class Trajectory:
    """poses (T, 3), odometry (T, 3) as measured, odometry_true (T, 3); float64."""

    poses: np.ndarray
    odometry: np.ndarray
    odometry_true: np.ndarray


#: Headings either side at which a manoeuvre compares how open the sides are, radians.
_SIDE_FAN = np.radians(np.arange(15.0, 91.0, 15.0))


def _free_runs(
    free: FreeSpaceLike,
    xy: np.ndarray,
    headings: np.ndarray,
    config: MotionConfig,
    reach: float | None = None,
) -> np.ndarray:
    """(k,) free straight-line distance from ``xy`` (2,) along each of ``headings`` (k,) radians.

    Checked every ``check_step`` metres up to ``reach`` (default ``look_ahead``): the
    distance to the last free check before the first blocked one (about ``reach`` when
    none is blocked; 0 when the first check past ``xy`` is blocked).
    """
    reach = config.look_ahead if reach is None else reach
    n = int(math.floor(reach / config.check_step + 1e-9))
    s = config.check_step * np.arange(1, n + 1)
    d = np.stack([np.cos(headings), np.sin(headings)], axis=-1)
    ok = free.is_free(xy + s[None, :, None] * d[:, None, :])  # (k, n)
    blocked = ~ok
    first = np.where(blocked.any(axis=1), blocked.argmax(axis=1), n)
    return first * config.check_step


def _forward(
    free: FreeSpaceLike, pose: np.ndarray, distance: float, config: MotionConfig, clearance: float
) -> float:
    """The forward move (metres) the robot makes for a drawn ``distance``: 0 when none fits."""
    # Looking further than the longest move plus the clearance (and one check, for the
    # rounding of the checks' count) changes no decision below.
    reach = config.forward_max + clearance + config.check_step
    run = float(_free_runs(free, pose[:2], pose[2:3], config, reach)[0]) - clearance
    heading = np.array([math.cos(pose[2]), math.sin(pose[2])])
    if distance <= run and free.is_free((pose[:2] + distance * heading)[None])[0]:
        return distance
    if not config.shorten:
        return 0.0
    # A whole number of check steps, so that the end is one of the free checks.
    short = config.check_step * math.floor(min(distance, run) / config.check_step + 1e-9)
    return short if short >= config.forward_min else 0.0


def _open_side(free: FreeSpaceLike, pose: np.ndarray, config: MotionConfig) -> float:
    """+1 (left) or -1 (right): the side with the longer mean free run over 15-90 deg."""
    runs = _free_runs(free, pose[:2], pose[2] + np.concatenate([_SIDE_FAN, -_SIDE_FAN]), config)
    k = len(_SIDE_FAN)
    return 1.0 if runs[:k].mean() >= runs[k:].mean() else -1.0


def _aimed_turn(
    free: FreeSpaceLike, pose: np.ndarray, side: float, turn: float, config: MotionConfig
) -> tuple[float, float]:
    """The side (+1 left, -1 right) and angle (radians) of a manoeuvre's first turn: of the
    paper's turns (``turn_min_deg``..``turn_max_deg`` in steps of ``aim_step_deg``, either
    side) the one with the longest free run ahead (up to ``look_ahead``), ties going to the
    larger turn to ``side`` (the more open side); ``(side, turn)`` when no candidate has
    room for a ``forward_min`` move with the clearance."""
    lo, hi = config.turn_min_deg, config.turn_max_deg
    angles = np.radians(np.arange(hi, lo - 1e-9, -config.aim_step_deg))  # largest first
    candidates = np.concatenate([side * angles, -side * angles])
    runs = _free_runs(free, pose[:2], pose[2] + candidates, config)
    best = int(np.argmax(runs))  # the first of the longest: larger turns, ``side`` first
    if runs[best] < config.forward_min + config.clearance:
        return side, turn
    return (1.0 if candidates[best] > 0 else -1.0), float(abs(candidates[best]))


def random_trajectory(
    free: FreeSpaceLike,
    steps: int,
    rng: np.random.Generator,
    config: MotionConfig = MotionConfig(),
    start: np.ndarray | None = None,
) -> Trajectory:
    """Simulate ``steps`` steps of the paper's random motion in ``free`` (module docstring).

    Args:
        free: the robot's free space (obstacles already grown by its radius).
        steps: T, the number of recorded steps (>= 1).
        rng: the only source of randomness; each step draws the same four numbers.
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
    side = 0.0  # the manoeuvre's side (+1 left, -1 right); 0 when not in a manoeuvre
    turned = 0.0  # how far the manoeuvre has turned, radians
    tight = False  # the last manoeuvre found no room with the clearance (a tight pocket)
    owed = 0  # manoeuvre turns not yet taken out of the drawn turns
    for _ in range(steps):
        forward = rng.uniform() < config.p_forward
        distance = rng.uniform(config.forward_min, config.forward_max)
        turn = math.radians(rng.uniform(config.turn_min_deg, config.turn_max_deg))
        u = rng.uniform()
        motion = np.zeros(3)
        random_side = 1.0 if u < 0.5 else -1.0
        if not side:
            move = _forward(free, pose, distance, config, config.clearance)
            if not move and tight:
                move = _forward(free, pose, distance, config, 0.0)
            if move and (forward or (owed and config.repay_turns)):
                motion[0] = move
                owed -= 0 if forward else 1  # a drawn turn given back as a forward move
            elif not move and (forward or config.blocked_turns_join):
                side = _open_side(free, pose, config) if config.open_side else random_side
                turned, tight = 0.0, False
                if not forward:  # the drawn turn is the manoeuvre's first (and not owed)
                    motion[2] = side * turn
            else:
                motion[2] = random_side * turn
        if side and not motion[2]:
            if config.manoeuvre_turn_deg is not None:
                turn = math.radians(config.manoeuvre_turn_deg)
            if config.aim and turned == 0.0:
                side, turn = _aimed_turn(free, pose, side, turn, config)
            motion[2] = side * turn
            owed += 1
        turned += abs(motion[2]) if side else 0.0
        pose = compose(pose, motion)
        poses.append(pose)
        if side:
            # A tight pocket: after a full circle any collision-free move will do, until
            # the next manoeuvre.
            tight = turned >= 2 * math.pi - 1e-9
            if _forward(free, pose, config.forward_min, config, 0.0 if tight else config.clearance):
                side = 0.0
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
