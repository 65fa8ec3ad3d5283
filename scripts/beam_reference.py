"""The paper's reference on a dataset: the tuned beam-model PF on LIDAR-W and LIDAR, with
Odometry-NF on the same trajectories, one-room and tracking, beside the paper's figures.

    python scripts/beam_reference.py data/small --split valid --out results/classical/gen5
    python scripts/beam_reference.py data/small --split test --out results/classical/gen5
    python scripts/beam_reference.py data/small --split test --sensors lidar --out ...

``--sensors`` runs only the named LIDARs and keeps the other sensors' rows already in
``OUT/SPLIT.json`` (so each LIDAR's test split is read once even when the runs are apart).

``sigma_hit`` per LIDAR is the value tuned on validation houses
(``results/classical/gen5-calibration``: 0.8 m on LIDAR-W, 0.2 m on LIDAR). Every
trajectory of the split, the paper's protocol (one-room K = 1,000, 100 steps, belief
over the room's room-id mask; tracking K = 300, 24 steps). Writes
``OUT/SPLIT.json`` and ``OUT/SPLIT.md`` and each run's report under
``OUT/SPLIT-<sensor>-<task>/``. Read the test split once, after the generator is frozen.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from pfnets.atomic import atomic_write_text
from pfnets.evaluate import evaluate, task_config
from pfnets.localization import open_model

#: The paper's (House3D) one-room success (%) and tracking RMSE (cm) per sensor.
PAPER = {"lidar_w": (86.2, 31.3), "lidar": (25.1, 81.3)}
PAPER_ODOMETRY = (1.1, 109.4)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("data", type=Path)
    p.add_argument("--split", default="valid")
    p.add_argument("--sigma-lidar-w", type=float, default=0.8)
    p.add_argument("--sigma-lidar", type=float, default=0.2)
    p.add_argument("--sensors", default="lidar_w,lidar",
                   help="comma-separated: which of lidar_w, lidar to run")  # fmt: skip
    p.add_argument("--out", type=Path, required=True)
    a = p.parse_args(argv)
    sigmas = {"lidar_w": a.sigma_lidar_w, "lidar": a.sigma_lidar}
    wanted = [s.strip() for s in a.sensors.split(",") if s.strip()]
    bad = [s for s in wanted if s not in sigmas]
    if bad or not wanted:
        p.error(f"--sensors: expected a comma-separated subset of lidar_w,lidar, got {a.sensors!r}")
    # Rows of sensors not run now stay as an earlier run left them.
    old = a.out / f"{a.split}.json"
    rows = [r for r in (json.loads(old.read_text()) if old.exists() else [])
            if r["sensor"] not in wanted]  # fmt: skip
    for sensor in wanted:
        sigma = sigmas[sensor]
        for task in ("one-room", "tracking"):
            tick = time.perf_counter()
            model = open_model("beam", sensor=sensor, sigma_hit=sigma)
            m = evaluate(model, a.data, task_config(task, split=a.split),
                         out=a.out / f"{a.split}-{sensor}-{task}", progress=False)  # fmt: skip
            rows.append({
                "sensor": sensor, "task": task, "sigma_hit": sigma,
                "trajectories": m["trajectories"], "success_percent": 100 * m["success_rate"],
                "rmse_cm": round(m["rmse_cm"], 1),
                "odometry_nf_success_percent": 100 * m["odometry_nf"]["success_rate"],
                "odometry_nf_rmse_cm": round(m["odometry_nf"]["rmse_cm"], 1),
                "seconds": round(time.perf_counter() - tick, 1),
            })  # fmt: skip
            print(json.dumps(rows[-1]), flush=True)
    a.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(a.out / f"{a.split}.json", json.dumps(rows, indent=1) + "\n")
    lines = [
        f"# The tuned beam PF on `{a.data}` ({a.split} split), beside the paper",
        "",
        f"`python scripts/beam_reference.py {a.data} --split {a.split} --out {a.out}`",
        "",
        "| sensor | sigma_hit (m) | task | trajectories | success (%) | RMSE (cm) | "
        "Odometry-NF success (%) / RMSE (cm) | paper: beam PF | paper: Odometry-NF |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        paper = PAPER[r["sensor"]]
        ours_paper = f"{paper[0]} %" if r["task"] == "one-room" else f"{paper[1]} cm"
        odo = (f"{PAPER_ODOMETRY[0]} %" if r["task"] == "one-room"
               else f"{PAPER_ODOMETRY[1]} cm")  # fmt: skip
        lines.append(
            f"| {r['sensor']} | {r['sigma_hit']} | {r['task']} | {r['trajectories']} | "
            f"{r['success_percent']:.1f} | {r['rmse_cm']} | "
            f"{r['odometry_nf_success_percent']:.1f} / {r['odometry_nf_rmse_cm']} | "
            f"{ours_paper} | {odo} |"
        )
    atomic_write_text(a.out / f"{a.split}.md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
