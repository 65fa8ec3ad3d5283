"""PF-net's observation model as plain tensor functions: written once, run eagerly and exported.

Both PF-net variants (:mod:`~pfnets.localization.pfnet`, the faithful one, and
:mod:`~pfnets.localization.pfnet_fast`, the fast one) and their exports
(:mod:`pfnets.export`: TorchScript and ONNX) compute their maps, windows and
joint layers with these functions, so that there is one implementation of each:

- map preparation: :func:`prepare_map` (scale to walls +1 / free -1 / outside 0,
  box filter to the local map cell, :func:`box_filter_taps`);
- faithful: :func:`local_map_grid` and :func:`sample_local_maps` (every
  particle's 28 x 28 local map, one ``grid_sample``), :func:`joint_weights`,
  :func:`observation_half` and :func:`head` (the two locally-connected joint
  layers as one 5x5 layer, max-pool, dense);
- fast: :func:`lattice_geometry` and :func:`rotated_lattices` (the map resampled
  once per heading bin), :func:`stack_volume`, :func:`window_points` and
  :func:`sample_windows` (every particle's 14 x 14 feature window read from the
  volume), :func:`pointwise_halves` and :func:`pointwise_head` (the pointwise
  joint layer, max-pool, dense).

Every function is TorchScript-scriptable (typed arguments, no dataclasses, no
module-level values read inside: the shape constants below come in as default
arguments) and also traces for ONNX. The shape constants are defined here only.

Shapes: B batch, K particles, N = B*K (or a block of them), C map channels,
P positions of a joint layer. Units: metres, radians.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = [
    "LOCAL_MAP_SIZE",
    "LOCAL_MAP_CELL",
    "FEATURE_SIDE",
    "MAP_FEATURE_CHANNELS",
    "OBS_FEATURE_CHANNELS",
    "JOINT_CHANNELS",
    "JOINT_SIDE",
    "POOLED_SIDE",
    "FAST_POOLED_SIDE",
    "RECEPTIVE_MARGIN",
    "RING",
    "LATTICE_CHUNK",
    "box_filter_taps",
    "prepare_map",
    "local_map_grid",
    "sample_local_maps",
    "particle_major",
    "patches",
    "joint_weights",
    "observation_half",
    "head",
    "lattice_geometry",
    "bin_axes",
    "rotated_lattices",
    "stack_volume",
    "window_points",
    "sample_windows",
    "pointwise_halves",
    "pointwise_head",
]

LOCAL_MAP_SIZE = 28
"""Local map side in cells (the paper's 28)."""
LOCAL_MAP_CELL = 0.16
"""Local map cell side in metres: 28 * 0.16 m = 4.48 m, the paper's window."""
FEATURE_SIDE = 14
"""Side of the map and observation feature grids (32 cm cells)."""
MAP_FEATURE_CHANNELS = 8
"""Channels of the map branch's output."""
OBS_FEATURE_CHANNELS = 16
"""Channels of the observation branch's output."""
JOINT_CHANNELS = 16
"""Output channels of the joint layer(s) (faithful: 8 + 8 of its two layers)."""
JOINT_SIDE = FEATURE_SIDE - 2
"""Side of the faithful joint layers' output (3x3 'valid' on 14 x 14)."""
POOLED_SIDE = (JOINT_SIDE - 3) // 2 + 1
"""Side of the faithful joint output after max-pool 3/2 'valid' (5): the dense layer
reads POOLED_SIDE^2 * JOINT_CHANNELS values."""
FAST_POOLED_SIDE = (FEATURE_SIDE - 3) // 2 + 1
"""The same for the fast variant's 14 x 14 joint output (6)."""
RECEPTIVE_MARGIN = 14
"""Cells of 16 cm that a fast map feature's receptive field reaches beyond its own
pooled cell: conv 7x7 dilation 3 (9), max-pool (1), conv 5x5 at the 32 cm grid (4)."""
RING = 3
"""Features at a fast lattice's edge that the second convolution's zero padding
reaches (its 5x5 kernel: 2, and one more for the pooling's end)."""
LATTICE_CHUNK = 8
"""Lattices per call of the fast map branch (memory: ~130 S^2 floats each)."""


# ------------------------------------------------------------------------------- maps
def _column(states: Tensor, i: int) -> Tensor:
    """State component ``i`` of (B, K, 3) as (B, K, 1, 1), to broadcast over a window."""
    return states[..., i, None, None]


def box_filter_taps(width: Tensor) -> Tensor:
    """1-D taps of a centred box filter ``width`` pixels wide, one row per width: (N, T).

    ``width`` (N,) in pixels (> 0). Tap ``d`` (offset from the centre pixel, -n..n,
    T = 2n + 1 for the widest) weighs the overlap of pixel [d - 1/2, d + 1/2] with the
    box [-width/2, width/2], divided by ``width``: each row sums to 1, and a width of 8
    gives (1/2, 1, ..., 1, 1/2) / 8 on 9 taps. Convolving a piecewise-constant image
    with these taps gives its exact mean over the box centred on each pixel centre.
    """
    half = width.double() / 2
    n = max(int(math.ceil(float(half.max()) - 0.5)), 0)
    d = torch.arange(-n, n + 1, dtype=torch.float64, device=width.device)
    lo = torch.maximum(d - 0.5, -half[:, None])
    hi = torch.minimum(d + 0.5, half[:, None])
    return ((hi - lo).clamp_min(0) / width.double()[:, None]).to(torch.float32)


def prepare_map(map: Tensor, map_size: Tensor, map_resolution: Tensor, cell: float) -> Tensor:
    """A {0, 1} map (B, C, H, W) scaled to walls +1 / free -1 / outside 0, box-filtered.

    ``map_size`` (B, 2) int valid (H_b, W_b); ``map_resolution`` (B,) m/pixel; the
    box is ``cell / resolution`` pixels wide for each element. Outside the valid
    region the result is 0 whatever the padding. One depthwise convolution per axis
    for the whole batch (each element's taps follow its own resolution). Returns the
    (B, C, H, W) contiguous map in ``map``'s dtype.
    """
    batch, channels, height, width = map.shape[0], map.shape[1], map.shape[2], map.shape[3]
    rows = torch.arange(height, device=map.device)
    cols = torch.arange(width, device=map.device)
    valid = (rows[None, :, None] < map_size[:, 0, None, None]) & (
        cols[None, None, :] < map_size[:, 1, None, None]
    )
    mask = valid[:, None].to(map.dtype)
    scaled = (2.0 * map - 1.0) * mask
    resolution = map_resolution.to(map.dtype)
    taps = box_filter_taps(cell / resolution.to(torch.float64)).to(map.dtype)  # (B, T)
    if taps.shape[1] > 1:
        # Depthwise over the B*C planes: element b's channels all use element b's taps.
        groups = batch * channels
        weight = taps.repeat_interleave(channels, 0)[:, None, None, :]  # (B*C, 1, 1, T)
        pad = taps.shape[1] // 2
        planes = scaled.reshape(1, groups, height, width)
        planes = F.conv2d(planes, weight, None, [1, 1], [0, pad], [1, 1], groups)
        planes = F.conv2d(planes, weight.transpose(2, 3), None, [1, 1], [pad, 0], [1, 1], groups)
        # Mask again: the filter bleeds the map into the padding, by an amount that would
        # depend on how much padding the batch gives this element (none at the tensor's edge).
        scaled = planes.reshape(batch, channels, height, width) * mask
    return scaled.contiguous()


def local_map_grid(
    states: Tensor,
    map_shape: tuple[int, int],
    map_resolution: Tensor,
    map_origin: Tensor,
    size: int = LOCAL_MAP_SIZE,
    cell: float = LOCAL_MAP_CELL,
) -> Tensor:
    """The ``grid_sample`` grid of every particle's local map, stacked: (B, K*size, size, 2).

    ``states`` (B, K, 3) world poses (m, m, rad); ``map_shape`` the (H, W) of the map
    tensor (padding included); ``map_resolution`` (B,); ``map_origin`` (B, 2).
    Grid rows k*size .. (k+1)*size - 1 are particle k's local rows 0 .. size-1 (the
    convention of :mod:`~pfnets.localization.local_maps`). Coordinates are normalized
    for ``align_corners=False``: pixel u spans [u, u+1), -1 / +1 are the tensor's edges.
    """
    batch, particles = states.shape[0], states.shape[1]
    height, width = map_shape
    dtype, device = states.dtype, states.device
    index = torch.arange(size, dtype=dtype, device=device)
    forward = ((size - 0.5) - index)[:, None] * cell  # (size, 1): distance ahead of row i
    left = ((size - 1) / 2 - index)[None, :] * cell  # (1, size): distance left of column j
    x, y, theta = _column(states, 0), _column(states, 1), _column(states, 2)  # (B, K, 1, 1)
    cos, sin = torch.cos(theta), torch.sin(theta)
    world_x = x + forward * cos - left * sin  # (B, K, size, size)
    world_y = y + forward * sin + left * cos
    scale = 2.0 / map_resolution.to(dtype)[:, None, None, None]
    origin = map_origin.to(dtype)[:, None, None, None, :]
    grid_x = (world_x - origin[..., 0]) * scale / width - 1.0
    grid_y = (world_y - origin[..., 1]) * scale / height - 1.0
    return torch.stack([grid_x, grid_y], -1).reshape(batch, particles * size, size, 2)


def sample_local_maps(
    prepared: Tensor,
    map_resolution: Tensor,
    map_origin: Tensor,
    states: Tensor,
    size: int = LOCAL_MAP_SIZE,
    cell: float = LOCAL_MAP_CELL,
) -> Tensor:
    """Every particle's local map from the prepared map (B, C, H, W), stacked as
    (B, C, K*size, size) (one bilinear ``grid_sample``; values in [-1, 1], 0 outside)."""
    grid = local_map_grid(
        states, (prepared.shape[2], prepared.shape[3]), map_resolution, map_origin, size, cell
    )
    return F.grid_sample(prepared.to(states.dtype), grid, "bilinear", "zeros", False)


def particle_major(stacked: Tensor, particles: int, channels_last: bool) -> Tensor:
    """Stacked local maps (B, C, K*S, S) -> (B*K, C, S, S), particle-major.

    With ``channels_last`` the result has channels-last strides (the map branch's
    fast layout), built by one copy. A single channel is already both layouts.
    """
    batch, channels, size = stacked.shape[0], stacked.shape[1], stacked.shape[3]
    if channels == 1:
        return stacked.reshape(batch * particles, 1, size, size)
    maps = stacked.reshape(batch, channels, particles, size, size)
    if channels_last:
        maps = maps.permute(0, 2, 3, 4, 1).reshape(batch * particles, size, size, channels)
        return maps.permute(0, 3, 1, 2)
    return maps.transpose(1, 2).reshape(batch * particles, channels, size, size)


# ------------------------------------------------------------------ faithful joint part
def patches(x: Tensor, kernel: int) -> Tensor:
    """im2col: (N, C, H, W) -> (P, N, C * kernel^2), columns ordered (c, dy, dx).

    Position-major so that :func:`torch.bmm` over positions needs no further copy.
    """
    n, c = x.shape[0], x.shape[1]
    cols = x.unfold(2, kernel, 1).unfold(3, kernel, 1)  # (N, C, oh, ow, k, k), a view
    return cols.permute(2, 3, 0, 1, 4, 5).reshape(-1, n, c * kernel * kernel)


def joint_weights(
    weight3: Tensor, bias3: Tensor, weight5: Tensor, bias5: Tensor, start: int, stop: int
) -> tuple[Tensor, Tensor]:
    """Both faithful joint layers as one 5x5 layer on input channels ``start:stop``.

    ``weight3`` (P, 24, 3, 3, 8) of the 3x3 'valid' layer, ``weight5`` (P, 24, 5, 5, 8)
    of the 5x5 one on the input padded by 1: the 3x3 window is the centre of the
    5x5 one, so its kernel zero-padded to 5x5 beside the 5x5 kernel gives both
    outputs from one im2col. Returns the weight (P, c*25, 16) (outputs 0..7 from the
    3x3 layer, 8..15 from the 5x5 one) and the bias (P, 16).
    """
    w3 = F.pad(weight3[:, start:stop], [0, 0, 1, 1, 1, 1])
    weight = torch.cat([w3, weight5[:, start:stop]], -1)
    bias = torch.cat([bias3, bias5], -1)
    return weight.reshape(weight.shape[0], -1, weight.shape[-1]), bias


def observation_half(observation_features: Tensor, weight: Tensor, bias: Tensor) -> Tensor:
    """The faithful joint layers' sum over the 16 observation channels, plus bias.

    ``observation_features`` (B, 16, 14, 14); ``weight``, ``bias`` of
    :func:`joint_weights` on channels 8..24 -> (P=144, B, 16). Computed once per
    batch element: it is linear in the input, and every particle shares it.
    """
    cols = patches(F.pad(observation_features, [1, 1, 1, 1]), 5)
    return torch.baddbmm(bias[:, None, :], cols, weight)


def head(
    map_features: Tensor,
    observation_half: Tensor,
    map_weight: Tensor,
    dense_weight: Tensor,
    dense_bias: Tensor,
    side: int = JOINT_SIDE,
) -> Tensor:
    """The faithful joint part for N particles: (N, 8, 14, 14), (P, N, 16) -> (N,).

    ``observation_half`` holds each particle's row of :func:`observation_half`;
    ``map_weight`` is the map channels' joint weight (P, 200, 16); then ReLU,
    max-pool 3/2 'valid' (5 x 5) and the dense layer (``dense_weight`` (1, 400)).
    """
    n = map_features.shape[0]
    cols = patches(F.pad(map_features, [1, 1, 1, 1]), 5)  # (P, N, 200)
    out = torch.bmm(cols, map_weight).add_(observation_half).relu_()  # (P, N, 16)
    # (P, N, 16) -> (N, 16, 12, 12) for pooling; then flatten as (h, w, c).
    out = out.view(side, side, n, out.shape[2]).permute(2, 3, 0, 1)
    pooled = F.max_pool2d(out, 3, 2)  # 'valid': (N, 16, 5, 5)
    return F.linear(pooled.permute(0, 2, 3, 1).reshape(n, -1), dense_weight, dense_bias).view(n)


# --------------------------------------------------------------- fast: feature volume
def lattice_geometry(
    map_resolution: Tensor,
    map_origin: Tensor,
    map_size: Tensor,
    cell: float = LOCAL_MAP_CELL,
    margin: int = RECEPTIVE_MARGIN,
    ring: int = RING,
) -> tuple[Tensor, int]:
    """The fast lattices' centre (B, 2) and side S (cells, a multiple of 4) covering every map.

    The lattice of any heading holds the whole map plus the features' receptive
    ``margin`` (features anchored further out see only empty space, which reads 0,
    and are all equal) plus a ring of ``ring`` features that the second
    convolution's zero padding reaches. Anchors beyond that read the empty-space
    feature (:func:`sample_windows` clamps to inside the ring). S is rounded up to a
    multiple of 4 cells (an even number of features) so that the volume of one map
    alone pads to a larger batch's side by whole features on each side, keeping its
    anchors' positions (:func:`~pfnets.localization.map_features.pad_volume`).
    """
    res = map_resolution
    extent = map_size.flip(-1).to(res.dtype) * res[:, None]  # (B, 2) metres (x, y)
    centre = map_origin + extent / 2
    half = float(torch.linalg.vector_norm(extent, 2.0, [-1]).max()) / 2
    half = half + (margin + 2 * ring + 2) * cell
    side = 4 * int(math.ceil(half / (2 * cell)))
    return centre, side


def bin_axes(bins: int, dtype: torch.dtype, device: torch.device) -> tuple[Tensor, Tensor]:
    """Forward and left unit vectors (bins, 2) of each heading bin theta_j = 2 pi j / bins."""
    theta = torch.arange(bins, dtype=torch.float64, device=device) * (2 * math.pi / bins)
    fwd = torch.stack([theta.cos(), theta.sin()], -1)
    left = torch.stack([-theta.sin(), theta.cos()], -1)
    return fwd.to(dtype), left.to(dtype)


def rotated_lattices(
    prepared: Tensor,
    map_resolution: Tensor,
    map_origin: Tensor,
    centre: Tensor,
    side: int,
    bins: int,
    cell: float = LOCAL_MAP_CELL,
) -> Tensor:
    """The prepared maps (B, C, H, W) resampled on each bin's rotated lattice:
    (B*bins, C, S, S), element-major.

    Lattice cell (i, j) of bin k lies forward (S/2 - i - 1/2) cell and left
    (S/2 - j - 1/2) cell of ``centre`` (B, 2) along heading theta_k (rows run
    backward, columns to the right: the local maps' convention). ``map_resolution``
    (B,) and ``map_origin`` (B, 2) in the prepared map's dtype.
    """
    batch, channels = prepared.shape[0], prepared.shape[1]
    height, width = prepared.shape[2], prepared.shape[3]
    dtype, device = prepared.dtype, prepared.device
    fwd, left = bin_axes(bins, dtype, device)
    offs = (side / 2 - 0.5 - torch.arange(side, dtype=dtype, device=device)) * cell
    pts = (
        centre[:, None, None, None, :]
        + offs[None, None, :, None, None] * fwd[None, :, None, None, :]
        + offs[None, None, None, :, None] * left[None, :, None, None, :]
    )  # (B, bins, S, S, 2)
    res = map_resolution[:, None, None, None, None]
    size = torch.tensor([width, height], dtype=dtype, device=device)
    grid = (pts - map_origin[:, None, None, None, :]) / res * (2.0 / size) - 1.0
    lattices = F.grid_sample(
        prepared, grid.reshape(batch, bins * side, side, 2), "bilinear", "zeros", False
    )  # (B, C, bins*S, S)
    lattices = lattices.reshape(batch, channels, bins, side, side).transpose(1, 2)
    return lattices.reshape(batch * bins, channels, side, side)


def stack_volume(features: Tensor, bins: int) -> Tensor:
    """The map branch's output on :func:`rotated_lattices`, (B*bins, F, P, P), as the
    volume (B, F, bins + 1, P, P); slice ``bins`` repeats slice 0 (headings wrap)."""
    batch = features.shape[0] // bins
    feats = features.reshape(batch, bins, features.shape[1], features.shape[2], features.shape[3])
    feats = feats.transpose(1, 2)  # (B, F, bins, P, P)
    return torch.cat([feats, feats[:, :, :1]], 2).contiguous()


# ------------------------------------------------------------------ fast: per particle
def window_points(
    states: Tensor, cell: float = LOCAL_MAP_CELL, features: int = FEATURE_SIDE
) -> Tensor:
    """World (x, y) of each particle's 14 x 14 feature anchors: (B, K, 14, 14, 2).

    Feature (p, q) of a particle summarizes its local map's cells 2p..2p+2 x
    2q..2q+2 and is anchored at the centre of cell (2p, 2q): forward
    (27.5 - 2p) cell, left (13.5 - 2q) cell in the robot frame.
    """
    window = 2 * features
    idx = torch.arange(features, dtype=states.dtype, device=states.device)
    forward = ((window - 0.5) - 2 * idx)[:, None] * cell
    left = ((window - 1) / 2 - 2 * idx)[None, :] * cell
    x, y, theta = _column(states, 0), _column(states, 1), _column(states, 2)
    cos, sin = theta.cos(), theta.sin()
    return torch.stack([x + forward * cos - left * sin, y + forward * sin + left * cos], -1)


def sample_windows(
    volume: Tensor,
    centre: Tensor,
    states: Tensor,
    bins: int,
    cell: float = LOCAL_MAP_CELL,
    ring: int = RING,
    features: int = FEATURE_SIDE,
) -> Tensor:
    """Every particle's 14 x 14 feature window from a volume row per element: (B*K, F, 14, 14).

    ``volume`` (B, F, bins + 1, P, P) from :func:`stack_volume`, ``centre`` (B, 2) its
    lattices' centre, ``states`` (B, K, 3). The window is read from the two heading
    bins around the particle's heading, each bilinearly at the anchors' positions in
    that bin's lattice, and the two blended linearly in the heading (wrapping past
    the last bin). Differentiable w.r.t. the states and the volume.
    """
    batch, particles = states.shape[0], states.shape[1]
    nf, depth, pside = volume.shape[1], volume.shape[2], volume.shape[4]
    side = 2 * pside
    pts = window_points(states, cell, features) - centre[:, None, None, None, :]
    z = torch.remainder(states[..., 2], 2 * math.pi) * (bins / (2 * math.pi))  # (B, K)
    low = z.detach().floor().clamp(0, bins - 1)
    frac = z - low  # the gradient w.r.t. the heading flows through the blend
    slots = torch.stack([low, low + 1], -1)  # (B, K, 2)
    angle = slots * (2 * math.pi / bins)
    fwd = torch.stack([angle.cos(), angle.sin()], -1)  # (B, K, 2, 2)
    lft = torch.stack([-angle.sin(), angle.cos()], -1)
    forward = torch.einsum("bkpqd,bksd->bkspq", [pts, fwd])
    leftward = torch.einsum("bkpqd,bksd->bkspq", [pts, lft])
    p = (side / 2 - 0.5 - forward / cell) / 2
    q = (side / 2 - 0.5 - leftward / cell) / 2
    # Beyond the map's reach every feature is the empty-space one: clamp inside the ring.
    p = p.clamp(ring, pside - 1 - ring)
    q = q.clamp(ring, pside - 1 - ring)
    # The bins' lattices stacked vertically as one (B, F, (bins+1)*P, P) image: a 2-D
    # bilinear read at row slot*P + p never mixes two bins (p stays inside the ring),
    # and 2-D grid_sample is several times faster on CPU than the 3-D one.
    rows = p + slots[..., None, None] * pside
    image = volume.reshape(batch, nf, depth * pside, pside).to(states.dtype)
    grid = torch.stack([q * (2.0 / (pside - 1)) - 1, rows * (2.0 / (depth * pside - 1)) - 1], -1)
    grid = grid.reshape(batch, particles * 2 * features, features, 2)
    out = F.grid_sample(image, grid, "bilinear", "zeros", True)  # (B, F, K*2*14, 14)
    out = out.reshape(batch, nf, particles, 2, features, features)
    w = frac[:, None, :, None, None]
    blended = out[:, :, :, 0] * (1 - w) + out[:, :, :, 1] * w  # (B, F, K, 14, 14)
    return blended.transpose(1, 2).reshape(batch * particles, nf, features, features)


def pointwise_halves(
    weight: Tensor,
    bias: Tensor,
    observation_features: Tensor,
    map_channels: int = MAP_FEATURE_CHANNELS,
) -> tuple[Tensor, Tensor]:
    """The fast joint layer (an untied 1x1 layer, ``weight`` (196, 24, 1, 1, 16), ``bias``
    (196, 16)) split by input: its map half (196, 8, 16) and its observation half plus
    bias, once per element, (196, B, 16) from ``observation_features`` (B, 16, 14, 14)."""
    w = weight.reshape(weight.shape[0], weight.shape[1], weight.shape[-1])
    obs_cols = observation_features.flatten(2).permute(2, 0, 1)  # (196, B, 16)
    return w[:, :map_channels], torch.baddbmm(bias[:, None, :], obs_cols, w[:, map_channels:])


def pointwise_head(
    windows: Tensor,
    observation_half: Tensor,
    map_weight: Tensor,
    dense_weight: Tensor,
    dense_bias: Tensor,
    features: int = FEATURE_SIDE,
) -> Tensor:
    """The fast joint part: windows (B*K, 8, 14, 14) and the observation half
    (196, B, 16) of :func:`pointwise_halves` -> log-likelihoods (B*K,).

    ``relu(W_p [m_p; o_p] + b_p)`` at each of the 196 positions p, max-pool 3/2
    'valid' (6 x 6), dense (``dense_weight`` (1, 576)); per particle only the 8 map
    channels are multiplied.
    """
    total = windows.shape[0]
    particles = total // observation_half.shape[1]
    # Each element's row repeated for its K particles, (196, B*K, 16): expand + reshape,
    # the copy repeat_interleave makes (whose ONNX translation fails on a dynamic K).
    positions, batch, channels = observation_half.shape
    obs_half = observation_half[:, :, None].expand(positions, batch, particles, channels)
    obs_half = obs_half.reshape(positions, batch * particles, channels)
    cols = windows.flatten(2).permute(2, 0, 1)  # (196, B*K, 8)
    out = torch.baddbmm(obs_half, cols, map_weight).relu_()
    out = out.view(features, features, total, out.shape[2]).permute(2, 3, 0, 1)
    pooled = F.max_pool2d(out, 3, 2)  # 'valid': (B*K, 16, 6, 6)
    flat = pooled.permute(0, 2, 3, 1).reshape(total, -1)
    return F.linear(flat, dense_weight, dense_bias).view(total)
