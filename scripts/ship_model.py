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

from pfnets.atomic import atomic_write_text
from pfnets.evaluate import evaluate, task_config
from pfnets.localization import load_model, save_model
from pfnets.training import RunFiles
from pfnets.training.checkpoints import legacy_config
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

    files = RunFiles(args.run)
    ckpt = files.read_checkpoint()
    net, _ = load_model(files.checkpoint)
    history = {
        "train_config": legacy_config(ckpt["config"]),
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
    cfg = history["train_config"]
    segments = -(-24 // cfg["bptt_steps"])  # the small preset's 24-step trajectories
    plot_learning_curve(
        history["log"],
        out / "learning_curve.png",
        title=f"{args.name} PF-net",
        loss_label="loss (" + " + ".join(cfg["objectives"]) + ")",
        batch_label=f"training batch ({cfg['batch_size']} trajectories, {segments} BPTT segments)",
    )
    print(f"wrote {target}")
    if args.skip_eval:
        return
    results = {}
    for task, n in (
        ("tracking", args.tracking_trajectories),
        ("one-room", args.one_room_trajectories),
    ):
        m = evaluate(target, args.data, task_config(task, max_trajectories=n), out=out / task)
        results[task] = m
        pf, odo = m, m["odometry_nf"]
        print(
            f"{task}: PF-net {pf['rmse_cm']:.1f} cm, {100 * pf['success_rate']:.1f} % | "
            f"Odometry-NF {odo['rmse_cm']:.1f} cm, {100 * odo['success_rate']:.1f} %"
        )
    params = sum(p.numel() for p in net.parameters())
    atomic_write_text(target.with_suffix(".md"), model_card(args.name, history, results, params))


def model_card(name: str, history: dict, results: dict, params: int) -> str:
    """The model card: data, config, training time and hardware, test metrics."""
    from pfnets.bench import machine_info
    from pfnets.data.files import GENERATION

    cfg = history["train_config"]
    model = cfg["model"]
    variant = (
        f"the fast variant (global map features, {model['orientation_bins']} heading bins, "
        f"observation width {model.get('observation_width', 1.0)})"
        if model.get("map_features") == "global"
        else "the paper's network"
    )
    machine = machine_info()
    rows = []
    for task, m in results.items():
        o = m["odometry_nf"]
        rows.append(
            f"| {task} | {m['particles']} | {m['trajectories']} x {m['steps']} | "
            f"{m['rmse_cm']:.1f} | {o['rmse_cm']:.1f} | {100 * m['success_rate']:.1f} | "
            f"{100 * o['success_rate']:.1f} |"
        )
    epochs = history["epochs"]
    valid = (
        "; ".join(f"epoch {e['epoch']}: valid RMSE {e['valid_rmse_cm']:.1f} cm" for e in epochs)
        or "No epoch completed (stopped mid-epoch), so no validation point"
    )
    sensor = cfg["model"]["sensor"]
    header = (
        "| task | K | trajectories x steps | PF-net RMSE (cm) | Odometry-NF RMSE (cm) "
        "| PF-net success (%) | Odometry-NF success (%) |"
    )
    return f"""# Model card: `{name}` PF-net

- **Model**: PF-net (`pfnets.localization`), {variant}, sensor `{sensor}`, map mode
  `{model["map_mode"]}`, {params / 1e6:.2f} M parameters, float32 weights.
- **Data**: the `small` preset's training split (`pfnets data generate --preset small
  --seed 0`, generator {GENERATION}): 4,000 training trajectories of 24 steps in 200
  procedurally generated houses.
- **Training config** (whole, in `results/{name}/train.json`): `lr={cfg["lr"]}`,
  `epochs={cfg["epochs"]}`, `lr_decay_epochs={cfg["lr_decay_epochs"]}`, batch
  {cfg["batch_size"]}, K = {cfg["particles"]}, {cfg["bptt_steps"]}-step BPTT, objectives
  `{", ".join(cfg["objectives"])}` (beta {cfg["beta"]}), L2 {cfg["l2"]}, no resampling.
- **Training budget**: {history["optimizer_steps"]} optimizer steps ({history["epoch"]} full
  epochs + {history["batches_in_epoch"]} batches of the next), {history["elapsed_s"] / 60:.0f}
  minutes on {machine["cpu"]} ({machine.get("torch_threads", "?")} torch threads).
  {valid}. The learning curve is `results/{name}/learning_curve.png`
  (per-batch log in `results/{name}/train.json`).
- **Test metrics** (`python scripts/ship_model.py {name} RUN DATA`, which runs
  `pfnets evaluate`), on trajectories evenly spread over the `small` test split (47
  unseen houses, generator {GENERATION}), beside Odometry-NF on the same trajectories and
  initial particles:

{header}
|---|---|---|---|---|---|---|
{chr(10).join(rows)}

- **Limits**: trained for a small fraction of the paper's schedule (12 epochs of 45,000
  trajectories), on CPU; see the numbers above before relying on it. Reports:
  `results/{name}/tracking/` and `results/{name}/one-room/`.
"""


if __name__ == "__main__":
    main()
