"""Each shared Radish log converted into a ROS 1 bag and a ROS 2 bag, localized by
``pfnets localize --bag`` as by ``--log`` (the same map, filter and seed): the figures
side by side, and the largest difference of the estimates.

    python scripts/bag_parity.py [--out results/radish/bag-parity] [--model likelihood-field]

Writes ``OUT/parity.json`` and ``OUT/parity.md``. The bags hold the ranges as float32
(``sensor_msgs/LaserScan``: 2e-6 m off the log's on ACES) and the beam angles as a
float32 start and increment (2e-7 rad off); the likelihoods differ in their last bits,
a resampling draw can pick another particle, and from there the run follows other
draws of the same filter. So the figures are compared beside the same log at another
seed, the spread of the draws alone.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from pfnets.atomic import atomic_write_text
from pfnets.cli import main as pfnets
from pfnets.io.rosbag import carmen_to_bag

ROOT = Path(__file__).resolve().parents[1]
LOGS = ("aces", "csail", "freiburg-079")


def _estimates(csv: Path) -> np.ndarray:
    header = csv.read_text().splitlines()[0].split(",")
    rows = np.loadtxt(csv, delimiter=",", skiprows=1)
    return rows[:, [header.index(k) for k in ("x", "y", "theta")]]


def _run(grid: str, source: list[str], out: Path, model: str, seed: int) -> tuple[dict, np.ndarray]:
    """One ``pfnets localize`` on the map ``grid`` of ``source`` (its flags); its JSON
    summary and estimates (N, 3)."""
    import contextlib
    import io

    text = io.StringIO()
    argv = ["localize", "--map", grid, *source, "--model", model, "--seed", str(seed),
            "--out", str(out), "--json", "--quiet"]  # fmt: skip
    with contextlib.redirect_stdout(text):
        status = pfnets(argv)
    if status:
        raise SystemExit(f"pfnets {' '.join(argv)} failed ({status})")
    return json.loads(text.getvalue().splitlines()[-1]), _estimates(out / "localize.csv")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="results/radish/bag-parity")
    parser.add_argument("--model", default="likelihood-field")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for name in LOGS:
            log = ROOT / "examples" / "radish" / f"{name}-corrected.log.gz"
            grid = str(ROOT / "examples" / "radish" / f"{name}.yaml")
            sources = {
                "CARMEN": ["--log", str(log)],
                "ROS 1 bag": [
                    "--bag",
                    str(carmen_to_bag(log, work / f"{name}.bag")),
                    "--truth-topic",
                    "/ground_truth",
                ],  # fmt: skip
                "ROS 2 bag": [
                    "--bag",
                    str(carmen_to_bag(log, work / f"{name}-2", ros2=True)),
                    "--truth-topic",
                    "/ground_truth",
                ],  # fmt: skip
            }
            # The same log at the next seed: how far two runs differ by their draws alone.
            sources[f"CARMEN, seed {args.seed + 1}"] = sources["CARMEN"]
            base = None
            for kind, source in sources.items():
                seed = args.seed + 1 if "seed" in kind else args.seed
                summary, est = _run(grid, source, work / f"{name}-{kind[:5]}", args.model,
                                    seed)  # fmt: skip
                base = est if base is None else base
                d = est - base
                d[:, 2] = np.abs(np.remainder(d[:, 2] + np.pi, 2 * np.pi) - np.pi)
                rows.append({"log": name, "source": kind, "model": args.model,
                             "seed": seed, "scans": len(est),
                             "mean_error_m": summary["mean_error_m"],
                             "p95_error_m": summary["p95_error_m"],
                             "converged_at_scan": summary["converged_at_scan"],
                             "max_position_difference_m": float(np.hypot(d[:, 0], d[:, 1]).max()),
                             "max_heading_difference_rad": float(d[:, 2].max())})  # fmt: skip
                print(json.dumps(rows[-1]), file=sys.stderr)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    record = {"rows": rows, "command": " ".join(sys.argv)}
    atomic_write_text(out / "parity.json", json.dumps(record, indent=1) + "\n")
    lines = [
        "| log | source | scans | mean error (m) | p95 error (m) | converged at scan | "
        "max position difference to CARMEN (m) | max heading difference (rad) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['log']} | {r['source']} | {r['scans']} | {r['mean_error_m']:.4f} | "
        f"{r['p95_error_m']:.4f} | {r['converged_at_scan']} | "
        f"{r['max_position_difference_m']:.2e} | {r['max_heading_difference_rad']:.2e} |"
        for r in rows
    ]
    atomic_write_text(out / "parity.md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
