"""Furniture in the open (gen5): a sofa facing the TV, tables and chairs off the walls,
density and openness as levers, and the old invariants under a dense, open fit-out."""

from __future__ import annotations

import itertools
import time

import numpy as np
import pytest
from scipy import ndimage

from pfnets.errors import ConfigError
from pfnets.world.floorplan import generate_floorplan, generate_house
from pfnets.world.furniture import (
    FILLERS,
    KINDS,
    RECIPES,
    FurnitureConfig,
    PlacementRule,
    _relative,
    door_zones,
    furnish,
)
from pfnets.world.house_maps import FreeSpace
from pfnets.world.plan import FloorPlan, Furniture, Rect, Room

SEEDS = range(10)
#: The placements a rule may name.
PLACES = {"wall", "corner", "free", "beside", "front", "facing", "ends", "around"}
#: The sofa-to-TV range of the living room's recipe, metres (front to front).
SOFA_TV = (1.8, 3.0)
TOL = 1e-3  # the parts' coordinates are rounded to 0.1 mm
SMALL_ROOMS = ("bathroom", "hallway", "storage")


@pytest.fixture(scope="module")
def houses() -> list[FloorPlan]:
    return [generate_house(s) for s in SEEDS]


# -- helpers --------------------------------------------------------------------------------
def _front_direction(f: Furniture) -> tuple[int, int]:
    """The way a sofa or armchair faces: from its backrest (its tallest part) to its seat."""
    back = max(f.parts, key=lambda p: p.z1).footprint
    fp = f.footprint
    dx, dy = fp.center[0] - back.center[0], fp.center[1] - back.center[1]
    return (int(np.sign(dx)), 0) if abs(dx) > abs(dy) else (0, int(np.sign(dy)))


def _face(r: Rect, direction: tuple[int, int]) -> float:
    """The coordinate of the side of ``r`` that ``direction`` points out of."""
    return {(1, 0): r.x1, (-1, 0): r.x0, (0, 1): r.y1, (0, -1): r.y0}[direction]


def _wall_distance(fp: Rect, room: Rect) -> float:
    """Least distance from footprint ``fp`` to the walls of its (rectangular) room, metres."""
    return min(fp.x0 - room.x0, fp.y0 - room.y0, room.x1 - fp.x1, room.y1 - fp.y1)


def open_share(houses: list[FloorPlan], margin: float = 0.3) -> float:
    """Share of the furniture's footprint area in pieces standing further than ``margin``
    from every wall of their room (in the open)."""
    total = open_area = 0.0
    for h in houses:
        for f in h.furniture:
            total += f.footprint.area
            if _wall_distance(f.footprint, h.room(f.room).rect) > margin:
                open_area += f.footprint.area
    return open_area / total


def _pieces(h: FloorPlan, room: Room, kind: str) -> list[Furniture]:
    return [f for f in h.furniture if f.room == room.id and f.kind == kind]


def _sofa_faces_tv(sofa: Furniture, tv: Furniture) -> float | None:
    """The front-to-front distance if ``sofa`` faces ``tv`` (centred on it), else None."""
    d = _front_direction(sofa)
    s, t = sofa.footprint, tv.footprint
    gap = (_face(t, (-d[0], -d[1])) - _face(s, d)) * (d[0] + d[1])
    axis = 1 if d[0] else 0  # the coordinate along the pair's fronts
    centred = abs(s.center[axis] - t.center[axis]) <= 0.15 + TOL
    return gap if gap > 0 and centred else None


# -- the recipes ----------------------------------------------------------------------------
def test_rules_name_known_kinds_and_places() -> None:
    rules = [r for rs in list(RECIPES.values()) + list(FILLERS.values()) for r in rs]
    rules += [g for r in rules for g in r.group]
    for r in rules:
        assert r.kind in KINDS and (not r.anchor or r.anchor in KINDS), r
        assert r.place in PLACES and {r.open_place, r.fallback} <= PLACES | {""}, r
        assert 0.0 <= r.distance[0] <= r.distance[1], r
    for kind, height in (("ottoman", (0.4, 0.45)), ("floor_lamp", (1.4, 1.8))):
        assert KINDS[kind].height == height
    assert "bench" in KINDS


def test_relative_placements_face_their_anchor() -> None:
    """'facing': across ``distance`` from the anchor's front, facing it, nearly centred;
    'front' keeps its old gap unless ``distance`` sets one; 'ends' turns to the anchor."""
    rng = np.random.default_rng(0)
    anchors = [(Rect(3, 0, 5, 0.4), 0), (Rect(9.6, 3, 10, 5), 1), (Rect(3, 9.6, 5, 10), 2),
               (Rect(0, 3, 0.4, 5), 3)]  # fmt: skip
    fronts = {0: (0, 1), 1: (-1, 0), 2: (0, -1), 3: (1, 0)}
    for a, af in anchors:
        facing_rule = PlacementRule("sofa", place="facing", anchor="tv", distance=(2.0, 2.5))
        pose = _relative(rng, facing_rule, 2.0, 0.9, (a, af), 0.05)
        assert pose is not None
        fp, facing = pose
        assert facing == (af + 2) % 4
        d = fronts[af]
        gap = (_face(fp, (-d[0], -d[1])) - _face(a, d)) * (d[0] + d[1])
        assert 2.0 - 1e-9 <= gap <= 2.5 + 1e-9
        axis = 0 if d[0] == 0 else 1
        assert abs(fp.center[axis] - a.center[axis]) <= 0.15 + 1e-9
        old = _relative(rng, PlacementRule("chair", place="front"), 0.4, 0.4, (a, af), 0.05)
        assert old is not None and old[1] == facing
        assert abs((_face(old[0], (-d[0], -d[1])) - _face(a, d)) * (d[0] + d[1]) - 0.05) < 1e-9
        assert old[0].center[axis] == pytest.approx(a.center[axis])
        end_rule = PlacementRule("armchair", place="ends", anchor="t", distance=(0.3, 0.3))
        end = _relative(rng, end_rule, 0.8, 0.8, (a, af), 0.05)
        assert end is not None and end[1] % 2 != af % 2  # turned a quarter to the anchor
        assert not end[0].intersects(a, 0.3 - 1e-9) and end[0].intersects(a, 0.3 + 1e-6)
    with pytest.raises(ConfigError, match="placement"):
        _relative(rng, PlacementRule("x", place="nowhere"), 1.0, 1.0, anchors[0], 0.0)


def test_config_knobs_are_validated() -> None:
    with pytest.raises(ValueError, match="openness"):
        FurnitureConfig(openness=1.5)
    with pytest.raises(ValueError, match="free_margin"):
        FurnitureConfig(free_margin=-0.1)


# -- what the houses get --------------------------------------------------------------------
def test_sofa_faces_the_tv_stand_with_the_coffee_table_between(houses: list[FloorPlan]) -> None:
    pairs, facing, between = 0, 0, 0
    for h in houses:
        for room in (r for r in h.rooms if r.category == "living_room"):
            sofas, tvs = _pieces(h, room, "sofa"), _pieces(h, room, "tv_stand")
            if not (sofas and tvs):
                continue
            pairs += 1
            sofa, tv = sofas[0], tvs[0]
            gap = _sofa_faces_tv(sofa, tv)
            if gap is None:
                continue
            facing += 1
            assert SOFA_TV[0] - TOL <= gap <= SOFA_TV[1] + TOL, (h.seed, gap)
            d = _front_direction(sofa)
            lo, hi = sorted((_face(sofa.footprint, d), _face(tv.footprint, (-d[0], -d[1]))))
            for table in _pieces(h, room, "coffee_table"):
                t = table.footprint
                t_lo, t_hi = (t.y0, t.y1) if d[0] == 0 else (t.x0, t.x1)
                assert lo < t_lo and t_hi < hi, (h.seed, "coffee table not between")
                axis = 0 if d[0] == 0 else 1
                assert abs(t.center[axis] - sofa.footprint.center[axis]) < 0.01
                between += 1
    assert pairs >= 6
    assert facing >= 0.7 * pairs, (facing, pairs)
    assert between >= 0.6 * facing, (between, facing)


def test_beds_back_onto_a_wall_with_a_bench_at_the_foot(houses: list[FloorPlan]) -> None:
    benches = 0
    for h in houses:
        for room in (r for r in h.rooms if r.category == "bedroom"):
            for bed in _pieces(h, room, "bed"):
                head = max(bed.parts, key=lambda p: p.z1).footprint  # the headboard
                assert _wall_distance(head, room.rect) <= 0.05 + TOL, h.seed
                for bench in _pieces(h, room, "bench"):
                    gap = max(bench.footprint.x0 - bed.footprint.x1,
                              bed.footprint.x0 - bench.footprint.x1,
                              bench.footprint.y0 - bed.footprint.y1,
                              bed.footprint.y0 - bench.footprint.y1)  # fmt: skip
                    assert 0.05 - TOL <= gap <= 0.25 + TOL, (h.seed, gap)
                    benches += 1
    assert benches >= 3


def test_pieces_per_room_in_the_target_band(houses: list[FloorPlan]) -> None:
    """About 14 pieces a room over all rooms (SUNCG's rooms hold on the order of 14
    objects; gen5's density 1.6 was calibrated on validation houses), more in the main
    rooms, fewer in bathrooms and hallways."""
    counts: dict[str, list[int]] = {}
    for h in houses:
        for room in h.rooms:
            n = sum(f.room == room.id for f in h.furniture)
            counts.setdefault("small" if room.category in SMALL_ROOMS else "main", []).append(n)
    everything = counts["main"] + counts["small"]
    assert 10.0 <= np.mean(counts["main"]) <= 20.0, np.mean(counts["main"])
    assert 10.0 <= np.mean(everything) <= 16.0, np.mean(everything)
    assert np.mean(counts["small"]) < 0.5 * np.mean(counts["main"])


def test_much_of_the_furniture_stands_in_the_open(houses: list[FloorPlan]) -> None:
    """Of the footprint area, the share in pieces further than 0.3 m from every wall.

    Measured before gen5 on these houses (the old recipes, pieces at the walls but the
    free tables, armchairs and chairs): 0.23. Now about 0.45.
    """
    assert open_share(houses) >= 0.35, open_share(houses)


def test_floor_lamps_show_the_lidar_a_pole(houses: list[FloorPlan]) -> None:
    lamps = [f for h in houses for f in h.furniture if f.kind == "floor_lamp"]
    assert len(lamps) > 5
    for f in lamps:
        cut = [p for p in f.parts if p.z0 <= 0.35 < p.z1]
        assert len(cut) == 1 and cut[0].footprint.area < 0.002


# -- the knobs ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def plans() -> list[FloorPlan]:
    return [generate_floorplan(s) for s in range(4)]


def test_density_and_openness_are_levers(plans: list[FloorPlan]) -> None:
    counts = [
        sum(len(furnish(p, p.seed, FurnitureConfig(density=d)).furniture) for p in plans)
        for d in (0.5, 1.0, 2.0)
    ]
    assert counts[0] < counts[1] < counts[2], counts
    shares = [
        open_share([furnish(p, p.seed, FurnitureConfig(openness=o)) for p in plans])
        for o in (0.0, 1.0)
    ]
    assert shares[0] + 0.05 < shares[1], shares


def test_dense_open_furniture_keeps_every_invariant(plans: list[FloorPlan]) -> None:
    """At twice the density, all in the open: inside its room, no overlaps, doors clear,
    one free space through every door, each room its share of free floor."""
    cfg = FurnitureConfig(density=2.0, openness=1.0)
    args = (cfg.robot_radius, cfg.check_resolution)
    for plan in plans:
        h = furnish(plan, plan.seed, cfg)
        for f in h.furniture:
            r, fp = h.room(f.room).rect, f.footprint
            assert r.x0 <= fp.x0 and r.y0 <= fp.y0 and fp.x1 <= r.x1 and fp.y1 <= r.y1
            assert not any(fp.intersects(z) for z in door_zones(h, cfg))
            assert not any(fp.intersects(w.rect) for w in h.walls)
        for a, b in itertools.combinations(h.furniture, 2):
            assert not a.footprint.intersects(b.footprint), (h.seed, a.kind, b.kind)
        free = FreeSpace.from_plan(h, *args, connected=False)
        assert ndimage.label(free.grid)[1] == 1, h.seed
        assert free.is_free(np.array([d.rect.center for d in h.doors])).all(), h.seed
        empty = FreeSpace.from_plan(h.without_furniture(), *args, connected=False)
        for room in h.rooms:
            kept = (free.grid & (free.room_ids == room.id)).sum()
            before = (empty.grid & (empty.room_ids == room.id)).sum()
            assert kept >= cfg.min_free_fraction * before - 1e-9, (h.seed, room.category)


def test_furnish_is_fast_and_deterministic(plans: list[FloorPlan]) -> None:
    plan = plans[0]
    t0 = time.perf_counter()
    a = furnish(plan, plan.seed)
    elapsed = time.perf_counter() - t0
    assert a == furnish(plan, plan.seed)
    assert elapsed < 1.0, elapsed  # about 0.04 s on one core
