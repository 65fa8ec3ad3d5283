"""Dataset generation, the HDF5 format, the streaming reader, and its errors."""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace

import h5py
import numpy as np
import pytest
import torch
from tests_support import clearance

import pfnets.data.cache
from pfnets.data import Dataset, ProcessCache, open_dataset
from pfnets.data.beliefs import initial_particles
from pfnets.data.config import SplitConfig, preset
from pfnets.data.dataset import TrajectoryDataset, collate_trajectories
from pfnets.data.files import DatasetError, open_house_file
from pfnets.data.generate import generate_dataset, plan_units
from pfnets.data.layout import house_path
from pfnets.data.stats import dataset_stats
from pfnets.errors import ConfigError
from pfnets.geometry import compose, wrap_angle
from pfnets.world.house_maps import FreeSpace
from pfnets.world.plan import FloorPlan


def one_house_config(**split):
    return replace(
        preset("tiny"),
        train=SplitConfig(1, 2, split.get("steps", 4)),
        valid=SplitConfig(0, 0, 1),
        test=SplitConfig(0, 0, 1),
    )


def digest(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_splits_manifest_and_attrs(tiny_dataset):
    manifest = json.loads((tiny_dataset / "dataset.json").read_text())
    assert manifest["seed"] == 7 and "generator" in manifest
    assert manifest["config"]["train"]["houses"] == 2
    with open_house_file(house_path(tiny_dataset, "train", 0)) as f:
        assert json.loads(f.attrs["config"])["sensors"] == ["rgb", "depth", "lidar", "lidar_w"]
        assert f.attrs["seed"] == 7 and f.attrs["generator"].startswith("pfnets-")
        assert f["rgb"].shape == (2, 6, 3, 56, 56) and f["rgb"].dtype == np.uint8
    assert len(list((tiny_dataset / "train").glob("*.h5"))) == 2
    assert len(list((tiny_dataset / "test").glob("*.h5"))) == 1


def test_items_have_the_documented_shapes(tiny_dataset):
    ds = TrajectoryDataset(
        tiny_dataset,
        "train",
        sensors=("rgb", "depth", "lidar", "lidar_w"),
        map_channels=("walls", "doors", "rooms"),
        room_ids=True,
    )
    assert len(ds) == 4 and ds.channels == 10
    item = ds[0]
    c, h, w = item["map"].shape
    assert c == 10 and tuple(item["map_size"].tolist()) == (h, w)
    assert item["map_resolution"].item() == pytest.approx(0.02)
    assert item["poses"].shape == (6, 3) and item["odometry"].shape == (6, 3)
    assert item["rgb"].shape == (6, 3, 56, 56) and item["rgb"].dtype == torch.uint8
    assert item["depth"].shape == (6, 1, 56, 56) and item["depth"].dtype == torch.float32
    assert 0.05 < item["depth"].min() and item["depth"].max() <= 10.0
    assert item["lidar"].shape == (6, 54) and item["lidar_w"].shape == (6, 54)
    assert torch.all(item["lidar"] <= item["lidar_w"] + 1e-3)  # objects only shorten
    assert set(torch.unique(item["map"]).tolist()) <= {0.0, 1.0}
    assert item["room_ids"].shape == (h, w)


def test_segments_cut_trajectories(tiny_dataset):
    ds = TrajectoryDataset(tiny_dataset, "train", sensors=("lidar",), segment_length=3)
    assert len(ds) == 4 * 2
    whole = TrajectoryDataset(tiny_dataset, "train", sensors=("lidar",))[0]
    second = ds[1]
    assert second["start"].item() == 3
    assert torch.equal(second["poses"], whole["poses"][3:6])
    assert torch.equal(second["lidar"], whole["lidar"][3:6])


def test_poses_odometry_and_obstacles_are_consistent(tiny_dataset):
    ds = TrajectoryDataset(tiny_dataset, "test", sensors=())
    for i in range(len(ds)):
        item = ds[i]
        poses, odo = item["poses"].double(), item["odometry"].double()
        nxt = compose(poses[:-1], odo[:-1])
        assert torch.allclose(nxt[:, :2], poses[1:, :2], atol=1e-4)
        assert wrap_angle(nxt[:, 2] - poses[1:, 2]).abs().max() < 1e-4
        plan = ds.plan(item["house"].item())
        assert clearance(plan, poses[:, :2].numpy()).min() >= 0.2 - 0.03


def test_collate_pads_maps_to_the_largest(tiny_dataset):
    ds = TrajectoryDataset(tiny_dataset, "train", sensors=("rgb",), room_ids=True)
    a, b = ds[0], ds[2]  # two different houses
    batch = collate_trajectories([a, b])
    h = max(a["map"].shape[1], b["map"].shape[1])
    w = max(a["map"].shape[2], b["map"].shape[2])
    assert batch["map"].shape == (2, 1, h, w) and batch["rgb"].shape == (2, 6, 3, 56, 56)
    ha, wa = a["map"].shape[1:]
    assert torch.equal(batch["map"][0, :, :ha, :wa], a["map"])
    assert torch.all(batch["map"][0, :, ha:, :] == 0)
    assert torch.all(batch["room_ids"][0, ha:, :] == -1)
    assert torch.equal(batch["map_size"][0], a["map_size"])
    loader = torch.utils.data.DataLoader(
        ds, batch_size=2, collate_fn=collate_trajectories, num_workers=2
    )
    assert sum(len(b["rgb"]) for b in loader) == len(ds)


def test_same_seed_gives_byte_identical_files(tmp_path):
    cfg = one_house_config()
    generate_dataset(tmp_path / "a", cfg, seed=3, progress=False)
    generate_dataset(tmp_path / "b", cfg, seed=3, progress=False)
    generate_dataset(tmp_path / "c", cfg, seed=4, progress=False)
    pa, pb, pc = (house_path(tmp_path / d, "train", 0) for d in "abc")
    assert digest(pa) == digest(pb)
    assert digest(pa) != digest(pc)
    assert (tmp_path / "a" / "dataset.json").read_bytes() == (
        tmp_path / "b" / "dataset.json"
    ).read_bytes()


def test_shards_together_make_the_whole_dataset(tmp_path):
    cfg = replace(one_house_config(), train=SplitConfig(3, 3, 2))
    assert [u.index for u in plan_units(cfg, (1, 2))] == [1]
    generate_dataset(tmp_path / "whole", cfg, seed=1, progress=False)
    generate_dataset(tmp_path / "parts", cfg, seed=1, shard=(0, 2), progress=False)
    assert not house_path(tmp_path / "parts", "train", 1).exists()
    generate_dataset(tmp_path / "parts", cfg, seed=1, shard=(1, 2), progress=False)
    for i in range(3):
        assert digest(house_path(tmp_path / "whole", "train", i)) == digest(
            house_path(tmp_path / "parts", "train", i)
        )


def test_rerun_continues_and_replaces_broken_files(tmp_path):
    cfg = replace(one_house_config(), train=SplitConfig(2, 2, 2))
    first = generate_dataset(tmp_path, cfg, seed=2, progress=False)
    assert first["units"] == 2 and first["steps"] == 4
    good = digest(house_path(tmp_path, "train", 0))
    broken = house_path(tmp_path, "train", 1)
    data = broken.read_bytes()
    broken.write_bytes(data[: len(data) // 2])  # as if the disk filled up mid-copy
    (tmp_path / "train" / "house-00001.h5.tmp-999").write_bytes(b"partial")
    second = generate_dataset(tmp_path, cfg, seed=2, progress=False)
    assert second["units"] == 1 and second["skipped"] == 1
    assert digest(house_path(tmp_path, "train", 0)) == good
    assert broken.read_bytes() == data


def test_other_config_in_the_same_directory_is_refused(tmp_path):
    generate_dataset(tmp_path, one_house_config(), seed=2, progress=False)
    with pytest.raises(DatasetError, match="another config"):
        generate_dataset(tmp_path, one_house_config(), seed=5, progress=False)


def test_reader_errors_name_the_file(tiny_dataset, tmp_path):
    with pytest.raises(DatasetError, match="no house files"):
        TrajectoryDataset(tmp_path, "train")
    split = tmp_path / "train"
    split.mkdir()
    good = house_path(tiny_dataset, "train", 0).read_bytes()

    truncated = split / "house-00000.h5"
    truncated.write_bytes(good[: len(good) // 3])
    with pytest.raises(DatasetError, match=r"house-00000\.h5.*not a readable HDF5"):
        TrajectoryDataset(tmp_path, "train")

    truncated.write_text("id,x,y\n1,2,3\n")
    with pytest.raises(DatasetError, match=r"house-00000\.h5"):
        TrajectoryDataset(tmp_path, "train")

    with h5py.File(truncated, "w") as f:
        f["poses"] = np.zeros((1, 2, 3))
    with pytest.raises(DatasetError, match=r"house-00000\.h5: not a pfnets trajectory file"):
        TrajectoryDataset(tmp_path, "train")

    truncated.write_bytes(good)
    with h5py.File(truncated, "a") as f:
        f.attrs["complete"] = 0
    with pytest.raises(DatasetError, match="incomplete"):
        TrajectoryDataset(tmp_path, "train")


def test_missing_sensor_and_bad_arguments(tmp_path, tiny_dataset):
    cfg = replace(one_house_config(), sensors=("lidar",))
    generate_dataset(tmp_path, cfg, seed=0, progress=False)
    with pytest.raises(DatasetError, match=r"missing \['rgb'\]"):
        TrajectoryDataset(tmp_path, "train", sensors=("rgb",))
    assert TrajectoryDataset(tmp_path, "train", sensors=("lidar",))[0]["lidar"].shape == (4, 54)
    with pytest.raises(ValueError, match="sensors"):
        TrajectoryDataset(tiny_dataset, "train", sensors=("sonar",))
    with pytest.raises(ValueError, match="map_channels"):
        TrajectoryDataset(tiny_dataset, "train", map_channels=("furniture",))
    with pytest.raises(ValueError, match="segment_length"):
        TrajectoryDataset(tiny_dataset, "train", segment_length=0)
    with pytest.raises(ValueError, match="sensors"):
        replace(preset("tiny"), sensors=("rgb", "sonar"))
    with pytest.raises(ValueError, match="preset"):
        preset("huge")


def test_stats_report_areas_per_split(tiny_dataset):
    stats = dataset_stats(tiny_dataset)
    assert stats["houses"] == 4 and stats["trajectories"] == 4 + 2 + 2
    assert stats["steps"] == 4 * 6 + 2 * 5 + 2 * 8
    assert set(stats["splits"]) == {"train", "valid", "test"}
    ds = TrajectoryDataset(tiny_dataset, "train", sensors=())
    plans = [ds.plan(h) for h in range(len(ds.files))]
    expected = sum(p.building_area for p in plans) / len(plans)
    assert stats["splits"]["train"]["mean_building_area_m2"] == pytest.approx(expected, abs=0.01)
    assert stats["mean_room_area_m2"] > 0 and stats["bytes_per_step"] > 0
    assert isinstance(plans[0], FloorPlan)


def test_the_reader_is_a_dataset_and_draws_the_evaluation_beliefs(tiny_dataset):
    ds = open_dataset(tiny_dataset, "test", sensors=(), steps=4)  # steps: TFRecord only
    assert isinstance(ds, TrajectoryDataset) and isinstance(ds, Dataset)
    assert ds.houses_of_items() == [0, 0]
    pose = ds[1]["poses"][0].double().numpy()
    plan = ds.plan(0)
    # The supports on a 5 cm grid: the default, the rooms' cells off the map's walls (the
    # authors'); free, the plan's free space of a 20 cm robot (what evaluation drew before).
    supports = {
        None: FreeSpace.from_plan(plan, robot_radius=0.0, resolution=0.05,
                                  include_furniture=False, connected=False),
        "free": FreeSpace.from_plan(plan, robot_radius=0.2, resolution=0.05),
    }  # fmt: skip
    for support, cells in supports.items():
        for task in ("tracking", "one-room", "two-rooms", "all-rooms"):
            got = ds.initial_particles(task, 0, pose, 40, np.random.default_rng([3, 1]), support)
            want = initial_particles(task, pose, 40, np.random.default_rng([3, 1]), plan, cells)
            assert got.shape == (40, 3) and np.array_equal(got, want), (task, support)
    with pytest.raises(ConfigError, match="kidnapped"):
        ds.initial_particles("kidnapped", 0, pose, 40, np.random.default_rng(0))
    ds.close()
    assert ds[0]["poses"].shape == (8, 3)  # reopens after close


def test_process_cache_keeps_the_recent_and_starts_empty_after_a_fork(monkeypatch):
    built: list[int] = []

    def build(key: int):
        built.append(key)
        return [key]

    cache: ProcessCache[int, list[int]] = ProcessCache(2)
    first = cache.get(1, lambda: build(1))
    assert cache.get(1, lambda: build(1)) is first and built == [1]
    cache.get(2, lambda: build(2))
    cache.get(1, lambda: build(1))  # 1 is now the most recent: 2 goes next
    cache.get(3, lambda: build(3))
    assert built == [1, 2, 3] and cache.values() == [[1], [3]]
    pid = pfnets.data.cache.os.getpid()
    monkeypatch.setattr(pfnets.data.cache.os, "getpid", lambda: pid + 1)  # as in a forked child
    assert len(cache) == 0 and cache.values() == []
    cache.get(1, lambda: build(1))
    assert built == [1, 2, 3, 1]
    none: ProcessCache[int, list[int]] = ProcessCache(0)
    none.get(5, lambda: build(5))
    none.get(5, lambda: build(5))
    assert built[-2:] == [5, 5] and len(none) == 0
    with pytest.raises(ValueError, match="capacity"):
        ProcessCache(-1)


def test_a_forked_reader_opens_its_own_files(tiny_dataset, monkeypatch):
    ds = TrajectoryDataset(tiny_dataset, "train", sensors=("depth",))
    parent = ds[0]["map"]
    handle = ds._file(0)
    pid = pfnets.data.cache.os.getpid()
    monkeypatch.setattr(pfnets.data.cache.os, "getpid", lambda: pid + 1)
    child = ds[0]["map"]
    assert child is not parent and torch.equal(child, parent)  # read again, not inherited
    own = ds._file(0)
    assert own is not handle
    ds.close()  # closes the child's handle only: the parent's belongs to the parent
    assert handle.id.valid and not own.id.valid
    handle.close()
