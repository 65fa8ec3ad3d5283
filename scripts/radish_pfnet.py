"""The learned filter on every real laser log the repository ships (and any folder given):
``results/radish/pfnet/`` (a JSON + PNG per run, the fine-tuned models with their cards,
``summary.json``, ``README.md``).

Per log (maps and logs found as ``scripts/radish_report.py`` finds them), K = 1,000,
tracking from the first scan's pose (seed 0), every run scored on the same scans: the
odd ones from scan S = 30 % of the log on, the part a fine-tuned model never trained on.

- ``ahead``: the shipped ``staged-lidar-w`` reading the 60-degree view ahead only;
- ``views``: the same model reading the scan as views that tile it (``pfnets localize``'s
  default: three);
- ``fine-tuned``: ``pfnets finetune`` on the log's first 30 % (its defaults, the same
  views), then ``pfnets localize`` with the model it wrote;
- ``fine-tuned on P %`` for each smaller share P of ``--shares``: the same on less of
  the log (still scored from scan S on);
- ``two views``, ``two views, fine-tuned``: the same with two views at 45 and -45
  degrees (``--sectors 45,-45``: about 1.5 times the view ahead's time, where three
  views take about twice it).

Times are per scan after the first, with every CPU thread of the machine (numba's and
torch's defaults) unless ``--threads`` says otherwise.

    python scripts/radish_pfnet.py [FOLDER ...] [--out results/radish/pfnet] [--threads N]
                                   [--shares 0.1,0.3]

(``results/radish/pfnet/`` was made with ``--shares 0.1,0.3``.)
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import replace
from pathlib import Path

from pfnets.atomic import atomic_write_text
from pfnets.io import read_carmen
from pfnets.localization import open_model, save_model
from pfnets.robot.log_finetune import FinetuneConfig, finetune_log, training_scans, write_card
from pfnets.robot.log_localization import LocalizeConfig, localize_log, write_outputs

sys.path.insert(0, str(Path(__file__).resolve().parent))
from radish_report import EXAMPLES, NAMES, find_logs, map_of  # noqa: E402

MODEL = "staged-lidar-w"
TRAIN_SHARE = 0.3
TWO_VIEWS = (45.0, -45.0)


def run_log(name: str, log_path: Path, out: Path, shares: tuple[float, ...]) -> list[dict]:
    """The runs of one log; returns their table rows."""
    log = read_carmen(log_path)
    grid = map_of(name, log_path, out)
    start = training_scans(len(log.scans), TRAIN_SHARE)
    base = LocalizeConfig(model=MODEL, particles=1000, score_from=start)
    folder = out / name
    runs = {"ahead": replace(base, sectors=(0.0,)), "views": base}
    shipped = open_model(MODEL).config.observation_scale
    scales = {"ahead": shipped, "views": shipped, "two views": shipped}
    views = {"ahead": (0.0,), "two views": TWO_VIEWS, "two views, fine-tuned": TWO_VIEWS}
    trainings = [(share, None) for share in sorted(set(shares) | {TRAIN_SHARE}, reverse=True)]
    for share, sectors in [*trainings, (TRAIN_SHARE, TWO_VIEWS)]:
        localize = replace(base, sectors=sectors)
        model, record = finetune_log(
            MODEL, log, grid, FinetuneConfig(train_share=share), localize=localize
        )
        if sectors is not None:
            row, suffix = "two views, fine-tuned", "-two-views"
        elif share == TRAIN_SHARE:
            row, suffix = "fine-tuned", ""
        else:
            row, suffix = f"fine-tuned on {share:.0%}", f"-{round(share * 100)}"
        tuned = save_model(folder / f"model{suffix}.pt", model, {"finetune": record})
        write_card(folder / f"README{suffix}.md", record)
        runs[row] = replace(base, model=str(tuned))
        scales[row] = record["observation_scale"]
        views.setdefault(row, tuple(record["views_deg"]))
        views.setdefault("views", tuple(record["views_deg"]))
    runs["two views"] = replace(base, sectors=TWO_VIEWS)
    last = ("two views", "two views, fine-tuned")  # the two-view rows last, in this order
    runs = {**{k: v for k, v in runs.items() if k not in last}, **{k: runs[k] for k in last}}
    rows = []
    for row, config in runs.items():
        result = localize_log(log, grid, config)
        stem = row.replace(",", "").replace(" ", "-").rstrip("%")
        paths = write_outputs(result, grid, folder, stem=stem)
        m = result.metrics
        rows.append(
            {
                "log": name,
                "run": row,
                "views_deg": list(views[row]),
                "observation_scale": scales.get(row),
                "scans": m["scans"],
                "score_from": start,
                "scored_scans": m["scored_scans"],
                "mean_error_m": m["mean_error_m"],
                "p95_error_m": m["p95_error_m"],
                "converged_at_scan": m["converged_at_scan"],
                "ms_per_scan": m["ms_per_scan"],
                "report": str(paths["json"]),
            }
        )
        print(json.dumps(rows[-1]), flush=True)
    return rows


def table(rows: list[dict], threads: str) -> str:
    lines = [
        "# The learned filter (`staged-lidar-w`) on the real logs",
        "",
        "Made by `python scripts/radish_pfnet.py` (K = 1,000, tracking from the first",
        f"scan's pose, seed 0; {threads}). Every run of a log is scored on the same scans:",
        "the odd ones from scan S (30 % of the log) on. The fine-tuned model was trained",
        "on scans 0 to S - 1 only (`pfnets finetune`; its card: `NAME/README.md`), one",
        "'fine-tuned on P %' on the log's first P % only (`NAME/README-P.md`); the 'two",
        "views' rows read views at 45 and -45 degrees (`NAME/README-two-views.md`). The scale:",
        "the model's `observation_scale` (the shipped model's "
        f"{open_model('staged-lidar-w').config.observation_scale:g}, or the one chosen on",
        "the trained scans).",
        "",
        "| log | run | views (deg) | scale | scored from scan | mean error (m) | p95 (m) | "
        "ms per scan | x the view ahead's time |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    ahead = {r["log"]: r["ms_per_scan"] for r in rows if r["run"] == "ahead"}
    for r in rows:
        views = ", ".join(f"{v:g}" for v in r["views_deg"])
        ratio = r["ms_per_scan"] / ahead[r["log"]] if r["log"] in ahead else float("nan")
        lines.append(
            f"| {NAMES.get(r['log'], r['log'])} | {r['run']} | {views} | "
            f"{r['observation_scale']:g} | {r['score_from']} | {r['mean_error_m']:.3f} | "
            f"{r['p95_error_m']:.3f} | {r['ms_per_scan']:.1f} | {ratio:.2f} |"
        )
    lines += [
        "",
        "The times are means per scan after the first on a shared virtual machine whose",
        "speed varies by up to a half from run to run; the ratio to the same log's view",
        "ahead, measured minutes apart, varies less. `pfnets bench --only realworld`",
        "times one update (the median of 200) for the view ahead, two and three views.",
    ]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="*", type=Path, help="more folders of logs")
    parser.add_argument("--out", default="results/radish/pfnet", type=Path)
    parser.add_argument("--threads", type=int, default=None, help="CPU threads (default all)")
    parser.add_argument(
        "--shares",
        type=lambda t: tuple(float(x) for x in t.split(",")),
        default=(TRAIN_SHARE,),
        help=f"the shares of each log fine-tuned on (each <= {TRAIN_SHARE}; default {TRAIN_SHARE})",
    )
    args = parser.parse_args()
    if not all(0 < share <= TRAIN_SHARE for share in args.shares):
        parser.error(f"--shares: expected shares in (0, {TRAIN_SHARE}], got {args.shares}")
    if args.threads:
        import numba
        import torch

        torch.set_num_threads(args.threads)
        numba.set_num_threads(args.threads)
    import numba
    import torch

    threads = f"{torch.get_num_threads()} torch / {numba.get_num_threads()} numba threads"
    threads += f" of {os.cpu_count()} CPUs"
    rows = []
    for name, path in find_logs([EXAMPLES, *args.folders]).items():
        rows.extend(run_log(name, path, args.out, args.shares))
    atomic_write_text(args.out / "summary.json", json.dumps(rows, indent=2) + "\n")
    atomic_write_text(args.out / "README.md", table(rows, threads))
    print(table(rows, threads))


if __name__ == "__main__":
    main()
