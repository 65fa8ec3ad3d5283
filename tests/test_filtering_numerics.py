"""exp_flushed and logsumexp: torch's values (to the float) without exp's slow path."""

from __future__ import annotations

import math

import pytest
import torch

from pfnets.filtering.numerics import exp_floor, exp_flushed, logsumexp


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_exp_flushed_equals_exp_above_the_floor_and_zero_below(dtype: torch.dtype) -> None:
    g = torch.Generator().manual_seed(0)
    x = -torch.rand(4, 500, generator=g, dtype=dtype) * 3 * abs(exp_floor(dtype))
    x[0, :5] = -math.inf
    got, want = exp_flushed(x), torch.exp(x)
    floor = exp_floor(dtype)
    kept = x >= floor + 0.011
    # exp's slow path rounds its vector's other lanes differently: equal to 2 ulps.
    torch.testing.assert_close(got[kept], want[kept], rtol=2.5e-7, atol=0.0)
    assert bool((got[x < floor + 0.009] == 0).all())
    assert float((got - want).abs().max()) <= math.exp(floor + 0.011)
    assert bool((x < floor).sum() > 100)  # the case exercises the flush


def test_exp_flushed_gradient_is_exp_where_kept() -> None:
    x = torch.tensor([0.0, -1.0, -50.0, -90.0, -math.inf], requires_grad=True)
    exp_flushed(x).sum().backward()
    assert x.grad is not None
    want = torch.tensor([1.0, math.exp(-1.0), math.exp(-50.0), 0.0, 0.0])
    torch.testing.assert_close(x.grad, want, rtol=1e-6, atol=0.0)


@pytest.mark.parametrize("scale", [1.0, 300.0, 3000.0])
def test_logsumexp_equals_torch_on_spread_terms(scale: float) -> None:
    g = torch.Generator().manual_seed(1)
    x = torch.randn(6, 1000, generator=g) * scale
    x[1, ::3] = -math.inf  # pruned cells
    x[2] = x[2] + 1e4  # far from zero: the shift, not the clamp, keeps it exact
    torch.testing.assert_close(logsumexp(x, -1), torch.logsumexp(x, -1), rtol=0.0, atol=1e-5)
    torch.testing.assert_close(
        logsumexp(x, 0, keepdim=True), torch.logsumexp(x, 0, keepdim=True), rtol=0.0, atol=1e-3
    )


def test_logsumexp_keeps_torchs_special_values() -> None:
    x = torch.tensor(
        [
            [-math.inf, -math.inf, -math.inf],
            [0.0, math.inf, -1.0],
            [0.0, math.nan, -1.0],
            [-200.0, 0.0, -math.inf],
        ]
    )
    got = logsumexp(x, -1)
    assert got[0] == -math.inf
    assert got[1] == math.inf
    assert math.isnan(float(got[2]))
    assert float(got[3]) == pytest.approx(0.0, abs=1e-7)


def test_logsumexp_gradient_is_the_softmax() -> None:
    g = torch.Generator().manual_seed(2)
    x = (torch.randn(3, 50, generator=g) * 60).requires_grad_(True)
    logsumexp(x, -1).sum().backward()
    assert x.grad is not None
    torch.testing.assert_close(x.grad, torch.softmax(x.detach(), -1), rtol=1e-5, atol=1e-9)
