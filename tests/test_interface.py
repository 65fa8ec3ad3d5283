"""The one localization-model interface: model files with kinds and versions, the
filter a model builds for a task, and the defects a review of the old code found
(each test here failed on the code before the interface)."""

from __future__ import annotations

import json
import sys
import types
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from pfnets.cli import build_parser, main
from pfnets.data.dataset import TrajectoryDataset, collate_trajectories
from pfnets.errors import ConfigError, ModelFileError, PfnetsError, ShapeError
from pfnets.evaluate import filter_trajectories, task_config
from pfnets.geometry import compose
from pfnets.localization import (
    FastPFNet,
    FilterSettings,
    LocalizationModel,
    MapBatch,
    OdometryNF,
    PFNet,
    PFNetConfig,
    build_pfnet,
    built_kinds,
    load_model,
    model_class,
    model_kinds,
    open_model,
    save_model,
    shifted_controls,
)
from pfnets.localization.model import MODEL_FORMAT
from pfnets.runtime import seeded_generator
from pfnets.training import TrainConfig, run_batch


@pytest.fixture(scope="module")
def depth_batch(tiny_dataset):
    ds = TrajectoryDataset(tiny_dataset, "train", sensors=("depth",))
    return collate_trajectories([ds[0], ds[1]])


# ------------------------------------------------------------------ model files


def test_registry_knows_the_kinds():
    assert {"pfnet", "odometry-nf", "beam", "likelihood-field"} <= set(model_kinds())
    assert model_class("pfnet") is PFNet and model_class("odometry-nf") is OdometryNF
    for kind in ("pfnet", "odometry-nf"):
        assert issubclass(model_class(kind), LocalizationModel)
    with pytest.raises(ModelFileError, match=r"unknown model kind 'sonar-net'; known kinds: \["):
        model_class("sonar-net")


def test_model_files_carry_kind_and_version_and_round_trip(tmp_path):
    torch.manual_seed(0)
    net = build_pfnet(PFNetConfig(sensor="depth"))
    path = save_model(tmp_path / "m.pt", net, {"note": 1})
    blob = torch.load(path, weights_only=True)
    assert (blob["format"], blob["version"], blob["kind"], blob["kind_version"]) == (
        MODEL_FORMAT,
        2,
        "pfnet",
        1,
    )
    loaded, extra = load_model(path)
    assert isinstance(loaded, PFNet) and extra == {"note": 1}
    assert loaded.config == net.config
    for key, value in net.state_dict().items():
        assert torch.equal(loaded.state_dict()[key], value), key
    # A model without weights or sensors saves and loads the same way.
    odo, _ = load_model(save_model(tmp_path / "odo.pt", OdometryNF()))
    assert isinstance(odo, OdometryNF) and odo.sensors == ()


def _rewrite(path, out, **changes):
    blob = torch.load(path, weights_only=True)
    for key, value in changes.items():
        if value is None:
            blob.pop(key)
        else:
            blob[key] = value
    torch.save(blob, out)
    return out


def test_unknown_kind_or_version_is_a_one_line_error_naming_the_file(tmp_path):
    path = save_model(tmp_path / "m.pt", build_pfnet(PFNetConfig(sensor="depth")))
    cases = [
        (dict(kind="sonar-net"), r"kind\.pt: unknown model kind 'sonar-net'; known kinds"),
        (dict(version=7), r"version\.pt: model file version 7 is not one this pfnets reads"),
        (dict(kind_version=9), r"layout\.pt: pfnet model layout version 9"),
    ]
    for changes, message in cases:
        name = {"kind": "kind", "version": "version", "kind_version": "layout"}[next(iter(changes))]
        bad = _rewrite(path, tmp_path / f"{name}.pt", **changes)
        with pytest.raises(ModelFileError, match=message) as info:
            load_model(bad)
        assert "\n" not in str(info.value)


def test_version_1_files_without_a_kind_still_load(tmp_path):
    torch.manual_seed(1)
    net = build_pfnet(PFNetConfig(sensor="depth"))
    path = save_model(tmp_path / "m.pt", net)
    old = _rewrite(path, tmp_path / "v1.pt", version=1, kind=None, kind_version=None)
    loaded, _ = load_model(old)
    assert isinstance(loaded, PFNet)
    assert torch.equal(loaded.observation.dense.weight, net.observation.dense.weight)


def test_shipped_models_load_as_their_kind():
    """Every shipped file is of the current layout and loads as the kind and sensor its
    index and name say, trained. (The older generations' PF-nets shipped before, files
    of the old layout, are history in results/; tests/test_pfnet_model.py converts such
    a file.)"""
    from pfnets.shipped import shipped_models

    shipped = shipped_models()
    assert shipped
    for name, entry in shipped.items():
        blob = torch.load(entry.path, weights_only=True)
        assert blob["kind"] == entry.kind and blob["version"] == 2, name
        model, extra = load_model(entry.path)
        assert type(model) is model_class(entry.kind) and model.kind == entry.kind, name
        # "staged-lidar-w", "floorplan-depth-rgb": the sensor ends the name
        sensor = name.removeprefix("staged-").removeprefix("floorplan-depth-").replace("-", "_")
        # RGB-D reads the dataset's two camera sensors.
        sensors = ("rgb", "depth") if sensor == "rgbd" else (sensor,)
        assert model.sensors == entry.sensors == sensors, name
        if isinstance(model, PFNet | FastPFNet):
            fast = isinstance(model, FastPFNet)
            assert model.config.map_features == ("global" if fast else "local"), name
        assert extra["optimizer_steps"] > 0, name


# ------------------------------------------------------------------- map batches


def test_map_batch_travels_as_one_object(depth_batch):
    maps = MapBatch.from_batch(depth_batch)
    assert maps.batch_size == 2 and maps.channels == 1
    assert set(maps.as_batch()) == {"map", "map_size", "map_resolution", "map_origin"}
    assert torch.equal(MapBatch.from_batch(maps.as_batch()).map, maps.map)
    with pytest.raises(ConfigError, match="map_origin"):
        MapBatch.from_batch({k: v for k, v in depth_batch.items() if k != "map_origin"})
    with pytest.raises(ShapeError, match=r"expected map_size of shape \(B, 2\)"):
        MapBatch(maps.map, maps.size[:1], maps.resolution, maps.origin)


# ------------------------------------------------- filters for a task (defects)


def test_learned_sigmas_are_used_in_evaluation(depth_batch):
    # Old evaluate built its own transition with the task's sigmas: a model trained
    # with learn_sigmas=True was evaluated without what it learned.
    torch.manual_seed(0)
    learned = build_pfnet(PFNetConfig(sensor="depth", sigma_t=0.5, sigma_r=0.3, learn_sigmas=True))
    fixed = build_pfnet(PFNetConfig(sensor="depth"))
    states = torch.zeros(2, 16, 3) + depth_batch["poses"][:, :1]
    config = task_config("tracking", steps=3)  # the task's noise: none

    def after_first_motion(model, cfg=config):
        _, beliefs = filter_trajectories(
            model, depth_batch, states, cfg, torch.Generator().manual_seed(0), return_beliefs=True
        )
        return beliefs[1].states

    odo = depth_batch["odometry"][:, 0]
    exact = compose(states, odo[:, None].expand_as(states))
    assert torch.allclose(after_first_motion(fixed), exact, atol=1e-5)
    moved = after_first_motion(learned)
    spread = (moved[..., :2] - exact[..., :2]).std()
    assert 0.3 < float(spread) < 0.8  # ~sigma_t = 0.5 m, the learned noise
    # Asked for explicitly, the task's noise wins.
    forced = task_config("tracking", steps=3, force_noise=True)
    assert torch.allclose(after_first_motion(learned, forced), exact, atol=1e-5)


def test_a_filter_run_does_not_change_the_model(depth_batch):
    # Old run_batch set net.transition.generator to the batch's generator and left it.
    net = build_pfnet(PFNetConfig(sensor="depth", sigma_t=0.1, sigma_r=0.1))
    assert net.transition.generator is None
    config = TrainConfig(model=net.config, batch_size=2, particles=4, bptt_steps=2)
    run_batch(net, depth_batch, config, seeded_generator("cpu", 1))
    assert net.transition.generator is None
    pf = net.particle_filter(MapBatch.from_batch(depth_batch), FilterSettings(), torch.Generator())
    assert pf.transition.transition is net.transition and net.transition.generator is None


def test_odometry_nf_reads_nothing_and_never_resamples(depth_batch):
    odo = OdometryNF()
    assert odo.observations(depth_batch) is None and list(odo.parameters()) == []
    settings = FilterSettings.for_task(resample=True, sigma_t=0.04, sigma_r_deg=5.0)
    pf = odo.particle_filter(MapBatch.from_batch(depth_batch), settings)
    assert pf.resampler is None
    assert pf.transition.transition.sigmas.tolist() == pytest.approx([0.04, 0.0872665], rel=1e-5)


def test_training_and_evaluation_use_the_same_controls():
    odometry = torch.arange(12.0).reshape(1, 4, 3)
    assert torch.equal(shifted_controls(odometry)[0, 1:], odometry[0, :3])


# ------------------------------------------------------------- CLI (defects)


def test_evaluate_flags_reach_the_task_config(tiny_dataset, tmp_path, capsys):
    # --resample / --no-resample, --sigma-t and --sigma-r-deg were parsed and ignored.
    model = save_model(tmp_path / "depth.pt", build_pfnet(PFNetConfig(sensor="depth")))
    common = ["evaluate", "--model", str(model), "--data", str(tiny_dataset), "--quiet"]
    code = main([*common, "--task", "one-room", "--particles", "5", "--steps", "3",
                 "--no-resample", "--sigma-t", "0.1", "--sigma-r-deg", "2", "--json",
                 "--out", str(tmp_path / "a")])  # fmt: skip
    assert code == 0
    config = json.loads(capsys.readouterr().out)["config"]
    assert (config["resample"], config["sigma_t"], config["sigma_r_deg"]) == (False, 0.1, 2.0)
    assert config["force_noise"] is True
    code = main([*common, "--task", "tracking", "--particles", "5", "--steps", "3",
                 "--resample", "--json", "--out", str(tmp_path / "b")])  # fmt: skip
    assert code == 0
    config = json.loads(capsys.readouterr().out)["config"]
    assert (config["resample"], config["sigma_t"], config["force_noise"]) == (True, 0.0, False)


def test_bench_accepts_every_benchmark_the_readme_lists():
    # `pfnets bench --only pfnet` was rejected as an invalid choice.
    from pfnets.bench import BENCHMARKS

    assert "pfnet" in BENCHMARKS
    for name in BENCHMARKS:
        assert build_parser().parse_args(["bench", "--only", name]).only == [name]


def test_library_errors_name_values_and_the_cli_names_flags(tiny_dataset, tmp_path, capsys):
    with pytest.raises(ConfigError, match=r"^resume: no checkpoint at"):
        from pfnets.training import train

        train(TrainConfig(data=str(tiny_dataset)), tmp_path / "fresh", resume=True, progress=False)
    assert issubclass(ConfigError, PfnetsError) and issubclass(ModelFileError, ValueError)
    code = main(["train", "--out", str(tmp_path / "fresh"), "--resume", "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("pfnets train: error: argument --resume: no checkpoint at")
    assert len(err.strip().splitlines()) == 1


# ------------------------------------------------------------------ tensorboard


def test_tensorboard_is_an_optional_extra(tiny_dataset, tmp_path, monkeypatch):
    from pfnets.training import train

    config = TrainConfig(
        model=PFNetConfig(sensor="depth"),
        data=str(tiny_dataset),
        epochs=1,
        batch_size=2,
        particles=3,
        workers=0,
        max_batches=1,
        max_valid_batches=1,
    )
    train(config, tmp_path / "plain", progress=False)
    assert not (tmp_path / "plain" / "tensorboard").exists()
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)  # as if not installed
    with pytest.raises(ConfigError, match=r"pip install 'pfnets\[tensorboard\]'"):
        train(
            replace(config, tensorboard=True),
            tmp_path / "tb",
            progress=False,
        )


# ------------------------------------------------------- one definition of each


def test_atomic_writes_keep_the_old_file_when_a_write_fails(tmp_path):
    from pfnets.atomic import atomic_path, atomic_write_text
    from pfnets.training import RunFiles

    target = tmp_path / "config.json"
    atomic_write_text(target, "old")
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("killed mid-write")
    assert target.read_text() == "old" and sorted(tmp_path.iterdir()) == [target]
    RunFiles(tmp_path).write_config(TrainConfig())
    assert json.loads(target.read_text())["objectives"] == ["pose_mse"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["config.json"]


def test_map_channels_are_counted_from_one_definition(tiny_dataset):
    from pfnets.localization import MAP_MODES, map_mode_channels
    from pfnets.world.house_maps import MAP_CHANNELS, room_type_planes
    from pfnets.world.house_maps import map_channel_count as count_names
    from pfnets.world.plan import ROOM_CATEGORIES

    assert MAP_CHANNELS == {"walls": 1, "doors": 1, "rooms": len(ROOM_CATEGORIES)}
    for mode, names in MAP_MODES.items():
        ds = TrajectoryDataset(tiny_dataset, "test", sensors=(), map_channels=names)
        assert map_mode_channels(mode) == count_names(names) == ds.channels
        assert ds[0]["map"].shape[0] == ds.channels
    planes = room_type_planes(torch.tensor([[0b101, 0b10000000]], dtype=torch.uint8).numpy())
    assert planes.shape == (8, 1, 2) and planes[:, 0, 0].tolist() == [1, 0, 1, 0, 0, 0, 0, 0]
    assert planes[7, 0, 1] == 1
    with pytest.raises(ValueError, match="map channels: expected a non-empty subset"):
        count_names(("walls", "furniture"))


def test_which_room_holds_a_point_has_one_answer(room_plan):
    import numpy as np

    from pfnets.data.beliefs import room_of
    from pfnets.world.house_maps import room_at

    inside, door, far = [3.0, 2.0], [-0.05, 2.0], [100.0, 100.0]
    points = np.array([inside, door, far])
    assert room_at(room_plan, points).tolist() == [0, -1, -1]
    assert room_at(room_plan, points, nearest=True).tolist() == [0, 0, 0]
    assert [room_of(room_plan, p) for p in points] == [0, 0, 0]


# ------------------------------------------------------------ a new kind, as the docs add it


def _design_example() -> str:
    """The Python block under "A new kind in 20 lines" in docs/design.md."""
    text = (Path(__file__).resolve().parents[1] / "docs" / "design.md").read_text()
    section = text.split("### A new kind in 20 lines", 1)[1]
    return section.split("```python\n", 1)[1].split("```", 1)[0]


@pytest.fixture(scope="module")
def gaussian_beams():
    """The example's class, defined as a module would (tests/test_readme.py runs the
    block too: the same class defined again replaces the first)."""
    module = types.ModuleType("design_example")
    with pytest.MonkeyPatch.context() as patch:
        # Registered for these tests only: the registry is restored after them.
        # (without the docs block's own run by tests/test_readme.py, another module's class)
        kinds = {k: v for k, v in _registry().items() if k != "gaussian-beams"}
        patch.setattr("pfnets.localization.model._REGISTRY", kinds)
        patch.setitem(sys.modules, module.__name__, module)
        code = compile(_design_example(), "docs/design.md", "exec", dont_inherit=True)
        exec(code, module.__dict__)
        yield model_class("gaussian-beams")


def _registry() -> dict[str, type]:
    import pfnets.localization.model as model_module

    return model_module._REGISTRY


def test_the_design_docs_new_kind_localizes(gaussian_beams, tiny_dataset, tmp_path):
    from pfnets.evaluate import evaluate

    model = open_model("gaussian-beams", sigma=0.3)
    assert isinstance(model, gaussian_beams) and model.config.sigma == 0.3
    assert "gaussian-beams" in built_kinds()
    # Its filter is the interface's: the paper's motion with the task's noise, its
    # observation model, evaluated beside Odometry-NF on the same trajectories.
    # Tracking on the tiny test split: 21 cm against Odometry-NF's 51 cm when written.
    config = task_config("tracking", split="test")
    m = evaluate(model, tiny_dataset, config, out=tmp_path / "eval", progress=False)
    assert m["model_kind"] == "gaussian-beams"
    assert m["rmse_cm"] < m["odometry_nf"]["rmse_cm"], (m["rmse_cm"], m["odometry_nf"])
    loaded, _ = load_model(save_model(tmp_path / "gb.pt", model))
    assert isinstance(loaded, gaussian_beams) and loaded.config == model.config


# ------------------------------------------------------------------ the one door


def test_the_shipped_index_is_what_the_files_say():
    from pfnets.localization.model import model_index
    from pfnets.shipped import INDEX_FILE, shipped_dir, shipped_models

    written = json.loads((shipped_dir() / INDEX_FILE).read_text())
    assert written == model_index(), "stale models/index.json: run write_model_index()"
    shipped = shipped_models()
    assert sorted(shipped) == sorted(p.stem for p in shipped_dir().glob("*.pt"))
    assert all(m.path.exists() and m.card.exists() for m in shipped.values())
    # No shipped name shadows a kind (open_model tries kinds first).
    assert not set(shipped) & set(model_kinds())


def test_open_model_opens_kinds_shipped_names_and_files(tmp_path):
    beam = open_model("beam", ["sigma_hit=0.1"], sensor="lidar")
    assert beam.kind == "beam" and beam.config.sigma_hit == 0.1 and beam.config.sensor == "lidar"
    assert beam.file_extra == {} and not beam.learned and "beam" in built_kinds()
    fresh = open_model("pfnet-fast", fresh=True, sensor="depth")
    assert fresh.kind == "pfnet-fast" and fresh.config.map_features == "global"
    # A learned kind's name alone is no trained model: commands that need one refuse it.
    with pytest.raises(ModelFileError, match="'pfnet' is a kind whose weights are learned"):
        open_model("pfnet")
    shipped = open_model("staged-lidar-w")
    assert shipped.kind == "pfnet-fast" and not shipped.training
    assert shipped.file_extra["optimizer_steps"] > 0
    # A file by path, its config changed: the weights load into the changed config.
    path = save_model(tmp_path / "m.pt", shipped, extra={"note": 2})
    scaled = open_model(path, observation_scale=0.25)
    assert scaled.config.observation_scale == 0.25 and scaled.file_extra == {"note": 2}
    for key, value in shipped.state_dict().items():
        assert torch.equal(scaled.state_dict()[key], value), key
    with pytest.raises(ModelFileError, match=r"neither a model kind \[.*'beam'.*\], a shipped"):
        open_model("sonar")
    with pytest.raises(ConfigError, match="no_such_field"):
        open_model("beam", no_such_field=1)


def test_a_kind_is_taken_by_one_class_but_a_redefinition_replaces_it(monkeypatch):
    from pfnets.localization import register_model

    monkeypatch.setattr("pfnets.localization.model._REGISTRY", dict(_registry()))

    def define(name: str) -> type:
        return type(name, (OdometryNF,), {"kind": "toy-kind", "__qualname__": name})

    first = register_model(define("Toy"))
    again = register_model(define("Toy"))  # the same class defined again: it replaces
    assert model_class("toy-kind") is again and again is not first
    with pytest.raises(ConfigError, match="model kind 'toy-kind' is already registered"):
        register_model(define("OtherToy"))
    with pytest.raises(ConfigError, match="model kind 'beam' is already registered"):
        register_model(type("Beam2", (OdometryNF,), {"kind": "beam", "__qualname__": "Beam2"}))
