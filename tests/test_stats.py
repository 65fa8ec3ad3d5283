"""The motion figures of ``pfnets data stats``: turns, near-wall frames, covered and seen areas."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from pfnets.data.config import SplitConfig, preset
from pfnets.data.files import DatasetError, open_house_file
from pfnets.data.generate import generate_dataset
from pfnets.data.layout import house_path
from pfnets.data.stats import (
    COVER_CELL,
    UNMAPPED_M,
    dataset_stats,
    house_motion_stats,
    motion_stats,
    stats_markdown,
)
from pfnets.geometry import relative


def test_turns_near_wall_frames_and_areas_of_a_hand_built_trajectory():
    # Along y = 0.1: five 0.25 m moves from x = 0.1, then three turns in place, then two
    # more moves: 7 of 10 steps move, 3 are turns.
    xs = [0.1 + 0.25 * k for k in range(6)] + [1.35] * 3 + [1.6, 1.85]
    thetas = [0.0] * 6 + [0.5, 1.0, 0.0] + [0.0, 0.0]
    poses = np.array([[x, 0.1, th] for x, th in zip(xs, thetas, strict=True)])
    odo = relative(poses[:-1], poses[1:])
    poses, odo = poses[None, :-1], odo[None]  # (1, 10, 3)
    # Two beams; frame medians 0.3 (x2), 0.7 (x3), 3.0 (x5).
    medians = np.array([0.3, 0.3, 0.7, 0.7, 0.7] + [3.0] * 5)
    lidar = np.stack([medians - 0.05, medians + 0.05], axis=-1)[None]
    angles = np.array([0.1, -0.1])
    s = motion_stats(poses, odo, lidar, angles)
    assert s["trajectories"] == 1 and s["steps"] == 10 and s["turns"] == 3
    assert s["frames"] == 10 and s["near"] == [2, 5]
    # The path from x = 0.1 to x = 1.85 at y = 0.1 passes through the cells x in
    # [0, 0.25), ..., [1.75, 2.0): 8 cells of the first row.
    assert s["path_area_m2"] == pytest.approx(8 * COVER_CELL**2)
    # The seen cells, found by sampling every beam every millimetre: the half-cell
    # sampling may miss a cell a beam only clips, so it counts at most as many.
    dense = set()
    for pose, ranges in zip(poses[0], lidar[0], strict=True):
        for a, r in zip(angles, ranges, strict=True):
            d = np.arange(0.0, r, 0.001)
            xy = pose[:2] + d[:, None] * [math.cos(pose[2] + a), math.sin(pose[2] + a)]
            dense |= set(map(tuple, np.floor(xy / COVER_CELL).astype(int)))
    assert 0.9 * len(dense) * COVER_CELL**2 <= s["seen_area_m2"] <= len(dense) * COVER_CELL**2


def test_one_pose_sees_the_cells_along_its_beam():
    poses = np.array([[[0.1, 0.1, 0.0], [0.1, 0.1, 0.0]]])
    odo = np.zeros((1, 2, 3))
    lidar = np.full((1, 2, 1), 1.0)  # one beam straight ahead, 1 m: x from 0.1 to 1.1
    s = motion_stats(poses, odo, lidar, np.zeros(1))
    assert s["turns"] == 2 and s["path_area_m2"] == pytest.approx(COVER_CELL**2)
    assert s["seen_area_m2"] == pytest.approx(5 * COVER_CELL**2)  # cells x in [0, 1.25)
    with pytest.raises(DatasetError, match="lidar_angles"):
        motion_stats(poses, odo, lidar)


def test_beams_short_of_lidar_w_count_as_unmapped():
    poses, odo = np.zeros((1, 2, 3)), np.zeros((1, 2, 3))
    walls = np.full((1, 2, 4), 3.0)
    # A chair 0.5 m closer in two beams, a wall detail 0.1 m closer in one, one beam free.
    lidar = walls - np.array([[[0.5, 0.1, 0.0, 0.5], [0.0, 0.0, 0.21, 0.0]]])
    s = motion_stats(poses, odo, walls, np.zeros(4), lidar=lidar)
    assert (s["beams"], s["unmapped"]) == (8, 3)
    assert "beams" not in motion_stats(poses, odo, walls, np.zeros(4))


@pytest.fixture(scope="module")
def lidar_w_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("lidar-w")
    cfg = replace(
        preset("tiny"),
        sensors=("lidar", "lidar_w"),
        train=SplitConfig(1, 3, 40),
        valid=SplitConfig(0, 0, 1),
        test=SplitConfig(1, 2, 30),
    )
    generate_dataset(root, cfg, seed=3, progress=False)
    return root


def test_dataset_stats_pool_the_motion_figures_of_every_house(lidar_w_dataset):
    stats = dataset_stats(lidar_w_dataset)
    turns = steps = near = frames = 0
    for split in ("train", "test"):
        with open_house_file(house_path(lidar_w_dataset, split, 0)) as f:
            odo = f["odometry_true"][()]
            med = np.median(f["lidar_w"][()], axis=-1)
            part = house_motion_stats(f)
        t = int((np.hypot(odo[..., 0], odo[..., 1]) == 0).sum())
        assert part["turns"] == t and part["near"][1] == int((med < 1.0).sum())
        assert stats["splits"][split]["turn_share"] == pytest.approx(t / odo[..., 0].size, abs=1e-4)
        turns, steps = turns + t, steps + odo[..., 0].size
        near, frames = near + int((med < 1.0).sum()), frames + med.size
    assert stats["turn_share"] == pytest.approx(turns / steps, abs=1e-4)
    assert stats["near_wall_share_1m"] == pytest.approx(near / frames, abs=1e-4)
    assert 0 <= stats["near_wall_share_0.5m"] <= stats["near_wall_share_1m"]
    # The walk moves in 70-85 % of steps, so a trajectory crosses some cells and sees more.
    assert 0.5 < stats["mean_path_area_m2"] < stats["mean_seen_area_m2"]
    # gen5's furnished rooms block more moves (the tiny preset here: 36 %; gen4: under 35 %).
    assert 0.1 <= stats["turn_share"] <= 0.4
    table = stats_markdown(stats)
    assert "turns" in table and str(stats["turn_share"]) in table
    # The LIDAR beams that read short of LIDAR-W, and the plans' furniture per room.
    short = unmapped = beams = 0
    for split in ("train", "test"):
        with open_house_file(house_path(lidar_w_dataset, split, 0)) as f:
            short = f["lidar_w"][()] - f["lidar"][()]
        unmapped, beams = unmapped + int((short > UNMAPPED_M).sum()), beams + short.size
    assert stats["unmapped_beam_share"] == pytest.approx(unmapped / beams, abs=1e-4)
    # The LIDAR made from the depth frame sees the fixtures, furniture and details in the
    # camera's view: most beams (gen4's plane at 0.3 m: under a quarter).
    assert 0 < stats["unmapped_beam_share"] < 0.9 and stats["furniture_per_room"] > 0
    assert stats["objects_per_room"] > stats["furniture_per_room"]
    assert 0 < stats["open_share_1.2m"] < 1 and 0 < stats["open_share_0.3m"] < 1


def test_without_lidar_w_the_near_wall_figures_are_absent(tmp_path):
    cfg = replace(
        preset("tiny"),
        sensors=("lidar",),
        train=SplitConfig(1, 2, 10),
        valid=SplitConfig(0, 0, 1),
        test=SplitConfig(0, 0, 1),
    )
    generate_dataset(tmp_path, cfg, seed=4, progress=False)
    stats = dataset_stats(tmp_path)
    assert stats["near_wall_share_0.5m"] is None and stats["mean_seen_area_m2"] is None
    assert stats["unmapped_beam_share"] is None  # it needs LIDAR-W beside the LIDAR
    assert stats["mean_path_area_m2"] > 0 and not math.isnan(stats["turn_share"])
    assert "| - |" in stats_markdown(stats)


def test_cross_sections_count_the_parts_clear_of_the_map_walls(room_plan):
    # The box room's table leg (5 x 5 cm, at 0.3 m only) stands in the open; its cabinet
    # (1.5 x 0.8 m, up to 1.6 m) against the y = 4 wall; an island fixture (0.9 m high,
    # off the map) in the open; a column (structure, on the map) is not an object.
    from pfnets.data.stats import cross_section_area
    from pfnets.world.plan import Rect, Surface, Wall

    grey = Surface((0.5, 0.5, 0.5))
    island = Wall(Rect(4.5, 1.0, 5.5, 2.0), 0.9, grey, False, "island", 0)
    column = Wall(Rect(0.5, 0.5, 0.8, 0.8), 2.5, grey, False, "column", 0)
    plan = replace(room_plan, walls=room_plan.walls + (island, column))
    assert cross_section_area(plan, 0.3) == pytest.approx((0.0025 + 1.0, 0.0025 + 1.2 + 1.0))
    assert cross_section_area(plan, 1.2) == pytest.approx((0.0, 1.2))
    assert cross_section_area(room_plan.without_furniture(), 0.3) == (0.0, 0.0)
