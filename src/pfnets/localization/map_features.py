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

import math
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from pfnets.filtering.belief import check_shape
from pfnets.localization.layers import ParallelConv, as_channels_last, max_pool_same
from pfnets.localization.local_maps import PreparedMap, local_maps

__all__ = [
    "ChannelNorm",
    "GlobalMapBranch",
    "FeatureVolume",
    "RECEPTIVE_MARGIN",
    "feature_volume",
    "sample_windows",
    "window_points",
]

#: Cells of 16 cm that a feature's receptive field reaches beyond its own pooled
#: cell: conv 7x7 dilation 3 (9), max-pool (1), conv 5x5 at the 32 cm grid (4).
RECEPTIVE_MARGIN = 14

_FEATURES = 14  # side of the feature window (32 cm cells)
_WINDOW = 28  # side of the local map window (16 cm cells)
#: Features at the lattice's edge that the second convolution's zero padding reaches
#: (its 5x5 kernel: 2, and one more for the pooling's end).
_RING = 3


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
            raise ValueError(f"margin must be even, got {margin}")
        out = self(windows)
        m = margin // 2
        return out[:, :, m : m + _FEATURES, m : m + _FEATURES]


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


def lattice_geometry(prepared: PreparedMap, map_size: Tensor, cell: float) -> tuple[Tensor, int]:
    """The lattices' centre (B, 2) and side S (even, cells) covering every map of the batch.

    The lattice of any heading holds the whole map plus the features' receptive
    margin (``RECEPTIVE_MARGIN`` cells: features anchored further out see only empty
    space, which reads 0, and are all equal) plus a ring of ``_RING`` features that
    the second convolution's zero padding reaches. Anchors beyond that read the
    empty-space feature (:func:`sample_windows` clamps to inside the ring).
    """
    res = prepared.resolution
    extent = map_size.flip(-1).to(res.dtype) * res[:, None]  # (B, 2) metres (x, y)
    centre = prepared.origin + extent / 2
    half = float(extent.norm(dim=-1).max()) / 2 + (RECEPTIVE_MARGIN + 2 * _RING + 2) * cell
    side = 2 * int(math.ceil(half / cell))
    return centre, side


def _bin_axes(bins: int, dtype: torch.dtype, device: torch.device) -> tuple[Tensor, Tensor]:
    """Forward and left unit vectors (bins, 2) of each heading bin theta_j = 2 pi j / bins."""
    theta = torch.arange(bins, dtype=torch.float64, device=device) * (2 * math.pi / bins)
    fwd = torch.stack([theta.cos(), theta.sin()], -1)
    left = torch.stack([-theta.sin(), theta.cos()], -1)
    return fwd.to(dtype), left.to(dtype)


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
    if bins < 1:
        raise ValueError(f"orientation bins must be >= 1, got {bins}")
    cell = prepared.cell
    dtype, device = prepared.maps.dtype, prepared.maps.device
    batch, channels, height, width = prepared.maps.shape
    centre, side = lattice_geometry(prepared, map_size, cell)
    fwd, left = _bin_axes(bins, dtype, device)
    # Lattice cell (i, j) of bin k: forward (S/2 - i - 1/2) cell, left (S/2 - j - 1/2) cell.
    offs = (side / 2 - 0.5 - torch.arange(side, dtype=dtype, device=device)) * cell
    pts = (
        centre[:, None, None, None, :]
        + offs[None, None, :, None, None] * fwd[None, :, None, None, :]
        + offs[None, None, None, :, None] * left[None, :, None, None, :]
    )  # (B, bins, S, S, 2)
    res = prepared.resolution[:, None, None, None, None]
    size = torch.tensor([width, height], dtype=dtype, device=device)
    grid = (pts - prepared.origin[:, None, None, None, :]) / res * (2.0 / size) - 1.0
    lattices = F.grid_sample(
        prepared.maps, grid.reshape(batch, bins * side, side, 2), "bilinear", "zeros", False
    )  # (B, C, bins*S, S)
    lattices = lattices.reshape(batch, channels, bins, side, side).transpose(1, 2)
    lattices = lattices.reshape(batch * bins, channels, side, side)
    feats = torch.cat([branch(lattices[i : i + chunk]) for i in range(0, batch * bins, chunk)])
    feats = feats.reshape(batch, bins, *feats.shape[1:]).transpose(1, 2)  # (B, F, bins, P, P)
    volume = torch.cat([feats, feats[:, :, :1]], 2).contiguous()
    return FeatureVolume(volume, centre, cell, bins)


def window_points(states: Tensor, cell: float) -> Tensor:
    """World (x, y) of each particle's 14 x 14 feature anchors: (B, K, 14, 14, 2).

    Feature (p, q) of a particle summarizes its local map's cells 2p..2p+2 x
    2q..2q+2 and is anchored at the centre of cell (2p, 2q): forward
    (27.5 - 2p) cell, left (13.5 - 2q) cell in the robot frame.
    """
    check_shape("states", states, (None, None, 3), "(B, K, 3)")
    idx = torch.arange(_FEATURES, dtype=states.dtype, device=states.device)
    forward = ((_WINDOW - 0.5) - 2 * idx)[:, None] * cell
    left = ((_WINDOW - 1) / 2 - 2 * idx)[None, :] * cell
    x, y, theta = (states[..., i, None, None] for i in range(3))
    cos, sin = theta.cos(), theta.sin()
    return torch.stack([x + forward * cos - left * sin, y + forward * sin + left * cos], -1)


def sample_windows(volume: FeatureVolume, states: Tensor) -> Tensor:
    """Every particle's 14 x 14 feature window from the volume: (B*K, F, 14, 14).

    ``states`` (B, K, 3). The window is read from the two heading bins around the
    particle's heading, each bilinearly at the anchors' positions in that bin's
    lattice, and the two blended linearly in the heading (wrapping past the last
    bin). Differentiable w.r.t. the states and the volume; one 2-D ``grid_sample``
    per distinct map (elements that share a map read it together, so the backward
    pass fills one gradient image per map, not per element).
    """
    batch, particles = states.shape[:2]
    if volume.index is None:
        return _sample(volume.volume, volume.centre, volume, states)
    out = states.new_empty(batch, particles, volume.volume.shape[1], _FEATURES, _FEATURES)
    for u in range(volume.volume.shape[0]):
        members = (volume.index == u).nonzero().flatten()
        if members.numel() == 0:
            continue
        joined = states[members].reshape(1, -1, 3)
        got = _sample(volume.volume[u : u + 1], volume.centre[u : u + 1], volume, joined)
        out = out.index_copy(0, members, got.reshape(len(members), particles, *got.shape[1:]))
    return out.reshape(batch * particles, *out.shape[2:])


def _sample(vol: Tensor, centre: Tensor, volume: FeatureVolume, states: Tensor) -> Tensor:
    """:func:`sample_windows` for a volume with one row per element of ``states``."""
    batch, particles = states.shape[:2]
    nf, depth, pside = vol.shape[1], vol.shape[2], vol.shape[-1]
    bins, cell, side = volume.bins, volume.cell, volume.side
    pts = window_points(states, cell) - centre[:, None, None, None, :]  # (B, K, 14, 14, 2)
    z = torch.remainder(states[..., 2], 2 * math.pi) * (bins / (2 * math.pi))  # (B, K)
    low = z.detach().floor().clamp(0, bins - 1)
    frac = z - low  # the gradient w.r.t. the heading flows through the blend
    slots = torch.stack([low, low + 1], -1)  # (B, K, 2)
    angle = slots * (2 * math.pi / bins)
    fwd = torch.stack([angle.cos(), angle.sin()], -1)  # (B, K, 2, 2)
    lft = torch.stack([-angle.sin(), angle.cos()], -1)
    forward = torch.einsum("bkpqd,bksd->bkspq", pts, fwd)
    leftward = torch.einsum("bkpqd,bksd->bkspq", pts, lft)
    p = (side / 2 - 0.5 - forward / cell) / 2
    q = (side / 2 - 0.5 - leftward / cell) / 2
    # Beyond the map's reach every feature is the empty-space one: clamp inside the ring.
    p = p.clamp(_RING, pside - 1 - _RING)
    q = q.clamp(_RING, pside - 1 - _RING)
    # The bins' lattices stacked vertically as one (B, F, (bins+1)*P, P) image: a 2-D
    # bilinear read at row slot*P + p never mixes two bins (p stays inside the ring),
    # and 2-D grid_sample is several times faster on CPU than the 3-D one.
    rows = p + slots[..., None, None] * pside
    image = vol.reshape(batch, nf, depth * pside, pside).to(states.dtype)
    grid = torch.stack([q * (2.0 / (pside - 1)) - 1, rows * (2.0 / (depth * pside - 1)) - 1], -1)
    grid = grid.reshape(batch, particles * 2 * _FEATURES, _FEATURES, 2)
    out = F.grid_sample(image, grid, "bilinear", "zeros", True)  # (B, F, K*2*14, 14)
    out = out.reshape(batch, nf, particles, 2, _FEATURES, _FEATURES)
    w = frac[:, None, :, None, None]
    blended = out[:, :, :, 0] * (1 - w) + out[:, :, :, 1] * w  # (B, F, K, 14, 14)
    return blended.transpose(1, 2).reshape(batch * particles, nf, _FEATURES, _FEATURES)


def reference_windows(
    prepared: PreparedMap, states: Tensor, margin: int = RECEPTIVE_MARGIN
) -> Tensor:
    """Each particle's local map widened by ``margin`` cells per side: (B*K, C, 28+2m, 28+2m).

    The same sampling as :func:`~pfnets.localization.local_maps.local_maps`, for a
    window whose bottom edge lies ``margin`` cells behind the particle; the
    central 28 x 28 cells are its local map.
    """
    size = _WINDOW + 2 * margin
    x, y, theta = states.unbind(-1)
    back = margin * prepared.cell
    shifted = torch.stack([x - back * theta.cos(), y - back * theta.sin(), theta], -1)
    maps = local_maps(prepared, shifted, size)  # (B, K, C, size, size)
    return maps.reshape(-1, *maps.shape[2:])
