"""Maps and free space: pixel convention, wall thickness in pixels, room layers, lookups."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy import ndimage

from pfnets.errors import ConfigError
from pfnets.world.floorplan import generate_house
from pfnets.world.house_maps import (
    MAP_CHANNELS,
    FreeSpace,
    HouseMap,
    MapConfig,
    obstacle_grid,
    rasterize,
    room_at,
)
from pfnets.world.plan import (
    ROOM_CATEGORIES,
    Box3,
    Door,
    FloorPlan,
    Furniture,
    Rect,
    Room,
    Surface,
    Wall,
)

GREY = Surface((0.5, 0.5, 0.5))
KITCHEN, BEDROOM = ROOM_CATEGORIES.index("kitchen"), ROOM_CATEGORIES.index("bedroom")


def two_rooms(dx: float = 0.0, dy: float = 0.0, t: float = 0.10) -> FloorPlan:
    """Two rooms side by side, shifted by (dx, dy): exterior walls 0.2 m, a ``t`` m wall between.

    Room 0 (kitchen) is [0.2, 3] x [0.2, 2.8], room 1 (bedroom) [3 + t, 5.8] x [0.2, 2.8];
    a 0.8 m door joins them at y in [1, 1.8]; a 1 m x 0.5 m table stands in room 1.
    """

    def r(x0: float, y0: float, x1: float, y1: float) -> Rect:
        return Rect(x0 + dx, y0 + dy, x1 + dx, y1 + dy)

    m = 3.0 + t
    walls = [
        r(0.0, 0.0, 6.0, 0.2), r(0.0, 2.8, 6.0, 3.0), r(0.0, 0.2, 0.2, 2.8), r(5.8, 0.2, 6.0, 2.8),
        r(3.0, 0.2, m, 1.0), r(3.0, 1.8, m, 2.8),
    ]  # fmt: skip
    top = r(4.0, 1.0, 5.0, 1.5)
    table = Furniture("table", 1, (Box3(top.x0, top.y0, 0.0, top.x1, top.y1, 0.75, GREY.color),))
    return FloorPlan(
        outline=(r(0.0, 0.0, 6.0, 3.0),),
        rooms=(
            Room(0, "kitchen", r(0.2, 0.2, 3.0, 2.8), GREY),
            Room(1, "bedroom", r(m, 0.2, 5.8, 2.8), GREY),
        ),  # fmt: skip
        walls=tuple(Wall(w, 2.5, GREY, exterior=i < 4) for i, w in enumerate(walls)),
        doors=(Door(r(3.0, 1.0, m, 1.8), (0, 1)),),
        furniture=(table,),
    )


@pytest.fixture(scope="module")
def house() -> FloorPlan:
    return generate_house(11)


@pytest.mark.parametrize("dx", [0.0, 0.013, 0.01, 0.005, 0.037, -1.234])
def test_a_10_cm_wall_is_5_pixels_at_2_cm(dx: float) -> None:
    for dy in (0.0, 0.01, 0.021):
        plan = two_rooms(dx, dy)
        m = rasterize(plan)
        # Along a row through the middle wall (away from the door): 5 wall columns there.
        v = int(m.world_to_pixel(np.array([0.0, 0.5 + dy]))[1])
        row = m.walls[v]
        runs = np.diff(np.flatnonzero(np.diff(np.r_[0, row, 0])))[::2]
        assert runs.tolist() == [10, 5, 10], (dx, dy, runs)
        # And the 20 cm exterior walls are 10 pixel rows.
        u = int(m.world_to_pixel(np.array([1.5 + dx, 0.0]))[0])
        col = m.walls[:, u]
        assert np.diff(np.flatnonzero(np.diff(np.r_[0, col, 0])))[::2].tolist() == [10, 10]


def test_map_frame_origin_resolution_and_round_trip() -> None:
    plan = two_rooms(0.013, -0.027)
    for cfg in (MapConfig(), MapConfig(resolution=0.05, margin=0.0), MapConfig(0.1, 0.5)):
        m = rasterize(plan, cfg)
        b, res = plan.bounds, cfg.resolution
        assert m.resolution == res
        ox, oy = m.origin
        assert abs(ox / res - round(ox / res)) < 1e-6 and abs(oy / res - round(oy / res)) < 1e-6
        x0, x1, y0, y1 = m.extent
        assert x0 <= b.x0 - cfg.margin + 1e-9 and x1 >= b.x1 + cfg.margin - 1e-9
        assert y0 <= b.y0 - cfg.margin + 1e-9 and y1 >= b.y1 + cfg.margin - 1e-9
        assert x0 > b.x0 - cfg.margin - res and y0 > b.y0 - cfg.margin - res
        assert m.shape == (round((y1 - y0) / res), round((x1 - x0) / res))
    m = rasterize(plan)
    rng = np.random.default_rng(0)
    xy = rng.uniform(-1.0, 7.0, (4, 5, 2))
    uv = m.world_to_pixel(xy)
    assert uv.shape == xy.shape
    np.testing.assert_allclose(m.pixel_to_world(uv), xy, atol=1e-12)
    # Pixel (v, u) covers origin + [u, u+1) * res: its centre maps to u + 0.5.
    np.testing.assert_allclose(m.world_to_pixel(np.array(m.origin) + 0.5 * m.resolution), 0.5)
    np.testing.assert_allclose(m.pixel_to_world(np.array([2.0, 3.0])),
                               np.array(m.origin) + [0.04, 0.06])  # fmt: skip


def test_room_layers_are_consistent_with_the_rooms(house: FloorPlan) -> None:
    m = rasterize(house)
    res = m.resolution
    ids = {r.id for r in house.rooms}
    assert set(np.unique(m.room_ids).tolist()) == ids | {-1}
    for room in house.rooms:
        mask = m.room_ids == room.id
        assert (m.room_types[mask] == 1 << ROOM_CATEGORIES.index(room.category)).all()
        perimeter = 2 * (room.rect.width + room.rect.height)
        assert abs(mask.sum() * res**2 - room.rect.area) <= perimeter * res
        # The centre pixel of the room holds its id.
        u, v = np.floor(m.world_to_pixel(np.array(room.rect.center))).astype(int)
        assert m.room_ids[v, u] == room.id
    for door in house.doors:
        u0, v0 = np.ceil(m.world_to_pixel(np.array([door.rect.x0, door.rect.y0])) - 0.5).astype(int)
        a, b = (house.room(i) for i in door.rooms)
        bits = (1 << ROOM_CATEGORIES.index(a.category)) | (1 << ROOM_CATEGORIES.index(b.category))
        assert m.doors[v0, u0] == 1 and m.room_types[v0, u0] == bits and m.room_ids[v0, u0] == -1
    # Walls, doors and rooms never share a pixel (but built-ins stand in their rooms);
    # outside the house there is nothing.
    rooms = m.room_ids >= 0
    house_walls = rasterize(replace(house, walls=tuple(w for w in house.walls if w.kind == "wall")))
    assert not (house_walls.walls.astype(bool) & rooms).any()
    for w in house.built_ins():  # structure on the map, fixtures not (House3D's maps)
        u, v = np.floor(m.world_to_pixel(np.array(w.rect.center))).astype(int)
        assert m.walls[v, u] == int(w.on_map) and m.room_ids[v, u] == w.room
    assert not (m.walls.astype(bool) & m.doors.astype(bool)).any()
    assert not (m.doors.astype(bool) & rooms).any()
    assert ((m.room_types > 0) == (rooms | m.doors.astype(bool))).all()
    wall_area = sum(w.rect.area for w in house.map_walls())
    assert abs(m.walls.sum() * res**2 - wall_area) < 0.02 * wall_area


def test_generated_walls_are_their_thickness_in_pixels(house: FloorPlan) -> None:
    m = rasterize(house)
    for door in house.doors:
        d = door.rect
        vertical = d.width < d.height
        thickness = d.width if vertical else d.height
        # Just beside the opening, the wall between the two rooms' faces.
        if vertical:
            p = np.array([d.center[0], d.y0 - 0.05])
            u, v = np.floor(m.world_to_pixel(p)).astype(int)
            line = m.walls[v, u - 20 : u + 21]
        else:
            p = np.array([d.x0 - 0.05, d.center[1]])
            u, v = np.floor(m.world_to_pixel(p)).astype(int)
            line = m.walls[v - 20 : v + 21, u]
        assert line.sum() == round(thickness / m.resolution), (door, line)


def test_channels_shapes_and_values(house: FloorPlan) -> None:
    m = rasterize(house)
    h, w = m.shape
    assert m.channels(("walls",)).shape == (1, h, w)
    full = m.channels(("walls", "doors", "rooms"))
    assert full.shape == (2 + len(ROOM_CATEGORIES), h, w) and full.dtype == np.float32
    assert set(np.unique(full).tolist()) == {0.0, 1.0}
    np.testing.assert_array_equal(full[0], m.walls)
    np.testing.assert_array_equal(full[1], m.doors)
    for i in range(len(ROOM_CATEGORIES)):
        np.testing.assert_array_equal(full[2 + i], (m.room_types >> i) & 1)
    assert m.channels(("rooms", "walls")).shape == (9, h, w)
    assert sum(MAP_CHANNELS.values()) == 10
    # Door pixels are multi-hot: two room channels at once where different categories meet.
    doors = m.doors.astype(bool)
    assert (full[2:, doors].sum(axis=0) >= 1).all()
    with pytest.raises(ValueError, match="unknown map channel 'lidar'"):
        m.channels(("walls", "lidar"))
    with pytest.raises(ValueError, match="expected"):
        HouseMap(m.walls, m.doors[:-1], m.room_types, m.room_ids, m.resolution, m.origin)


def test_two_rooms_map_values() -> None:
    plan = two_rooms()
    m = rasterize(plan)
    at = m.room_ids[tuple(np.floor(m.world_to_pixel(np.array([[1.0, 1.0], [5.0, 2.0]]))[:, ::-1]
                                   ).astype(int).T)]  # fmt: skip
    assert at.tolist() == [0, 1]
    door = m.doors.astype(bool)
    assert door.sum() == 5 * 40  # 10 cm x 80 cm
    assert (m.room_types[door] == (1 << KITCHEN) | (1 << BEDROOM)).all()
    walls_only, origin = obstacle_grid(plan, include_furniture=False)
    assert origin == m.origin
    np.testing.assert_array_equal(walls_only, m.walls.astype(bool))
    with_table, _ = obstacle_grid(plan)
    assert (with_table & ~walls_only).sum() == 50 * 25  # the 1 m x 0.5 m table


def test_room_at_plan_and_map_agree(house: FloorPlan) -> None:
    m = rasterize(house)
    rng = np.random.default_rng(1)
    b = house.bounds
    n = 2000
    xy = np.stack([rng.uniform(b.x0 - 1, b.x1 + 1, n), rng.uniform(b.y0 - 1, b.y1 + 1, n)], -1)
    a, c = room_at(house, xy), room_at(m, xy)
    assert a.shape == (2000,) and (a >= 0).sum() > 1000
    # They differ at most within one pixel of a room's edge.
    assert (a != c).mean() < 0.01
    assert (room_at(m, np.array([[1e6, 1e6]])) == -1).all()


def test_free_space_lookup_is_conservative_and_vectorized(house: FloorPlan) -> None:
    free = FreeSpace.from_plan(house, robot_radius=0.2, resolution=0.05)
    rng = np.random.default_rng(2)
    b = house.bounds
    xy = np.stack([rng.uniform(b.x0, b.x1, 20000), rng.uniform(b.y0, b.y1, 20000)], -1)
    ok = free.is_free(xy)
    assert ok.shape == (20000,) and ok.dtype == bool and 0.2 < ok.mean() < 0.9
    assert free.is_free(xy.reshape(100, 200, 2)).shape == (100, 200)
    assert not free.is_free(np.array([[b.x0 - 5.0, b.y0], [1e9, 0.0]])).any()
    # Every free point has the full clearance from every wall and furniture footprint.
    rects = [w.rect for w in house.walls] + [f.footprint for f in house.furniture]
    p = xy[ok]
    for r in rects:
        dx = np.maximum(np.maximum(r.x0 - p[:, 0], p[:, 0] - r.x1), 0)
        dy = np.maximum(np.maximum(r.y0 - p[:, 1], p[:, 1] - r.y1), 0)
        assert (np.hypot(dx, dy) >= 0.2 - 1e-9).all()
    assert (room_at(house, p) >= 0).mean() > 0.97  # free means inside the house
    walls_only = FreeSpace.from_plan(house, include_furniture=False)
    assert walls_only.grid.sum() > free.grid.sum()
    assert (walls_only.grid | ~free.grid).all()


def test_free_space_sampling(house: FloorPlan) -> None:
    free = FreeSpace.from_plan(house)
    assert ndimage.label(free.grid)[1] == 1
    rng = np.random.default_rng(3)
    pts = free.sample(rng, 500)
    assert pts.shape == (500, 2) and free.is_free(pts).all()
    for room in house.rooms[:3]:
        p = free.sample(rng, 200, room_id=room.id)
        assert free.is_free(p).all() and (room_at(house, p) == room.id).all()
    ids = [house.rooms[0].id, house.rooms[1].id]
    p = free.sample(rng, 400, room_id=ids)
    assert set(room_at(house, p).tolist()) == set(ids)
    # Uniform: the share of samples per room follows the free area per room.
    big = free.sample(np.random.default_rng(4), 20000)
    share = np.mean(room_at(house, big) == house.rooms[0].id)
    cells = (free.grid & (free.room_ids == house.rooms[0].id)).sum() / free.grid.sum()
    assert abs(share - cells) < 4 * np.sqrt(cells * (1 - cells) / 20000) + 0.01
    np.testing.assert_array_equal(free.sample(np.random.default_rng(5), 10),
                                  free.sample(np.random.default_rng(5), 10))  # fmt: skip
    with pytest.raises(ConfigError, match="no free space"):
        free.sample(rng, 1, room_id=999)
    with pytest.raises(ConfigError, match="n: expected an integer >= 0"):
        free.sample(rng, -1)


def test_free_space_of_two_rooms() -> None:
    plan = two_rooms()
    free = FreeSpace.from_plan(plan, robot_radius=0.2, resolution=0.02)
    pts = np.array([[1.5, 1.5], [0.35, 1.5], [0.45, 1.5], [3.05, 1.4], [3.05, 0.9], [4.5, 1.25],
                    [4.5, 1.8]])  # fmt: skip
    # Centre; too near the wall; clear; in the door; beside the door jamb; on the table; beside it.
    assert free.is_free(pts).tolist() == [True, False, True, True, False, False, True]
    assert ndimage.label(free.grid)[1] == 1
