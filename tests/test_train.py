"""Training end to end at tiny scale: it learns, it resumes exactly, it fails clearly."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import pytest
import torch

from pfnets.errors import ConfigError
from pfnets.evaluate import evaluate, task_config
from pfnets.localization import (
    FloorplanDepthConfig,
    FloorplanDepthPF,
    PFNetConfig,
    build_pfnet,
    load_model,
    save_model,
    shifted_controls,
)
from pfnets.training import TrainConfig, build_model, model_kind, train


def tiny_config(root, **changes) -> TrainConfig:
    base = TrainConfig(
        model=PFNetConfig(sensor="depth"),
        data=str(root),
        epochs=2,
        batch_size=4,
        particles=8,
        bptt_steps=4,
        lr=1e-3,
        workers=0,
        seed=3,
    )
    return replace(base, **changes)


def test_shifted_controls_line_up_with_steps():
    odo = torch.arange(12.0).reshape(1, 4, 3)
    controls = shifted_controls(odo)
    assert torch.equal(controls[0, 0], torch.zeros(3))
    assert torch.equal(controls[0, 1:], odo[0, :3])


def test_training_lowers_the_loss_and_beats_odometry(train_data, tmp_path):
    # lr 1e-3: at 2e-3 the tiny run (2 batches an epoch) overshoots on gen5's houses
    # (its loss climbs back to the first epoch's by epoch 10 and it loses to odometry).
    config = tiny_config(train_data, epochs=12, lr=1e-3)
    summary = train(config, tmp_path / "run", progress=False)
    assert summary["finished"] and summary["epoch"] == 12
    losses = [e["train_loss"] for e in summary["epochs"]]
    assert sum(losses[-3:]) / 3 < 0.8 * sum(losses[:3]) / 3
    for name in ("checkpoint.pt", "model.pt", "log.csv", "epochs.csv", "config.json"):
        assert (tmp_path / "run" / name).exists()
    # On its own training trajectories, with the training belief, PF-net beats odometry.
    m = evaluate(
        tmp_path / "run" / "model.pt",
        train_data,
        task_config("tracking", particles=30, steps=8, split="train"),
        progress=False,
    )
    assert m["rmse_cm"] < m["odometry_nf"]["rmse_cm"]


def test_resume_gives_the_same_weights(train_data, tmp_path):
    config = tiny_config(train_data, epochs=2)
    train(config, tmp_path / "whole", progress=False)
    # Interrupted after 1 batch (a checkpoint is written), then resumed twice.
    first = train(replace(config, stop_after_batches=1), tmp_path / "parts", progress=False)
    assert not first["finished"] and first["position"] == 1
    # A stopped run leaves a model file of its weights, the checkpoint's.
    stopped = torch.load(tmp_path / "parts" / "model.pt", weights_only=True)["state_dict"]
    state = torch.load(tmp_path / "parts" / "checkpoint.pt", weights_only=False)["model"]
    assert all(torch.equal(stopped[k], state[k]) for k in state)
    second = train(
        replace(config, stop_after_batches=2), tmp_path / "parts", resume=True, progress=False
    )
    assert not second["finished"]
    last = train(config, tmp_path / "parts", resume=True, progress=False)
    assert last["finished"]
    a = torch.load(tmp_path / "whole" / "model.pt", weights_only=True)["state_dict"]
    b = torch.load(tmp_path / "parts" / "model.pt", weights_only=True)["state_dict"]
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key
    # A finished 1-epoch run extended with `--resume epochs=2` is the 2-epoch run.
    short = train(replace(config, epochs=1), tmp_path / "extended", progress=False)
    assert short["finished"] and short["epoch"] == 1
    extended = train(
        config, tmp_path / "extended", resume=True, progress=False, resume_overrides=["epochs=2"]
    )
    assert extended["finished"] and extended["epoch"] == 2
    c = torch.load(tmp_path / "extended" / "model.pt", weights_only=True)["state_dict"]
    for key in a:
        assert torch.equal(a[key], c[key]), key
    # Anything that would change what a batch computes cannot change on resume.
    with pytest.raises(ValueError, match="resume: 'lr' cannot change"):
        train(
            config, tmp_path / "extended", resume=True, progress=False, resume_overrides=["lr=0.1"]
        )


def test_bad_models_and_configs(train_data, tmp_path):
    with pytest.raises(ValueError, match="not a readable model file"):
        (tmp_path / "junk.pt").write_bytes(b"not a model")
        load_model(tmp_path / "junk.pt")
    with pytest.raises(ValueError, match="model file not found"):
        load_model(tmp_path / "missing.pt")
    torch.save({"format": "something else"}, tmp_path / "foreign.pt")
    with pytest.raises(ValueError, match="not a pfnets model"):
        load_model(tmp_path / "foreign.pt")
    # Weights of an RGB model under a depth config: a one-line error naming the file.
    from pfnets.localization import build_pfnet

    save_model(tmp_path / "rgb.pt", build_pfnet(PFNetConfig(sensor="rgb")))
    blob = torch.load(tmp_path / "rgb.pt", weights_only=True)
    blob["config"]["sensor"] = "depth"
    torch.save(blob, tmp_path / "mixed.pt")
    with pytest.raises(ValueError, match=r"mixed\.pt: weights do not match"):
        load_model(tmp_path / "mixed.pt")
    with pytest.raises(ValueError, match="resume: no checkpoint"):
        train(tiny_config(train_data), tmp_path / "fresh", resume=True, progress=False)
    with pytest.raises(ValueError, match="soft_resampling_alpha"):
        TrainConfig(soft_resampling_alpha=1.5)


def test_objectives_are_registered_and_weighted(train_data, tmp_path):
    from pfnets.data.dataset import TrajectoryDataset, collate_trajectories
    from pfnets.localization import build_pfnet
    from pfnets.runtime import seeded_generator
    from pfnets.training import (
        get_objective,
        objective_names,
        parse_objectives,
        register_objective,
        run_batch,
    )

    assert {"pose_mse", "mixture_nll"} <= set(objective_names())
    assert parse_objectives(("pose_mse", "mixture_nll:0.5")) == [
        ("pose_mse", 1.0),
        ("mixture_nll", 0.5),
    ]
    for bad, message in [
        (("poses",), r"unknown 'poses'; expected one of \["),
        (("pose_mse:-1",), "weight must be a number > 0"),
        (("pose_mse:x",), "expected name or name:weight"),
        ((), "at least one"),
    ]:
        with pytest.raises(ValueError, match=message):
            TrainConfig(objectives=bad)
    ds = TrajectoryDataset(train_data, "train", sensors=("depth",))
    batch = collate_trajectories([ds[i] for i in range(4)])
    torch.manual_seed(0)
    net = build_pfnet(PFNetConfig(sensor="depth"))

    def loss(objectives):
        config = tiny_config(train_data, objectives=objectives)
        return run_batch(net, batch, config, seeded_generator("cpu", 5))["loss"]

    mse, nll = loss(("pose_mse",)), loss(("mixture_nll",))
    assert mse > 0 and nll != mse
    assert loss(("pose_mse:2",)) == pytest.approx(2 * mse, rel=1e-6)
    assert loss(("pose_mse", "mixture_nll:0.5")) == pytest.approx(mse + 0.5 * nll, rel=1e-5)

    # A new objective is one registered function; the loop needs no edit.
    @register_objective("test_weight_norm")
    def weight_norm(segment):
        return sum(w.square().sum() for w in segment.model.regularized_parameters())

    assert get_objective("test_weight_norm") is weight_norm
    expected = float(weight_norm(type("S", (), {"model": net})()).detach())
    assert loss(("test_weight_norm",)) == pytest.approx(expected, rel=1e-5)
    # Training with it runs end to end through the registry.
    train(tiny_config(train_data, epochs=1, objectives=("pose_mse", "test_weight_norm:0.01"),
                      max_batches=1, max_valid_batches=1), tmp_path / "objective-run",
          progress=False)  # fmt: skip


def test_legacy_loss_key_of_old_checkpoints():
    from pfnets.training.checkpoints import legacy_config

    assert legacy_config({"loss": "mixture", "lr": 1.0}) == {
        "lr": 1.0,
        "objectives": ["mixture_nll"],
    }
    assert legacy_config({"loss": "mse"})["objectives"] == ["pose_mse"]


def test_the_end_to_end_model_is_the_registrys_kind_of_its_config():
    torch.manual_seed(1)
    built = build_model(TrainConfig(model=PFNetConfig(sensor="depth", map_features="global")))
    torch.manual_seed(1)
    direct = build_pfnet(PFNetConfig(sensor="depth", map_features="global"))
    assert built.kind == "pfnet-fast" and model_kind(PFNetConfig()) == "pfnet"
    for (key, a), b in zip(built.state_dict().items(), direct.state_dict().values(), strict=True):
        assert torch.equal(a, b), key  # the same draws as before the registry
    assert model_kind(FloorplanDepthConfig()) == "floorplan-depth"
    with pytest.raises(ConfigError, match="TrainConfig is the config of no registered kind"):
        model_kind(TrainConfig())


@dataclass(frozen=True)
class _DepthEndToEnd(TrainConfig):
    """End to end with another kind: the floor-plan-depth model's config as ``model``."""

    model: FloorplanDepthConfig = field(  # type: ignore[assignment]
        default_factory=lambda: FloorplanDepthConfig(sensor="depth", width=8)
    )


def test_the_end_to_end_trainer_trains_any_kind(train_data, tmp_path):
    config = _DepthEndToEnd(
        data=str(train_data), epochs=1, batch_size=4, particles=8, bptt_steps=4, lr=1e-3,
        workers=0, seed=3, max_batches=1, max_valid_batches=1, device="cpu",
    )  # fmt: skip
    train(config, tmp_path / "run", progress=False)
    model, extra = load_model(tmp_path / "run" / "model.pt")
    assert isinstance(model, FloorplanDepthPF) and model.config == config.model
    assert extra["stages"][-1]["trainer"] == "end-to-end"
    torch.manual_seed(config.seed)
    fresh = build_model(config).state_dict()
    assert any(not torch.equal(v, fresh[k]) for k, v in model.state_dict().items())
    # The checkpoint's config is read back as the subclass: the run extends.
    summary = train(
        config, tmp_path / "run", resume=True, progress=False, resume_overrides=["epochs=2"]
    )
    assert summary["finished"] and summary["epoch"] == 2
