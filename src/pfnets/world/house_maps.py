"""Rasterize a floor plan into 2-D maps, and the robot's free space on a grid.

Convention: a grid has a resolution ``res`` (metres per pixel) and an origin
``(ox, oy)``, the world position of its lower-left corner. Pixel (row v,
column u) covers x in ``ox + [u, u + 1) * res`` and y in ``oy + [v, v + 1) * res``;
row 0 is the bottom row, so plots use ``origin='lower'``. A rectangle of the
plan claims exactly the pixels whose centres lie in it, half-open ``[x0, x1)``
so that rectangles sharing an edge never claim the same pixel: a 10 cm wall is
5 pixels thick at 2 cm per pixel wherever it lies. Every grid spans the plan's
``bounds`` grown by ``margin``, its origin snapped down to a multiple of ``res``.

Channels of a :class:`HouseMap` (``channels``): ``walls`` (1), ``doors`` (1) and
``rooms`` (8, one per :data:`~pfnets.world.plan.ROOM_CATEGORIES`, multi-hot:
door pixels carry both rooms' categories). The walls-only map the paper uses
with LIDAR-W is the ``walls`` channel: the map never shows furniture.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from pfnets.errors import ConfigError, ShapeError
from pfnets.sampling import uniform_free_points, uniform_free_poses
from pfnets.world.plan import ROOM_CATEGORIES, FloorPlan, Rect

__all__ = [
    "ROBOT_RADIUS",
    "MapConfig",
    "HouseMap",
    "rasterize",
    "obstacle_grid",
    "rect_grid",
    "ClearanceGrid",
    "FreeSpace",
    "room_at",
    "largest_component",
    "MAP_CHANNELS",
    "map_channel_count",
    "room_type_planes",
]

#: The map channel names, in the order of the stacked map, and how many channels each
#: gives (``rooms``: one per :data:`~pfnets.world.plan.ROOM_CATEGORIES`, bit i of the
#: ``room_types`` image). The one definition: datasets and models count from it.
MAP_CHANNELS: dict[str, int] = {"walls": 1, "doors": 1, "rooms": len(ROOM_CATEGORIES)}


def map_channel_count(names: Sequence[str]) -> int:
    """Channels of the stacked map of ``names``: walls 1, doors 1, rooms 8 (e.g. all: 10)."""
    bad = [n for n in names if n not in MAP_CHANNELS]
    if bad or not names:
        raise ConfigError(
            f"map channels: expected a non-empty subset of {list(MAP_CHANNELS)}, got {list(names)}"
        )
    return sum(MAP_CHANNELS[n] for n in names)


def room_type_planes(room_types: np.ndarray) -> np.ndarray:
    """The ``rooms`` channels of a ``room_types`` bitmask image (H, W): (8, H, W) uint8 0/1.

    Plane i is bit i, i.e. category ``ROOM_CATEGORIES[i]``.
    """
    bits = np.arange(MAP_CHANNELS["rooms"], dtype=np.uint8)
    return (np.asarray(room_types, np.uint8)[None] >> bits[:, None, None]) & 1


#: The simulated robot's radius, metres: the free space its trajectories keep to, the
#: furniture's connectivity check and the room tasks' initial beliefs all use it.
ROBOT_RADIUS = 0.2


@dataclass(frozen=True)
class MapConfig:
    """Map resolution (metres per pixel) and the empty margin around the house (metres)."""

    resolution: float = 0.02
    margin: float = 0.2

    def __post_init__(self) -> None:
        if self.resolution <= 0:
            raise ConfigError(f"MapConfig.resolution must be > 0, got {self.resolution}")
        if self.margin < 0:
            raise ConfigError(f"MapConfig.margin must be >= 0, got {self.margin}")


# -- grid geometry shared by every raster --------------------------------------------------
def _grid_frame(
    plan: FloorPlan, resolution: float, margin: float
) -> tuple[tuple[float, float], tuple[int, int]]:
    """Origin (x, y) metres and shape (H, W) of the grid over the bounds grown by ``margin``."""
    if resolution <= 0:
        raise ConfigError(f"resolution must be > 0, got {resolution}")
    b = plan.bounds
    # Snapping the origin to the resolution keeps pixel edges at "round" coordinates.
    ox = math.floor(round((b.x0 - margin) / resolution, 6)) * resolution
    oy = math.floor(round((b.y0 - margin) / resolution, 6)) * resolution
    w = math.ceil(round((b.x1 + margin - ox) / resolution, 6))
    h = math.ceil(round((b.y1 + margin - oy) / resolution, 6))
    return (round(ox, 9), round(oy, 9)), (h, w)


def _span(lo: float, hi: float, origin: float, resolution: float, n: int) -> slice:
    """Indices of the pixels whose centres ``origin + (i + 0.5) * res`` lie in [lo, hi)."""

    def first(t: float) -> int:
        # Rounding to 1e-6 pixel makes a centre that falls on an edge up to float noise
        # count as on it, so that the same edge gives the same index from both sides.
        return math.ceil(round((t - origin) / resolution - 0.5, 6))

    a, b = first(lo), first(hi)
    return slice(min(max(a, 0), n), min(max(b, 0), n))


def _rect_slices(
    r: Rect, origin: tuple[float, float], resolution: float, shape: tuple[int, int]
) -> tuple[slice, slice]:
    """(rows, columns) of the pixels whose centres lie in ``r``."""
    return (
        _span(r.y0, r.y1, origin[1], resolution, shape[0]),
        _span(r.x0, r.x1, origin[0], resolution, shape[1]),
    )


def _paint(
    grid: np.ndarray,
    rects: Sequence[Rect],
    value: int | bool,
    origin: tuple[float, float],
    resolution: float,
) -> None:
    """Set the pixels of ``grid`` whose centres lie in any of ``rects`` to ``value``."""
    for r in rects:
        grid[_rect_slices(r, origin, resolution, grid.shape)] = value


def _room_id_grid(
    plan: FloorPlan, origin: tuple[float, float], resolution: float, shape: tuple[int, int]
) -> np.ndarray:
    """(H, W) int16 room id of each pixel centre, -1 outside every room."""
    ids = np.full(shape, -1, np.int16)
    for room in plan.rooms:
        ids[_rect_slices(room.rect, origin, resolution, shape)] = room.id
    return ids


def _world_to_pixel(xy: np.ndarray, origin: tuple[float, float], resolution: float) -> np.ndarray:
    return (np.asarray(xy, np.float64) - np.asarray(origin)) / resolution


def _lookup(
    grid: np.ndarray,
    xy: np.ndarray,
    origin: tuple[float, float],
    resolution: float,
    outside: int | bool,
) -> np.ndarray:
    """``grid`` at the pixels holding points ``xy`` (..., 2) metres; ``outside`` off the grid."""
    uv = np.floor(_world_to_pixel(xy, origin, resolution)).astype(np.int64)
    u, v = uv[..., 0], uv[..., 1]
    h, w = grid.shape
    valid = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    out = np.full(u.shape, outside, grid.dtype)
    out[valid] = grid[v[valid], u[valid]]
    return out


# -- the map --------------------------------------------------------------------------------
@dataclass
class HouseMap:
    """A rasterized house (see the module docstring for the pixel convention).

    Attributes:
        walls: (H, W) uint8, 1 where a wall stands.
        doors: (H, W) uint8, 1 in door openings.
        room_types: (H, W) uint8 bitmask, bit i set <=> category ``ROOM_CATEGORIES[i]``;
            a door pixel has both of its rooms' bits.
        room_ids: (H, W) int16, the room's id, -1 outside every room (walls, doors, outside).
        resolution: metres per pixel.
        origin: (x, y) metres of the map's lower-left corner.
    """

    walls: np.ndarray
    doors: np.ndarray
    room_types: np.ndarray
    room_ids: np.ndarray
    resolution: float
    origin: tuple[float, float]

    def __post_init__(self) -> None:
        for name, dtype in (("walls", np.uint8), ("doors", np.uint8), ("room_types", np.uint8),
                            ("room_ids", np.int16)):  # fmt: skip
            a = getattr(self, name)
            if a.shape != self.walls.shape or a.ndim != 2 or a.dtype != dtype:
                raise ShapeError(
                    f"HouseMap.{name}: expected (H, W) {np.dtype(dtype)} with (H, W)="
                    f"{self.walls.shape}, got {a.shape} {a.dtype}"
                )

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) pixels."""
        return self.walls.shape

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x0, x1, y0, y1) metres, for ``imshow(..., origin='lower', extent=m.extent)``."""
        h, w = self.shape
        ox, oy = self.origin
        return (ox, ox + w * self.resolution, oy, oy + h * self.resolution)

    def channels(self, names: Sequence[str] = ("walls", "doors", "rooms")) -> np.ndarray:
        """The named map channels stacked as (C, H, W) float32 in {0, 1}.

        ``names`` from :data:`MAP_CHANNELS`, in the order given; ``"rooms"`` expands
        to the 8 category channels in :data:`ROOM_CATEGORIES` order.
        """
        if isinstance(names, str):
            names = (names,)
        planes = []
        for name in names:
            if name == "walls":
                planes.append(self.walls[None])
            elif name == "doors":
                planes.append(self.doors[None])
            elif name == "rooms":
                planes.append(room_type_planes(self.room_types))
            else:
                raise ConfigError(f"unknown map channel {name!r}; valid: {tuple(MAP_CHANNELS)}")
        if not planes:
            raise ConfigError(f"no map channels requested; valid: {tuple(MAP_CHANNELS)}")
        return np.concatenate(planes).astype(np.float32)

    def world_to_pixel(self, xy: np.ndarray) -> np.ndarray:
        """Continuous pixel coordinates (u, v) of world points ``xy`` (..., 2) metres.

        The point lies in pixel (row floor(v), column floor(u)); pixel centres are at
        half-integers. Inverse of :meth:`pixel_to_world`.
        """
        return _world_to_pixel(xy, self.origin, self.resolution)

    def pixel_to_world(self, uv: np.ndarray) -> np.ndarray:
        """World points (x, y) metres of continuous pixel coordinates ``uv`` (..., 2)."""
        return np.asarray(uv, np.float64) * self.resolution + np.asarray(self.origin)


def rasterize(plan: FloorPlan, config: MapConfig = MapConfig()) -> HouseMap:
    """The map of ``plan``: walls (the house's and its structure), doors, room categories
    and ids; fixtures and furniture are left out (:meth:`FloorPlan.as_mapped`)."""
    res = config.resolution
    origin, shape = _grid_frame(plan, res, config.margin)
    walls = np.zeros(shape, np.uint8)
    _paint(walls, [w.rect for w in plan.map_walls()], 1, origin, res)
    doors = np.zeros(shape, np.uint8)
    _paint(doors, [d.rect for d in plan.doors], 1, origin, res)
    room_ids = _room_id_grid(plan, origin, res, shape)
    bit = {r.id: np.uint8(1 << ROOM_CATEGORIES.index(r.category)) for r in plan.rooms}
    room_types = np.zeros(shape, np.uint8)
    for room in plan.rooms:
        room_types[_rect_slices(room.rect, origin, res, shape)] = bit[room.id]
    for d in plan.doors:  # a door belongs to both rooms it joins
        room_types[_rect_slices(d.rect, origin, res, shape)] |= bit[d.rooms[0]] | bit[d.rooms[1]]
    return HouseMap(walls, doors, room_types, room_ids, res, origin)


def obstacle_grid(
    plan: FloorPlan,
    resolution: float = MapConfig.resolution,
    include_furniture: bool = True,
    margin: float = MapConfig.margin,
) -> tuple[np.ndarray, tuple[float, float]]:
    """(H, W) bool grid, True where a wall or (optionally) a fixture or furniture footprint
    stands (without them: the map's walls).

    Same frame as :func:`rasterize` with the same resolution and margin; returns the
    grid and its origin (x, y) metres.
    """
    rects = [w.rect for w in (plan.walls if include_furniture else plan.map_walls())]
    if include_furniture:
        rects += [f.footprint for f in plan.furniture]
    return rect_grid(plan, rects, resolution, margin)


def rect_grid(
    plan: FloorPlan,
    rects: Sequence[Rect],
    resolution: float = MapConfig.resolution,
    margin: float = MapConfig.margin,
) -> tuple[np.ndarray, tuple[float, float]]:
    """(H, W) bool grid, True at the pixels whose centres lie in any of ``rects``.

    Same frame as :func:`rasterize` with the same resolution and margin; returns the
    grid and its origin (x, y) metres.
    """
    origin, shape = _grid_frame(plan, resolution, margin)
    grid = np.zeros(shape, bool)
    _paint(grid, rects, True, origin, resolution)
    return grid, origin


def room_at(plan_or_map: FloorPlan | HouseMap, xy: np.ndarray, nearest: bool = False) -> np.ndarray:
    """Room id at each point ``xy`` (..., 2) metres: (...) int64, -1 outside every room.

    The one answer to "which room holds this point". With ``nearest`` (plans only) a
    point outside every room (in a door, a wall) gets the room whose floor rectangle
    is nearest instead of -1 (the first such room of the plan on a tie). A map
    answers from its room-id raster (pixel convention of this module), a plan from
    its rectangles (half-open ``[x0, x1)``).
    """
    xy = np.asarray(xy, np.float64)
    if isinstance(plan_or_map, HouseMap):
        if nearest:
            raise ConfigError("room_at(nearest=True) needs a FloorPlan, got a HouseMap")
        m = plan_or_map
        return _lookup(m.room_ids, xy, m.origin, m.resolution, -1).astype(np.int64)
    out = np.full(xy.shape[:-1], -1, np.int64)
    x, y = xy[..., 0], xy[..., 1]
    for room in plan_or_map.rooms:
        r = room.rect
        out[(x >= r.x0) & (x < r.x1) & (y >= r.y0) & (y < r.y1)] = room.id
    if nearest and (out < 0).any():
        rooms = plan_or_map.rooms
        lo = np.array([[r.rect.x0, r.rect.y0] for r in rooms])
        hi = np.array([[r.rect.x1, r.rect.y1] for r in rooms])
        outside = out < 0
        p = xy[outside][:, None, :]  # (N, 1, 2) against (R, 2)
        gap = np.maximum(np.maximum(lo - p, 0.0), p - hi)
        distance = np.hypot(gap[..., 0], gap[..., 1])  # (N, R); argmin: first on ties
        ids = np.array([r.id for r in rooms], np.int64)
        out[outside] = ids[distance.argmin(axis=1)]
    return out


# -- free space -----------------------------------------------------------------------------
class ClearanceGrid:
    """Grid cells where a disc of radius ``radius`` fits, whatever point of the cell it is at.

    A cell is blocked when its centre is outside the floor (rooms and doors) or
    nearer than ``radius + res * sqrt(2) / 2`` to an obstacle rectangle, so that
    every point of a free cell has the full clearance: a conservative grid.
    Obstacles are added one at a time (:meth:`block`), each touching only the
    cells near it, which is what lets :mod:`~pfnets.world.furniture` test each
    new piece cheaply.

    Attributes:
        origin: (x, y) metres; resolution: metres per cell; blocked: (H, W) bool.
    """

    def __init__(self, plan: FloorPlan, radius: float, resolution: float, margin: float) -> None:
        if radius < 0:
            raise ConfigError(f"robot radius must be >= 0, got {radius}")
        self.origin, shape = _grid_frame(plan, resolution, margin)
        self.resolution = resolution
        self.radius = radius
        self._reach = radius + resolution * math.sqrt(0.5)
        self._cx = self.origin[0] + (np.arange(shape[1]) + 0.5) * resolution
        self._cy = self.origin[1] + (np.arange(shape[0]) + 0.5) * resolution
        floor = np.zeros(shape, bool)
        _paint(floor, [r.rect for r in plan.rooms] + [d.rect for d in plan.doors], True,
               self.origin, resolution)  # fmt: skip
        self.blocked = ~floor
        for w in plan.walls:
            self.block(w.rect)

    def cells(self, r: Rect) -> tuple[slice, slice]:
        """(rows, columns) of the cells whose centres lie in ``r``."""
        return _rect_slices(r, self.origin, self.resolution, self.blocked.shape)

    def footprint(self, r: Rect) -> tuple[tuple[slice, slice], np.ndarray]:
        """The cells that obstacle ``r`` blocks: a window (rows, columns) and its bool mask."""
        g = self._reach
        rows = _span(r.y0 - g, r.y1 + g, self.origin[1], self.resolution, self.blocked.shape[0])
        cols = _span(r.x0 - g, r.x1 + g, self.origin[0], self.resolution, self.blocked.shape[1])
        dx = np.maximum(np.maximum(r.x0 - self._cx[cols], self._cx[cols] - r.x1), 0.0)
        dy = np.maximum(np.maximum(r.y0 - self._cy[rows], self._cy[rows] - r.y1), 0.0)
        return (rows, cols), dy[:, None] ** 2 + dx[None, :] ** 2 < g * g

    def block(self, r: Rect) -> None:
        """Add obstacle ``r`` for good."""
        window, mask = self.footprint(r)
        self.blocked[window] |= mask

    def free_with(self, rects: Sequence[Rect] = ()) -> np.ndarray:
        """(H, W) bool free cells if ``rects`` were added too (the grid is left unchanged)."""
        blocked = self.blocked.copy()
        for r in rects:
            window, mask = self.footprint(r)
            blocked[window] |= mask
        return ~blocked


class FreeSpace:
    """Where the centre of a robot of radius ``robot_radius`` may be, on a grid.

    ``grid[v, u]`` is True when every point of cell (v, u) is at least
    ``robot_radius`` from every wall and furniture footprint and inside the house
    (conservative: see :class:`ClearanceGrid`). Pixel convention as in the
    module docstring.

    Attributes:
        grid: (H, W) bool free cells.
        room_ids: (H, W) int16 room id of each cell's centre, -1 outside rooms (doors too).
        origin: (x, y) metres of the lower-left corner; resolution: metres per cell.
        robot_radius: metres.
    """

    def __init__(
        self,
        grid: np.ndarray,
        room_ids: np.ndarray,
        origin: tuple[float, float],
        resolution: float,
        robot_radius: float,
    ) -> None:
        if grid.shape != room_ids.shape or grid.ndim != 2:
            raise ShapeError(
                f"FreeSpace: expected grid and room_ids (H, W) alike, got {grid.shape} and "
                f"{room_ids.shape}"
            )
        self.grid = grid.astype(bool)
        self.room_ids = room_ids.astype(np.int16)
        self.origin = (float(origin[0]), float(origin[1]))
        self.resolution = float(resolution)
        self.robot_radius = float(robot_radius)

    @classmethod
    def from_plan(
        cls,
        plan: FloorPlan,
        robot_radius: float = ROBOT_RADIUS,
        resolution: float = 0.05,
        include_furniture: bool = True,
        connected: bool = True,
        margin: float = MapConfig.margin,
    ) -> FreeSpace:
        """The free space of ``plan`` for a robot of ``robot_radius`` metres.

        Args:
            include_furniture: False for the house as the map shows it (fixtures,
                furniture and details left out: the house LIDAR-W sees).
            connected: keep only the largest 4-connected component, so that every
                free cell is reachable from every other (drops unreachable pockets).
        """
        if not include_furniture:
            plan = plan.as_mapped()
        clear = ClearanceGrid(plan, robot_radius, resolution, margin)
        if include_furniture:
            for f in plan.furniture:
                clear.block(f.footprint)
        free = ~clear.blocked
        if connected:
            free = largest_component(free)
        ids = _room_id_grid(plan, clear.origin, resolution, free.shape)
        return cls(free, ids, clear.origin, resolution, robot_radius)

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) cells."""
        return self.grid.shape

    def is_free(self, xy: np.ndarray) -> np.ndarray:
        """(...) bool: whether the robot's centre may be at each point ``xy`` (..., 2) metres.

        Points off the grid are not free.
        """
        return _lookup(self.grid, xy, self.origin, self.resolution, False)

    def sample(
        self,
        rng: np.random.Generator,
        n: int,
        room_id: int | Sequence[int] | None = None,
    ) -> np.ndarray:
        """(n, 2) points drawn uniformly over the free space (of the given rooms), metres.

        Args:
            rng: the only source of randomness.
            n: number of points (>= 0).
            room_id: None for the whole free space (door openings included), else one
                room id or a sequence of them.
        """
        # Uniform within the cell (pixel convention as here): every point of a free cell is free.
        return uniform_free_points(self._mask(room_id), n, rng, self.resolution, self.origin)

    def sample_poses(
        self,
        rng: np.random.Generator,
        n: int,
        room_id: int | Sequence[int] | None = None,
    ) -> np.ndarray:
        """(n, 3) poses (x m, y m, theta rad): :meth:`sample`'s points, then headings
        uniform in [-pi, pi) (:func:`pfnets.sampling.uniform_free_poses`)."""
        return uniform_free_poses(self._mask(room_id), n, rng, self.resolution, self.origin)

    def _mask(self, room_id: int | Sequence[int] | None) -> np.ndarray:
        mask = self.grid
        if room_id is not None:
            ids = [room_id] if isinstance(room_id, int | np.integer) else list(room_id)
            mask = mask & np.isin(self.room_ids, ids)
        if not mask.any():
            raise ConfigError(f"room_id: no free space in room(s) {room_id}")
        return mask


def largest_component(free: np.ndarray) -> np.ndarray:
    """The largest 4-connected component of the bool grid ``free`` (all False if none)."""
    labels, n = ndimage.label(free)
    if n <= 1:
        return free.copy()
    sizes = np.bincount(labels.ravel(), minlength=n + 1)
    sizes[0] = 0
    return labels == int(np.argmax(sizes))
