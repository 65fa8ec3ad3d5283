"""How much of what the LIDARs see the map does not show: the planar LIDAR (gen4's) against
the paper's LIDAR made from the depth image (:mod:`pfnets.world.depth_scan`).

On validation houses of a preset (calibration never reads the test split), at poses of
the paper's random walk, it renders the camera's depth frame and compares, beam by beam,
with LIDAR-W (the walls-only scan, what the map shows):

- ``planar``: gen4's ``lidar``, cast at 0.3 m against everything;
- ``depth``: the scan made from the depth frame (the paper's LIDAR);
- ``depth_bare``: the same in the house without its furniture (``plan.without_furniture()``:
  what is left is the transformation's own error and what else the camera sees).

A beam "reads an object the map does not show" when it is more than ``--tol`` metres
short of LIDAR-W. Writes ``stats.json`` and ``stats.md`` into ``--out``:

    python scripts/depth_lidar_stats.py --houses 5 --poses 40 --out results/gen5/depth-lidar
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from pfnets.atomic import atomic_write_text
from pfnets.data.config import preset
from pfnets.data.generate import make_house
from pfnets.world.depth_scan import DepthScanConfig, depth_to_scan
from pfnets.world.house_maps import FreeSpace
from pfnets.world.motion import random_trajectory
from pfnets.world.scene import HouseScene
from pfnets.world.sensors import Sensors

NAMES = {
    "planar": "planar at 0.3 m (gen4's `lidar`)",
    "depth": "from the depth image (the paper's)",
    "depth_bare": "from the depth image, the house without its furniture",
}


def house_rows(config: Any, index: int, poses: int, seed: int, tol: float) -> dict[str, list]:
    """Per pose of valid house ``index``: each scan's share of beams ``tol`` short of
    LIDAR-W and its mean absolute difference from it (metres)."""
    plan = make_house(config, seed, "valid", index)
    walk = random_trajectory(
        FreeSpace.from_plan(plan), poses, np.random.default_rng([seed, index]), config.motion
    )
    s = config.sensor
    layout = DepthScanConfig(s.lidar_beams, s.lidar_fov_deg, max_range=s.lidar_max)
    rows: dict[str, list] = {}
    with (
        HouseScene(plan, eye_height=s.camera_height) as scene,
        HouseScene(plan.without_furniture(), eye_height=s.camera_height) as bare_scene,
    ):
        sensors, bare = Sensors(scene, s), Sensors(bare_scene, s)
        for pose in walk.poses:
            walls = sensors.lidar(pose, walls_only=True)
            scans = {"planar": sensors.lidar(pose)}
            for name, source in (("depth", sensors), ("depth_bare", bare)):
                _, image = source.camera(pose)
                scans[name] = depth_to_scan(image, s.fov_deg, s.camera_height, s.depth_max, layout)
            for name, got in scans.items():
                rows.setdefault(name, []).append(float((walls - got > tol).mean()))
                rows.setdefault(f"{name}_mean_m", []).append(float(np.abs(walls - got).mean()))
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="small")
    p.add_argument("--houses", type=int, default=5)
    p.add_argument("--poses", type=int, default=40)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tol", type=float, default=0.2)
    p.add_argument("--out", type=Path, required=True)
    a = p.parse_args(argv)
    config = preset(a.preset)
    total: dict[str, list] = {}
    for i in tqdm(range(a.houses), desc="valid houses"):
        for key, values in house_rows(config, i, a.poses, a.seed, a.tol).items():
            total.setdefault(key, []).extend(values)
    share = {k: float(np.mean(total[k])) for k in NAMES}
    mean = {k: float(np.mean(total[f"{k}_mean_m"])) for k in NAMES}
    summary = {
        "preset": a.preset, "split": "valid", "houses": a.houses, "poses_per_house": a.poses,
        "seed": a.seed, "tol_m": a.tol, "share_of_beams_short_of_lidar_w": share,
        "mean_abs_difference_from_lidar_w_m": mean,
    }  # fmt: skip
    a.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(a.out / "stats.json", json.dumps(summary, indent=1) + "\n")
    table = (
        f"# What the LIDARs see that the map does not show ({a.preset}, valid, "
        f"{a.houses} houses x {a.poses} poses)\n\n"
        f"`python scripts/depth_lidar_stats.py --houses {a.houses} --poses {a.poses} "
        f"--out {a.out}`\n\n"
        f"| LIDAR | beams > {a.tol} m short of LIDAR-W | mean abs difference (m) |\n"
        "|---|---|---|\n"
        + "".join(f"| {NAMES[k]} | {100 * share[k]:.1f} % | {mean[k]:.3f} |\n" for k in NAMES)
    )
    atomic_write_text(a.out / "stats.md", table)
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
