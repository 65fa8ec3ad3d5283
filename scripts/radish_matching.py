"""Scan-to-map matching on the four shared Radish logs (``--scan-match``, the matched
proposal, and ``--global-start search``): tracking and global localization (five seeds)
with and without them, the likelihood field, maps from the even scans, errors on the
odd ones. Örebro runs on laser odometry (``--odometry scans``: its log's odometry is
still), the others on their own.

    python scripts/radish_matching.py [--out results/radish/matching] [--seeds 5]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from pfnets.atomic import atomic_write_text
from pfnets.io import read_carmen, read_ros_map
from pfnets.robot.log_localization import LocalizeConfig, localize_log

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
from radish_report import find_logs  # noqa: E402

#: (row, init, settings) of each run; global rows run once per seed.
RUNS = [
    ("tracking", "tracking", {}),
    ("tracking, --scan-match 0.1", "tracking", {"scan_match": 0.1}),
    ("global, uniform start", "global", {"global_start": "uniform"}),
    ("global, --global-start search", "global", {"global_start": "search"}),
    ("global, search start, --scan-match 0.1", "global",
     {"global_start": "search", "scan_match": 0.1}),
]  # fmt: skip
KEYS = ("mean_error_m", "p95_error_m", "converged_at_scan", "ms_per_scan")


def _cell(rows: list[dict]) -> str:
    """mean error (m) / converged at, over the rows (one per seed)."""
    mean = sum(r["mean_error_m"] for r in rows) / len(rows)
    conv = [
        "never" if r["converged_at_scan"] is None else str(r["converged_at_scan"]) for r in rows
    ]
    return f"{mean:.3f} m; converged at {', '.join(conv)}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="results/radish/matching", type=Path)
    parser.add_argument("--seeds", default=5, type=int)
    args = parser.parse_args()
    rows: list[dict] = []
    logs = find_logs([ROOT / "examples" / "radish"])
    for name, path in logs.items():
        log, grid = read_carmen(path), read_ros_map(path.parent / f"{name}.yaml")
        odometry = "scans" if name == "orebro" else "log"
        for row, init, settings in RUNS:
            for seed in range(args.seeds if init == "global" else 1):
                config = LocalizeConfig(init=init, seed=seed, odometry=odometry, **settings)
                m = localize_log(log, grid, config, progress=False).metrics
                rows.append({"log": name, "run": row, "seed": seed, "odometry": odometry,
                             **settings, **{k: m[k] for k in KEYS}})  # fmt: skip
                print(json.dumps(rows[-1]), flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out / "summary.json", json.dumps(rows, indent=1) + "\n")
    names = list(logs)
    lines = [
        "# Scan-to-map matching on the Radish logs",
        "",
        "Made by `python scripts/radish_matching.py`. The likelihood field (K = 2,000",
        "tracking, 100,000 global), mean error on the odd scans (global: from convergence",
        "on) and the scan from which the error stays under 0.5 m; global: seeds "
        f"0-{args.seeds - 1}.",
        "Örebro on laser odometry (`--odometry scans`), the others on their own.",
        "",
        "| run | " + " | ".join(names) + " |",
        "|---|" + "---|" * len(names),
    ]
    for row, _, _ in RUNS:
        cells = [_cell([r for r in rows if r["log"] == n and r["run"] == row]) for n in names]
        lines.append(f"| {row} | " + " | ".join(cells) + " |")
    ms = {n: [r["ms_per_scan"] for r in rows if r["log"] == n and "scan-match" in r["run"]]
          for n in names}  # fmt: skip
    lines += ["", "ms per scan with --scan-match (as run, the cores shared): " + ", ".join(
        f"{n} {min(v):.0f}-{max(v):.0f}" for n, v in ms.items())]  # fmt: skip
    atomic_write_text(args.out / "README.md", "\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
