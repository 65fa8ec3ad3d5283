"""Staged training: weights transferred from other models (a floor-plan-depth network as
PF-net's camera front end), frozen layers left bitwise unchanged, cached feature volumes
equal to fresh ones, the per-frame stage's resume and its record in the model file."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest
import torch

from pfnets.cli import main
from pfnets.config import apply_overrides
from pfnets.data.dataset import TrajectoryDataset, collate_trajectories
from pfnets.errors import ConfigError
from pfnets.localization import (
    FloorplanDepthConfig,
    FloorplanDepthPF,
    MapBatch,
    PFNetConfig,
    build_pfnet,
    load_model,
    save_model,
)
from pfnets.localization.observations import lidar_image
from pfnets.shipped import shipped_models
from pfnets.training import TrainConfig, train
from pfnets.training.frames import PFNetFrameConfig, frame_batches, train_frames
from pfnets.training.scoring import HouseScorer, dataset_maps
from pfnets.training.transfer import freeze_layers, transfer_weights


def _fast(sensor: str = "lidar_w", **kw) -> PFNetConfig:
    return PFNetConfig(
        sensor=sensor, map_features="global", orientation_bins=8, observation_width=0.25, **kw
    )


@pytest.fixture(scope="module")
def sources(tmp_path_factory):
    """A fast LIDAR-W PF-net with a recorded earlier stage, and an RGB floor-plan-depth model."""
    root = tmp_path_factory.mktemp("sources")
    torch.manual_seed(0)
    pfnet = build_pfnet(_fast())
    save_model(root / "lidar.pt", pfnet, {"stages": [{"trainer": "earlier"}]})
    fpd = FloorplanDepthPF(FloorplanDepthConfig(sensor="rgb"))
    # Batch statistics that differ from a fresh network's (they are part of the weights).
    fpd.net.train()
    with torch.no_grad():
        fpd.net(torch.rand(8, 3, 56, 56) * 2 - 1)
    fpd.eval()
    save_model(root / "fpd.pt", fpd)
    return root, pfnet, fpd


def test_weights_transfer_by_name_and_a_floorplan_depth_network_becomes_the_front_end(sources):
    root, pfnet, fpd = sources
    camera = build_pfnet(_fast("rgb", front_end=True))
    records = transfer_weights(camera, [str(root / "lidar.pt"), str(root / "fpd.pt")])
    state = camera.state_dict()
    # Every tensor of the LIDAR-W model fits (the front end's scan image has LIDAR-W's one
    # channel), and the RayNet's weights and batch statistics land under front_end.
    for key, value in pfnet.state_dict().items():
        assert torch.equal(state[key], value), key
    for key, value in fpd.state_dict().items():
        assert torch.equal(state["observation.front_end." + key[len("net.") :]], value), key
    assert records[0]["stages"] == [{"trainer": "earlier"}]
    assert records[1]["kind"] == "floorplan-depth" and records[1]["layers"] == ["front_end"]
    # The camera PF-net reads the scan its front end predicts, as LIDAR-W's top-down image.
    camera.eval()
    rgb = torch.randint(0, 256, (3, 3, 56, 56), dtype=torch.uint8)
    with torch.no_grad():
        image = camera.observation.encode({"rgb": rgb})
        mean, _ = fpd.predict({"rgb": rgb})
    assert image.shape == (3, 1, 56, 56)
    assert torch.equal(image, lidar_image(mean.clamp(max=10.0)))
    # A source with nothing of this model's: an error, not a silent no-op.
    with pytest.raises(ConfigError, match="init_from"):
        transfer_weights(build_pfnet(_fast()), [str(root / "fpd.pt")])


def test_bad_stage_settings_are_one_line_errors():
    with pytest.raises(ConfigError, match="freeze: unknown layer"):
        PFNetFrameConfig(freeze=("map",))
    with pytest.raises(ConfigError, match="must freeze front_end"):
        PFNetFrameConfig(model=_fast("rgb", front_end=True))
    with pytest.raises(ConfigError, match="must freeze front_end"):
        TrainConfig(model=_fast("depth", front_end=True))
    with pytest.raises(ConfigError, match="front_end: a floor-plan-depth front end reads a"):
        _fast("lidar_w", front_end=True)
    with pytest.raises(ConfigError, match="no layer"):
        freeze_layers(build_pfnet(_fast()), ["front_end"])
    # Lists on the command line: a,b or YAML's [a, b].
    for text in ("map_branch,dense", "[map_branch, dense]"):
        assert apply_overrides(PFNetFrameConfig(), [f"freeze={text}"]).freeze == (
            "map_branch",
            "dense",
        )


def test_frame_batches_hold_one_house_each_and_cover_every_full_batch():
    house = torch.tensor([0] * 10 + [1] * 7 + [2] * 3).numpy()
    batches = frame_batches(house, 3, torch.Generator().manual_seed(0))
    assert len(batches) == 3 + 2 + 1
    for b in batches:
        assert len(b) == 3 and len(set(house[b])) == 1
    seen = torch.cat([torch.from_numpy(b) for b in batches]).tolist()
    assert len(set(seen)) == len(seen)


def test_cached_volumes_equal_fresh_ones_and_score_as_the_bound_model(tiny_dataset):
    torch.manual_seed(0)
    model = build_pfnet(replace(_fast(), backend="torch"))
    freeze_layers(model, ["map_branch"])
    ds = TrajectoryDataset(tiny_dataset, "train", ("lidar_w",), ("walls",))
    cpu = torch.device("cpu")
    scorer = HouseScorer(model, dataset_maps(ds, cpu), cpu)
    assert scorer.cached
    item = ds.houses_of_items().index(1)  # a trajectory of house 1
    batch = collate_trajectories([ds[item]])
    assert int(batch["house"][0]) == 1
    cached = scorer.volume(1)
    assert scorer.volume(1) is cached
    maps = MapBatch.from_batch(batch)
    obs = model.observation
    fresh = obs.feature_volume(obs.prepare_map(maps), maps.size)
    assert torch.equal(cached.volume, fresh.volume) and torch.equal(cached.centre, fresh.centre)
    states = batch["poses"][:, :1] + 0.3 * torch.randn(1, 20, 3, generator=torch.Generator())
    reading = {"lidar_w": batch["lidar_w"][:, 0]}
    with torch.no_grad():
        ours = scorer(1, states, reading)
        bound = model.observation_model(maps)(states, reading)
    torch.testing.assert_close(ours, bound, rtol=0, atol=1e-5)
    # A trainable map side is recomputed at every call, with the current weights.
    assert not HouseScorer(build_pfnet(_fast()), dataset_maps(ds, cpu), cpu).cached


def test_a_per_frame_stage_freezes_records_and_resumes_exactly(sources, tiny_dataset, tmp_path):
    root, pfnet, _ = sources
    config = PFNetFrameConfig(
        model=_fast(),
        init_from=(str(root / "lidar.pt"),),
        freeze=("map_branch",),
        data=str(tiny_dataset),
        epochs=2,
        batch_size=4,
        lr=1e-3,
        valid_frames=6,
        log_every=1,
        device="cpu",
    )
    train_frames(config, tmp_path / "full", progress=False)
    train_frames(replace(config, stop_after_batches=7), tmp_path / "part", progress=False)
    # A stopped run leaves a model file of its weights, the checkpoint's.
    stopped, _ = load_model(tmp_path / "part" / "model.pt")
    state = torch.load(tmp_path / "part" / "checkpoint.pt", weights_only=False)["model"]
    assert all(torch.equal(v, state[k]) for k, v in stopped.state_dict().items())
    train_frames(config, tmp_path / "part", resume=True, progress=False)
    full, extra = load_model(tmp_path / "full" / "model.pt")
    part, _ = load_model(tmp_path / "part" / "model.pt")
    for (key, a), b in zip(full.state_dict().items(), part.state_dict().values(), strict=True):
        assert torch.equal(a, b), key
    source = pfnet.state_dict()
    changed = set()
    for key, value in full.state_dict().items():
        if key.startswith("observation.map_branch."):
            assert torch.equal(value, source[key]), key  # frozen: bitwise the source's
        elif not torch.equal(value, source[key]):
            changed.add(key.split(".")[1])
    assert {"observation_branch", "joint1", "dense"} <= changed
    # The model file says how it was made: the source's stage, then this one.
    first, this = extra["stages"]
    assert first == {"trainer": "earlier"}
    assert this["trainer"] == "pfnet-frames" and this["freeze"] == ["map_branch"]
    assert this["init_from"][0]["source"] == str(root / "lidar.pt")
    rows = extra["epochs"]
    assert [r["epoch"] for r in rows] == [1, 2]
    assert all(0 <= r["valid_top1"] <= 1 and r["valid_loss"] > 0 for r in rows)
    # It learns: the training loss of the last logged batches below that of the first.
    log = (tmp_path / "full" / "log.csv").read_text().splitlines()[1:]
    losses = [float(line.split(",")[3]) for line in log]
    assert sum(losses[-4:]) < sum(losses[:4])


def test_a_short_epoch_trains_its_first_batches_and_an_unfrozen_map_side_learns(
    sources, tiny_dataset, tmp_path
):
    root, pfnet, _ = sources
    config = PFNetFrameConfig(
        model=_fast(), init_from=(str(root / "lidar.pt"),), data=str(tiny_dataset), epochs=2,
        batch_size=4, epoch_batches=3, lr=1e-3, valid_frames=0, log_every=1, device="cpu",
    )  # fmt: skip
    summary = train_frames(config, tmp_path / "run", progress=False)
    assert summary["global_step"] == 6
    log = (tmp_path / "run" / "log.csv").read_text().splitlines()[1:]
    assert [tuple(line.split(",")[:2]) for line in log] == [(e, b) for e in "01" for b in "123"]
    # Nothing frozen: the map branch trains too (stage 1 from scratch).
    trained, extra = load_model(tmp_path / "run" / "model.pt")
    source = pfnet.state_dict()
    assert any(
        not torch.equal(v, source[k])
        for k, v in trained.state_dict().items()
        if k.startswith("observation.map_branch.") and v.is_floating_point()
    )
    assert extra["stages"][-1]["freeze"] == []
    with pytest.raises(ConfigError, match="epoch_batches"):
        replace(config, epoch_batches=0)


def test_an_end_to_end_stage_keeps_its_frozen_layers_bitwise(sources, tiny_dataset, tmp_path):
    root, pfnet, _ = sources
    config = TrainConfig(
        model=_fast(),
        data=str(tiny_dataset),
        init_from=(str(root / "lidar.pt"),),
        freeze=("map_branch", "joint"),
        epochs=1,
        batch_size=2,
        bptt_steps=3,
        particles=10,
        max_batches=2,
        max_valid_batches=1,
        workers=0,
        lr=1e-3,
        device="cpu",
        select_trajectories=2,
        select_every=1,
    )
    train(config, tmp_path / "e2e", progress=False)
    model, extra = load_model(tmp_path / "e2e" / "model.pt")
    source = pfnet.state_dict()
    for key, value in model.state_dict().items():
        frozen = key.startswith(("observation.map_branch.", "observation.joint1."))
        assert torch.equal(value, source[key]) == frozen or key.startswith("transition"), key
    assert extra["stages"][-1]["trainer"] == "end-to-end"
    assert extra["stages"][-1]["freeze"] == ["map_branch", "joint"]
    # The checkpoint choice: a one-room check after each of the 2 batches (the epoch's
    # end adds none: one just ran), the best kept as best.pt and named in the record.
    chosen = extra["stages"][-1]["chosen"]
    rows = torch.load(tmp_path / "e2e" / "checkpoint.pt", weights_only=False)["selections"]
    assert [r["batch"] for r in rows] == [1, 2]
    assert chosen == max(rows, key=lambda r: (r["success"], -r["rmse_cm"]))
    _, best_extra = load_model(tmp_path / "e2e" / "best.pt")
    assert best_extra["stages"][-1]["chosen"] == chosen
    assert best_extra["selections"][-1] == chosen


def test_pfnets_train_runs_a_per_frame_pfnet_config(sources, tiny_dataset, tmp_path, capsys):
    root, _, _ = sources
    config = tmp_path / "stage.yaml"
    config.write_text(
        "kind: pfnet-frames\nmodel:\n  sensor: lidar_w\n  map_features: global\n"
        f"  orientation_bins: 8\n  observation_width: 0.25\ninit_from: [{root / 'lidar.pt'}]\n"
        "freeze: [map_branch]\n"
    )
    out = tmp_path / "run"
    args = ["train", "--config", str(config), "--data", str(tiny_dataset), "--out", str(out)]
    assert main([*args, "--quiet", "--json", "batch_size=8", "valid_frames=4"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["epoch"] == 1 and (out / "model.pt").exists()
    assert json.loads((out / "config.json").read_text())["kind"] == "pfnet-frames"
    assert main([*args, "kind=nonsense"]) != 0
    assert "kind: expected one of" in capsys.readouterr().err


@pytest.mark.parametrize("name", [m for m in shipped_models() if m.startswith("staged-")])
def test_shipped_staged_models_say_how_they_were_made(name):
    model, extra = load_model(shipped_models()[name].path)
    sensor = name.removeprefix("staged-").replace("-", "_")
    assert model.config.sensor == sensor
    assert model.kind == "pfnet-fast" and model.sensors == model.config.dataset_sensors
    camera = sensor in ("rgb", "depth", "rgbd")  # LIDAR models read their scan, no front end
    assert model.config.front_end == camera
    assert 0 < model.config.observation_scale < 1  # tuned on validation trajectories
    stages = extra["stages"]
    assert all(stage["trainer"] == "pfnet-frames" for stage in stages)
    # Stage 1a from scratch, map side trained; every later stage keeps it frozen.
    assert not stages[0]["init_from"] and not stages[0]["freeze"]
    assert len(stages) >= 2 + camera
    assert all("map_branch" in stage["freeze"] for stage in stages[1:])
    if camera:
        sources = [s["kind"] for s in extra["stages"][-1]["init_from"]]
        assert sources == ["pfnet-fast", "floorplan-depth"]
