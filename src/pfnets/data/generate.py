"""Generate a trajectory dataset: houses, maps, trajectories and sensor frames, to HDF5.

The unit of work is one house of one split: its floor plan, furniture, maps,
pybullet scene, trajectories and every sensor frame, written to one file
(:mod:`pfnets.data.files`). Units are independent and seeded from (dataset
seed, split, house index) alone, so they can run in any order, in parallel
worker processes, or on different machines (``shard=(i, n)`` takes the units
whose global number is i modulo n), and always give the same bytes. A unit
whose file already exists complete is skipped, so a rerun after an interrupt
continues with the missing houses.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path

import numpy as np

import pfnets
from pfnets.config import to_json
from pfnets.data.config import SPLITS, DatasetConfig
from pfnets.data.files import (
    GENERATION,
    DatasetError,
    HouseRecord,
    atomic_write_text,
    open_house_file,
    write_house_file,
)
from pfnets.data.layout import house_path
from pfnets.errors import ConfigError, check_count
from pfnets.timing import StageTimes, timed
from pfnets.world.floorplan import generate_house
from pfnets.world.house_maps import FreeSpace, HouseMap, rasterize
from pfnets.world.motion import Trajectory, random_trajectory
from pfnets.world.plan import FloorPlan
from pfnets.world.scene import HouseScene
from pfnets.world.sensors import Sensors

__all__ = [
    "GENERATOR_VERSION",
    "Unit",
    "house_seed",
    "plan_units",
    "generate_unit",
    "generate_dataset",
    "parse_shard",
]

#: Bumped whenever the same config and seed would give different bytes.
GENERATOR_VERSION = f"pfnets-{pfnets.__version__}/{GENERATION}"
MANIFEST = "dataset.json"


@dataclass(frozen=True)
class Unit:
    """One house of one split: ``number`` counts units over all splits (for sharding)."""

    split: str
    index: int
    number: int


def house_seed(seed: int, split: str, index: int) -> int:
    """A 63-bit seed for house ``index`` of ``split``, independent of every other house."""
    words = np.random.SeedSequence([seed, SPLITS.index(split), index]).generate_state(2)
    return int(words[0]) << 31 ^ int(words[1])


def parse_shard(text: str) -> tuple[int, int]:
    """Parse ``I/N`` (0 <= I < N) into (I, N); raises ConfigError naming the flag."""
    try:
        i, n = (int(v) for v in text.split("/"))
    except ValueError:
        raise ConfigError(f"--shard: expected I/N such as 0/4, got {text!r}") from None
    if n < 1 or not 0 <= i < n:
        raise ConfigError(f"--shard: expected 0 <= I < N, got {text!r}")
    return i, n


def plan_units(config: DatasetConfig, shard: tuple[int, int] = (0, 1)) -> list[Unit]:
    """Every unit of the dataset that belongs to ``shard`` = (i, n)."""
    units = []
    number = 0
    for split in SPLITS:
        for index in range(config.split(split).houses):
            if number % shard[1] == shard[0]:
                units.append(Unit(split, index, number))
            number += 1
    return units


def make_house(config: DatasetConfig, seed: int, split: str, index: int) -> FloorPlan:
    """The floor plan (with furniture) of house ``index`` of ``split``."""
    return generate_house(
        house_seed(seed, split, index),
        floorplan_config=config.floorplan,
        furniture_config=config.furniture,
        fit_out_config=config.fit_out,
        detail_config=config.details,
    )


def generate_unit(
    config: DatasetConfig,
    seed: int,
    unit: Unit,
    root: str | Path,
    times: StageTimes | None = None,
) -> int:
    """Make one house file under ``root``; returns the number of steps written.

    ``times``, when given, collects the seconds of each stage: ``house`` (plan and
    furniture), ``maps`` (rasterized maps and free space), ``scene`` (the pybullet
    world), ``trajectories``, ``render`` (the house's and LIDAR-W's scenes) and ``room
    lookup`` (the camera), ``lidar`` (the scans made from the depth frames) and
    ``writing`` (the HDF5 file).
    """
    split = config.split(unit.split)
    hseed = house_seed(seed, unit.split, unit.index)
    with timed(times, "house"):
        plan = make_house(config, seed, unit.split, unit.index)
    with timed(times, "maps"):
        house_map = rasterize(plan, config.map)
        free = FreeSpace.from_plan(
            plan, robot_radius=config.robot_radius, resolution=config.collision_resolution
        )
    # The trajectories draw from their own stream, so that changing the house
    # generator's use of randomness never shifts them (and vice versa).
    rng = np.random.default_rng(np.random.SeedSequence([hseed, 1]))
    n, steps = split.trajectories_in(unit.index), split.steps
    arrays = _zero_arrays(config, n, steps)
    with timed(times, "scene"):
        scene = HouseScene(plan, eye_height=config.sensor.camera_height)
    with scene, Sensors(scene, config.sensor, times=times) as sensors:
        for k in range(n):
            with timed(times, "trajectories"):
                traj = random_trajectory(free, steps, rng, config.motion)
            _store_trajectory(arrays, k, traj, sensors, config.sensors, unit)
    with timed(times, "writing"):
        plan_json = plan.to_json()
    record = _house_record(config, seed, unit, hseed, house_map, plan_json, arrays)
    with timed(times, "writing"):
        write_house_file(house_path(root, unit.split, unit.index), record)
    return n * steps


def _zero_arrays(config: DatasetConfig, n: int, steps: int) -> dict[str, np.ndarray]:
    """The arrays of a house file's ``n`` trajectories of ``steps`` steps, zeroed: poses,
    odometry, true odometry (N, T, 3) and each of ``config.sensors`` (shapes and dtypes as
    :mod:`pfnets.data.files` stores them)."""
    s, beams = config.sensor.image_size, config.sensor.lidar_beams
    arrays: dict[str, np.ndarray] = {
        "poses": np.zeros((n, steps, 3), np.float32),
        "odometry": np.zeros((n, steps, 3), np.float32),
        "odometry_true": np.zeros((n, steps, 3), np.float32),
    }
    shapes = {"rgb": (3, s, s), "depth": (1, s, s), "lidar": (beams,), "lidar_w": (beams,)}
    dtypes = {"rgb": np.uint8, "depth": np.uint16, "lidar": np.float32, "lidar_w": np.float32}
    for name in config.sensors:
        arrays[name] = np.zeros((n, steps, *shapes[name]), dtypes[name])
    return arrays


def _store_trajectory(
    arrays: dict[str, np.ndarray],
    k: int,
    traj: Trajectory,
    sensors: Sensors,
    names: tuple[str, ...],
    unit: Unit,
) -> None:
    """Fill row ``k`` of ``arrays`` (:func:`_zero_arrays`) with ``traj`` and the frames of
    the sensors ``names`` read along it (depth in millimetres).

    Raises:
        DatasetError: the renderer gave a depth frame with holes (never written as garbage).
    """
    arrays["poses"][k] = traj.poses
    arrays["odometry"][k] = traj.odometry
    arrays["odometry_true"][k] = traj.odometry_true
    for t in range(len(traj.poses)):
        frame = sensors.read(traj.poses[t], names)
        if frame.rgb is not None:
            arrays["rgb"][k, t] = frame.rgb.transpose(2, 0, 1)
        if frame.depth is not None:
            if not np.isfinite(frame.depth).all():
                raise DatasetError(
                    f"{unit.split} house {unit.index}, trajectory {k}, step {t}: the "
                    f"renderer gave a depth frame with holes at pose {traj.poses[t]}"
                )
            arrays["depth"][k, t, 0] = np.round(frame.depth * 1000.0).astype(np.uint16)
        if frame.lidar is not None:
            arrays["lidar"][k, t] = frame.lidar
        if frame.lidar_w is not None:
            arrays["lidar_w"][k, t] = frame.lidar_w


def _house_record(
    config: DatasetConfig,
    seed: int,
    unit: Unit,
    hseed: int,
    house_map: HouseMap,
    plan_json: str,
    arrays: dict[str, np.ndarray],
) -> HouseRecord:
    """The house file of ``unit`` (house seed ``hseed``) in memory: its attributes, plan,
    maps and ``arrays``."""
    return HouseRecord(
        attrs={
            "generator": GENERATOR_VERSION,
            "config": to_json(config),
            "seed": seed,
            "split": unit.split,
            "house_index": unit.index,
            "house_seed": hseed,
            "sensors": json.dumps(list(config.sensors)),
            "map_resolution": house_map.resolution,
            "map_origin": np.asarray(house_map.origin, np.float64),
        },
        plan_json=plan_json,
        maps={
            "walls": house_map.walls,
            "doors": house_map.doors,
            "room_types": house_map.room_types,
            "room_ids": house_map.room_ids,
        },
        arrays=arrays,
    )


def _is_complete(path: Path) -> bool:
    try:
        open_house_file(path).close()
    except DatasetError:
        return False
    return True


def _check_manifest(root: Path, config: DatasetConfig, seed: int) -> None:
    """Write ``dataset.json`` or check that the one there describes the same dataset."""
    manifest = {"generator": GENERATOR_VERSION, "seed": seed, "config": json.loads(to_json(config))}
    path = root / MANIFEST
    if path.exists():
        try:
            old = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            raise DatasetError(f"{path}: unreadable dataset manifest") from None
        if old != manifest:
            raise DatasetError(
                f"{path}: this directory holds a dataset made with another config, seed or "
                "generator version; choose another --out"
            )
        return
    root.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(manifest, indent=1, sort_keys=True) + "\n")


def _work(
    args: tuple[DatasetConfig, int, Unit, str, bool],
) -> tuple[Unit, int, dict[str, float] | None]:
    """Generate one unit (in a worker); with profiling on, also its stage seconds."""
    config, seed, unit, root, profile = args
    times = StageTimes() if profile else None
    n = generate_unit(config, seed, unit, root, times)
    return unit, n, None if times is None else times.seconds


def generate_dataset(
    root: str | Path,
    config: DatasetConfig,
    seed: int = 0,
    workers: int = 1,
    shard: tuple[int, int] = (0, 1),
    progress: bool = True,
    on_unit: Callable[[Unit, int], None] | None = None,
    times: StageTimes | None = None,
) -> dict:
    """Generate (or complete) the dataset under ``root``; returns a summary.

    Summary keys: ``units`` (houses made by this run), ``skipped`` (already
    complete), ``steps`` (steps written by this run), ``seconds``,
    ``steps_per_s``, ``bytes`` (on disk, this run's files), ``bytes_per_step``.
    ``times``, when given, collects the stage seconds of every unit (summed over
    the workers, see :func:`generate_unit`).
    """
    from tqdm import tqdm

    root = Path(root)
    check_count("workers", workers)
    _check_manifest(root, config, seed)
    units = plan_units(config, shard)
    todo = [u for u in units if not _is_complete(house_path(root, u.split, u.index))]
    start = time.perf_counter()
    steps = 0
    total_steps = sum(
        config.split(u.split).trajectories_in(u.index) * config.split(u.split).steps for u in todo
    )
    bar = tqdm(total=total_steps, unit="step", disable=not progress, desc="generating")
    jobs = [(config, seed, u, str(root), times is not None) for u in todo]

    def done(unit: Unit, n: int, seconds: dict[str, float] | None) -> None:
        nonlocal steps
        steps += n
        bar.update(n)
        if times is not None and seconds is not None:
            times.merge(seconds)
        if on_unit is not None:
            on_unit(unit, n)

    try:
        if workers == 1 or len(jobs) <= 1:
            for job in jobs:
                done(*_work(job))
        else:
            # Spawned workers start clean: no pybullet client or h5py handle is inherited.
            with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
                futures = [pool.submit(_work, job) for job in jobs]
                for fut in as_completed(futures):
                    done(*fut.result())
    finally:
        bar.close()
    seconds = time.perf_counter() - start
    written = sum(os.path.getsize(house_path(root, u.split, u.index)) for u in todo)
    return {
        "out": str(root),
        "units": len(todo),
        "skipped": len(units) - len(todo),
        "steps": steps,
        "seconds": round(seconds, 3),
        "steps_per_s": round(steps / seconds, 1) if seconds > 0 else 0.0,
        "bytes": written,
        "bytes_per_step": round(written / steps, 1) if steps else 0.0,
        "workers": workers,
        "shard": f"{shard[0]}/{shard[1]}",
    }
