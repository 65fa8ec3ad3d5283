"""Tune a trained model's likelihood settings on validation data, ship it, evaluate it.

    python scripts/ship_tuned.py NAME RUN_DIR --valid VALID_DIR --test TEST_DIR
        [--tune-trajectories 50] [--tracking-trajectories 820] [--one-room-trajectories 200]
        [--grid ray_weight=0.25,0.5,1 z_rand=0.05,0.2 scale_floor=0,0.3]
        [--tasks tracking,one-room]
        [--model best.pt]

For a floor-plan-depth model (kind ``floorplan-depth``) or a PF-net trained in stages
(``pfnet-frames`` or end to end; ``--grid observation_scale=0.1,0.3,1``):

1. The likelihood's settings (``ray_weight``, ``z_rand``, ``scale_floor``; PF-net's
   ``observation_scale``: they do not change the network) are chosen by a grid search
   on ``--tune-trajectories`` one-room
   trajectories of the valid split of ``VALID_DIR`` (the `small` preset's valid split
   has 24-step trajectories; generate 100-step ones with ``pfnets data generate
   --preset small ... valid.trajectories=100 valid.steps=100``): the best success
   rate, then the lowest RMSE. Table in ``results/NAME/tuning.{json,md}``.
2. ``src/pfnets/models/NAME.pt`` is written with those settings; ``results/NAME/
   train.json`` gets the run's epochs, per-batch log and time.
3. The tasks of ``--tasks`` run on the test split of ``TEST_DIR`` (the paper's
   protocol, ``pfnets evaluate``) into ``results/NAME/<task>/``.
4. The model card ``src/pfnets/models/NAME.md`` is written from every
   ``results/NAME/*/metrics.json`` there is (``--card-only`` does only this, e.g. after
   more ``pfnets evaluate --out results/NAME/...`` runs).
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import json
from dataclasses import replace
from pathlib import Path

import torch

from pfnets.atomic import atomic_write_text
from pfnets.evaluate import evaluate, task_config
from pfnets.localization import (
    FloorplanDepthPF,
    LocalizationModel,
    PFNetBase,
    load_model,
    save_model,
)

TRAJECTORIES = {"tracking": 820, "one-room": 200, "two-rooms": 200, "all-rooms": 200}


def with_settings(model: LocalizationModel, **settings: float) -> LocalizationModel:
    """The same network with other likelihood settings."""
    other = type(model)(replace(model.config, **settings))
    other.load_state_dict(model.state_dict())
    return other.eval()


def parse_grid(items: list[str]) -> dict[str, list[float]]:
    grid = {}
    for item in items:
        key, _, values = item.partition("=")
        grid[key] = [float(v) for v in values.split(",")]
    return grid


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("name")
    parser.add_argument("run", type=Path)
    parser.add_argument("--valid", type=Path, required=True)
    parser.add_argument("--test", type=Path, required=True)
    parser.add_argument("--tune-trajectories", type=int, default=50)
    parser.add_argument("--grid", nargs="*", default=["ray_weight=0.25,0.5,1", "z_rand=0.05,0.2"])
    parser.add_argument("--tasks", default="tracking,one-room")
    parser.add_argument("--card-only", action="store_true")
    parser.add_argument("--model", default="model.pt", help="the run's model file to ship")
    for task, n in TRAJECTORIES.items():
        parser.add_argument(f"--{task}-trajectories", type=int, default=n)
    args = parser.parse_args()

    torch.set_grad_enabled(False)
    out = Path("results") / args.name
    target = Path("src/pfnets/models") / f"{args.name}.pt"
    if args.card_only:
        atomic_write_text(target.with_suffix(".md"), model_card(args.name, target, out))
        return
    net, made = load_model(args.run / args.model)
    if not isinstance(net, (FloorplanDepthPF, PFNetBase)):
        raise SystemExit(
            f"{args.run}/{args.model}: a {net.kind} model, not floorplan-depth or PF-net"
        )
    out.mkdir(parents=True, exist_ok=True)
    ckpt = torch.load(args.run / "checkpoint.pt", map_location="cpu", weights_only=False)
    history = {
        "train_config": ckpt["config"],
        "epoch": ckpt["epoch"],
        "optimizer_steps": ckpt["global_step"],
        "elapsed_s": round(ckpt["elapsed_s"], 1),
        "epochs": ckpt["epochs"],
        "stages": made.get("stages", []),
        "selections": ckpt.get("selections", []),
        "log": ckpt["history"],
    }
    atomic_write_text(out / "train.json", json.dumps(history, indent=1) + "\n")

    grid = parse_grid(args.grid)
    # Settings measured by an earlier call (a grid widened where its best lay on its edge)
    # are kept, not measured again, when they were measured the same way on the same
    # model file (its SHA-256: a retrained model is tuned afresh).
    digest = hashlib.sha256((args.run / args.model).read_bytes()).hexdigest()
    rows = []
    tuning = out / "tuning.json"
    if tuning.exists():
        before = json.loads(tuning.read_text())
        if before.get("trajectories") == args.tune_trajectories and before.get("model") == digest:
            rows = [r for r in before["rows"] if set(grid) <= set(r)]
    config = task_config("one-room", max_trajectories=args.tune_trajectories, split="valid")
    for values in itertools.product(*grid.values()):
        settings = dict(zip(grid, values, strict=True))
        if any(all(r[k] == v for k, v in settings.items()) for r in rows):
            continue
        m = evaluate(with_settings(net, **settings), args.valid, config, progress=False)
        row = {**settings, "success": m["success_rate"], "rmse_cm": m["rmse_cm"],
               "seconds": m["seconds"]}  # fmt: skip
        rows.append(row)
        print(json.dumps(row), flush=True)
    best = max(rows, key=lambda r: (r["success"], -r["rmse_cm"]))
    chosen = {k: best[k] for k in grid}
    summary = {"trajectories": args.tune_trajectories, "model": digest, "rows": rows,
               "best": chosen}  # fmt: skip
    atomic_write_text(tuning, json.dumps(summary, indent=1) + "\n")
    lines = [
        f"one-room, K = 1000, {args.tune_trajectories} trajectories of the valid split of "
        f"{args.valid.name}",
        "",
        "| " + " | ".join(grid) + " | success (%) | RMSE (cm) | seconds |",
        "|" + "---|" * (len(grid) + 3),
    ]
    for r in sorted(rows, key=lambda r: [r[k] for k in grid]):
        mark = " **(best)**" if all(r[k] == chosen[k] for k in grid) else ""
        cells = " | ".join(f"{r[k]:g}" for k in grid)
        figures = f"{100 * r['success']:.1f} | {r['rmse_cm']:.1f} | {r['seconds']:.0f}"
        lines.append(f"| {cells}{mark} | {figures} |")
    atomic_write_text(out / "tuning.md", "\n".join(lines) + "\n")

    shipped = with_settings(net, **chosen)
    save_model(target, shipped, {k: v for k, v in history.items() if k != "log"})
    print(f"wrote {target} with {chosen}")
    for task in filter(None, args.tasks.split(",")):  # --tasks "": tuning only
        n = getattr(args, f"{task.replace('-', '_')}_trajectories")
        m = evaluate(target, args.test, task_config(task, max_trajectories=n), out=out / task)
        odo = m["odometry_nf"]
        print(
            f"{task}: {m['rmse_cm']:.1f} cm, {100 * m['success_rate']:.1f} % | "
            f"Odometry-NF {odo['rmse_cm']:.1f} cm, {100 * odo['success_rate']:.1f} % "
            f"({m['seconds']:.0f} s)",
            flush=True,
        )
    atomic_write_text(target.with_suffix(".md"), model_card(args.name, target, out))


def model_card(name: str, target: Path, out: Path) -> str:
    """The model card: model, data, training, tuning, every test result under ``out``."""
    from pfnets.bench import machine_info
    from pfnets.data.files import GENERATION

    model, extra = load_model(target)
    c = model.config
    train = json.loads((out / "train.json").read_text())
    tuning = json.loads((out / "tuning.json").read_text())
    cfg = train["train_config"]
    last = train["epochs"][-1] if train["epochs"] else {}
    params = sum(p.numel() for p in model.parameters())
    rows = []
    # The test split's reports (the demo's single trajectory is not one of them).
    for path in sorted(p for p in out.glob("*/metrics.json") if p.parent.name != "demo"):
        m = json.loads(path.read_text())
        o = m["odometry_nf"]
        rows.append(
            f"| {m['task']} | {m['particles']} | {m['trajectories']} x {m['steps']} | "
            f"{m['rmse_cm']:.1f} | {o['rmse_cm']:.1f} | {100 * m['success_rate']:.1f} | "
            f"{100 * o['success_rate']:.1f} | {m['seconds']:.0f} | `{path.parent}` |"
        )
    header = (
        "| task | K | trajectories x steps | RMSE (cm) | Odometry-NF RMSE (cm) | success (%) "
        "| Odometry-NF success (%) | seconds | report |\n|" + "---|" * 9
    )
    table = "\n".join([header, *rows])
    if isinstance(model, PFNetBase):
        return pfnet_card(name, model, extra, train, tuning, table)
    return f"""# Model card: `{name}` (floor-plan-depth localizer)

- **Model**: kind `floorplan-depth` (`pfnets.localization.floorplan_depth`): `RayNet`
  ({params / 1e6:.2f} M parameters, float32) reads the `{c.sensor}` camera frame and
  predicts the walls' distance along {c.rays} rays over {c.fov_deg:g} degrees with a
  {c.density} scale per ray; particles are scored by the rays cast in the walls map,
  `ray_weight={c.ray_weight:g}`, `z_rand={c.z_rand:g}`, `scale_floor={c.scale_floor:g}` m;
  the paper's motion model.
- **Data**: the `small` preset's training split (generator {GENERATION}): 4,000
  trajectories of 24 steps in 200 houses, read as 96,000 single frames.
- **Training** (per frame, `pfnets train` with `kind: floorplan-depth`): target the
  LIDAR-W scan of each frame (used at training time only, never at test time);
  {c.density} NLL; AdamW lr {cfg["lr"]} (cosine over {cfg["epochs"]} epoch(s)), batch
  {cfg["batch_size"]}, flip {cfg["flip"]}, jitter {cfg["jitter"]}; {train["optimizer_steps"]}
  optimizer steps, {train["elapsed_s"] / 60:.0f} minutes on {machine_info()["cpu"]}
  (shared with other jobs; 1 torch thread). Validation after the last epoch
  ({cfg["valid_frames"]} valid frames): median ray error
  {100 * last.get("valid_median_error_m", float("nan")):.1f} cm, mean
  {100 * last.get("valid_abs_error_m", float("nan")):.1f} cm, within 25 cm
  {100 * last.get("valid_within_0.25m", float("nan")):.1f} % of rays.
- **Likelihood settings**: {", ".join(f"`{k}`" for k in tuning["best"])} chosen on
  {tuning["trajectories"]} one-room trajectories of a 100-step valid split
  (`results/{name}/tuning.md`).
- **Test metrics** (`pfnets evaluate`, the paper's protocol; the `small` test split, 47
  unseen houses, beside Odometry-NF on the same trajectories and initial particles):

{table}

- **Limits**: the map must show what the LIDAR-W target saw (walls and structure;
  on {GENERATION} houses no fixture); the
  network was trained on simulated frames only.
"""


def _source_name(source: dict, stage: int) -> str:
    """A stage's source as the card names it: a shipped model by its name; a run's model
    file (a path on the machine that trained it) as the stage before's model, or for a
    floor-plan-depth network as the front end's own per-frame run."""
    from pfnets.shipped import shipped_names

    if source["source"] in shipped_names():
        return f"`{source['source']}`"
    if source["kind"] == "floorplan-depth":
        return "a floor-plan-depth network trained per frame against LIDAR-W"
    return f"stage {stage - 1}'s model"


def pfnet_card(
    name: str,
    model: PFNetBase,
    extra: dict,
    train: dict,
    tuning: dict,
    table: str,
) -> str:
    """The model card of a PF-net trained in stages."""
    from pfnets.bench import machine_info
    from pfnets.data.files import GENERATION

    c = model.config
    params = sum(p.numel() for p in model.parameters())
    front = (
        f"; its `{c.sensor}` camera read through a floor-plan-depth front end (`RayNet`) "
        "that predicts the walls-only LIDAR's scan, which the observation branch reads as "
        "LIDAR-W's top-down image"
        if c.front_end
        else f", sensor `{c.sensor}`"
    )
    front_run = (
        f"; the front end is a `configs/floorplan-depth-{c.sensor}.yaml` run (one epoch, "
        "its time counted in the model's)"
        if c.front_end
        else ""
    )
    lines = []
    for i, stage in enumerate(extra["stages"], 1):
        sources = ", ".join(
            f"{_source_name(s, i)} ({s['kind']}: {', '.join(s['layers'])})"
            for s in stage["init_from"]
        )
        minutes = f", {stage['elapsed_s'] / 60:.0f} min" if "elapsed_s" in stage else ""
        chosen = stage.get("chosen")
        pick = (
            f"; checkpoint chosen by one-room validation: step {chosen['global_step']}, "
            f"{100 * chosen['success']:.1f} %"
            if chosen
            else ""
        )
        lines.append(
            f"  {i}. `{stage['trainer']}` from {sources or 'scratch'}, frozen "
            f"{', '.join(stage['freeze']) or 'nothing'}; {stage.get('global_step', '?')} "
            f"optimizer steps{minutes}{pick}"
        )
    stages = "\n".join(lines)
    cfg = train["train_config"]
    return f"""# Model card: `{name}` (PF-net trained in stages)

- **Model**: kind `{model.kind}`, map mode `{c.map_mode}`, {c.orientation_bins} heading bins,
  observation width {c.observation_width:g}{front}; {params / 1e6:.2f} M parameters, float32;
  `observation_scale={c.observation_scale:g}` (tuned, below).
- **Data**: the `small` preset's training split (generator {GENERATION}): 4,000
  trajectories of 24 steps in 200 houses (96,000 frames).
- **Stages** (each a `pfnets train` run; the model file's `extra["stages"]`):

{stages}

  A shipped source's own training is on its model card beside this one{front_run}.
  Every stage's command and wall-clock time: `results/levers.md`. The
  last stage ({cfg.get("kind", "end to end")}): lr {cfg["lr"]}, batch {cfg["batch_size"]},
  {train["optimizer_steps"]} optimizer steps, {train["elapsed_s"] / 60:.0f} minutes on
  {machine_info()["cpu"]} (1 torch thread).
  LIDAR-W at training time: the walls-only scans were read by the LIDAR-W stages and
  were the front end's targets; at test time the model reads its own sensor only.
- **Likelihood factor**: `observation_scale` chosen on {tuning["trajectories"]} one-room
  trajectories of a 100-step valid split (`results/{name}/tuning.md`).
- **Test metrics** (`pfnets evaluate`, the paper's protocol; the `small` test split, 47
  unseen houses, beside Odometry-NF on the same trajectories and initial particles):

{table}

- **Limits**: the map must show what the LIDAR-W targets saw (walls and structure;
  on {GENERATION} houses no fixture);
  trained on simulated frames only.
"""


if __name__ == "__main__":
    main()
