"""pfnets.sampling: uniform draws over free pixels (the one sampler of FreeSpace.sample,
the global initial belief and the authors' one-room particles) and Gaussian poses."""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest
from test_maps import two_rooms

from pfnets.errors import ConfigError, ShapeError
from pfnets.sampling import (
    gaussian_poses,
    inverse_softplus,
    uniform_free_points,
    uniform_free_poses,
)
from pfnets.world.house_maps import FreeSpace


def test_free_space_sample_stream_is_unchanged() -> None:
    """Data generation's draws, bit for bit: the digest was recorded from FreeSpace.sample
    before it called uniform_free_points (the frozen code at /work/base)."""
    free = FreeSpace.from_plan(two_rooms())
    rng = np.random.default_rng(7)
    a = free.sample(rng, 257)
    b = free.sample(rng, 31, room_id=free.room_ids[free.grid].max())
    after = rng.random(3)  # the generator is left where it was left before
    digest = hashlib.sha256(np.concatenate([a.ravel(), b.ravel(), after]).tobytes()).hexdigest()
    assert digest == "f9f9001ccfc5768647819e2e3ea6a29f8060c0187c31e58ad5217b86722f687d"


def test_points_and_poses_follow_the_pixel_convention() -> None:
    free = np.zeros((6, 9), bool)
    free[1, 2] = free[4, 7] = free[5, 0] = True
    res, origin = 0.25, (-1.0, 3.0)
    rng = np.random.default_rng(0)
    poses = uniform_free_poses(free, 6000, rng, res, origin)
    assert poses.shape == (6000, 3) and poses.dtype == np.float64
    u = np.floor((poses[:, 0] - origin[0]) / res).astype(int)
    v = np.floor((poses[:, 1] - origin[1]) / res).astype(int)
    assert free[v, u].all()
    # Every free pixel equally likely; uniform inside the pixel and in heading.
    counts = np.array([np.sum((v == r) & (u == c)) for r, c in [(1, 2), (4, 7), (5, 0)]])
    assert np.all(np.abs(counts - 2000) < 4 * math.sqrt(2000))
    inside = (poses[:, 0] - origin[0]) / res - u
    assert abs(inside.mean() - 0.5) < 0.02 and inside.min() < 0.01 and inside.max() > 0.99
    assert poses[:, 2].min() >= -math.pi and poses[:, 2].max() < math.pi
    assert abs(poses[:, 2].mean()) < 0.1 and poses[:, 2].std() == pytest.approx(1.81, abs=0.05)
    # A pose is the points' draws, then one heading each.
    rng = np.random.default_rng(0)
    np.testing.assert_array_equal(poses[:, :2], uniform_free_points(free, 6000, rng, res, origin))
    np.testing.assert_array_equal(poses[:, 2], rng.uniform(-math.pi, math.pi, 6000))


def test_bad_requests_raise() -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(ConfigError, match=r"has no free pixel"):
        uniform_free_points(np.zeros((3, 3), bool), 2, rng, 0.1, (0.0, 0.0))
    with pytest.raises(ConfigError, match="n: expected an integer >= 0"):
        uniform_free_poses(np.ones((3, 3), bool), -1, rng, 0.1, (0.0, 0.0))
    assert uniform_free_poses(np.ones((3, 3), bool), 0, rng, 0.1, (0.0, 0.0)).shape == (0, 3)
    with pytest.raises(ShapeError, match="3 values each"):
        gaussian_poses((0.0, 0.0), (0.1, 0.1, 0.1), 5, rng)


def test_gaussian_poses() -> None:
    poses = gaussian_poses((1.0, -2.0, 3.1), (0.1, 0.2, 0.3), 20000, np.random.default_rng(1))
    np.testing.assert_allclose(poses[:, :2].mean(0), [1.0, -2.0], atol=0.01)
    np.testing.assert_allclose(poses[:, :2].std(0), [0.1, 0.2], rtol=0.03)
    assert poses[:, 2].min() >= -math.pi and poses[:, 2].max() < math.pi
    past_pi = 0.5 * math.erfc((math.pi - 3.1) / 0.3 / math.sqrt(2))  # P(theta > pi), wrapped
    assert (poses[:, 2] < 0).mean() == pytest.approx(past_pi, abs=0.015)


@pytest.mark.parametrize("x", [1e-6, 0.04, math.radians(5), 1.0, 2.5, 40.0, 800.0])
def test_inverse_softplus_inverts_softplus(x):
    import torch

    raw = torch.tensor(inverse_softplus(x), dtype=torch.float64)
    assert torch.nn.functional.softplus(raw).item() == pytest.approx(x, rel=1e-12)


def test_inverse_softplus_gives_the_ray_nets_start_bit_for_bit():
    """The ray nets' bias started at log(expm1(x)) of 2.5 m and 1 m (float32): the same."""
    import torch

    start = torch.tensor([inverse_softplus(2.5), inverse_softplus(1.0)])
    assert torch.equal(start, torch.tensor([math.log(math.expm1(2.5)), math.log(math.expm1(1.0))]))


def test_inverse_softplus_refuses_non_positive_scales():
    with pytest.raises(ValueError, match="math domain"):
        inverse_softplus(0.0)
