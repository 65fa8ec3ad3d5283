"""Camera and LIDAR in pybullet scenes, against independent geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pfnets.world.bullet import pybullet
from pfnets.world.plan import TEXTURES, Light, Surface
from pfnets.world.scene import HouseScene, texture_image
from pfnets.world.sensors import SensorConfig, Sensors, lidar_angles


@pytest.fixture(scope="module")
def sensors(room_plan):
    with HouseScene(room_plan) as scene:
        yield Sensors(scene)


def ray_to_walls(plan, x, y, angle, max_range=10.0, step=0.001):
    """Independent reference: march along a 2-D ray until it enters a wall rectangle."""
    for s in np.arange(0.0, max_range, step):
        px, py = x + s * math.cos(angle), y + s * math.sin(angle)
        if any(w.rect.contains(px, py) for w in plan.walls):
            return s
    return max_range


def test_depth_matches_ray_cast_for_wall_straight_ahead(sensors, room_plan):
    # Facing the x = 6 wall from (0.5, 2): nothing but that wall ahead on the optical axis.
    pose = np.array([0.5, 2.0, 0.0])
    _, depth = sensors.camera(pose)
    expected = ray_to_walls(room_plan, 0.5, 2.0, 0.0)
    centre = depth[27:29, 27:29].mean()
    assert expected == pytest.approx(5.5, abs=0.002)
    assert centre == pytest.approx(expected, abs=0.03)
    # Planar depth of a wall perpendicular to the axis is the same in every column.
    assert np.ptp(depth[27, 22:34]) < 0.05


def test_depth_matches_ray_cast_at_an_angle(sensors, room_plan):
    pose = np.array([1.0, 1.0, 0.3])
    _, depth = sensors.camera(pose)
    expected = ray_to_walls(room_plan, 1.0, 1.0, 0.3)
    assert depth[27:29, 27:29].mean() == pytest.approx(expected, rel=0.02)


def test_lidar_w_matches_ray_cast_against_walls(sensors, room_plan):
    pose = np.array([0.6, 2.0, 0.0])  # the table top (0.7 m) and a leg are ahead
    lidar_w = sensors.lidar(pose, walls_only=True)
    angles = lidar_angles(sensors.config)
    for i in (0, 13, 27, 40, 53):
        expected = ray_to_walls(room_plan, 0.6, 2.0, angles[i])
        assert lidar_w[i] == pytest.approx(expected, abs=0.005)


def test_furniture_in_depth_not_in_map(room_plan):
    pose = np.array([1.75, 1.0, math.pi / 2])  # facing the cabinet (y 3.2..4.0), 2.2 m away
    with HouseScene(room_plan) as scene:
        _, depth = Sensors(scene).camera(pose)
    with HouseScene(room_plan.without_furniture()) as scene:
        _, bare = Sensors(scene).camera(pose)
    assert depth[28, 28] == pytest.approx(2.2, abs=0.03)
    assert bare[28, 28] == pytest.approx(3.0, abs=0.03)  # the wall at y = 4 behind it
    from pfnets.world.house_maps import rasterize

    walls = rasterize(room_plan).walls
    bare_walls = rasterize(room_plan.without_furniture()).walls
    assert np.array_equal(walls, bare_walls)


def test_lidar_sees_furniture_walls_only_does_not(room_plan):
    with HouseScene(room_plan) as scene:
        s = Sensors(scene)
        pose = np.array([1.75, 1.0, math.pi / 2])
        assert s.lidar(pose)[27] == pytest.approx(2.2, abs=0.01)
        assert s.lidar(pose, walls_only=True)[27] == pytest.approx(3.0, abs=0.01)


def test_frame_shapes_types_and_downsampling(room_plan):
    pose = np.array([2.0, 2.0, 1.0])
    with HouseScene(room_plan) as scene:
        frame = Sensors(scene).read(pose)
        big = Sensors(scene, SensorConfig(render_size=112)).read(pose)
    assert frame.rgb.shape == (56, 56, 3) and frame.rgb.dtype == np.uint8
    assert frame.depth.shape == (56, 56) and frame.depth.dtype == np.float32
    assert frame.lidar.shape == (54,) and frame.lidar_w.shape == (54,)
    assert 0 < frame.depth.min() and frame.depth.max() <= 10.0
    assert big.rgb.shape == (56, 56, 3)
    # Rendering larger then pooling approximates the direct render.
    assert np.abs(big.depth - frame.depth).mean() < 0.1
    assert frame.rgb.std() > 5  # textured, lit walls: not a flat image


def test_lidar_angles_span_fov_left_to_right():
    a = lidar_angles(SensorConfig())
    assert len(a) == 54
    assert a[0] > 0 > a[-1]
    assert a[0] == pytest.approx(math.radians(30) - math.radians(60) / 108)
    assert np.allclose(np.diff(a), -math.radians(60) / 54)


def test_bad_sensor_name(sensors):
    with pytest.raises(ValueError, match="unknown sensor"):
        sensors.read(np.zeros(3), ("sonar",))
    with pytest.raises(ValueError, match="render_size"):
        SensorConfig(render_size=60)


@pytest.mark.parametrize("texture", TEXTURES)
def test_textures_are_deterministic_and_tinted(texture):
    s = Surface((0.9, 0.2, 0.1), texture, 5)
    a, b = texture_image(s), texture_image(s)
    assert a.shape == (64, 64, 3) and np.array_equal(a, b)
    assert a[..., 0].mean() > 2 * a[..., 1].mean()  # the colour tints the pattern


def test_walls_beyond_the_depth_range_still_render(make_room):
    # A 30 m hall: the far wall is 29.5 m away, beyond depth_max = 10 m.
    with HouseScene(make_room(30.0, 4.0, furniture=False)) as scene:
        rgb, depth = Sensors(scene).camera(np.array([0.5, 2.0, 0.0]))
    assert depth[28, 28] == pytest.approx(10.0)
    # Not the renderer's white background: the wall's tiles colour (0.7, 0.5, 0.5), lit.
    r, g, b = rgb[27:29, 27:29].reshape(-1, 3).mean(0)
    assert r > g + 10 and r < 250


def test_a_frame_the_renderer_leaves_a_hole_in_is_rendered_again_whole():
    # Train house 135 of the small preset, a pose its gen4 generation met: the tiny
    # renderer leaves the floor's far triangle unrasterized there (278 black pixels of NaN
    # depth on gen5's house); 0.1 mm further along the heading the frame is whole.
    from pfnets.data.config import preset
    from pfnets.data.generate import make_house

    config = preset("small")
    pose = np.array([13.107214094586928, 4.706391112302535, 3.0774264846252537])
    with HouseScene(make_house(config, 0, "train", 135), eye_height=1.2) as scene:
        sensors = Sensors(scene, config.sensor)
        # The frame as the renderer gives it has the hole (the rule is exercised) ...
        x, y, theta = pose
        scene.show_in_view(x, y, theta, math.tan(math.radians(config.sensor.fov_deg) / 2))
        eye = [x, y, config.sensor.camera_height]
        ahead_of_eye = [x + math.cos(theta), y + math.sin(theta), eye[2]]
        view = pybullet.computeViewMatrix(eye, ahead_of_eye, [0, 0, 1])
        assert not np.isfinite(sensors._render(scene, view, Light())[1]).all()
        # ... and the camera's frame is whole.
        rgb, depth = sensors.camera(pose)
        assert np.isfinite(depth).all() and depth.min() > 0.3
        # The frame 0.1 mm on, rendered directly, is the same frame.
        ahead = pose + [1e-4 * np.cos(pose[2]), 1e-4 * np.sin(pose[2]), 0.0]
        rgb2, depth2 = sensors.camera(ahead)
        np.testing.assert_array_equal(rgb, rgb2)
        np.testing.assert_array_equal(depth, depth2)


def test_pixels_sample_their_centres(make_room):
    # A level camera over an empty floor: row v sees the floor at planar depth
    # h f / (v + 1/2 - S/2) below the horizon, column u a side wall 1 m away at
    # f / (u + 1/2 - S/2) (pybullet's tiny renderer samples pixel corners unless the
    # principal point is shifted half a pixel, as Sensors does).
    f = 28 / math.tan(math.radians(30))
    with HouseScene(make_room(20.0, 20.0, furniture=False)) as scene:
        s = Sensors(scene)
        _, floor = s.camera(np.array([1.0, 10.0, 0.0]))
        _, wall = s.camera(np.array([10.0, 1.0, 0.0]))  # the y = 0 wall 1 m to the right
    rows = np.arange(40, 56)
    np.testing.assert_allclose(floor[rows, 28], 1.2 * f / (rows + 0.5 - 28), rtol=1e-3)
    cols = np.arange(44, 56)
    np.testing.assert_allclose(wall[28, cols], f / (cols + 0.5 - 28), rtol=1e-3)


def test_the_lidar_is_made_from_the_depth_frame(sensors, room_plan):
    # The table's top (0.7-0.75 m, x 3-4, y 1.5-2.5) stands 2.4 m ahead: in the camera's
    # view and the LIDAR's band, it shortens the beam, where a plane cast at 0.3 m would
    # pass under it (between its legs) to the wall 5.4 m away.
    pose = np.array([0.6, 2.0, 0.0])
    frame = sensors.read(pose, ("depth", "lidar", "lidar_w"))
    assert frame.lidar[27] == pytest.approx(2.4, abs=0.02)
    assert frame.lidar_w[27] == pytest.approx(5.4, abs=0.01)
    from pfnets.world.depth_scan import depth_to_scan

    c = sensors.config
    scan = depth_to_scan(frame.depth, c.fov_deg, c.camera_height, c.depth_max, c.depth_scan)
    np.testing.assert_array_equal(frame.lidar, scan)  # render_size = image_size here


def test_a_fixture_is_in_the_scene_not_on_the_map(room_plan):
    # A kitchen counter 0.9 m high along the east wall (x 5.4-6): the camera and the LIDAR
    # see it, the map and LIDAR-W do not (House3D's maps leave SUNCG's fixtures out).
    from dataclasses import replace

    from pfnets.world.house_maps import rasterize
    from pfnets.world.plan import Rect, Wall

    counter = Wall(Rect(5.4, 0.5, 6.0, 3.5), 0.9, Surface((0.9, 0.9, 0.9)), False, "counter", 0)
    plan = replace(room_plan.without_furniture(), walls=room_plan.walls + (counter,))
    assert not counter.on_map and plan.map_walls() == room_plan.walls
    m = rasterize(plan)
    u, v = np.floor(m.world_to_pixel(np.array(counter.rect.center))).astype(int)
    assert m.walls[v, u] == 0
    assert np.array_equal(m.walls, rasterize(room_plan).walls)
    with HouseScene(plan) as scene, Sensors(scene) as s:
        frame = s.read(np.array([1.0, 2.0, 0.0]), ("depth", "lidar", "lidar_w"))
    assert frame.depth[40, 28] == pytest.approx(4.4, abs=0.03)  # its front, below the horizon
    assert frame.lidar[27] == pytest.approx(4.4, abs=0.02)
    assert frame.lidar_w[27] == pytest.approx(5.0, abs=0.02)  # the wall behind it
