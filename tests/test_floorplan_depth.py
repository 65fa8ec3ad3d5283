"""The floor-plan-depth localizer: rays to image columns, the likelihood of a perfect
predictor, per-frame training (it lowers the ray error; a resumed run ends where an
uninterrupted one does), the model file, the command line, bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from pfnets.cli import main
from pfnets.data.dataset import TrajectoryDataset, collate_trajectories
from pfnets.data.frames import load_frames
from pfnets.errors import ConfigError
from pfnets.localization import (
    FloorplanDepthConfig,
    FloorplanDepthPF,
    MapBatch,
    load_model,
    ray_nll,
)
from pfnets.localization.ray_net import column_resampler
from pfnets.training import config_kind
from pfnets.training.frames import FrameTrainConfig, ray_errors, train_frames


def test_rays_are_interpolated_from_the_columns_they_cross():
    m = column_resampler(54, 60.0, 60.0, 56).numpy()
    np.testing.assert_allclose(m.sum(1), 1.0, atol=1e-6)
    centre = m @ np.arange(56)  # the column each ray reads, fractional
    # Left to right, symmetric about the middle; the outermost rays (half a ray inside the
    # 60 degree view) fall within the outermost columns.
    assert (np.diff(centre) > 0).all()
    np.testing.assert_allclose(centre + centre[::-1], 55.0, atol=1e-5)
    assert 0 <= centre[0] < 1.5 and 53.5 < centre[-1] <= 55
    # A ray at angle a reads the column where tan(a) puts it, not where a would.
    a = math.radians(30 - 0.5 * 60 / 54 - 10 * 60 / 54)  # ray 10
    assert centre[10] == pytest.approx((1 - math.tan(a) / math.tan(math.radians(30))) * 28 - 0.5)


def test_the_laplace_nll_is_smallest_at_the_target_and_penalizes_overconfidence():
    target = torch.full((1, 3), 2.0)
    scale = torch.full((1, 3), 0.1)
    at, off = ray_nll(target, scale, target), ray_nll(target + 0.5, scale, target)
    assert (at < off).all()
    assert float(at[0, 0]) == pytest.approx(math.log(0.2))
    # 0.5 m off: a scale of 0.5 m explains it better than 0.1 m.
    assert (ray_nll(target + 0.5, scale * 5, target) < off).all()
    g = ray_nll(target + 0.5, scale, target, "gaussian")
    assert float(g[0, 0]) == pytest.approx(0.5 * 25 + math.log(0.1) + 0.5 * math.log(2 * math.pi))


def test_a_perfect_range_predictor_ranks_the_true_pose_above_random_poses(tiny_dataset):
    ds = TrajectoryDataset(tiny_dataset, "test", sensors=("lidar_w",))
    batch = collate_trajectories([ds[0]])
    model = FloorplanDepthPF(FloorplanDepthConfig(z_rand=0.05, ray_weight=0.5))
    obs = model.observation_model(MapBatch.from_batch(batch))
    g = torch.Generator().manual_seed(0)
    for t in (0, 3, 7):
        true = batch["poses"][0, t : t + 1]
        spread = torch.tensor([3.0, 3.0, math.pi])
        others = true + spread * (2 * torch.rand(300, 3, generator=g) - 1)
        poses = torch.cat([true, others]).numpy()[None]
        # The network's place taken by the LIDAR-W scan itself, 5 cm sure of each ray.
        mean = batch["lidar_w"][:, t].numpy()
        score = obs.score(poses, mean, np.full_like(mean, 0.05))[0]
        assert (score[1:] < score[0]).all(), t


def test_the_scale_floor_widens_the_likelihood_around_the_true_pose(tiny_dataset):
    ds = TrajectoryDataset(tiny_dataset, "test", sensors=("lidar_w",))
    batch = collate_trajectories([ds[0]])
    maps = MapBatch.from_batch(batch)
    true = batch["poses"][0, 2]
    # The true pose, one 0.3 m and 5 degrees off, one 2 m off.
    poses = (true + torch.tensor([[0, 0, 0], [0.3, 0, 0.087], [2.0, 0, 0]])).numpy()[None]
    mean = batch["lidar_w"][:, 2].numpy()
    scale = np.full_like(mean, 0.05)
    scores = {}
    for floor in (0.0, 0.3):
        config = FloorplanDepthConfig(z_rand=0.05, ray_weight=0.5, scale_floor=floor)
        obs = FloorplanDepthPF(config).observation_model(maps)
        scores[floor] = obs.score(poses, mean, scale)[0]
        assert scores[floor][0] > scores[floor][1] > scores[floor][2], floor
    # In quadrature: a floor of 0.3 m on a 5 cm scale is the unfloored likelihood of a
    # sqrt(0.05^2 + 0.3^2) m scale.
    plain = FloorplanDepthPF(FloorplanDepthConfig(z_rand=0.05, ray_weight=0.5))
    widened = np.full_like(mean, math.hypot(0.05, 0.3))
    wide = plain.observation_model(maps).score(poses, mean, widened)
    np.testing.assert_allclose(scores[0.3], wide[0], rtol=1e-5)
    # The near pose loses far less against the true one with the floor: the particles
    # that surround the truth keep their weight.
    assert scores[0.3][0] - scores[0.3][1] < 0.5 * (scores[0.0][0] - scores[0.0][1])


def test_the_observation_model_scores_frames_through_the_network(tiny_dataset):
    ds = TrajectoryDataset(tiny_dataset, "test", sensors=("depth",))
    batch = collate_trajectories([ds[0], ds[1]])
    torch.manual_seed(0)
    model = FloorplanDepthPF(FloorplanDepthConfig(sensor="depth")).eval()
    obs = model.observation_model(MapBatch.from_batch(batch))
    states = batch["poses"][:, :1] + torch.randn(2, 20, 3) * 0.3
    frame = {"depth": batch["depth"][:, 0]}
    out = obs(states, frame)
    assert out.shape == (2, 20) and torch.isfinite(out).all()
    mean, scale = model.predict(frame)
    expected = obs.score(states.numpy(), mean.detach().numpy(), scale.detach().numpy())
    np.testing.assert_allclose(out.numpy(), expected)


@pytest.fixture(scope="module")
def depth_run(tiny_dataset, tmp_path_factory):
    """A short per-frame run on the tiny dataset (24 training frames): its config,
    directory and summary."""
    out = tmp_path_factory.mktemp("fpd-run")
    config = FrameTrainConfig(
        model=FloorplanDepthConfig(sensor="depth", width=8),
        data=str(tiny_dataset),
        epochs=10,
        batch_size=8,
        lr=3e-3,
        valid_frames=10,
        log_every=2,
    )
    summary = train_frames(config, out, progress=False)
    return config, out, summary


def test_per_frame_training_lowers_the_ray_error(depth_run, tiny_dataset):
    config, out, summary = depth_run
    frames = load_frames(tiny_dataset, "train", ("depth", "lidar_w"))
    torch.manual_seed(config.seed)
    before = ray_errors(FloorplanDepthPF(config.model), frames)
    after = ray_errors(load_model(out / "model.pt")[0], frames)
    # 10 epochs of 3 batches: the mean error (1.2 m untrained) falls by a quarter.
    assert after["abs_error_m"] < 0.75 * before["abs_error_m"], (before, after)
    assert after["nll"] < before["nll"]
    assert len(summary["epochs"]) == 10 and summary["global_step"] == 30
    rows = (out / "epochs.csv").read_text().splitlines()
    assert rows[0].startswith("epoch,global_step,valid_nll") and len(rows) == 11


def test_a_resumed_per_frame_run_ends_with_the_same_weights(depth_run, tmp_path):
    config, out, _ = depth_run
    first = train_frames(
        FrameTrainConfig(**{**vars(config), "stop_after_batches": 5, "checkpoint_minutes": 0}),
        tmp_path,
        progress=False,
    )
    assert first["epoch"] == 1 and first["position"] == 2
    train_frames(config, tmp_path, resume=True, progress=False)
    whole, resumed = load_model(out / "model.pt")[0], load_model(tmp_path / "model.pt")[0]
    for (name, a), b in zip(whole.state_dict().items(), resumed.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0, msg=name)


def test_the_model_file_round_trips_with_its_predictions(depth_run, tiny_dataset):
    _, out, _ = depth_run
    model, _ = load_model(out / "model.pt")
    assert isinstance(model, FloorplanDepthPF) and model.config.width == 8
    frames = load_frames(tiny_dataset, "valid", ("depth",)).subset(np.arange(4))
    depth = {"depth": torch.from_numpy(frames["depth"])[:, None].float() / 1000}
    again, _ = load_model(out / "model.pt")
    for a, b in zip(model.eval().predict(depth), again.eval().predict(depth), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_pfnets_train_and_evaluate_run_a_floorplan_depth_model(tiny_dataset, tmp_path, capsys):
    config = tmp_path / "fpd.yaml"
    config.write_text("kind: floorplan-depth\nmodel:\n  sensor: depth\n  width: 4\n")
    assert config_kind(config, None) == "floorplan-depth" and config_kind(None, None) is None
    out = tmp_path / "run"
    args = ["train", "--config", str(config), "--data", str(tiny_dataset), "--out", str(out)]
    assert main([*args, "--quiet", "epochs=1", "batch_size=16", "valid_frames=4"]) == 0
    assert config_kind(None, out) == "floorplan-depth"
    capsys.readouterr()
    code = main(["evaluate", "--model", str(out / "model.pt"), "--data", str(tiny_dataset),
                 "--task", "tracking", "--particles", "50", "--json", "--quiet",
                 "--out", str(tmp_path / "eval")])  # fmt: skip
    metrics = json.loads(capsys.readouterr().out)
    assert code == 0 and metrics["model_kind"] == "floorplan-depth"
    assert math.isfinite(metrics["rmse_cm"])


def test_bad_settings_are_one_line_errors():
    with pytest.raises(ConfigError, match="reads a camera"):
        FloorplanDepthConfig(sensor="lidar_w")
    with pytest.raises(ConfigError, match="density"):
        FloorplanDepthConfig(density="cauchy")
    with pytest.raises(ConfigError, match="camera_fov_deg"):
        FloorplanDepthConfig(fov_deg=90.0)
    with pytest.raises(ConfigError, match="scale_floor"):
        FloorplanDepthConfig(scale_floor=-0.1)
    with pytest.raises(ConfigError, match="kind"):
        FrameTrainConfig(kind="pfnet")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_per_frame_training_runs_on_cuda_with_bf16(tiny_dataset, tmp_path):
    config = FrameTrainConfig(
        model=FloorplanDepthConfig(sensor="rgb", width=8), data=str(tiny_dataset),
        epochs=2, batch_size=8, valid_frames=4, device="cuda", amp=True,
    )  # fmt: skip
    summary = train_frames(config, tmp_path, progress=False)
    model, _ = load_model(tmp_path / "model.pt")
    assert summary["global_step"] == 6 and math.isfinite(summary["epochs"][-1]["valid_nll"])
    assert isinstance(model, FloorplanDepthPF)


def test_amp_on_the_cpu_is_a_one_line_error(tiny_dataset, tmp_path):
    config = FrameTrainConfig(data=str(tiny_dataset), device="cpu", amp=True)
    with pytest.raises(ConfigError, match="amp"):
        train_frames(config, tmp_path, progress=False)


@pytest.mark.parametrize(("name", "sensor"), [("floorplan-depth-depth", "depth"),
                                              ("floorplan-depth-rgb", "rgb")])  # fmt: skip
def test_the_shipped_models_see_the_walls_of_unseen_houses(name, sensor, tiny_dataset):
    from pfnets.shipped import shipped_models

    model, _ = load_model(shipped_models()[name].path)
    assert isinstance(model, FloorplanDepthPF) and model.config.sensor == sensor
    frames = load_frames(tiny_dataset, "test", (sensor, "lidar_w"))
    errors = ray_errors(model, frames)
    # On their own valid split: median 4.7 cm (depth) and 18.4 cm (rgb); the tiny
    # preset's houses come from the same generator but none was seen in training.
    assert errors["median_error_m"] < (0.15 if sensor == "depth" else 0.4), errors
