"""The planar grid LIDAR (``pfnets.world.lidar``) against pybullet's ray tests: the same
ranges to the grid's resolution, over hundreds of poses in several generated houses.

The reference world holds every wall and part as a box body of its own: the scene's
merged bodies (``HouseScene``) keep only the first 16 boxes of each compound shape
for collisions (pybullet's limit), so their ray tests miss the others."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import pfnets.data.generate as generate
from pfnets.data.config import SplitConfig, preset
from pfnets.data.files import open_house_file
from pfnets.data.layout import house_path
from pfnets.world.bullet import pybullet
from pfnets.world.floorplan import FloorPlanConfig, generate_house
from pfnets.world.house_maps import FreeSpace
from pfnets.world.lidar import LIDAR_RESOLUTION, GridLidar
from pfnets.world.sensors import SensorConfig, lidar_angles

#: Small houses (60-100 m^2) keep the test fast; the rooms, walls and furniture are the
#: generator's own.
SMALL = FloorPlanConfig(
    building_area_mean=80.0, building_area_std=10.0, building_area_range=(60.0, 100.0)
)
SEEDS = (0, 1, 2, 3, 4)
#: Collision group bits of the reference world (gen3's scene had the same two groups).
WALLS, FURNITURE = 1, 2
POSES = 60  # per house: 300 poses, 16,200 beams of each kind
CELL = LIDAR_RESOLUTION
CONFIG = SensorConfig()


def box_world(plan):
    """A pybullet client holding the plan's collision boxes, one body each: the map's walls
    from the floor to their height in group ``WALLS``; fixtures (the same), furniture and
    detail parts in ``FURNITURE``."""
    client = pybullet.connect(pybullet.DIRECT)
    boxes = [((w.rect.x0, w.rect.y0, 0.0), (w.rect.x1, w.rect.y1, w.height),
              WALLS if w.on_map else FURNITURE) for w in plan.walls]  # fmt: skip
    boxes += [((p.x0, p.y0, p.z0), (p.x1, p.y1, p.z1), FURNITURE)
              for item in plan.furniture + plan.details for p in item.parts]  # fmt: skip
    for lo, hi, group in boxes:
        lo, hi = np.array(lo), np.array(hi)
        shape = pybullet.createCollisionShape(
            pybullet.GEOM_BOX, halfExtents=((hi - lo) / 2).tolist(), physicsClientId=client
        )
        body = pybullet.createMultiBody(
            baseMass=0,
            baseCollisionShapeIndex=shape,
            basePosition=((hi + lo) / 2).tolist(),
            physicsClientId=client,
        )
        pybullet.setCollisionFilterGroupMask(body, -1, group, 0xFFFF, physicsClientId=client)
    return client


def bullet_ranges(client, pose, walls_only, side=0.0, up=0.0):
    """pybullet's ranges (n,) at ``pose`` of a planar scanner at ``lidar_height``,
    for rays moved ``side`` metres to the left of each beam and ``up`` metres up."""
    angles = pose[2] + lidar_angles(CONFIG)
    direction = np.stack([np.cos(angles), np.sin(angles)], 1)
    starts = np.empty((len(angles), 3))
    starts[:, :2] = pose[:2] + side * np.stack([-direction[:, 1], direction[:, 0]], 1)
    starts[:, 2] = CONFIG.lidar_height + up
    ends = starts.copy()
    ends[:, :2] += CONFIG.lidar_max * direction
    hits = pybullet.rayTestBatch(
        starts.tolist(),
        ends.tolist(),
        collisionFilterMask=WALLS if walls_only else WALLS | FURNITURE,
        physicsClientId=client,
    )
    return np.array([h[2] if h[0] >= 0 else 1.0 for h in hits]) * CONFIG.lidar_max


@pytest.fixture(scope="module")
def scans():
    """Per kind (True: LIDAR-W), the grid's and pybullet's ranges (P, n) and, per beam,
    whether it is a graze (an edge, a corner or a face in the scanner's plane, where the
    pixels' staircase and the true outline part): a ray up to 1.5 cells beside the beam
    or 1 mm above or below it reads more than 2 cells beyond pybullet's range of the
    beam, on the side where the grid's range lies."""
    out = {True: ([], [], []), False: ([], [], [])}
    for seed in SEEDS:
        plan = generate_house(seed, SMALL)
        lidar = GridLidar(plan, CONFIG)
        free = FreeSpace.from_plan(plan, robot_radius=0.2, resolution=0.05)
        poses = free.sample_poses(np.random.default_rng(seed), POSES)
        client = box_world(plan)
        try:
            for pose in poses:
                for walls_only, (grid, bullet, graze) in out.items():
                    g = lidar.scan(pose, walls_only).astype(np.float64)
                    b = bullet_ranges(client, pose, walls_only)
                    grid.append(g)
                    bullet.append(b)
                    if np.all(np.abs(g - b) <= 2 * CELL):
                        graze.append(np.ones_like(g, bool))
                        continue
                    near = [
                        bullet_ranges(client, pose, walls_only, side * CELL, up)
                        for side in np.linspace(-1.5, 1.5, 7)
                        for up in (-1e-3, 0.0, 1e-3)
                    ]
                    # A graze: pybullet's own range jumps past the beam's by more than 2
                    # cells, the way the grid's does, within 1.5 cells or 1 mm of the beam.
                    graze.append(
                        ((g > b) & (np.max(near, 0) > b + 2 * CELL))
                        | ((g < b) & (np.min(near, 0) < b - 2 * CELL))
                    )
        finally:
            pybullet.disconnect(physicsClientId=client)
    return {k: tuple(np.array(a) for a in v) for k, v in out.items()}


def test_lidar_w_ranges_are_pybullets_to_the_grid_resolution(scans):
    grid, bullet, _ = scans[True]
    diff = grid - bullet
    assert diff.size == len(SEEDS) * POSES * CONFIG.lidar_beams
    assert np.mean(np.abs(diff) <= 2 * CELL) >= 0.99
    assert np.median(np.abs(diff)) <= 0.3 * CELL
    assert abs(np.median(diff)) <= 0.1 * CELL  # unbiased: the caster's overshoot taken off


def test_lidar_ranges_are_pybullets_to_the_grid_resolution(scans):
    grid, bullet, _ = scans[False]
    diff = grid - bullet
    assert np.mean(np.abs(diff) <= 2 * CELL) >= 0.95  # thin legs and trims: more grazes
    assert np.median(np.abs(diff)) <= 0.3 * CELL
    assert abs(np.median(diff)) <= 0.1 * CELL


@pytest.mark.parametrize("walls_only", [True, False])
def test_every_other_beam_is_a_graze(scans, walls_only):
    # Beyond 2 cells, the grid and pybullet part only where pybullet's range jumps too.
    grid, bullet, graze = scans[walls_only]
    off = np.abs(grid - bullet) > 2 * CELL
    assert off.any()  # the rule is exercised
    assert graze[off].all()


def test_read_casts_the_grid_scans(room_plan):
    lidar = GridLidar(room_plan)
    pose = np.array([1.75, 1.0, np.pi / 2])  # facing the cabinet (y 3.2) before the wall (y 4)
    frame = lidar.read(pose)
    np.testing.assert_array_equal(lidar.scan(pose), frame.lidar)
    np.testing.assert_array_equal(lidar.scan(pose, walls_only=True), frame.lidar_w)
    assert frame.lidar.dtype == np.float32 and frame.lidar.shape == (CONFIG.lidar_beams,)
    assert frame.lidar[27] == pytest.approx(2.2, abs=CELL)
    assert frame.lidar_w[27] == pytest.approx(3.0, abs=CELL)
    assert lidar.read(pose, ("lidar_w",)).lidar is None
    with pytest.raises(ValueError, match="lidar and lidar_w only"):
        lidar.read(pose, ("rgb", "lidar"))


def test_the_grids_hold_what_reaches_the_scanners_height(room_plan):
    # The table's top (0.7-0.75 m) is above the scanner, its leg (0-0.7 m) crosses it.
    lidar = GridLidar(room_plan)
    grid, (ox, oy) = lidar.occupancy()
    walls, origin = lidar.occupancy(walls_only=True)
    assert origin == (ox, oy) and grid.shape == walls.shape and (grid >= walls).all()

    def cell(x, y):
        return int((y - oy) / CELL), int((x - ox) / CELL)

    assert grid[cell(3.02, 1.52)] and not walls[cell(3.02, 1.52)]  # the leg
    assert not grid[cell(3.5, 2.0)]  # under the top
    assert walls[cell(-0.07, 2.0)]  # the west wall
    high = GridLidar(room_plan, SensorConfig(lidar_height=0.72))  # at the top's height
    assert high.occupancy()[0][cell(3.5, 2.0)]


def test_a_lidar_only_dataset_holds_the_camera_datasets_scans(tmp_path):
    # The LIDAR is made from the depth frame: a dataset without a camera renders it all the
    # same, and reads what a dataset with the camera reads.
    def config(sensors):
        none = SplitConfig(0, 0, 1)
        return replace(preset("tiny"), train=SplitConfig(1, 2, 5), valid=none, test=none,
                       sensors=sensors)  # fmt: skip

    generate.generate_dataset(tmp_path / "cam", config(("depth", "lidar", "lidar_w")), seed=3,
                              progress=False)  # fmt: skip
    generate.generate_dataset(tmp_path / "lidar", config(("lidar", "lidar_w")), seed=3,
                              progress=False)  # fmt: skip
    with (open_house_file(house_path(tmp_path / "cam", "train", 0)) as cam,
          open_house_file(house_path(tmp_path / "lidar", "train", 0)) as lidar):  # fmt: skip
        for name in ("poses", "lidar", "lidar_w"):
            np.testing.assert_array_equal(cam[name][()], lidar[name][()])
        assert (lidar["lidar"][()] < CONFIG.lidar_max).any()
        assert (lidar["lidar"][()] <= lidar["lidar_w"][()] + 0.05).mean() > 0.99


def test_a_30_m_hall_reads_the_range_limit_along_it(make_room):
    # 3,000 x 400 pixels: steps capped at 254 pixels, the range at 1,000.
    lidar = GridLidar(make_room(30.0, 4.0, furniture=False))
    assert lidar.occupancy()[0].shape == (440, 3040)
    angles = lidar_angles(CONFIG)
    along = lidar.scan(np.array([0.5, 2.0, 0.0]))  # the far wall 29.5 m away
    ahead = np.abs(angles) < np.arctan2(2.0, CONFIG.lidar_max)
    assert ahead.sum() >= 2 and np.all(along[ahead] == CONFIG.lidar_max)
    side = 2.0 / np.abs(np.sin(angles[~ahead]))  # the long walls, 2 m to the side
    np.testing.assert_allclose(along[~ahead], side, atol=2 * CELL)
    near = lidar.scan(np.array([25.0, 2.0, 0.0]))  # 5 m from the east wall
    assert near[26] == pytest.approx(5.0 / np.cos(angles[26]), abs=CELL)
    back = lidar.scan(np.array([0.5, 2.0, np.pi]), walls_only=True)
    assert back[26] == pytest.approx(0.5 / np.cos(angles[26]), abs=CELL)
