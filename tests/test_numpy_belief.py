"""The NumPy belief kernels (pfnets.filtering.numpy_belief) equal their torch twins.

Normalized log-weights, ESS, (circular) mean and covariance to 1e-6 in float64, and
systematic resampling's ancestors identical given the same uniform, on random beliefs
of several sizes and seeds, degenerate weights included.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from pfnets.filtering import Belief, DegenerateBeliefError, Systematic, numpy_belief
from pfnets.filtering.belief import normalize_log_weights


def _log_weights(kind: str, k: int, rng: np.random.Generator) -> np.ndarray:
    """(K,) log-weights of one of the cases the online filter meets."""
    log_w = rng.standard_normal(k) * 20.0 - 500.0  # far from normalized, widely spread
    if kind == "some ruled out":
        log_w[rng.random(k) < 0.6] = -np.inf
        log_w[0] = 3.0
    elif kind == "one survivor":
        log_w[:] = -np.inf
        log_w[rng.integers(k)] = -1e4
    elif kind == "all ruled out":
        log_w[:] = -np.inf
    elif kind == "uniform":
        log_w[:] = 7.5
    elif kind == "huge":
        log_w = rng.standard_normal(k) * 1e3 + 1e5
    return log_w


CASES = ["random", "some ruled out", "one survivor", "all ruled out", "uniform", "huge"]


@pytest.mark.parametrize("kind", CASES)
@pytest.mark.parametrize("seed, k", [(0, 1), (1, 2), (2, 37), (3, 1000), (4, 4099)])
def test_summary_equals_the_torch_belief(kind: str, seed: int, k: int) -> None:
    rng = np.random.default_rng(seed)
    states = np.stack(
        [rng.normal(3.0, 2.0, k), rng.normal(-1.0, 0.5, k), rng.uniform(-math.pi, math.pi, k)], 1
    ).astype(np.float32)
    if seed % 2:  # a cloud across the +-pi seam
        states[:, 2] = np.float32(math.pi) - np.abs(rng.normal(0, 0.2, k)).astype(np.float32)
        states[::2, 2] -= np.float32(2 * math.pi)
    log_w = _log_weights(kind, k, rng)
    before = log_w.copy()
    got = numpy_belief.summarize(states, log_w, angular=2)
    np.testing.assert_array_equal(log_w, before)  # the input is left as it was

    torch_log_w = torch.from_numpy(log_w)[None]
    want_log_w = normalize_log_weights(torch_log_w, "uniform")
    belief = Belief(torch.from_numpy(states.astype(np.float64))[None], want_log_w)
    want_log_w = want_log_w[0].numpy()
    ruled_out = np.isneginf(want_log_w)
    np.testing.assert_array_equal(np.isneginf(got.log_weights), ruled_out)
    np.testing.assert_allclose(got.log_weights[~ruled_out], want_log_w[~ruled_out], atol=1e-6)
    assert got.ess == pytest.approx(belief.ess().item(), rel=1e-6, abs=1e-6)
    np.testing.assert_allclose(got.mean, belief.mean(angular=2)[0].numpy(), rtol=0, atol=1e-6)
    assert -math.pi <= got.mean[2] < math.pi
    np.testing.assert_allclose(
        got.covariance, belief.covariance(angular=2)[0].numpy(), rtol=0, atol=1e-6
    )
    np.testing.assert_array_equal(got.log_weights, numpy_belief.normalize(log_w))


@pytest.mark.parametrize("kind", CASES)
@pytest.mark.parametrize("seed, k, n", [(0, 1, 5), (1, 10, 10), (2, 500, 137), (3, 3000, 8000)])
def test_systematic_equals_the_torch_resampler(kind: str, seed: int, k: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    log_w = normalize_log_weights(torch.from_numpy(_log_weights(kind, k, rng))[None], "uniform")
    generator = torch.Generator().manual_seed(seed)
    offset = torch.rand((1, 1), generator=generator, dtype=torch.float64).item()
    want = Systematic().ancestors(log_w, n, torch.Generator().manual_seed(seed))[0].numpy()
    got = numpy_belief.systematic(numpy_belief.normalize(log_w[0].numpy()), offset, n)
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(np.bincount(got, minlength=k), np.bincount(want, minlength=k))


def test_systematic_counts_are_floor_or_ceil_of_n_w() -> None:
    weights = np.array([0.5, 0.25, 0.125, 0.125, 0.0])
    with np.errstate(divide="ignore"):
        log_w = np.log(weights)
    for offset in (0.0, 0.3, 0.999):
        counts = np.bincount(numpy_belief.systematic(log_w, offset, 8), minlength=5)
        np.testing.assert_array_equal(counts, [4, 2, 1, 1, 0])
    counts = np.bincount(numpy_belief.systematic(log_w, 0.5, 3), minlength=5)
    assert counts.sum() == 3 and counts[4] == 0 and all(abs(counts - 3 * weights) < 1)


def test_bad_log_weights_and_arguments_raise() -> None:
    with pytest.raises(DegenerateBeliefError, match=r"NaN or \+inf"):
        numpy_belief.normalize(np.array([0.0, np.nan]))
    with pytest.raises(DegenerateBeliefError, match=r"NaN or \+inf"):
        numpy_belief.summarize(np.zeros((2, 3), np.float32), np.array([0.0, np.inf]), 2)
    with pytest.raises(ValueError, match=r"expected \(K, D\) and \(K,\)"):
        numpy_belief.summarize(np.zeros((3, 3), np.float32), np.zeros(2))
    with pytest.raises(ValueError, match="num_particles"):
        numpy_belief.systematic(np.zeros(2), 0.5, 0)
    with pytest.raises(ValueError, match="offset"):
        numpy_belief.systematic(np.zeros(2), 1.0, 2)


def test_torch_covariance_wraps_headings_at_the_seam() -> None:
    states = torch.tensor(
        [[[0.0, 0.0, math.pi - 0.1], [2.0, 1.0, -math.pi + 0.1]]], dtype=torch.float64
    )
    belief = Belief(states, torch.log(torch.tensor([[0.75, 0.25]], dtype=torch.float64)))
    cov = belief.covariance(angular=2)[0]
    # x: mean 0.5, var 0.75 * 0.25 + 0.25 * 2.25 = 0.75; y: var 0.1875; cov(x, y) 0.375
    assert cov[0, 0].item() == pytest.approx(0.75)
    assert cov[1, 1].item() == pytest.approx(0.1875)
    assert cov[0, 1].item() == pytest.approx(0.375) and torch.equal(cov, cov.T)
    assert cov[2, 2].item() < 0.05  # not the ~9.9 rad^2 of unwrapped residuals
    naive = belief.covariance()[0]
    assert naive[2, 2].item() > 5.0
