"""Initial beliefs of the tracking and room tasks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pfnets.data.beliefs import initial_particles, room_of
from pfnets.world.floorplan import generate_house
from pfnets.world.house_maps import FreeSpace


@pytest.fixture(scope="module")
def house():
    plan = generate_house(11)
    return plan, FreeSpace.from_plan(plan, robot_radius=0.2, resolution=0.05)


def test_tracking_belief_has_the_papers_spread():
    rng = np.random.default_rng(0)
    pose = np.array([1.0, 2.0, 3.0])
    draws = np.stack([initial_particles("tracking", pose, 20, rng) for _ in range(3000)])
    centres = draws.mean(axis=1)
    # particle - truth = (centre - truth) + (particle - centre): variance 2 S per axis.
    dev = draws - pose
    dev[..., 2] = (dev[..., 2] + math.pi) % (2 * math.pi) - math.pi
    assert dev[..., 0].std() == pytest.approx(math.sqrt(2) * 0.3, rel=0.05)
    assert dev[..., 2].std() == pytest.approx(math.sqrt(2) * math.radians(30), rel=0.05)
    # the centres scatter with sd 0.3 m (plus the mean of 20 particles: 0.3 / sqrt(20))
    assert centres[:, 1].std() == pytest.approx(0.3 * math.sqrt(1 + 1 / 20), rel=0.05)
    assert np.all(draws[..., 2] >= -math.pi) and np.all(draws[..., 2] < math.pi)


def test_room_beliefs_cover_the_right_rooms(house):
    plan, free = house
    rng = np.random.default_rng(1)
    room = max(plan.rooms, key=lambda r: r.rect.area)
    pose = np.array([*room.rect.center, 0.0])
    assert room_of(plan, pose[:2]) == room.id
    one = initial_particles("one-room", pose, 500, rng, plan, free)
    assert all(room.rect.contains(x, y) for x, y in one[:, :2])
    assert np.all(free.is_free(one[:, :2]))
    assert one[:, 2].std() == pytest.approx(2 * math.pi / math.sqrt(12), rel=0.1)
    two = initial_particles("two-rooms", pose, 2000, rng, plan, free)
    ids = {room_of(plan, p) for p in two[:, :2]}
    assert len(ids) == 2 and room.id in ids
    assert (ids - {room.id}) <= plan.room_graph[room.id]
    every = initial_particles("all-rooms", pose, 5000, rng, plan, free)
    assert len({room_of(plan, p) for p in every[:, :2]}) == len(plan.rooms)


def test_bad_task_and_counts(house):
    plan, free = house
    rng = np.random.default_rng(2)
    with pytest.raises(ValueError, match="^task: expected one of"):
        initial_particles("kidnapped", np.zeros(3), 10, rng)
    with pytest.raises(ValueError, match="^particles: expected an integer >= 1"):
        initial_particles("tracking", np.zeros(3), 0, rng)
    with pytest.raises(ValueError, match="floor plan"):
        initial_particles("one-room", np.zeros(3), 10, rng)


def test_the_rooms_support_is_uniform_over_the_room_furniture_included(tiny_dataset):
    from pfnets.data.dataset import BELIEF_RESOLUTION, TrajectoryDataset
    from pfnets.errors import ConfigError

    ds = TrajectoryDataset(tiny_dataset, "train", sensors=())
    # The house's most furnished room, and a pose in it.
    house = 0
    plan = ds.plan(house)
    objects = [(f.room, f.footprint) for f in plan.furniture]
    objects += [(w.room, w.rect) for w in plan.walls if not w.on_map]  # the fixtures
    counts = {r.id: sum(room == r.id for room, _ in objects) for r in plan.rooms}
    room = max(plan.rooms, key=lambda r: counts[r.id])
    assert counts[room.id] >= 1
    pose = np.array([(room.rect.x0 + room.rect.x1) / 2, (room.rect.y0 + room.rect.y1) / 2, 0.0])
    pieces = [rect for rid, rect in objects if rid == room.id]
    k = 20000

    def inside(rects, xy: np.ndarray) -> np.ndarray:
        x, y = xy[:, 0], xy[:, 1]
        return np.any([(p.x0 <= x) & (x < p.x1) & (p.y0 <= y) & (y < p.y1) for p in rects], 0)

    # pfnets' gen4 support: off the furniture and fixtures (by the robot's radius).
    free = ds.initial_particles("one-room", house, pose, k, np.random.default_rng(1), "free")
    assert not inside(pieces, free).any()
    # The authors' support, the default: every cell of the room, fixtures and furniture
    # included, uniformly: the share on them is their share of the room's cells, within
    # 4 sigma.
    cells = ds.initial_particles("one-room", house, pose, k, np.random.default_rng(1))
    # The room's cells off the map's walls, on the same grid, counted here from the plan.
    b = plan.bounds
    xs = np.arange(b.x0 - 1.0, b.x1 + 1.0, BELIEF_RESOLUTION) + BELIEF_RESOLUTION / 2
    ys = np.arange(b.y0 - 1.0, b.y1 + 1.0, BELIEF_RESOLUTION) + BELIEF_RESOLUTION / 2
    centres = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
    centres = centres[inside([room.rect], centres) & ~inside([w.rect for w in plan.map_walls()],
                                                              centres)]  # fmt: skip
    share = inside(pieces, centres).mean()
    got = inside(pieces, cells).mean()
    assert share > 0.02
    assert abs(got - share) < 4 * math.sqrt(share * (1 - share) / k), (got, share)
    assert (np.abs(cells[:, 2]) <= math.pi).all() and np.std(cells[:, 2]) > 1.7  # uniform
    with pytest.raises(ConfigError, match="belief_support: expected one of"):
        ds.initial_particles("one-room", house, pose, 5, np.random.default_rng(0), "sofa")
