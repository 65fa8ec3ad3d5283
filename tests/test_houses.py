"""The houses as a whole over 50 random houses: built-ins, details, lighting, statistics.

Rates are measured over houses 1000-1049 of the default generator; the bounds
sit well inside what the configured probabilities give (noted per line), so a
generator that stops making a feature fails, and one that makes it as stated passes.
"""

from __future__ import annotations

import shutil
from dataclasses import replace

import h5py
import numpy as np
import pytest
from scipy import ndimage

from pfnets.data.dataset import TrajectoryDataset
from pfnets.data.files import GENERATION, DatasetError
from pfnets.world.bullet import pybullet
from pfnets.world.fitout import STRUCTURE, FitOutConfig
from pfnets.world.floorplan import FloorPlanConfig, generate_floorplan, generate_house
from pfnets.world.furniture import FurnitureConfig, door_zones
from pfnets.world.house_maps import FreeSpace, rasterize, room_at
from pfnets.world.plan import FIXTURE_KINDS, STRUCTURE_KINDS, FloorPlan, Light
from pfnets.world.scene import HouseScene
from pfnets.world.sensors import Sensors

SEEDS = range(1000, 1050)


@pytest.fixture(scope="module")
def houses() -> list[FloorPlan]:
    return [generate_house(s) for s in SEEDS]


def _share(houses: list[FloorPlan], category: str, kinds: tuple[str, ...]) -> float:
    hits = [
        any(w.room == r.id and w.kind in kinds for w in h.built_ins())
        for h in houses
        for r in h.rooms
        if r.category == category
    ]
    return float(np.mean(hits))


def test_built_ins_occur_at_their_stated_rates(houses: list[FloorPlan]) -> None:
    assert _share(houses, "kitchen", ("counter",)) == 1.0  # p = 1
    assert _share(houses, "bedroom", ("closet",)) >= 0.65  # p = 0.8
    assert _share(houses, "bathroom", ("bathtub", "shower")) >= 0.8  # 1 - 0.4^2 = 0.84
    assert 0.2 <= _share(houses, "living_room", ("chimney_breast",)) <= 0.7  # p = 0.5
    # A large living room is rarely one empty space: columns, partial walls, open kitchen.
    big = [(h, r) for h in houses for r in h.rooms if r.category == "living_room"
           and r.rect.area >= 45]  # fmt: skip
    filled = [len([w for w in h.built_ins() if w.room == r.id]) >= 3 for h, r in big]
    assert big and np.mean(filled) >= 0.8
    rooms = [(h, r) for h in houses for r in h.rooms]
    # Most rooms are no plain rectangle any more (their free floor has a built-in in it).
    assert np.mean([any(w.room == r.id for w in h.built_ins()) for h, r in rooms]) >= 0.75
    stairs = np.mean([any(w.kind == "stairs" for w in h.walls) for h in houses])
    assert 0.15 <= stairs <= 0.6  # hallway 0.35, living room 0.25, at most one
    assert all(sum(w.kind == "stairs" for w in h.walls) <= 1 for h in houses)
    # Structure is full height in the room's wall finish; fixtures are lower or their own.
    for h in houses:
        for w in h.built_ins(STRUCTURE):
            assert w.height == h.wall_height


def test_details_occur_at_their_stated_rates_and_heights(houses: list[FloorPlan]) -> None:
    rooms = [(h, r) for h in houses for r in h.rooms if r.category != "storage"]
    with_window = [any(d.kind == "window" and d.room == r.id for d in h.details) for h, r in rooms]
    assert np.mean(with_window) >= 0.7
    assert np.mean([any(d.kind == "baseboard" for d in h.details) for h in houses]) >= 0.7
    pictures = [d for h in houses for d in h.details if d.kind == "picture"]
    assert len(pictures) >= 2 * len(houses)
    for h in houses:
        frames = [d for d in h.details if d.kind == "door_frame"]
        lintels = [d for d in h.details if d.kind == "lintel"]
        assert len(frames) == len(lintels) == len(h.doors)
        for d in h.details:
            z0 = min(p.z0 for p in d.parts)
            z1 = max(p.z1 for p in d.parts)
            if d.kind == "window":  # at camera height (1.2 m), above a 0.3 m LIDAR
                assert 0.7 <= z0 < 1.2 < z1 <= h.wall_height
            if d.kind == "lintel":
                assert 2.0 - 1e-6 <= z0 and z1 == h.wall_height
            if z0 < 0.3 < z1:  # the LIDAR plane cuts radiators, door trims, fireboxes only
                assert d.kind in ("radiator", "door_frame", "fireplace"), d.kind
    # Lighting differs between rooms and houses.
    assert len({r.light for h in houses for r in h.rooms}) > len(houses)


def test_area_statistics_are_within_tolerance_of_the_paper(houses: list[FloorPlan]) -> None:
    areas = np.array([r.rect.area for h in houses for r in h.rooms])
    building = np.mean([h.building_area for h in houses])
    assert abs(building - 206.0) <= 0.15 * 206.0, building
    assert abs(areas.mean() - 37.0) <= 0.25 * 37.0, areas.mean()
    assert areas.max() <= FloorPlanConfig().max_room_area
    assert np.median(areas) < areas.mean()  # skewed as real homes: many small, few large


def test_every_room_is_reachable_and_nothing_blocks_a_door(houses: list[FloorPlan]) -> None:
    zones_cfg = FurnitureConfig()
    for h in houses:
        free = FreeSpace.from_plan(h, robot_radius=0.2, connected=False)
        labels, n = ndimage.label(free.grid)
        sizes = np.bincount(labels.ravel())
        sizes[0] = 0
        main = int(np.argmax(sizes))
        for room in h.rooms:  # some free floor of every room lies in the one component
            assert (free.grid & (labels == main) & (free.room_ids == room.id)).any(), (
                h.seed,
                room.id,
            )
        for d in h.doors:
            assert free.is_free(np.array(d.rect.center)), (h.seed, d)
        zones = door_zones(h, zones_cfg)
        for z in zones:
            for w in h.built_ins():
                assert not w.rect.intersects(z), (h.seed, w.kind)
            for f in h.furniture:
                assert not f.footprint.intersects(z), (h.seed, f.kind)


def test_the_map_shows_structure_but_no_fixture_furniture_or_detail(
    houses: list[FloorPlan],
) -> None:
    # House3D's maps show SUNCG's walls, not its objects: the fixtures (closets, counters,
    # islands, baths, showers, cupboards, stairs) stand in the scene, off the map.
    fixtures = structure = 0
    for h in houses:
        m = rasterize(h)
        assert np.array_equal(m.walls, rasterize(h.as_mapped()).walls)
        for w in h.built_ins():
            u, v = np.floor(m.world_to_pixel(np.array(w.rect.center))).astype(int)
            assert m.walls[v, u] == (w.kind in STRUCTURE_KINDS), w.kind
            fixtures += w.kind in FIXTURE_KINDS
            structure += w.kind in STRUCTURE_KINDS
        plain = rasterize(replace(h, walls=tuple(w for w in h.walls if w.kind == "wall")))
        assert m.walls.sum() >= plain.walls.sum()
    assert fixtures > 0 and structure > 0


def _depth_ahead(client: int, eye: np.ndarray, target: np.ndarray) -> float:
    """Planar depth (m) at the centre of a 32-pixel frame from ``eye`` towards ``target``."""
    far, near = 100.0, 0.05
    view = pybullet.computeViewMatrix(eye.tolist(), target.tolist(), [0, 0, 1])
    proj = pybullet.computeProjectionMatrixFOV(20.0, 1.0, near, far)
    _, _, _, zbuf, _ = pybullet.getCameraImage(
        32, 32, view, proj, renderer=pybullet.ER_TINY_RENDERER, physicsClientId=client
    )
    z = float(np.asarray(zbuf).reshape(32, 32)[15:17, 15:17].mean())
    return far * near / (far - (far - near) * z)


def test_every_fixture_stands_in_the_scene(houses: list[FloorPlan]) -> None:
    # Off the map, in the world: from 0.3 m in front of the face of a fixture that looks
    # towards its room's centre, at half its height, the camera sees the fixture there.
    seen = 0
    for h in houses[:8]:
        with HouseScene(h, furniture=False) as scene:
            for w in (w for w in h.walls if not w.on_map):
                r, centre = w.rect, np.array(h.room(w.room).rect.center)
                c = np.array(r.center)
                dx, dy = centre - c
                if abs(dx) * r.height >= abs(dy) * r.width:  # the face towards the centre
                    face = np.array([r.x1 if dx > 0 else r.x0, c[1]])
                    out = np.array([np.sign(dx), 0.0])
                else:
                    face = np.array([c[0], r.y1 if dy > 0 else r.y0])
                    out = np.array([0.0, np.sign(dy)])
                z = min(0.5 * w.height, 1.0)
                eye = np.append(face + 0.3 * out, z)
                assert _depth_ahead(scene.client, eye, np.append(c, z)) == pytest.approx(
                    0.3, abs=0.02
                ), (h.seed, w.kind)
                seen += 1
    assert seen >= 20


def test_fit_out_density_zero_gives_plain_rooms_and_the_layout_is_unchanged() -> None:
    plain = generate_floorplan(3, fit_out_config=FitOutConfig(density=0.0))
    fitted = generate_floorplan(3)
    assert plain.built_ins() == () and len(fitted.built_ins()) > 0
    assert plain.rooms == fitted.rooms and plain.doors == fitted.doors
    assert [w for w in fitted.walls if w.kind == "wall"] == list(plain.walls)


def test_a_room_light_reaches_the_camera_in_that_room_only() -> None:
    plan = generate_house(1001)
    free = FreeSpace.from_plan(plan)
    a, b = plan.rooms[0], plan.rooms[1]
    rng = np.random.default_rng(0)
    pa = np.r_[free.sample(rng, 1, a.id)[0], 0.3]
    pb = np.r_[free.sample(rng, 1, b.id)[0], 0.3]
    assert room_at(plan, pa[:2]) == a.id and room_at(plan, pb[:2]) == b.id
    dim = replace(
        plan, rooms=(replace(a, light=Light((0.5, 0.5, 0.5), 0.3, 0.2)),) + plan.rooms[1:]
    )
    images = []
    for p in (plan, dim):
        with HouseScene(p) as scene:
            s = Sensors(scene)
            images.append((s.camera(pa)[0].astype(float), s.camera(pb)[0].astype(float)))
    assert images[1][0].mean() < images[0][0].mean() - 20  # the dimmed room is darker
    np.testing.assert_array_equal(images[1][1], images[0][1])  # the other room is not


def test_leaving_out_hidden_wall_faces_changes_no_pixel(monkeypatch) -> None:
    import pfnets.world.scene as scene_module

    plan = generate_house(1002)
    free = FreeSpace.from_plan(plan)
    rng = np.random.default_rng(1)
    poses = np.c_[free.sample(rng, 12), rng.uniform(-np.pi, np.pi, 12)]

    def render() -> list[np.ndarray]:
        with HouseScene(plan) as scene:
            s = Sensors(scene)
            return [np.concatenate([s.camera(p)[0].ravel(), s.camera(p)[1].ravel()]) for p in poses]

    culled = render()
    hidden = sum(not f for sides in scene_module.visible_sides(plan) for f in sides)
    assert hidden > len(plan.walls)  # about half the wall faces are never seen
    monkeypatch.setattr(scene_module, "visible_sides", lambda p: [(True,) * 4] * len(p.walls))
    for a, b in zip(culled, render(), strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_dataset_of_an_older_generator_is_refused(tiny_dataset, tmp_path) -> None:
    old = tmp_path / "old"
    shutil.copytree(tiny_dataset, old)
    first = sorted((old / "test").glob("*.h5"))[0]
    with h5py.File(first, "r+") as f:
        f.attrs["generator"] = "pfnets-0.1.0/gen3"
    with pytest.raises(DatasetError, match=f"generator gen3.*{GENERATION}") as err:
        TrajectoryDataset(old, "test", sensors=("lidar_w",))
    assert str(first) in str(err.value) and "\n" not in str(err.value)
    # Reading it anyway is a choice: generation=None.
    assert len(TrajectoryDataset(old, "test", sensors=("lidar_w",), generation=None)) > 0
