"""The fast recipe's parts: the per-frame discriminative objective, house-grouped
batches, and the global-feature PF-net trained end to end at tiny scale."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch

from pfnets.data.dataset import TrajectoryDataset, collate_trajectories
from pfnets.evaluate import evaluate, task_config
from pfnets.localization import MapBatch, PFNetConfig, build_pfnet
from pfnets.runtime import seeded_generator
from pfnets.training import TrainConfig, run_batch, train
from pfnets.training.loop import _EpochSampler
from pfnets.training.objectives import nce_candidates, nce_loss

FAST = PFNetConfig(sensor="depth", map_features="global", orientation_bins=4,
                   observation_width=0.25)  # fmt: skip


def config(root, **changes) -> TrainConfig:
    base = TrainConfig(model=FAST, data=str(root), epochs=2, batch_size=4, particles=8,
                       bptt_steps=8, lr=1e-3, workers=0, seed=3, objectives=("obs_nce",),
                       nce_near=8, nce_far=8)  # fmt: skip
    return replace(base, **changes)


def test_nce_candidates_and_loss() -> None:
    maps = MapBatch(
        torch.zeros(2, 1, 100, 200),
        torch.tensor([[100, 200], [50, 60]]),
        torch.tensor([0.05, 0.1]),
        torch.tensor([[1.0, 2.0], [-3.0, 0.0]]),
    )
    truth = torch.tensor([[3.0, 3.0, 0.5], [0.0, 1.0, -3.0]])
    g = torch.Generator().manual_seed(0)
    c = nce_candidates(truth, maps, 500, 2000, 0.5, 0.5, g)
    assert c.shape == (2, 2501, 3)
    assert torch.equal(c[:, 0], truth)  # the true pose first, unchanged
    near = c[:, 1:501]
    assert (near[..., :2] - truth[:, None, :2]).std(dim=1).sub(0.5).abs().max() < 0.05
    far = c[:, 501:]
    # uniform over each map's own extent (x: width * res, y: height * res)
    assert far[0, :, 0].min() >= 1.0 and far[0, :, 0].max() <= 11.0
    assert far[1, :, 1].min() >= 0.0 and far[1, :, 1].max() <= 5.0
    assert far[0, :, 0].mean() == pytest.approx(6.0, abs=0.3)
    assert c[..., 2].abs().max() <= torch.pi
    # softmax cross-entropy of the first score: log(N) when all equal, ~0 when it wins
    assert nce_loss(torch.zeros(3, 10)).tolist() == pytest.approx([math.log(10)] * 3, rel=1e-6)
    assert float(nce_loss(torch.tensor([[50.0, 0, 0, 0]]))) < 1e-6


def test_obs_nce_gradients_reach_the_observation_model_only(train_data) -> None:
    ds = TrajectoryDataset(train_data, "train", sensors=("depth",))
    batch = collate_trajectories([ds[i] for i in range(4)])
    torch.manual_seed(0)
    net = build_pfnet(replace(FAST, learn_sigmas=True, sigma_t=0.05, sigma_r=0.05))
    grads = {}

    def step(loss):
        net.zero_grad(set_to_none=True)
        loss.backward()
        grads.update({n: p.grad for n, p in net.named_parameters()})

    run_batch(net, batch, config(train_data, bptt_steps=4), seeded_generator("cpu", 1), step=step)
    assert grads["transition.raw_sigmas"] is None  # the motion model plays no part
    observation = [n for n in grads if n.startswith("observation.")]
    assert len(observation) > 10
    for name in observation:
        assert grads[name] is not None and grads[name].abs().sum() > 0, name


@pytest.mark.parametrize("model", [FAST, PFNetConfig(sensor="depth")], ids=["fast", "faithful"])
def test_obs_nce_alone_lowers_its_loss(train_data, model) -> None:
    """Twelve updates on one batch of 4 trajectories x 4 steps: the loss falls from
    about log(17) = 2.83 (chance among 17 poses) by 15 % or more (22 % measured)."""
    ds = TrajectoryDataset(train_data, "train", sensors=("depth",), segment_length=4)
    batch = collate_trajectories([ds[i] for i in range(4)])
    torch.manual_seed(0)
    net = build_pfnet(model)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)

    def step(loss):
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    cfg = config(train_data, model=model, bptt_steps=4)
    losses = [run_batch(net, batch, cfg, seeded_generator("cpu", 1), step=step)["loss"]
              for _ in range(12)]  # fmt: skip
    assert losses[0] == pytest.approx(math.log(17), abs=0.5)
    assert min(losses[-3:]) < 0.85 * losses[0], losses


def test_house_grouped_batches() -> None:
    houses = [h for h in range(5) for _ in range(7)]  # 5 houses x 7 trajectories
    order = _EpochSampler(35, 0, 0, 0, None, houses=houses, group=3).order
    assert len(order) == 5 * 6  # each house's 7th trajectory waits for another epoch
    assert len(set(order)) == len(order)
    for i in range(0, len(order), 3):
        assert len({houses[j] for j in order[i : i + 3]}) == 1
    again = _EpochSampler(35, 0, 0, 0, None, houses=houses, group=3).order
    other = _EpochSampler(35, 0, 1, 0, None, houses=houses, group=3).order
    assert again == order and other != order
    with pytest.raises(ValueError, match="house_group"):
        TrainConfig(batch_size=8, house_group=3)


def test_fast_recipe_beats_odometry_on_its_training_data(train_data, tmp_path) -> None:
    """The shipped fast recipe's objectives (paper loss + obs_nce, one segment per
    trajectory, house-grouped batches) at tiny scale."""
    run = config(train_data, objectives=("pose_mse", "obs_nce"), house_group=4, epochs=8, lr=3e-3)
    summary = train(run, tmp_path / "run", progress=False)
    assert summary["finished"]
    m = evaluate(
        tmp_path / "run" / "model.pt",
        train_data,
        task_config("tracking", particles=30, steps=8, split="train"),
        progress=False,
    )
    assert m["rmse_cm"] < m["odometry_nf"]["rmse_cm"]
