"""How long the paper's one-room evaluation takes on real data: reported, never asserted.

:func:`bench_evaluation` filters the first ``trajectories`` one-room trajectories of a
dataset split (K = 1,000, 100 steps, batches of 8 as ``pfnets evaluate`` runs them, a
house's trajectories one after another as in a full run, so each batch's feature
volume is shared as there) with each model beside Odometry-NF, and scales the seconds
to the 820 trajectories of the ``small`` test split: the tables' aim is all 820 within
5 minutes (:data:`~pfnets.bench.baselines.ONE_ROOM_BUDGET_S` a trajectory). The models:
every shipped staged PF-net, the HF network on ``staged-lidar-w``'s encoders (untrained
beyond them: its cost is set by how concentrated its belief is, which those encoders
make realistic; ``prune`` 1e-4 as the experiments' recipes) or the experiments' trained
one where it exists, and the LSTM network.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import torch

from pfnets.bench.baselines import ONE_ROOM_BUDGET_S

__all__ = ["bench_evaluation", "TEST_TRAJECTORIES"]

#: One-room trajectories of the ``small`` preset's test split.
TEST_TRAJECTORIES = 820

_HF_TRAINED = Path("results/experiments/models/hf-net-staged-lidar-w.pt")


def _hf_model() -> Any:
    from pfnets.localization import open_model
    from pfnets.training.transfer import transfer_weights

    if _HF_TRAINED.exists():
        return open_model(_HF_TRAINED)
    net = open_model("hf-net", fresh=True, sensor="lidar_w", map_mode="walls",
                     observation_width=0.25, observation_scale=0.1, prune=1e-4)  # fmt: skip
    transfer_weights(net, ["staged-lidar-w"])
    return net


def _models() -> dict[str, Any]:
    from pfnets.localization import open_model
    from pfnets.shipped import shipped_models

    models: dict[str, Any] = {n: n for n in shipped_models() if n.startswith("staged-")}
    models["hf-net (staged-lidar-w encoders)"] = _hf_model
    models["lstm-net (lidar_w)"] = lambda: open_model("lstm-net", fresh=True, sensor="lidar_w",
                                                     observation_width=0.25)  # fmt: skip
    return models


def bench_evaluation(
    data: str | Path = "data/small", split: str = "valid", trajectories: int = 16
) -> dict[str, Any]:
    """Per model: ``s_per_trajectory`` (the model and Odometry-NF, data reading included)
    and ``projected_820_s``; ``skipped`` when ``data`` has no such split."""
    from pfnets.data import open_dataset
    from pfnets.evaluate import TrajectoryBatches, task_config
    from pfnets.localization import OdometryNF, open_model

    if not (Path(data) / split).is_dir():
        return {"skipped": f"no {data}/{split}: `pfnets data generate --preset small --out {data}`"}
    config = task_config("one-room", split=split)
    device = torch.device("cpu")
    rows: dict[str, Any] = {}
    for name, source in _models().items():
        model = (source() if callable(source) else open_model(source)).eval()
        ds = open_dataset(data, split, sensors=model.sensors, map_channels=model.map_channels)
        count = min(trajectories, len(ds))
        batches = TrajectoryBatches(model, OdometryNF().to(device), ds, config, device)
        tick = time.perf_counter()
        for first in range(0, count, config.batch_size):
            batches.filter(list(range(first, min(count, first + config.batch_size))),
                           first + 1, {})  # fmt: skip
        per = (time.perf_counter() - tick) / count
        rows[name] = {
            "s_per_trajectory": round(per, 3),
            "filter_s_per_trajectory": round(batches.filter_seconds / count, 3),
            "projected_820_s": round(per * TEST_TRAJECTORIES, 1),
            "within_budget": per <= ONE_ROOM_BUDGET_S,
        }
    return {"data": str(data), "split": split, "trajectories": trajectories,
            "threads": torch.get_num_threads(), "one_room": rows}  # fmt: skip
