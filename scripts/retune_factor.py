"""Re-tune a PF-net's likelihood factor on the whole validation split; test the winner once.

    python scripts/retune_factor.py MODEL --data data/small --values 0.1,0.15,0.2,0.3
        [--trajectories N] [--workers 2] [--test]

The shipped models' ``observation_scale`` was chosen on 50 one-room validation
trajectories (``scripts/ship_tuned.py``), where neighbouring values can differ by one
trajectory. This runs the one-room task (K = 1,000, 100 steps) on ``--trajectories``
(default: all) trajectories of the valid split for each value, picks the best success
rate (then the lowest RMSE) and writes ``results/levers/NAME-factor.{json,md}``. With
``--test``, the winner, when it is not the shipped value, is evaluated on the test split
once (all 820 trajectories; refused if that result exists), into the same files. The
shipped model is not changed.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from pfnets.atomic import atomic_write_text
from pfnets.evaluate import evaluate, task_config
from pfnets.localization import open_model
from pfnets.robot.log_finetune import with_scale

OUT = Path(__file__).resolve().parents[1] / "results/levers"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model")
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--values", required=True, help="comma-separated factors")
    parser.add_argument("--trajectories", type=int, default=None)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--test", action="store_true")
    args = parser.parse_args()
    base = open_model(args.model)
    name = Path(args.model).stem
    shipped = float(base.config.observation_scale)
    path = OUT / f"{name}-factor.json"
    record = json.loads(path.read_text()) if path.exists() else {"valid": {}}
    record.update({"model": args.model, "shipped": shipped, "data": str(args.data)})

    def run(value: float, split: str, count: int | None) -> dict:
        config = task_config("one-room", split=split, max_trajectories=count)
        m = evaluate(with_scale(base, value), args.data, config, workers=args.workers)
        return {"success_rate": m["success_rate"], "rmse_cm": m["rmse_cm"],
                "trajectories": m["trajectories"], "seconds": m["seconds"]}  # fmt: skip

    for text in args.values.split(","):
        key = f"{float(text):g}"
        if key not in record["valid"]:
            record["valid"][key] = run(float(text), "valid", args.trajectories)
            atomic_write_text(path, json.dumps(record, indent=1) + "\n")
    best = max(record["valid"], key=lambda k: (record["valid"][k]["success_rate"],
                                               -record["valid"][k]["rmse_cm"]))  # fmt: skip
    record["best"] = best
    if args.test and float(best) != shipped:
        if "test" in record:
            raise SystemExit(f"{path}: the test split was read already ({record['test']})")
        record["test"] = {"observation_scale": float(best), **run(float(best), "test", None)}
    atomic_write_text(path, json.dumps(record, indent=1) + "\n")
    lines = [f"`{name}`: one room, K = 1,000, valid split of `{args.data}` "
             f"(shipped factor {shipped:g})", "",
             "| observation_scale | success (%) | RMSE (cm) | trajectories | seconds |",
             "|---|---|---|---|---|"]  # fmt: skip
    for key, r in sorted(record["valid"].items(), key=lambda kv: float(kv[0])):
        mark = " **(best)**" if key == best else ""
        lines.append(f"| {key}{mark} | {100 * r['success_rate']:.1f} | {r['rmse_cm']:.1f} "
                     f"| {r['trajectories']} | {r['seconds']:.0f} |")  # fmt: skip
    if "test" in record:
        t = record["test"]
        lines += ["", f"Test split, once, at {t['observation_scale']:g}: "
                  f"{100 * t['success_rate']:.1f} %, {t['rmse_cm']:.1f} cm over "
                  f"{t['trajectories']} trajectories ({t['seconds']:.0f} s)."]  # fmt: skip
    atomic_write_text(OUT / f"{name}-factor.md", "\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
