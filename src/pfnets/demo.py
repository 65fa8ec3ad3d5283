"""``pfnets demo``: a shipped model localizing a robot in a house it has never seen.

A house is generated on the spot (its seed is never used by a dataset preset),
the robot drives a 100-step random trajectory, and a shipped model (by default
``staged-rgb``, the RGB PF-net trained in stages; any shipped name or model file)
localizes it from a belief uniform over the robot's room (one-room task,
K = 1,000, the paper's settings), beside Odometry-NF.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

__all__ = ["run_demo", "demo_lines", "DEMO_SEED_OFFSET"]

#: Demo houses use dataset seeds from here on, far from any preset's default seed.
DEMO_SEED_OFFSET = 1_000_003


def run_demo(
    out: str | Path = "demo",
    seed: int = 0,
    model: str = "staged-rgb",
    particles: int = 1000,
    steps: int = 100,
    progress: bool = True,
) -> dict[str, Any]:
    """Generate an unseen house, localize in it, and write the figures.

    Writes ``out/dataset-seed<S>/`` (the house), ``out/house.png`` (the house, the
    trajectory and every sensor), ``out/localization.png`` (as the paper's
    Figure 5), ``out/localization.gif`` (the particles step by step) and
    ``out/metrics.json``. Returns the metrics with the figures' paths.
    """
    from pfnets.data.config import SplitConfig, preset
    from pfnets.data.dataset import TrajectoryDataset
    from pfnets.data.generate import generate_dataset
    from pfnets.evaluate import evaluate, method_name, task_config
    from pfnets.localization import open_model
    from pfnets.viz import animate_localization, plot_localization, show_trajectory_item

    net = open_model(model)  # before the house is made: a bad model fails at once
    out = Path(out)
    config = replace(
        preset("tiny"),
        train=SplitConfig(0, 0, 1),
        valid=SplitConfig(0, 0, 1),
        test=SplitConfig(1, 1, steps),
    )
    root = out / f"dataset-seed{seed}"
    generate_dataset(root, config, seed=DEMO_SEED_OFFSET + seed, progress=progress)
    ds = TrajectoryDataset(root, "test", sensors=config.sensors, room_ids=True)
    house = show_trajectory_item(ds[0], ds.plan(0), out / "house.png", title="pfnets demo house")
    examples: dict[str, Any] = {}
    metrics = evaluate(
        net,
        root,
        task_config("one-room", particles=particles, steps=steps, seed=seed),
        out=None,
        progress=progress,
        example=examples,
    )
    metrics["model"] = model  # the name, not "(in memory)"
    figure = plot_localization(
        examples,
        out / "localization.png",
        title=f"one-room localization, {model} ({method_name(metrics)}), K = {particles}",
    )
    gif = animate_localization(examples, out / "localization.gif", every=2)
    from pfnets.evaluate import write_report

    write_report(metrics, examples, out)
    metrics["figures"] = {"house": str(house), "localization": str(figure), "gif": str(gif)}
    return metrics


def demo_lines(metrics: dict[str, Any]) -> list[str]:
    """:func:`run_demo`'s result for people: the error per step beside Odometry-NF's, the
    verdict by the paper's criterion, and the figures written."""
    from pfnets.evaluate import method_name

    errors = metrics["error_per_step_cm"]
    odometry = metrics["odometry_nf"]["error_per_step_cm"]
    lines = ["step  error (cm)  Odometry-NF (cm)"]
    lines += [
        f"{t:4d}  {e:10.1f}  {o:16.1f}"
        for t, (e, o) in enumerate(zip(errors, odometry, strict=True))
    ]
    verdict = "succeeded" if metrics["success_rate"] == 1.0 else "did not succeed"
    lines.append(
        f"{method_name(metrics)} {verdict} (the paper's criterion: error below 1 m at each of "
        f"the last {metrics['success_window']} steps); final error {errors[-1]:.0f} cm"
    )
    return lines + [f"{name}: {path}" for name, path in metrics["figures"].items()]
