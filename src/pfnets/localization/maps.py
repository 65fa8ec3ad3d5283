"""Maps as the models read them: :class:`MapBatch`, a batch of global maps.

A map is a float tensor (C, H, W) in {0, 1} plus its resolution (metres per pixel)
and origin (the world (x, y) of pixel (row 0, column 0)'s lower-left corner, row 0
at the bottom); channel 0 is always the walls. The batch zero-pads every map to the
largest and records each map's own size.

Shapes: B batch, C channels, H x W pixels; metres.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import torch
from scipy import ndimage
from torch import Tensor

from pfnets.config import ConfigError
from pfnets.errors import ShapeError, check_shape

__all__ = ["MapBatch", "InteriorSampler"]

#: The dataset batch keys of the four map tensors, in :class:`MapBatch` field order.
_MAP_KEYS = ("map", "map_size", "map_resolution", "map_origin")


@dataclass(frozen=True)
class MapBatch:
    """A batch of global maps: the four tensors that always travel together.

    Attributes:
        map: (B, C, H, W) float in {0, 1}, zero-padded to the batch's largest map.
        size: (B, 2) int64, each map's own (H, W) in pixels (padding excluded).
        resolution: (B,) metres per pixel.
        origin: (B, 2) metres, the world (x, y) of the lower-left corner of pixel
            (row 0, column 0); row 0 is the bottom row.
    """

    map: Tensor
    size: Tensor
    resolution: Tensor
    origin: Tensor

    def __post_init__(self) -> None:
        check_shape("map", self.map, (None, None, None, None), "(B, C, H, W)")
        b = self.map.shape[0]
        check_shape("map_size", self.size, (b, 2), "(B, 2)")
        check_shape("map_resolution", self.resolution, (b,), "(B,)")
        check_shape("map_origin", self.origin, (b, 2), "(B, 2)")

    @classmethod
    def from_batch(cls, batch: Mapping[str, Tensor]) -> MapBatch:
        """The maps of a dataset batch (keys ``map``, ``map_size``, ``map_resolution``,
        ``map_origin``, as :func:`~pfnets.data.dataset.collate_trajectories` gives them)."""
        missing = [k for k in _MAP_KEYS if k not in batch]
        if missing:
            raise ConfigError(
                f"batch has no {missing}; expected the dataset keys {list(_MAP_KEYS)}"
            )
        return cls(*(batch[k] for k in _MAP_KEYS))

    @classmethod
    def from_grid(
        cls, walls: np.ndarray, resolution: float, origin: tuple[float, float]
    ) -> MapBatch:
        """A one-map batch of the walls channel from a (H, W) grid (True or 1 where a wall
        is), ``resolution`` metres per pixel and the ``origin`` (x, y) metres of pixel (0, 0)'s
        lower-left corner, row 0 at the bottom: e.g. an ``OccupancyMap``'s ``walls``, which
        the classical filters and the LIDAR PF-nets read."""
        if walls.ndim != 2:
            raise ShapeError(f"walls: expected a (H, W) grid, got {walls.shape}")
        return cls(
            torch.from_numpy(np.asarray(walls, np.float32))[None, None],
            torch.tensor([list(walls.shape)], dtype=torch.int64),
            torch.tensor([resolution], dtype=torch.float32),
            torch.tensor([list(origin)], dtype=torch.float32),
        )

    def as_batch(self) -> dict[str, Tensor]:
        """The four tensors under their dataset batch keys."""
        return dict(
            zip(_MAP_KEYS, (self.map, self.size, self.resolution, self.origin), strict=True)
        )

    def expand(self, m: int) -> MapBatch:
        """A one-map batch as a batch of ``m`` views of that map (no copy)."""
        if self.batch_size != 1:
            raise ShapeError(f"expand: expected a one-map batch, got {self.batch_size} maps")
        return MapBatch(
            self.map.expand(m, -1, -1, -1),
            self.size.expand(m, -1),
            self.resolution.expand(m),
            self.origin.expand(m, -1),
        )

    def to(self, device: torch.device | str) -> MapBatch:
        """The same maps on ``device``."""
        return MapBatch(
            *(t.to(device) for t in (self.map, self.size, self.resolution, self.origin))
        )

    def wall_grids(self) -> list[np.ndarray]:
        """Each map's walls channel as a bool grid (H_b, W_b), cropped to its own size."""
        walls = self.map[:, 0].detach().cpu().numpy() > 0.5
        sizes = self.size.detach().cpu().numpy()
        return [walls[b, : int(h), : int(w)] for b, (h, w) in enumerate(sizes)]

    @property
    def batch_size(self) -> int:
        """B."""
        return self.map.shape[0]

    @property
    def channels(self) -> int:
        """C."""
        return self.map.shape[1]


class InteriorSampler:
    """Uniform poses over the free interior of each map of a batch: pixels that are not
    walls and are enclosed by walls (not connected to the map's border), with a uniform
    position inside the pixel and a uniform heading. ``sampler(B, n, generator)``."""

    def __init__(self, maps: MapBatch) -> None:
        cells = []
        for grid in maps.wall_grids():
            labels, _ = ndimage.label(~grid)
            border = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
            inside = (labels > 0) & ~np.isin(labels, border)
            if not inside.any():  # no enclosed space: anywhere off the walls
                inside = labels > 0
            v, u = np.nonzero(inside)
            cells.append(np.stack([u, v], 1))
        n = max(len(c) for c in cells)
        self.count = torch.tensor([len(c) for c in cells])
        padded = np.zeros((maps.batch_size, n, 2), np.float32)
        for b, c in enumerate(cells):
            padded[b, : len(c)] = c
        self.cells = torch.from_numpy(padded)
        self.resolution = maps.resolution.detach().cpu().float()
        self.origin = maps.origin.detach().cpu().float()

    def __call__(self, batch: int, n: int, generator: torch.Generator | None = None) -> Tensor:
        """(B, n, 3) poses; every draw from ``generator`` (on the CPU)."""
        g = generator if generator is not None and generator.device.type == "cpu" else None
        pick = (torch.rand(batch, n, generator=g) * self.count[:, None]).long()
        pick = torch.minimum(pick, (self.count - 1)[:, None])
        cell = torch.gather(self.cells, 1, pick[..., None].expand(batch, n, 2))
        xy = (cell + torch.rand(batch, n, 2, generator=g)) * self.resolution[:, None, None]
        xy = xy + self.origin[:, None, :]
        theta = (torch.rand(batch, n, 1, generator=g) * 2 - 1) * math.pi
        return torch.cat([xy, theta], -1)
