"""The LSTM network baseline (kind ``lstm-net``): dead reckoning when untrained, its start
from the initial particles, its hidden state across BPTT segments, training, evaluation
and model files."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from pfnets.cli import main
from pfnets.config import load_yaml
from pfnets.data import collate_trajectories, open_dataset
from pfnets.errors import ConfigError
from pfnets.evaluate import evaluate, task_config
from pfnets.filtering import Belief
from pfnets.localization import (
    FilterSettings,
    LSTMBelief,
    LSTMNet,
    LSTMNetConfig,
    MapBatch,
    load_model,
    open_model,
    save_model,
    shifted_controls,
)
from pfnets.runtime import seeded_generator
from pfnets.training import LSTMTrainConfig, build_model, optimizer_step, run_batch
from pfnets.training.transfer import transfer_weights

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def _net(sensor: str = "lidar_w", seed: int = 0, **fields) -> LSTMNet:
    torch.manual_seed(seed)
    config = LSTMNetConfig(sensor=sensor, observation_width=0.25, hidden_size=16, **fields)
    return LSTMNet(config).eval()


def _kicked(net: LSTMNet, seed: int = 1, scale: float = 0.05) -> LSTMNet:
    """``net`` with a random (non-zero) correction layer: its corrections then matter."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        net.correction.weight.copy_(scale * torch.randn(net.correction.weight.shape, generator=g))
        net.correction.bias.copy_(scale * torch.randn(3, generator=g))
    return net


def _room(batch: int) -> MapBatch:
    """A 6 m x 4 m walled room with a pillar, 5 cm pixels, as ``batch`` views."""
    walls = np.zeros((80, 120), bool)
    walls[:3], walls[-3:], walls[:, :3], walls[:, -3:] = True, True, True, True
    walls[30:45, 50:60] = True
    return MapBatch.from_grid(walls, 0.05, (0.0, 0.0)).expand(batch)


def _inputs(sensor: str, batch: int, steps: int, seed: int = 0):
    """Random initial particles (B, 10, 3), odometry (B, T, 3) and readings of ``sensor``."""
    g = torch.Generator().manual_seed(seed)
    centre = torch.tensor([2.0, 1.5, 0.3]) + 0.5 * torch.randn(batch, 1, 3, generator=g)
    particles = centre + torch.tensor([0.3, 0.3, 0.5]) * torch.randn(batch, 10, 3, generator=g)
    odometry = torch.stack(
        [
            0.1 + 0.2 * torch.rand(batch, steps, generator=g),
            0.05 * torch.randn(batch, steps, generator=g),
            0.3 * torch.randn(batch, steps, generator=g),
        ],
        -1,
    )
    if sensor == "lidar_w":
        readings = {"lidar_w": 0.5 + 9.5 * torch.rand(batch, steps, 54, generator=g)}
    else:
        readings = {"rgb": 255 * torch.rand(batch, steps, 3, 56, 56, generator=g)}
    return particles, odometry, readings


def _dead_reckoning(start: torch.Tensor, odometry: torch.Tensor) -> torch.Tensor:
    """The start (B, 3) moved by each step's odometry in turn (the step before's motion
    first: ``shifted_controls``), the paper's motion written out: (B, T, 3)."""
    pose, out = start, []
    for t in range(odometry.shape[1]):
        if t > 0:
            dx, dy, dth = odometry[:, t - 1].unbind(-1)
            x, y, th = pose.unbind(-1)
            cos, sin = torch.cos(th), torch.sin(th)
            heading = th + dth
            heading = heading - 2 * math.pi * torch.floor((heading + math.pi) / (2 * math.pi))
            pose = torch.stack([x + dx * cos - dy * sin, y + dx * sin + dy * cos, heading], -1)
        out.append(pose)
    return torch.stack(out, 1)


@pytest.mark.parametrize("sensor", ["lidar_w", "rgb"])
def test_an_untrained_net_is_dead_reckoning_exactly(sensor):
    net = _net(sensor)
    particles, odometry, readings = _inputs(sensor, 3, 7)
    with torch.no_grad():
        start = net.initial_belief(Belief(particles)).estimate
        out = net.particle_filter(_room(3)).run(
            Belief(particles), shifted_controls(odometry), readings, return_beliefs=True
        )
        kicked = _kicked(net).particle_filter(_room(3))
        moved = kicked.run(Belief(particles), shifted_controls(odometry), readings).estimates
    assert torch.equal(out.estimates, _dead_reckoning(start, odometry))
    # The same in float64, composed independently of the float32 order of operations.
    pose, want = start.double().numpy(), []
    for t in range(odometry.shape[1]):
        if t > 0:
            dx, dy, dth = odometry[:, t - 1].double().numpy().T
            c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
            pose = np.stack([pose[:, 0] + c * dx - s * dy, pose[:, 1] + s * dx + c * dy,
                             pose[:, 2] + dth], -1)  # fmt: skip
        want.append(pose)
    got = out.estimates.double().numpy()
    np.testing.assert_allclose(got[..., :2], np.stack(want, 1)[..., :2], atol=1e-5)
    wrapped = np.angle(np.exp(1j * (got[..., 2] - np.stack(want, 1)[..., 2])))
    assert np.abs(wrapped).max() < 1e-5
    # The beliefs: one particle at the estimate, weight 1, the LSTM's memory with them.
    assert all(isinstance(b, LSTMBelief) and b.states.shape == (3, 1, 3) for b in out.beliefs)
    assert torch.equal(out.beliefs[-1].mean((2,)), out.estimates[:, -1])
    # A non-zero correction layer moves the estimates off dead reckoning.
    assert (moved - out.estimates)[..., :2].abs().max() > 0.01


def test_the_initial_estimate_is_the_particles_mean_and_their_spread_the_lstm_state():
    # Headings across +-pi: the circular mean lies at the seam, the arithmetic one at 0.
    states = torch.tensor(
        [
            [[1.0, 2.0, math.pi - 0.1], [2.0, 2.5, -math.pi + 0.1], [1.5, 3.5, math.pi - 0.3],
             [3.0, 1.0, -math.pi + 0.2]],
            [[4.0, 1.0, 0.5], [4.5, 1.2, 0.7], [4.2, 0.8, 0.4], [3.9, 1.4, 0.2]],
        ]
    )  # fmt: skip
    log_weights = torch.log(torch.tensor([[0.1, 0.2, 0.3, 0.4], [0.25, 0.25, 0.25, 0.25]]))
    net = _net()
    with torch.no_grad():
        belief = net.initial_belief(Belief(states, log_weights))
    w = log_weights.exp().double().numpy()
    s = states.double().numpy()
    xy = (w[..., None] * s[..., :2]).sum(1)
    theta = np.arctan2((w * np.sin(s[..., 2])).sum(1), (w * np.cos(s[..., 2])).sum(1))
    est = belief.estimate.double().numpy()
    np.testing.assert_allclose(est[:, :2], xy, atol=1e-6)
    assert np.abs(np.angle(np.exp(1j * (est[:, 2] - theta)))).max() < 1e-6
    assert abs(est[0, 2]) > 3.0  # at the seam, not at 0
    # The spread: weighted standard deviations, the heading's wrapped about its mean.
    residual = np.angle(np.exp(1j * (s[..., 2] - theta[:, None])))
    spread = np.stack(
        [np.sqrt((w * (s[..., i] - xy[:, i, None]) ** 2).sum(1)) for i in (0, 1)]
        + [np.sqrt((w * residual**2).sum(1))],
        -1,
    )
    assert spread[0, 2] < 0.3  # the heading spread of the seam's particles is small
    with torch.no_grad():
        h, c = net.initial(torch.tensor(spread, dtype=torch.float32)).chunk(2, -1)
    torch.testing.assert_close(belief.memory[0], torch.tanh(h), atol=1e-5, rtol=0)
    torch.testing.assert_close(belief.memory[1], c, atol=1e-5, rtol=0)
    # An untrained run's first estimate (no motion yet, zero correction) is that mean.
    _, odometry, readings = _inputs("lidar_w", 2, 3)
    with torch.no_grad():
        out = net.particle_filter(_room(2)).run(
            Belief(states, log_weights), shifted_controls(odometry), readings
        )
    assert torch.equal(out.estimates[:, 0], belief.estimate)


def test_the_hidden_state_carries_across_truncated_bptt_segments():
    net = _kicked(_net())
    particles, odometry, readings = _inputs("lidar_w", 2, 10, seed=3)
    controls = shifted_controls(odometry)
    pf = net.particle_filter(_room(2))
    with torch.no_grad():
        whole = pf.run(Belief(particles), controls, readings).estimates
        segments = list(pf.run_truncated(Belief(particles), controls, readings, segment_length=4))
        # As training runs it: the segment's observation features computed once for it.
        prepared = list(
            pf.run_truncated(
                Belief(particles), controls, readings, segment_length=4,
                prepare_observations=net.segment_observations,
            )
        )  # fmt: skip
    assert [(s.start, s.stop) for s in segments] == [(0, 4), (4, 8), (8, 10)]
    assert all(isinstance(s.final, LSTMBelief) for s in segments)
    assert torch.equal(torch.cat([s.estimates for s in segments], 1), whole)
    torch.testing.assert_close(torch.cat([s.estimates for s in prepared], 1), whole)
    # Restarting the second segment without the memory (from its start estimate alone)
    # changes it: the carried hidden state is what makes the two runs equal.
    first = segments[0].final
    with torch.no_grad():
        restarted = pf.run(Belief(first.states), controls[:, 4:8], {
            "lidar_w": readings["lidar_w"][:, 4:8]}).estimates  # fmt: skip
    assert (restarted - whole[:, 4:8]).abs().max() > 1e-3
    # Between segments the belief is cut from the graph, memory included.
    grad = net.train().particle_filter(_room(2))
    segment = next(grad.run_truncated(Belief(particles), controls, readings, segment_length=4))
    assert segment.final.memory[0].grad_fn is not None
    cut = segment.final.detach()
    assert isinstance(cut, LSTMBelief)
    assert all(m.grad_fn is None for m in (cut.states, *cut.memory))


def test_the_task_noise_and_resampling_do_not_apply():
    net = _kicked(_net())
    particles, odometry, readings = _inputs("lidar_w", 2, 5)
    settings = FilterSettings.for_task(True, 0.04, 5.0, force_noise=True)
    runs = []
    for seed in (1, 2):
        gen = torch.Generator().manual_seed(seed)
        with torch.no_grad():
            pf = net.particle_filter(_room(2), settings, gen)
            runs.append(pf.run(Belief(particles), shifted_controls(odometry), readings,
                               generator=gen).estimates)  # fmt: skip
    assert torch.equal(runs[0], runs[1])


def test_it_scores_no_poses():
    net = _net()
    with pytest.raises(ConfigError, match="lstm-net scores no poses"):
        net.observation_model(_room(1))
    with pytest.raises(ConfigError, match="lstm-net scores no poses"):
        net.particle_filter(_room(1)).observation(torch.zeros(1, 1, 3), None)
    with pytest.raises(ConfigError, match="kind: expected 'lstm-net'"):
        LSTMTrainConfig(kind="pfnet")
    with pytest.raises(ConfigError, match="hidden_size"):
        LSTMNetConfig(hidden_size=0)
    with pytest.raises(ConfigError, match="unknown sensor"):
        LSTMNetConfig(sensor="sonar")


def test_a_model_file_reproduces_the_outputs(tmp_path):
    # RGB through the camera front end: every layer of the net in the file.
    net = _kicked(_net("rgb", front_end=True))
    particles, odometry, readings = _inputs("rgb", 2, 4)
    path = save_model(tmp_path / "lstm.pt", net, {"note": "round trip"})
    loaded, extra = load_model(path)
    assert isinstance(loaded, LSTMNet) and loaded.config == net.config
    assert extra == {"note": "round trip"}
    with torch.no_grad():
        a = net.particle_filter(_room(2)).run(
            Belief(particles), shifted_controls(odometry), readings
        )
        b = loaded.particle_filter(_room(2)).run(
            Belief(particles), shifted_controls(odometry), readings
        )
    assert torch.equal(a.estimates, b.estimates)
    assert (a.estimates[:, 1:, :2] - particles.mean(1, keepdim=True)[..., :2]).abs().max() > 0
    fresh = open_model("lstm-net", fresh=True, sensor="rgb", front_end=True,
                       observation_width=0.25, hidden_size=16)  # fmt: skip
    assert isinstance(fresh, LSTMNet) and fresh.config == net.config


def _train_config(data: Path, **changes) -> LSTMTrainConfig:
    model = LSTMNetConfig(sensor="lidar_w", observation_width=0.25, hidden_size=32)
    base = LSTMTrainConfig(model=model, data=str(data), batch_size=4, particles=8, lr=1e-3,
                           workers=0, seed=0, device="cpu")  # fmt: skip
    return replace(base, **changes)


def test_a_few_training_steps_lower_the_loss(tiny_dataset):
    config = _train_config(tiny_dataset)
    torch.manual_seed(config.seed)
    model = build_model(config)
    assert isinstance(model, LSTMNet)
    ds = open_dataset(tiny_dataset, "train", sensors=model.sensors, map_channels=model.map_channels)
    batch = collate_trajectories([ds[i] for i in range(4)])
    optimizer = torch.optim.RMSprop(model.parameters(), lr=config.lr, alpha=0.9, eps=1e-10)
    step = optimizer_step(model, optimizer, config.l2)
    model.train()
    losses = [
        run_batch(model, batch, config, seeded_generator("cpu", 0, 0, 0), step=step)["loss"]
        for _ in range(6)
    ]
    assert all(math.isfinite(v) for v in losses)
    assert sum(losses[-2:]) / 2 < 0.8 * losses[0], losses
    # The objectives that score poses do not apply: a one-line error names them.
    with pytest.raises(ConfigError, match="lstm-net scores no poses"):
        run_batch(model, batch, replace(config, objectives=("pose_mse", "obs_nce")),
                  seeded_generator("cpu", 0))  # fmt: skip


def test_evaluate_runs_one_room_and_tracking(tiny_dataset, tmp_path):
    net = _kicked(_net(), scale=0.01)
    for task, kwargs in (("tracking", {}), ("one-room", {"particles": 200})):
        out = tmp_path / task if task == "one-room" else None
        m = evaluate(net, tiny_dataset, task_config(task, device="cpu", **kwargs), out=out,
                     progress=False)  # fmt: skip
        assert m["task"] == task and m["trajectories"] == 2
        assert math.isfinite(m["rmse_cm"]) and 0 <= m["success_rate"] <= 1
        assert math.isfinite(m["odometry_nf"]["rmse_cm"])
    # The report (metrics and the plots of the particles: here one, the estimate).
    assert {"metrics.json", "error_over_time.png", "examples.png"} <= {
        p.name for p in (tmp_path / "one-room").iterdir()
    }


def test_pfnets_train_runs_the_configs_from_the_staged_models(tiny_dataset, tmp_path):
    out = tmp_path / "run"
    args = ["train", "--config", str(CONFIGS / "lstm-net-lidar-w.yaml"), "--data",
            str(tiny_dataset), "--out", str(out), "--quiet", "batch_size=2", "epochs=1",
            "max_batches=1", "max_valid_batches=1", "workers=0", "device=cpu"]  # fmt: skip
    assert main(args) == 0
    model, extra = load_model(out / "model.pt")
    assert isinstance(model, LSTMNet) and model.sensors == ("lidar_w",)
    assert extra["train_config"]["kind"] == "lstm-net"
    source = extra["stages"][-1]["init_from"][0]
    assert source["source"] == "staged-lidar-w"
    assert {"map_branch", "observation_branch", "joint"} <= set(source["layers"])
    # The frozen map side is the staged model's, bitwise; the rest was trained.
    staged = open_model("staged-lidar-w").state_dict()
    own = model.state_dict()
    for key, value in own.items():
        if key.startswith("observation.map_branch."):
            assert torch.equal(value, staged[key]), key
    assert not torch.equal(own["correction.weight"], torch.zeros_like(own["correction.weight"]))
    # The RGB config: a camera front end, encoder and map side from staged-rgb.
    rgb = load_yaml(LSTMTrainConfig, CONFIGS / "lstm-net-rgb.yaml")
    assert rgb.model.front_end and "front_end" in rgb.freeze
    net = build_model(rgb)
    records = transfer_weights(net, rgb.init_from)
    assert {"front_end", "map_branch", "observation_branch", "joint"} <= set(records[0]["layers"])
