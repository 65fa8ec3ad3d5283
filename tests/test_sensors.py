"""Camera and LIDAR in pybullet scenes, against independent geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pfnets.world.plan import TEXTURES, Surface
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
    # renderer left the floor's far triangle unrasterized there (301 black pixels of NaN
    # depth); 0.1 mm further along the heading the frame is whole.
    from pfnets.data.config import preset
    from pfnets.data.generate import make_house

    config = preset("small")
    pose = np.array([13.107214094586928, 4.706391112302535, 3.0774264846252537])
    with HouseScene(make_house(config, 0, "train", 135), eye_height=1.2) as scene:
        sensors = Sensors(scene, config.sensor)
        rgb, depth = sensors.camera(pose)
        assert np.isfinite(depth).all() and depth.min() > 1.0
        # The frame 0.1 mm on, rendered directly, is the same frame.
        ahead = pose + [1e-4 * np.cos(pose[2]), 1e-4 * np.sin(pose[2]), 0.0]
        rgb2, depth2 = sensors.camera(ahead)
        np.testing.assert_array_equal(rgb, rgb2)
        np.testing.assert_array_equal(depth, depth2)
