"""Furniture: by room type, right heights, never on a door, never cutting the free space."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy import ndimage

from pfnets.world.floorplan import generate_floorplan, generate_house
from pfnets.world.furniture import FILLERS, KINDS, RECIPES, FurnitureConfig, furnish
from pfnets.world.house_maps import FreeSpace, rasterize, room_at
from pfnets.world.plan import ROOM_CATEGORIES, FloorPlan, Rect

SEEDS = range(16)
CFG = FurnitureConfig()


@pytest.fixture(scope="module")
def houses() -> list[FloorPlan]:
    return [generate_house(s) for s in SEEDS]


def test_recipes_cover_every_category_and_known_kinds() -> None:
    assert set(RECIPES) == set(ROOM_CATEGORIES) == set(FILLERS)
    for items in list(RECIPES.values()) + list(FILLERS.values()):
        for item in items:
            assert item.kind in KINDS
            assert not item.anchor or item.anchor in KINDS
    for kind in KINDS.values():
        assert 0.3 <= kind.height[0] <= kind.height[1] <= 2.2


def test_heights_and_parts(houses: list[FloorPlan]) -> None:
    for house in houses:
        assert len(house.furniture) >= 2 * len(house.rooms)
        for f in house.furniture:
            assert 0.3 - 1e-9 <= f.height <= 2.2 + 1e-9, f
            assert min(p.z0 for p in f.parts) == 0.0  # it stands on the floor
            for p in f.parts:
                assert p.x0 < p.x1 and p.y0 < p.y1 and p.z0 < p.z1
                assert all(0.0 <= c <= 1.0 for c in p.color)


def test_tables_and_chairs_stand_on_legs(houses: list[FloorPlan]) -> None:
    """A LIDAR plane at 0.35 m cuts only the legs of tables and chairs."""
    legged = [f for h in houses for f in h.furniture
              if f.kind in ("table", "dining_table", "desk", "chair")]  # fmt: skip
    assert len(legged) > 10
    for f in legged:
        cut = [p for p in f.parts if p.z0 <= 0.35 < p.z1]
        assert len(cut) == 4
        assert all(p.footprint.area < 0.01 for p in cut)


def test_furniture_inside_its_room_and_not_overlapping(houses: list[FloorPlan]) -> None:
    for house in houses:
        for f in house.furniture:
            r, fp = house.room(f.room).rect, f.footprint
            assert r.x0 <= fp.x0 and r.y0 <= fp.y0 and fp.x1 <= r.x1 and fp.y1 <= r.y1
            for w in house.walls:
                assert not fp.intersects(w.rect)
        for a, b in itertools.combinations(house.furniture, 2):
            assert not a.footprint.intersects(b.footprint), (house.seed, a.kind, b.kind)


def _clearance_zone(door_rect: Rect, depth: float) -> Rect:
    if door_rect.width < door_rect.height:
        return Rect(door_rect.x0 - depth, door_rect.y0, door_rect.x1 + depth, door_rect.y1)
    return Rect(door_rect.x0, door_rect.y0 - depth, door_rect.x1, door_rect.y1 + depth)


def test_furniture_never_covers_a_door(houses: list[FloorPlan]) -> None:
    for house in houses:
        for door in house.doors:
            zone = _clearance_zone(door.rect, CFG.door_clearance)
            for f in house.furniture:
                assert not f.footprint.intersects(zone), (house.seed, door, f.kind)


def test_free_space_stays_one_component_reaching_every_room_and_door(
    houses: list[FloorPlan],
) -> None:
    for house in houses:
        free = FreeSpace.from_plan(house, CFG.robot_radius, CFG.check_resolution, connected=False)
        labels, n = ndimage.label(free.grid)
        assert n == 1, f"seed {house.seed}: {n} components"
        for room in house.rooms:
            assert (free.grid & (free.room_ids == room.id)).any(), (house.seed, room.id)
        centres = np.array([d.rect.center for d in house.doors])
        assert free.is_free(centres).all(), house.seed


def test_rooms_keep_enough_free_floor(houses: list[FloorPlan]) -> None:
    for house in houses:
        args = (CFG.robot_radius, CFG.check_resolution)
        full = FreeSpace.from_plan(house, *args, connected=False)
        empty = FreeSpace.from_plan(house.without_furniture(), *args, connected=False)
        for room in house.rooms:
            kept = (full.grid & (full.room_ids == room.id)).sum()
            before = (empty.grid & (empty.room_ids == room.id)).sum()
            assert kept >= CFG.min_free_fraction * before - 1e-9, (house.seed, room.category)


def test_furniture_chosen_by_room_type(houses: list[FloorPlan]) -> None:
    allowed = {
        c: {i.kind for i in RECIPES[c]} | {i.kind for i in FILLERS[c]} for c in ROOM_CATEGORIES
    }
    has: dict[str, list[bool]] = {}
    for house in houses:
        for room in house.rooms:
            kinds = {f.kind for f in house.furniture if f.room == room.id}
            assert kinds <= allowed[room.category], (room.category, kinds)
            kinds |= {w.kind for w in house.built_ins() if w.room == room.id}
            for c, kind in (("bedroom", "bed"), ("kitchen", "counter"),
                            ("living_room", "sofa"), ("bathroom", "toilet")):  # fmt: skip
                if room.category == c:
                    has.setdefault(c, []).append(kind in kinds)
    for c, flags in has.items():
        assert np.mean(flags) >= 0.8, (c, np.mean(flags))


def test_furniture_varies_in_size_and_colour(houses: list[FloorPlan]) -> None:
    beds = [f.footprint for h in houses for f in h.furniture if f.kind == "bed"]
    assert len({round(min(b.width, b.height), 2) for b in beds}) > 5
    colors = {p.color for h in houses for f in h.furniture for p in f.parts}
    assert len(colors) > 200


def test_furniture_is_not_on_the_map(houses: list[FloorPlan]) -> None:
    house = houses[0]
    a, b = rasterize(house), rasterize(house.without_furniture())
    names = ("walls", "doors", "rooms")
    assert np.array_equal(a.channels(names), b.channels(names))


def test_furnish_is_deterministic_and_keeps_the_layout() -> None:
    plan = generate_floorplan(3)
    a, b = furnish(plan, 3), furnish(plan, 3)
    assert a == b and a.furniture
    assert furnish(plan, 4).furniture != a.furniture
    assert (a.rooms, a.walls, a.doors) == (plan.rooms, plan.walls, plan.doors)
    assert furnish(a, 3) == a  # refurnishing replaces the furniture
    sparse = furnish(plan, 3, FurnitureConfig(density=0.0))
    assert 0 < len(sparse.furniture) < len(a.furniture)
    pts = np.array([f.footprint.center for f in a.furniture])
    assert (room_at(a, pts) == np.array([f.room for f in a.furniture])).all()


def test_config_is_validated() -> None:
    with pytest.raises(ValueError, match="min_free_fraction"):
        FurnitureConfig(min_free_fraction=1.5)
    with pytest.raises(ValueError, match="robot_radius"):
        FurnitureConfig(robot_radius=-0.1)
    with pytest.raises(ValueError, match="attempts"):
        FurnitureConfig(attempts=0)


def _build(seed: int) -> str | None:
    try:
        generate_house(seed)
    except Exception as e:  # report every failure, not only the first
        return f"seed {seed}: {e!r}"
    return None


def test_every_seed_builds_a_furnished_house():
    # House 11 of `pfnets data generate --preset small --seed 31415` used to stop the whole
    # command: a piece exactly as wide as its room drew x from an empty range by rounding.
    import multiprocessing

    assert _build(8930406842550937770) is None
    seeds = np.random.default_rng(2026).integers(0, 2**63 - 1, size=2000, dtype=np.int64)
    with multiprocessing.get_context("fork").Pool(2) as pool:
        failures = [f for f in pool.map(_build, seeds.tolist(), chunksize=50) if f]
    assert not failures, failures[:5]
