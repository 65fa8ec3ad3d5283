"""The data model of a simulated house: rooms, walls, doors, furniture, surfaces.

Convention: metres, world frame with x right and y up (plots use
origin='lower'), z up from the floor at z = 0. Every footprint is an
axis-aligned rectangle ``Rect(x0, y0, x1, y1)`` with ``x0 < x1`` and
``y0 < y1``. A room's ``rect`` is its free floor between the wall faces; a wall
is a solid box standing on the floor, already cut where a door opens; a door is
the opening's footprint through the wall's thickness. Walls also stand inside
rooms: what a floor plan draws (a notch that makes a room L-shaped, a closet, a
chimney breast, a column, a partial wall, a staircase, kitchen counters, a
bathtub, a shower) is a :class:`Wall` of its own ``kind`` (:data:`WALL_KINDS`). What
is on the map is what House3D's wall maps show: the house's walls and its structure
(:data:`STRUCTURE_KINDS`: notches, chimney breasts, pilasters, columns, partial walls,
full height in the room's wall finish). The fixtures (:data:`FIXTURE_KINDS`: closets,
counters, islands, bathtubs, showers, built-in cupboards, stairs) are objects, as in
SUNCG: they stand in the scene, the camera and the LIDAR see them, the map and the
walls-only LIDAR (LIDAR-W) do not (:meth:`FloorPlan.as_mapped`). Furniture is not part
of the map either; nor are the ``details`` (windows, door frames and lintels,
baseboards, radiators, pictures, switches), which the camera sees.

This module only describes a house; ``floorplan`` and ``furniture`` generate
one, ``maps`` rasterizes it and ``scene`` builds it in pybullet. A plan
round-trips through JSON (``to_json`` / ``from_json``) so that dataset files can
store it.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, replace
from typing import Any

from pfnets.errors import ConfigError

__all__ = [
    "ROOM_CATEGORIES",
    "TEXTURES",
    "WALL_KINDS",
    "STRUCTURE_KINDS",
    "FIXTURE_KINDS",
    "MAP_KINDS",
    "Light",
    "Rect",
    "Surface",
    "Room",
    "Wall",
    "Door",
    "Box3",
    "Furniture",
    "FloorPlan",
]

#: The 8 room categories, in map-channel order (channel 2 + index in the map).
ROOM_CATEGORIES: tuple[str, ...] = (
    "living_room",
    "kitchen",
    "bedroom",
    "bathroom",
    "dining_room",
    "office",
    "hallway",
    "storage",
)

#: What a :class:`Wall` can be: the house's own walls (``wall``), then what a floor plan
#: draws inside a room: structure (full height, in the room's wall finish) and fixtures.
WALL_KINDS: tuple[str, ...] = (
    "wall",
    "notch",
    "closet",
    "chimney_breast",
    "pilaster",
    "column",
    "partial_wall",
    "counter",
    "island",
    "bathtub",
    "shower",
    "built_in",
    "stairs",
)
#: Built-in parts that are the building's structure: full height, in the room's wall
#: finish, on the map.
STRUCTURE_KINDS: tuple[str, ...] = ("notch", "chimney_breast", "pilaster", "column", "partial_wall")
#: Built-in parts that are fixtures: objects in the scene, not on the map (House3D's maps
#: show SUNCG's walls, not its objects).
FIXTURE_KINDS: tuple[str, ...] = tuple(
    k for k in WALL_KINDS if k != "wall" and k not in STRUCTURE_KINDS
)
#: The kinds of wall a map shows.
MAP_KINDS: tuple[str, ...] = ("wall", *STRUCTURE_KINDS)

#: Procedural texture patterns that ``scene`` knows how to draw.
TEXTURES: tuple[str, ...] = ("plain", "noise", "stripes", "checker", "planks", "tiles")


@dataclass(frozen=True)
class Rect:
    """An axis-aligned rectangle [x0, x1] x [y0, y1], metres."""

    x0: float
    y0: float
    x1: float
    y1: float

    def __post_init__(self) -> None:
        if not (self.x0 < self.x1 and self.y0 < self.y1):
            raise ConfigError(f"Rect needs x0 < x1 and y0 < y1, got {self}")

    @property
    def width(self) -> float:
        """Extent along x, metres."""
        return self.x1 - self.x0

    @property
    def height(self) -> float:
        """Extent along y, metres."""
        return self.y1 - self.y0

    @property
    def area(self) -> float:
        """Area, square metres."""
        return self.width * self.height

    @property
    def center(self) -> tuple[float, float]:
        """Centre (x, y), metres."""
        return (0.5 * (self.x0 + self.x1), 0.5 * (self.y0 + self.y1))

    def contains(self, x: float, y: float, margin: float = 0.0) -> bool:
        """Whether (x, y) lies inside the rectangle shrunk by ``margin`` on every side."""
        return (
            self.x0 + margin <= x <= self.x1 - margin and self.y0 + margin <= y <= self.y1 - margin
        )

    def intersects(self, other: Rect, margin: float = 0.0) -> bool:
        """Whether the interiors overlap once ``self`` is grown by ``margin`` on every side."""
        return (
            self.x0 - margin < other.x1
            and other.x0 < self.x1 + margin
            and self.y0 - margin < other.y1
            and other.y0 < self.y1 + margin
        )

    def expanded(self, margin: float) -> Rect:
        """The rectangle grown by ``margin`` (negative shrinks) on every side."""
        return Rect(self.x0 - margin, self.y0 - margin, self.x1 + margin, self.y1 + margin)


@dataclass(frozen=True)
class Surface:
    """How a surface looks: base colour (r, g, b in [0, 1]) times a procedural texture.

    ``texture`` is one of :data:`TEXTURES`; ``texture_seed`` makes the pattern's
    randomness (noise, plank offsets) reproducible; ``scale`` is the pattern's
    period in metres.
    """

    color: tuple[float, float, float]
    texture: str = "plain"
    texture_seed: int = 0
    scale: float = 0.5

    def __post_init__(self) -> None:
        if self.texture not in TEXTURES:
            raise ConfigError(f"Surface.texture must be one of {TEXTURES}, got {self.texture!r}")


@dataclass(frozen=True)
class Light:
    """A room's lighting in the renderer: light ``color`` (r, g, b in [0, 1.2]) and the
    ambient and diffuse coefficients of its shading."""

    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    ambient: float = 0.55
    diffuse: float = 0.45


@dataclass(frozen=True)
class Room:
    """A room: its floor ``rect`` (walls of other kinds may stand in it, see
    :class:`Wall`), a category from :data:`ROOM_CATEGORIES`, its floor look and light."""

    id: int
    category: str
    rect: Rect
    floor: Surface
    light: Light = field(default_factory=Light)

    def __post_init__(self) -> None:
        if self.category not in ROOM_CATEGORIES:
            raise ConfigError(
                f"Room.category must be one of {ROOM_CATEGORIES}, got {self.category!r}"
            )


@dataclass(frozen=True)
class Wall:
    """A solid box on the floor, ``height`` metres tall, on the map.

    ``exterior`` for the outer shell; ``kind`` from :data:`WALL_KINDS` (``wall`` for the
    house's walls, else a built-in part standing in room ``room``).
    """

    rect: Rect
    height: float
    surface: Surface
    exterior: bool = False
    kind: str = "wall"
    room: int = -1

    def __post_init__(self) -> None:
        if self.kind not in WALL_KINDS:
            raise ConfigError(f"Wall.kind must be one of {WALL_KINDS}, got {self.kind!r}")

    @property
    def on_map(self) -> bool:
        """Whether the map shows this wall: the house's walls and its structure, not a
        fixture (:data:`MAP_KINDS`)."""
        return self.kind in MAP_KINDS


@dataclass(frozen=True)
class Door:
    """An opening through a wall connecting rooms ``rooms[0]`` and ``rooms[1]``.

    ``rect`` spans the wall's thickness; ``width`` is the clear opening, metres.
    """

    rect: Rect
    rooms: tuple[int, int]

    @property
    def width(self) -> float:
        """Clear opening along the wall, metres."""
        return max(self.rect.width, self.rect.height)


@dataclass(frozen=True)
class Box3:
    """A solid box [x0, x1] x [y0, y1] x [z0, z1], metres, with its colour (r, g, b in [0, 1])
    and its texture (a faint ``noise`` unless set; see :class:`Surface`)."""

    x0: float
    y0: float
    z0: float
    x1: float
    y1: float
    z1: float
    color: tuple[float, float, float]
    texture: str = "noise"
    texture_seed: int = 0
    scale: float = 0.5

    @property
    def surface(self) -> Surface:
        """The box's look as a :class:`Surface`."""
        return Surface(self.color, self.texture, self.texture_seed, self.scale)

    @property
    def footprint(self) -> Rect:
        """The box's footprint on the floor."""
        return Rect(self.x0, self.y0, self.x1, self.y1)


@dataclass(frozen=True)
class Furniture:
    """A piece of furniture made of one or more boxes (a table: a top and four legs).

    ``footprint`` bounds every part on the floor: the robot treats it as solid. The
    plan's ``details`` are of this type too (a window: pane, frame bars and sill).
    """

    kind: str
    room: int
    parts: tuple[Box3, ...]

    @property
    def footprint(self) -> Rect:
        """Bounding rectangle of every part, metres."""
        return Rect(
            min(p.x0 for p in self.parts),
            min(p.y0 for p in self.parts),
            max(p.x1 for p in self.parts),
            max(p.y1 for p in self.parts),
        )

    @property
    def height(self) -> float:
        """Top of the highest part, metres."""
        return max(p.z1 for p in self.parts)


@dataclass(frozen=True)
class FloorPlan:
    """A whole house. ``outline`` is the building's footprint as a union of rectangles.

    ``bounds`` encloses everything, exterior walls included; ``seed`` is the seed
    it was generated from; ``details`` are the wall details that only the sensors
    see (see the module docstring), ``light_direction`` the direction towards the
    light (3,) for the renderer's shading.
    """

    outline: tuple[Rect, ...]
    rooms: tuple[Room, ...]
    walls: tuple[Wall, ...]
    doors: tuple[Door, ...]
    furniture: tuple[Furniture, ...] = ()
    ceiling: Surface = field(default_factory=lambda: Surface((0.9, 0.9, 0.9)))
    wall_height: float = 2.5
    seed: int = 0
    details: tuple[Furniture, ...] = ()
    light_direction: tuple[float, float, float] = (0.4, 0.3, 1.0)

    @property
    def bounds(self) -> Rect:
        """Bounding rectangle of the outline and every wall, metres."""
        rects = list(self.outline) + [w.rect for w in self.walls]
        return Rect(
            min(r.x0 for r in rects),
            min(r.y0 for r in rects),
            max(r.x1 for r in rects),
            max(r.y1 for r in rects),
        )

    @property
    def building_area(self) -> float:
        """Area of the building's outline, square metres (its rectangles do not overlap)."""
        return sum(r.area for r in self.outline)

    @property
    def mean_room_area(self) -> float:
        """Mean free floor area of a room, square metres."""
        return sum(r.rect.area for r in self.rooms) / max(len(self.rooms), 1)

    @property
    def room_graph(self) -> dict[int, set[int]]:
        """Adjacency of the rooms through doors: room id -> ids of the rooms one door away
        (a new dict on each call, so the caller may change it)."""
        graph: dict[int, set[int]] = {r.id: set() for r in self.rooms}
        for d in self.doors:
            a, b = d.rooms
            graph[a].add(b)
            graph[b].add(a)
        return graph

    def room(self, room_id: int) -> Room:
        """The room with id ``room_id``."""
        for r in self.rooms:
            if r.id == room_id:
                return r
        raise ConfigError(f"room_id: expected one of {[r.id for r in self.rooms]}, got {room_id}")

    def without_furniture(self) -> FloorPlan:
        """The house without its furniture and details (its fixtures kept)."""
        return replace(self, furniture=(), details=())

    def as_mapped(self) -> FloorPlan:
        """The house as the map shows it: its walls and structure only, no fixture, no
        furniture, no detail (the house LIDAR-W sees)."""
        return replace(self, walls=self.map_walls(), furniture=(), details=())

    def map_walls(self) -> tuple[Wall, ...]:
        """The walls the map shows (:attr:`Wall.on_map`)."""
        return tuple(w for w in self.walls if w.on_map)

    def built_ins(self, kinds: tuple[str, ...] | None = None) -> tuple[Wall, ...]:
        """The walls that stand inside rooms (kind other than ``wall``), of ``kinds`` if given."""
        return tuple(
            w for w in self.walls if w.kind != "wall" and (kinds is None or w.kind in kinds)
        )

    # -- serialization ---------------------------------------------------------------------
    def to_json(self) -> str:
        """A JSON string that :meth:`from_json` turns back into an equal plan."""
        return json.dumps(asdict(self), separators=(",", ":"), sort_keys=True)

    @staticmethod
    def from_json(text: str) -> FloorPlan:
        """Parse :meth:`to_json`'s output."""
        d: dict[str, Any] = json.loads(text)

        def surface(s: dict) -> Surface:
            return Surface(tuple(s["color"]), s["texture"], s["texture_seed"], s["scale"])

        def rect(r: dict) -> Rect:
            return Rect(r["x0"], r["y0"], r["x1"], r["y1"])

        def box(p: dict) -> Box3:
            return Box3(
                p["x0"], p["y0"], p["z0"], p["x1"], p["y1"], p["z1"], tuple(p["color"]),
                p.get("texture", "noise"), p.get("texture_seed", 0), p.get("scale", 0.5),
            )  # fmt: skip

        def pieces(items: list[dict]) -> tuple[Furniture, ...]:
            return tuple(
                Furniture(f["kind"], f["room"], tuple(box(p) for p in f["parts"])) for f in items
            )

        def light(li: dict | None) -> Light:
            return (
                Light() if li is None else Light(tuple(li["color"]), li["ambient"], li["diffuse"])
            )

        return FloorPlan(
            outline=tuple(rect(r) for r in d["outline"]),
            rooms=tuple(
                Room(
                    r["id"],
                    r["category"],
                    rect(r["rect"]),
                    surface(r["floor"]),
                    light(r.get("light")),
                )
                for r in d["rooms"]
            ),  # fmt: skip
            walls=tuple(
                Wall(
                    rect(w["rect"]),
                    w["height"],
                    surface(w["surface"]),
                    w["exterior"],
                    w.get("kind", "wall"),
                    w.get("room", -1),
                )
                for w in d["walls"]
            ),  # fmt: skip
            doors=tuple(Door(rect(o["rect"]), tuple(o["rooms"])) for o in d["doors"]),
            furniture=pieces(d["furniture"]),
            ceiling=surface(d["ceiling"]),
            wall_height=d["wall_height"],
            seed=d["seed"],
            details=pieces(d.get("details", [])),
            light_direction=tuple(d.get("light_direction", (0.4, 0.3, 1.0))),
        )
