"""Wall details and lighting: what the camera sees in real rooms and no floor plan shows.

:func:`decorate` adds to a furnished plan, from its own random stream:

- **windows** on exterior walls at camera height (sill 0.8-1.0 m, head 2.0-2.2 m):
  a pane, a frame with a mullion on wide ones, a sill; a radiator under some;
- **door frames and lintels**: trim round every opening on both sides, and the
  wall above the door (the opening is 2.0-2.1 m tall, not ceiling-high);
- **baseboards** along the walls (most houses), **pictures** on the walls,
  **light switches** beside doors;
- on built-ins: worktops on counters, wall cabinets above them, a firebox and
  a mantel shelf on chimney breasts;
- **lighting**: a light direction per house and a light colour, ambient and
  diffuse level per room (warm, neutral or cool, dimmer or brighter).

Details are :class:`~pfnets.world.plan.Furniture` items in ``plan.details``:
off the map like furniture; of them only radiators, door trims (1.5 cm) and fireboxes
(2 cm) reach the LIDAR's 0.3 m height.
A "side" of a room is one of the four faces of its rectangle, numbered as the
furniture's facings: 0 the y0 face (room on +y), 1 the x1 face, 2 the y1
face, 3 the x0 face; positions along a side are x (sides 0, 2) or y (1, 3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from pfnets.errors import ConfigError
from pfnets.world.furniture import stage_rng
from pfnets.world.plan import Box3, FloorPlan, Furniture, Light, Rect, Room, Wall

__all__ = ["DetailConfig", "decorate", "DETAIL_KINDS", "room_sides"]

#: Spawn key of the details' random stream, SeedSequence((seed, key)).
_DETAIL_STREAM = 0x64657461  # "deta"

#: Every kind of detail :func:`decorate` makes.
DETAIL_KINDS: tuple[str, ...] = (
    "window", "radiator", "door_frame", "lintel", "baseboard", "picture", "switch",
    "worktop", "wall_cabinet", "fireplace",
)  # fmt: skip

Color = tuple[float, float, float]
_Interval = tuple[float, float]


@dataclass(frozen=True)
class DetailConfig:
    """Knobs of :func:`decorate`. Lengths in metres, probabilities in [0, 1]."""

    #: A window per this much exterior wall of a room (at least one where it fits).
    window_spacing: float = 3.2
    window_probability: float = 0.9
    window_width: tuple[float, float] = (0.7, 1.6)
    window_sill: tuple[float, float] = (0.8, 1.0)
    window_head: tuple[float, float] = (2.0, 2.2)
    radiator_probability: float = 0.5
    door_height: tuple[float, float] = (2.0, 2.1)
    baseboard_probability: float = 0.85
    baseboard_height: tuple[float, float] = (0.06, 0.12)
    #: Pictures per room: up to this many, one per ``picture_area`` m^2 of floor on average.
    max_pictures: int = 4
    picture_area: float = 8.0
    switch_probability: float = 0.8
    wall_cabinet_probability: float = 0.7
    #: Light per room: brightness (scales the light colour), ambient and diffuse levels.
    brightness: tuple[float, float] = (0.8, 1.15)
    ambient: tuple[float, float] = (0.45, 0.65)
    diffuse: tuple[float, float] = (0.3, 0.5)

    def __post_init__(self) -> None:
        for name in ("window_width", "window_sill", "window_head", "door_height",
                     "baseboard_height", "brightness", "ambient", "diffuse"):  # fmt: skip
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi:
                raise ConfigError(f"DetailConfig.{name} needs 0 <= low <= high, got {(lo, hi)}")
        if self.window_sill[1] >= self.window_head[0] or self.window_spacing <= 0:
            raise ConfigError(
                "DetailConfig: window sills must lie below window heads and window_spacing "
                f"must be > 0, got {self.window_sill}, {self.window_head}, {self.window_spacing}"
            )


_WHITE = (0.95, 0.95, 0.93)
_TRIMS = ((0.95, 0.95, 0.93), (0.90, 0.88, 0.82), (0.62, 0.45, 0.30), (0.40, 0.28, 0.18),
          (0.30, 0.30, 0.32))  # fmt: skip
_GLASS = ((0.70, 0.80, 0.90), (0.78, 0.86, 0.92), (0.62, 0.72, 0.80))
_STONE = ((0.20, 0.20, 0.22), (0.85, 0.84, 0.80), (0.55, 0.50, 0.45), (0.75, 0.72, 0.68))
_FRAMES = ((0.15, 0.12, 0.10), (0.85, 0.70, 0.30), (0.95, 0.95, 0.95), (0.50, 0.35, 0.22))
_LIGHTS = ((1.0, 0.88, 0.72), (1.0, 0.95, 0.88), (1.0, 1.0, 1.0), (0.88, 0.94, 1.0))
_ART_TEXTURES = ("noise", "stripes", "checker", "tiles", "plain")


# -- geometry of room sides -----------------------------------------------------------------
def room_sides(rect: Rect) -> list[tuple[int, _Interval]]:
    """The four sides of a room rectangle as (side, (start, end) along it)."""
    return [(0, (rect.x0, rect.x1)), (1, (rect.y0, rect.y1)), (2, (rect.x0, rect.x1)),
            (3, (rect.y0, rect.y1))]  # fmt: skip


def _slab(rect: Rect, side: int, span: _Interval, z: _Interval, proud: float,
          color: Color, texture: str = "noise", seed: int = 0, scale: float = 0.5,
          offset: float = 0.0) -> Box3:  # fmt: skip
    """A box on face ``side`` of ``rect`` spanning ``span`` along it and ``z`` up, standing
    ``offset`` off the face and ``proud`` deep into the room."""
    a, b = span
    lo, hi = offset, offset + proud
    if side == 0:
        x0, y0, x1, y1 = a, rect.y0 + lo, b, rect.y0 + hi
    elif side == 2:
        x0, y0, x1, y1 = a, rect.y1 - hi, b, rect.y1 - lo
    elif side == 1:
        x0, y0, x1, y1 = rect.x1 - hi, a, rect.x1 - lo, b
    else:
        x0, y0, x1, y1 = rect.x0 + lo, a, rect.x0 + hi, b
    c = (float(color[0]), float(color[1]), float(color[2]))
    x0, y0, z0, x1, y1, z1 = (round(float(t), 4) for t in (x0, y0, z[0], x1, y1, z[1]))
    return Box3(x0, y0, z0, x1, y1, z1, c, texture, seed, scale)


def _on_side(r: Rect, rect: Rect, side: int, tol: float = 0.02) -> _Interval | None:
    """The stretch of ``r`` along side ``side`` of ``rect`` if ``r`` touches that face:
    from outside (a door opening, within ``tol``) or flush inside (a built-in)."""
    if side == 0:
        touch = abs(r.y1 - rect.y0) < tol or abs(r.y0 - rect.y0) < 1e-6
    elif side == 2:
        touch = abs(r.y0 - rect.y1) < tol or abs(r.y1 - rect.y1) < 1e-6
    elif side == 1:
        touch = abs(r.x0 - rect.x1) < tol or abs(r.x1 - rect.x1) < 1e-6
    else:
        touch = abs(r.x1 - rect.x0) < tol or abs(r.x0 - rect.x0) < 1e-6
    if not touch:
        return None
    if side % 2 == 0:
        lo, hi = max(r.x0, rect.x0), min(r.x1, rect.x1)
    else:
        lo, hi = max(r.y0, rect.y0), min(r.y1, rect.y1)
    return (lo, hi) if hi > lo else None


def _subtract(span: _Interval, holes: list[_Interval], least: float) -> list[_Interval]:
    """``span`` minus ``holes``: the pieces at least ``least`` long."""
    pieces = [span]
    for h0, h1 in holes:
        nxt = []
        for a, b in pieces:
            if h1 <= a or h0 >= b:
                nxt.append((a, b))
                continue
            if h0 > a:
                nxt.append((a, h0))
            if h1 < b:
                nxt.append((h1, b))
        pieces = nxt
    return [(a, b) for a, b in pieces if b - a >= least]


def _exterior_spans(plan: FloorPlan, rect: Rect, side: int, span: _Interval) -> list[_Interval]:
    """Stretches of the side whose far side is outside the building (exterior walls)."""
    step = 0.1
    out = 0.45  # beyond the thickest wall
    ts = np.arange(span[0] + step / 2, span[1], step)
    across = {0: rect.y0 - out, 2: rect.y1 + out, 1: rect.x1 + out, 3: rect.x0 - out}[side]
    x, y = (ts, np.full_like(ts, across)) if side % 2 == 0 else (np.full_like(ts, across), ts)
    inside = np.zeros(ts.shape, bool)
    for o in plan.outline:
        inside |= (x >= o.x0) & (x <= o.x1) & (y >= o.y0) & (y <= o.y1)
    outside = (~inside).tolist()
    spans, start = [], None
    for t, o in zip(ts, outside, strict=True):
        if o and start is None:
            start = t - step / 2
        if not o and start is not None:
            spans.append((start, t - step / 2))
            start = None
    if start is not None:
        spans.append((start, span[1]))
    return spans


def _free_spot(rng: np.random.Generator, spans: list[_Interval], width: float,
               taken: list[_Interval], margin: float) -> _Interval | None:  # fmt: skip
    """A stretch ``width`` long inside one of ``spans``, ``margin`` clear of ``taken``."""
    for _ in range(8):
        fits = [(a, b) for a, b in spans if b - a >= width + 2 * margin]
        if not fits:
            return None
        a, b = fits[int(rng.integers(len(fits)))]
        s = float(rng.uniform(a + margin, b - margin - width))
        if all(s + width + margin <= t0 or s - margin >= t1 for t0, t1 in taken):
            return (s, s + width)
    return None


# -- the details ------------------------------------------------------------------------------
class _Room:
    """What decorating one room needs to know about its sides."""

    def __init__(self, plan: FloorPlan, room: Room) -> None:
        self.room = room
        r = room.rect
        self.doors: dict[int, list[_Interval]] = {s: [] for s in range(4)}
        for d in plan.doors:
            if room.id in d.rooms:
                for side, _ in room_sides(r):
                    iv = _on_side(d.rect, r, side, tol=0.02)
                    if iv is not None:
                        self.doors[side].append(iv)
        self.built: dict[int, list[tuple[_Interval, Wall]]] = {s: [] for s in range(4)}
        for w in plan.built_ins():
            if w.room == room.id:
                for side, _ in room_sides(r):
                    iv = _on_side(w.rect, r, side, tol=0.0)
                    if iv is not None:
                        self.built[side].append((iv, w))
        self.exterior = {side: _exterior_spans(plan, r, side, span) for side, span in room_sides(r)}

    def tall(self, side: int) -> list[_Interval]:
        """Stretches of ``side`` hidden behind built-ins taller than 1.6 m, doors included."""
        return [iv for iv, w in self.built[side] if w.height > 1.6] + self.doors[side]


def _windows(rng, plan, info: _Room, cfg: DetailConfig, out: list[Furniture]) -> dict:  # noqa: ANN001
    """Windows (and radiators under some) on the room's exterior walls; returns the
    taken stretches per side."""
    r, rid = info.room.rect, info.room.id
    taken: dict[int, list[_Interval]] = {s: [] for s in range(4)}
    if info.room.category == "storage":
        return taken
    trim = _TRIMS[int(rng.integers(len(_TRIMS)))]
    for side, spans in info.exterior.items():
        spans = [p for s in spans for p in _subtract(s, info.tall(side), 0.5)]
        length = sum(b - a for a, b in spans)
        n = max(1, int(length / cfg.window_spacing)) if length > 1.0 else 0
        for _ in range(n):
            if rng.random() >= cfg.window_probability:
                continue
            w = float(rng.uniform(*cfg.window_width))
            if info.room.category == "bathroom":
                w = min(w, 0.8)
            spot = _free_spot(rng, spans, w, taken[side], 0.25)
            if spot is None:
                continue
            sill = float(rng.uniform(*cfg.window_sill))
            head = min(float(rng.uniform(*cfg.window_head)), plan.wall_height - 0.15)
            a, b = spot
            glass = _GLASS[int(rng.integers(len(_GLASS)))]
            parts = [
                _slab(r, side, (a, b), (sill, head), 0.01, glass, "noise",
                      int(rng.integers(2**31)), 1.0),
                _slab(r, side, (a - 0.05, b + 0.05), (sill - 0.05, sill), 0.13, trim),  # sill
                _slab(r, side, (a - 0.05, a), (sill, head + 0.05), 0.03, trim),
                _slab(r, side, (b, b + 0.05), (sill, head + 0.05), 0.03, trim),
                _slab(r, side, (a, b), (head, head + 0.05), 0.03, trim),
            ]  # fmt: skip
            if b - a > 1.1:  # a mullion
                m = 0.5 * (a + b)
                parts.append(_slab(r, side, (m - 0.025, m + 0.025), (sill, head), 0.03, trim))
            out.append(Furniture("window", rid, tuple(parts)))
            taken[side].append((a - 0.05, b + 0.05))
            if rng.random() < cfg.radiator_probability:
                rw = min(b - a, float(rng.uniform(0.6, 1.2)))
                c = 0.5 * (a + b)
                top = float(rng.uniform(0.5, min(0.7, sill - 0.1)))
                rad = _slab(r, side, (c - rw / 2, c + rw / 2), (0.12, top), 0.09, _WHITE, "stripes",
                            0, 0.2, offset=0.03)  # fmt: skip
                out.append(Furniture("radiator", rid, (rad,)))
    return taken


def _door_details(rng, plan: FloorPlan, cfg: DetailConfig, out: list[Furniture]) -> None:  # noqa: ANN001
    """Frames on both sides of every door, the lintel above it, switches beside it."""
    trim = _TRIMS[int(rng.integers(len(_TRIMS)))]
    rooms = {room.id: room for room in plan.rooms}
    for d in plan.doors:
        door_h = min(float(rng.uniform(*cfg.door_height)), plan.wall_height - 0.2)
        near = [w for w in plan.walls if w.kind == "wall" and w.rect.intersects(d.rect, 0.01)]
        look = near[0].surface if near else None
        dr = d.rect
        lintel = Box3(dr.x0, dr.y0, round(door_h, 4), dr.x1, dr.y1, plan.wall_height,
                      look.color if look else _WHITE, look.texture if look else "plain",
                      look.texture_seed if look else 0, look.scale if look else 0.5)  # fmt: skip
        parts = [lintel]
        for rid in d.rooms:
            r = rooms[rid].rect
            for side, _ in room_sides(r):
                iv = _on_side(dr, r, side, tol=0.02)
                if iv is None:
                    continue
                a, b = iv
                parts += [
                    _slab(r, side, (a - 0.06, a), (0.0, door_h + 0.06), 0.015, trim),
                    _slab(r, side, (b, b + 0.06), (0.0, door_h + 0.06), 0.015, trim),
                    _slab(r, side, (a, b), (door_h, door_h + 0.06), 0.015, trim),
                ]
                if rng.random() < cfg.switch_probability:
                    s = a - 0.22 if rng.random() < 0.5 else b + 0.14
                    lo, hi = (r.x0, r.x1) if side % 2 == 0 else (r.y0, r.y1)
                    if lo <= s and s + 0.08 <= hi:
                        z = float(rng.uniform(1.02, 1.12))
                        plate = _slab(r, side, (s, s + 0.08), (z, z + 0.08), 0.012, _WHITE, "plain")
                        out.append(Furniture("switch", rid, (plate,)))
        out.append(Furniture("lintel", d.rooms[0], (parts[0],)))
        out.append(Furniture("door_frame", d.rooms[0], tuple(parts[1:])))


def _baseboards(rng, info: _Room, color: Color, height: float, out: list[Furniture]) -> None:  # noqa: ANN001
    r = info.room.rect
    parts = []
    for side, span in room_sides(r):
        holes = [(a - 0.06, b + 0.06) for a, b in info.doors[side]] + [
            iv for iv, _ in info.built[side]
        ]
        for a, b in _subtract(span, holes, 0.1):
            parts.append(_slab(r, side, (a, b), (0.0, height), 0.012, color, "plain"))
    if parts:
        out.append(Furniture("baseboard", info.room.id, tuple(parts)))


def _pictures(rng, info: _Room, taken: dict, cfg: DetailConfig, out: list[Furniture]) -> None:  # noqa: ANN001
    r = info.room.rect
    mean = r.area / cfg.picture_area
    n = min(cfg.max_pictures, int(rng.poisson(mean)))
    if info.room.category in ("storage",):
        n = min(n, 1)
    sides = room_sides(r)
    lengths = np.array([b - a for _, (a, b) in sides])
    for _ in range(n):
        k = int(rng.choice(4, p=lengths / lengths.sum()))
        side, span = sides[k]
        w, h = float(rng.uniform(0.3, 1.1)), float(rng.uniform(0.25, 0.8))
        blocked = taken[side] + [(a - 0.1, b + 0.1) for a, b in info.tall(side)]
        spot = _free_spot(rng, _subtract(span, blocked, w + 0.3), w, blocked, 0.15)
        if spot is None:
            continue
        zc = float(rng.uniform(1.35, 1.7))
        z = (zc - h / 2, zc + h / 2)
        a, b = spot
        frame = _FRAMES[int(rng.integers(len(_FRAMES)))]
        red, green, blue = (float(v) for v in rng.uniform(0.05, 0.95, 3))
        art = (red, green, blue)
        texture = _ART_TEXTURES[int(rng.integers(len(_ART_TEXTURES)))]
        parts = (
            _slab(r, side, (a, b), z, 0.02, frame, "plain"),
            _slab(r, side, (a + 0.04, b - 0.04), (z[0] + 0.04, z[1] - 0.04), 0.006, art, texture,
                  int(rng.integers(2**31)), float(rng.uniform(0.1, 0.5)), offset=0.02),
        )  # fmt: skip
        out.append(Furniture("picture", info.room.id, parts))
        taken[side].append((a - 0.1, b + 0.1))


def _backing_side(w: Wall, room: Rect) -> int | None:
    """The side of ``room`` that built-in ``w`` stands flush against (the first found)."""
    f = w.rect
    for side, hit in ((0, abs(f.y0 - room.y0)), (2, abs(f.y1 - room.y1)), (1, abs(f.x1 - room.x1)),
                      (3, abs(f.x0 - room.x0))):  # fmt: skip
        if hit < 1e-6:
            return side
    return None


def _built_in_details(rng, plan: FloorPlan, cfg: DetailConfig, out: list[Furniture]) -> None:  # noqa: ANN001
    """Worktops on counters and islands, wall cabinets above counters, fireplaces."""
    rooms = {room.id: room for room in plan.rooms}
    stone = _STONE[int(rng.integers(len(_STONE)))]
    for w in plan.built_ins(("counter", "island", "chimney_breast")):
        f, room = w.rect, rooms[w.room].rect
        if w.kind in ("counter", "island"):
            top = Box3(f.x0, f.y0, w.height, f.x1, f.y1, round(w.height + 0.04, 4), stone, "noise",
                       int(rng.integers(2**31)), 0.3)  # fmt: skip
            out.append(Furniture("worktop", w.room, (top,)))
            side = _backing_side(w, room)
            if (
                w.kind == "counter"
                and side is not None
                and rng.random() < cfg.wall_cabinet_probability
            ):
                span = (f.x0, f.x1) if side % 2 == 0 else (f.y0, f.y1)
                z1 = min(2.2, plan.wall_height - 0.1)
                cab = _slab(room, side, span, (1.45, z1), 0.35, w.surface.color, w.surface.texture,
                            w.surface.texture_seed, w.surface.scale)  # fmt: skip
                out.append(Furniture("wall_cabinet", w.room, (cab,)))
            continue
        side = _backing_side(w, room)
        if side is None:
            continue
        # The breast's front face is its own side ``side`` seen from the room: a slab on
        # the breast's rectangle, standing off the room face by the breast's depth.
        depth = f.height if side % 2 == 0 else f.width
        span = (f.x0, f.x1) if side % 2 == 0 else (f.y0, f.y1)
        c, half = 0.5 * (span[0] + span[1]), min(0.4, 0.5 * (span[1] - span[0]) - 0.1)
        if half < 0.2:
            continue
        fire = _slab(room, side, (c - half, c + half), (0.0, float(rng.uniform(0.6, 0.8))), 0.02,
                     (0.08, 0.07, 0.07), "plain", offset=depth)  # fmt: skip
        mz = float(rng.uniform(1.05, 1.2))
        mantel = _slab(room, side, (span[0] - 0.05, span[1] + 0.05), (mz, mz + 0.06), 0.16,
                       _TRIMS[int(rng.integers(len(_TRIMS)))], "plain", offset=depth)  # fmt: skip
        out.append(Furniture("fireplace", w.room, (fire, mantel)))


def _lights(rng: np.random.Generator, plan: FloorPlan, cfg: DetailConfig) -> tuple:
    azimuth = rng.uniform(-math.pi, math.pi)
    elevation = rng.uniform(math.radians(35), math.radians(80))
    direction = (
        round(math.cos(elevation) * math.cos(azimuth), 4),
        round(math.cos(elevation) * math.sin(azimuth), 4),
        round(math.sin(elevation), 4),
    )
    house_tone = int(rng.integers(len(_LIGHTS)))
    rooms = []
    for room in plan.rooms:
        tone = house_tone if rng.random() < 0.6 else int(rng.integers(len(_LIGHTS)))
        bright = float(rng.uniform(*cfg.brightness))
        red, green, blue = (round(min(1.2, c * bright), 3) for c in _LIGHTS[tone])
        color = (red, green, blue)
        light = Light(color, round(float(rng.uniform(*cfg.ambient)), 3),
                      round(float(rng.uniform(*cfg.diffuse)), 3))  # fmt: skip
        rooms.append(replace(room, light=light))
    return direction, tuple(rooms)


def decorate(plan: FloorPlan, seed: int, config: DetailConfig = DetailConfig()) -> FloorPlan:
    """``plan`` with wall details and lighting (replacing any it had).

    Args:
        plan: a (furnished) floor plan.
        seed: seed of the details' random stream (independent of every other stage's).
        config: the knobs.

    Returns:
        A copy of ``plan`` with ``details``, ``light_direction`` and each room's
        ``light`` set; walls, doors and furniture unchanged.
    """
    cfg = config
    rng = stage_rng(seed, _DETAIL_STREAM)
    out: list[Furniture] = []
    _door_details(rng, plan, cfg, out)
    boards = rng.random() < cfg.baseboard_probability
    board_color = _TRIMS[int(rng.integers(len(_TRIMS)))]
    board_h = float(rng.uniform(*cfg.baseboard_height))
    for room in plan.rooms:
        info = _Room(plan, room)
        taken = _windows(rng, plan, info, cfg, out)
        _pictures(rng, info, taken, cfg, out)
        if boards:
            _baseboards(rng, info, board_color, board_h, out)
    _built_in_details(rng, plan, cfg, out)
    direction, rooms = _lights(rng, plan, cfg)
    return replace(plan, details=tuple(out), rooms=rooms, light_direction=direction)
