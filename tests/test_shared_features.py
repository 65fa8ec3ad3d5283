"""Training shares each frame's observation features: the observation branch runs once
per truncated-BPTT segment on all its B * S frames, for the filter and ``obs_nce``, and
gives the same loss and gradients as the per-step path (a bound model call per step,
and again per step inside ``obs_nce``)."""

from __future__ import annotations

import math

import pytest
import torch

from pfnets.bench.pfnet import random_map, random_observation
from pfnets.localization import MapBatch, PFNetConfig, build_pfnet
from pfnets.localization.pfnet_base import OBSERVATION_FEATURES
from pfnets.runtime import seeded_generator
from pfnets.training import TrainConfig, optimizer_step, run_batch

B, T, SEGMENT = 2, 4, 2  # two segments of two steps
CASES = {
    "faithful-rgb": PFNetConfig(sensor="rgb", observation_width=0.05),
    "fast-rgbd": PFNetConfig(
        sensor="rgbd", map_features="global", orientation_bins=4, observation_width=0.05
    ),
}


def batch(sensor: str, dtype: torch.dtype) -> dict[str, torch.Tensor]:
    """B trajectories of T steps on 3 m x 3 m maps: poses inside, 20 cm odometry."""
    g = torch.Generator().manual_seed(5)
    poses = torch.rand(B, T, 3, generator=g, dtype=torch.float64)
    poses = poses * torch.tensor([2.0, 2.0, 2 * math.pi], dtype=torch.float64)
    poses = poses + torch.tensor([0.5, 0.5, -math.pi], dtype=torch.float64)
    odometry = torch.zeros(B, T, 3, dtype=torch.float64)
    odometry[..., 0] = 0.2
    maps = random_map(B, 150, 1, seed=2)
    return {
        **MapBatch(
            maps.map.to(dtype), maps.size, maps.resolution.to(dtype), maps.origin.to(dtype)
        ).as_batch(),
        **random_observation(sensor, B, T, seed=3),
        "poses": poses.to(dtype),
        "odometry": odometry.to(dtype),
    }


def train_batch(
    config: PFNetConfig, dtype: torch.dtype, shared: bool, monkeypatch: pytest.MonkeyPatch
) -> tuple[dict[str, float], list[dict[str, torch.Tensor]], list[int]]:
    """``run_batch`` with SGD updates after each segment: (its result, every parameter's
    gradient at each segment, the frame count of each observation-branch call).

    ``shared=False`` is the per-step path: the model's segment hook left out, so the
    bound model encodes every step's reading itself, and ``obs_nce`` does so again.
    """
    train = TrainConfig(model=config, batch_size=B, particles=3, bptt_steps=SEGMENT,
                        objectives=("pose_mse", "obs_nce:0.5"), nce_near=2, nce_far=2,
                        init_sigma_xy=0.2, seed=1)  # fmt: skip
    torch.manual_seed(0)
    model = build_pfnet(config).to(dtype).train()
    if not shared:
        monkeypatch.setattr(model, "segment_observations", lambda observations: observations)
    frames: list[int] = []
    model.observation.observation_branch.register_forward_hook(
        lambda _module, args, _out: frames.append(args[0].shape[0])
    )
    grads: list[dict[str, torch.Tensor]] = []

    def record(net: torch.nn.Module) -> None:
        grads.append({n: p.grad.clone() for n, p in net.named_parameters() if p.grad is not None})

    optimizer = torch.optim.SGD(model.parameters(), lr=0.05)
    step = optimizer_step(model, optimizer, train.l2, sync=record)
    result = run_batch(model, batch(config.sensor, dtype), train, seeded_generator("cpu", 7), step)
    monkeypatch.undo()
    return result, grads, frames


#: Gradient tolerance per dtype, relative to each gradient tensor's largest entry. In
#: float64 the two paths agree to ~1e-14; in float32 the branch's convolutions on 4 frames
#: round apart from those on 2 (~1e-5 of a bias gradient summed over many positions).
GRAD_TOLERANCE = {torch.float64: 1e-6, torch.float32: 1e-4}


@pytest.mark.parametrize("dtype", list(GRAD_TOLERANCE), ids=["f64", "f32"])
@pytest.mark.parametrize("case", list(CASES))
def test_shared_features_give_the_per_step_loss_and_gradients(
    case: str, dtype: torch.dtype, monkeypatch: pytest.MonkeyPatch
) -> None:
    config = CASES[case]
    old, old_grads, old_frames = train_batch(config, dtype, False, monkeypatch)
    new, new_grads, new_frames = train_batch(config, dtype, True, monkeypatch)

    # Per step: the filter's call and obs_nce's, B frames each; shared: one call per segment.
    assert old_frames == [B] * (2 * T)
    assert new_frames == [B * SEGMENT] * (T // SEGMENT)
    assert new["loss"] == pytest.approx(old["loss"], rel=1e-6)
    assert new["rmse_cm"] == pytest.approx(old["rmse_cm"], rel=1e-6)
    assert len(new_grads) == len(old_grads) == T // SEGMENT
    tolerance = GRAD_TOLERANCE[dtype]
    for seg_old, seg_new in zip(old_grads, new_grads, strict=True):
        assert seg_new.keys() == seg_old.keys()
        assert any(name.startswith("observation.observation_branch") for name in seg_old)
        largest = max(float(g.abs().max()) for g in seg_old.values())
        for name, g in seg_old.items():
            if name == "observation.dense.bias":
                # It shifts every score alike, which the weights' normalization and
                # obs_nce's softmax cancel: its gradient is 0 but for rounding, in both.
                assert float(g.abs().max()) < tolerance * largest
                assert float(seg_new[name].abs().max()) < tolerance * largest
                continue
            scale = float(g.abs().max())
            assert scale > 0, name
            torch.testing.assert_close(
                seg_new[name], g, rtol=0, atol=tolerance * scale, msg=lambda m, n=name: f"{n}: {m}"
            )


def test_precomputed_features_are_the_per_step_features() -> None:
    """The segment's features (B, S, 16, 14, 14) are each step's own observation features,
    and the bound model scores a step with them as with the raw reading."""
    config = CASES["fast-rgbd"]
    torch.manual_seed(0)
    model = build_pfnet(config).double()
    data = batch(config.sensor, torch.float64)
    readings = model.observations(data)
    assert readings is not None
    shared = model.segment_observations(readings)
    assert set(shared) == {*readings, OBSERVATION_FEATURES}
    assert shared[OBSERVATION_FEATURES].shape == (B, T, 16, 14, 14)
    bound = model.observation_model(MapBatch.from_batch(data))
    states = data["poses"][:, :1].expand(B, 3, 3).contiguous()
    for t in range(T):
        step = {k: v[:, t] for k, v in readings.items()}
        torch.testing.assert_close(
            shared[OBSERVATION_FEATURES][:, t], model.observation.observation_features(step)
        )
        with_features = {k: v[:, t] for k, v in shared.items()}
        torch.testing.assert_close(bound(states, with_features), bound(states, step))


def test_fast_train_bench_has_the_recipes_settings() -> None:
    """``pfnets bench --only fast-train`` times configs/pfnet-fast-rgb.yaml's step: its
    objectives and optimizer settings, batch, K and one segment of the whole trajectory;
    the settings reach the timed step."""
    from pathlib import Path

    from pfnets.bench.pfnet import FAST_RGB_TRAIN, bench_train_iteration
    from pfnets.config import load_yaml

    recipe = load_yaml(TrainConfig, Path(__file__).parents[1] / "configs/pfnet-fast-rgb.yaml")
    assert {k: getattr(recipe, k) for k in FAST_RGB_TRAIN} == FAST_RGB_TRAIN
    assert (recipe.batch_size, recipe.particles, recipe.bptt_steps) == (8, 30, 24)
    model = recipe.model
    assert (model.map_features, model.orientation_bins, model.observation_width) == (
        "global", 16, 0.25
    )  # fmt: skip
    small = {**FAST_RGB_TRAIN, "nce_near": 2, "nce_far": 2}
    result = bench_train_iteration(batch=2, particles=4, steps=2, map_side=150, repeats=1,
                                   warmup=0, config=CASES["fast-rgbd"], train=small)  # fmt: skip
    assert result["objectives"] == ["pose_mse", "obs_nce"] and result["l2"] == 4.0e-6
    assert result["train_iteration_s"] > 0
