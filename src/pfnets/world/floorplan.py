"""Procedural residential floor plans: outline, rooms, walls, doors, room categories.

The generator works in integer centimetres, so that every wall face, room edge and
door jamb lines up exactly; the returned :class:`~pfnets.world.plan.FloorPlan` is
in metres. For one seed it runs these steps, each drawing from one
``numpy.random.Generator(PCG64(seed))``:

1. **Outline.** A building area A ~ N(mean, std) truncated to a range; a main
   block (rectangle, long side along x) and, for L and T shapes, a wing on its
   long side (flush with a corner for L, inset for T).
2. **Cells.** The outline is tiled by rectangles, one per room (centre-line
   extents, walls included). Bigger houses get a hallway strip along the main
   block with rooms on both sides, each cut perpendicular to the hallway so that
   every one of them opens onto it (a deeper split would leave back rooms cut off
   from it); an optional end block holds the living area. Everything else is
   split recursively, cutting the longer side at 35-65 %, while a cell is larger
   than the target room area or longer than ``max_room_aspect`` times its width.
   Small service cells (bathrooms, storage) are then cut off the ends of large
   cells.
3. **Symmetry.** The canonical layout is mirrored / transposed by one of the 8
   symmetries of the square, so wings and hallways face every direction.
4. **Rooms.** Each cell shrunk by the exterior wall thickness on sides that lie
   on the outline and by half the interior thickness elsewhere (a wing's edges
   are aligned with the main block's cells, so no side is partly both).
   Categories from size, shape and adjacency: carved strips are hallways,
   service cells bathrooms or storage, the largest room the living room, a
   neighbour of it the kitchen, then dining room, office and bedrooms. A room
   that could only be entered through a private room (a bedroom behind a
   bedroom) gets a hallway carved along the side of that room, where it fits.
5. **Doors.** Kruskal's minimum spanning tree over the rooms' usable adjacencies
   (shared wall long enough for a 0.7-1.0 m door) with costs that prefer
   plausible connections (hallway to anything, living room to kitchen, bathrooms
   and storage as leaves), so every room is reachable; plus a few extra doors
   between public rooms.
6. **Walls.** Everything inside the outline that is neither room nor door, cut
   into boxes on the grid of all edges, each box owned by the room whose cell
   holds it (so each room can have its own wall colour and texture).
7. **Fit-out.** What floor plans draw inside rooms (notches, closets, chimney
   breasts, columns, partial walls, counters, bathtubs, showers) is added as
   walls of their own kind (:mod:`~pfnets.world.fitout`), from their own stream.

No room cell stays larger than ``max_room_area`` (120 m^2): real homes have large
living areas, but no 150 m^2 empty hall.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from pfnets.errors import ConfigError
from pfnets.world.details import DetailConfig, decorate
from pfnets.world.fitout import FitOutConfig, fit_out
from pfnets.world.furniture import FurnitureConfig, furnish
from pfnets.world.plan import Door, FloorPlan, Rect, Room, Surface, Wall

__all__ = ["FloorPlanConfig", "generate_floorplan", "generate_house"]

#: A rectangle (x0, y0, x1, y1) in integer centimetres.
_IRect = tuple[int, int, int, int]

_CM = 100  # centimetres per metre

# Category names, spelled once.
_LIVING, _KITCHEN, _BEDROOM, _BATHROOM = "living_room", "kitchen", "bedroom", "bathroom"
_DINING, _OFFICE, _HALLWAY, _STORAGE = "dining_room", "office", "hallway", "storage"
_SERVICE = (_BATHROOM, _STORAGE)
_PUBLIC = (_LIVING, _KITCHEN, _DINING, _HALLWAY)


@dataclass(frozen=True)
class FloorPlanConfig:
    """Every knob of :func:`generate_floorplan`. Lengths in metres, areas in m^2.

    The defaults reproduce the paper's House3D statistics (mean building area
    about 206 m^2, mean room area about 37 m^2): over seeds 0-999 they give
    203 m^2 and 35.9 m^2 over all rooms (37.5 m^2 as a mean of per-house means),
    5.3 rooms per house.
    """

    #: Building (outline) area ~ N(mean, std) truncated to the range.
    building_area_mean: float = 206.0
    building_area_std: float = 50.0
    building_area_range: tuple[float, float] = (110.0, 310.0)
    #: Probabilities of a rectangular, L-shaped and T-shaped outline.
    outline_probabilities: tuple[float, float, float] = (0.45, 0.35, 0.20)
    #: Long side / short side of the main block.
    main_aspect_range: tuple[float, float] = (1.05, 1.7)
    #: Share of the building area in the wing of an L or T outline.
    wing_fraction_range: tuple[float, float] = (0.2, 0.4)
    #: Width of the wing as a share of the main block's long side, before alignment.
    wing_width_range: tuple[float, float] = (0.35, 0.6)
    #: Smallest side of the wing, metres.
    min_wing_side: float = 3.2
    #: Snapping grid of the outline and of every cut, metres.
    grid: float = 0.1
    #: Wall thickness ranges (drawn in 2 cm steps): exterior walls are the thicker ones.
    exterior_wall_thickness: tuple[float, float] = (0.16, 0.20)
    interior_wall_thickness: tuple[float, float] = (0.10, 0.14)
    wall_height_range: tuple[float, float] = (2.4, 3.0)
    #: Clear door opening, metres, and the least wall left between a jamb and a room corner.
    door_width_range: tuple[float, float] = (0.7, 1.0)
    door_margin: float = 0.1
    #: Probability that a door sits next to a room corner (else anywhere along the wall).
    door_near_corner_probability: float = 0.6
    #: Probability of an extra door for each further adjacency between two public rooms.
    extra_door_probability: float = 0.35
    max_extra_doors: int = 2
    #: Room cells (wall centre-lines): least side, most long/short ratio, target area.
    min_room_side: float = 2.6
    #: Least number of ordinary rooms (not hallway, bathroom or storage): living room,
    #: kitchen and a bedroom.
    min_rooms: int = 3
    max_room_aspect: float = 2.0
    target_room_area: float = 160.0
    #: No room cell (wall centre-lines) stays larger than this, m^2: real homes have no
    #: 150 m^2 hall, and a 10 m sensor cannot localize in one. gen5's 120 (gen4: 90)
    #: brings the mean room to ~36 m^2, House3D's 37, now that large rooms are furnished.
    max_room_area: float = 120.0
    #: A cell stops splitting below target * U(low, high).
    split_threshold_range: tuple[float, float] = (0.7, 1.3)
    #: A cut falls at this fraction of the side being cut.
    cut_fraction_range: tuple[float, float] = (0.35, 0.65)
    #: Probability of cutting the short side instead of the long one when both may be cut.
    cross_cut_probability: float = 0.15
    #: Hallways: houses at least this large get one with the probability, of this width.
    hallway_min_building_area: float = 220.0
    hallway_probability: float = 0.5
    hallway_width_range: tuple[float, float] = (1.2, 1.6)
    #: A hallway carved to reach a cut-off room is at least this many times as long as wide.
    hallway_min_aspect: float = 3.0
    #: Least depth of the rooms on either side of a hallway, metres, and their most
    #: length / depth ratio (they are cut only across the hallway).
    hallway_band_min_depth: float = 3.0
    hallway_room_max_aspect: float = 2.5
    #: Probability that the hallway stops at an end block (living area) instead of
    #: running the full length of the main block; the end block's share of the length.
    end_block_probability: float = 0.7
    end_block_fraction_range: tuple[float, float] = (0.25, 0.45)
    #: Service cells (bathrooms, storage): depth of the strip cut off a large cell, least
    #: side, most length / depth, one bathroom per this much building area (at least one),
    #: and the probability of a storage room.
    service_depth_range: tuple[float, float] = (2.0, 3.2)
    min_service_side: float = 1.8
    max_service_aspect: float = 2.6
    building_area_per_bathroom: float = 180.0
    storage_probability: float = 0.15
    #: Probabilities of a dining room (if 3 or more ordinary rooms are left once the
    #: living room and kitchen are chosen) and of an office (if 2 or more are left then).
    dining_room_probability: float = 0.6
    office_probability: float = 0.5
    #: Probability that a room is painted in the house's base wall colour (else an accent).
    base_wall_color_probability: float = 0.5

    def __post_init__(self) -> None:
        pairs = (
            "building_area_range", "main_aspect_range", "wing_fraction_range", "wing_width_range",
            "exterior_wall_thickness", "interior_wall_thickness", "wall_height_range",
            "door_width_range", "split_threshold_range", "cut_fraction_range",
            "hallway_width_range", "end_block_fraction_range", "service_depth_range",
        )  # fmt: skip
        for name in pairs:
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                raise ConfigError(f"FloorPlanConfig.{name} needs 0 < low <= high, got {(lo, hi)}")
        if abs(sum(self.outline_probabilities) - 1.0) > 1e-6 or min(self.outline_probabilities) < 0:
            raise ConfigError(
                "FloorPlanConfig.outline_probabilities must be 3 probabilities summing to 1, "
                f"got {self.outline_probabilities}"
            )
        if self.interior_wall_thickness[1] > self.exterior_wall_thickness[0]:
            raise ConfigError(
                "FloorPlanConfig: interior walls must not be thicker than exterior walls, got "
                f"{self.interior_wall_thickness} and {self.exterior_wall_thickness}"
            )
        # The narrowest room (a hallway or service room) must still fit the narrowest door.
        narrowest = min(self.hallway_width_range[0], self.min_service_side)
        needed = self.door_width_range[0] + 2 * self.door_margin + self.interior_wall_thickness[1]
        if narrowest < needed:
            raise ConfigError(
                f"FloorPlanConfig: hallways and service rooms must be >= {needed:.2f} m wide "
                f"to fit a door, got {narrowest}"
            )
        if self.min_service_side > self.min_room_side:
            raise ConfigError(
                f"FloorPlanConfig.min_service_side ({self.min_service_side}) must not exceed "
                f"min_room_side ({self.min_room_side})"
            )


# -- small integer-geometry helpers ---------------------------------------------------------
def _cm(metres: float) -> int:
    return int(round(metres * _CM))


def _snap(value_cm: float, step_cm: int) -> int:
    return int(round(value_cm / step_cm)) * step_cm


def _draw_cm(rng: np.random.Generator, bounds_m: tuple[float, float], step_cm: int) -> int:
    """A length drawn uniformly from ``bounds_m`` (metres), snapped inside it to ``step_cm``."""
    lo, hi = math.ceil(_cm(bounds_m[0]) / step_cm), math.floor(_cm(bounds_m[1]) / step_cm)
    return int(rng.integers(lo, max(lo, hi) + 1)) * step_cm


def _to_rect(r: _IRect) -> Rect:
    return Rect(r[0] / _CM, r[1] / _CM, r[2] / _CM, r[3] / _CM)


def _size(r: _IRect) -> tuple[int, int]:
    return r[2] - r[0], r[3] - r[1]


def _inside(x: float, y: float, rects: list[_IRect]) -> bool:
    return any(r[0] < x < r[2] and r[1] < y < r[3] for r in rects)


@dataclass
class _Cell:
    """A room's extent on the wall centre-lines; ``kind`` is 'room', 'hallway' or 'service'."""

    rect: _IRect
    kind: str = "room"


# -- 1. outline -----------------------------------------------------------------------------
def _building_area(rng: np.random.Generator, cfg: FloorPlanConfig) -> float:
    lo, hi = cfg.building_area_range
    for _ in range(1000):  # rejection sampling of the truncated normal
        a = rng.normal(cfg.building_area_mean, cfg.building_area_std)
        if lo <= a <= hi:
            return float(a)
    return float(np.clip(cfg.building_area_mean, lo, hi))


def _outline(rng: np.random.Generator, cfg: FloorPlanConfig) -> tuple[list[_IRect], str]:
    """The outline in canonical orientation (main block at the origin, wing on top) and shape."""
    g = _cm(cfg.grid)
    area = _building_area(rng, cfg) * _CM**2
    shape = ("rectangle", "L", "T")[int(rng.choice(3, p=np.asarray(cfg.outline_probabilities)))]
    wing_share = rng.uniform(*cfg.wing_fraction_range) if shape != "rectangle" else 0.0
    aspect = rng.uniform(*cfg.main_aspect_range)
    main_area = area * (1.0 - wing_share)
    w = _snap(math.sqrt(main_area * aspect), g)
    h = _snap(main_area / w, g)
    rects = [(0, 0, w, h)]
    if shape != "rectangle":
        min_side = _cm(cfg.min_wing_side)
        ww = int(np.clip(_snap(w * rng.uniform(*cfg.wing_width_range), g), min_side, w - min_side))
        wd = int(np.clip(_snap(area * wing_share / ww, g), min_side, h))
        if shape == "L":
            x0 = 0
        else:  # inset by at least a wing side from both ends of the long side
            lo, hi = min_side // g, (w - ww - min_side) // g
            x0 = int(rng.integers(lo, max(lo, hi) + 1)) * g if hi >= lo else (w - ww) // 2
        rects.append((x0, h, x0 + ww, h + wd))
    return rects, shape


# -- 2. cells -------------------------------------------------------------------------------
def _cut(r: _IRect, along_x: bool, pos: int) -> tuple[_IRect, _IRect]:
    """Cut ``r`` by a line perpendicular to x (``along_x``) or to y at offset ``pos`` cm."""
    x0, y0, x1, y1 = r
    if along_x:
        return (x0, y0, x0 + pos, y1), (x0 + pos, y0, x1, y1)
    return (x0, y0, x1, y0 + pos), (x0, y0 + pos, x1, y1)


def _split(
    rng: np.random.Generator, r: _IRect, cfg: FloorPlanConfig, out: list[_Cell],
    only_along_x: bool = False,
) -> None:  # fmt: skip
    """Recursively split ``r`` into room cells appended to ``out``."""
    g, smin = _cm(cfg.grid), _cm(cfg.min_room_side)
    w, h = _size(r)
    long_side, short_side = max(w, h), min(w, h)
    too_long = long_side > cfg.max_room_aspect * short_side
    too_big = w * h > cfg.target_room_area * _CM**2 * rng.uniform(*cfg.split_threshold_range)
    too_big = too_big or w * h > cfg.max_room_area * _CM**2
    along_x = w >= h
    if only_along_x:
        along_x, too_long = True, w > cfg.hallway_room_max_aspect * h
    length = w if along_x else h
    if not (too_long or too_big) or length < 2 * smin:
        out.append(_Cell(r))
        return
    other = h if along_x else w
    if not (only_along_x or too_long) and other >= 2 * smin:
        if rng.random() < cfg.cross_cut_probability:
            along_x, length = not along_x, other
    pos = int(np.clip(_snap(length * rng.uniform(*cfg.cut_fraction_range), g), smin, length - smin))
    for part in _cut(r, along_x, pos):
        _split(rng, part, cfg, out, only_along_x)


def _hallway_layout(
    rng: np.random.Generator, block: _IRect, cfg: FloorPlanConfig, out: list[_Cell]
) -> bool:
    """Tile the main block (long side along x) around a hallway; False if it is too shallow."""
    g = _cm(cfg.grid)
    x0, y0, x1, y1 = block
    w, h = _size(block)
    hw = _draw_cm(rng, cfg.hallway_width_range, g)
    band = _cm(cfg.hallway_band_min_depth)
    if h < 2 * band + hw:
        return False
    xs = x0
    if rng.random() < cfg.end_block_probability:
        e = _snap(w * rng.uniform(*cfg.end_block_fraction_range), g)
        if e >= _cm(cfg.min_room_side) and w - e >= 2 * _cm(cfg.min_room_side):
            _split(rng, (x0, y0, x0 + e, y1), cfg, out)
            xs = x0 + e
    yh = y0 + int(rng.integers(band // g, (h - hw - band) // g + 1)) * g
    out.append(_Cell((xs, yh, x1, yh + hw), "hallway"))
    # Cut the bands only across the hallway so that every room opens onto it.
    _split(rng, (xs, y0, x1, yh), cfg, out, only_along_x=True)
    _split(rng, (xs, yh + hw, x1, y1), cfg, out, only_along_x=True)
    return True


def _align_wing(wing: _IRect, main: _IRect, cells: list[_Cell], cfg: FloorPlanConfig) -> _IRect:
    """Put the wing's side edges on cell boundaries of the main block's top row.

    A top-row cell that straddles a wing edge is cut there if both parts stay
    proper rooms; otherwise the edge moves to the cell's nearer side (the farther
    one if the wing would get too narrow). Then no room side is partly exterior and
    partly interior, so every wall is either exterior or interior thickness. The
    wing's depth is adjusted to keep its area.
    """
    g, smin, wmin = _cm(cfg.grid), _cm(cfg.min_room_side), _cm(cfg.min_wing_side)
    x0, y0, x1, y1 = wing
    area = (x1 - x0) * (y1 - y0)
    edges = [x0, x1]
    for k, e in enumerate(edges):
        straddle = [
            i for i, c in enumerate(cells) if c.rect[3] == main[3] and c.rect[0] < e < c.rect[2]
        ]
        if not straddle:
            continue
        i = straddle[0]
        cx0, cy0, cx1, cy1 = cells[i].rect
        parts_ok = all(
            s >= smin and max(s, cy1 - cy0) <= cfg.max_room_aspect * min(s, cy1 - cy0)
            for s in (e - cx0, cx1 - e)
        )
        if parts_ok and cells[i].kind == "room":
            a, b = _cut(cells[i].rect, True, e - cx0)
            cells[i] = _Cell(a)
            cells.append(_Cell(b))
            continue
        near, far = (cx0, cx1) if e - cx0 <= cx1 - e else (cx1, cx0)
        other = edges[1 - k]
        edges[k] = near if abs(near - other) >= wmin else far
    x0, x1 = min(edges), max(edges)
    depth = int(np.clip(_snap(area / (x1 - x0), g), wmin, main[3] - main[1]))
    return (x0, y0, x1, y0 + depth)


def _touching(a: _IRect, b: _IRect, min_len: int) -> bool:
    """Whether rectangles ``a`` and ``b`` share a stretch of edge at least ``min_len`` long."""
    if a[2] == b[0] or b[2] == a[0]:
        return min(a[3], b[3]) - max(a[1], b[1]) >= min_len
    if a[3] == b[1] or b[3] == a[1]:
        return min(a[2], b[2]) - max(a[0], b[0]) >= min_len
    return False


def _ensure_rooms(cells: list[_Cell], cfg: FloorPlanConfig) -> None:
    """Halve the largest room cells (across their long side) until there are ``min_rooms``."""
    smin = _cm(cfg.min_room_side)
    while sum(c.kind == "room" for c in cells) < cfg.min_rooms:
        rooms = [
            i for i, c in enumerate(cells) if c.kind == "room" and max(_size(c.rect)) >= 2 * smin
        ]
        if not rooms:
            return
        i = max(rooms, key=lambda k: _size(cells[k].rect)[0] * _size(cells[k].rect)[1])
        w, h = _size(cells[i].rect)
        along_x = w >= h
        half = _snap((w if along_x else h) / 2, _cm(cfg.grid))
        a, b = _cut(cells[i].rect, along_x, half)
        cells[i] = _Cell(a)
        cells.append(_Cell(b))


def _carve_service(
    rng: np.random.Generator, cells: list[_Cell], cfg: FloorPlanConfig, n: int
) -> None:
    """Cut about ``n`` service cells off the ends of large room cells.

    A strip ``service_depth`` deep is cut across the end of a cell at least three
    times as long, preferring narrow cells; a strip longer than
    ``max_service_aspect`` times its depth is split into service cells of about
    equal length.
    """
    g, ssvc = _cm(cfg.grid), _cm(cfg.min_service_side)
    lo, hi = _cm(cfg.service_depth_range[0]), _cm(cfg.service_depth_range[1])
    made = 0
    while made < n:
        fits = [
            i for i, c in enumerate(cells)
            if c.kind == "room" and max(_size(c.rect)) >= 3 * lo and min(_size(c.rect)) >= ssvc
        ]  # fmt: skip
        if not fits:
            return
        # Prefer narrow cells, whose end strip is a compact room rather than a corridor.
        weight = np.array([float(min(_size(cells[i].rect))) ** -4 for i in fits])
        i = fits[int(rng.choice(len(fits), p=weight / weight.sum()))]
        w, h = _size(cells[i].rect)
        along_x = w >= h
        length, strip_len = (w, h) if along_x else (h, w)
        # Deep enough to keep the strip's aspect ratio, shallow enough to leave 2/3 of the cell.
        depth = _draw_cm(rng, cfg.service_depth_range, g)
        depth = max(depth, _snap(strip_len / cfg.max_service_aspect, g))
        depth = max(lo, min(depth, hi, _snap(length // 3, g)))
        # Cut the end whose removal leaves the rest of the cell the most neighbours, so
        # that the rest is not cut off behind its own bathroom.
        ends = []
        for at_start in (True, False):
            first, second = _cut(cells[i].rect, along_x, depth if at_start else length - depth)
            strip, rest = (first, second) if at_start else (second, first)
            kept = sum(_touching(rest, c.rect, ssvc) for j, c in enumerate(cells) if j != i)
            ends.append((kept, rng.random(), strip, rest))
        _, _, strip, rest = max(ends)
        cells[i] = _Cell(rest)
        # A long strip becomes k service rooms of about equal length (bathroom, closet...).
        k = max(1, min(math.ceil(strip_len / (depth * cfg.max_service_aspect)), strip_len // ssvc))
        made += k
        while k > 1:
            pos = _snap(strip_len / k * rng.uniform(0.85, 1.15), g)
            pos = int(np.clip(pos, ssvc, strip_len - (k - 1) * ssvc))
            piece, strip = _cut(strip, not along_x, pos)
            cells.append(_Cell(piece, "service"))
            strip_len, k = strip_len - pos, k - 1
        cells.append(_Cell(strip, "service"))


def _layout(rng: np.random.Generator, cfg: FloorPlanConfig) -> tuple[list[_IRect], list[_Cell]]:
    """Outline and cells in canonical orientation."""
    outline, _shape = _outline(rng, cfg)
    area_m2 = sum(_size(r)[0] * _size(r)[1] for r in outline) / _CM**2
    cells: list[_Cell] = []
    main, wings = outline[0], outline[1:]
    hallway = area_m2 >= cfg.hallway_min_building_area and rng.random() < cfg.hallway_probability
    if not (hallway and _hallway_layout(rng, main, cfg, cells)):
        _split(rng, main, cfg, cells)
    for k, wing in enumerate(wings):
        wing = _align_wing(wing, main, cells, cfg)
        outline[1 + k] = wing
        _split(rng, wing, cfg, cells)
    _ensure_rooms(cells, cfg)
    n_bath = max(1, round(area_m2 / cfg.building_area_per_bathroom))
    n_storage = int(rng.random() < cfg.storage_probability)
    _carve_service(rng, cells, cfg, n_bath + n_storage)
    return outline, cells


# -- 3. symmetry ----------------------------------------------------------------------------
def _symmetry(rng: np.random.Generator, outline: list[_IRect], cells: list[_Cell]) -> None:
    """Apply one of the 8 symmetries of the square in place (transpose, then mirror x and y)."""
    k = int(rng.integers(8))
    xmax = max(r[2] for r in outline)
    ymax = max(r[3] for r in outline)

    def tf(r: _IRect) -> _IRect:
        x0, y0, x1, y1 = r
        wx, wy = xmax, ymax
        if k & 4:
            x0, y0, x1, y1, wx, wy = y0, x0, y1, x1, ymax, xmax
        if k & 1:
            x0, x1 = wx - x1, wx - x0
        if k & 2:
            y0, y1 = wy - y1, wy - y0
        return (x0, y0, x1, y1)

    outline[:] = [tf(r) for r in outline]
    for c in cells:
        c.rect = tf(c.rect)


# -- 4. rooms -------------------------------------------------------------------------------
def _side_on_outline(cell: _IRect, side: int, outline: list[_IRect]) -> bool:
    """Whether any stretch of side 0 (x0), 1 (y0), 2 (x1) or 3 (y1) of ``cell`` is exterior."""
    x0, y0, x1, y1 = cell
    vertical = side in (0, 2)
    lo, hi = (y0, y1) if vertical else (x0, x1)
    cuts = {lo, hi}
    for r in outline:
        for c in (r[1], r[3]) if vertical else (r[0], r[2]):
            if lo < c < hi:
                cuts.add(c)
    ticks = sorted(cuts)
    off = 0.5  # probe half a centimetre outside the side
    for a, b in zip(ticks, ticks[1:], strict=False):
        m = 0.5 * (a + b)
        if side == 0:
            p = (x0 - off, m)
        elif side == 2:
            p = (x1 + off, m)
        elif side == 1:
            p = (m, y0 - off)
        else:
            p = (m, y1 + off)
        if not _inside(p[0], p[1], outline):
            return True
    return False


def _room_rect(cell: _IRect, outline: list[_IRect], t_ext: int, t_int: int) -> _IRect:
    inset = [t_ext if _side_on_outline(cell, s, outline) else t_int // 2 for s in range(4)]
    x0, y0, x1, y1 = cell
    return (x0 + inset[0], y0 + inset[1], x1 - inset[2], y1 - inset[3])


@dataclass(frozen=True)
class _Adjacency:
    """Two rooms that share a wall: the usable stretch [lo, hi] along it (cm), the faces across."""

    a: int
    b: int
    vertical: bool  # the wall runs along y (rooms side by side in x)
    lo: int
    hi: int
    face_a: int  # coordinate across the wall of room a's face
    face_b: int


def _adjacencies(
    cells: list[_IRect], rooms: list[_IRect], min_len: int, margin: int
) -> list[_Adjacency]:
    """Pairs of cells sharing an edge where a door of ``min_len`` fits ``margin`` from corners."""
    out = []
    for i, (ci, ri) in enumerate(zip(cells, rooms, strict=True)):
        for j, (cj, rj) in enumerate(zip(cells, rooms, strict=True)):
            if j <= i:
                continue
            for vertical in (True, False):
                a0, a1 = (1, 3) if vertical else (0, 2)  # along-wall coordinates
                c0, c1 = (0, 2) if vertical else (1, 3)  # across-wall coordinates
                if ci[c1] == cj[c0]:
                    fa, fb = ri[c1], rj[c0]
                elif cj[c1] == ci[c0]:
                    fa, fb = ri[c0], rj[c1]
                else:
                    continue
                lo = max(ci[a0], cj[a0], ri[a0], rj[a0]) + margin
                hi = min(ci[a1], cj[a1], ri[a1], rj[a1]) - margin
                if hi - lo >= min_len:
                    out.append(_Adjacency(i, j, vertical, lo, hi, fa, fb))
    return out


def _categories(
    rng: np.random.Generator, cells: list[_Cell], rooms: list[_IRect], adj: list[_Adjacency],
    n_bath: int, cfg: FloorPlanConfig,
) -> list[str]:  # fmt: skip
    """A plausible category per room from its kind, size and neighbours.

    Hallway strips are hallways; service cells bathrooms (the ``n_bath`` largest)
    or storage; of the other rooms the largest is the living room, a middling
    neighbour of it the kitchen, then maybe a dining room (next to either) and an
    office (the smallest left); the rest are bedrooms.
    """
    n = len(cells)
    area = [_size(r)[0] * _size(r)[1] for r in rooms]
    nbrs: dict[int, set[int]] = {i: set() for i in range(n)}
    for e in adj:
        nbrs[e.a].add(e.b)
        nbrs[e.b].add(e.a)
    cat = [""] * n
    for i, c in enumerate(cells):
        if c.kind == "hallway":
            cat[i] = _HALLWAY
    service = [i for i, c in enumerate(cells) if c.kind == "service"]
    service.sort(key=lambda i: -area[i])
    # The larger service rooms are bathrooms; the rest storage (closets, pantries).
    for k, i in enumerate(service):
        cat[i] = _BATHROOM if k < n_bath else _STORAGE
    regular = sorted((i for i in range(n) if not cat[i]), key=lambda i: -area[i])
    if not regular:
        return cat
    cat[regular[0]] = _LIVING
    rest = regular[1:]
    if not any(c == _BATHROOM for c in cat) and len(rest) >= 2:
        cat[rest.pop()] = _BATHROOM  # the smallest room
    kitchen = -1
    if rest:
        # The kitchen is next to the living room where possible, and of middling size.
        near = [i for i in rest if i in nbrs[regular[0]]] or rest
        kitchen = near[len(near) // 2]
        cat[kitchen] = _KITCHEN
        rest.remove(kitchen)
    if len(rest) >= 3 and rng.random() < cfg.dining_room_probability:
        # The largest room next to the living room or kitchen.
        near = [i for i in rest if nbrs[i] & {regular[0], kitchen}] or rest
        cat[near[0]] = _DINING
        rest.remove(near[0])
    if len(rest) >= 2 and rng.random() < cfg.office_probability:
        cat[rest.pop()] = _OFFICE  # the smallest remaining room
    for i in rest:
        cat[i] = _BEDROOM
    return cat


def _cut_off(i: int, cat: list[str], nbrs: dict[int, set[int]]) -> bool:
    """Whether room ``i`` could only be entered through a private room.

    Public rooms never are; bathrooms and storage may open onto a bedroom or
    office (en-suite, walk-in closet); bedrooms and offices need a public neighbour.
    """
    if cat[i] in _PUBLIC:
        return False
    fine = _PUBLIC + ((_BEDROOM, _OFFICE) if cat[i] in _SERVICE else ())
    return not any(cat[j] in fine for j in nbrs[i])


def _carve_corridors(
    rng: np.random.Generator, cells: list[_Cell], cat: list[str], outline: list[_IRect],
    walls: tuple[int, int], cfg: FloorPlanConfig,
) -> tuple[list[_IRect], list[_Adjacency]]:  # fmt: skip
    """Carve hallways so that no room is entered only through a private room.

    For a cut-off room C with a private neighbour P that touches a public room Q,
    a hallway strip is cut along one side of P (``hallway_width_range`` wide, at
    least ``hallway_min_aspect`` times as long) if it then opens onto both C and Q
    and what is left of P is still a proper room. ``cells`` and ``cat`` grow in
    place; returns the new room rectangles and adjacencies.
    """
    g, smin = _cm(cfg.grid), _cm(cfg.min_room_side)
    margin, door_min = _cm(cfg.door_margin), _cm(cfg.door_width_range[0])

    def rooms_and_adjacency() -> tuple[list[_IRect], list[_Adjacency], dict[int, set[int]]]:
        rects = [_room_rect(c.rect, outline, *walls) for c in cells]
        adj = _adjacencies([c.rect for c in cells], rects, door_min, margin)
        nbrs: dict[int, set[int]] = {i: set() for i in range(len(cells))}
        for e in adj:
            nbrs[e.a].add(e.b)
            nbrs[e.b].add(e.a)
        return rects, adj, nbrs

    rects, adj, nbrs = rooms_and_adjacency()
    for _ in range(len(cells)):  # each carve fixes at least one room
        options = [
            (c, p, q)
            for c in range(len(cells)) if _cut_off(c, cat, nbrs)
            for p in sorted(nbrs[c]) if cells[p].kind == "room" and cat[p] not in _PUBLIC
            for q in sorted(nbrs[p]) if cat[q] in _PUBLIC
        ]  # fmt: skip
        carved = False
        for c, p, q in options:
            hw = _draw_cm(rng, cfg.hallway_width_range, g)
            x0, y0, x1, y1 = cells[p].rect
            strips = [  # (strip, rest) along the bottom, top, left and right side of P
                ((x0, y0, x1, y0 + hw), (x0, y0 + hw, x1, y1)),
                ((x0, y1 - hw, x1, y1), (x0, y0, x1, y1 - hw)),
                ((x0, y0, x0 + hw, y1), (x0 + hw, y0, x1, y1)),
                ((x1 - hw, y0, x1, y1), (x0, y0, x1 - hw, y1)),
            ]
            for k in rng.permutation(len(strips)):
                strip, rest = strips[int(k)]
                if min(_size(rest)) < smin or max(_size(strip)) < cfg.hallway_min_aspect * hw:
                    continue
                old = cells[p]
                cells[p] = _Cell(rest)
                cells.append(_Cell(strip, "hallway"))
                cat.append(_HALLWAY)
                new_rects, new_adj, new_nbrs = rooms_and_adjacency()
                h = len(cells) - 1
                if c in new_nbrs[h] and q in new_nbrs[h] and _connected(len(cells), [
                    (e.a, e.b) for e in new_adj
                ]):  # fmt: skip
                    rects, adj, nbrs, carved = new_rects, new_adj, new_nbrs, True
                    break
                cells[p] = old  # undo
                cells.pop()
                cat.pop()
            if carved:
                break
        if not carved:
            break
    return rects, adj


# -- 5. doors -------------------------------------------------------------------------------
_PAIR_COST: dict[frozenset[str], float] = {
    frozenset((_LIVING, _KITCHEN)): 1.0,
    frozenset((_LIVING, _DINING)): 1.0,
    frozenset((_KITCHEN, _DINING)): 1.0,
    frozenset((_LIVING, _BEDROOM)): 2.0,
    frozenset((_LIVING, _OFFICE)): 2.0,
    frozenset((_KITCHEN, _STORAGE)): 1.5,
    frozenset((_BEDROOM, _BATHROOM)): 2.0,
    frozenset((_BEDROOM, _STORAGE)): 2.5,
    frozenset((_LIVING, _BATHROOM)): 3.0,
    frozenset((_KITCHEN, _BEDROOM)): 4.0,
    frozenset((_BEDROOM,)): 5.0,
    frozenset((_KITCHEN, _BATHROOM)): 5.0,
}


def _door_cost(a: str, b: str) -> float:
    """Cost of a door between rooms of categories ``a`` and ``b`` (lower is more plausible)."""
    if _HALLWAY in (a, b):
        base = 1.0 if _STORAGE not in (a, b) else 1.5
    else:
        base = _PAIR_COST.get(frozenset((a, b)), 3.0)
    # Bathrooms and storage should be leaves: consider their doors only once the rest is joined.
    return base + 100.0 * ((a in _SERVICE) + (b in _SERVICE))


def _find(parent: list[int], i: int) -> int:
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


def _choose_doors(
    rng: np.random.Generator, adj: list[_Adjacency], cat: list[str], cfg: FloorPlanConfig
) -> list[_Adjacency]:
    """A spanning tree of plausible doors (Kruskal) plus a few extra public ones."""
    costs = [_door_cost(cat[e.a], cat[e.b]) + rng.uniform(0.0, 0.5) for e in adj]
    order = sorted(range(len(adj)), key=lambda k: costs[k])
    parent = list(range(len(cat)))
    chosen, spare = [], []
    for k in order:
        ra, rb = _find(parent, adj[k].a), _find(parent, adj[k].b)
        if ra != rb:
            parent[ra] = rb
            chosen.append(adj[k])
        elif cat[adj[k].a] in _PUBLIC and cat[adj[k].b] in _PUBLIC:
            spare.append(adj[k])
    extra = 0
    for e in spare:
        if extra < cfg.max_extra_doors and rng.random() < cfg.extra_door_probability:
            chosen.append(e)
            extra += 1
    return chosen


def _door_rect(rng: np.random.Generator, e: _Adjacency, cfg: FloorPlanConfig) -> _IRect:
    """The opening of a door along adjacency ``e``: through the wall from face to face."""
    widest = min(cfg.door_width_range[1], (e.hi - e.lo) / _CM)
    w = _draw_cm(rng, (cfg.door_width_range[0], widest), 1)
    if rng.random() < cfg.door_near_corner_probability:
        s = e.lo if rng.random() < 0.5 else e.hi - w
    else:
        s = int(rng.integers(e.lo, e.hi - w + 1))
    c0, c1 = min(e.face_a, e.face_b), max(e.face_a, e.face_b)
    return (c0, s, c1, s + w) if e.vertical else (s, c0, s + w, c1)


# -- 6. walls -------------------------------------------------------------------------------
def _wall_boxes(
    outline: list[_IRect], cells: list[_IRect], rooms: list[_IRect], doors: list[_IRect]
) -> list[tuple[_IRect, int, bool]]:
    """(box, owning room, exterior): the outline minus rooms and doors, cut into boxes.

    Every rectangle edge becomes a grid line; the grid's cells that are wall are
    labelled by owner (the cell holding them) and exterior flag, then merged
    greedily: runs along x, stacked along y while a run repeats exactly.
    """
    every = outline + cells + rooms + doors
    xs = np.array(sorted({r[0] for r in every} | {r[2] for r in every}))
    ys = np.array(sorted({r[1] for r in every} | {r[3] for r in every}))
    cx, cy = 0.5 * (xs[:-1] + xs[1:]), 0.5 * (ys[:-1] + ys[1:])
    X, Y = np.meshgrid(cx, cy, indexing="xy")  # (ny, nx) centres of the elementary cells

    def cover(rects: list[_IRect]) -> np.ndarray:
        m = np.zeros(X.shape, bool)
        for r in rects:
            m |= (X > r[0]) & (X < r[2]) & (Y > r[1]) & (Y < r[3])
        return m

    inside = cover(outline)
    wall = inside & ~cover(rooms) & ~cover(doors)
    owner = np.full(X.shape, -1)
    for i, c in enumerate(cells):
        owner[(X > c[0]) & (X < c[2]) & (Y > c[1]) & (Y < c[3])] = i
    # Exterior: a wall cell touching (by side or corner) a cell outside the building.
    out = np.pad(~inside, 1, constant_values=True)
    near_out = np.zeros_like(out)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            near_out |= np.roll(np.roll(out, dy, 0), dx, 1)
    exterior = wall & near_out[1:-1, 1:-1]
    label = np.where(wall, owner * 2 + exterior, -1)
    boxes: list[tuple[_IRect, int, bool]] = []
    open_runs: dict[tuple[int, int, int], int] = {}  # (i0, i1, label) -> index into boxes
    for j in range(label.shape[0]):
        runs: dict[tuple[int, int, int], int] = {}
        i = 0
        while i < label.shape[1]:
            lab = int(label[j, i])
            k = i
            while k < label.shape[1] and label[j, k] == lab:
                k += 1
            if lab >= 0:
                key = (i, k, lab)
                if key in open_runs:  # extend the box from the row below
                    b = open_runs[key]
                    (x0, y0, x1, _), o, ext = boxes[b]
                    boxes[b] = ((x0, y0, x1, int(ys[j + 1])), o, ext)
                    runs[key] = b
                else:
                    boxes.append(((int(xs[i]), int(ys[j]), int(xs[k]), int(ys[j + 1])), lab // 2,
                                  bool(lab % 2)))  # fmt: skip
                    runs[key] = len(boxes) - 1
            i = k
        open_runs = runs
    return boxes


# -- appearance -----------------------------------------------------------------------------
_WALL_COLORS = (
    (0.93, 0.91, 0.86), (0.95, 0.95, 0.95), (0.87, 0.82, 0.72), (0.80, 0.84, 0.86),
    (0.78, 0.86, 0.78), (0.95, 0.88, 0.70), (0.85, 0.72, 0.66), (0.70, 0.76, 0.86),
    (0.75, 0.75, 0.78), (0.90, 0.80, 0.85),
)  # fmt: skip
_WOOD_COLORS = ((0.62, 0.45, 0.30), (0.75, 0.60, 0.42), (0.50, 0.34, 0.22), (0.85, 0.74, 0.58))
_STONE_COLORS = ((0.85, 0.85, 0.82), (0.60, 0.62, 0.65), (0.78, 0.72, 0.64), (0.35, 0.38, 0.42))
_CARPET_COLORS = ((0.55, 0.50, 0.45), (0.40, 0.45, 0.55), (0.60, 0.35, 0.35), (0.45, 0.55, 0.45))


def _jitter(rng: np.random.Generator, color: tuple[float, ...], amount: float = 0.06) -> tuple:
    c = np.clip(np.asarray(color) + rng.uniform(-amount, amount, 3), 0.0, 1.0)
    return tuple(round(float(v), 3) for v in c)


def _surface(
    rng: np.random.Generator, palette: tuple, textures: tuple[str, ...], p: tuple
) -> Surface:
    color = palette[int(rng.integers(len(palette)))]
    texture = textures[int(rng.choice(len(textures), p=np.asarray(p)))]
    return Surface(
        color=_jitter(rng, color),
        texture=texture,
        texture_seed=int(rng.integers(2**31)),
        scale=round(float(rng.uniform(0.2, 1.0)), 2),
    )


def _floor_surface(rng: np.random.Generator, category: str) -> Surface:
    if category in (_KITCHEN, _BATHROOM):
        return _surface(rng, _STONE_COLORS, ("tiles", "checker", "plain"), (0.6, 0.25, 0.15))
    if category == _STORAGE:
        return _surface(rng, _STONE_COLORS, ("plain", "noise"), (0.5, 0.5))
    if category in (_BEDROOM, _OFFICE) and rng.random() < 0.4:
        return _surface(rng, _CARPET_COLORS, ("noise", "plain"), (0.7, 0.3))
    return _surface(rng, _WOOD_COLORS, ("planks", "noise", "tiles"), (0.7, 0.15, 0.15))


def _wall_surface(rng: np.random.Generator, base: Surface, category: str, p_base: float) -> Surface:
    if category in (_KITCHEN, _BATHROOM) and rng.random() < 0.5:
        return _surface(rng, _WALL_COLORS, ("tiles", "plain"), (0.7, 0.3))
    if rng.random() < p_base:
        return base
    return _surface(rng, _WALL_COLORS, ("plain", "noise", "stripes"), (0.5, 0.3, 0.2))


_DEFAULT_FURNITURE = FurnitureConfig()
_DEFAULT_FIT_OUT = FitOutConfig()
_DEFAULT_DETAILS = DetailConfig()


# -- the generator --------------------------------------------------------------------------
def generate_floorplan(
    seed: int,
    config: FloorPlanConfig = FloorPlanConfig(),
    fit_out_config: FitOutConfig = _DEFAULT_FIT_OUT,
) -> FloorPlan:
    """A procedurally generated, unfurnished house, the same for the same seed and config.

    Args:
        seed: the seed of the house (``FloorPlan.seed``); any non-negative int.
        config: the generator's knobs.
        fit_out_config: the knobs of what stands in the rooms on the map
            (:func:`~pfnets.world.fitout.fit_out`: notches, closets, counters...).

    Returns:
        A :class:`FloorPlan` (metres) whose rooms are all reachable from each
        other through its doors; ``furniture`` is empty.
    """
    rng = np.random.Generator(np.random.PCG64(seed))
    cfg = config
    t_ext = _draw_cm(rng, cfg.exterior_wall_thickness, 2)
    t_int = _draw_cm(rng, cfg.interior_wall_thickness, 2)
    margin, door_min = _cm(cfg.door_margin), _cm(cfg.door_width_range[0])
    for _attempt in range(100):
        outline, cells = _layout(rng, cfg)
        _symmetry(rng, outline, cells)
        cell_rects = [c.rect for c in cells]
        room_rects = [_room_rect(c, outline, t_ext, t_int) for c in cell_rects]
        adj = _adjacencies(cell_rects, room_rects, door_min, margin)
        if _connected(len(cells), [(e.a, e.b) for e in adj]):
            break
    else:  # pragma: no cover - the layouts above are connected by construction
        raise RuntimeError(f"could not lay out a connected house for seed {seed}")
    area_m2 = sum(_size(r)[0] * _size(r)[1] for r in outline) / _CM**2
    n_bath = max(1, round(area_m2 / cfg.building_area_per_bathroom))
    cat = _categories(rng, cells, room_rects, adj, n_bath, cfg)
    room_rects, adj = _carve_corridors(rng, cells, cat, outline, (t_ext, t_int), cfg)
    cell_rects = [c.rect for c in cells]
    door_edges = _choose_doors(rng, adj, cat, cfg)
    door_rects = [_door_rect(rng, e, cfg) for e in door_edges]
    wall_height = round(float(rng.uniform(*cfg.wall_height_range)), 2)
    base_wall = _surface(rng, _WALL_COLORS, ("plain", "noise", "stripes"), (0.6, 0.3, 0.1))
    rooms, wall_look = [], []
    for i, (r, c) in enumerate(zip(room_rects, cat, strict=True)):
        rooms.append(Room(i, c, _to_rect(r), _floor_surface(rng, c)))
        wall_look.append(_wall_surface(rng, base_wall, c, cfg.base_wall_color_probability))
    walls = tuple(
        Wall(_to_rect(box), wall_height, wall_look[owner], exterior)
        for box, owner, exterior in _wall_boxes(outline, cell_rects, room_rects, door_rects)
    )
    doors = tuple(
        Door(_to_rect(d), (e.a, e.b)) for d, e in zip(door_rects, door_edges, strict=True)
    )
    ceiling = Surface(_jitter(rng, (0.93, 0.93, 0.92), 0.04), "plain", int(rng.integers(2**31)))
    plan = FloorPlan(
        outline=tuple(_to_rect(r) for r in outline),
        rooms=tuple(rooms),
        walls=walls,
        doors=doors,
        ceiling=ceiling,
        wall_height=wall_height,
        seed=seed,
    )
    return fit_out(plan, seed, dict(enumerate(wall_look)), fit_out_config)


def _connected(n: int, edges: list[tuple[int, int]]) -> bool:
    nbrs: dict[int, set[int]] = {i: set() for i in range(n)}
    for a, b in edges:
        nbrs[a].add(b)
        nbrs[b].add(a)
    return len(_reachable(nbrs, 0)) == n


def _reachable(graph: dict[int, set[int]], start: int) -> set[int]:
    seen, todo = {start}, deque([start])
    while todo:
        for j in graph[todo.popleft()] - seen:
            seen.add(j)
            todo.append(j)
    return seen


def generate_house(
    seed: int,
    floorplan_config: FloorPlanConfig = FloorPlanConfig(),
    furniture_config: FurnitureConfig = _DEFAULT_FURNITURE,
    fit_out_config: FitOutConfig = _DEFAULT_FIT_OUT,
    detail_config: DetailConfig = _DEFAULT_DETAILS,
) -> FloorPlan:
    """A furnished, decorated house: :func:`generate_floorplan` (with its fit-out), then
    :func:`~pfnets.world.furniture.furnish`, then :func:`~pfnets.world.details.decorate`.

    The fit-out, the furniture and the details each draw from their own random
    stream of ``seed``, so changing one stage's config leaves the others unchanged.
    """
    plan = generate_floorplan(seed, floorplan_config, fit_out_config)
    return decorate(furnish(plan, seed, furniture_config), seed, detail_config)
