"""How well a PF-net's observation model alone tells the true pose from wrong ones.

    python scripts/observation_ranking.py MODEL DATA_DIR [--split test]
        [--trajectories 40] [--steps-per-trajectory 5] [--json OUT]

For sampled steps of test trajectories, the model scores the true pose and poses
displaced from it (in a uniformly random direction, same heading; or rotated in
place, same position). Reported per displacement: the fraction of displaced poses
whose log-likelihood is below the true pose's ("ranking accuracy"; 0.5 is chance,
1.0 perfect) and the mean log-likelihood gap (true minus displaced). A diagnostic
of what the filter has to work with: tracking needs high accuracy at ~0.3 m and
~30 deg, global localization also at metres.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import torch

from pfnets.atomic import atomic_write_text
from pfnets.data import spread_indices
from pfnets.data.dataset import TrajectoryDataset, collate_trajectories
from pfnets.geometry import wrap_angle
from pfnets.localization import MapBatch, open_model

SHIFTS_M = (0.1, 0.25, 0.5, 1.0, 2.0)
TURNS_DEG = (10.0, 30.0, 90.0, 180.0)
DRAWS = 8  # displaced poses per displacement and step


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model")
    parser.add_argument("data", type=Path)
    parser.add_argument("--split", default="test")
    parser.add_argument("--trajectories", type=int, default=40)
    parser.add_argument("--steps-per-trajectory", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()

    net = open_model(args.model)
    ds = TrajectoryDataset(
        args.data, args.split, sensors=net.sensors, map_channels=net.map_channels
    )
    gen = torch.Generator().manual_seed(args.seed)
    picks = spread_indices(len(ds), args.trajectories)
    labels = [f"shift {s:g} m" for s in SHIFTS_M] + [f"turn {t:g} deg" for t in TURNS_DEG]
    wins = {k: 0.0 for k in labels}
    gaps = {k: 0.0 for k in labels}
    count = 0
    with torch.no_grad():
        for i in picks:
            batch = collate_trajectories([ds[i]])
            bound = net.observation_model(MapBatch.from_batch(batch))
            obs = net.observations(batch)
            steps = batch["poses"].shape[1]
            for t in torch.randperm(steps, generator=gen)[: args.steps_per_trajectory].tolist():
                true = batch["poses"][0, t]
                cands = [true[None]]
                for s in SHIFTS_M:
                    phi = 2 * math.pi * torch.rand(DRAWS, generator=gen)
                    d = torch.stack([s * phi.cos(), s * phi.sin(), torch.zeros(DRAWS)], -1)
                    cands.append(true + d)
                for a in TURNS_DEG:
                    sign = torch.where(torch.rand(DRAWS, generator=gen) < 0.5, -1.0, 1.0)
                    d = torch.zeros(DRAWS, 3)
                    d[:, 2] = sign * math.radians(a)
                    cands.append(true + d)
                states = torch.cat(cands)[None]
                states[..., 2] = wrap_angle(states[..., 2])
                ll = bound(states, {k: v[:, t] for k, v in obs.items()})[0]
                for j, key in enumerate(labels):
                    block = ll[1 + j * DRAWS : 1 + (j + 1) * DRAWS]
                    wins[key] += float((block < ll[0]).float().mean())
                    gaps[key] += float((ll[0] - block).mean())
                count += 1
    result = {
        "model": args.model,
        "data": str(args.data),
        "split": args.split,
        "steps": count,
        "ranking_accuracy": {k: round(wins[k] / count, 4) for k in labels},
        "mean_loglik_gap": {k: round(gaps[k] / count, 4) for k in labels},
    }
    print("| displacement | ranking accuracy | mean log-likelihood gap |")
    print("|---|---|---|")
    for k in labels:
        print(f"| {k} | {result['ranking_accuracy'][k]:.3f} | {result['mean_loglik_gap'][k]:.3f} |")
    if args.json:
        atomic_write_text(args.json, json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
