"""Wide scans read as narrow views (SectorView) and fine-tuning a PF-net on a real log."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from test_realworld import _room, _write_log

from pfnets.cli import main
from pfnets.errors import ConfigError, LogFileError, ShapeError
from pfnets.io import read_carmen, read_ros_map
from pfnets.localization import MapBatch, PFNetConfig, build_pfnet, load_model, save_model
from pfnets.localization.sectors import SectorView, sector_offsets, sector_scans
from pfnets.robot.log_finetune import (
    FinetuneConfig,
    finetune_on_log,
    finetuned_scans,
    training_scans,
)
from pfnets.robot.log_localization import (
    LocalizeConfig,
    localize_log,
    localize_model,
    model_scans,
    scan_ranges,
)
from pfnets.robot.log_mapping import build_map
from pfnets.world.house_maps import MapConfig

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "radish"


def _net(seed: int = 0):
    torch.manual_seed(seed)
    config = PFNetConfig(sensor="lidar_w", map_features="global", observation_width=0.25)
    return build_pfnet(config).eval()


def test_sector_offsets_tile_the_scan_with_at_most_three_views():
    assert sector_offsets(180, 60) == (60.0, 0.0, -60.0)
    assert sector_offsets(360, 60) == (0.0, 120.0, -120.0)
    assert sector_offsets(360, 60, max_views=6) == (0.0, 60.0, 120.0, -180.0, -120.0, -60.0)
    assert sector_offsets(60, 60) == (0.0,) and sector_offsets(45, 60) == (0.0,)
    assert sector_offsets(100, 60) == (20.0, -20.0)  # the outer views reach the edges
    with pytest.raises(ConfigError, match="fields of view"):
        sector_offsets(0, 60)


def test_sector_scans_take_each_views_nearest_beams_and_refuse_views_past_the_scan():
    # 181 beams 1 degree apart, beam 0 leftmost (+90): beam j reads j, so a reading names
    # its beam. A view at offset o of 6 beams over 60 degrees has beam i at
    # 30 - (i + 0.5) 10 + o degrees: the scan beam 90 - that angle.
    ranges = np.arange(181, dtype=np.float32)[None].repeat(2, 0)
    out = sector_scans(ranges, 181.0, (60.0, 0.0, -60.0), 6, 60.0, 1000.0)
    assert out.shape == (2, 18) and out.dtype == np.float32
    for j, o in enumerate((60.0, 0.0, -60.0)):
        want = 90 - (30 - (np.arange(6) + 0.5) * 10 + o)
        np.testing.assert_array_equal(out[0, 6 * j : 6 * j + 6], np.rint(want))
    assert sector_scans(ranges, 181.0, (0.0,), 6, 60.0, 50.0).max() == 50.0  # capped
    with pytest.raises(ConfigError, match="view at 90 degrees .* reaches past the scan"):
        sector_scans(ranges, 181.0, (90.0,), 6, 60.0, 10.0)
    # A full circle wraps: a view behind reads the beams either side of 180 degrees.
    circle = np.arange(360, dtype=np.float32)[None]
    # (180.25: no view beam half-way between two scan beams, where rounding decides.)
    back = sector_scans(circle, 360.0, (180.25,), 6, 60.0, 1000.0)[0]
    angles = 180 - (np.arange(360) + 0.5)  # scan_angles(360, 360) in degrees
    want = (30 - (np.arange(6) + 0.5) * 10 + 180.25 + 180) % 360 - 180
    gap = np.abs((angles[None] - want[:, None] + 180) % 360 - 180)
    np.testing.assert_array_equal(back, gap.argmin(1))
    assert set(back) & {0, 359} == set() and back.min() < 10 < 300 < back.max()


def test_a_sector_view_sums_the_models_log_likelihoods_at_the_turned_headings():
    """The batched fast path (one kernel call for every view) equals scoring each view
    with the model alone at the particle's heading plus the view's offset."""
    grid = _room().resampled(MapConfig.resolution)
    maps = MapBatch.from_grid(grid.walls, grid.resolution, grid.origin)
    net = _net()
    offsets = (60.0, 0.0, -60.0)
    view = SectorView(net, offsets).eval()
    rng = np.random.default_rng(0)
    states = np.stack(
        [rng.uniform(0, 4, 40), rng.uniform(-1.5, 1.5, 40), rng.uniform(-3, 3, 40)], 1
    ).astype(np.float32)
    scans = rng.uniform(0.5, 6.0, 3 * 54).astype(np.float32)
    got = view.online_scorer(maps)(states, {"lidar_w": scans})
    single = net.online_scorer(maps)
    want = np.zeros(40)
    for j, o in enumerate(offsets):
        turned = states.copy()
        turned[:, 2] = (turned[:, 2] + math.radians(o) + math.pi) % (2 * math.pi) - math.pi
        want += single(turned, {"lidar_w": scans[54 * j : 54 * (j + 1)]})
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-3)
    # The same through the torch path (a batch of two robots, view by view inside).
    with torch.no_grad():
        obs = view.observation_model(maps.expand(2))
        two = obs(
            torch.from_numpy(states)[None].expand(2, -1, -1),
            {"lidar_w": torch.from_numpy(scans)[None].expand(2, -1)},
        )
    np.testing.assert_allclose(two[0].numpy(), want, rtol=1e-4, atol=1e-3)
    with pytest.raises(ConfigError, match="one sensor and >= 1 view"):
        SectorView(net, ())
    with pytest.raises(ShapeError, match="expand: expected a one-map batch, got 2 maps"):
        maps.expand(2).expand(3)


def test_localize_reads_a_learned_model_in_views_and_scores_from_a_given_scan(tmp_path):
    grid = _room()
    _write_log(tmp_path / "run.log", grid, n=10, beams=181)
    log = read_carmen(tmp_path / "run.log")
    save_model(tmp_path / "lidar.pt", _net())
    config = LocalizeConfig(model=str(tmp_path / "lidar.pt"), particles=50)
    setup = localize_model(config, log, build_map(log))
    # 181 beams 1 degree apart span 181 degrees: views at 60.5, 0, -60.5 reach its edges.
    assert isinstance(setup.model, SectorView) and setup.model.offsets_deg == (60.5, 0.0, -60.5)
    assert setup.ranges.shape == (10, 162)
    ahead = localize_model(replace(config, sectors=(0.0,)), log, build_map(log))
    assert not isinstance(ahead.model, SectorView) and ahead.ranges.shape == (10, 54)
    np.testing.assert_array_equal(ahead.ranges, setup.ranges[:, 54:108])
    # A fine-tuned model reads the views it was trained with, unless told otherwise.
    save_model(tmp_path / "ft.pt", _net(), {"finetune": {"views_deg": [45.0, -45.0]}})
    tuned = replace(config, model=str(tmp_path / "ft.pt"))
    assert localize_model(tuned, log, build_map(log)).model.offsets_deg == (45.0, -45.0)
    assert localize_model(replace(tuned, sectors=(0.0,)), log, build_map(log)).ranges.shape[1] == 54
    m = localize_log(log, build_map(log), replace(config, score_from=6), progress=False).metrics
    assert m["scored_scans"] == 2  # the odd scans 7 and 9
    with pytest.raises(ConfigError, match="score_from: 10 is past the log's last scan"):
        localize_log(log, build_map(log), replace(config, score_from=10), progress=False)
    with pytest.raises(ConfigError, match="sectors: expected at least one"):
        LocalizeConfig(sectors=())


def test_a_logs_head_keeps_its_odometry_chain(tmp_path):
    _write_log(tmp_path / "run.log", _room(), n=12)
    log = read_carmen(tmp_path / "run.log")
    head = log.head(5)
    assert len(head.scans) == 5 and head.corrected
    np.testing.assert_array_equal(head.odometry_at_scans(), log.odometry_at_scans()[:5])
    with pytest.raises(LogFileError, match="head: expected 1 to 12 scans, got 0"):
        log.head(0)


def test_finetuning_on_a_logs_first_scans_lowers_their_loss_and_keeps_the_map_branch():
    """On ACES's first 40 scans (three views each): 60 steps at a high learning rate lower
    the NCE loss and raise top-1; the map branch's weights are the source's; the source
    model is not changed."""
    log = read_carmen(EXAMPLES / "aces-corrected.log.gz")
    grid = read_ros_map(EXAMPLES / "aces.yaml").resampled(MapConfig.resolution)
    source, _ = load_model("src/pfnets/models/staged-lidar-w.pt")
    before = {k: v.clone() for k, v in source.state_dict().items()}
    offsets = (60.0, 0.0, -60.0)
    ranges = model_scans(scan_ranges(log, LocalizeConfig()), log, source, offsets)[:40]
    config = FinetuneConfig(train_share=0.5, steps=60, lr=1e-3, batch_size=16)
    tuned, summary = finetune_on_log(source, ranges, log.poses()[:40], grid, config, offsets, False)
    assert summary["training_scans"] == 20 == summary["score_from"] == training_scans(40, 0.5)
    assert summary["loss_last"] < summary["loss_first"] - 0.2
    assert summary["top1_last"] > summary["top1_first"]
    assert tuned.config.observation_scale == 1.0
    state = tuned.state_dict()
    for k, v in before.items():
        torch.testing.assert_close(source.state_dict()[k], v)  # the source is untouched
        if ".map_branch." in f".{k}":
            torch.testing.assert_close(state[k], v)
    assert any(not torch.equal(state[k], v) for k, v in before.items() if "dense" in k)
    with pytest.raises(ConfigError, match="ranges: expected 3 views x 54 beams"):
        finetune_on_log(source, ranges[:, :54], log.poses()[:40], grid, config, offsets, False)
    with pytest.raises(ConfigError, match="train_share"):
        FinetuneConfig(train_share=1.0)


def test_cli_finetune_writes_a_model_that_localize_scores_on_the_untrained_scans(tmp_path, capsys):
    ft = tmp_path / "ft"
    args = ["--map", str(EXAMPLES / "aces.yaml"), "--log", str(EXAMPLES / "aces-corrected.log.gz")]
    code = main(
        ["finetune", *args, "--out", str(ft), "--steps", "5", "--train-share", "0.1",
         "--scales", "0.1,0.4", "--quiet", "--json"]
    )  # fmt: skip
    assert code == 0
    record = json.loads(capsys.readouterr().out)
    # ACES's 180 beams span 180 degrees end to end: a 181-degree field of view.
    assert record["training_scans"] == 44 and record["views_deg"] == [60.503, 0.0, -60.503]
    assert [r["observation_scale"] for r in record["scale_choice"]] == [0.1, 0.4]
    card = (ft / "README.md").read_text()
    assert "| 0.1 | " in card and "| 0.4 | " in card and "scans 44 to the end" in card
    model, extra = load_model(ft / "model.pt")
    assert model.config.observation_scale == record["observation_scale"]
    assert finetuned_scans(extra, read_carmen(EXAMPLES / "aces-corrected.log.gz")) == 44
    assert finetuned_scans(extra, read_carmen(EXAMPLES / "csail-corrected.log.gz")) == 0
    out = tmp_path / "loc"
    assert main(["localize", *args, "--model", str(ft / "model.pt"), "--particles", "300",
                 "--out", str(out), "--quiet"]) == 0  # fmt: skip
    text = capsys.readouterr().out
    assert "fine-tuned on this log's first 44 scans: scoring from scan 44 on" in text
    report = json.loads((out / "localize.json").read_text())
    assert report["config"]["score_from"] == 44 and report["scored_scans"] == 198
    with pytest.raises(SystemExit):
        main(["localize", *args, "--sectors", "left", "--out", str(out)])
    assert "expected auto, ahead or degrees" in capsys.readouterr().err
