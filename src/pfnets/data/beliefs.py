"""Initial beliefs of the paper's localization tasks.

- ``tracking``: a Gaussian around the truth. Its centre is drawn from
  N(true pose, S), the particles from N(centre, S), with
  S = diag(30 cm, 30 cm, 30 deg)^2 (the paper's setting).
- ``one-room``, ``two-rooms``, ``all-rooms``: positions uniform over the robot's
  free space in the true pose's room, in that room and one room next to it
  through a door (any other room when it has no neighbour), or in every room;
  headings uniform in [-pi, pi).

Convention: poses (x, y, theta) in metres and radians; particle states
(K, 3) per trajectory; every draw comes from the given numpy Generator.
"""

from __future__ import annotations

import math

import numpy as np

from pfnets.geometry import wrap_angle
from pfnets.world.floorplan import room_graph
from pfnets.world.maps import FreeSpace
from pfnets.world.plan import FloorPlan

__all__ = ["TASKS", "room_of", "initial_particles"]

TASKS: tuple[str, ...] = ("tracking", "one-room", "two-rooms", "all-rooms")


def room_of(plan: FloorPlan, xy: np.ndarray) -> int:
    """Id of the room containing point ``xy`` (2,), or of the nearest room (e.g. in a door)."""
    x, y = float(xy[0]), float(xy[1])

    def distance(rect) -> float:
        dx = max(rect.x0 - x, 0.0, x - rect.x1)
        dy = max(rect.y0 - y, 0.0, y - rect.y1)
        return math.hypot(dx, dy)

    return min(plan.rooms, key=lambda r: distance(r.rect)).id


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
        raise ValueError(f"--task: expected one of {list(TASKS)}, got {task!r}")
    if k < 1:
        raise ValueError(f"--particles: expected a positive count, got {k}")
    pose = np.asarray(pose, dtype=np.float64)
    if task == "tracking":
        scale = np.array([sigma_xy, sigma_xy, math.radians(sigma_theta_deg)])
        centre = pose + scale * rng.standard_normal(3)
        states = centre + scale * rng.standard_normal((k, 3))
    else:
        if plan is None or free is None:
            raise ValueError(f"task {task} needs the floor plan and its free space")
        room = room_of(plan, pose[:2])
        if task == "one-room":
            rooms = [room]
        elif task == "two-rooms":
            neighbours = sorted(room_graph(plan).get(room, set()))
            others = neighbours or sorted(r.id for r in plan.rooms if r.id != room)
            rooms = [room] + ([int(rng.choice(others))] if others else [])
        else:
            rooms = [r.id for r in plan.rooms]
        xy = free.sample(rng, k, room_id=rooms)
        states = np.concatenate([xy, rng.uniform(-math.pi, math.pi, (k, 1))], axis=1)
    states[:, 2] = wrap_angle(states[:, 2])
    return states
