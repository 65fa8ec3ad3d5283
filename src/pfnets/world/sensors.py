"""The robot's sensors in a :class:`~pfnets.world.scene.HouseScene`: camera and LIDAR.

Convention: a pose is (x, y, theta) in metres and radians (``pfnets.geometry``).
The camera sits at the robot's centre, ``camera_height`` above the floor,
looking along theta with a level optical axis; image row 0 is the top, column 0
the left. Depth is planar depth (distance along the optical axis, as a depth
camera reports it), in metres, clipped to ``depth_max``. LIDAR beams are cast
horizontally from the robot's centre at ``lidar_height``; beam 0 is the
leftmost (+fov/2 from the heading), beam n-1 the rightmost, matching image
columns; a beam that hits nothing within ``lidar_max`` reads ``lidar_max``.
LIDAR sees walls and furniture; LIDAR-W sees walls only, i.e. the house as the
map shows it. The LIDARs do not use pybullet: they cast on grids of the plan at
the scanner's height (:class:`~pfnets.world.lidar.GridLidar`).
"""

from __future__ import annotations

import math

import numpy as np

from pfnets.errors import ConfigError
from pfnets.timing import StageTimes, timed
from pfnets.world.bullet import pybullet
from pfnets.world.house_maps import room_at
from pfnets.world.lidar import GridLidar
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
    """Renders camera frames and casts LIDAR beams in one scene.

    The camera is lit as the plan says: the plan's ``light_direction`` and the
    ``light`` of the room the robot is in (colour, ambient and diffuse levels;
    a pose in a door takes the nearest room's).

    Args:
        scene: the house world.
        config: sensor parameters.
        light_direction: direction towards the light (3,), for pybullet's shading;
            None takes the plan's.
        times: when given, collects the seconds of the stages ``render``, ``room lookup``
            (the camera's light) and ``lidar`` (see :mod:`pfnets.timing`).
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
        self._projection = pybullet.computeProjectionMatrixFOV(
            fov=config.fov_deg, aspect=1.0, nearVal=config.near, farVal=self._far
        )
        self._lidar = GridLidar(plan, config)
        # Square images: the horizontal field of view is the vertical one.
        self._tan_half_fov = math.tan(math.radians(config.fov_deg) / 2)

    def camera(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Render RGB (S, S, 3) uint8 and planar depth (S, S) float32 metres at ``pose`` (3,)."""
        c = self.config
        x, y, theta = (float(v) for v in pose)
        with timed(self.times, "room lookup"):
            room = self._room_of(x, y)
        light = self._lights.get(room, Light())
        with timed(self.times, "render"):
            self.scene.show_in_view(x, y, theta, self._tan_half_fov)
            for nudge in (0.0, _NUDGE):
                ex, ey = x + nudge * math.cos(theta), y + nudge * math.sin(theta)
                eye = [ex, ey, c.camera_height]
                target = [ex + math.cos(theta), ey + math.sin(theta), c.camera_height]
                view = pybullet.computeViewMatrix(eye, target, [0, 0, 1])
                rgb, depth = self._render(view, light)
                # At isolated poses (1 frame in 187,600 of the small preset) the tiny
                # renderer leaves a large triangle crossing the near plane unrasterized:
                # black pixels of NaN depth. The same frame from 0.1 mm further on is whole.
                if np.isfinite(depth).all():
                    break
            return rgb, depth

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

    def _render(self, view: list[float], light: Light) -> tuple[np.ndarray, np.ndarray]:
        """RGB (S, S, 3) uint8 and planar depth (S, S) float32 metres with ``view``, ``light``."""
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
            physicsClientId=self.scene.client,
        )
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(n, n, 4)[:, :, :3]
        zbuf = np.asarray(zbuf, dtype=np.float64).reshape(n, n)
        # OpenGL depth buffer -> distance along the optical axis.
        far, near = self._far, c.near
        depth = far * near / (far - (far - near) * zbuf)
        depth = np.minimum(depth, c.depth_max).astype(np.float32)
        if n != c.image_size:
            f = n // c.image_size
            rgb = _pool(rgb.astype(np.float32), f).round().astype(np.uint8)
            depth = _pool(depth, f).astype(np.float32)
        return rgb, depth

    def lidar(self, pose: np.ndarray, walls_only: bool = False) -> np.ndarray:
        """Ranges (n,) float32 metres at ``pose`` (3,); ``walls_only`` gives LIDAR-W
        (:meth:`GridLidar.scan <pfnets.world.lidar.GridLidar.scan>`)."""
        return self._lidar.scan(pose, walls_only)

    def read(self, pose: np.ndarray, sensors: tuple[str, ...] = SENSOR_NAMES) -> SensorFrame:
        """Every sensor named in ``sensors`` (from :data:`SENSOR_NAMES`) at ``pose`` (3,)."""
        unknown = set(sensors) - set(SENSOR_NAMES)
        if unknown:
            raise ConfigError(
                f"unknown sensor(s) {sorted(unknown)}; expected some of {SENSOR_NAMES}"
            )
        frame = SensorFrame()
        if "rgb" in sensors or "depth" in sensors:
            rgb, depth = self.camera(pose)
            frame.rgb = rgb if "rgb" in sensors else None
            frame.depth = depth if "depth" in sensors else None
        with timed(self.times, "lidar"):
            return self._lidar.fill(frame, pose, sensors)


def _pool(image: np.ndarray, f: int) -> np.ndarray:
    """Average-pool the first two axes of ``image`` by an integer factor ``f``."""
    h, w = image.shape[:2]
    return image.reshape(h // f, f, w // f, f, *image.shape[2:]).mean(axis=(1, 3))
