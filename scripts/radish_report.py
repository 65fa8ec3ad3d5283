"""Localize on every real laser log the repository ships (``examples/radish``) and in any
folder given, and write the report: ``results/radish/`` (one JSON + PNG per run,
``summary.json``, ``README.md``).

A log is a ``NAME-corrected.log.gz`` (or ``.log``) file; its map is ``NAME.yaml`` beside
it, or, where there is none, built from its even scans into ``OUT/maps/NAME.yaml`` (as
``pfnets map build``; the shipped ``examples/radish/*.yaml`` are such maps). Each
classical filter (likelihood field, beam model) runs from the raw odometry and the
scans, scored against the log's corrected poses on the odd scans:

- tracking: K = 2,000 from a Gaussian around the first scan's pose (seed 0);
- global: uniform over the map's free space, K = 100,000 (the default) and 20,000,
  thinned to 2,000 once the belief has gathered; seeds 0-4 (the likelihood field) and
  0-2 (the beam model): at 20,000 whether it converges depends on the draw in the
  ACES building, whose four blocks look alike.

    python scripts/radish_report.py [FOLDER ...] [--out results/radish] [--quick]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from pfnets.atomic import atomic_write_text
from pfnets.io import OccupancyMap, read_carmen, read_ros_map, write_ros_map
from pfnets.robot.log_localization import LocalizeConfig, localize_log, write_outputs
from pfnets.robot.log_mapping import MappingConfig, build_map

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "radish"
NAMES = {
    "aces": "ACES building (UT Austin)",
    "csail": "MIT CSAIL building",
    "freiburg-079": "Freiburg building 079",
}


def find_logs(folders: list[Path]) -> dict[str, Path]:
    """{name: log file} of every ``*-corrected.log[.gz]`` in ``folders`` (the first of a
    name wins)."""
    logs: dict[str, Path] = {}
    for folder in folders:
        if not folder.is_dir():
            raise SystemExit(f"{folder}: not a folder of logs")
        for path in sorted(folder.glob("*-corrected.log*")):
            logs.setdefault(path.name.split("-corrected.log")[0], path)
    return logs


def map_of(name: str, log_path: Path, out: Path) -> OccupancyMap:
    """The map beside the log, or one built from its even scans into ``out/maps``."""
    beside = log_path.parent / f"{name}.yaml"
    if beside.exists():
        return read_ros_map(beside)
    built = build_map(read_carmen(log_path), MappingConfig())
    write_ros_map(built, out / "maps" / f"{name}.yaml", image_format="png")
    return built


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="*", type=Path, help="more folders of logs")
    parser.add_argument("--out", default="results/radish")
    parser.add_argument("--quick", action="store_true", help="tracking runs only")
    args = parser.parse_args()
    out = Path(args.out)
    runs = [("likelihood-field", "tracking", 0, None), ("beam", "tracking", 0, None)]
    if not args.quick:
        for k in (100000, 20000):
            runs += [("likelihood-field", "global", s, k) for s in range(5)]
            runs += [("beam", "global", s, k) for s in range(3)]
    summary: list[dict] = []
    logs = find_logs([EXAMPLES, *args.folders])
    for name, path in logs.items():
        log = read_carmen(path)
        grid = map_of(name, path, out)
        for model, init, seed, k in runs:
            config = LocalizeConfig(model=model, init=init, seed=seed, particles=k)
            result = localize_log(log, grid, config)
            m = result.metrics
            stem = f"{name}-{model}-{init}-{m['particles']}-seed{seed}"
            if seed == 0 and k != 20000:  # a trajectory and plot per setting; all metrics
                write_outputs(result, grid, out, stem)
            else:
                atomic_write_text(out / f"{stem}.json", json.dumps(m, indent=2) + "\n")
            row = {"log": name, "model": model, "init": init, "seed": seed}
            row["particles"] = m["particles"]
            row |= {key: m.get(key) for key in (
                "mean_error_m", "p95_error_m", "converged_at_scan", "first_under_radius_at_scan",
                "share_under_radius_after", "ms_per_scan", "scans", "odometry_mean_error_m",
            )}  # fmt: skip
            check = m["odometry_check"]
            row |= {"odometry_drift_percent": check.get("drift_percent"),
                    "odometry_implausible": check["implausible_count"],
                    "relocalized": m["relocalized_at_scans"]}  # fmt: skip
            summary.append(row)
            print(json.dumps(row), flush=True)
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=1) + "\n")
    lines = [
        "# Classical MCL on the Radish laser logs",
        "",
        "Maps from the even scans (`pfnets map build`), errors on the odd scans against the",
        "logs' corrected poses; raw odometry; 60 of the scans' beams; `pfnets localize`'s",
        "defaults (particles kept within 0.3 m of the map's free space, 5 % of them per scan",
        "allowing for gross odometry errors; the likelihood field localizes afresh when",
        "lost, `relocalized` lists when; no random-particle injection). Made by",
        "`python scripts/radish_report.py`.",
        "",
        "Global runs: errors from convergence on (all odd scans when it never converges); the",
        "belief is thinned to 2,000 particles once its position spread is under 0.5 m.",
        "",
        "| log | filter | init | seed | K at start | mean error (m) | p95 error (m) "
        "| converged at scan | ms per scan | raw odometry mean error (m) | odometry drift (% of "
        "the path) | implausible odometry increments | relocalized at scans |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in summary:
        conv = "never" if r["converged_at_scan"] is None else str(r["converged_at_scan"])
        lines.append(
            f"| {NAMES.get(r['log'], r['log'])} | {r['model']} | {r['init']} | {r['seed']} | "
            f"{r['particles']:,} | "
            f"{r['mean_error_m']:.3f} | {r['p95_error_m']:.3f} | {conv} | "
            f"{r['ms_per_scan']:.2f} | {r['odometry_mean_error_m']:.1f} | "
            f"{r['odometry_drift_percent']:.1f} | {r['odometry_implausible']} | "
            f"{', '.join(map(str, r['relocalized'])) or '-'} |"
        )
    atomic_write_text(out / "README.md", "\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
