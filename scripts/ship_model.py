"""Export a trained run as a shipped model and evaluate it (the figures of its model card).

    python scripts/ship_model.py NAME RUN_DIR DATA_DIR [--tracking-trajectories N]
        [--one-room-trajectories N]

Writes ``src/pfnets/models/NAME.pt`` (from RUN_DIR/checkpoint.pt, or model.pt
when the run finished) and ``results/NAME/{tracking,one-room}/`` (metrics.json,
metrics.md, error_over_time.png, examples.png), plus ``results/NAME/train.json``
(the training history and its time).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from pfnets.data.files import atomic_write_text
from pfnets.evaluate import evaluate, task_config
from pfnets.train import load_model, save_model
from pfnets.viz import plot_learning_curve


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("name")
    parser.add_argument("run", type=Path)
    parser.add_argument("data", type=Path)
    parser.add_argument("--tracking-trajectories", type=int, default=100)
    parser.add_argument("--one-room-trajectories", type=int, default=10)
    parser.add_argument("--skip-eval", action="store_true")
    args = parser.parse_args()

    ckpt = torch.load(args.run / "checkpoint.pt", map_location="cpu", weights_only=False)
    net, _ = load_model(args.run / "checkpoint.pt")
    history = {
        "train_config": ckpt["config"],
        "epoch": ckpt["epoch"],
        "batches_in_epoch": ckpt["position"],
        "optimizer_steps": ckpt["global_step"],
        "elapsed_s": round(ckpt["elapsed_s"], 1),
        "epochs": ckpt["epochs"],
        "log": ckpt["history"],
    }
    target = Path("src/pfnets/models") / f"{args.name}.pt"
    save_model(target, net, {k: v for k, v in history.items() if k != "log"})
    out = Path("results") / args.name
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "train.json", json.dumps(history, indent=1) + "\n")
    plot_learning_curve(history["log"], out / "learning_curve.png", title=f"{args.name} PF-net")
    print(f"wrote {target}")
    if args.skip_eval:
        return
    for task, n in (
        ("tracking", args.tracking_trajectories),
        ("one-room", args.one_room_trajectories),
    ):
        m = evaluate(target, args.data, task_config(task, max_trajectories=n), out=out / task)
        print(
            task,
            "PF-net",
            round(m["rmse_cm"], 1),
            "cm,",
            round(100 * m["success_rate"], 1),
            "% | Odometry-NF",
            round(m["odometry_nf"]["rmse_cm"], 1),
            "cm,",
            round(100 * m["odometry_nf"]["success_rate"], 1),
            "%",
        )


if __name__ == "__main__":
    main()
