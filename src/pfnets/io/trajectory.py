"""Planar trajectories as the ROS and SLAM tools read them: TUM text files and the
yaw-only quaternions of ROS poses.

A TUM file (the TUM RGB-D benchmark's format, read by ``evo`` and most SLAM evaluation
scripts) has one pose per line, ``timestamp tx ty tz qx qy qz qw``: seconds, metres
and the unit quaternion of the orientation, scalar last. A planar pose (x, y, yaw) is
written with tz = 0 and the rotation about +z: (0, 0, sin(yaw / 2), cos(yaw / 2)).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from pfnets.atomic import atomic_write_text
from pfnets.errors import ShapeError

__all__ = ["write_tum", "yaw_quaternion", "quaternion_yaw"]


def yaw_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """(qx, qy, qz, qw): the rotation by ``yaw`` (radians) about +z."""
    return 0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0)


def quaternion_yaw(x: float, y: float, z: float, w: float) -> float:
    """The heading (radians, [-pi, pi]) of a quaternion's rotated +x axis projected on the
    ground plane: the yaw of a planar pose (for a rotation about +z alone,
    2 atan2(z, w))."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def write_tum(path: str | Path, stamps: ArrayLike, poses: ArrayLike) -> Path:
    """Write ``poses`` (N, 3: x m, y m, yaw rad) at ``stamps`` (N,: seconds) as a TUM
    trajectory file, atomically; returns its path. The first line is a ``#`` comment naming
    the columns (TUM readers skip it); stamps are written to the nanosecond, positions to
    the nanometre, quaternion components to 1e-9."""
    t = np.asarray(stamps, np.float64)
    p = np.asarray(poses, np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ShapeError(f"poses: expected (N, 3), got {p.shape}")
    if t.shape != (len(p),):
        raise ShapeError(f"stamps: expected ({len(p)},) for {len(p)} poses, got {t.shape}")
    lines = ["# timestamp tx ty tz qx qy qz qw\n"]
    for ti, (x, y, yaw) in zip(t, p, strict=True):
        qx, qy, qz, qw = yaw_quaternion(float(yaw))
        lines.append(f"{ti:.9f} {x:.9f} {y:.9f} 0.0 {qx:.1f} {qy:.1f} {qz:.9f} {qw:.9f}\n")
    path = Path(path)
    atomic_write_text(path, "".join(lines))
    return path
