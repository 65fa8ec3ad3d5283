"""Tune the classical particle filters on a validation split by a grid search.

    python scripts/tune_classical.py DATA_DIR [--split valid] [--trajectories 100]
        [--task one-room] [--sensor lidar_w] [--out results/classical]

Every combination of the grid below runs the task (the paper's protocol: K = 1,000,
systematic resampling, sigma_t 4 cm, sigma_r 5 deg) on ``--trajectories``
trajectories evenly spread over the split; the best by success rate (then by
RMSE) is kept per model. Writes ``OUT/tuning.json`` (every row, the winners) and
``OUT/tuning.md`` (the table), atomically.

The grid: model in (beam, likelihood-field) x sigma_hit in (0.1, 0.2, 0.4, 0.8, 1.2) m
with combine amcl, and combine product at sigma_hit 0.4 and 1.2 (it lost at every
sigma_hit on the gen2 houses); the other parameters keep ROS 1's defaults. (The
grid of the gen2 houses, 0.05-0.4 m, stopped where the beam model was best: it is
widened upwards.)
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from pathlib import Path

from pfnets.atomic import atomic_write_text
from pfnets.evaluate import evaluate, task_config
from pfnets.localization import open_model

GRID = {
    "kind": ("beam", "likelihood-field"),
    "sigma_hit": (0.1, 0.2, 0.4, 0.8, 1.2),
    "combine": ("amcl", "product"),
}
#: The textbook product lost to AMCL's combination by 20-45 points at every sigma_hit
#: on the gen2 houses (results/classical/gen2/tuning.md), so it is tried only here.
PRODUCT_SIGMAS = (0.4, 1.2)


def runs() -> list[tuple[str, float, str]]:
    """(kind, sigma_hit, combine) of every run of the grid, in order."""
    return [
        (kind, sigma, combine)
        for kind, sigma, combine in itertools.product(*GRID.values())
        if combine == "amcl" or sigma in PRODUCT_SIGMAS
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", type=Path)
    parser.add_argument("--split", default="valid")
    parser.add_argument("--trajectories", type=int, default=100)
    parser.add_argument("--task", default="one-room")
    parser.add_argument("--sensor", default="lidar_w")
    parser.add_argument("--out", type=Path, default=Path("results/classical"))
    args = parser.parse_args()
    config = task_config(args.task, split=args.split, max_trajectories=args.trajectories)
    rows = []
    for kind, sigma, combine in runs():
        model = open_model(kind, sensor=args.sensor, sigma_hit=sigma, combine=combine)
        tick = time.perf_counter()
        m = evaluate(model, args.data, config, progress=False)
        row = {
            "kind": kind,
            "sigma_hit": sigma,
            "combine": combine,
            "success_rate": m["success_rate"],
            "rmse_cm": round(m["rmse_cm"], 1),
            "seconds": round(time.perf_counter() - tick, 1),
        }
        rows.append(row)
        print(json.dumps(row), flush=True)
    best = {}
    for kind in GRID["kind"]:
        mine = [r for r in rows if r["kind"] == kind]
        best[kind] = max(mine, key=lambda r: (r["success_rate"], -r["rmse_cm"]))
    result = {
        "data": str(args.data),
        "split": args.split,
        "task": args.task,
        "sensor": args.sensor,
        "trajectories": m["trajectories"],
        "steps": m["steps"],
        "particles": config.particles,
        "grid": GRID,
        "product_sigmas": PRODUCT_SIGMAS,
        "rows": rows,
        "best": best,
    }
    lines = [
        f"{args.task}, {args.sensor}, K = {config.particles}, {m['trajectories']} trajectories of "
        f"{m['steps']} steps ({args.split} split of {args.data.name})",
        "",
        "| model | sigma_hit (m) | combine | success (%) | RMSE (cm) | seconds |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        mark = " **(best)**" if r is best[r["kind"]] else ""
        lines.append(
            f"| {r['kind']}{mark} | {r['sigma_hit']} | {r['combine']} | "
            f"{100 * r['success_rate']:.1f} | {r['rmse_cm']} | {r['seconds']} |"
        )
    atomic_write_text(args.out / "tuning.json", json.dumps(result, indent=1) + "\n")
    atomic_write_text(args.out / "tuning.md", "\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
