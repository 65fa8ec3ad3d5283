"""Training by role: the registry of trainers (kind -> config class and trainer) and the
epoch engine the per-frame trainers and the log fine-tuning share."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
import torch

from pfnets.errors import ConfigError
from pfnets.training import (
    EpochPlan,
    FrameTrainConfig,
    HFTrainConfig,
    LSTMTrainConfig,
    PFNetFrameConfig,
    RunState,
    TrainConfig,
    cosine_lr,
    register_trainer,
    run_epochs,
    train,
    train_frames,
    trainer_for,
    trainer_kinds,
)
from pfnets.training import trainers as registry
from pfnets.training.engine import limits_reached


def test_the_registry_maps_each_trainer_kind_to_its_trainer():
    assert trainer_kinds() == ("floorplan-depth", "hf-net", "lstm-net", "pfnet-frames")
    assert trainer_for(None) == (TrainConfig, train)  # no kind: end to end
    assert trainer_for("lstm-net") == (LSTMTrainConfig, train)  # end to end, its own model
    assert trainer_for("hf-net") == (HFTrainConfig, train)  # the HF network, end to end
    assert trainer_for("floorplan-depth") == (FrameTrainConfig, train_frames)
    assert trainer_for("pfnet-frames") == (PFNetFrameConfig, train_frames)
    for kind in trainer_kinds():
        config_class, _ = trainer_for(kind)
        assert config_class().kind == kind  # the key is the config's own kind


def test_an_unknown_kind_lists_the_known_ones():
    with pytest.raises(
        ConfigError,
        match=r"^kind: expected one of \['floorplan-depth', 'hf-net', 'lstm-net', "
        r"'pfnet-frames'\] \(or none: end to end\), got 'nonsense'$",
    ):
        trainer_for("nonsense")


def test_a_trainer_registers_its_configs_under_their_kinds(monkeypatch):
    monkeypatch.setattr(registry, "_TRAINERS", dict(registry._TRAINERS))

    @dataclass(frozen=True)
    class ToyConfig:
        kind: str = "toy"

    @register_trainer(ToyConfig)
    def run(config: ToyConfig, out: str, **_: object) -> dict[str, int]:
        return {"epoch": 0}

    assert trainer_for("toy") == (ToyConfig, run) and "toy" in trainer_kinds()
    register_trainer(ToyConfig)(run)  # the same pair again: no change
    with pytest.raises(ConfigError, match="trainer kind 'toy' is already registered"):
        register_trainer(ToyConfig)(train)


def test_the_cosine_runs_from_lr_to_zero_over_the_epochs():
    plan = EpochPlan(epochs=2, lr=0.1)
    assert cosine_lr(plan, 0, 0, 10) == 0.1
    assert cosine_lr(plan, 1, 0, 10) == pytest.approx(0.05)
    assert cosine_lr(plan, 1, 5, 10) == pytest.approx(0.05 * (1 + math.cos(0.75 * math.pi)))
    assert cosine_lr(plan, 2, 0, 10) == pytest.approx(0.0)
    assert cosine_lr(EpochPlan(epochs=2, lr=0.1, cosine=False), 1, 5, 10) == 0.1
    # A per-frame config's fields make its plan.
    config = PFNetFrameConfig(epochs=3, lr=1e-3, log_every=7, stop_after_batches=4)
    assert EpochPlan.of(config) == EpochPlan(
        epochs=3, lr=1e-3, log_every=7, stop_after_batches=4, checkpoint_minutes=10.0
    )


def test_limits_count_batches_and_seconds():
    assert not limits_reached(EpochPlan(epochs=1, lr=1.0), 10**6, 1e9)
    assert limits_reached(EpochPlan(epochs=1, lr=1.0, stop_after_batches=3), 3, 0.0)
    assert not limits_reached(EpochPlan(epochs=1, lr=1.0, stop_after_batches=3), 2, 0.0)
    assert limits_reached(EpochPlan(epochs=1, lr=1.0, max_minutes=0.5), 0, 30.0)
    assert not limits_reached(EpochPlan(epochs=1, lr=1.0, max_minutes=0.5), 0, 29.9)


def _toy_run(plan: EpochPlan, state: dict | None = None) -> tuple[torch.nn.Linear, dict]:
    """A linear fit on 24 points with noisy targets drawn from each batch's generator:
    run by the engine from ``state`` (None: the start); returns the model and its state."""
    torch.manual_seed(0)
    model = torch.nn.Linear(3, 1)
    optimizer = torch.optim.AdamW(model.parameters(), lr=plan.lr)
    run = RunState()
    if state is not None:
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        run = state["run"]
    x = torch.linspace(-1, 1, 72).reshape(24, 3)
    saved: dict = {}

    def batches(epoch: int) -> list[np.ndarray]:
        g = torch.Generator().manual_seed(epoch)
        return list(np.asarray(torch.randperm(24, generator=g)).reshape(6, 4))

    def loss(index: np.ndarray, g: torch.Generator) -> torch.Tensor:
        target = x[index].sum(1, keepdim=True) + 0.1 * torch.randn(len(index), 1, generator=g)
        return (model(x[index]) - target).square().mean()

    def save(final_epoch: bool) -> None:
        saved.update(model=model.state_dict(), optimizer=optimizer.state_dict(), run=run)

    run_epochs(plan, run, optimizer, 6, batches, loss, None, save, progress=False)
    return model, saved


def test_the_engine_resumes_exactly_and_logs_every_log_every_batches():
    plan = EpochPlan(epochs=3, lr=0.05, log_every=2)
    whole, done = _toy_run(plan)
    assert done["run"].epoch == 3 and done["run"].global_step == 18
    assert [r["batch"] for r in done["run"].history[:3]] == [2, 4, 6]
    _, part = _toy_run(EpochPlan(epochs=3, lr=0.05, log_every=2, stop_after_batches=7))
    assert (part["run"].epoch, part["run"].position) == (1, 1)
    resumed, _ = _toy_run(plan, part)
    for a, b in zip(whole.parameters(), resumed.parameters(), strict=True):
        assert torch.equal(a, b)


def test_a_new_run_never_overwrites_a_run_directory(tmp_path):
    from pfnets.errors import ConfigError
    from pfnets.training import TrainConfig, train
    from pfnets.training.frames import FrameTrainConfig, train_frames

    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text('{"kept": true}')
    missing = str(tmp_path / "missing")
    for trainer, config in ((train, TrainConfig(data=missing)),
                            (train_frames, FrameTrainConfig(data=missing))):  # fmt: skip
        with pytest.raises(ConfigError, match=r"^out: .* holds a run \(config.json\); continue"):
            trainer(config, run, progress=False)
        assert (run / "config.json").read_text() == '{"kept": true}'
        assert sorted(p.name for p in run.iterdir()) == ["config.json"]
