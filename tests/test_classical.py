"""The classical particle filters (ROS AMCL's beam model and likelihood field): ray
casting against hand-computed ranges, the field against brute force, the true pose
outranking random ones, AMCL's odometry motion, the CLI, model files, bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from scipy import ndimage

from pfnets import raycast
from pfnets.cli import main
from pfnets.data.dataset import TrajectoryDataset, collate_trajectories
from pfnets.errors import ConfigError, ModelFileError
from pfnets.geometry import compose
from pfnets.localization import (
    AMCLOdometryMotion,
    FilterSettings,
    MapBatch,
    load_model,
    open_model,
    save_model,
)
from pfnets.localization.classical import (
    BeamModelPF,
    ClassicalConfig,
    LikelihoodFieldPF,
    scan_angles,
)

RES = 0.02


def box_map(width=6.0, depth=4.0, wall=0.1):
    """A (1, 1, H, W) map of one room [0, width] x [0, depth] inside walls ``wall`` thick,
    origin (-wall, -wall): free space pixels start at x = 0, y = 0."""
    w = int(round((width + 2 * wall) / RES))
    h = int(round((depth + 2 * wall) / RES))
    t = int(round(wall / RES))
    m = np.zeros((h, w), np.float32)
    m[:t], m[-t:], m[:, :t], m[:, -t:] = 1, 1, 1, 1
    return MapBatch(
        torch.from_numpy(m)[None, None],
        torch.tensor([[h, w]]),
        torch.tensor([RES]),
        torch.tensor([[-wall, -wall]]),
    )


def test_scan_layout_is_the_simulated_lidars():
    from pfnets.world.sensors import SensorConfig, lidar_angles

    np.testing.assert_allclose(scan_angles(54, 60.0), lidar_angles(SensorConfig()))


@pytest.mark.parametrize(
    ("pose", "angle", "expected"),
    [
        ((1.0, 2.0, 0.0), 0.0, 5.0),  # straight at the east wall (x = 6)
        ((1.0, 2.0, math.pi), 0.0, 1.0),  # west wall at x = 0
        ((3.0, 1.0, math.pi / 2), 0.0, 3.0),  # north wall at y = 4
        ((3.0, 1.0, 0.0), math.atan2(3.0, 3.0), 3.0 * math.sqrt(2)),  # to the corner (6, 4)
        ((3.0, 2.0, 0.3), math.atan2(2.0, 3.0) - 0.3, math.hypot(3.0, 2.0)),
    ],
)
def test_ray_cast_ranges_in_a_box_room(pose, angle, expected):
    maps = box_map()
    model = BeamModelPF()
    grids = model.observation_model(maps).grids
    out = np.zeros((1, 1), np.float32)
    raycast.cast_rays(grids.dist[0], -0.1, -0.1, RES, np.array([pose], np.float32),
                      np.array([math.cos(angle)], np.float32),
                      np.array([math.sin(angle)], np.float32), 10.0, out)  # fmt: skip
    # The first wall pixel whose centre-distance is under one pixel: within two pixels.
    assert out[0, 0] == pytest.approx(expected, abs=2 * RES)


def test_rays_are_cast_in_lockstep_blocks_with_the_same_ranges_as_one_by_one():
    # K not a multiple of the block, rays of every length, particles off the map: each
    # particle's ranges do not depend on the others cast beside it.
    maps = box_map()
    grids = BeamModelPF().observation_model(maps).grids
    rng = np.random.default_rng(0)
    states = np.stack([rng.uniform(-1.0, 7.0, 77), rng.uniform(-1.0, 5.0, 77),
                       rng.uniform(-math.pi, math.pi, 77)], 1).astype(np.float32)  # fmt: skip
    angles = scan_angles(54, 360.0)
    cb, sb = np.cos(angles).astype(np.float32), np.sin(angles).astype(np.float32)
    together = np.zeros((77, 54), np.float32)
    raycast.cast_rays(grids.dist[0], -0.1, -0.1, RES, states, cb, sb, 10.0, together)
    for i in (0, 8, 40, 76):
        alone = np.zeros((1, 54), np.float32)
        raycast.cast_rays(grids.dist[0], -0.1, -0.1, RES, states[i : i + 1], cb, sb, 10.0, alone)
        np.testing.assert_array_equal(together[i], alone[0])
    x, y = states[:, 0], states[:, 1]
    off = (x < -0.08) | (x > 6.16) | (y < -0.08) | (y > 4.16)  # on or past the map's ring
    assert off.any() and (together[off] == 10.0).all()
    inside = (x > 0.05) & (x < 5.95) & (y > 0.05) & (y < 3.95)
    assert (together[inside] < 7.3).all()  # the room's diagonal: every ray hits a wall


def test_the_ray_casters_grid_keeps_every_step_on_the_map():
    walls = np.zeros((30, 40), bool)
    walls[10:13, 5:35] = True
    grid = raycast.distance_grid(walls)
    exact = ndimage.distance_transform_edt(~walls)
    v, u = np.mgrid[:30, :40]
    ring = np.minimum(np.minimum(v, 29 - v), np.minimum(u, 39 - u))
    assert grid.dtype == np.uint8 and (grid[ring == 0] == 255).all()
    inner = ring > 0
    np.testing.assert_array_equal(grid[inner], np.minimum(exact, ring).astype(np.uint8)[inner])
    assert (grid[walls] == 0).all() and (grid[inner & ~walls] >= 1).all()


def test_rays_that_leave_the_map_or_the_range_read_max_range():
    maps = box_map(width=20.0)
    grids = BeamModelPF().observation_model(maps).grids
    out = np.zeros((1, 1), np.float32)
    args = (grids.dist[0], -0.1, -0.1, RES, np.array([[0.5, 2.0, 0.0]], np.float32))
    raycast.cast_rays(*args, np.ones(1, np.float32), np.zeros(1, np.float32), 10.0, out)
    assert out[0, 0] == pytest.approx(10.0)  # the east wall is 19.5 m away


def test_likelihood_field_matches_brute_force_distances():
    rng = np.random.default_rng(0)
    walls = (rng.random((40, 50)) < 0.03).astype(np.float32)
    maps = MapBatch(torch.from_numpy(walls)[None, None], torch.tensor([[40, 50]]),
                    torch.tensor([0.1]), torch.tensor([[1.0, -2.0]]))  # fmt: skip
    config = ClassicalConfig(max_obstacle_dist=0.8)
    field = LikelihoodFieldPF(config).observation_model(maps).grids.field[0]
    wall_pixels = np.argwhere(walls > 0)
    for v, u in [(0, 0), (10, 20), (39, 49), (25, 3), (17, 33)]:
        d = 0.1 * np.sqrt(((wall_pixels - [v, u]) ** 2).sum(1)).min()
        d = min(d, 0.8)
        p = config.z_hit * math.exp(-(d**2) / (2 * config.sigma_hit**2)) + config.z_rand / 10.0
        assert field[v, u] == pytest.approx(math.log(p), rel=1e-5)
    # The same distances as scipy's exact transform, everywhere.
    exact = np.minimum(0.1 * ndimage.distance_transform_edt(walls == 0), 0.8)
    p = config.z_hit * np.exp(-(exact**2) / (2 * config.sigma_hit**2)) + config.z_rand / 10.0
    np.testing.assert_allclose(field, np.log(p), rtol=1e-5)


def test_field_score_of_an_endpoint_is_looked_up_where_the_beam_ends():
    maps = box_map()
    obs = LikelihoodFieldPF(ClassicalConfig(beams=1, fov_deg=1.0)).observation_model(maps)
    state = torch.tensor([[[1.0, 2.0, 0.0]]])  # facing the east wall 5 m away
    hit, short = obs(state, torch.tensor([[5.0]])), obs(state, torch.tensor([[3.0]]))
    assert float(hit) > float(short)
    assert float(obs(state, torch.tensor([[10.0]]))) == 0.0  # max range: no endpoint


@pytest.mark.parametrize("cls", [BeamModelPF, LikelihoodFieldPF])
@pytest.mark.parametrize("combine", ["product", "amcl"])
def test_the_true_pose_outranks_random_poses_in_a_walls_only_house(tiny_dataset, cls, combine):
    ds = TrajectoryDataset(tiny_dataset, "test", sensors=("lidar_w",))
    batch = collate_trajectories([ds[0]])
    obs = cls(ClassicalConfig(combine=combine)).observation_model(MapBatch.from_batch(batch))
    g = torch.Generator().manual_seed(0)
    for t in (0, 3, 7):
        true = batch["poses"][:, t : t + 1]
        spread = torch.tensor([3.0, 3.0, math.pi])
        others = true + spread * (2 * torch.rand(1, 300, 3, generator=g) - 1)
        scan = {"lidar_w": batch["lidar_w"][:, t]}
        score, rivals = float(obs(true, scan)), obs(others, scan)[0]
        # The beam model casts every beam: no random pose matches. The likelihood field
        # only looks where beams end, so a pose whose endpoints graze other walls or
        # built-ins may tie; still, at most 3 % of them may beat the truth (a broken
        # model would lose to about half).
        beaten = float((rivals >= score).float().mean())
        assert beaten == 0.0 if cls is BeamModelPF else beaten <= 0.03, (t, beaten)


def test_amcl_motion_is_exact_without_noise_and_spreads_with_it():
    states = torch.tensor([[[1.0, 2.0, 0.3], [0.0, 0.0, -2.0]]])
    control = torch.tensor([[0.4, 0.1, 0.2]])
    exact = AMCLOdometryMotion((0.0, 0.0, 0.0, 0.0))(states, control)
    torch.testing.assert_close(exact, compose(states, control[:, None].expand_as(states)))
    g = torch.Generator().manual_seed(0)
    many = torch.zeros(1, 20000, 3)
    moved = AMCLOdometryMotion((0.0, 0.0, 0.1, 0.0), g)(many, torch.tensor([[0.5, 0.0, 0.0]]))
    # Translation noise only: std sqrt(alpha3) * 0.5 along x, none across or in heading.
    assert moved[..., 0].mean() == pytest.approx(0.5, abs=4 * 0.158 / math.sqrt(20000))
    assert moved[..., 0].std() == pytest.approx(math.sqrt(0.1) * 0.5, rel=0.03)
    assert moved[..., 1].abs().max() < 1e-6 and moved[..., 2].abs().max() < 1e-6


def test_motion_choice_follows_the_config_and_the_task():
    settings = FilterSettings.for_task(resample=True, sigma_t=0.04, sigma_r_deg=5.0)
    paper = BeamModelPF().transition_model(settings)
    assert paper.transition.sigmas.tolist() == pytest.approx([0.04, math.radians(5)], rel=1e-5)
    amcl = BeamModelPF(ClassicalConfig(motion="amcl")).transition_model(settings)
    assert isinstance(amcl, AMCLOdometryMotion)


def test_classical_models_save_and_load_their_settings(tmp_path):
    model = open_model("beam", ["sigma_hit=0.1", "combine=amcl"], sensor="lidar")
    loaded, _ = load_model(save_model(tmp_path / "beam.pt", model))
    assert isinstance(loaded, BeamModelPF) and loaded.config == model.config
    assert loaded.sensors == ("lidar",)


def test_bad_settings_are_one_line_errors():
    for fields, message in [
        (dict(sensor="rgb"), "sensor: expected one of"),
        (dict(combine="max"), "combine: expected product or amcl"),
        (dict(sigma_hit=0.0), "sigma_hit"),
        (dict(z_rand=0.0), "z_rand, z_max: must be > 0"),
        (dict(motion="ackermann"), "motion: expected paper or amcl"),
    ]:
        with pytest.raises(ConfigError, match=message):
            ClassicalConfig(**fields)
    with pytest.raises(ModelFileError, match="neither a model kind"):
        open_model("sonar")
    obs = BeamModelPF().observation_model(box_map())
    with pytest.raises(ValueError, match=r"expected lidar_w scans of shape \(B, beams\)"):
        obs(torch.zeros(1, 3, 3), torch.zeros(1, 10))


def test_evaluate_runs_a_classical_filter_from_the_command_line(tiny_dataset, tmp_path, capsys):
    code = main(["evaluate", "--model", "likelihood-field", "--data", str(tiny_dataset),
                 "--task", "one-room", "--particles", "200", "--steps", "8", "--quiet",
                 "--json", "--out", str(tmp_path), "sigma_hit=0.3"])  # fmt: skip
    assert code == 0
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["model_kind"] == "likelihood-field"
    assert metrics["model_config"]["sigma_hit"] == 0.3
    assert metrics["trajectories"] == 2 and "odometry_nf" in metrics
    code = main(["evaluate", "--model", "staged-rgb", "--data", str(tiny_dataset), "--task",
                 "tracking", "--sensor", "lidar"])  # fmt: skip
    assert code == 2 and "--sensor and key=value settings are for" in capsys.readouterr().err


def test_injected_particles_are_uniform_over_the_maps_interior():
    from pfnets.localization.classical import InteriorSampler

    maps = box_map()  # free interior: x in [0, 6], y in [0, 4]
    poses = InteriorSampler(maps)(1, 20000, torch.Generator().manual_seed(0))
    xy = poses[0, :, :2]
    assert (xy[:, 0] >= 0).all() and (xy[:, 0] <= 6).all()
    assert (xy[:, 1] >= 0).all() and (xy[:, 1] <= 4).all()
    assert xy.mean(0).tolist() == pytest.approx([3.0, 2.0], abs=0.05)
    assert poses[0, :, 2].abs().max() <= math.pi


def test_a_classical_filter_with_injection_runs_the_task(tiny_dataset):
    from pfnets.evaluate import filter_trajectories, task_config
    from pfnets.filtering import Injection

    ds = TrajectoryDataset(tiny_dataset, "test", sensors=("lidar_w",))
    batch = collate_trajectories([ds[0], ds[1]])
    model = open_model("likelihood-field", ["inject=true"])
    config = task_config("one-room", particles=100, steps=8)
    pf = model.particle_filter(MapBatch.from_batch(batch), config.filter_settings)
    assert isinstance(pf.resampler, Injection)
    states = batch["poses"][:, :1].expand(2, 100, 3).contiguous()
    estimates, _ = filter_trajectories(model, batch, states, config, torch.Generator())
    assert estimates.shape == (2, 8, 3) and torch.isfinite(estimates).all()


def test_defaults_are_the_settings_tuned_on_the_houses():
    """``pfnets evaluate --model beam`` runs the tuned filter; ROS's is one override away."""
    beam, field = open_model("beam").config, open_model("likelihood-field").config
    assert (beam.sigma_hit, beam.combine) == (1.2, "amcl")
    assert (field.sigma_hit, field.combine) == (0.4, "amcl")
    ros = open_model("beam", ["sigma_hit=0.2", "combine=product"]).config
    assert (ros.sigma_hit, ros.combine, ros.z_hit, ros.z_rand) == (0.2, "product", 0.95, 0.05)
    assert BeamModelPF().config == beam and LikelihoodFieldPF().config == field
