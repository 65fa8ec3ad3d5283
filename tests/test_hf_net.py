"""The histogram filter (``pfnets.filtering.histogram``) and the HF network (kind ``hf-net``):
the motion, blur and observation updates, the belief from particles and its estimate, the
kind behind the common interface (scores as the fast PF-net whose weights it loads, trains,
evaluates, saves), and its training configs."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from pfnets.config import load_yaml
from pfnets.errors import ConfigError
from pfnets.evaluate import evaluate, task_config
from pfnets.filtering import Belief, DegenerateBeliefError, RunOutput, Segment, losses
from pfnets.filtering.histogram import (
    HistogramFilter,
    HistogramGrid,
    blur,
    estimate,
    motion_update,
    observation_update,
)
from pfnets.localization import (
    FilterSettings,
    HFNet,
    HFNetConfig,
    MapBatch,
    load_model,
    open_model,
    save_model,
    shifted_controls,
)
from pfnets.runtime import seeded_generator
from pfnets.training import HFTrainConfig, TrainConfig, config_kind, run_batch, trainer_for
from pfnets.training import train as train_end_to_end
from pfnets.training.loop import build_model
from pfnets.training.step import optimizer_step
from pfnets.training.transfer import freeze_layers, transfer_weights

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
TAU = 2 * math.pi


def one_hot(grid: HistogramGrid, o: int, i: int, j: int) -> torch.Tensor:
    log = torch.full((grid.batch_size, *grid.shape), -math.inf)
    log[:, o, i, j] = 0.0
    return log


def grid_of(bins: int = 16, height: int = 20, width: int = 24, cell: float = 0.4) -> HistogramGrid:
    return HistogramGrid(torch.tensor([[1.0, -2.0]]), cell, bins, height, width)


# ----------------------------------------------------------------------- motion update
@pytest.mark.parametrize(
    ("o", "odometry", "expected"),
    [
        # heading 0 (east): 2 cells forward = 2 columns on; turn 2 bins.
        (0, (0.8, 0.0, 2 * TAU / 16), {(2, 10, 14): 1.0}),
        # heading 90 degrees (bin 4): forward is +y, left is -x.
        (4, (0.8, 0.4, 0.0), {(4, 12, 11): 1.0}),
        # heading 180 (bin 8): forward is -x; a turn of -1 bin.
        (8, (1.2, 0.0, -TAU / 16), {(7, 10, 9): 1.0}),
        # heading 270 (bin 12): forward is -y; a turn of +5 bins wraps past the seam to 1.
        (12, (0.4, 0.0, 5 * TAU / 16), {(1, 9, 12): 1.0}),
        # a fractional heading shift: 0.25 bin splits 3:1 between the two bins.
        (3, (0.0, 0.0, 0.25 * TAU / 16), {(3, 10, 12): 0.75, (4, 10, 12): 0.25}),
    ],
)
def test_the_motion_update_moves_a_one_hot_belief_by_the_odometry(o, odometry, expected):
    grid = grid_of()
    out = motion_update(one_hot(grid, o, 10, 12), grid, torch.tensor([odometry])).exp()[0]
    for cell, mass in expected.items():
        assert float(out[cell]) == pytest.approx(mass, abs=1e-5), cell
    assert float(out.sum()) == pytest.approx(1.0, abs=1e-6)
    assert float(out.sum()) - sum(float(out[c]) for c in expected) < 1e-5  # nothing elsewhere


def test_a_fractional_shift_splits_the_mass_between_neighbours_in_proportion():
    """Heading 45 degrees (bin 2), 0.8 m forward: 0.566 m = 1.414 cells along x and y, so the
    mass lands on the 2 x 2 cells around (+1.414, +1.414) with bilinear weights."""
    grid = grid_of()
    out = motion_update(one_hot(grid, 2, 10, 12), grid, torch.tensor([[0.8, 0.0, 0.0]])).exp()[0]
    f = 0.8 * math.cos(math.pi / 4) / 0.4 - 1  # 0.4142
    want = {(2, 11, 13): (1 - f) ** 2, (2, 11, 14): f * (1 - f), (2, 12, 13): (1 - f) * f,
            (2, 12, 14): f * f}  # fmt: skip
    for cell, mass in want.items():
        assert float(out[cell]) == pytest.approx(mass, abs=1e-5), cell
    # The mean moved by exactly the odometry, rotated by the bin's heading.
    log = motion_update(one_hot(grid, 2, 10, 12), grid, torch.tensor([[0.8, 0.0, 0.0]]))
    before = estimate(one_hot(grid, 2, 10, 12), grid)[0]
    after = estimate(log, grid)[0]
    assert (after[:2] - before[:2]).tolist() == pytest.approx([0.5657, 0.5657], abs=1e-4)
    # A translation's gradient reaches the odometry (the fractional part).
    u = torch.tensor([[0.3, 0.1, 0.05]], requires_grad=True)
    estimate(motion_update(one_hot(grid, 2, 10, 12), grid, u), grid)[0, 0].backward()
    assert u.grad is not None
    assert float(u.grad[0, 0]) == pytest.approx(math.cos(math.pi / 4), abs=1e-4)


# --------------------------------------------------------------------------------- blur
@pytest.mark.parametrize("sigma", [0.1, 0.3, 0.75, 2.0])
def test_the_blur_spreads_a_one_hot_belief_by_the_stated_std(sigma):
    """The discrete Gaussian's variance is sigma^2 exactly, a fraction of a cell included
    (measured to 1e-3 relative); x, y and heading each."""
    grid = grid_of(bins=32, height=41, width=41)
    p = blur(one_hot(grid, 16, 20, 20).exp(), sigma, sigma)[0]
    assert float(p.sum()) == pytest.approx(1.0, abs=1e-5)
    for axis, dims in (("x", (0, 1)), ("y", (0, 2)), ("heading", (1, 2))):
        marginal = p.sum(dims)
        centre = torch.arange(len(marginal), dtype=torch.float32)
        mean = float((marginal * centre).sum())
        var = float((marginal * (centre - mean) ** 2).sum())
        assert mean == pytest.approx(16.0 if axis == "heading" else 20.0, abs=1e-4), axis
        assert var == pytest.approx(sigma**2, rel=1e-3), axis
    # Through the motion update: metres -> cells, radians -> bins.
    grid = grid_of(bins=16, height=41, width=41, cell=0.4)
    log = motion_update(one_hot(grid, 8, 20, 20), grid, torch.zeros(1, 3), 0.3, math.radians(20))
    belief = grid.belief(log)
    cov = belief.covariance(angular=2)[0]
    assert float(cov[0, 0]) == pytest.approx(0.3**2, rel=1e-3)
    assert float(cov[1, 1]) == pytest.approx(0.3**2, rel=1e-3)
    assert float(cov[2, 2]) == pytest.approx(math.radians(20) ** 2, rel=2e-2)  # on the ring


def test_a_learned_blur_gets_its_gradient():
    """At the grid's edge the blur pushes mass off the grid, so the mean moves away from
    the edge as sigma grows: autograd's d(mean y)/d(sigma) matches a finite difference."""
    grid = grid_of()

    def mean_y(sigma: torch.Tensor) -> torch.Tensor:
        log = motion_update(one_hot(grid, 0, 0, 12), grid, torch.zeros(1, 3), sigma, 0.1)
        return estimate(log, grid)[0, 1]

    sigma = torch.tensor(0.3, requires_grad=True)
    mean_y(sigma).backward()
    h = 1e-2
    numeric = float(mean_y(torch.tensor(0.3 + h)) - mean_y(torch.tensor(0.3 - h))) / (2 * h)
    assert sigma.grad is not None and float(sigma.grad) > 0.05
    assert float(sigma.grad) == pytest.approx(numeric, rel=2e-2)


# ---------------------------------------------------------------- sums, edges, degenerate
def test_the_belief_sums_to_one_after_every_update_and_stays_on_the_valid_cells():
    g = torch.Generator().manual_seed(0)
    grid = HistogramGrid.covering(
        torch.tensor([[0.0, 0.0], [2.0, 1.0]]), torch.tensor([[4.0, 3.0], [2.1, 2.0]]), 0.4, 8
    )
    assert (grid.height, grid.width) == (8, 10)
    assert grid.valid is not None and int(grid.valid[1].sum()) == 6 * 5  # ceil(2.1/.4) x 5
    log = grid.histogram(torch.rand(2, 500, 3, generator=g) * torch.tensor([4.0, 3.0, 6.0]))
    for step in range(4):
        control = torch.randn(2, 3, generator=g) * torch.tensor([0.6, 0.3, 0.5])
        log = motion_update(log, grid, control, 0.1, 0.1)
        assert log.exp().sum((1, 2, 3)).tolist() == pytest.approx([1.0, 1.0], abs=1e-5), step
        log = observation_update(log, torch.randn(log.shape, generator=g) * 3, grid)
        assert log.exp().sum((1, 2, 3)).tolist() == pytest.approx([1.0, 1.0], abs=1e-5), step
        assert not bool(log[1][:, ~grid.valid[1]].isfinite().any())  # invalid cells empty


def test_mass_shifted_off_the_grid_is_dropped_and_the_rest_renormalized():
    grid = grid_of(bins=4, height=5, width=6)
    log = one_hot(grid, 0, 2, 5)  # the last column, heading east
    half = motion_update(log, grid, torch.tensor([[0.2, 0.0, 0.0]])).exp()[0]  # half a cell
    assert float(half[0, 2, 5]) == pytest.approx(1.0, abs=1e-6)  # the other half left
    off = torch.tensor([[1.0, 0.0, 0.0]])
    with pytest.raises(DegenerateBeliefError, match="no mass left on the grid"):
        motion_update(log, grid, off)
    reset = motion_update(log, grid, off, on_degenerate="uniform").exp()
    assert torch.allclose(reset, torch.full_like(reset, 1 / grid.size))
    with pytest.raises(DegenerateBeliefError, match="NaN or \\+inf"):
        observation_update(log, torch.full(log.shape, math.nan), grid)


# ------------------------------------------------------------- particles in, estimate out
def test_histogramming_particles_gives_the_right_cells():
    grid = grid_of()  # origin (1, -2), 0.4 m cells, 16 bins
    ox, oy = 1.0, -2.0
    states = torch.tensor(
        [[
            [ox + 0.4 * 3.5, oy + 0.4 * 5.2, 0.1],  # cell (5, 3), bin 0
            [ox + 0.4 * 3.9, oy + 0.4 * 5.01, -0.1],  # the same cell, bin 0 across the seam
            [ox + 0.4 * 23.9, oy + 0.4 * 19.99, math.pi - 0.05],  # the far corner, bin 8
            [ox + 0.4 * 10.3, oy + 0.4 * 0.5, TAU - 0.25],  # cell (0, 10), bin 15 (-14.3 deg)
            [ox - 0.01, oy + 1.0, 0.0],  # off the grid: dropped
        ]]
    )  # fmt: skip
    log_w = torch.log(torch.tensor([[0.1, 0.2, 0.3, 0.2, 0.2]]))
    p = grid.histogram(states, log_w).exp()[0]
    assert float(p[0, 5, 3]) == pytest.approx(0.3 / 0.8)
    assert float(p[8, 19, 23]) == pytest.approx(0.3 / 0.8)
    assert float(p[15, 0, 10]) == pytest.approx(0.2 / 0.8)
    assert int((p > 0).sum()) == 3 and float(p.sum()) == pytest.approx(1.0)
    with pytest.raises(DegenerateBeliefError):
        grid.histogram(states[:, 4:])
    # The histogram of the cell centres is the histogram itself.
    log = torch.log_softmax(torch.randn(1, grid.size), -1)
    again = grid.histogram(grid.centres(), log).reshape(1, -1)
    assert torch.allclose(again, log, atol=1e-5)


def test_the_estimate_of_a_one_hot_belief_is_the_cell_centre():
    grid = grid_of()
    for o, i, j in [(0, 0, 0), (5, 7, 19), (10, 19, 23), (15, 3, 4)]:
        est = estimate(one_hot(grid, o, i, j), grid)[0]
        want = [1.0 + 0.4 * (j + 0.5), -2.0 + 0.4 * (i + 0.5), math.remainder(TAU * o / 16, TAU)]
        assert est.tolist() == pytest.approx(want, abs=1e-5)
    # Any belief: the mean the particle belief of the cell centres takes (circular heading).
    log = torch.log_softmax(torch.randn(1, grid.size) * 3, -1).view(1, *grid.shape)
    assert torch.allclose(estimate(log, grid), grid.belief(log).mean(angular=2), atol=1e-5)


# ---------------------------------------------------------------------- the filter
class GaussianAround(torch.nn.Module):
    """A toy observation model: log N(pose; reading, 0.3 m / 0.3 rad), heading wrapped."""

    def forward(self, states, reading):
        d = states - reading[:, None, :]
        d = torch.cat([d[..., :2], torch.remainder(d[..., 2:] + math.pi, TAU) - math.pi], -1)
        return -0.5 * (d / 0.3).square().sum(-1)


def toy_run(steps: int = 6):
    torch.manual_seed(0)
    grid = HistogramGrid.covering(torch.zeros(2, 2), torch.full((2, 2), 6.0), 0.4, 16)
    odometry = torch.tensor([0.3, 0.05, 0.2]).expand(2, steps, 3).clone()
    poses = [torch.tensor([[2.0, 2.0, 0.3], [3.0, 4.0, -2.0]])]
    for t in range(steps - 1):
        x, y, th = poses[-1].unbind(-1)
        dx, dy, dth = odometry[:, t].unbind(-1)
        poses.append(torch.stack([x + dx * th.cos() - dy * th.sin(),
                                  y + dx * th.sin() + dy * th.cos(), th + dth], -1))  # fmt: skip
    truth = torch.stack(poses, 1)
    initial = truth[:, :1] + torch.randn(2, 300, 3) * torch.tensor([0.3, 0.3, 0.5])
    return grid, shifted_controls(odometry), truth, initial


def test_the_filter_tracks_and_scores_only_the_cells_that_hold_mass():
    grid, controls, truth, initial = toy_run()
    pf = HistogramFilter(grid, GaussianAround(), noise=(0.1, 0.1))
    out = pf.run(Belief(initial), controls, truth, return_beliefs=True)
    assert isinstance(out, RunOutput) and out.estimates.shape == (2, 6, 3)
    error = (out.estimates[..., :2] - truth[..., :2]).norm(dim=-1)
    assert float(error[:, -1].max()) < 0.15
    assert out.beliefs is not None and all(b.states is pf.centres for b in out.beliefs)
    # Scoring the mass-holding cells only equals scoring every cell.
    belief = pf.on_grid(Belief(initial))
    full = observation_update(pf.histogram(belief),
                              GaussianAround()(pf.centres, truth[:, 0]).view(2, *grid.shape),
                              grid)  # fmt: skip
    assert torch.equal(pf.update(belief, truth[:, 0]).log_weights.view_as(full).isfinite(),
                       full.isfinite())  # fmt: skip
    got = pf.update(belief, truth[:, 0]).log_weights.view_as(full)
    assert torch.allclose(got[full.isfinite()], full[full.isfinite()], atol=1e-5)
    asked: list[int] = []

    class Spy(GaussianAround):
        def forward(self, states, reading):
            asked.append(states.shape[1])
            return super().forward(states, reading)

    HistogramFilter(grid, Spy()).update(belief, truth[:, 0])
    most = int(belief.log_weights.isfinite().sum(-1).max())
    assert asked == [most] and most <= 300 < grid.size
    # Truncated BPTT: the same estimates, one segment at a time, continued from the last.
    segments = list(pf.run_truncated(Belief(initial), controls, truth, segment_length=4))
    assert [type(s) for s in segments] == [Segment, Segment]
    assert torch.allclose(torch.cat([s.estimates for s in segments], 1), out.estimates, atol=1e-5)
    again = pf.run(out.beliefs[2], controls[:, 3:], truth[:, 3:])
    assert torch.allclose(again.estimates, out.estimates[:, 3:], atol=1e-5)
    # Pruning keeps a belief of far fewer cells, and the same track.
    pruned = HistogramFilter(grid, GaussianAround(), noise=(0.1, 0.1), prune=1e-6)
    counts: list[int] = []

    def count(record):
        counts.append(int(record.belief.log_weights.isfinite().sum()))

    out2 = pruned.run(Belief(initial), controls, truth, callbacks=[count])
    assert max(counts) < 0.2 * grid.size * 2
    assert torch.allclose(out2.estimates, out.estimates, atol=2e-3)


def test_only_the_full_cells_are_scored_each_at_its_own_centre():
    """Two elements holding 3 and 7 cells (the first padded to 7 slots): the observation
    model is asked about 7 poses per element, and each full cell gets its own centre's
    log-likelihood, every empty cell 0 (a padded slot writes nowhere)."""
    grid = HistogramGrid.covering(torch.zeros(2, 2), torch.full((2, 2), 2.0), 0.4, 4)
    log = torch.full((2, grid.size), -math.inf)
    picks = [torch.tensor([0, 37, 99]), torch.tensor([1, 2, 3, 40, 41, 60, grid.size - 1])]
    for b, cells in enumerate(picks):
        log[b, cells] = -math.log(len(cells))
    asked: list[int] = []
    reading = torch.tensor([[0.5, 0.7, 1.0], [1.5, 0.2, -2.0]])

    class Spy(GaussianAround):
        def forward(self, states, reading):
            asked.append(states.shape[1])
            return super().forward(states, reading)

    pf = HistogramFilter(grid, Spy())
    ll = pf.log_likelihood(pf.as_belief(log.view(2, *grid.shape)), reading).reshape(2, -1)
    assert asked == [7]
    expected = GaussianAround()(pf.centres, reading)
    for b, cells in enumerate(picks):
        full = torch.zeros(grid.size, dtype=torch.bool)
        full[cells] = True
        assert torch.allclose(ll[b, full], expected[b, full])
        assert torch.all(ll[b, ~full] == 0)


# ------------------------------------------------------------------------ the kind
def room_maps() -> MapBatch:
    """A 5 m x 4 m room with an inner wall, 5 cm pixels, origin (-0.2, -0.2)."""
    walls = np.zeros((88, 108), bool)
    walls[:4], walls[-4:], walls[:, :4], walls[:, -4:] = True, True, True, True
    walls[:50, 60:63] = True
    return MapBatch.from_grid(walls, 0.05, (-0.2, -0.2))


def scans(batch: int, steps: int, seed: int = 0) -> torch.Tensor:
    return 0.5 + 4 * torch.rand(batch, steps, 54, generator=torch.Generator().manual_seed(seed))


def test_hf_net_loads_a_fast_pfnets_weights_and_scores_poses_as_it_does():
    """``init_from`` a shipped fast PF-net: every weight of the observation model copied,
    and the same log-likelihoods at any pose (torch backend and the fused kernel)."""
    source = open_model("staged-lidar-w")
    hf = HFNet(HFNetConfig(sensor="lidar_w", observation_width=0.25, observation_scale=0.1))
    records = transfer_weights(hf, ["staged-lidar-w"])
    own = {k for k in hf.state_dict() if k.startswith("observation.")}
    assert records[0]["tensors"] == len(own) > 20
    assert records[0]["layers"] == ["dense", "joint", "map_branch", "observation_branch"]
    maps = room_maps()
    states = torch.rand(1, 200, 3) * torch.tensor([4.6, 3.6, TAU]) + torch.tensor([0.0, 0.0, -3])
    reading = {"lidar_w": scans(1, 1)[:, 0]}
    with torch.no_grad():
        want = source.observation_model(maps)(states, reading)
        got = hf.eval().observation_model(maps)(states, reading)  # the fused kernel
        torch_hf = HFNet(replace(hf.config, backend="torch", chunk_size=64))
        torch_hf.load_state_dict(hf.state_dict())
        got_torch = torch_hf.observation_model(maps)(states, reading)  # blocks of 64
    assert torch.allclose(got, want, atol=1e-4) and torch.allclose(got_torch, want, atol=1e-4)
    # And the staged RGB model's (its camera front end included) load alike.
    rgb = HFNet(HFNetConfig(sensor="rgb", front_end=True, observation_width=0.25))
    record = transfer_weights(rgb, ["staged-rgb"])[0]
    assert record["tensors"] == sum(k.startswith("observation.") for k in rgb.state_dict())
    assert "front_end" in record["layers"]


def small_config(**changes) -> HFNetConfig:
    base = HFNetConfig(sensor="lidar_w", observation_width=0.25, orientation_bins=4, cell=0.5,
                       learn_sigmas=True, sigma_t=0.1, sigma_r=0.2)  # fmt: skip
    return replace(base, **changes)


def gradients(net: HFNet) -> dict[str, torch.Tensor | None]:
    """The gradients of eq. 9 over a 3-step segment on the room map, from a fixed belief."""
    maps = room_maps()
    pf = net.particle_filter(maps, FilterSettings())
    assert isinstance(pf, HistogramFilter) and pf.grid.shape == (4, 9, 11)
    truth = torch.tensor([[[1.0, 1.0, 0.2], [1.3, 1.1, 0.3], [1.6, 1.2, 0.4]]])
    odometry = torch.tensor([[[0.3, 0.0, 0.1]] * 3])
    initial = truth[:, :1] + 0.3 * torch.randn(1, 30, 3, generator=torch.Generator().manual_seed(2))
    weighted: list[Belief] = []
    (segment,) = pf.run_truncated(Belief(initial), shifted_controls(odometry),
                                  {"lidar_w": scans(1, 3)}, segment_length=3,
                                  callbacks=[lambda r: weighted.append(r.weighted)])  # fmt: skip
    assert segment.final.states is pf.centres
    loss = sum(losses.pose_mse(b.states, b.log_weights, truth[:, i]).mean()
               for i, b in enumerate(weighted))  # fmt: skip
    assert isinstance(loss, torch.Tensor)
    net.zero_grad(set_to_none=True)
    loss.backward()
    return {n: p.grad for n, p in net.named_parameters()}


def test_gradients_reach_every_parameter_through_the_histogram():
    torch.manual_seed(0)
    net = HFNet(small_config())
    whole = gradients(net)
    missing = [n for n, g in whole.items() if g is None or not g.abs().sum()]
    assert not missing and "transition.raw_sigmas" in whole
    # Scored in blocks of 64 cells, each recomputed in the backward pass: the same gradients.
    blocked = HFNet(small_config(chunk_size=64))
    blocked.load_state_dict(net.state_dict())
    for name, grad in gradients(blocked).items():
        assert grad is not None and torch.allclose(grad, whole[name], rtol=1e-4, atol=1e-6), name


def test_save_and_load_reproduce_the_outputs(tmp_path):
    torch.manual_seed(1)
    net = HFNet(small_config()).eval()
    with torch.no_grad():
        net.transition.raw_sigmas.add_(0.3)  # not the configured value: read from the file
    path = save_model(tmp_path / "hf.pt", net, {"note": "test"})
    back, extra = load_model(path)
    assert back.kind == "hf-net" and isinstance(back, HFNet) and extra == {"note": "test"}
    assert back.config == net.config and torch.equal(back.transition.sigmas, net.transition.sigmas)
    assert open_model(path).kind == "hf-net" and open_model("hf-net", fresh=True).kind == "hf-net"
    maps = room_maps()
    initial = torch.tensor([[[1.0, 1.0, 0.2]]]) + 0.4 * torch.randn(1, 50, 3)
    odometry = shifted_controls(torch.tensor([[[0.3, 0.0, 0.1]] * 4]))
    readings = {"lidar_w": scans(1, 4, seed=3)}
    with torch.no_grad():
        a = net.particle_filter(maps).run(Belief(initial), odometry, readings)
        b = back.particle_filter(maps).run(Belief(initial), odometry, readings)
    assert torch.equal(a.estimates, b.estimates)


def test_the_config_and_the_task_noise():
    assert HFNetConfig().kind == "hf-net" and HFNetConfig().cell == 0.4
    assert HFNetConfig().orientation_bins == 16
    with pytest.raises(ConfigError, match="map_features"):
        HFNetConfig(map_features="local")
    with pytest.raises(ConfigError, match="bf16"):
        HFNetConfig(bf16=True)
    net = HFNet(small_config(learn_sigmas=False))
    task = FilterSettings.for_task(True, 0.04, 5.0)
    # The model's own blur unless the task forces its noise.
    assert net.particle_filter(room_maps(), task).transition.sigmas().tolist() == pytest.approx(
        [0.1, 0.2]
    )
    forced = FilterSettings.for_task(True, 0.04, 5.0, force_noise=True)
    got = net.particle_filter(room_maps(), forced).transition.sigmas().tolist()
    assert got == pytest.approx([0.04, math.radians(5)])


# ------------------------------------------------------------- training and evaluation
def tiny(**changes) -> HFNetConfig:
    """The train_data fixture's depth camera on a coarse grid (0.8 m cells, 4 headings)."""
    base = HFNetConfig(sensor="depth", observation_width=0.25, orientation_bins=4, cell=0.8,
                       prune=1e-6)  # fmt: skip
    return replace(base, **changes)


def test_a_few_training_steps_lower_the_loss(train_data):
    """Eight updates on one batch of 2 trajectories x 4 steps (the map branch fixed: the
    volume without a backward pass), the trainer's step: the loss falls by a quarter or
    more (0.410 -> 0.236, 42 %, measured)."""
    from pfnets.data.dataset import TrajectoryDataset, collate_trajectories

    torch.manual_seed(0)
    model = HFNet(tiny())
    config = HFTrainConfig(model=model.config, data=str(train_data), batch_size=2, particles=8,
                           bptt_steps=4, lr=1e-3, workers=0)  # fmt: skip
    assert isinstance(build_model(config), HFNet)
    ds = TrajectoryDataset(train_data, "train", sensors=("depth",), segment_length=4)
    batch = collate_trajectories([ds[0], ds[1]])
    trained = freeze_layers(model, ["map_branch"])
    optimizer = torch.optim.RMSprop(trained, lr=config.lr, alpha=0.9, eps=1e-10)
    step = optimizer_step(model, optimizer, config.l2)
    seen = [run_batch(model, batch, config, seeded_generator("cpu", 1), step=step)["loss"]
            for _ in range(8)]  # fmt: skip
    assert all(math.isfinite(v) for v in seen)
    assert seen[-1] < 0.75 * seen[0], seen


def test_evaluate_runs_one_room_and_tracking(train_data, tmp_path):
    torch.manual_seed(0)
    model = HFNet(tiny())
    for task in ("tracking", "one-room"):
        out = tmp_path / task if task == "one-room" else None
        metrics = evaluate(model, train_data, task_config(task, batch_size=2, steps=4), out=out,
                           progress=False)  # fmt: skip
        assert metrics["model_kind"] == "hf-net" and metrics["trajectories"] == 2
        assert metrics["steps"] == 4 and metrics["particles"] == task_config(task).particles
        for m in (metrics, metrics["odometry_nf"]):
            assert math.isfinite(m["rmse_cm"]) and 0 <= m["success_rate"] <= 1
    assert (tmp_path / "one-room" / "examples.png").exists()


def test_the_training_configs_load_and_start_from_the_staged_encoders():
    for name, sensor in (("hf-net-rgb", "rgb"), ("hf-net-lidar-w", "lidar_w")):
        path = CONFIGS / f"{name}.yaml"
        kind = config_kind(path, None)
        config_class, run = trainer_for(kind)
        assert (kind, config_class, run) == ("hf-net", HFTrainConfig, train_end_to_end)
        config = load_yaml(config_class, path)
        assert isinstance(config, TrainConfig) and config.model.sensor == sensor
        assert (config.model.cell, config.model.orientation_bins, config.bptt_steps) == (0.4, 16, 4)
        assert config.objectives == ("pose_mse",)
        model = build_model(config)
        assert isinstance(model, HFNet)
        record = transfer_weights(model, config.init_from)[0]
        assert record["tensors"] == sum(k.startswith("observation.") for k in model.state_dict())
        freeze_layers(model, config.freeze)
    with pytest.raises(ConfigError, match="kind: expected 'hf-net'"):
        HFTrainConfig(kind="other")
