"""The fast PF-net's map branch: run once per map, at a few orientations, then sampled.

The faithful PF-net (:mod:`~pfnets.localization.pfnet`) cuts a 28 x 28 local map
for every particle and runs its map branch on it, every step: 0.3-0.7 ms per
particle and step here, almost all of it that branch. But a convolution does
not care where on the map it runs: given a fully convolutional map branch, the
features of a particle's window are a window of the features of the whole map,
seen at the particle's heading. So the fast variant computes them once per map:

1. for each of ``bins`` headings theta_j = 2 pi j / bins, the prepared map is
   resampled onto a square *lattice* of 16 cm cells rotated so that theta_j
   points "up" (the local maps' convention: rows run backward, columns to the
   right), covering the whole map plus a margin;
2. the map branch (:class:`GlobalMapBranch`) runs on every lattice: 8 feature
   channels on a 32 cm grid, exactly what it would give on each 28 x 28 window
   cut from the lattice;
3. the features are resampled onto one world-aligned grid per bin and stacked
   along a heading axis into a *volume* (B, 8, bins + 1, H, W) (slice ``bins``
   repeats slice 0, so heading interpolation wraps);
4. per particle and step, the 14 x 14 feature window is one trilinear
   ``grid_sample`` of the volume: position bilinearly, heading linearly between
   the two nearest bins.

Step 4 is all that remains per particle, with the joint layers. Exactness: at a
bin's heading and on its lattice the window equals the branch run on the
particle's own (wider) local map; between lattice points and bins it is an
interpolation (bounds in ``tests/test_map_features.py``).

Why a different branch from the faithful one: its layer norms normalize each
28 x 28 window as a whole, with a scale per pixel of the window, so a feature
depends on where in the window it lies and cannot be computed once for the map.
:class:`GlobalMapBranch` has the same convolutions (24@3, 16@5, 8@7, 8@7 d2,
8@7 d3; max-pool 3/2; 4@3, 4@5) and normalizes each position over its channels
(a per-channel scale and shift), so it is translation-equivariant.

Its reference ("faithful") evaluation, :meth:`GlobalMapBranch.window_features`,
runs the branch per particle on a local map ``2 * margin`` cells wider than 28,
so that no 14 x 14 feature sees the window's zero padding (the receptive field
reaches 14 cells): that is what the volume reproduces.

Shapes: B batch, K particles, C map channels, F = 8 feature channels. Units:
metres, radians.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from pfnets.errors import ConfigError, ShapeError, check_count, check_shape
from pfnets.localization import pfnet_core as core
from pfnets.localization.layers import (
    LocallyConnected2d,
    ParallelConv,
    as_channels_last,
    max_pool_same,
)
from pfnets.localization.local_maps import PreparedMap, local_maps
from pfnets.localization.maps import MapBatch
from pfnets.localization.pfnet_core import (
    FEATURE_SIDE,
    LOCAL_MAP_SIZE,
    RECEPTIVE_MARGIN,
    window_points,
)

__all__ = [
    "BoundVolumeObservation",
    "needs_gradient",
    "choose_backend",
    "kernel_arguments",
    "fused_log_likelihood",
    "ChannelNorm",
    "GlobalMapBranch",
    "FeatureVolume",
    "RECEPTIVE_MARGIN",
    "distinct_maps",
    "feature_volume",
    "map_key",
    "pad_volume",
    "stack_volumes",
    "VolumeCache",
    "sample_windows",
    "window_points",
]


class ChannelNorm(nn.Module):
    """Layer norm over the channels at each position, per-channel scale and shift, ReLU.

    (N, C, H, W) -> (N, C, H, W). Translation-equivariant, unlike
    :class:`~pfnets.localization.layers.LayerNorm2d` (which normalizes over the
    whole (H, W, C) sample with a scale per element).
    """

    def __init__(self, channels: int, eps: float = 1e-5) -> None:
        super().__init__()
        self.channels = channels
        self.eps = eps
        self.weight = nn.Parameter(torch.ones(channels))
        self.bias = nn.Parameter(torch.zeros(channels))

    def extra_repr(self) -> str:
        return f"{self.channels}, eps={self.eps}"

    def forward(self, x: Tensor) -> Tensor:
        y = F.layer_norm(x.permute(0, 2, 3, 1), (self.channels,), self.weight, self.bias, self.eps)
        return F.relu_(y).permute(0, 3, 1, 2)


class GlobalMapBranch(nn.Module):
    """The fast variant's map branch: a lattice (N, C, S, S) at 16 cm -> (N, 8, S/2, S/2) at 32 cm.

    ``S`` even. Feature (p, q) summarizes lattice cells 2p..2p+2 x 2q..2q+2 (the
    max-pool's window, TensorFlow 'same': anchored at cell (2p, 2q)).
    """

    def __init__(self, channels: int, merge: bool = True) -> None:
        super().__init__()
        specs1 = [(24, 3, 1), (16, 5, 1), (8, 7, 1), (8, 7, 2), (8, 7, 3)]
        self.conv1 = ParallelConv(channels, specs1, merge)
        self.norm1 = ChannelNorm(64)
        self.conv2 = ParallelConv(64, [(4, 3, 1), (4, 5, 1)], merge)
        self.norm2 = ChannelNorm(8)

    def forward(self, lattice: Tensor) -> Tensor:
        x = max_pool_same(self.norm1(self.conv1(as_channels_last(lattice))))
        return self.norm2(self.conv2(x))

    def window_features(self, windows: Tensor, margin: int = RECEPTIVE_MARGIN) -> Tensor:
        """The reference: the branch on local maps widened by ``margin`` cells per side.

        ``windows`` (N, C, 28 + 2 margin, 28 + 2 margin) (``margin`` even) -> the
        (N, 8, 14, 14) features of the central 28 x 28 cells, which with
        ``margin >= RECEPTIVE_MARGIN`` never see the windows' zero padding.
        """
        if margin % 2:
            raise ConfigError(f"margin must be even, got {margin}")
        out = self(windows)
        m = margin // 2
        return out[:, :, m : m + FEATURE_SIDE, m : m + FEATURE_SIDE]


@dataclass
class FeatureVolume:
    """A map batch's features at every heading bin, on the bins' rotated lattices.

    Attributes:
        volume: (B, F, bins + 1, P, P); ``volume[:, :, j, p, q]`` is the feature of
            heading bin j (slice ``bins`` repeats slice 0, so headings wrap) anchored
            at the lattice cell (2p, 2q) of bin j: robot-frame offsets forward
            ``(S/2 - 2p - 1/2) cell``, left ``(S/2 - 2q - 1/2) cell`` from ``centre``
            along the bin's heading, with S = 2P the lattice side in cells.
        centre: (B, 2) world (x, y) of the lattices' common centre, metres.
        cell: the lattice cell (the local maps' 16 cm).
        bins: number of heading bins.
        index: (B,) long, the volume row of each batch element, when several elements
            share a map (then ``volume`` and ``centre`` hold one row per distinct
            map); None: row b is element b.
    """

    volume: Tensor
    centre: Tensor
    cell: float
    bins: int
    index: Tensor | None = None
    _numpy: np.ndarray | None = field(default=None, repr=False, compare=False)

    def channels_last(self) -> np.ndarray:
        """The volume as a contiguous float32 (rows, bins + 1, P, P, F) array (cached)."""
        if self._numpy is None:
            v = self.volume.detach().float().cpu().permute(0, 2, 3, 4, 1).contiguous()
            self._numpy = v.numpy()
        return self._numpy

    @property
    def side(self) -> int:
        """S, the lattice side in cells."""
        return 2 * self.volume.shape[-1]

    def reindexed(self, index: Tensor) -> FeatureVolume:
        """The same volume read by another batch: element b reads row ``index[b]`` ((B',)
        long, on the volume's device)."""
        return FeatureVolume(self.volume, self.centre, self.cell, self.bins, index)


def feature_volume(
    branch: GlobalMapBranch,
    prepared: PreparedMap,
    map_size: Tensor,
    bins: int,
    *,
    chunk: int = 8,
) -> FeatureVolume:
    """Run ``branch`` once per map and heading bin and stack the features (see the module).

    Args:
        branch: the map branch.
        prepared: (B, C, H, W) prepared maps (box filter of the lattice cell).
        map_size: (B, 2) valid (H, W) pixels of each map.
        bins: heading bins (>= 1).
        chunk: lattices per call of the branch (memory: ~130 S^2 floats each).

    Returns a :class:`FeatureVolume`. Differentiable w.r.t. the branch's parameters.
    """
    check_count("bins", bins)
    cell = prepared.cell
    centre, side = core.lattice_geometry(prepared.resolution, prepared.origin, map_size, cell)
    lattices = core.rotated_lattices(
        prepared.maps, prepared.resolution, prepared.origin, centre, side, bins, cell
    )
    feats = torch.cat([branch(lattices[i : i + chunk]) for i in range(0, len(lattices), chunk)])
    return FeatureVolume(core.stack_volume(feats, bins), centre, cell, bins)


def sample_windows(volume: FeatureVolume, states: Tensor) -> Tensor:
    """Every particle's 14 x 14 feature window from the volume: (B*K, F, 14, 14).

    ``states`` (B, K, 3). The window is read from the two heading bins around the
    particle's heading, each bilinearly at the anchors' positions in that bin's
    lattice, and the two blended linearly in the heading (wrapping past the last
    bin). Differentiable w.r.t. the states and the volume; one 2-D ``grid_sample``
    per distinct map (elements that share a map read it together, so the backward
    pass fills one gradient image per map, not per element).
    """
    check_shape("states", states, (None, None, 3), "(B, K, 3)")
    batch, particles = states.shape[:2]
    bins, cell = volume.bins, volume.cell
    if volume.index is None:
        return core.sample_windows(volume.volume, volume.centre, states, bins, cell)
    out = states.new_empty(batch, particles, volume.volume.shape[1], FEATURE_SIDE, FEATURE_SIDE)
    for u in range(volume.volume.shape[0]):
        members = (volume.index == u).nonzero().flatten()
        if members.numel() == 0:
            continue
        joined = states[members].reshape(1, -1, 3)
        got = core.sample_windows(
            volume.volume[u : u + 1], volume.centre[u : u + 1], joined, bins, cell
        )
        out = out.index_copy(0, members, got.reshape(len(members), particles, *got.shape[1:]))
    return out.reshape(batch * particles, *out.shape[2:])


def reference_windows(
    prepared: PreparedMap, states: Tensor, margin: int = RECEPTIVE_MARGIN
) -> Tensor:
    """Each particle's local map widened by ``margin`` cells per side: (B*K, C, 28+2m, 28+2m).

    The same sampling as :func:`~pfnets.localization.local_maps.local_maps`, for a
    window whose bottom edge lies ``margin`` cells behind the particle; the
    central 28 x 28 cells are its local map.
    """
    size = LOCAL_MAP_SIZE + 2 * margin
    x, y, theta = states.unbind(-1)
    back = margin * prepared.cell
    shifted = torch.stack([x - back * theta.cos(), y - back * theta.sin(), theta], -1)
    maps = local_maps(prepared, shifted, size)  # (B, K, C, size, size)
    return maps.reshape(-1, *maps.shape[2:])


def distinct_maps(maps: MapBatch) -> tuple[list[int], list[int]]:
    """The first element of each distinct map of the batch, and each element's map
    number among them (runs of one house share a map)."""
    first: list[int] = []
    index: list[int] = []
    for b in range(maps.map.shape[0]):
        for u, f in enumerate(first):
            if (
                torch.equal(maps.size[b], maps.size[f])
                and torch.equal(maps.origin[b], maps.origin[f])
                and torch.equal(maps.resolution[b], maps.resolution[f])
                and torch.equal(maps.map[b], maps.map[f])
            ):
                index.append(u)
                break
        else:
            index.append(len(first))
            first.append(b)
    return first, index


def cropped_map(maps: MapBatch, b: int) -> MapBatch:
    """Element ``b`` of a map batch alone, without the batch's padding (what it would
    be in a batch of its own)."""
    height, width = (int(v) for v in maps.size[b])
    return MapBatch(
        maps.map[b : b + 1, :, :height, :width],
        maps.size[b : b + 1],
        maps.resolution[b : b + 1],
        maps.origin[b : b + 1],
    )


def map_key(maps: MapBatch, b: int) -> bytes:
    """A digest of element ``b``'s map (its valid pixels, size, resolution and origin,
    dtypes included): equal for the same house in any batch, whatever its padding."""
    one = cropped_map(maps, b)
    digest = hashlib.blake2b(digest_size=20)
    for t in (one.map, one.size, one.resolution, one.origin):
        a = t.detach().cpu().contiguous().numpy()
        digest.update(f"{a.dtype}{a.shape}".encode())
        digest.update(a.tobytes())
    return digest.digest()


def pad_volume(volume: Tensor, pside: int, ring: int = core.RING) -> Tensor:
    """A volume (U, F, bins + 1, P, P) on lattices of P' = ``pside`` features a side.

    The lattices share their centre, so feature (p, q) of side P lies at (p + d, q + d)
    of side P' with d = (P' - P) / 2 (P' - P even: sides are multiples of 4 cells,
    :func:`~.pfnet_core.lattice_geometry`). Every feature further out than the map's
    reach is the empty-space one; the volume's own ``ring`` outermost features (which
    the convolutions' zero padding reaches, and which no read touches) and the new
    border are filled with it, the feature at (ring, ring) of each bin and element: what
    the larger lattice computes there, up to float rounding.
    """
    count, channels, depth, side = (int(n) for n in volume.shape[:3] + volume.shape[4:])
    if pside == side:
        return volume
    if pside < side or (pside - side) % 2:
        raise ShapeError(f"pad_volume: cannot pad a side of {side} features to {pside}")
    shift = (pside - side) // 2
    empty = volume[:, :, :, ring, ring, None, None]
    out = empty.expand(count, channels, depth, pside, pside).clone()
    lo, hi = shift + ring, shift + side - ring
    out[..., lo:hi, lo:hi] = volume[..., ring : side - ring, ring : side - ring]
    return out


def stack_volumes(volumes: list[FeatureVolume], index: Tensor | None = None) -> FeatureVolume:
    """Volumes of one map each (or a few) as one: their rows padded to the largest side
    (:func:`pad_volume`) and concatenated; ``index`` (B,) long, each batch element's row
    (None: row b is element b)."""
    first = volumes[0]
    if len(volumes) == 1:  # a batch of one house: no copy
        return FeatureVolume(first.volume, first.centre, first.cell, first.bins, index)
    pside = max(v.volume.shape[-1] for v in volumes)
    rows = torch.cat([pad_volume(v.volume, pside) for v in volumes])
    centre = torch.cat([v.centre for v in volumes])
    return FeatureVolume(rows, centre, first.cell, first.bins, index)


class VolumeCache:
    """Single maps' feature volumes kept across map batches, for evaluation.

    An evaluation filters the trajectories of one house in several consecutive batches;
    each batch would prepare the same map and compute the same volume again (0.5-1 s a
    house for a camera PF-net). Keyed by :func:`map_key`; valid for one set of weights
    (``weights``: any hashable that changes with them; another clears the cache); the
    ``capacity`` most recently used entries are kept. Not copied or pickled with its
    model (a copy starts empty).
    """

    def __init__(self, capacity: int = 16) -> None:
        check_count("capacity", capacity)
        self.capacity = capacity
        self._entries: OrderedDict[bytes, FeatureVolume] = OrderedDict()
        self._weights: Any = None
        self.hits = 0
        self.misses = 0

    def __len__(self) -> int:
        return len(self._entries)

    def __deepcopy__(self, memo: dict[int, Any]) -> VolumeCache:
        return VolumeCache(self.capacity)

    def __reduce__(self) -> tuple[Any, ...]:
        return (VolumeCache, (self.capacity,))

    def _follow(self, weights: Any) -> None:
        """Drop every entry if ``weights`` are not the ones they were computed with."""
        if weights != self._weights:
            self._entries.clear()
            self._weights = weights

    def get(self, key: bytes, weights: Any) -> FeatureVolume | None:
        """The volume kept for ``key`` under ``weights``, or None."""
        self._follow(weights)
        volume = self._entries.get(key)
        if volume is None:
            self.misses += 1
            return None
        self.hits += 1
        self._entries.move_to_end(key)
        return volume

    def put(self, key: bytes, weights: Any, volume: FeatureVolume) -> None:
        """Keep ``volume`` (detached) for ``key`` under ``weights``."""
        self._follow(weights)
        self._entries[key] = FeatureVolume(
            volume.volume.detach(), volume.centre.detach(), volume.cell, volume.bins
        )
        self._entries.move_to_end(key)
        while len(self._entries) > self.capacity:
            self._entries.popitem(last=False)


class BoundVolumeObservation(nn.Module):
    """An observation model that reads a map feature volume (the fast PF-net's, the HF
    network's), with a map batch: ``(states, observation) -> (B, K)``, the
    :class:`~pfnets.filtering.ObservationModel` to give a filter. ``model`` has a
    ``map_branch``, ``prepare_map(maps)``, ``feature_volume(prepared, map_size)`` and is
    called as ``model(states, observation, volume)``.

    The feature volume is computed at the first call and reused until a backward
    pass goes through it (its graph is then freed) or the map branch's parameters
    change (an optimizer step updates them in place): each truncated-BPTT segment
    of training differentiates through a volume of the current weights. Without
    gradients (evaluation) one volume serves every step, and each map's volume is
    kept in the model's :class:`VolumeCache` for the next batches that hold the same
    house (``cache=False``: computed for the batch as a whole, every time).
    """

    model: Any

    def __init__(self, model: Any, maps: MapBatch, cache: bool = True) -> None:
        super().__init__()
        self.model = model
        self.maps = maps
        self.cache = cache
        self._prepared: PreparedMap | None = None
        self._volume: FeatureVolume | None = None
        self._key: tuple[Any, ...] | None = None
        # The bound maps never change: which elements share a map is found once here,
        # not at every recomputation of the volume (after each backward pass in training).
        self._first, self._index = distinct_maps(maps)

    @property
    def map_size(self) -> Tensor:
        """(B, 2) the maps' valid (H, W) pixels."""
        return self.maps.size

    @property
    def prepared(self) -> PreparedMap:
        """The prepared map batch (``model.prepare_map``, on first use)."""
        if self._prepared is None:
            self._prepared = self.model.prepare_map(self.maps)
        return self._prepared

    def volume(self) -> FeatureVolume:
        """The feature volume of the current weights (cached, see the class)."""
        key = (torch.is_grad_enabled(), *self._weights_key())
        if self._volume is None or key != self._key:
            volume = self.compute_volume()
            if volume.volume.requires_grad:
                # A backward pass through it frees its graph: the next call computes a
                # new one (each truncated-BPTT segment gets its own).
                volume.volume.register_hook(self._forget)
            self._volume, self._key = volume, key
        return self._volume

    def _weights_key(self) -> tuple[Any, ...]:
        # dtype and device too: Module.to() converts parameters in place, version unchanged.
        return tuple(
            (id(p), p._version, p.dtype, p.device) for p in self.model.map_branch.parameters()
        )

    def _forget(self, grad: Tensor) -> None:
        self._volume = None

    def compute_volume(self) -> FeatureVolume:
        """A new volume (not cached), computed once per distinct map of the batch (runs
        of one house share it: :attr:`FeatureVolume.index`); without gradients, read
        from or kept in the model's :class:`VolumeCache` map by map."""
        if self.cache and not torch.is_grad_enabled():
            return self._cached_volume()
        prep, size, first, index = self.prepared, self.map_size, self._first, self._index
        if len(first) == prep.batch_size:
            return self.model.feature_volume(prep, size)
        pick = torch.tensor(first, device=size.device)
        sub = PreparedMap(prep.maps[pick], prep.resolution[pick], prep.origin[pick], prep.cell)
        vol = self.model.feature_volume(sub, size[pick])
        return vol.reindexed(torch.tensor(index, device=size.device))

    def _cached_volume(self) -> FeatureVolume:
        cache = getattr(self.model, "volume_cache", None)
        if cache is None:
            cache = VolumeCache()
            self.model.volume_cache = cache
        weights = self._weights_key()
        parts = []
        for b in self._first:
            key = map_key(self.maps, b)
            got = cache.get(key, weights)
            if got is None:
                one = cropped_map(self.maps, b)
                got = self.model.feature_volume(self.model.prepare_map(one), one.size)
                cache.put(key, weights, got)
            parts.append(got)
        size = self.map_size
        index = None
        if len(self._first) < size.shape[0]:
            index = torch.tensor(self._index, device=size.device)
        return stack_volumes(parts, index)

    def forward(self, states: Tensor, observation: Tensor | Mapping[str, Tensor]) -> Tensor:
        """states (B, K, 3), one step's observation -> log-likelihoods (B, K)."""
        return self.model(states, observation, self.volume())


# --------------------------------------------------------------------- the fused kernel
def needs_gradient(states: Tensor, volume: FeatureVolume, parameters: Any) -> bool:
    """Whether a call must be differentiable: grad mode on and the states, the volume or
    one of ``parameters`` requiring a gradient."""
    return torch.is_grad_enabled() and (
        states.requires_grad
        or volume.volume.requires_grad
        or any(p.requires_grad for p in parameters)
    )


def choose_backend(backend: str, states: Tensor, volume: FeatureVolume, parameters: Any) -> str:
    """``"torch"`` or ``"numba"``: what a ``backend`` setting (``auto``, ``torch``,
    ``numba``) selects for a call of a volume-reading observation model (the fast PF-net,
    the HF network). ``auto`` takes the fused kernel on the CPU without a gradient;
    ``numba`` where a gradient is needed, or off the CPU, is a ConfigError."""
    grad, on_cpu = needs_gradient(states, volume, parameters), states.device.type == "cpu"
    if backend == "auto":
        return "numba" if on_cpu and not grad else "torch"
    if backend == "numba":
        if grad:
            raise ConfigError(
                "backend: 'numba' computes no gradient, but this call requires one (grad "
                "mode on and states, volume or parameters requiring grad); use 'torch' or "
                "'auto', or call under torch.no_grad()"
            )
        if not on_cpu:
            raise ConfigError(
                f"backend: 'numba' runs on the CPU, got states on {states.device}; use "
                "'torch' or 'auto'"
            )
    return backend


def kernel_arguments(
    joint: LocallyConnected2d,
    dense: nn.Linear,
    volume: FeatureVolume,
    states: Tensor,
    features: Tensor,
) -> tuple[Any, ...]:
    """The arguments of :func:`~pfnets.localization.fast_kernels.fast_log_likelihood` for
    particles ``states`` (B, K, 3), observation features (B, 16, 14, 14), the pointwise
    joint layer ``joint`` and the head ``dense`` (contiguous float32 arrays; the joint
    layer split into its map and observation halves)."""
    batch = states.shape[0]
    map_weight, obs_half = core.pointwise_halves(joint.weight, joint.bias, features)
    rows = volume.index if volume.index is not None else torch.arange(batch)
    head = dense.weight.reshape(core.FAST_POOLED_SIDE, core.FAST_POOLED_SIDE,
                                core.JOINT_CHANNELS)  # fmt: skip
    return (
        volume.channels_last(),
        volume.centre.float().numpy(),
        rows.numpy().astype(np.int64),
        states.float().contiguous().numpy(),
        obs_half.transpose(0, 1).float().contiguous().numpy(),
        map_weight.float().contiguous().numpy(),
        head.float().contiguous().numpy(),
        float(dense.bias),
        float(volume.cell),
        core.RING,
    )


def fused_log_likelihood(
    joint: LocallyConnected2d,
    dense: nn.Linear,
    volume: FeatureVolume,
    states: Tensor,
    features: Tensor,
) -> Tensor:
    """Window sampling, the pointwise joint layer and the head in one compiled CPU kernel
    (:mod:`~pfnets.localization.fast_kernels`, no gradient): (B, K) unscaled scores."""
    from pfnets.localization.fast_kernels import fast_log_likelihood

    out = fast_log_likelihood(*kernel_arguments(joint, dense, volume, states, features))
    return torch.from_numpy(out).to(states.dtype)
