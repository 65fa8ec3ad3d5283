"""Procedural floor plans: reachability, geometry, wall thickness, categories, statistics."""

from __future__ import annotations

import itertools
from collections import deque
from dataclasses import replace

import numpy as np
import pytest

from pfnets.world.floorplan import FloorPlanConfig, generate_floorplan, generate_house
from pfnets.world.plan import ROOM_CATEGORIES, TEXTURES, FloorPlan, Light, Rect

SEEDS = range(50)
CFG = FloorPlanConfig()
EPS = 1e-6


@pytest.fixture(scope="module")
def plans() -> list[FloorPlan]:
    return [generate_floorplan(s) for s in SEEDS]


def _in_outline(plan: FloorPlan, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    inside = np.zeros(np.shape(x), bool)
    for r in plan.outline:
        inside |= (x > r.x0) & (x < r.x1) & (y > r.y0) & (y < r.y1)
    return inside


def test_area_statistics_match_the_paper(plans: list[FloorPlan]) -> None:
    # Paper (House3D): mean building 206 m^2 (we ask for 15 %), mean room 37 m^2 (25 %:
    # no room is larger than max_room_area, where House3D has empty halls).
    building = np.mean([p.building_area for p in plans])
    areas = [r.rect.area for p in plans for r in p.rooms]
    per_house = np.mean([p.mean_room_area for p in plans])
    assert abs(building - 206.0) <= 0.15 * 206.0, building
    assert abs(np.mean(areas) - 37.0) <= 0.25 * 37.0, np.mean(areas)
    assert abs(per_house - 37.0) <= 0.25 * 37.0, per_house
    assert max(areas) <= CFG.max_room_area


def test_every_room_is_reachable_through_doors(plans: list[FloorPlan]) -> None:
    for plan in plans:
        graph = plan.room_graph
        assert set(graph) == {r.id for r in plan.rooms}
        start = plan.rooms[0].id
        seen, todo = {start}, deque([start])
        while todo:
            for j in graph[todo.popleft()] - seen:
                seen.add(j)
                todo.append(j)
        assert seen == set(graph), f"seed {plan.seed}: rooms {set(graph) - seen} cut off"
        assert len(plan.doors) >= len(plan.rooms) - 1


def test_rooms_do_not_overlap_each_other_or_walls(plans: list[FloorPlan]) -> None:
    for plan in plans:
        rects = [r.rect for r in plan.rooms]
        for a, b in itertools.combinations(rects, 2):
            assert not a.intersects(b), (plan.seed, a, b)
        for room in rects:
            for w in plan.walls:
                if w.kind == "wall":
                    assert not room.intersects(w.rect), (plan.seed, room, w.rect)
        for w in plan.built_ins():  # what the fit-out adds stands inside its own room
            r = plan.room(w.room).rect
            assert (
                r.x0 <= w.rect.x0 and w.rect.x1 <= r.x1 and r.y0 <= w.rect.y0 and w.rect.y1 <= r.y1
            )
            xs = np.linspace(room.x0 + EPS, room.x1 - EPS, 7)
            ys = np.linspace(room.y0 + EPS, room.y1 - EPS, 7)
            x, y = np.meshgrid(xs, ys)
            assert _in_outline(plan, x, y).all(), (plan.seed, room)


def test_outline_rooms_doors_and_walls_tile_the_building(plans: list[FloorPlan]) -> None:
    for plan in plans:
        for a, b in itertools.combinations(plan.outline, 2):
            assert not a.intersects(b)
        walls = [w.rect for w in plan.walls if w.kind == "wall"]
        for a, b in itertools.combinations(walls, 2):
            assert not a.intersects(b), (plan.seed, a, b)
        for w in walls:
            x, y = w.center
            assert _in_outline(plan, np.array(x), np.array(y))
        covered = (
            sum(r.rect.area for r in plan.rooms)
            + sum(d.rect.area for d in plan.doors)
            + sum(w.area for w in walls)
        )
        assert covered == pytest.approx(plan.building_area, rel=1e-9)
        assert all(w.height == plan.wall_height for w in plan.walls if w.kind == "wall")
        assert CFG.wall_height_range[0] <= plan.wall_height <= CFG.wall_height_range[1]


def test_doors_are_openings_in_the_wall_between_their_two_rooms(plans: list[FloorPlan]) -> None:
    for plan in plans:
        pairs = set()
        for door in plan.doors:
            a, b = (plan.room(i).rect for i in door.rooms)
            assert door.rooms[0] != door.rooms[1]
            pairs.add(frozenset(door.rooms))
            assert 0.7 - EPS <= door.width <= 1.0 + EPS, door
            d = door.rect
            vertical = d.width < d.height  # the opening is in a wall running along y
            lo, hi = (d.y0, d.y1) if vertical else (d.x0, d.x1)
            for room in (a, b):
                # The opening spans exactly from one room's face to the other's...
                faces = (room.x0, room.x1) if vertical else (room.y0, room.y1)
                ends = (d.x0, d.x1) if vertical else (d.y0, d.y1)
                assert any(abs(f - e) < EPS for f in faces for e in ends), (plan.seed, door)
                # ...and opens onto the room itself, not onto a wall corner.
                rlo, rhi = (room.y0, room.y1) if vertical else (room.x0, room.x1)
                assert rlo - EPS <= lo and hi <= rhi + EPS, (plan.seed, door)
                assert not d.intersects(room)
            for w in plan.walls:
                assert not d.intersects(w.rect), (plan.seed, door, w)
            thickness = d.width if vertical else d.height
            t_lo, t_hi = CFG.interior_wall_thickness
            assert t_lo - EPS <= thickness <= t_hi + EPS
        assert len(pairs) == len(plan.doors), "two doors between the same rooms"


def _wall_thickness(plan: FloorPlan, room: Rect, side: int) -> tuple[str, float]:
    """('interior'|'exterior', thickness) of the wall behind side 0 (x0) .. 3 (y1) of ``room``."""
    vertical = side in (0, 2)
    face = (room.x0, room.y0, room.x1, room.y1)[side]
    outward = -1.0 if side in (0, 1) else 1.0
    lo, hi = (room.y0, room.y1) if vertical else (room.x0, room.x1)
    gaps = []
    for other in plan.rooms:
        o = other.rect
        olo, ohi = (o.y0, o.y1) if vertical else (o.x0, o.x1)
        oface = (o.x1, o.y1, o.x0, o.y0)[side]  # the other room's face towards ours
        gap = (oface - face) * outward
        if 0 < gap < 0.3 and min(hi, ohi) - max(lo, olo) > EPS:
            gaps.append(gap)
    if gaps:
        assert max(gaps) - min(gaps) < EPS  # the same wall all along the side
        return "interior", gaps[0]
    # No room behind: march out to the building's outline.
    mid = 0.5 * (lo + hi)
    steps = face + outward * np.arange(0.0, 0.5, 0.001)
    x, y = (steps, np.full_like(steps, mid)) if vertical else (np.full_like(steps, mid), steps)
    outside = ~_in_outline(plan, x, y)
    return "exterior", float(np.argmax(outside) * 0.001)


def test_walls_are_10_to_20_cm_exterior_thicker(plans: list[FloorPlan]) -> None:
    for plan in plans:
        found = {"interior": set(), "exterior": set()}
        for room in plan.rooms:
            for side in range(4):
                kind, t = _wall_thickness(plan, room.rect, side)
                found[kind].add(round(t, 2))
        (t_int,) = found["interior"] or {0.12}
        (t_ext,) = found["exterior"]
        (i_lo, i_hi), (e_lo, e_hi) = CFG.interior_wall_thickness, CFG.exterior_wall_thickness
        assert i_lo - 1e-3 <= t_int <= i_hi + 1e-3 and e_lo - 1e-3 <= t_ext <= e_hi + 1e-3
        assert t_int <= t_ext
        assert any(w.exterior for w in plan.walls) and any(not w.exterior for w in plan.walls)


def test_outlines_have_rectangles_and_l_t_shapes_rooms_have_sizes(plans: list[FloorPlan]) -> None:
    n_rects = [len(p.outline) for p in plans]
    assert 1 in n_rects and 2 in n_rects
    for p in plans:
        for r in p.rooms:
            side = min(r.rect.width, r.rect.height)
            if r.category == "hallway":
                # A hallway along the outline loses an exterior wall on one side.
                walls = CFG.exterior_wall_thickness[1] + CFG.interior_wall_thickness[1] / 2
                assert side >= CFG.hallway_width_range[0] - walls - EPS
            else:
                assert side >= CFG.min_service_side - 2 * CFG.exterior_wall_thickness[1] - EPS


def test_room_categories_are_plausible(plans: list[FloorPlan]) -> None:
    by_cat: dict[str, list[Rect]] = {c: [] for c in ROOM_CATEGORIES}
    for plan in plans:
        cats = [r.category for r in plan.rooms]
        assert cats.count("living_room") == 1
        for needed in ("kitchen", "bedroom", "bathroom"):
            assert needed in cats, (plan.seed, cats)
        living = next(r for r in plan.rooms if r.category == "living_room")
        assert living.rect.area == max(r.rect.area for r in plan.rooms)
        for r in plan.rooms:
            by_cat[r.category].append(r.rect)
    assert all(by_cat[c] for c in ROOM_CATEGORIES), "every category occurs in 50 houses"

    def mean_area(c: str) -> float:
        return float(np.mean([r.area for r in by_cat[c]]))

    assert mean_area("bathroom") < 0.5 * mean_area("living_room")
    assert mean_area("storage") < mean_area("bedroom")
    assert mean_area("bathroom") < mean_area("kitchen")
    for h in by_cat["hallway"]:  # long and thin
        assert min(h.width, h.height) <= CFG.hallway_width_range[1]
        assert max(h.width, h.height) >= 3 * min(h.width, h.height)
    # Splits keep rooms within 2.5:1 (2.7 with the walls); a hallway carved along a room
    # to reach one behind it can leave it longer (seed 46: a 8.05 x 2.55 m bedroom).
    for c in ("living_room", "kitchen", "bedroom", "dining_room", "office"):
        for r in by_cat[c]:
            assert max(r.width, r.height) <= 3.2 * min(r.width, r.height), (c, r)
    aspects = [max(r.width, r.height) / min(r.width, r.height) for c in by_cat for r in by_cat[c]
               if c in ("living_room", "kitchen", "bedroom", "dining_room", "office")]  # fmt: skip
    assert np.mean(np.array(aspects) > 2.7) < 0.02


def test_houses_look_different(plans: list[FloorPlan]) -> None:
    wall_colors = {w.surface.color for p in plans for w in p.walls}
    floor_looks = {(r.floor.color, r.floor.texture) for p in plans for r in p.rooms}
    assert len(wall_colors) > 100 and len(floor_looks) > 150
    textures = {r.floor.texture for p in plans for r in p.rooms}
    textures |= {w.surface.texture for p in plans for w in p.walls}
    assert textures <= set(TEXTURES) and len(textures) >= 4
    for plan in plans:
        assert len({r.floor for r in plan.rooms}) >= 2


def test_same_seed_same_plan_and_json_round_trip() -> None:
    a, b = generate_floorplan(7), generate_floorplan(7)
    assert a.to_json() == b.to_json()
    assert a.to_json() != generate_floorplan(8).to_json()
    house = generate_house(7)
    assert house.furniture and house.walls == a.walls and house.doors == a.doors
    # Decorating sets each room's light and nothing else of it.
    assert [replace(r, light=Light()) for r in house.rooms] == list(a.rooms)
    assert house.to_json() == generate_house(7).to_json()
    back = FloorPlan.from_json(house.to_json())
    assert back == house
    assert back.to_json() == house.to_json()


def test_config_is_validated() -> None:
    with pytest.raises(ValueError, match="door_width_range"):
        FloorPlanConfig(door_width_range=(1.0, 0.7))
    with pytest.raises(ValueError, match="outline_probabilities"):
        FloorPlanConfig(outline_probabilities=(0.5, 0.5, 0.5))
    with pytest.raises(ValueError, match="interior walls"):
        FloorPlanConfig(interior_wall_thickness=(0.1, 0.3))
    with pytest.raises(ValueError, match="fit a door"):
        FloorPlanConfig(hallway_width_range=(0.8, 1.0))


def test_config_knobs_take_effect() -> None:
    small = replace(CFG, building_area_mean=120.0, building_area_range=(100.0, 140.0))
    areas = [generate_floorplan(s, small).building_area for s in range(10)]
    assert 90.0 <= np.mean(areas) <= 150.0
    thick = replace(CFG, exterior_wall_thickness=(0.2, 0.2), interior_wall_thickness=(0.1, 0.1))
    plan = generate_floorplan(3, thick)
    assert {round(min(d.rect.width, d.rect.height), 6) for d in plan.doors} == {0.1}
