"""SE(2) helpers: angle wrap at the seam, compose/relative round trips, frames, torch and NumPy."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
import torch

from pfnets.geometry import compose, relative, robot_to_world, world_to_robot, wrap_angle


def random_poses(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-5, 5, (n, 2)), rng.uniform(-math.pi, math.pi, n)])


def test_wrap_angle_seam_and_range() -> None:
    values = torch.tensor(
        [math.pi, -math.pi, 3 * math.pi, -3 * math.pi, 2 * math.pi, 0.5], dtype=torch.float64
    )
    want = torch.tensor([-math.pi, -math.pi, -math.pi, -math.pi, 0.0, 0.5], dtype=torch.float64)
    assert torch.allclose(wrap_angle(values), want, atol=1e-12)
    rng = np.random.default_rng(0)
    angles = rng.uniform(-50, 50, 100_000)
    wrapped = wrap_angle(angles)
    assert isinstance(wrapped, np.ndarray)
    assert np.all(wrapped >= -math.pi) and np.all(wrapped < math.pi)
    # same angle on the circle
    assert np.allclose(np.cos(wrapped), np.cos(angles)) and np.allclose(
        np.sin(wrapped), np.sin(angles)
    )
    assert np.allclose(wrap_angle(torch.from_numpy(angles)).numpy(), wrapped)


def test_wrap_angle_gradient_is_one() -> None:
    theta = torch.tensor([-7.0, -0.1, 0.0, 3.0, 10.0], dtype=torch.float64, requires_grad=True)
    (gradient,) = torch.autograd.grad(wrap_angle(theta).sum(), theta)
    assert torch.equal(gradient, torch.ones_like(theta))


def test_compose_known_values_and_seam() -> None:
    pose = np.array([1.0, 2.0, math.pi / 2])
    assert np.allclose(compose(pose, np.array([1.0, 0.0, 0.0])), [1.0, 3.0, math.pi / 2])
    assert np.allclose(compose(pose, np.array([0.0, 1.0, 0.0])), [0.0, 2.0, math.pi / 2])
    # turning across the seam wraps the heading
    turned = compose(np.array([0.0, 0.0, math.pi - 0.1]), np.array([0.0, 0.0, 0.2]))
    assert turned[2] == pytest.approx(-math.pi + 0.1)
    # relative across the seam is the short way round
    step = relative(np.array([0.0, 0.0, math.pi - 0.1]), np.array([0.0, 0.0, -math.pi + 0.1]))
    assert step[2] == pytest.approx(0.2)


@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_compose_relative_round_trip(backend: str) -> None:
    poses_a, poses_b = random_poses(1000, 1), random_poses(1000, 2)
    a: Any = poses_a
    b: Any = poses_b
    if backend == "torch":
        a, b = torch.from_numpy(poses_a), torch.from_numpy(poses_b)
    motion = relative(a, b)
    back = compose(a, motion)
    assert type(back) is type(a)
    diff = np.asarray(back - b)
    diff[:, 2] = np.asarray(wrap_angle(diff[:, 2]))
    assert np.abs(diff).max() < 1e-9
    # and the other way: relative(a, compose(a, u)) == u (u's heading wrapped)
    u = np.asarray(motion)
    assert np.allclose(np.asarray(relative(a, compose(a, motion))), u)


def test_frames_are_inverse_and_broadcast() -> None:
    rng = np.random.default_rng(3)
    motion = rng.normal(size=(4, 7, 3))
    theta = rng.uniform(-math.pi, math.pi, (4, 7))
    there = robot_to_world(motion, theta)
    assert np.allclose(world_to_robot(there, theta), motion)
    assert np.allclose(
        np.linalg.norm(there[..., :2], axis=-1), np.linalg.norm(motion[..., :2], axis=-1)
    )
    assert np.allclose(there[..., 2], motion[..., 2])
    torch_result = robot_to_world(torch.from_numpy(motion), torch.from_numpy(theta))
    assert np.allclose(torch_result.numpy(), there)


def test_compose_is_differentiable() -> None:
    pose = torch.tensor([[0.3, -0.2, 2.5]], dtype=torch.float64, requires_grad=True)
    motion = torch.tensor([[0.4, 0.1, 0.9]], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(compose, (pose, motion))
    assert torch.autograd.gradcheck(relative, (pose, motion))
