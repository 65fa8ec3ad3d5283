"""The robot's sensors in a :class:`~pfnets.world.scene.HouseScene`: camera and LIDAR.

Convention: a pose is (x, y, theta) in metres and radians (``pfnets.geometry``).
The camera sits at the robot's centre, ``camera_height`` above the floor,
looking along theta with a level optical axis; image row 0 is the top, column 0
the left. Depth is planar depth (distance along the optical axis, as a depth
camera reports it), in metres, clipped to ``depth_max``.

The LIDAR is the paper's: a laser scan made from the depth frame
(:mod:`pfnets.world.depth_scan`), ``lidar_beams`` beams over ``lidar_fov_deg``, each
the nearest point of its image column in the height band ``lidar_min_height`` to
``lidar_max_height`` above the floor; beam 0 is the leftmost (+fov/2 from the
heading), matching image columns; a beam with no point within ``lidar_max`` reads
``lidar_max``. LIDAR sees what the camera sees: walls, fixtures, furniture and
details. LIDAR-W is the same sensor in the house as the map shows it
(:meth:`~pfnets.world.plan.FloorPlan.as_mapped`: walls and structure only), rendered
in a second scene. A laser cast in one horizontal plane, as a robot's, is
:class:`~pfnets.world.lidar.GridLidar` (not a dataset sensor).
"""

from __future__ import annotations

import math

import numpy as np

from pfnets.errors import ConfigError
from pfnets.timing import StageTimes, timed
from pfnets.world.bullet import pybullet
from pfnets.world.depth_scan import depth_to_scan
from pfnets.world.house_maps import room_at
from pfnets.world.plan import Light
from pfnets.world.scene import HouseScene
from pfnets.world.sensor_config import SENSOR_NAMES, SensorConfig, SensorFrame, lidar_angles

__all__ = ["SensorConfig", "SensorFrame", "Sensors", "SENSOR_NAMES", "lidar_angles"]

#: Far clipping plane of the renderer, metres (beyond any house).
_RENDER_FAR = 100.0

#: How far along its heading a camera frame is rendered again when the renderer left a
#: hole in it (metres; see :meth:`Sensors.camera`).
_NUDGE = 1e-4

#: A room's light when the plan sets none: the config's levels as they are.
_DEFAULT_LIGHT = Light()


class Sensors:
    """Renders camera frames and makes the LIDAR scans from them, in one house.

    The camera is lit as the plan says: the plan's ``light_direction`` and the
    ``light`` of the room the robot is in (colour, ambient and diffuse levels;
    a pose in a door takes the nearest room's). LIDAR-W renders a second scene, the
    house as the map shows it, built the first time it is asked for; use the sensors
    as a context manager (or call :meth:`close`) to free it.

    Args:
        scene: the house world.
        config: sensor parameters.
        light_direction: direction towards the light (3,), for pybullet's shading;
            None takes the plan's.
        times: when given, collects the seconds of the stages ``render`` (both scenes),
            ``room lookup`` (the camera's light) and ``lidar`` (the scans made from the
            depth frames; see :mod:`pfnets.timing`).
    """

    def __init__(
        self,
        scene: HouseScene,
        config: SensorConfig = SensorConfig(),
        light_direction: tuple[float, float, float] | None = None,
        times: StageTimes | None = None,
    ) -> None:
        self.scene = scene
        self.config = config
        self.times = times
        if scene.eye_height is not None and scene.eye_height != config.camera_height:
            raise ConfigError(
                f"SensorConfig.camera_height={config.camera_height}: the scene was built for "
                f"cameras at eye_height={scene.eye_height}"
            )
        plan = scene.plan
        self.light_direction = list(plan.light_direction if light_direction is None
                                    else light_direction)  # fmt: skip
        self._lights = {room.id: room.light for room in plan.rooms}
        self._room_rects = [(r.id, r.rect.x0, r.rect.y0, r.rect.x1, r.rect.y1) for r in plan.rooms]
        # The far plane lies well beyond the depth range: a far plane at depth_max would
        # also cut the RGB image, showing the background through distant walls.
        self._far = max(_RENDER_FAR, 2.0 * config.depth_max)
        projection = list(pybullet.computeProjectionMatrixFOV(
            fov=config.fov_deg, aspect=1.0, nearVal=config.near, farVal=self._far
        ))  # fmt: skip
        # The tiny renderer samples pixel (v, u) at its corner (u, v + 1) from the image's
        # top left, not at its centre (measured on a floor and a wall of known place):
        # shifting the principal point by half a pixel (1 / R in clip space) puts every
        # sample at its pixel's centre, as the camera model above (and the LIDAR's
        # back-projection, :mod:`pfnets.world.depth_scan`) takes it.
        projection[8] += 1.0 / config.render_size
        projection[9] += 1.0 / config.render_size
        self._projection = projection
        self._mapped: HouseScene | None = None
        # Square images: the horizontal field of view is the vertical one.
        self._tan_half_fov = math.tan(math.radians(config.fov_deg) / 2)

    def close(self) -> None:
        """Free LIDAR-W's scene (the main scene is the caller's)."""
        if self._mapped is not None:
            self._mapped.close()
            self._mapped = None

    def __enter__(self) -> Sensors:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def camera(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Render RGB (S, S, 3) uint8 and planar depth (S, S) float32 metres at ``pose`` (3,)."""
        rgb, depth, _ = self._frame(self.scene, pose)
        return rgb, depth

    def _frame(
        self, scene: HouseScene, pose: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """RGB (S, S, 3) uint8 and planar depth (S, S) metres at ``pose`` (3,) in ``scene``,
        and the depth as rendered (R, R) float32 metres (R = ``render_size``)."""
        c = self.config
        x, y, theta = (float(v) for v in pose)
        with timed(self.times, "room lookup"):
            room = self._room_of(x, y)
        light = self._lights.get(room, Light())
        with timed(self.times, "render"):
            scene.show_in_view(x, y, theta, self._tan_half_fov)
            for nudge in (0.0, _NUDGE):
                ex, ey = x + nudge * math.cos(theta), y + nudge * math.sin(theta)
                eye = [ex, ey, c.camera_height]
                target = [ex + math.cos(theta), ey + math.sin(theta), c.camera_height]
                view = pybullet.computeViewMatrix(eye, target, [0, 0, 1])
                rgb, depth = self._render(scene, view, light)
                # At isolated poses (1 frame in 187,600 of the small preset) the tiny
                # renderer leaves a large triangle crossing the near plane unrasterized:
                # black pixels of NaN depth. The same frame from 0.1 mm further on is whole.
                if np.isfinite(depth).all():
                    break
            if c.render_size == c.image_size:
                return rgb, depth, depth
            f = c.render_size // c.image_size
            pooled = _pool(rgb.astype(np.float32), f).round().astype(np.uint8)
            return pooled, _pool(depth, f).astype(np.float32), depth

    def _room_of(self, x: float, y: float) -> int:
        """``room_at(plan, (x, y), nearest=True)`` (-1 in a plan without rooms), answered
        without NumPy for the usual pose inside a room: a camera frame asks once."""
        room = -1
        for rid, x0, y0, x1, y1 in self._room_rects:  # room_at's test; the last room wins
            if x0 <= x < x1 and y0 <= y < y1:
                room = rid
        if room >= 0 or not self._room_rects:
            return room
        return int(room_at(self.scene.plan, np.array([x, y]), nearest=True))

    def _render(
        self, scene: HouseScene, view: list[float], light: Light
    ) -> tuple[np.ndarray, np.ndarray]:
        """RGB (R, R, 3) uint8 and planar depth (R, R) float32 metres of ``scene`` with
        ``view``, ``light`` (R = ``render_size``)."""
        c = self.config
        n = c.render_size
        _, _, rgba, zbuf, _ = pybullet.getCameraImage(
            n,
            n,
            viewMatrix=view,
            projectionMatrix=self._projection,
            renderer=pybullet.ER_TINY_RENDERER,
            flags=pybullet.ER_NO_SEGMENTATION_MASK,
            lightDirection=self.light_direction,
            lightColor=list(light.color),
            lightAmbientCoeff=light.ambient * c.light_ambient / _DEFAULT_LIGHT.ambient,
            lightDiffuseCoeff=light.diffuse * c.light_diffuse / _DEFAULT_LIGHT.diffuse,
            lightSpecularCoeff=0.0,
            shadow=0,
            physicsClientId=scene.client,
        )
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(n, n, 4)[:, :, :3]
        zbuf = np.asarray(zbuf, dtype=np.float64).reshape(n, n)
        # OpenGL depth buffer -> distance along the optical axis.
        far, near = self._far, c.near
        depth = far * near / (far - (far - near) * zbuf)
        return rgb, np.minimum(depth, c.depth_max).astype(np.float32)

    def _scan(self, depth: np.ndarray) -> np.ndarray:
        """The LIDAR scan (n,) float32 metres of a rendered depth frame (R, R) metres."""
        c = self.config
        with timed(self.times, "lidar"):
            return depth_to_scan(depth, c.fov_deg, c.camera_height, c.depth_max, c.depth_scan)

    def lidar(self, pose: np.ndarray, walls_only: bool = False) -> np.ndarray:
        """The scan (n,) float32 metres at ``pose`` (3,): LIDAR, or with ``walls_only``
        LIDAR-W (the same sensor in the house as the map shows it)."""
        if not walls_only:
            return self._scan(self._frame(self.scene, pose)[2])
        if self._mapped is None:
            plan = self.scene.plan.as_mapped()
            self._mapped = HouseScene(plan, eye_height=self.scene.eye_height)
        return self._scan(self._frame(self._mapped, pose)[2])

    def read(self, pose: np.ndarray, sensors: tuple[str, ...] = SENSOR_NAMES) -> SensorFrame:
        """Every sensor named in ``sensors`` (from :data:`SENSOR_NAMES`) at ``pose`` (3,):
        one render of the house serves the camera and the LIDAR."""
        unknown = set(sensors) - set(SENSOR_NAMES)
        if unknown:
            raise ConfigError(
                f"unknown sensor(s) {sorted(unknown)}; expected some of {SENSOR_NAMES}"
            )
        frame = SensorFrame()
        if {"rgb", "depth", "lidar"} & set(sensors):
            rgb, depth, rendered = self._frame(self.scene, pose)
            frame.rgb = rgb if "rgb" in sensors else None
            frame.depth = depth if "depth" in sensors else None
            if "lidar" in sensors:
                frame.lidar = self._scan(rendered)
        if "lidar_w" in sensors:
            frame.lidar_w = self.lidar(pose, walls_only=True)
        return frame


def _pool(image: np.ndarray, f: int) -> np.ndarray:
    """Average-pool the first two axes of ``image`` by an integer factor ``f``."""
    h, w = image.shape[:2]
    return image.reshape(h // f, f, w // f, f, *image.shape[2:]).mean(axis=(1, 3))
