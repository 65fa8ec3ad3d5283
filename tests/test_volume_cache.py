"""Feature volumes kept per house across batches (evaluation), and the padding that lets
one house's volume join a batch of larger maps."""

from __future__ import annotations

import copy
import pickle

import pytest
import torch

from pfnets.bench.pfnet import random_map, random_observation
from pfnets.errors import ShapeError
from pfnets.localization import PFNetConfig, build_pfnet
from pfnets.localization.layers import ParallelConv, max_pool_same
from pfnets.localization.local_maps import LOCAL_MAP_CELL
from pfnets.localization.map_features import (
    BoundVolumeObservation,
    VolumeCache,
    map_key,
    pad_volume,
)
from pfnets.localization.maps import MapBatch
from pfnets.localization.pfnet_core import RING, lattice_geometry


def _joined(small: MapBatch, large: MapBatch, order: list[int]) -> MapBatch:
    """One batch of the two maps' elements in ``order`` (0 small, 1 large), zero-padded
    to the larger one, as the collate function pads."""
    height, width = large.map.shape[2], large.map.shape[3]
    padded = torch.zeros(1, small.map.shape[1], height, width)
    padded[:, :, : small.map.shape[2], : small.map.shape[3]] = small.map
    parts = [(padded, small), (large.map, large)]
    return MapBatch(
        torch.cat([parts[i][0] for i in order]),
        torch.cat([parts[i][1].size for i in order]),
        torch.cat([parts[i][1].resolution for i in order]),
        torch.cat([parts[i][1].origin for i in order]),
    )


@pytest.fixture(scope="module")
def net():
    torch.manual_seed(5)
    model = build_pfnet(PFNetConfig(map_features="global", orientation_bins=8)).eval()
    with torch.no_grad():
        for p in model.parameters():  # away from the init's zero biases and unit scales
            p.add_(0.05 * torch.randn_like(p))
    return model


@pytest.fixture(scope="module")
def maps():
    small = random_map(1, 200, seed=1)  # 4 m x 4 m
    large = random_map(1, 340, seed=2)  # 6.8 m x 6.8 m, another centre than the small map's
    moved = MapBatch(large.map, large.size, large.resolution, torch.tensor([[-1.3, 0.7]]))
    return small, moved


def _states(batch: MapBatch, particles: int, seed: int) -> torch.Tensor:
    """Poses uniform over each element's map, and up to 1 m beyond it."""
    g = torch.Generator().manual_seed(seed)
    extent = batch.size.flip(-1).float() * batch.resolution[:, None]
    u = torch.rand(batch.map.shape[0], particles, 2, generator=g) * 1.5 - 0.25
    xy = batch.origin[:, None] + u * extent[:, None]
    theta = torch.rand(batch.map.shape[0], particles, 1, generator=g) * 12.6 - 6.3
    return torch.cat([xy, theta], -1)


def test_lattice_sides_are_multiples_of_four(maps) -> None:
    for m in maps:
        _, side = lattice_geometry(m.resolution, m.origin, m.size, LOCAL_MAP_CELL)
        assert side % 4 == 0


def test_padded_volume_equals_the_larger_batchs(net, maps) -> None:
    """The small map's volume alone, padded to the side of a batch that holds a larger
    map, reads as the batch's own volume wherever a particle can read (inside the ring)."""
    small, large = maps
    obs = net.observation
    with torch.no_grad():
        alone = obs.feature_volume(obs.prepare_map(small), small.size)
        batch = _joined(small, large, [0, 1])
        direct = obs.feature_volume(obs.prepare_map(batch), batch.size)
    p, q = alone.volume.shape[-1], direct.volume.shape[-1]
    assert q > p  # the batch's lattice is the larger map's
    padded = pad_volume(alone.volume, q)
    inner = (..., slice(RING, q - RING), slice(RING, q - RING))
    # float rounding of the lattices' sample points (another tensor size normalizes
    # them) on the maps' sharp edges: measured 3.6e-5 of features up to ~1
    assert torch.allclose(padded[inner], direct.volume[:1][inner], atol=1e-4)
    assert not torch.allclose(padded, direct.volume[:1], atol=1e-2)  # the ring differs
    assert torch.allclose(alone.centre, direct.centre[:1])
    with pytest.raises(ShapeError, match="cannot pad"):
        pad_volume(alone.volume, p + 1)


def test_cached_likelihoods_equal_the_batchs_own(net, maps) -> None:
    """A batch read through the cache (each map's volume alone, padded, shared rows) gives
    the log-likelihoods of the volume computed for the batch as a whole; a second batch of
    the same houses in another order reads the kept volumes and gives its own direct
    figures too."""
    small, large = maps
    obs = net.observation
    obs.__dict__.pop("volume_cache", None)
    obs_reading = random_observation("rgb", 3, seed=6)
    for order, seed in (([0, 1, 1], 7), ([1, 0, 0], 8)):
        batch = _joined(small, large, order)
        states = _states(batch, 40, seed)
        with torch.no_grad():
            cached = BoundVolumeObservation(obs, batch)(states, obs_reading)
            direct = BoundVolumeObservation(obs, batch, cache=False)(states, obs_reading)
        assert cached.abs().max() > 0.1
        assert torch.allclose(cached, direct, atol=1e-4), float((cached - direct).abs().max())
    cache = obs.volume_cache
    assert isinstance(cache, VolumeCache)
    assert (cache.misses, cache.hits, len(cache)) == (2, 2, 2)


def test_cache_follows_the_weights(maps) -> None:
    """An in-place change of the map branch (an optimizer step) drops the kept volumes;
    with gradients on, nothing is kept and the volume is differentiable."""
    small, _ = maps
    net = build_pfnet(PFNetConfig(map_features="global", orientation_bins=4)).eval()
    obs = net.observation
    states = _states(small, 10, 9)
    reading = random_observation("rgb", 1, seed=9)
    with torch.no_grad():
        before = net.observation_model(small)(states, reading)
        for p in obs.map_branch.parameters():
            p.add_(0.2)
        after = net.observation_model(small)(states, reading)
        direct = BoundVolumeObservation(obs, small, cache=False)(states, reading)
    assert not torch.allclose(before, after, atol=1e-3)
    assert torch.allclose(after, direct, atol=1e-5)
    assert obs.volume_cache.misses == 2 and obs.volume_cache.hits == 0
    volume = net.observation_model(small).volume()
    assert volume.volume.requires_grad
    assert obs.volume_cache.misses == 2  # not consulted


def test_cache_is_bounded_and_not_copied(net) -> None:
    obs = net.observation
    cache = VolumeCache(capacity=2)
    houses = [random_map(1, 120, seed=s) for s in range(3)]
    keys = [map_key(h, 0) for h in houses]
    assert len(set(keys)) == 3
    with torch.no_grad():
        for key, house in zip(keys, houses, strict=True):
            cache.put(key, "w", obs.feature_volume(obs.prepare_map(house), house.size))
    assert len(cache) == 2 and cache.get(keys[0], "w") is None  # the oldest went
    assert cache.get(keys[2], "w") is not None
    assert cache.get(keys[2], "other weights") is None and len(cache) == 0
    cache.put(keys[1], "w", obs.feature_volume(obs.prepare_map(houses[1]), houses[1].size))
    assert len(copy.deepcopy(cache)) == 0
    assert len(pickle.loads(pickle.dumps(cache))) == 0


def test_map_key_ignores_padding(maps) -> None:
    small, large = maps
    batch = _joined(small, large, [1, 0])
    assert map_key(batch, 1) == map_key(small, 0)
    assert map_key(batch, 0) == map_key(large, 0)
    moved = MapBatch(small.map, small.size, small.resolution, small.origin + 0.02)
    assert map_key(moved, 0) != map_key(small, 0)


def test_observation_branch_pools_before_concatenating() -> None:
    """Pooling each convolution's output before the concatenation is the same numbers as
    pooling the concatenation (the max-pool is per channel)."""
    torch.manual_seed(10)
    conv = ParallelConv(1, [(8, 3, 1), (8, 5, 1), (4, 5, 2), (4, 5, 4)], merge=False)
    x = torch.randn(3, 1, 56, 56).contiguous(memory_format=torch.channels_last)
    with torch.no_grad():
        joined = max_pool_same(conv(x))
        parts = torch.cat([max_pool_same(p) for p in conv.parts(x)], 1)
    assert len(conv.parts(x)) == 4
    assert torch.equal(joined, parts)
