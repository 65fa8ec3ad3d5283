"""Initial beliefs of the paper's localization tasks.

- ``tracking``: a Gaussian around the truth. Its centre is drawn from
  N(true pose, S), the particles from N(centre, S), with
  S = diag(30 cm, 30 cm, 30 deg)^2 (the paper's setting).
- ``one-room``, ``two-rooms``, ``all-rooms``: positions uniform over the
  belief's support in the true pose's room, in that room and one room next to it
  through a door (any other room when it has no neighbour), or in every room;
  headings uniform in [-pi, pi).

The support (:data:`BELIEF_SUPPORTS`) is where a room's positions may lie:
``rooms`` (the default since gen5), every pixel of the room's room-id mask off the
map's walls, fixtures and furniture included (the authors' ``random_particles``: a
particle may start inside a sofa, so fewer of K lie where the robot can be), or
``free``, the robot's free space (off walls, fixtures and furniture by its radius:
pfnets' gen4 protocol).

Convention: poses (x, y, theta) in metres and radians; particle states
(K, 3) per trajectory; every draw comes from the given numpy Generator.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TypeVar

import numpy as np
import torch

from pfnets.errors import ConfigError, check_count
from pfnets.geometry import wrap_angle
from pfnets.world.house_maps import FreeSpace, room_at
from pfnets.world.plan import FloorPlan

__all__ = [
    "TASKS",
    "BELIEF_SUPPORTS",
    "DEFAULT_SUPPORT",
    "room_of",
    "tracking_states",
    "initial_particles",
]

TASKS: tuple[str, ...] = ("tracking", "one-room", "two-rooms", "all-rooms")

#: Where a room task's initial positions may lie (module docstring).
BELIEF_SUPPORTS: tuple[str, ...] = ("rooms", "free")
#: The support a room task takes when none is named: the authors'.
DEFAULT_SUPPORT = "rooms"

Poses = TypeVar("Poses", np.ndarray, torch.Tensor)


def room_of(plan: FloorPlan, xy: np.ndarray) -> int:
    """Id of the room containing point ``xy`` (2,), or of the nearest room (e.g. in a door).

    :func:`~pfnets.world.house_maps.room_at` with ``nearest=True``, for one point.
    """
    return int(room_at(plan, np.asarray(xy, np.float64)[None], nearest=True)[0])


def tracking_states(
    poses: Poses,
    k: int,
    normal: Callable[[tuple[int, ...]], Poses],
    sigma_xy: float = 0.3,
    sigma_theta_deg: float = 30.0,
) -> Poses:
    """K particles (B, K, 3) of the paper's tracking belief around true poses (B, 3).

    Centre ~ N(pose, S), particles ~ N(centre, S), S = diag(sigma_xy, sigma_xy,
    sigma_theta)^2 (metres, radians); headings wrapped to [-pi, pi). The one
    sampler of this belief, for NumPy arrays (evaluation) and torch tensors
    (training) alike: ``normal(shape)`` draws standard normals of the poses' kind
    (``rng.standard_normal`` or ``lambda s: torch.randn(s, generator=g)``), once,
    shape (B, K + 1, 3): the centre's noise first, then the particles'.
    """
    b = poses.shape[0]
    noise = normal((b, k + 1, 3))
    sigmas = [sigma_xy, sigma_xy, math.radians(sigma_theta_deg)]
    if isinstance(poses, torch.Tensor):
        scale = poses.new_tensor(sigmas)
        centre = poses + scale * noise[:, 0]
        states = centre[:, None] + scale * noise[:, 1:]
        return torch.cat([states[..., :2], wrap_angle(states[..., 2:])], -1)
    scale = np.array(sigmas)
    centre = poses + scale * noise[:, 0]
    states = centre[:, None] + scale * noise[:, 1:]
    states[..., 2] = wrap_angle(states[..., 2])
    return states


def initial_particles(
    task: str,
    pose: np.ndarray,
    k: int,
    rng: np.random.Generator,
    plan: FloorPlan | None = None,
    free: FreeSpace | None = None,
    sigma_xy: float = 0.3,
    sigma_theta_deg: float = 30.0,
) -> np.ndarray:
    """K particle states (K, 3) of the initial belief of ``task`` for a robot at ``pose`` (3,).

    ``plan`` and ``free`` (the robot's free space in that plan) are needed by the
    room tasks only.
    """
    if task not in TASKS:
        raise ConfigError(f"task: expected one of {list(TASKS)}, got {task!r}")
    check_count("particles", k)
    pose = np.asarray(pose, dtype=np.float64)
    if task == "tracking":
        return tracking_states(pose[None], k, rng.standard_normal, sigma_xy, sigma_theta_deg)[0]
    if plan is None or free is None:
        raise ConfigError(f"task {task}: needs the floor plan and its free space")
    room = room_of(plan, pose[:2])
    if task == "one-room":
        rooms = [room]
    elif task == "two-rooms":
        neighbours = sorted(plan.room_graph.get(room, set()))
        others = neighbours or sorted(r.id for r in plan.rooms if r.id != room)
        rooms = [room] + ([int(rng.choice(others))] if others else [])
    else:
        rooms = [r.id for r in plan.rooms]
    return free.sample_poses(rng, k, room_id=rooms)
