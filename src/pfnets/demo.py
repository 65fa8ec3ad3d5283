"""``pfnets demo``: what the project does, on a house generated on the spot."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

__all__ = ["run_demo"]


def run_demo(out: str | Path = "demo", seed: int = 0) -> dict:
    """Generate one unseen house with a 100-step trajectory and draw it with every sensor.

    Writes ``out/dataset-seed<S>/`` (the house file) and ``out/house.png``; returns the
    dataset summary and the figure's path.
    """
    from pfnets.data.config import SplitConfig, preset
    from pfnets.data.dataset import TrajectoryDataset
    from pfnets.data.generate import generate_dataset
    from pfnets.data.stats import dataset_stats
    from pfnets.viz import show_trajectory_item

    out = Path(out)
    config = replace(
        preset("tiny"),
        train=SplitConfig(0, 0, 1),
        valid=SplitConfig(0, 0, 1),
        test=SplitConfig(1, 1, 100),
    )
    root = out / f"dataset-seed{seed}"
    generate_dataset(root, config, seed=seed, progress=True)
    ds = TrajectoryDataset(root, "test", sensors=config.sensors, room_ids=True)
    figure = show_trajectory_item(ds[0], ds.plan(0), out / "house.png", title="pfnets demo")
    return {"figure": str(figure), "stats": dataset_stats(root)}
