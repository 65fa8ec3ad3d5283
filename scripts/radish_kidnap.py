"""Kidnaps on the shared Radish logs: the likelihood field and the learned filter
(``staged-lidar-w``, K = 1,000, three views) each run over every log once as it is and
once with the belief moved 5 m at one scan (``localize_log(kidnap=)``), tracking from the
first scan's pose, seed 0, ``pfnets localize``'s defaults otherwise.

Reported: the scans relocalization fired at (it must fire on no run without a kidnap),
and after a kidnap the number of scans until the estimate is back within 0.5 m of the
corrected pose for 10 scans in a row.

    python scripts/radish_kidnap.py [--out results/radish/kidnap] [--models NAME,...]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from pfnets.atomic import atomic_write_text
from pfnets.io import read_carmen, read_ros_map
from pfnets.robot.log_localization import LocalizeConfig, localize_log

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples" / "radish"
KIDNAP_AT = {"aces": 200, "csail": 200, "freiburg-079": 1500}
OFFSET = (5.0, 0.0, 0.0)
BACK_RADIUS, BACK_SCANS = 0.5, 10


def found_again(error: np.ndarray, at: int) -> int | None:
    """Scans after ``at`` until the error (N,) stays under BACK_RADIUS for BACK_SCANS."""
    inside = error < BACK_RADIUS
    for t in range(at, len(error) - BACK_SCANS + 1):
        if inside[t : t + BACK_SCANS].all():
            return t - at
    return None


def run(name: str, model: str) -> list[dict]:
    log = read_carmen(EXAMPLES / f"{name}-corrected.log.gz")
    grid = read_ros_map(EXAMPLES / f"{name}.yaml")
    particles = 1000 if model != "likelihood-field" else None
    config = LocalizeConfig(model=model, particles=particles)
    rows = []
    for kidnap in (None, (KIDNAP_AT[name], OFFSET)):
        r = localize_log(log, grid, config, progress=False, kidnap=kidnap)
        assert r.truth is not None
        error = np.hypot(*(r.estimates[:, :2] - r.truth[:, :2]).T)
        m = r.metrics
        rows.append({
            "log": name, "model": model, "kidnap_at_scan": None if kidnap is None else kidnap[0],
            "relocalized_at_scans": m["relocalized_at_scans"],
            "handed_back_at_scans": m.get("handed_back_at_scans", []),
            "found_again_after_scans": None if kidnap is None else found_again(error, kidnap[0]),
            "mean_error_m": m["mean_error_m"], "ms_per_scan": m["ms_per_scan"],
        })  # fmt: skip
        print(json.dumps(rows[-1]), flush=True)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="results/radish/kidnap", type=Path)
    parser.add_argument("--models", default="likelihood-field,staged-lidar-w")
    args = parser.parse_args()
    rows = [r for model in args.models.split(",") for name in KIDNAP_AT for r in run(name, model)]
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out / "summary.json", json.dumps(rows, indent=2) + "\n")
    lines = [
        "# Kidnaps on the shared logs (`python scripts/radish_kidnap.py`)",
        "",
        "The belief moved 5 m at the scan shown; tracking from the first scan's pose, seed 0.",
        "",
        "| log | model | kidnap at scan | relocalized at scans | learned model back at "
        "scans | back within 0.5 m (10 scans in a row) after | mean error (m) |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        back = r["found_again_after_scans"]
        lines.append(
            f"| {r['log']} | {r['model']} | {r['kidnap_at_scan'] or '- (none)'} | "
            f"{r['relocalized_at_scans'] or '-'} | {r['handed_back_at_scans'] or '-'} | "
            f"{'-' if r['kidnap_at_scan'] is None else back if back is not None else 'never'}"
            f" | {r['mean_error_m']:.3f} |"
        )
    atomic_write_text(args.out / "README.md", "\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
