"""The paper's LIDAR, a laser scan made from a depth image, against known geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pfnets.errors import ConfigError, ShapeError
from pfnets.geometry import scan_angles
from pfnets.world.depth_scan import DepthScanConfig, depth_to_scan
from pfnets.world.scene import HouseScene
from pfnets.world.sensors import SensorConfig, Sensors

FOV, HEIGHT, DEPTH_MAX, SIDE = 60.0, 1.2, 10.0, 56
ANGLES = scan_angles(54, 60.0)


def _rays(side: int = SIDE) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel of a level camera's image, the ray's left and up per metre of planar
    depth (H, W) each (pinhole, square pixels, pixel centres)."""
    f = (side / 2) / math.tan(math.radians(FOV) / 2)
    centres = np.arange(side) + 0.5
    left = np.broadcast_to((side / 2 - centres)[None, :] / f, (side, side))
    up = np.broadcast_to((side / 2 - centres)[:, None] / f, (side, side))
    return left, up


def _render(boxes: list[tuple[float, float, float, float, float, float]], wall: float):
    """Planar depth of a scene ray traced here: a floor at z = 0, a wall facing the
    camera at ``wall`` metres ahead, and axis-aligned boxes (x0, x1, y0, y1, z0, z1)
    (x ahead, y left, z up, the camera at (0, 0, HEIGHT)); no return above the wall."""
    left, up = _rays()
    depth = np.full((SIDE, SIDE), DEPTH_MAX)
    below = up < 0
    depth[below] = np.minimum(depth[below], HEIGHT / -up[below])  # the floor
    depth = np.minimum(depth, wall)
    for x0, x1, y0, y1, z0, z1 in boxes:
        # The slab method along the ray (1, left, up) d from the camera.
        lo, hi = np.zeros_like(left), np.full_like(left, np.inf)
        for origin, slope, a, b in ((0.0, 1.0, x0, x1), (0.0, left, y0, y1), (HEIGHT, up, z0, z1)):
            slope = np.broadcast_to(slope, left.shape)
            with np.errstate(divide="ignore", invalid="ignore"):
                t0, t1 = (a - origin) / slope, (b - origin) / slope
            inside = (origin >= a) & (origin <= b)
            near = np.where(slope == 0, np.where(inside, -np.inf, np.inf), np.minimum(t0, t1))
            far = np.where(slope == 0, np.where(inside, np.inf, -np.inf), np.maximum(t0, t1))
            lo, hi = np.maximum(lo, near), np.minimum(hi, far)
        hit = lo <= hi
        depth[hit] = np.minimum(depth[hit], lo[hit])
    return depth


def _scan(depth: np.ndarray, **config: float) -> np.ndarray:
    return depth_to_scan(depth, FOV, HEIGHT, DEPTH_MAX, DepthScanConfig(**config))


def test_a_wall_facing_the_camera_reads_its_distance_over_the_cosine():
    scan = _scan(_render([], wall=3.0))
    np.testing.assert_allclose(scan, 3.0 / np.cos(ANGLES), rtol=1e-6)
    # Beyond the range: max_range.
    assert (_scan(_render([], wall=3.0), max_range=2.5) == np.float32(2.5)).all()


def test_the_floor_alone_is_no_return():
    floor_only = _render([], wall=DEPTH_MAX)
    assert (_scan(floor_only) == np.float32(10.0)).all()
    # With the band reaching down to the floor the floor's points would count.
    assert (_scan(floor_only, min_height=0.0) < 10.0).any()


def test_a_box_of_known_size_and_place_shortens_the_beams_that_cross_it():
    # A chest 0.9 m high, 0.4 m deep, 2 m ahead, 0.2 to 0.8 m to the left, a wall at 5 m.
    scan = _scan(_render([(2.0, 2.4, 0.2, 0.8, 0.0, 0.9)], wall=5.0))
    lateral = 2.0 * np.tan(ANGLES)  # where each beam crosses the chest's front face
    margin = 2.0 * math.radians(60.0 / 56) * 1.5  # a column and a half of the image
    on = (lateral > 0.2 + margin) & (lateral < 0.8 - margin)
    off = (lateral < 0.2 - margin) | (lateral > 0.8 + 2 * margin)  # past its far edge too
    assert on.sum() >= 7 and off.sum() >= 30
    np.testing.assert_allclose(scan[on], 2.0 / np.cos(ANGLES[on]), rtol=1e-6)
    np.testing.assert_allclose(scan[off], 5.0 / np.cos(ANGLES[off]), rtol=1e-6)


def test_an_object_below_the_cameras_view_near_the_robot_is_not_seen():
    # The camera at 1.2 m sees the floor only from 2.08 m on (30 degrees down): a 0.3 m
    # box 1 m ahead is outside its view, and the paper's LIDAR misses it, while a 1 m one
    # (its top in view) is seen.
    low = _scan(_render([(1.0, 1.3, -0.5, 0.5, 0.0, 0.3)], wall=5.0))
    np.testing.assert_allclose(low, 5.0 / np.cos(ANGLES), rtol=1e-6)
    tall = _scan(_render([(1.0, 1.3, -0.5, 0.5, 0.0, 1.0)], wall=5.0))
    assert np.isclose(tall[27], 1.0 / np.cos(ANGLES[27]), rtol=1e-6)


def test_bad_input():
    with pytest.raises(ShapeError, match=r"depth: expected a \(H, W\) image"):
        depth_to_scan(np.zeros((2, 3, 4)), FOV, HEIGHT, DEPTH_MAX)
    with pytest.raises(ConfigError, match="exceed the camera's"):
        depth_to_scan(np.zeros((4, 4)), 45.0, HEIGHT, DEPTH_MAX)
    with pytest.raises(ConfigError, match="min_height, max_height"):
        DepthScanConfig(min_height=2.0, max_height=1.0)


@pytest.mark.parametrize("furniture", [False, True])
def test_on_a_rendered_frame_it_reads_the_walls_and_the_furniture_the_camera_sees(
    room_plan, furniture
):
    # Facing the cabinet (y 3.2 to 4.0, 1.6 m high, x 1.0 to 2.5) from (1.75, 1.0): 2.2 m
    # to its front; the wall behind it is 3.0 m away.
    plan = room_plan if furniture else room_plan.without_furniture()
    config = SensorConfig()
    with HouseScene(plan) as scene:
        _, depth = Sensors(scene, config).camera(np.array([1.75, 1.0, math.pi / 2]))
    scan = depth_to_scan(depth, config.fov_deg, config.camera_height, config.depth_max)
    centre = slice(20, 34)  # |angle| < 8 degrees: inside the cabinet's span
    expected = (2.2 if furniture else 3.0) / np.cos(ANGLES[centre])
    np.testing.assert_allclose(scan[centre], expected, atol=0.03)
    assert scan.dtype == np.float32 and scan.shape == (54,)
