"""Furnish a floor plan by room type; the furniture is seen by the sensors, not shown on the map.

Each room category has a recipe (:data:`RECIPES`): pieces with a probability, a
count and a placement rule: against a wall, in a corner, free in the room, or
relative to a piece already placed (nightstands beside the bed, a sofa facing the
TV stand across the room, a coffee table in front of the sofa, armchairs at the
coffee table's ends, chairs around a table). Rooms also get filler pieces
(:data:`FILLERS`), on average one per ``filler_area`` of floor beyond
``recipe_area``. Many pieces have a place in the open as well as one at a wall
(:attr:`PlacementRule.open_place`): ``openness`` is how often they take it, and
``density`` scales the optional pieces and the fillers. A piece is a few
axis-aligned boxes (:class:`~pfnets.world.plan.Box3`) built in a local frame (u
along the wall it backs onto, v away from it, z up) and turned to face into the
room, so tables and chairs stand on legs that a LIDAR at 0.35 m sees as legs only.

A candidate pose is kept only if the piece lies inside its room, keeps
``spacing`` from the other pieces, stays out of every door's clearance zone
(``door_clearance`` deep on both sides of the opening), and leaves the free
space of a robot of ``robot_radius`` (on a conservative ``check_resolution``
grid, :class:`~pfnets.world.house_maps.ClearanceGrid`) as connected as it was, with
every door passable and every room keeping ``min_free_fraction`` of its empty
free area. Otherwise another pose is tried, and after ``attempts`` the piece goes
to its rule's next placement or is dropped: furniture can never cut a room off.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from scipy import ndimage

from pfnets.errors import ConfigError
from pfnets.world.house_maps import ROBOT_RADIUS, ClearanceGrid, MapConfig
from pfnets.world.plan import Box3, FloorPlan, Furniture, Rect, Room

__all__ = [
    "FurnitureConfig",
    "furnish",
    "stage_rng",
    "RECIPES",
    "FILLERS",
    "KINDS",
    "PlacementRule",
    "FreeSpaceCheck",
    "door_zones",
    "place_piece",
]

#: Spawn key of the furniture's random stream, SeedSequence((seed, key)): the layout uses
#: the seed itself, and a key of its own keeps these draws apart from any other stage's
#: (the trajectory generator uses key 1).
_FURNITURE_STREAM = 0x6675726E  # "furn"

Color = tuple[float, float, float]
Palette = tuple[Color, ...]
Rng = np.random.Generator
#: A part in the piece's local frame: (u0, v0, z0, u1, v1, z1, colour), metres.
_Part = tuple[float, float, float, float, float, float, Color]


@dataclass(frozen=True)
class FurnitureConfig:
    """Knobs of :func:`furnish`. Lengths in metres."""

    #: The robot whose free space must stay connected, and the grid it is checked on.
    robot_radius: float = ROBOT_RADIUS
    check_resolution: float = 0.05
    #: Keep-out zone in front of each door (both sides), and beyond its jambs.
    door_clearance: float = 0.6
    door_side_clearance: float = 0.15
    #: Each room keeps at least this share of its unfurnished free area.
    min_free_fraction: float = 0.5
    #: Gap between a piece and the wall it stands against.
    wall_gap_range: tuple[float, float] = (0.01, 0.05)
    #: Least gap between two pieces.
    spacing: float = 0.03
    #: Least distance from the walls of a piece placed freely in a room (unless its
    #: rule sets a ``distance``).
    free_margin: float = 0.3
    #: Scales the probability of every optional piece and the number of fillers
    #: (0: only the certain ones); the expected number of pieces grows with it. 1.6 is
    #: gen5's, calibrated on validation houses (``results/classical/gen5-calibration``):
    #: about 15 objects a room, as SUNCG's ~14, and the tuned beam PF one-room on the
    #: LIDAR at the paper's 25 % (30 % of 100 valid trajectories).
    density: float = 1.6
    #: Probability that a piece with a place in the open (``PlacementRule.open_place``)
    #: tries it before its place at the wall: 0 keeps those at the walls, 1 puts all of
    #: them in the open where they fit.
    openness: float = 0.8
    #: Rooms get on average ``density`` filler pieces per ``filler_area`` m^2 beyond
    #: ``recipe_area`` (the fraction by chance).
    recipe_area: float = 12.0
    filler_area: float = 4.5
    #: Poses tried per piece before it is dropped.
    attempts: int = 10

    def __post_init__(self) -> None:
        if self.robot_radius < 0 or self.check_resolution <= 0:
            raise ConfigError(
                "FurnitureConfig needs robot_radius >= 0 and check_resolution > 0, got "
                f"{self.robot_radius} and {self.check_resolution}"
            )
        if not 0.0 <= self.min_free_fraction <= 1.0:
            raise ConfigError(
                f"FurnitureConfig.min_free_fraction must be in [0, 1], got {self.min_free_fraction}"
            )
        if self.density < 0 or self.attempts < 1:
            raise ConfigError(
                f"FurnitureConfig needs density >= 0 and attempts >= 1, got {self.density}, "
                f"{self.attempts}"
            )
        if not 0.0 <= self.openness <= 1.0:
            raise ConfigError(f"FurnitureConfig.openness must be in [0, 1], got {self.openness}")
        if self.free_margin < 0 or self.filler_area <= 0:
            raise ConfigError(
                "FurnitureConfig needs free_margin >= 0 and filler_area > 0, got "
                f"{self.free_margin} and {self.filler_area}"
            )


# -- colours --------------------------------------------------------------------------------
_WOODS = ((0.55, 0.38, 0.24), (0.72, 0.55, 0.36), (0.40, 0.27, 0.17), (0.85, 0.72, 0.55))
_PAINTS = ((0.95, 0.95, 0.93), (0.20, 0.20, 0.22), (0.55, 0.57, 0.60), (0.70, 0.20, 0.18),
           (0.25, 0.40, 0.60), (0.85, 0.80, 0.65))  # fmt: skip
_FABRICS = ((0.35, 0.38, 0.45), (0.60, 0.30, 0.25), (0.40, 0.50, 0.35), (0.75, 0.70, 0.62),
            (0.25, 0.25, 0.28), (0.55, 0.45, 0.60))  # fmt: skip
_METAL = ((0.80, 0.80, 0.82), (0.30, 0.30, 0.32))
_CERAMIC = ((0.97, 0.97, 0.97), (0.90, 0.92, 0.95))
_GREENS = ((0.20, 0.45, 0.20), (0.30, 0.55, 0.25), (0.15, 0.35, 0.18))
_SCREEN = (0.05, 0.05, 0.06)
_CARDBOARD = ((0.70, 0.55, 0.38), (0.62, 0.48, 0.32))


def _color(rng: Rng, palette: Palette) -> Color:
    c = np.clip(np.asarray(palette[int(rng.integers(len(palette)))]) + rng.uniform(-0.05, 0.05, 3),
                0.0, 1.0)  # fmt: skip
    return (round(float(c[0]), 3), round(float(c[1]), 3), round(float(c[2]), 3))


# -- piece builders: parts in the local frame (u along the back wall, v outwards) -------------
# Each builder takes the width w (along the back wall), depth d (outwards) and total height
# h, metres, and returns parts inside [0, w] x [0, d] x [0, h] reaching exactly h.
def _legs(w: float, d: float, z1: float, size: float, inset: float, c: Color) -> list[_Part]:
    return [
        (u, v, 0.0, u + size, v + size, z1, c)
        for u in (inset, w - inset - size)
        for v in (inset, d - inset - size)
    ]


def _solid(rng: Rng, w: float, d: float, h: float, palette: Palette) -> list[_Part]:
    return [(0.0, 0.0, 0.0, w, d, h, _color(rng, palette))]


def _table(rng: Rng, w: float, d: float, h: float, palette: Palette) -> list[_Part]:
    c, t = _color(rng, palette), float(rng.uniform(0.03, 0.05))
    return [(0.0, 0.0, h - t, w, d, h, c)] + _legs(w, d, h - t, float(rng.uniform(0.04, 0.07)),
                                                   0.03, c)  # fmt: skip


def _chair(rng: Rng, w: float, d: float, h: float, palette: Palette) -> list[_Part]:
    c, seat = _color(rng, palette), float(rng.uniform(0.42, 0.47))
    return [(0.0, 0.0, seat - 0.04, w, d, seat, c), (0.0, 0.0, seat, w, 0.05, h, c)] + _legs(
        w, d, seat - 0.04, 0.035, 0.0, c
    )


def _bed(rng: Rng, w: float, d: float, h: float, palette: Palette) -> list[_Part]:
    frame, top = _color(rng, palette), float(rng.uniform(0.48, 0.6))
    sheet = _color(rng, _FABRICS + _CERAMIC)
    return [
        (0.0, 0.0, 0.0, w, d, 0.3, frame),
        (0.03, 0.06, 0.3, w - 0.03, d - 0.03, top, sheet),
        (0.0, 0.0, 0.0, w, 0.06, h, frame),
    ]


def _sofa(rng: Rng, w: float, d: float, h: float, palette: Palette) -> list[_Part]:
    c, arm = _color(rng, palette), min(0.18, 0.2 * w)
    return [
        (0.0, 0.0, 0.0, w, d, 0.42, c),
        (0.0, 0.0, 0.42, w, 0.22, h, c),
        (0.0, 0.22, 0.42, arm, d, 0.62, c),
        (w - arm, 0.22, 0.42, w, d, 0.62, c),
    ]


def _tv_stand(rng: Rng, w: float, d: float, h: float, palette: Palette) -> list[_Part]:
    base, tw = float(rng.uniform(0.4, 0.55)), float(rng.uniform(0.6, 0.95)) * w
    return [
        (0.0, 0.0, 0.0, w, d, base, _color(rng, palette)),
        (0.5 * (w - tw), 0.5 * d - 0.03, base, 0.5 * (w + tw), 0.5 * d + 0.03, h, _SCREEN),
    ]


def _shelf(rng: Rng, w: float, d: float, h: float, palette: Palette) -> list[_Part]:
    c, t = _color(rng, palette), 0.02
    n = int(rng.integers(3, 6))
    boards = [(t, 0.0, z, w - t, d, z + t, c) for z in np.linspace(0.05, h - t, n).tolist()]
    return [(0.0, 0.0, 0.0, w, t, h, c), (0.0, 0.0, 0.0, t, d, h, c),
            (w - t, 0.0, 0.0, w, d, h, c)] + boards  # fmt: skip


def _counter(rng: Rng, w: float, d: float, h: float, palette: Palette) -> list[_Part]:
    top = _color(rng, _PAINTS + ((0.15, 0.15, 0.15),))
    body = _color(rng, palette)
    return [(0.0, 0.0, 0.0, w, d - 0.03, h - 0.04, body), (0.0, 0.0, h - 0.04, w, d, h, top)]


def _toilet(rng: Rng, w: float, d: float, h: float, palette: Palette) -> list[_Part]:
    c = _color(rng, palette)
    return [(0.1 * w, 0.2, 0.0, 0.9 * w, d, 0.4, c), (0.0, 0.0, 0.0, w, 0.2, h, c)]


def _plant(rng: Rng, w: float, d: float, h: float, palette: Palette) -> list[_Part]:
    pot = float(rng.uniform(0.25, 0.4))
    return [
        (0.2 * w, 0.2 * d, 0.0, 0.8 * w, 0.8 * d, pot, _color(rng, _PAINTS)),
        (0.0, 0.0, pot, w, d, h, _color(rng, _GREENS)),
    ]


def _boxes(rng: Rng, w: float, d: float, h: float, palette: Palette) -> list[_Part]:
    n = int(rng.integers(1, 4))
    zs = np.linspace(0.0, h, n + 1).tolist()
    parts = []
    for k in range(n):
        s = 0.06 * k  # smaller boxes on top
        parts.append((s, s, zs[k], w - s, d - s, zs[k + 1], _color(rng, palette)))
    return parts


def _coat_rack(rng: Rng, w: float, d: float, h: float, palette: Palette) -> list[_Part]:
    c, r = _color(rng, palette), 0.02
    return [
        (0.0, 0.0, 0.0, w, d, 0.04, c),
        (0.5 * w - r, 0.5 * d - r, 0.04, 0.5 * w + r, 0.5 * d + r, h, c),
        (0.15 * w, 0.15 * d, h - 0.25, 0.85 * w, 0.85 * d, h - 0.2, c),
    ]


def _floor_lamp(rng: Rng, w: float, d: float, h: float, palette: Palette) -> list[_Part]:
    # A base plate, a thin pole and a shade at the top: the LIDAR sees only the pole.
    c, r = _color(rng, palette), 0.015
    shade = float(rng.uniform(0.25, 0.35))
    return [
        (0.15 * w, 0.15 * d, 0.0, 0.85 * w, 0.85 * d, 0.03, c),
        (0.5 * w - r, 0.5 * d - r, 0.03, 0.5 * w + r, 0.5 * d + r, h - shade, c),
        (0.0, 0.0, h - shade, w, d, h, _color(rng, _CERAMIC + _FABRICS[3:4])),
    ]


@dataclass(frozen=True)
class _Kind:
    """A kind of furniture: builder and size ranges (width along the wall, depth, height)."""

    build: Callable[[Rng, float, float, float, Palette], list[_Part]]
    width: tuple[float, float]
    depth: tuple[float, float]
    height: tuple[float, float]
    palette: Palette


#: Every kind of furniture with its size ranges, metres (all 0.3-2.2 m tall).
KINDS: dict[str, _Kind] = {
    "bed": _Kind(_bed, (1.0, 1.8), (1.9, 2.1), (0.9, 1.2), _WOODS + _PAINTS),
    "nightstand": _Kind(_solid, (0.4, 0.55), (0.35, 0.45), (0.45, 0.6), _WOODS + _PAINTS),
    "wardrobe": _Kind(_solid, (0.8, 2.0), (0.55, 0.65), (1.8, 2.2), _WOODS + _PAINTS),
    "dresser": _Kind(_solid, (0.8, 1.4), (0.45, 0.55), (0.75, 1.0), _WOODS + _PAINTS),
    "desk": _Kind(_table, (1.0, 1.6), (0.6, 0.8), (0.72, 0.78), _WOODS + _PAINTS),
    "chair": _Kind(_chair, (0.42, 0.5), (0.42, 0.5), (0.8, 1.0), _WOODS + _PAINTS + _METAL),
    "counter": _Kind(_counter, (1.2, 3.0), (0.6, 0.65), (0.88, 0.92), _PAINTS + _WOODS),
    "fridge": _Kind(_solid, (0.6, 0.9), (0.6, 0.75), (1.6, 2.0), _METAL + _CERAMIC),
    "table": _Kind(_table, (0.8, 1.4), (0.7, 0.9), (0.72, 0.76), _WOODS + _PAINTS),
    "tall_cabinet": _Kind(_solid, (0.5, 1.0), (0.4, 0.6), (1.8, 2.2), _PAINTS + _WOODS),
    "sofa": _Kind(_sofa, (1.6, 2.6), (0.8, 1.0), (0.75, 0.95), _FABRICS),
    "armchair": _Kind(_sofa, (0.7, 0.9), (0.7, 0.9), (0.7, 0.95), _FABRICS),
    "coffee_table": _Kind(_table, (0.8, 1.3), (0.5, 0.8), (0.35, 0.48), _WOODS + _PAINTS),
    "side_table": _Kind(_table, (0.4, 0.6), (0.4, 0.6), (0.5, 0.6), _WOODS + _PAINTS),
    "tv_stand": _Kind(_tv_stand, (1.0, 2.0), (0.35, 0.5), (1.0, 1.4), _WOODS + _PAINTS),
    "bookshelf": _Kind(_shelf, (0.6, 1.2), (0.28, 0.4), (1.4, 2.2), _WOODS + _PAINTS),
    "plant": _Kind(_plant, (0.3, 0.5), (0.3, 0.5), (0.6, 1.6), _GREENS),
    "dining_table": _Kind(_table, (1.2, 2.2), (0.8, 1.1), (0.72, 0.76), _WOODS + _PAINTS),
    "sideboard": _Kind(_solid, (1.2, 2.0), (0.4, 0.5), (0.8, 1.0), _WOODS + _PAINTS),
    "bathtub": _Kind(_solid, (1.5, 1.8), (0.7, 0.8), (0.5, 0.6), _CERAMIC),
    "toilet": _Kind(_toilet, (0.38, 0.45), (0.6, 0.75), (0.75, 0.85), _CERAMIC),
    "sink_cabinet": _Kind(_counter, (0.6, 1.2), (0.45, 0.55), (0.82, 0.9), _PAINTS + _WOODS),
    "cabinet": _Kind(_solid, (0.5, 1.0), (0.35, 0.5), (0.6, 1.2), _PAINTS + _WOODS),
    "rack": _Kind(_shelf, (0.8, 1.8), (0.4, 0.6), (1.5, 2.2), _METAL + _WOODS),
    "boxes": _Kind(_boxes, (0.4, 0.8), (0.3, 0.6), (0.3, 1.0), _CARDBOARD),
    "console": _Kind(_table, (0.8, 1.2), (0.3, 0.4), (0.75, 0.9), _WOODS + _PAINTS),
    "coat_rack": _Kind(_coat_rack, (0.35, 0.5), (0.35, 0.5), (1.7, 1.9), _WOODS + _METAL),
    "ottoman": _Kind(_solid, (0.5, 0.9), (0.5, 0.9), (0.4, 0.45), _FABRICS),
    "floor_lamp": _Kind(_floor_lamp, (0.3, 0.45), (0.3, 0.45), (1.4, 1.8), _METAL + _WOODS),
    "bench": _Kind(_table, (0.9, 1.5), (0.35, 0.45), (0.42, 0.5), _WOODS + _PAINTS),
}


@dataclass(frozen=True)
class PlacementRule:
    """One line of a recipe: ``count`` pieces of ``kind``, each with ``probability``.

    ``place``: 'wall', 'corner', 'free', or, relative to the last placed piece of kind
    ``anchor`` in the room, 'beside' (next to it, backs aligned), 'front' (in front of
    it, facing it: a chair at a desk), 'facing' (across the floor, facing it: a sofa
    facing the TV stand), 'ends' (at one of its two ends, turned to face it: an
    armchair at a coffee table) or 'around' (on any side, facing it: chairs round a
    table).

    ``distance`` (metres, a range drawn from; (0, 0): the defaults) is the gap
    between the anchor's front and the piece's front for 'front' and 'facing', the
    gap to the anchor for 'ends', and the least distance from the walls for 'free'.
    ``open_place``, if set, is tried first with probability
    :attr:`FurnitureConfig.openness` (a place in the open), then ``place``, then
    ``fallback`` (a sofa that cannot face the TV goes against a wall). The rule
    applies only in rooms of at least ``min_area`` m^2, and each piece it places
    brings the rules of its ``group`` with it (chairs round a filler table).
    """

    kind: str
    probability: float = 1.0
    count: tuple[int, int] = (1, 1)
    place: str = "wall"
    anchor: str = ""
    distance: tuple[float, float] = (0.0, 0.0)
    open_place: str = ""
    fallback: str = ""
    min_area: float = 0.0
    group: tuple[PlacementRule, ...] = ()


# A short name for the recipe tables below.
_Item = PlacementRule

#: Chairs round a filler table (a meeting table in a large office).
_CHAIRS_2_4 = (_Item("chair", 1.0, (2, 4), "around", "table"),)

#: What goes into a room of each category, in placement order: anchors before the
#: pieces placed relative to them.
RECIPES: dict[str, tuple[PlacementRule, ...]] = {
    "bedroom": (
        _Item("bed"),  # its back is the headboard: against a wall, the rest in the room
        _Item("nightstand", 0.9, (1, 2), "beside", "bed"),
        _Item("bench", 0.5, (1, 1), "front", "bed", distance=(0.05, 0.25)),
        _Item("wardrobe", 0.65),
        _Item("dresser", 0.55),
        _Item("desk", 0.4, open_place="free", distance=(0.7, 1.1)),
        _Item("chair", 1.0, (1, 1), "front", "desk"),
        _Item("armchair", 0.4, (1, 1), "corner", open_place="free"),
        _Item("floor_lamp", 0.4, (1, 1), "corner", "armchair", open_place="beside"),
        _Item("bookshelf", 0.35),
        _Item("plant", 0.45, (1, 1), "corner", open_place="free"),
        _Item("ottoman", 0.3, (1, 1), "wall", open_place="free"),
        _Item("boxes", 0.15, (1, 1), "corner", open_place="free"),
    ),
    "kitchen": (
        _Item("fridge"),
        _Item("tall_cabinet", 0.5),
        _Item("table", 0.75, (1, 1), "free", distance=(0.7, 1.0)),
        _Item("chair", 1.0, (2, 4), "around", "table"),
        _Item("plant", 0.3, (1, 1), "corner", open_place="free"),
        _Item("boxes", 0.3, (1, 1), "corner"),
    ),
    "living_room": (
        _Item("tv_stand", 0.9),
        _Item("sofa", 1.0, (1, 1), "facing", "tv_stand", (1.8, 3.0), fallback="wall"),
        _Item("coffee_table", 0.9, (1, 1), "front", "sofa", (0.35, 0.5)),
        _Item("armchair", 0.8, (1, 2), "corner", "coffee_table", (0.25, 0.5), "ends"),
        _Item("side_table", 0.5, (1, 2), "beside", "sofa"),
        _Item("floor_lamp", 0.5, (1, 1), "corner", "sofa", open_place="beside"),
        _Item("ottoman", 0.35, (1, 1), "wall", open_place="free"),
        _Item("bookshelf", 0.7, (1, 2)),
        _Item("plant", 0.6, (1, 2), "corner", open_place="free"),
        # A large living room has a dining corner, in the open.
        _Item("dining_table", 0.5, (1, 1), "free", distance=(0.8, 1.2), min_area=40.0),
        _Item("chair", 1.0, (4, 6), "around", "dining_table"),
    ),
    "dining_room": (
        _Item("dining_table", 1.0, (1, 1), "free", distance=(0.8, 1.3)),
        _Item("chair", 1.0, (4, 6), "around", "dining_table"),
        _Item("sideboard", 0.7),
        _Item("cabinet", 0.3),
        _Item("floor_lamp", 0.3, (1, 1), "corner"),
        _Item("bookshelf", 0.3),
        _Item("plant", 0.5, (1, 2), "corner", open_place="free"),
    ),
    "office": (
        # The desk's free margin leaves room for the chair in front of it.
        _Item("desk", 1.0, open_place="free", distance=(0.7, 1.1)),
        _Item("chair", 1.0, (1, 1), "front", "desk"),
        _Item("bookshelf", 0.9, (1, 2)),
        _Item("cabinet", 0.5),
        _Item("armchair", 0.35, (1, 1), "corner", open_place="free"),
        _Item("floor_lamp", 0.3, (1, 1), "corner", "armchair", open_place="beside"),
        _Item("plant", 0.4, (1, 1), "corner", open_place="free"),
        _Item("boxes", 0.25, (1, 2), "corner"),
    ),
    "bathroom": (
        _Item("toilet"),
        _Item("sink_cabinet"),
        _Item("cabinet", 0.3),
        _Item("boxes", 0.3, (1, 1), "corner"),  # a laundry basket
        _Item("plant", 0.2, (1, 1), "corner"),
    ),
    "storage": (
        _Item("rack", 1.0, (1, 3)),
        _Item("boxes", 0.8, (1, 4), "corner", open_place="free"),
        _Item("cabinet", 0.3),
    ),
    "hallway": (
        _Item("console", 0.5),
        _Item("coat_rack", 0.4, (1, 1), "corner"),
        _Item("bench", 0.3),
        _Item("plant", 0.3, (1, 1), "corner"),
        _Item("cabinet", 0.2),
    ),
}


#: Extra pieces, drawn at random: on average ``density`` per ``filler_area`` m^2 of floor
#: beyond the first ``recipe_area`` m^2. Hallways keep theirs at the walls (they are
#: passages); elsewhere many stand in the open.
FILLERS: dict[str, tuple[PlacementRule, ...]] = {
    "bedroom": (_Item("dresser"), _Item("bookshelf"), _Item("cabinet"),
                _Item("plant", place="corner", open_place="free"),
                _Item("armchair", place="corner", open_place="free"),
                _Item("ottoman", open_place="free"),
                _Item("floor_lamp", place="corner", anchor="armchair", open_place="beside"),
                _Item("boxes", place="corner", open_place="free")),
    "kitchen": (_Item("tall_cabinet"), _Item("cabinet"),
                _Item("plant", place="corner", open_place="free"),
                _Item("boxes", place="corner", open_place="free")),
    "living_room": (_Item("armchair", place="corner", open_place="free"), _Item("bookshelf"),
                    _Item("sideboard"), _Item("plant", place="corner", open_place="free"),
                    _Item("side_table", open_place="free"), _Item("cabinet"),
                    _Item("ottoman", open_place="free"),
                    _Item("floor_lamp", place="corner", anchor="armchair", open_place="beside")),
    "dining_room": (_Item("sideboard"), _Item("cabinet"), _Item("bookshelf"),
                    _Item("plant", place="corner", open_place="free"),
                    _Item("floor_lamp", place="corner", anchor="armchair", open_place="beside"),
                    _Item("armchair", place="corner", open_place="free")),
    "office": (_Item("bookshelf"), _Item("cabinet"),
               _Item("plant", place="corner", open_place="free"),
               _Item("armchair", place="corner", open_place="free"),
               _Item("boxes", place="corner", open_place="free"),
               _Item("table", place="free", distance=(0.7, 1.0), min_area=25.0,
                     group=_CHAIRS_2_4)),
    "bathroom": (_Item("cabinet"), _Item("plant", place="corner")),
    "storage": (_Item("rack"), _Item("boxes", place="corner"), _Item("boxes", place="free")),
    "hallway": (_Item("console"), _Item("plant", place="corner"), _Item("cabinet"),
                _Item("bench")),
}  # fmt: skip


# -- poses ----------------------------------------------------------------------------------
#: Facing directions: 0 +y (backs onto the room's y0 wall), 1 -x (x1 wall), 2 -y (y1), 3 +x (x0).
_FACINGS = 4


def _footprint(x: float, y: float, w: float, d: float, facing: int) -> Rect:
    """Footprint whose lower-left corner is (x, y) of a w x d piece turned to ``facing``."""
    return Rect(x, y, x + w, y + d) if facing % 2 == 0 else Rect(x, y, x + d, y + w)


def _to_world(parts: list[_Part], fp: Rect, facing: int) -> tuple[Box3, ...]:
    """Parts from the local frame (u along the back, v outwards) into footprint ``fp``."""
    boxes = []
    for u0, v0, z0, u1, v1, z1, c in parts:
        if facing == 0:  # back on y0: u -> +x, v -> +y
            x0, x1, y0, y1 = fp.x0 + u0, fp.x0 + u1, fp.y0 + v0, fp.y0 + v1
        elif facing == 2:  # back on y1: u -> -x, v -> -y
            x0, x1, y0, y1 = fp.x1 - u1, fp.x1 - u0, fp.y1 - v1, fp.y1 - v0
        elif facing == 3:  # back on x0: u -> -y, v -> +x
            x0, x1, y0, y1 = fp.x0 + v0, fp.x0 + v1, fp.y1 - u1, fp.y1 - u0
        else:  # back on x1: u -> +y, v -> -x
            x0, x1, y0, y1 = fp.x1 - v1, fp.x1 - v0, fp.y0 + u0, fp.y0 + u1
        x0, y0, z0, x1, y1, z1 = (round(float(t), 4) for t in (x0, y0, z0, x1, y1, z1))
        boxes.append(Box3(x0, y0, z0, x1, y1, z1, c))
    return tuple(boxes)


def _against_wall(
    rng: np.random.Generator, room: Rect, w: float, d: float, facing: int, gap: float,
    corner: bool,
) -> Rect | None:  # fmt: skip
    """A footprint backing onto the wall of ``facing``, anywhere along it or in a corner."""
    fw, fd = (w, d) if facing % 2 == 0 else (d, w)
    along = (room.x0, room.x1 - fw) if facing % 2 == 0 else (room.y0, room.y1 - fd)
    if along[1] < along[0]:
        return None
    if corner:
        s = along[0] + gap if rng.random() < 0.5 else along[1] - gap
    else:
        s = float(rng.uniform(*along))
    if facing == 0:
        return Rect(s, room.y0 + gap, s + fw, room.y0 + gap + fd)
    if facing == 2:
        return Rect(s, room.y1 - gap - fd, s + fw, room.y1 - gap)
    if facing == 3:
        return Rect(room.x0 + gap, s, room.x0 + gap + fw, s + fd)
    return Rect(room.x1 - gap - fw, s, room.x1 - gap, s + fd)


def _beside(rng: Rng, w: float, d: float, a: Rect, af: int, gap: float) -> tuple[Rect, int]:
    """Next to the anchor ``a`` on a random side, facing as it does, backs aligned."""
    side = 1 if rng.random() < 0.5 else -1
    if af % 2 == 0:
        x = a.x1 + gap if side > 0 else a.x0 - gap - w
        y = a.y0 if af == 0 else a.y1 - d
        return _footprint(x, y, w, d, af), af
    y = a.y1 + gap if side > 0 else a.y0 - gap - w
    x = a.x1 - d if af == 1 else a.x0
    return _footprint(x, y, w, d, af), af


def _in_front(w: float, d: float, a: Rect, af: int, gap: float, offset: float) -> tuple[Rect, int]:
    """Facing the anchor ``a``, its front ``gap`` from the anchor's front, centred on the
    anchor but for ``offset`` along it (metres)."""
    facing = (af + 2) % _FACINGS
    cx, cy = a.center[0] + offset, a.center[1] + offset  # only the one along counts
    if af == 0:
        return Rect(cx - w / 2, a.y1 + gap, cx + w / 2, a.y1 + gap + d), facing
    if af == 2:
        return Rect(cx - w / 2, a.y0 - gap - d, cx + w / 2, a.y0 - gap), facing
    if af == 3:
        return Rect(a.x1 + gap, cy - w / 2, a.x1 + gap + d, cy + w / 2), facing
    return Rect(a.x0 - gap - d, cy - w / 2, a.x0 - gap, cy + w / 2), facing


def _at_end(
    rng: Rng, w: float, d: float, a: Rect, af: int, gap: float, offset: float
) -> tuple[Rect, int]:
    """At one end of the anchor ``a`` (along its back), ``gap`` from it, turned to face
    it, centred on it across but for ``offset`` (metres)."""
    side = 1 if rng.random() < 0.5 else -1
    if af % 2 == 0:  # the anchor's ends are its x0 and x1 sides; the piece faces along x
        y = a.center[1] + offset - w / 2
        x = a.x1 + gap if side > 0 else a.x0 - gap - d
        return Rect(x, y, x + d, y + w), 1 if side > 0 else 3
    x = a.center[0] + offset - w / 2
    y = a.y1 + gap if side > 0 else a.y0 - gap - d
    return Rect(x, y, x + w, y + d), 2 if side > 0 else 0


def _around(rng: Rng, w: float, d: float, a: Rect, gap: float) -> tuple[Rect, int]:
    """On a random side of the anchor ``a`` (a table), facing it, anywhere along that side."""
    side = int(rng.integers(_FACINGS))
    facing = side  # the chair on the table's y0 side faces +y (facing 0), and so on
    if side in (0, 2):
        x = float(rng.uniform(a.x0, max(a.x0, a.x1 - w)))
        y = a.y0 - gap - d if side == 0 else a.y1 + gap
        return Rect(x, y, x + w, y + d), facing
    y = float(rng.uniform(a.y0, max(a.y0, a.y1 - w)))
    x = a.x1 + gap if side == 1 else a.x0 - gap - d
    return Rect(x, y, x + d, y + w), facing


#: Largest random shift along the anchor of a piece placed 'facing' it, metres.
_FACING_OFFSET = 0.15


def _relative(
    rng: Rng, item: PlacementRule, w: float, d: float, anchor: tuple[Rect, int], gap: float
) -> tuple[Rect, int]:
    """Footprint and facing of a piece placed relative to the ``anchor`` piece
    (``item.place`` one of 'beside', 'front', 'facing', 'ends', 'around'); ``gap``
    (metres) unless ``item.distance`` sets it ('around' and 'beside' always use it)."""
    a, af = anchor
    if item.place == "beside":
        return _beside(rng, w, d, a, af, gap)
    if item.place == "around":
        return _around(rng, w, d, a, gap)
    if item.distance != (0.0, 0.0):
        gap = float(rng.uniform(*item.distance))
    if item.place == "front":
        return _in_front(w, d, a, af, gap, 0.0)
    offset = float(rng.uniform(-_FACING_OFFSET, _FACING_OFFSET))
    if item.place == "facing":
        return _in_front(w, d, a, af, gap, offset)
    if item.place == "ends":
        return _at_end(rng, w, d, a, af, gap, offset)
    raise ConfigError(f"PlacementRule.place {item.place!r} is not a known placement")


def _free(
    rng: Rng, item: PlacementRule, r: Rect, w: float, d: float, cfg: FurnitureConfig
) -> tuple[Rect, int] | None:
    """A footprint anywhere in room ``r`` at least the margin from its walls:
    ``item.distance`` drawn from, or ``cfg.free_margin``."""
    facing = int(rng.integers(_FACINGS))
    fw, fd = (w, d) if facing % 2 == 0 else (d, w)
    margin = cfg.free_margin
    if item.distance != (0.0, 0.0):
        margin = float(rng.uniform(*item.distance))
    m = min(margin, 0.5 * (r.width - fw), 0.5 * (r.height - fd))
    if m < 0:
        return None
    # When the piece fills the room exactly, rounding can put the upper bound a
    # hair below the lower one: the piece then goes at the lower bound.
    x0, y0 = r.x0 + m, r.y0 + m
    x = float(rng.uniform(x0, max(r.x1 - m - fw, x0)))
    y = float(rng.uniform(y0, max(r.y1 - m - fd, y0)))
    return Rect(x, y, x + fw, y + fd), facing


def _propose(
    rng: np.random.Generator, item: PlacementRule, room: Room, w: float, d: float,
    anchors: dict[str, tuple[Rect, int]], cfg: FurnitureConfig,
) -> tuple[Rect, int] | None:  # fmt: skip
    """A candidate (footprint, facing) for one piece, or None if the rule cannot apply."""
    r = room.rect
    gap = float(rng.uniform(*cfg.wall_gap_range))
    if item.place in ("wall", "corner"):
        # Longer walls are likelier, as in real rooms.
        lengths = np.array([r.width, r.height, r.width, r.height])
        facing = int(rng.choice(_FACINGS, p=lengths / lengths.sum()))
        fp = _against_wall(rng, r, w, d, facing, gap, item.place == "corner")
        return None if fp is None else (fp, facing)
    if item.place == "free":
        return _free(rng, item, r, w, d, cfg)
    if item.anchor not in anchors:
        return None
    return _relative(rng, item, w, d, anchors[item.anchor], gap + 0.02)


# -- the free-space check -------------------------------------------------------------------
class FreeSpaceCheck:
    """Accepts a footprint only if the robot's free space stays connected and roomy."""

    def __init__(self, plan: FloorPlan, cfg: FurnitureConfig) -> None:
        self.grid = ClearanceGrid(plan, cfg.robot_radius, cfg.check_resolution, MapConfig.margin)
        g = self.grid
        shape = g.blocked.shape
        self.room_index = np.full(shape, -1, np.int64)
        for k, room in enumerate(plan.rooms):
            self.room_index[g.cells(room.rect)] = k
        self.n_rooms = len(plan.rooms)
        self.door_cells = [
            (
                int((d.rect.center[1] - g.origin[1]) // g.resolution),
                int((d.rect.center[0] - g.origin[0]) // g.resolution),
            )
            for d in plan.doors
        ]
        free = ~g.blocked
        self.n_components = max(ndimage.label(free)[1], 1)
        self.free = self._per_room(free)
        self.min_free = cfg.min_free_fraction * self.free

    def _per_room(self, free: np.ndarray) -> np.ndarray:
        idx = self.room_index[free]
        return np.bincount(idx[idx >= 0], minlength=self.n_rooms).astype(float)

    def accepts(self, fp: Rect) -> bool:
        g = self.grid
        window, mask = g.footprint(fp)
        removed = mask & ~g.blocked[window]
        if not removed.any():
            return True
        rows, cols = window
        if any(
            rows.start <= v < rows.stop
            and cols.start <= u < cols.stop
            and removed[v - rows.start, u - cols.start]
            for v, u in self.door_cells
        ):
            return False  # a door would be blocked
        lost = self.room_index[window][removed]
        lost = np.bincount(lost[lost >= 0], minlength=self.n_rooms)
        if np.any(self.free - lost < self.min_free):
            return False
        # Local test first: if the free cells of the window (grown by a cell) stay one
        # component, every path through the piece's place can go round it, so nothing
        # is cut off. Only otherwise label the whole grid.
        h, w = g.blocked.shape
        r0, r1 = max(rows.start - 1, 0), min(rows.stop + 1, h)
        c0, c1 = max(cols.start - 1, 0), min(cols.stop + 1, w)
        local = ~g.blocked[r0:r1, c0:c1]
        local[rows.start - r0 : rows.stop - r0, cols.start - c0 : cols.stop - c0] &= ~mask
        if ndimage.label(local)[1] <= 1:
            return True
        free = g.free_with([fp])
        labels, n = ndimage.label(free)
        if n > self.n_components:
            return False
        # Every door still open and in one component with every other door.
        door_labels = {int(labels[v, u]) for v, u in self.door_cells}
        return not (0 in door_labels or len(door_labels) > 1)

    def add(self, fp: Rect) -> None:
        window, mask = self.grid.footprint(fp)
        removed = mask & ~self.grid.blocked[window]
        lost = self.room_index[window][removed]
        self.free = self.free - np.bincount(lost[lost >= 0], minlength=self.n_rooms)
        self.grid.block(fp)


def door_zones(plan: FloorPlan, cfg: FurnitureConfig) -> list[Rect]:
    """Keep-out rectangles: each door opening grown across the wall and past its jambs."""
    zones = []
    for d in plan.doors:
        r = d.rect
        across, along = cfg.door_clearance, cfg.door_side_clearance
        if r.width < r.height:  # opening in a wall that runs along y
            zones.append(Rect(r.x0 - across, r.y0 - along, r.x1 + across, r.y1 + along))
        else:
            zones.append(Rect(r.x0 - along, r.y0 - across, r.x1 + along, r.y1 + across))
    return zones


@dataclass
class _RoomFit:
    """What placing the pieces of one room needs and updates."""

    room: Room
    #: The last placed piece of each kind in the room: (footprint, facing).
    anchors: dict[str, tuple[Rect, int]]
    #: Footprints taken in the room (built-ins and pieces placed so far).
    in_room: list[Rect]
    zones: list[Rect]
    check: FreeSpaceCheck
    cfg: FurnitureConfig
    #: Every piece of the house placed so far (appended to).
    placed: list[Furniture]


def furnish(plan: FloorPlan, seed: int, config: FurnitureConfig = FurnitureConfig()) -> FloorPlan:
    """``plan`` with furniture chosen and placed by room category (replacing any it had).

    Args:
        plan: an (unfurnished) floor plan.
        seed: seed of the furniture's random stream (independent of the layout's).
        config: the knobs.

    Returns:
        A copy of ``plan`` whose ``furniture`` never enters a door's clearance zone,
        never disconnects the robot's free space and leaves every room at least
        ``min_free_fraction`` of its free floor.
    """
    cfg = config
    rng = stage_rng(seed, _FURNITURE_STREAM)
    empty = plan.without_furniture()
    check = FreeSpaceCheck(empty, cfg)
    zones = door_zones(empty, cfg)
    placed: list[Furniture] = []
    for room in empty.rooms:
        # What the fit-out built in this room (closets, counters...) is taken already.
        in_room = [w.rect for w in empty.built_ins() if w.room == room.id]
        fit = _RoomFit(room, {}, in_room, zones, check, cfg, placed)
        for item in _room_rules(rng, room, cfg):
            _furnish_rule(rng, item, fit)
    return replace(empty, furniture=tuple(placed))


def _room_rules(rng: Rng, room: Room, cfg: FurnitureConfig) -> tuple[PlacementRule, ...]:
    """The room's recipe and its fillers: ``density`` per ``filler_area`` m^2 beyond
    ``recipe_area`` on average, the fractional part by chance (so that the count
    grows smoothly with the room and with the density)."""
    fillers = FILLERS[room.category]
    expected = cfg.density * max(0.0, room.rect.area - cfg.recipe_area) / cfg.filler_area
    n_fill = int(expected) + int(rng.random() < expected - int(expected))
    extra = [fillers[int(k)] for k in rng.integers(len(fillers), size=n_fill)]
    return RECIPES[room.category] + tuple(extra)


def _furnish_rule(rng: Rng, item: PlacementRule, fit: _RoomFit) -> None:
    """Place the pieces of one rule (and of each placed piece's group) in ``fit.room``."""
    cfg = fit.cfg
    if fit.room.rect.area < item.min_area:
        return
    p = 1.0 if item.probability >= 1.0 else item.probability * cfg.density
    if rng.random() >= p:
        return
    kind = KINDS[item.kind]
    for _ in range(int(rng.integers(item.count[0], item.count[1] + 1))):
        w, d, h = (float(rng.uniform(*s)) for s in (kind.width, kind.depth, kind.height))
        w, d, h = round(w, 2), round(d, 2), round(h, 2)
        pose = None
        for place in _places(rng, item, cfg):
            rule = item if place == item.place else replace(item, place=place)
            pose = place_piece(rng, rule, fit.room, w, d, fit.anchors, fit.in_room, fit.zones,
                               fit.check, cfg)  # fmt: skip
            if pose is not None:
                break
        if pose is None:
            continue
        fp, facing = pose
        parts = _to_world(kind.build(rng, w, d, h, kind.palette), fp, facing)
        piece = Furniture(item.kind, fit.room.id, parts)
        fit.check.add(piece.footprint)
        fit.in_room.append(piece.footprint)
        fit.anchors[item.kind] = (piece.footprint, facing)
        fit.placed.append(piece)
        for sub in item.group:
            _furnish_rule(rng, sub, fit)


def _places(rng: Rng, item: PlacementRule, cfg: FurnitureConfig) -> list[str]:
    """The placements a piece tries in turn: its place in the open with probability
    ``cfg.openness`` (if it has one), then ``place``, then ``fallback``."""
    places = []
    if item.open_place and rng.random() < cfg.openness:
        places.append(item.open_place)
    places.append(item.place)
    if item.fallback:
        places.append(item.fallback)
    return places


def stage_rng(seed: int, key: int) -> np.random.Generator:
    """The random stream of one generation stage of house ``seed``: SeedSequence((seed, key)),
    so that stages (fit-out, furniture, details) never share draws."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence((seed, key))))


def place_piece(
    rng: np.random.Generator, item: PlacementRule, room: Room, w: float, d: float,
    anchors: dict[str, tuple[Rect, int]], in_room: list[Rect], zones: list[Rect],
    check: FreeSpaceCheck, cfg: FurnitureConfig,
) -> tuple[Rect, int] | None:  # fmt: skip
    """A (footprint, facing) for one piece that fits its room (:func:`_fits`) and keeps
    the free space (``check``), from at most ``cfg.attempts`` proposals; None if none."""
    for _attempt in range(cfg.attempts):
        pose = _propose(rng, item, room, w, d, anchors, cfg)
        if pose is None:
            return None
        if _fits(pose[0], room.rect, in_room, zones, cfg) and check.accepts(pose[0]):
            return pose
    return None


def _fits(
    fp: Rect, room: Rect, others: list[Rect], zones: list[Rect], cfg: FurnitureConfig
) -> bool:
    """Inside the room, clear of the other pieces and of every door zone."""
    if not (fp.x0 >= room.x0 and fp.y0 >= room.y0 and fp.x1 <= room.x1 and fp.y1 <= room.y1):
        return False
    if any(fp.intersects(o, cfg.spacing) for o in others):
        return False
    return not any(fp.intersects(z) for z in zones)
