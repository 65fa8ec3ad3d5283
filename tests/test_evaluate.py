"""Evaluation and the demo, end to end at tiny scale with an untrained model."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch
from test_tfrecord import record

from pfnets.cli import main
from pfnets.data import Dataset, open_dataset, spread_indices
from pfnets.data.beliefs import initial_particles
from pfnets.data.dataset import TrajectoryDataset, collate_trajectories
from pfnets.data.records import write_tfrecord
from pfnets.demo import run_demo
from pfnets.errors import ConfigError
from pfnets.evaluate import (
    TrajectoryBatches,
    _initial_beliefs,
    eval_config_from,
    evaluate,
    filter_batches,
    filter_trajectories,
    task_config,
    worker_jobs,
)
from pfnets.geometry import compose
from pfnets.localization import OdometryNF, PFNetConfig, build_pfnet, open_model, save_model
from pfnets.world.house_maps import FreeSpace


@pytest.fixture(scope="module")
def depth_model(tmp_path_factory):
    path = tmp_path_factory.mktemp("model") / "depth.pt"
    return save_model(path, build_pfnet(PFNetConfig(sensor="depth")))


def test_task_defaults_are_the_papers():
    t = task_config("tracking")
    assert (t.particles, t.steps, t.resample, t.sigma_t) == (300, 24, False, 0.0)
    r = task_config("one-room")
    assert (r.particles, r.steps, r.resample, r.sigma_t, r.sigma_r_deg) == (
        1000,
        100,
        True,
        0.04,
        5.0,
    )
    assert task_config("all-rooms", particles=500).particles == 500
    with pytest.raises(ValueError, match="^task: expected one of"):
        task_config("kidnapped")


def test_eval_config_from_reads_the_task_first_and_forces_the_noise_asked_for():
    config = eval_config_from(None, ["particles=7", "task=one-room"])
    assert (config.task, config.particles, config.steps) == ("one-room", 7, 100)
    assert eval_config_from("tracking", particles=None).particles == 300  # None: not given
    assert eval_config_from("tracking", ["particles=9"], particles=5).particles == 9
    assert eval_config_from("one-room", sigma_t=0.02).force_noise
    assert eval_config_from("one-room", ["sigma_r_deg=2"]).force_noise
    assert not eval_config_from("one-room", ["sigma_t=0.02", "force_noise=false"]).force_noise
    assert not eval_config_from("one-room").force_noise
    with pytest.raises(ValueError, match="^task: required, one of"):
        eval_config_from(None)


def test_evaluate_reports_both_methods(tiny_dataset, depth_model, tmp_path):
    m = evaluate(
        depth_model,
        tiny_dataset,
        task_config("one-room", particles=20, steps=8),
        out=tmp_path,
        progress=False,
    )
    for key in ("task", "particles", "trajectories", "rmse_cm", "mean_rmse_cm", "success_rate"):
        assert key in m and key in m["odometry_nf"] or key in ("task", "particles")
    assert m["trajectories"] == 2 and 0.0 <= m["success_rate"] <= 1.0
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved["odometry_nf"]["rmse_cm"] == pytest.approx(m["odometry_nf"]["rmse_cm"])
    for name in ("metrics.md", "error_over_time.png", "examples.png"):
        assert (tmp_path / name).stat().st_size > 0


def test_initial_beliefs_of_both_readers(tiny_dataset, tmp_path):
    # Evaluation asks the dataset for every trajectory's initial particles, seeded by
    # (seed, index): for HDF5 houses, drawn over the rooms' cells off the map's walls.
    write_tfrecord(tmp_path / "test.tfrecords", [record(0), record(1)])
    config = task_config("one-room", particles=30, seed=4)
    for root in (tiny_dataset, tmp_path):
        ds = open_dataset(root, "test", sensors=())
        assert isinstance(ds, Dataset)
        indices = [1, 0]
        batch = collate_trajectories([ds[i] for i in indices])
        states = _initial_beliefs(ds, config, batch, indices)
        assert states.shape == (2, 30, 3) and states.dtype == torch.float32
        for row, i in enumerate(indices):
            pose = batch["poses"][row, 0].double().numpy()
            rng = np.random.default_rng([4, i])
            if root == tiny_dataset:
                plan = ds.plan(0)
                cells = FreeSpace.from_plan(plan, robot_radius=0.0, resolution=0.05,
                                            include_furniture=False, connected=False)  # fmt: skip
                want = initial_particles("one-room", pose, 30, rng, plan, cells)
            else:
                want = ds.initial_particles("one-room", i, pose, 30, rng)
            assert torch.equal(states[row], torch.as_tensor(want, dtype=torch.float32))


def test_a_subsample_spreads_over_the_split():
    # Trajectories are stored house after house: a subsample must reach the last house.
    assert spread_indices(820, 5) == [0, 205, 410, 614, 819]
    assert spread_indices(10, 1) == [0]
    assert spread_indices(3, None) == spread_indices(3, 7) == [0, 1, 2]
    picked = spread_indices(820, 100)
    assert len(set(picked)) == 100 and picked == sorted(picked)


def test_odometry_nf_moves_particles_by_the_shifted_odometry(tiny_dataset):
    # Odometry-NF without noise: particle k at step t is compose(...compose(s_k, u_0)..., u_{t-1}).
    ds = TrajectoryDataset(tiny_dataset, "test", sensors=())
    batch = collate_trajectories([ds[0]])
    states = torch.randn(1, 5, 3, generator=torch.Generator().manual_seed(0))
    config = task_config("tracking", steps=None)
    _, beliefs = filter_trajectories(
        OdometryNF(), batch, states, config, torch.Generator(), return_beliefs=True
    )
    expected = states[0].double()
    odo = batch["odometry"][0].double()
    for t, belief in enumerate(beliefs):
        if t > 0:
            expected = compose(expected, odo[t - 1].expand_as(expected))
        assert torch.allclose(belief.states[0].double(), expected, atol=1e-4)


def test_demo_writes_figures(depth_model, tmp_path):
    m = run_demo(tmp_path, seed=1, model=str(depth_model), particles=30, steps=12, progress=False)
    assert len(m["error_per_step_cm"]) == 12
    for path in m["figures"].values():
        assert (tmp_path / path.split("/")[-1]).stat().st_size > 0
    assert (tmp_path / "localization.gif").read_bytes()[:3] == b"GIF"


def test_cli_errors_name_the_flag(tiny_dataset, tmp_path, capsys):
    def run(*argv):
        try:
            return main(list(argv))
        except SystemExit as e:
            return e.code

    assert (
        run("evaluate", "--model", "nope", "--data", str(tiny_dataset), "--task", "tracking") == 2
    )
    assert "--model" in capsys.readouterr().err
    model = ["--model", "staged-rgb"]
    assert run("evaluate", *model, "--data", str(tiny_dataset), "--task", "global") == 2
    assert "--task" in capsys.readouterr().err
    assert (
        run(
            "evaluate",
            "--model",
            "staged-rgb",
            "--data",
            str(tiny_dataset),
            "--task",
            "tracking",
            "--particles",
            "0",
        )
        == 2
    )
    assert "--particles" in capsys.readouterr().err
    assert run("train", "--out", str(tmp_path), "epochs=0") == 2
    assert "epochs" in capsys.readouterr().err
    with pytest.raises(ValueError, match="neither a model kind"):
        open_model(tmp_path / "missing.pt")


def test_the_plots_draw_a_point_by_its_weight():
    # A histogram filter's cells carry unequal mass: the drawing keeps the cells with at
    # least 1 % of the largest weight, each as opaque as the square root of its share.
    from matplotlib.figure import Figure

    from pfnets.viz import _localization_axes

    states = torch.tensor([[1.0, 1.0, 0.0], [2.0, 2.0, 0.0], [3.0, 3.0, 0.0]])
    example = {
        "batch": {
            "map": torch.zeros(1, 1, 50, 50),
            "map_resolution": torch.tensor([0.1]),
            "map_origin": torch.zeros(1, 2),
            "poses": torch.zeros(1, 1, 3),
        },
        "estimates": torch.zeros(1, 3),
        "particles": [states],
        "weights": [torch.tensor([0.75, 0.2475, 0.0025])],
    }
    ax = Figure().subplots()
    _localization_axes(ax, example, 0)
    points = ax.collections[0]
    assert points.get_offsets().tolist() == [[1.0, 1.0], [2.0, 2.0]]
    alphas = points.get_facecolors()[:, 3]
    np.testing.assert_allclose(alphas, [0.6, 0.6 * np.sqrt(0.2475 / 0.75)], rtol=1e-6)
    # Equal weights (a particle filter's after resampling) draw every particle alike.
    example["weights"] = [torch.full((3,), 1 / 3)]
    ax = Figure().subplots()
    _localization_axes(ax, example, 0)
    assert len(ax.collections[0].get_offsets()) == 3
    np.testing.assert_allclose(ax.collections[0].get_facecolors()[:, 3], 0.6)


def test_adaptive_resampling_kld_sampling_and_injection_are_evaluation_settings(tiny_dataset):
    """Past the paper (table (c)'s extra rows): ``resample_ess`` resamples only where the
    ESS / K falls below the share, ``kld_max`` lets the particle count follow the
    belief's spread, ``inject`` adds random particles; only on tasks that resample."""
    from pfnets.data.dataset import TrajectoryDataset, collate_trajectories
    from pfnets.localization import MapBatch

    ess = task_config("one-room", resample_ess=0.5).filter_settings
    assert ess.resample_every is None and ess.resample_ess == 0.5
    assert task_config("tracking", resample_ess=0.5).filter_settings.resample_ess is None
    with pytest.raises(ConfigError, match="resample_ess: expected a share"):
        task_config("one-room", resample_ess=1.5)
    model = open_model("beam", sensor="lidar_w")
    ds = TrajectoryDataset(tiny_dataset, "valid", sensors=("lidar_w",))
    batch = collate_trajectories([ds[0]])
    maps = MapBatch.from_batch(batch)
    pf = model.particle_filter(maps, ess)
    assert pf.schedule.ess_threshold == 0.5 and pf.schedule.every is None
    # KLD-sampling from K = 1,000 in one room: the count adapts to the belief's spread
    # (tests/test_filtering_recovery.py: how); a room-wide belief over 6 steps takes the most.
    config = task_config("one-room", particles=1000, steps=6, kld_max=1500)
    example: dict = {}
    evaluate(model, tiny_dataset, replace(config, split="valid"), progress=False,
             example=example)  # fmt: skip
    counts = [len(p) for p in example["particles"]]
    assert counts == [1500] * len(counts), counts
    from pfnets.filtering import KLDSampling

    assert isinstance(config.filter_settings.resampler_for(), KLDSampling)
    assert task_config("one-room").filter_settings.resampler_for() is not None
    # Injection: the learned kinds (the shared particle_filter) and the classical ones.
    from pfnets.filtering import Injection

    inject = task_config("one-room", inject=True).filter_settings
    assert not task_config("tracking", inject=True).filter_settings.inject
    fast = open_model("pfnet-fast", fresh=True, sensor="lidar_w")
    for net in (fast, model):
        resampler = net.particle_filter(maps, inject).resampler
        assert isinstance(resampler, Injection), type(net).__name__


def test_worker_jobs_keep_the_order_and_end_in_single_batches():
    plan = list(range(23))
    jobs = worker_jobs(plan, 4, 2)
    assert [b for job in jobs for b in job] == plan  # every batch once, in order
    # 23 - 2 x 4 = 15 batches: three jobs of four, then 11 single-batch jobs.
    assert [len(j) for j in jobs] == [4, 4, 4] + [1] * 11
    assert worker_jobs(plan[:5], 4, 2) == [[b] for b in range(5)]
    assert worker_jobs([], 4, 2) == []


def test_worker_processes_give_the_same_numbers(train_data, depth_model):
    # Four batches of one trajectory in jobs of one batch: two workers each filter two,
    # and what they gather equals one process's (each batch's random streams depend on
    # its position only; one thread in both, so the same float sums).
    config = task_config("one-room", particles=20, steps=8, split="valid", batch_size=1)
    net = open_model(depth_model).eval()
    ds = open_dataset(train_data, "valid", sensors=net.sensors, map_channels=net.map_channels)
    plan = [(i, [i]) for i in range(4)]
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        one = TrajectoryBatches(net, OdometryNF(), ds, config, torch.device("cpu"))
        filter_batches(one, plan, first_example := {})
        two = TrajectoryBatches(net, OdometryNF(), ds, config, torch.device("cpu"))
        filter_batches(two, plan, example := {}, workers=2, model=depth_model,
                       data=train_data, job_batches=1)  # fmt: skip
        whole = evaluate(depth_model, train_data, config, progress=False, workers=2)
    finally:
        torch.set_num_threads(threads)
    for a, b in zip(one.estimates + one.odometry, two.estimates + two.odometry, strict=True):
        np.testing.assert_array_equal(a, b)
    assert len(two.estimates) == 4 and torch.equal(example["estimates"], first_example["estimates"])
    assert whole["trajectories"] == 4  # fewer batches than workers x 4: jobs of one
    with pytest.raises(ConfigError, match="^workers: expected an integer >= 1"):
        evaluate(depth_model, train_data, config, progress=False, workers=0)
