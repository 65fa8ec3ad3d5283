"""The room tasks' belief support, measured: the tuned beam PF's one-room success with the
initial positions over the robot's free space (pfnets' gen4 protocol) and over the
rooms' room-id mask, furniture included (the authors'), on validation houses.

Generates (once) a LIDAR-only validation split of a preset (no rendering: seconds),
100-step trajectories, then evaluates the beam model on LIDAR-W and LIDAR with each
support at the task's defaults (K = 1,000). Writes ``support.json`` and ``support.md``:

    python scripts/belief_support.py --houses 20 --trajectories 100 \
        --out results/gen5/belief-support
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

from pfnets.atomic import atomic_write_text
from pfnets.data.config import SplitConfig, preset
from pfnets.data.generate import generate_dataset
from pfnets.evaluate import evaluate, task_config
from pfnets.localization import open_model


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="small")
    p.add_argument("--houses", type=int, default=20)
    p.add_argument("--trajectories", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--data", type=Path, default=Path("runs/belief-support-data"))
    p.add_argument("--out", type=Path, required=True)
    a = p.parse_args(argv)
    if not (a.data / "valid").exists():
        config = replace(
            preset(a.preset), sensors=("lidar", "lidar_w"), train=SplitConfig(0, 0, 1),
            valid=SplitConfig(a.houses, a.trajectories, 100), test=SplitConfig(0, 0, 1),
        )  # fmt: skip
        generate_dataset(a.data, config, seed=a.seed, workers=1, progress=True)
    rows = []
    for sensor in ("lidar_w", "lidar"):
        for support in ("free", "rooms"):
            task = task_config("one-room", split="valid", belief_support=support)
            m = evaluate(open_model("beam", sensor=sensor), a.data, task, progress=False)
            rows.append({
                "sensor": sensor, "support": support, "success": m["success_rate"],
                "rmse_cm": round(m["rmse_cm"], 1), "trajectories": m["trajectories"],
                "odometry_nf_success": m["odometry_nf"]["success_rate"],
            })  # fmt: skip
            print(rows[-1], flush=True)
    a.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(a.out / "support.json", json.dumps(rows, indent=1) + "\n")
    lines = [
        f"# One-room belief support, tuned beam PF ({a.preset}, valid: {a.houses} houses, "
        f"{rows[0]['trajectories']} trajectories of 100 steps, K = 1,000)",
        "",
        f"`python scripts/belief_support.py --houses {a.houses} --trajectories "
        f"{a.trajectories} --out {a.out}`",
        "",
        "| sensor | support | success (%) | RMSE (cm) | Odometry-NF success (%) |",
        "|---|---|---|---|---|",
        *(
            f"| {r['sensor']} | {r['support']} | {100 * r['success']:.1f} | {r['rmse_cm']} | "
            f"{100 * r['odometry_nf_success']:.1f} |"
            for r in rows
        ),
    ]
    atomic_write_text(a.out / "support.md", "\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
