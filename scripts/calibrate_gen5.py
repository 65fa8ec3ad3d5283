"""One calibration round of the house generator on validation houses: how hard are the houses
for the paper's own reference, the beam-model particle filter?

The paper's figures (House3D): the tuned beam PF one-room 86.2 % on LIDAR-W and 25.1 % on
LIDAR; tracking RMSE 31.3 cm (LIDAR-W) and 81.3 cm (LIDAR); Odometry-NF one-room 1.1 %.
A round generates (once) the ``valid`` split of a preset with the round's generator
settings and only the two LIDARs (the camera renders, but nothing is stored of it),
trajectories of 100 steps, then

1. re-tunes the beam model's ``sigma_hit`` on each LIDAR, one-room (K = 1,000, the
   task's defaults, the rooms' room-id mask as the initial belief);
2. reads, with the tuned ``sigma_hit``, one-room success (and Odometry-NF's) and the
   tracking RMSE on both LIDARs.

Never reads the test split. Writes ``OUT/ROUND.json`` and rewrites ``OUT/rounds.md``
(every round in ``OUT``, in order), atomically::

    python scripts/calibrate_gen5.py --round r1 --furniture-density 1.0 \
        --houses 20 --trajectories 100 --out results/classical/gen5-calibration
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from pfnets.atomic import atomic_write_text
from pfnets.data.config import SplitConfig, preset
from pfnets.data.generate import generate_dataset
from pfnets.data.stats import dataset_stats
from pfnets.evaluate import evaluate, task_config
from pfnets.localization import open_model
from pfnets.world.floorplan import FloorPlanConfig
from pfnets.world.motion import MotionConfig

SIGMAS = (0.2, 0.4, 0.8, 1.2, 2.0)
PAPER = {"lidar_w": (86.2, 31.3), "lidar": (25.1, 81.3)}


def round_config(a: argparse.Namespace) -> Any:
    """The preset with the round's generator settings: a LIDAR-only valid split."""
    base = preset(a.preset)
    return replace(
        base,
        sensors=("lidar", "lidar_w"),
        train=SplitConfig(0, 0, 1),
        valid=SplitConfig(a.houses, a.trajectories, 100),
        test=SplitConfig(0, 0, 1),
        furniture=replace(base.furniture, density=a.furniture_density),
        fit_out=replace(base.fit_out, density=a.fit_out_density),
        floorplan=replace(
            base.floorplan,
            max_room_area=a.max_room_area,
            **overrides(FloorPlanConfig, a.floorplan, "--floorplan"),
        ),
        motion=replace(base.motion, **overrides(MotionConfig, a.motion, "--motion")),
    )


def overrides(cls: type, items: list[str], flag: str) -> dict[str, Any]:
    """``["aim=false", "clearance=0.25"]`` as fields of the dataclass ``cls``, each of its
    default's type (bool, int or float)."""
    defaults = cls()
    names = [f.name for f in dataclasses.fields(cls)]
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or key not in names:
            raise SystemExit(f"{flag} {item!r}: expected KEY=VALUE with KEY one of "
                             f"{', '.join(names)}")  # fmt: skip
        kind = type(getattr(defaults, key))
        if kind is bool:
            if value.lower() not in ("true", "false"):
                raise SystemExit(f"{flag} {item!r}: expected true or false")
            out[key] = value.lower() == "true"
            continue
        if kind not in (int, float):
            raise SystemExit(f"{flag} {item!r}: {key} is not a number or a flag")
        try:
            out[key] = kind(value)
        except ValueError:
            raise SystemExit(f"{flag} {item!r}: expected a {kind.__name__}") from None
    return out


def measure(data: Path, sensor: str) -> dict[str, Any]:
    """The beam model on ``sensor``: sigma_hit tuned one-room, then its figures."""
    one_room = task_config("one-room", split="valid")
    tuning = []
    for sigma in SIGMAS:
        tick = time.perf_counter()
        m = evaluate(open_model("beam", sensor=sensor, sigma_hit=sigma), data, one_room,
                     progress=False)  # fmt: skip
        tuning.append({"sigma_hit": sigma, "success": m["success_rate"],
                       "rmse_cm": round(m["rmse_cm"], 1),
                       "odometry_nf_success": m["odometry_nf"]["success_rate"],
                       "seconds": round(time.perf_counter() - tick, 1)})  # fmt: skip
        print(sensor, tuning[-1], flush=True)
    best = max(tuning, key=lambda r: (r["success"], -r["rmse_cm"]))
    model = open_model("beam", sensor=sensor, sigma_hit=best["sigma_hit"])
    track = evaluate(model, data, task_config("tracking", split="valid"), progress=False)
    return {"tuning": tuning, "best": best, "tracking_rmse_cm": round(track["rmse_cm"], 1),
            "odometry_nf_tracking_rmse_cm": round(track["odometry_nf"]["rmse_cm"], 1),
            "trajectories": track["trajectories"]}  # fmt: skip


def settings(r: dict[str, Any]) -> str:
    """A round's walk and floor-plan overrides as ``key=value`` (``-``: gen5's)."""
    items = {**r.get("motion", {}), **r.get("floorplan", {})}
    return ", ".join(f"{k}={v}" for k, v in items.items()) or "-"


def markdown(rounds: list[dict[str, Any]]) -> str:
    """The table of every round."""
    lines = [
        "# gen5 calibration rounds (valid split, 100-step trajectories; beam PF re-tuned "
        "per round)",
        "",
        "Each row: `python scripts/calibrate_gen5.py --round R ...` with the settings shown. "
        "One-room K = 1,000, belief over the room's room-id mask; tracking the task's "
        "defaults. Paper (House3D): LIDAR-W 86.2 % / 31.3 cm, LIDAR 25.1 % / 81.3 cm, "
        "Odometry-NF 1.1 %.",
        "",
        "| round | furniture density | fit-out density | max room (m^2) | walk, floor plan | "
        "mean room (m^2) | "
        "houses / trajectories | objects per "
        "room | open at 1.2 m | LIDAR beams on unmapped objects | LIDAR-W one-room (%) "
        "[sigma_hit] | LIDAR one-room (%) [sigma_hit] | tracking RMSE LIDAR-W / LIDAR (cm) "
        "| Odometry-NF one-room (%) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rounds:
        w, lidar = r["lidar_w"], r["lidar"]
        s = r["stats"]
        lines.append(
            f"| {r['round']} | {r['furniture_density']} | {r['fit_out_density']} | "
            f"{r.get('max_room_area', 90.0)} | {settings(r)} | "
            f"{r.get('mean_room_area_m2', '-')} | "
            f"{r['houses']} / {w['trajectories']} | {s['objects_per_room']} | "
            f"{s['open_share_1.2m']} | {s['unmapped_beam_share']} | "
            f"{100 * w['best']['success']:.1f} [{w['best']['sigma_hit']}] | "
            f"{100 * lidar['best']['success']:.1f} [{lidar['best']['sigma_hit']}] | "
            f"{w['tracking_rmse_cm']} / {lidar['tracking_rmse_cm']} | "
            f"{100 * w['best']['odometry_nf_success']:.1f} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--round", required=True)
    p.add_argument("--preset", default="small")
    p.add_argument("--houses", type=int, default=20)
    p.add_argument("--trajectories", type=int, default=100)
    p.add_argument("--furniture-density", type=float, default=1.0)
    p.add_argument("--fit-out-density", type=float, default=1.0)
    p.add_argument("--max-room-area", type=float, default=90.0)
    p.add_argument(
        "--motion",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a MotionConfig field for the round's walk (repeatable)",
    )
    p.add_argument(
        "--floorplan",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a FloorPlanConfig field for the round's houses (repeatable)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--data", type=Path, default=Path("runs/calibration"))
    p.add_argument("--out", type=Path, required=True)
    a = p.parse_args(argv)
    data = a.data / a.round
    generate_dataset(data, round_config(a), seed=a.seed, workers=a.workers, progress=True)
    stats = dataset_stats(data)
    row = {"round": a.round, "preset": a.preset, "houses": a.houses,
           "furniture_density": a.furniture_density, "fit_out_density": a.fit_out_density,
           "max_room_area": a.max_room_area,
           "motion": overrides(MotionConfig, a.motion, "--motion"),
           "floorplan": overrides(FloorPlanConfig, a.floorplan, "--floorplan"),
           "mean_room_area_m2": stats["mean_room_area_m2"],
           "stats": {k: stats[k] for k in ("objects_per_room", "furniture_per_room",
                                           "open_share_0.3m", "open_share_1.2m",
                                           "unmapped_beam_share")}}  # fmt: skip
    for sensor in ("lidar_w", "lidar"):
        row[sensor] = measure(data, sensor)
    a.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(a.out / f"{a.round}.json", json.dumps(row, indent=1) + "\n")
    rounds = [json.loads(f.read_text()) for f in sorted(a.out.glob("*.json"))]
    atomic_write_text(a.out / "rounds.md", markdown(rounds))
    print(markdown(rounds))
    return 0


if __name__ == "__main__":
    sys.exit(main())
