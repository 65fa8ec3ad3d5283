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
one where it exists, and the LSTM network. Beside each, the same batches by ``workers``
processes of one thread (``pfnets evaluate --workers``), their one-off start apart.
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
    data: str | Path = "data/small", split: str = "valid", trajectories: int = 16,
    workers: int = 2,
) -> dict[str, Any]:  # fmt: skip
    """Per model: ``s_per_trajectory`` (the model and Odometry-NF, data reading included)
    and ``projected_820_s`` in this process; with ``workers`` > 1 the same batches by
    that many processes of one thread (``pfnets evaluate --workers``): ``workers_start_s``
    their one-off start (spawning, loading the model and data) and
    ``workers_projected_820_s`` (start plus 820 trajectories at their rate); ``skipped``
    when ``data`` has no such split."""
    from pfnets.data import open_dataset
    from pfnets.evaluate import TrajectoryBatches, filter_batches, task_config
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
        plan = [(first + 1, list(range(first, min(count, first + config.batch_size))))
                for first in range(0, count, config.batch_size)]  # fmt: skip
        batches = TrajectoryBatches(model, OdometryNF().to(device), ds, config, device)
        tick = time.perf_counter()
        filter_batches(batches, plan, {})
        per = (time.perf_counter() - tick) / count
        rows[name] = {
            "s_per_trajectory": round(per, 3),
            "filter_s_per_trajectory": round(batches.filter_seconds / count, 3),
            "projected_820_s": round(per * TEST_TRAJECTORIES, 1),
            "within_budget": per <= ONE_ROOM_BUDGET_S,
        }
        if workers > 1:
            worker_source = model if callable(source) else source  # a model pickles
            rows[name].update(_by_workers(model, worker_source, data, ds, config, plan, workers))
    return {"data": str(data), "split": split, "trajectories": trajectories,
            "threads": torch.get_num_threads(), "workers": workers, "one_room": rows}  # fmt: skip


def _by_workers(
    net: Any, source: Any, data: str | Path, ds: Any, config: Any, plan: list[Any], workers: int
) -> dict[str, Any]:
    """``workers`` processes on ``plan`` (jobs of one batch): their start (a pool run on
    one trajectory) and their rate on the rest of the time."""
    from pfnets.evaluate import TrajectoryBatches, filter_batches
    from pfnets.localization import OdometryNF

    def timed(part: list[Any]) -> float:
        runs = TrajectoryBatches(net, OdometryNF(), ds, config, torch.device("cpu"))
        tick = time.perf_counter()
        filter_batches(runs, part, {}, workers=workers, model=source, data=data, job_batches=1)
        return time.perf_counter() - tick

    start = timed([(plan[0][0], plan[0][1][:1])])
    per = max(timed(plan) - start, 0.0) / sum(len(indices) for _, indices in plan)
    projected = start + per * TEST_TRAJECTORIES
    within = projected <= ONE_ROOM_BUDGET_S * TEST_TRAJECTORIES
    return {"workers_start_s": round(start, 1), "workers_s_per_trajectory": round(per, 3),
            "workers_projected_820_s": round(projected, 1),
            "workers_within_budget": within}  # fmt: skip
