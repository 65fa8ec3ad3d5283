"""The Örebro University log (`examples/radish/orebro-corrected.log.gz`, whose odometry is
still between scans) tracked on its map from the even scans, scored on the odd ones:
the log's odometry against laser odometry (``--odometry scans``), each with the
settings of the table in ``docs/realworld.md`` (tracking, seed 0).

    python scripts/orebro_odometry.py [--out results/radish/orebro]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from pfnets.atomic import atomic_write_text
from pfnets.io import read_carmen, read_ros_map
from pfnets.robot.log_localization import LocalizeConfig, localize_log

ROOT = Path(__file__).resolve().parents[1]
RUNS = {
    "the log's (still), defaults": {},
    "`--odometry scans`, defaults": {"odometry": "scans"},
    "`--odometry scans`, 20 % of the particles jumping 0.3 m / 0.1 rad": {
        "odometry": "scans", "motion_outliers": 0.2, "outlier_std": (0.3, 0.3, 0.1)},
    "`--odometry scans`, alphas 0.3, 0.1, 0.3, 0.1, K = 5,000": {
        "odometry": "scans", "alphas": (0.3, 0.1, 0.3, 0.1), "particles": 5000},
}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="results/radish/orebro", type=Path)
    args = parser.parse_args()
    log = read_carmen(ROOT / "examples" / "radish" / "orebro-corrected.log.gz")
    grid = read_ros_map(ROOT / "examples" / "radish" / "orebro.yaml")
    rows = []
    for name, settings in RUNS.items():
        m = localize_log(log, grid, LocalizeConfig(**settings), progress=False).metrics
        rows.append({"run": name, "settings": settings, **{k: m[k] for k in (
            "mean_error_m", "p95_error_m", "converged_at_scan", "relocalized_at_scans",
            "warnings")}})  # fmt: skip
        print(json.dumps(rows[-1]), flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out / "summary.json", json.dumps(rows, indent=2) + "\n")
    lines = [
        "# Örebro: the log's odometry against laser odometry",
        "",
        "Made by `python scripts/orebro_odometry.py`.",
        "",
        "| odometry, settings | mean / p95 error (m) | converged at | relocalized | warnings |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['run']} | {r['mean_error_m']:.2f} / {r['p95_error_m']:.2f} | "
            f"{r['converged_at_scan'] if r['converged_at_scan'] is not None else 'never'} | "
            f"{len(r['relocalized_at_scans'])} times | {len(r['warnings'])} |"
        )
    atomic_write_text(args.out / "README.md", "\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
