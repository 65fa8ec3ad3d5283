"""The learned filter self-trained on each shared Radish log: ``pfnets finetune
--teacher likelihood-field`` on the log's first 30 % (the teacher's poses as labels, no
corrected pose read), then ``pfnets localize`` (K = 1,000, tracking, seed 0) scored on
the odd scans from there on against the corrected poses, as ``scripts/radish_pfnet.py``
scores the fine-tuned models. Also the teacher's own label error (its poses against the
corrected ones over the trained part: read here, for the report only).

    python scripts/radish_selftrain.py [--out results/radish/selftrain] [--views 3|2|both]

Writes per log ``NAME/model-VIEWS.pt`` with its card, the localize reports, and
``summary.json`` and ``README.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from pfnets.atomic import atomic_write_text
from pfnets.io import read_carmen, read_ros_map
from pfnets.localization import save_model
from pfnets.robot.log_finetune import FinetuneConfig, finetune_log, training_scans, write_card
from pfnets.robot.log_localization import LocalizeConfig, localize_log, write_outputs
from pfnets.robot.log_teacher import TeacherConfig, teach

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples" / "radish"
LOGS = {"aces": "ACES building (UT Austin)", "csail": "MIT CSAIL building",
        "freiburg-079": "Freiburg building 079"}  # fmt: skip
MODEL = "staged-lidar-w"
TRAIN_SHARE = 0.3
VIEWS = {"3": None, "2": (45.0, -45.0)}  # None: the views that tile the scan (three)


def run_log(name: str, out: Path, views: list[str]) -> list[dict]:
    """The self-trained runs of one log; returns their rows."""
    log = read_carmen(EXAMPLES / f"{name}-corrected.log.gz")
    grid = read_ros_map(EXAMPLES / f"{name}.yaml")
    start = training_scans(len(log.scans), TRAIN_SHARE)
    teacher = TeacherConfig()
    labelled, keep, _ = teach(log, grid, start, teacher, progress=False)
    gap = np.hypot(*(labelled.poses() - log.poses()[:start])[:, :2].T)
    rows = []
    for v in views:
        base = LocalizeConfig(model=MODEL, particles=1000, score_from=start, sectors=VIEWS[v])
        model, record = finetune_log(MODEL, log, grid, FinetuneConfig(train_share=TRAIN_SHARE),
                                     localize=base, teacher=teacher)  # fmt: skip
        folder = out / name
        path = save_model(folder / f"model-{v}-views.pt", model, {"finetune": record})
        write_card(folder / f"README-{v}-views.md", record)
        result = localize_log(log, grid, replace(base, model=str(path), sectors=None))
        reports = write_outputs(result, grid, folder, stem=f"localize-{v}-views")
        m = result.metrics
        rows.append({
            "log": name, "views": v, "views_deg": record["views_deg"],
            "observation_scale": record["observation_scale"], "score_from": start,
            "trained_scans": record["trained_scans"], "training_scans": start,
            "teacher_label_error_m": float(gap[keep].mean()),
            "teacher_label_p95_m": float(np.percentile(gap[keep], 95)),
            "mean_error_m": m["mean_error_m"], "p95_error_m": m["p95_error_m"],
            "converged_at_scan": m["converged_at_scan"], "ms_per_scan": m["ms_per_scan"],
            "finetune_seconds": record["seconds"], "report": str(reports["json"]),
        })  # fmt: skip
        print(json.dumps(rows[-1]), flush=True)
    return rows


def table(rows: list[dict]) -> str:
    lines = [
        "# The learned filter self-trained on the real logs (no corrected pose read)",
        "",
        "Made by `python scripts/radish_selftrain.py`: `pfnets finetune --teacher",
        "likelihood-field` on each log's first 30 % (the likelihood field from a global",
        "start, K = 100,000; scans where its position spread is over 0.1 m left out), then",
        "`pfnets localize` with the model (K = 1,000, tracking, seed 0), scored on the odd",
        "scans from the first untrained one on against the corrected poses. The teacher's",
        "label error is its poses against the corrected ones on the scans trained on.",
        "",
        "| log | views (deg) | scans trained on | teacher label error (m, mean / p95) | "
        "scale | mean error (m) | p95 (m) | ms per scan |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        views = ", ".join(f"{d:g}" for d in r["views_deg"])
        lines.append(
            f"| {LOGS[r['log']]} | {views} | {r['trained_scans']} of {r['training_scans']} | "
            f"{r['teacher_label_error_m']:.3f} / {r['teacher_label_p95_m']:.3f} | "
            f"{r['observation_scale']:g} | {r['mean_error_m']:.3f} | {r['p95_error_m']:.3f} | "
            f"{r['ms_per_scan']:.1f} |"
        )
    lines += [
        "",
        "The ms per scan are as run, on 2 cores shared with trainings and other runs: not",
        "the machine's alone (`pfnets bench --only realworld` times an update by itself).",
    ]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="results/radish/selftrain", type=Path)
    parser.add_argument("--views", choices=("3", "2", "both"), default="both")
    parser.add_argument("--logs", default=",".join(LOGS), help="comma-separated log names")
    args = parser.parse_args()
    views = ["3", "2"] if args.views == "both" else [args.views]
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    summary = args.out / "summary.json"
    done = json.loads(summary.read_text()) if summary.exists() else []
    for name in args.logs.split(","):
        if name not in LOGS:
            sys.exit(f"--logs: expected names among {list(LOGS)}, got {name!r}")
        kept = [r for r in done if r["log"] == name and r["views"] in views]
        rows.extend(kept if len(kept) == len(views) else run_log(name, args.out, views))
        atomic_write_text(summary, json.dumps(rows, indent=2) + "\n")  # resumable per log
    atomic_write_text(args.out / "README.md", table(rows))
    print(table(rows))


if __name__ == "__main__":
    main()
