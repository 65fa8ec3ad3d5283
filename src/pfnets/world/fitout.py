"""Fit out a floor plan with what floor plans draw inside rooms: structure (on the map) and
fixtures (objects in the scene, not on the map).

Real rooms are rarely empty rectangles: a corner is taken by a duct or a
neighbour's closet (an L-shaped room), a bedroom has a built-in closet, a living
room a chimney breast, a large room a column or a partial wall that splits it
into a living and a dining area, a kitchen runs of counters (and maybe an
island), a bathroom a bathtub or a shower. Each is a
:class:`~pfnets.world.plan.Wall` of its own ``kind`` standing in its room.
Structure (notch, chimney breast, pilaster, column, partial wall,
:data:`~pfnets.world.plan.STRUCTURE_KINDS`) is full height in the room's wall
finish and on the map. Fixtures (closet, counter, island, bathtub, shower,
built-in cupboard, stairs, :data:`~pfnets.world.plan.FIXTURE_KINDS`) have their own
height and material and, as in House3D's maps of SUNCG houses (where they are
objects), are left off the map: the camera and the LIDAR see them, LIDAR-W does not.

:data:`FIT_OUT` gives, per room category, the parts with a probability, a count,
a least room area and a placement rule (against a wall, in a corner, or free in
the room); sizes are in :data:`PARTS`. Placement reuses the furniture's rules
(:mod:`~pfnets.world.furniture`): a part lies inside its room, clear of the
other parts and of every door's clearance zone, and is kept only if the robot's
free space stays connected with every door passable and every room keeping
``min_free_fraction`` of its free floor. Parts stand flush against the wall
they back onto. The fit-out draws from its own random stream of the house seed.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from pfnets.errors import ConfigError
from pfnets.world.furniture import (
    FreeSpaceCheck,
    FurnitureConfig,
    PlacementRule,
    door_zones,
    place_piece,
    stage_rng,
)
from pfnets.world.plan import STRUCTURE_KINDS, FloorPlan, Rect, Surface, Wall

__all__ = ["FitOutConfig", "FIT_OUT", "PARTS", "STRUCTURE", "fit_out"]

#: Spawn key of the fit-out's random stream, SeedSequence((seed, key)).
_FIT_OUT_STREAM = 0x66697474  # "fitt"

#: Kinds that are part of the building's structure: full height, in the room's wall finish.
STRUCTURE: tuple[str, ...] = STRUCTURE_KINDS


@dataclass(frozen=True)
class FitOutConfig:
    """Knobs of :func:`fit_out`. Lengths in metres."""

    #: Scales the probability of every part (0: rooms stay plain rectangles).
    density: float = 1.0
    #: Least distance from the walls of a part placed freely (a column, an island).
    free_margin: float = 0.9
    #: Every room keeps at least this share of its free floor.
    min_free_fraction: float = 0.6
    #: Poses tried per part before it is dropped.
    attempts: int = 12

    def __post_init__(self) -> None:
        if self.density < 0 or self.attempts < 1 or self.free_margin < 0:
            raise ConfigError(
                "FitOutConfig needs density >= 0, attempts >= 1 and free_margin >= 0, got "
                f"{self.density}, {self.attempts}, {self.free_margin}"
            )


@dataclass(frozen=True)
class _Part:
    """Sizes of a part: width along its wall, depth into the room, height (None: the
    ceiling), metres; ``looks`` the materials it takes (None: the room's wall finish)."""

    width: tuple[float, float]
    depth: tuple[float, float]
    height: tuple[float, float] | None = None
    looks: tuple[Surface, ...] | None = None


_WOOD = (
    Surface((0.62, 0.45, 0.30), "planks", 0, 0.25),
    Surface((0.80, 0.66, 0.48), "planks", 0, 0.3),
)
_DOORS = (
    Surface((0.93, 0.93, 0.90), "stripes", 0, 0.9),
    Surface((0.55, 0.40, 0.28), "stripes", 0, 1.1),
    Surface((0.78, 0.80, 0.82), "stripes", 0, 0.8),
)
_UNITS = (
    Surface((0.95, 0.95, 0.93), "stripes", 0, 1.2),
    Surface((0.35, 0.40, 0.45), "stripes", 0, 1.0),
    Surface((0.70, 0.55, 0.38), "stripes", 0, 1.2),
    Surface((0.60, 0.70, 0.62), "stripes", 0, 0.9),
)
_CERAMIC = (Surface((0.97, 0.97, 0.97), "plain"), Surface((0.92, 0.93, 0.95), "noise", 0, 0.4))
_GLASS = (Surface((0.78, 0.86, 0.90), "stripes", 0, 0.9), Surface((0.85, 0.90, 0.92), "plain"))

#: Every part: sizes and materials.
PARTS: dict[str, _Part] = {
    "notch": _Part((0.8, 2.0), (0.7, 1.8)),
    "closet": _Part((1.2, 2.4), (0.6, 0.7), looks=_DOORS + _WOOD),
    "chimney_breast": _Part((1.0, 1.8), (0.35, 0.6)),
    "pilaster": _Part((0.3, 0.5), (0.15, 0.35)),
    "column": _Part((0.3, 0.45), (0.3, 0.45)),
    "partial_wall": _Part((0.1, 0.14), (1.0, 2.4)),
    "counter": _Part((1.6, 3.2), (0.6, 0.65), (0.88, 0.92), _UNITS),
    "island": _Part((1.2, 2.0), (0.8, 1.0), (0.88, 0.92), _UNITS + _WOOD),
    "bathtub": _Part((1.5, 1.8), (0.7, 0.8), (0.5, 0.6), _CERAMIC),
    "shower": _Part((0.8, 1.0), (0.8, 1.0), (1.9, 2.1), _GLASS),
    "built_in": _Part((0.8, 2.0), (0.35, 0.5), (1.8, 2.2), _UNITS + _WOOD),
    # The solid under a flight of stairs to an upper floor (as plans draw it), 2.2 m high.
    "stairs": _Part((0.9, 1.1), (2.6, 3.2), (2.2, 2.2), _WOOD + _DOORS[:1]),
}


@dataclass(frozen=True)
class _FitRule:
    """A line of :data:`FIT_OUT`: the furniture rule plus the least room area, m^2."""

    rule: PlacementRule
    min_area: float = 0.0


def _r(kind: str, p: float, count: tuple[int, int] = (1, 1), place: str = "wall",
       min_area: float = 0.0, anchor: str = "") -> _FitRule:  # fmt: skip
    return _FitRule(PlacementRule(kind, p, count, place, anchor), min_area)


#: What each room category gets, in placement order (fixtures first: they need the walls).
#: A large living room is open-plan (a kitchen run and an island at one end); a chimney
#: breast has cupboards in the alcoves beside it; a staircase to an upper floor stands in
#: the hallway or the living room of some houses (at most one per house).
FIT_OUT: dict[str, tuple[_FitRule, ...]] = {
    "living_room": (_r("stairs", 0.25, min_area=25), _r("chimney_breast", 0.5),
                    _r("built_in", 0.6, (1, 2), "beside", anchor="chimney_breast"),
                    _r("counter", 0.6, (1, 1), "corner", 45),
                    _r("island", 0.4, place="free", min_area=45),
                    _r("built_in", 0.25), _r("notch", 0.45, place="corner"),
                    _r("partial_wall", 0.6, min_area=30), _r("column", 0.5, (1, 2), "free", 30),
                    _r("pilaster", 0.4, (1, 2), min_area=15)),
    "kitchen": (_r("counter", 1.0, (1, 1), "corner"), _r("counter", 0.8), _r("built_in", 0.4),
                _r("island", 0.35, place="free", min_area=14),
                _r("notch", 0.3, place="corner", min_area=10),
                _r("partial_wall", 0.4, min_area=30), _r("column", 0.3, (1, 1), "free", 30)),
    "dining_room": (_r("chimney_breast", 0.2),
                    _r("built_in", 0.5, (1, 2), "beside", anchor="chimney_breast"),
                    _r("notch", 0.4, place="corner"), _r("built_in", 0.2),
                    _r("partial_wall", 0.5, min_area=30), _r("column", 0.4, (1, 2), "free", 30),
                    _r("pilaster", 0.3, (1, 2), min_area=15)),
    "bedroom": (_r("closet", 0.8), _r("notch", 0.4, place="corner", min_area=10),
                _r("chimney_breast", 0.15), _r("partial_wall", 0.4, min_area=30),
                _r("column", 0.3, (1, 1), "free", 30), _r("pilaster", 0.3, min_area=15)),
    "office": (_r("built_in", 0.4), _r("closet", 0.2),
               _r("notch", 0.4, place="corner", min_area=10),
               _r("partial_wall", 0.4, min_area=30), _r("column", 0.3, (1, 1), "free", 30)),
    "bathroom": (_r("bathtub", 0.6, place="corner"), _r("shower", 0.6, place="corner"),
                 _r("notch", 0.2, place="corner", min_area=6)),
    "storage": (_r("built_in", 0.6),),
    "hallway": (_r("stairs", 0.35, min_area=6), _r("closet", 0.4),
                _r("notch", 0.2, place="corner", min_area=8), _r("pilaster", 0.2)),
}  # fmt: skip


def _look(rng: np.random.Generator, part: _Part, room_finish: Surface) -> Surface:
    if part.looks is None:
        return room_finish
    base = part.looks[int(rng.integers(len(part.looks)))]
    return replace(base, texture_seed=int(rng.integers(2**31)))


def fit_out(
    plan: FloorPlan,
    seed: int,
    finishes: dict[int, Surface],
    config: FitOutConfig = FitOutConfig(),
) -> FloorPlan:
    """``plan`` with built-in parts added to its walls, chosen by room category.

    Args:
        plan: a floor plan without furniture.
        seed: seed of the fit-out's random stream (independent of the layout's).
        finishes: each room's wall surface by room id (structure takes its room's).
        config: the knobs.

    Returns:
        A copy of ``plan`` whose extra walls never enter a door's clearance zone and
        never disconnect the robot's free space.
    """
    cfg = config
    rng = stage_rng(seed, _FIT_OUT_STREAM)
    place_cfg = FurnitureConfig(
        wall_gap_range=(0.0, 0.0),
        free_margin=cfg.free_margin,
        min_free_fraction=cfg.min_free_fraction,
        attempts=cfg.attempts,
    )
    check = FreeSpaceCheck(plan, place_cfg)
    zones = door_zones(plan, place_cfg)
    added: list[Wall] = []
    stairs = False
    for room in plan.rooms:
        in_room: list[Rect] = []
        anchors: dict[str, tuple[Rect, int]] = {}
        for line in FIT_OUT[room.category]:
            item = line.rule
            if room.rect.area < line.min_area or rng.random() >= item.probability * cfg.density:
                continue
            if item.kind == "stairs" and stairs:
                continue
            part = PARTS[item.kind]
            for _ in range(int(rng.integers(item.count[0], item.count[1] + 1))):
                w, d = (round(float(rng.uniform(*s)), 2) for s in (part.width, part.depth))
                h = plan.wall_height if part.height is None else float(rng.uniform(*part.height))
                look = _look(rng, part, finishes[room.id])
                pose = place_piece(rng, item, room, w, d, anchors, in_room, zones, check, place_cfg)
                if pose is not None:
                    fp, facing = pose
                    check.add(fp)
                    in_room.append(fp)
                    anchors[item.kind] = (fp, facing)
                    stairs = stairs or item.kind == "stairs"
                    added.append(Wall(fp, round(h, 2), look, False, item.kind, room.id))
    return replace(plan, walls=plan.walls + tuple(added))
