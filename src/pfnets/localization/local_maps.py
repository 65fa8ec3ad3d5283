"""Per-particle local maps: a spatial transformer from one global map to K egocentric windows.

PF-net's observation model looks at the map through each particle's eyes: a
``size x size`` window (28 x 28 cells of 16 cm, 4.48 m x 4.48 m) cut from the
global map at the particle's pose, sampled bilinearly (Jaderberg et al.'s spatial
transformer, paper section 4), so the local map is differentiable w.r.t. the pose.

Convention (metres, radians):

- Global map: ``map`` (B, C, H, W), pixel (row v, col u) covers world
  x in origin_x + [u, u+1) * res and y in origin_y + [v, v+1) * res; row 0 is the
  *bottom* (lowest y; plots use ``origin='lower'``). Only the first ``map_size[b]``
  = (H_b, W_b) rows and columns of element b are the map, the rest is padding.
- Local map: an image (row 0 at the top). The particle sits at the middle of the
  *bottom edge*, facing "up": row i (0 = top) covers the distance ahead
  [(size - 1 - i), (size - i)) * cell, column j (0 = left) the distance to the
  particle's *left* ((size - 1) / 2 - j) * cell +- cell / 2. That is the world
  map as seen from above (plotted with ``origin='lower'``), rotated so the heading
  points up: a rotation, not a mirror, so the robot's left is the image's left,
  as in its camera image. Cell (i, j) is centred at robot-frame
  ``forward = (size - i - 0.5) * cell``, ``left = ((size - 1) / 2 - j) * cell``.
- Values: every channel in {0, 1} becomes ``2 m - 1`` (walls +1, free -1) inside
  the map and 0 ("neither") in the padding and everywhere outside the map (bilinear
  sampling ramps to 0 over the half pixel beyond the last valid pixel centre).

Anti-aliasing: the original samples a 2 cm map every 16 cm, so a 10 cm wall
between two sample points disappears. Here the scaled map is first box-filtered
to the cell size (:func:`prepare_map`: a box ``cell / res`` pixels wide, 8 for
2 cm maps, with fractional end taps so that it stays centred on the pixel). A
bilinear sample then reads the mean of the scaled map over the cell-sized square
around the sample point; a 10 cm wall gives at least 5/16 of a wall everywhere
along it. The filter runs once per map (:func:`prepare_map`), not per particle.

The computations are those of :mod:`~pfnets.localization.pfnet_core` (written once,
shared with the exports); this module adds the input checks and :class:`PreparedMap`.

Speed: all B*K windows come from one ``grid_sample`` call on the (B, C, H, W)
map, with the K grids of each element stacked as (B, K*size, size, 2); the
global map is never expanded or copied per particle.
"""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor, nn

from pfnets.errors import ConfigError, InputTypeError, check_shape
from pfnets.localization import pfnet_core as core
from pfnets.localization.pfnet_core import (
    LOCAL_MAP_CELL,
    LOCAL_MAP_SIZE,
    box_filter_taps,
    local_map_grid,
)

__all__ = [
    "LOCAL_MAP_SIZE",
    "LOCAL_MAP_CELL",
    "PreparedMap",
    "box_filter_taps",
    "prepare_map",
    "local_map_grid",
    "local_maps",
    "LocalMaps",
]


@dataclass(frozen=True)
class PreparedMap:
    """A global map ready for sampling: scaled to -1/+1/0 and filtered to the cell size.

    ``maps`` (B, C, H, W) float; ``resolution`` (B,) m/pixel; ``origin`` (B, 2) m,
    the world (x, y) of the lower-left corner of pixel (0, 0); ``cell`` the local
    cell size in metres the filter was made for.
    """

    maps: Tensor
    resolution: Tensor
    origin: Tensor
    cell: float

    @property
    def batch_size(self) -> int:
        """B."""
        return self.maps.shape[0]

    @property
    def channels(self) -> int:
        """C."""
        return self.maps.shape[1]


def _check_map_inputs(
    map: Tensor, map_size: Tensor, map_resolution: Tensor, map_origin: Tensor
) -> None:
    check_shape("map", map, (None, None, None, None), "(B, C, H, W)")
    batch, _, height, width = map.shape
    if not map.is_floating_point():
        raise InputTypeError(f"expected a floating-point map (B, C, H, W), got {map.dtype}")
    check_shape("map_size", map_size, (batch, 2), "(B, 2)")
    check_shape("map_resolution", map_resolution, (batch,), "(B,)")
    check_shape("map_origin", map_origin, (batch, 2), "(B, 2)")
    if map_size.is_floating_point() or map_size.is_complex():
        raise InputTypeError(
            f"expected integer map_size (B, 2) = (H, W) in pixels, got {map_size.dtype}"
        )
    too_big = (map_size[:, 0] > height) | (map_size[:, 1] > width) | (map_size < 1).any(1)
    if too_big.any():
        raise ConfigError(
            f"map_size must be within 1..(H, W) = ({height}, {width}) of the map tensor, got "
            f"{map_size[too_big].tolist()} in batch elements {too_big.nonzero().flatten().tolist()}"
        )
    if not (map_resolution > 0).all():
        raise ConfigError(f"map_resolution must be > 0 m/pixel, got {map_resolution.tolist()}")


def prepare_map(
    map: Tensor,
    map_size: Tensor,
    map_resolution: Tensor,
    map_origin: Tensor,
    cell: float = LOCAL_MAP_CELL,
) -> PreparedMap:
    """Scale a {0, 1} map to walls +1 / free -1 / outside 0 and box-filter it to ``cell``.

    Args:
        map: (B, C, H, W) in {0, 1}, zero-padded on top and right to a common H, W.
        map_size: (B, 2) int, the valid (H_b, W_b) of each element; the rest reads 0.
        map_resolution: (B,) m/pixel.
        map_origin: (B, 2) m, world (x, y) of the lower-left corner of pixel (0, 0).
        cell: the local map's cell size in metres: the box is ``cell / res`` pixels wide.

    Returns a :class:`PreparedMap` of the same (B, C, H, W). The filter is linear: a
    box straddling a wall reads the wall's share of the cell, and one straddling the
    map's border counts the outside as 0. Outside the valid region the result is 0,
    whatever the padding, so an element's local maps do not depend on the batch it
    is in. One depthwise convolution per axis for the whole batch (each element's
    taps follow its own resolution).
    """
    _check_map_inputs(map, map_size, map_resolution, map_origin)
    scaled = core.prepare_map(map, map_size, map_resolution, float(cell))
    return PreparedMap(scaled, map_resolution.to(map.dtype), map_origin.to(map.dtype), float(cell))


def local_maps(
    prepared: PreparedMap,
    states: Tensor,
    size: int = LOCAL_MAP_SIZE,
) -> Tensor:
    """Every particle's local map, sampled bilinearly from the prepared global map.

    Args:
        prepared: from :func:`prepare_map`, (B, C, H, W).
        states: (B, K, 3) world poses (x m, y m, theta rad).
        size: the local map side in cells (the cell size is ``prepared.cell``).

    Returns (B, K, C, size, size) (row 0 = furthest ahead, column 0 = leftmost;
    see the module's convention), values in [-1, 1], 0 outside the map.
    Differentiable w.r.t. the states (and the map). One ``grid_sample`` call.
    """
    check_shape("states", states, (prepared.batch_size, None, 3), "(B, K, 3)")
    batch, particles, _ = states.shape
    channels = prepared.channels
    out = core.sample_local_maps(
        prepared.maps, prepared.resolution, prepared.origin, states, size, prepared.cell
    )
    return out.reshape(batch, channels, particles, size, size).transpose(1, 2)


class LocalMaps(nn.Module):
    """:func:`prepare_map` and :func:`local_maps` as a module with fixed size and cell.

    ``prepare(map, map_size, map_resolution, map_origin) -> PreparedMap`` once per map,
    then ``forward(prepared, states (B, K, 3)) -> (B, K, C, size, size)`` per step.
    """

    def __init__(self, size: int = LOCAL_MAP_SIZE, cell: float = LOCAL_MAP_CELL) -> None:
        super().__init__()
        if size < 1 or cell <= 0:
            raise ConfigError(f"LocalMaps needs size >= 1 and cell > 0, got {size}, {cell}")
        self.size = size
        self.cell = cell

    def extra_repr(self) -> str:
        return f"size={self.size}, cell={self.cell}"

    def prepare(
        self, map: Tensor, map_size: Tensor, map_resolution: Tensor, map_origin: Tensor
    ) -> PreparedMap:
        """:func:`prepare_map` with this module's cell size."""
        return prepare_map(map, map_size, map_resolution, map_origin, self.cell)

    def forward(self, prepared: PreparedMap, states: Tensor) -> Tensor:
        """:func:`local_maps`: (B, K, C, size, size)."""
        if abs(prepared.cell - self.cell) > 1e-9:
            raise ConfigError(
                f"map was prepared for cell {prepared.cell} m, this LocalMaps uses {self.cell} m"
            )
        return local_maps(prepared, states, self.size)
