"""How informative a dataset's houses and frames are: the figures of the house-realism work.

    python scripts/house_report.py DATA_DIR [--split test] [--json OUT]
        [--uniform-std 10] [--near 1.0]

Prints a Markdown table and (with --json) writes the figures:

- building area (m^2): mean; room area (m^2): mean, median, 90th percentile, max
  (every room of the split's houses); built-ins (on the map) per house and the
  share of rooms with one; wall details per house;
- the motion figures of ``pfnets data stats`` (:mod:`pfnets.data.stats`): the
  share of steps that are turns in place (``turn_share``), the shares of frames
  whose median LIDAR-W range is under 0.5 m and 1 m (``near_wall_share_0.5m``,
  ``near_wall_share_1m``), the area a trajectory covers and sees
  (``mean_path_area_m2``, ``mean_seen_area_m2``);
- ``near_wall_share``: the share of frames whose median LIDAR-W range is under
  ``--near`` metres (the robot faces a wall closer than that), and the same for
  the depth image's median (``near_wall_share_depth``);
- ``uniform_rgb_share``: the share of RGB frames that are nearly one flat colour,
  per-frame pixel standard deviation (over all pixels and channels, 0..255) under
  ``--uniform-std``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from pfnets.atomic import atomic_write_text
from pfnets.data.dataset import TrajectoryDataset
from pfnets.data.stats import NEAR_WALL_M, near_key, split_motion_stats


def house_report(data: Path, split: str, uniform_std: float, near: float) -> dict:
    """The figures of the module docstring for ``split`` of ``data``."""
    ds = TrajectoryDataset(data, split, sensors=("rgb", "depth", "lidar_w"), generation=None)
    buildings, rooms, built_ins, fitted, details = [], [], [], [], []
    for h in range(len(ds.files)):
        plan = ds.plan(h)
        buildings.append(plan.building_area)
        rooms.extend(r.rect.area for r in plan.rooms)
        built_ins.append(len(plan.built_ins()))
        fitted.extend(any(w.room == r.id for w in plan.built_ins()) for r in plan.rooms)
        details.append(len(plan.details))
    near_m = tuple(sorted({*NEAR_WALL_M, near}))
    motion = split_motion_stats(ds.files, near_m)
    frames = near_depth = uniform = 0
    for i in tqdm(range(len(ds)), desc="frames", unit="traj"):
        item = ds[i]
        t = item["depth"].shape[0]
        depth = item["depth"].numpy().reshape(t, -1)
        rgb = item["rgb"].numpy().reshape(t, -1).astype(np.float32)
        frames += t
        near_depth += int((np.median(depth, axis=1) < near).sum())
        uniform += int((rgb.std(axis=1) < uniform_std).sum())
    rooms_a = np.array(rooms)
    return {
        "data": str(data),
        "split": split,
        "houses": len(ds.files),
        "frames": frames,
        "mean_building_area_m2": round(float(np.mean(buildings)), 1),
        "rooms": len(rooms),
        "room_area_m2": {
            "mean": round(float(rooms_a.mean()), 1),
            "median": round(float(np.median(rooms_a)), 1),
            "p90": round(float(np.percentile(rooms_a, 90)), 1),
            "max": round(float(rooms_a.max()), 1),
        },
        "built_ins_per_house": round(float(np.mean(built_ins)), 1),
        "rooms_with_built_ins": round(float(np.mean(fitted)), 3),
        "details_per_house": round(float(np.mean(details)), 1),
        "turn_share": motion["turn_share"],
        **{near_key(m): motion[near_key(m)] for m in NEAR_WALL_M},
        "mean_path_area_m2": motion["mean_path_area_m2"],
        "mean_seen_area_m2": motion["mean_seen_area_m2"],
        "near_wall_share": motion[near_key(near)],
        "near_wall_share_depth": round(near_depth / frames, 4),
        "near_m": near,
        "uniform_rgb_share": round(uniform / frames, 4),
        "uniform_std": uniform_std,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", type=Path)
    parser.add_argument("--split", default="test")
    parser.add_argument("--uniform-std", type=float, default=10.0)
    parser.add_argument("--near", type=float, default=1.0)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    r = house_report(args.data, args.split, args.uniform_std, args.near)
    rooms = r["room_area_m2"]
    print("| figure | value |\n|---|---|")
    print(f"| houses / frames | {r['houses']} / {r['frames']} |")
    print(f"| mean building area (m^2) | {r['mean_building_area_m2']} |")
    print(f"| room area mean / median / p90 / max (m^2) | {rooms['mean']} / {rooms['median']} / "
          f"{rooms['p90']} / {rooms['max']} |")  # fmt: skip
    print(f"| built-ins (on the map) per house; rooms with one | {r['built_ins_per_house']}; "
          f"{100 * r['rooms_with_built_ins']:.0f} % |")  # fmt: skip
    print(f"| wall details per house | {r['details_per_house']} |")
    print(f"| steps that are turns in place | {100 * r['turn_share']:.1f} % |")
    # The stated thresholds and --near, each once (--near is 1 m by default, one of them).
    for m in sorted({*NEAR_WALL_M, args.near}):
        share = r[near_key(m)] if m in NEAR_WALL_M else r["near_wall_share"]
        print(f"| frames with median LIDAR-W range < {m:g} m | {100 * share:.1f} % |")
    print(f"| area a trajectory covers / sees (m^2) | {r['mean_path_area_m2']} / "
          f"{r['mean_seen_area_m2']} |")  # fmt: skip
    print(
        f"| frames with median depth < {args.near} m | {100 * r['near_wall_share_depth']:.1f} % |"
    )
    uniform = 100 * r["uniform_rgb_share"]
    print(f"| RGB frames with pixel std < {args.uniform_std:g} | {uniform:.1f} % |")
    if args.json:
        atomic_write_text(args.json, json.dumps(r, indent=1) + "\n")


if __name__ == "__main__":
    main()
