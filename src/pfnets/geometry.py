"""SE(2) helpers on poses (x, y, theta), for torch tensors and NumPy arrays alike.

Convention: units are metres and radians; a pose (x, y, theta) is the robot
frame expressed in the world frame, theta counter-clockwise from +x and wrapped
to [-pi, pi). The last axis of every array holds (x, y, theta); leading axes
broadcast. Odometry ``u_t = (dx, dy, dtheta)`` is the motion from pose t to
pose t+1 expressed in the robot frame at t, so that
``compose(pose_t, u_t) == pose_{t+1}`` and ``relative(pose_t, pose_{t+1}) == u_t``.

Every function accepts a ``torch.Tensor`` or a ``numpy.ndarray`` and returns the
same kind; all are differentiable in torch (``wrap_angle`` has gradient 1
almost everywhere).
"""

from __future__ import annotations

import math
import sys
from types import ModuleType
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

if TYPE_CHECKING:
    import torch

# torch is not imported here: a tensor argument means torch is loaded already, and
# processes that never use it (dataset generation's workers) skip its import (~2 s).
Array = TypeVar("Array", "torch.Tensor", np.ndarray)

__all__ = [
    "wrap_angle",
    "compose",
    "relative",
    "robot_to_world",
    "world_to_robot",
    "scan_angles",
]


def _torch_of(a: object) -> ModuleType | None:
    """The torch module if ``a`` is a tensor, else None (without importing torch)."""
    torch = sys.modules.get("torch")
    return torch if torch is not None and isinstance(a, torch.Tensor) else None


def _lib(a: torch.Tensor | np.ndarray) -> ModuleType:
    return _torch_of(a) or np


def _with_wrapped_heading(pose: Array) -> Array:
    """``pose`` (..., 3) with its last component wrapped to [-pi, pi)."""
    torch = _torch_of(pose)
    join: Any = np.concatenate if torch is None else torch.cat
    return join([pose[..., :2], wrap_angle(pose[..., 2:3])], -1)


def wrap_angle(theta: Array) -> Array:
    """Wrap angles (radians) to [-pi, pi).

    ``theta - 2 pi floor((theta + pi) / 2 pi)``: exact at the seam (pi maps to
    -pi) and a pure shift elsewhere, so its gradient is 1.
    """
    lib = _lib(theta)
    two_pi = 2.0 * math.pi
    return theta - two_pi * lib.floor((theta + math.pi) / two_pi)


def robot_to_world(motion: Array, theta: Array) -> Array:
    """Rotate a robot-frame motion (..., 3) into the world frame at heading ``theta`` (...).

    Returns (..., 3): (dx cos - dy sin, dx sin + dy cos, dtheta). No wrap.
    """
    lib = _lib(motion)
    c, s = lib.cos(theta), lib.sin(theta)
    dx, dy, dth = motion[..., 0], motion[..., 1], motion[..., 2]
    return lib.stack([dx * c - dy * s, dx * s + dy * c, dth], -1)


def world_to_robot(motion: Array, theta: Array) -> Array:
    """Inverse of :func:`robot_to_world`: a world-frame motion (..., 3) into the robot frame."""
    lib = _lib(motion)
    c, s = lib.cos(theta), lib.sin(theta)
    dx, dy, dth = motion[..., 0], motion[..., 1], motion[..., 2]
    return lib.stack([dx * c + dy * s, -dx * s + dy * c, dth], -1)


def compose(pose: Array, motion: Array) -> Array:
    """Apply a robot-frame motion (..., 3) to a world pose (..., 3): ``pose (+) motion``.

    The result's heading is wrapped to [-pi, pi).
    """
    return _with_wrapped_heading(pose + robot_to_world(motion, pose[..., 2]))


def relative(pose_from: Array, pose_to: Array) -> Array:
    """The robot-frame motion from ``pose_from`` to ``pose_to`` (both (..., 3)): ``(-from) (+) to``.

    Inverse of :func:`compose`: ``compose(a, relative(a, b)) == b`` up to rounding.
    """
    return _with_wrapped_heading(world_to_robot(pose_to - pose_from, pose_from[..., 2]))


def scan_angles(beams: int, fov_deg: float) -> np.ndarray:
    """Directions of a planar scan's beams relative to the heading, radians (beams,).

    From +fov/2 (beam 0, leftmost) down to -fov/2: beam i points at the centre of
    the i-th of ``beams`` equal sectors, ``fov/2 - (i + 1/2) fov / beams``. The layout
    of the simulated LIDARs and of the classical filters' scans.
    """
    fov = math.radians(fov_deg)
    return fov / 2 - (np.arange(beams) + 0.5) * fov / beams
