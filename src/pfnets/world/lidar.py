"""A planar LIDAR without pybullet: rays cast on grids of the house at the scanner's height.

Not the datasets' LIDAR (that is made from the depth frame, as the paper's:
:mod:`pfnets.world.sensors`): this is a laser cast in one horizontal plane, as a
robot's scanner, for the real-robot bridge and for comparisons. A beam is horizontal,
at ``SensorConfig.lidar_height`` above the floor, so what it can hit is the plan's 2-D
cut at that height: a grid per house of the pixels whose centres lie in

- every wall the map shows (the house's walls and structure) that reaches the
  scanner's height: the walls-only scan, the house as the map shows it;
- every wall, fixture, furniture and wall-detail part (a :class:`~pfnets.world.plan.Box3`)
  whose ``[z0, z1]`` holds the scanner's height. Closed: a bed's frame whose
  top is at the scanner's height stops the beam (pybullet lets a ray lying in a
  box's face through: through the bed, between its frame and its mattress).

These are the bodies of the pybullet scene's collision boxes (walls from the floor
to their height; the parts as boxes), so the ranges are pybullet's ``rayTestBatch``
ranges to the grid's resolution (:data:`LIDAR_RESOLUTION`, 1 cm). The rays are cast
by :func:`pfnets.raycast.cast_rays_serial` (sphere tracing on the grid's distance
transform). Where the range errs: a box's outline on the grid is its pixels' edges,
within half a pixel of its faces and unbiased (a pixel is occupied when its centre
is inside), which along the beam is that over the cosine of the incidence; and the
caster, stepping half a pixel at a time next to an obstacle, stops up to half a
pixel past the first occupied pixel's edge, a quarter on average, which is taken
off every hit. Measured against pybullet (one body per box) over 2,160 scans in
8 houses, 116,640 beams of each kind: LIDAR-W median |error| 1.3 mm, 99 % within
7.8 mm, 99.8 % within 2 cells; LIDAR 1.6 mm, 99.25 % within 2 cells of rays 1 mm
below the scanner's plane (95.9 % of rays in it, which pass through beds). The beams
beyond graze an edge, a corner (a 3.5 cm chair leg) or a face: pybullet's own
range jumps within 1.5 cells of them (``tests/test_lidar.py`` states the bound).

Convention: as :mod:`pfnets.world.sensors` (beam 0 the leftmost, +fov/2 from the
heading; a beam that hits nothing within ``lidar_max`` reads ``lidar_max``).
"""

from __future__ import annotations

import numpy as np

from pfnets import raycast
from pfnets.errors import ConfigError
from pfnets.world.house_maps import rect_grid
from pfnets.world.plan import FloorPlan, Rect
from pfnets.world.sensor_config import SensorConfig, SensorFrame, lidar_angles

__all__ = ["LIDAR_RESOLUTION", "GridLidar"]

#: Resolution of the LIDAR's grids, metres per pixel (the map's is 2 cm).
LIDAR_RESOLUTION = 0.01
#: Empty margin around the house on the LIDAR's grids, metres: the ray caster's exit ring
#: (the grid's outermost pixels) lies outside every wall.
_MARGIN = 0.05
#: Mean distance, pixels, that a hit of :func:`pfnets.raycast.cast_rays` lies past the
#: occupied pixel's edge along the beam (taken off every hit).
_OVERSHOOT = 0.25


class GridLidar:
    """LIDAR and LIDAR-W scans of one house, cast on grids built from its plan alone.

    Each grid (walls only, or walls and furniture) is built the first time a scan of its
    kind is asked for: (H, W) pixels of ``resolution`` metres over the plan's bounds plus
    a margin of 5 cm: for a 300 m^2 house at 1 cm about 3 million pixels, 3 MB, built in
    30-50 ms.

    Args:
        plan: the house.
        config: sensor parameters (beams, field of view, height, range).
        resolution: metres per pixel of the grids.
    """

    def __init__(
        self,
        plan: FloorPlan,
        config: SensorConfig = SensorConfig(),
        resolution: float = LIDAR_RESOLUTION,
    ) -> None:
        self.plan = plan
        self.config = config
        self.resolution = resolution
        angles = lidar_angles(config)
        self._cos = np.cos(angles).astype(np.float32)
        self._sin = np.sin(angles).astype(np.float32)
        self._grids: dict[bool, tuple[np.ndarray, tuple[float, float]]] = {}

    def occupancy(self, walls_only: bool = False) -> tuple[np.ndarray, tuple[float, float]]:
        """The (H, W) bool grid a scan casts on (True: a body at the scanner's height) and
        its origin (x, y) metres; the pixel convention of :mod:`pfnets.world.house_maps`."""
        h = self.config.lidar_height
        walls = self.plan.map_walls() if walls_only else self.plan.walls
        rects = [w.rect for w in walls if w.height >= h]
        if not walls_only:
            parts = (p for item in self.plan.furniture + self.plan.details for p in item.parts)
            rects += [Rect(p.x0, p.y0, p.x1, p.y1) for p in parts if p.z0 <= h <= p.z1]
        return rect_grid(self.plan, rects, self.resolution, _MARGIN)

    def scan(self, pose: np.ndarray, walls_only: bool = False) -> np.ndarray:
        """Ranges (n,) float32 metres at ``pose`` (3,); ``walls_only`` gives LIDAR-W."""
        if walls_only not in self._grids:
            grid, origin = self.occupancy(walls_only)
            self._grids[walls_only] = (raycast.distance_grid(grid), origin)
        dist, (ox, oy) = self._grids[walls_only]
        states = np.asarray(pose, np.float32).reshape(1, 3)
        out = np.empty((1, len(self._cos)), np.float32)
        lidar_max = self.config.lidar_max
        raycast.cast_rays_serial(dist, ox, oy, self.resolution, states, self._cos, self._sin,
                          lidar_max, out)  # fmt: skip
        ranges = out[0]
        # The caster stops at its first step inside an occupied pixel, found in steps of
        # half a pixel along the beam: on average a quarter pixel past the pixel's edge.
        hit = ranges < lidar_max
        ranges[hit] -= np.float32(_OVERSHOOT * self.resolution)
        return ranges

    def read(
        self, pose: np.ndarray, sensors: tuple[str, ...] = ("lidar", "lidar_w")
    ) -> SensorFrame:
        """The scans named in ``sensors`` (``lidar``, ``lidar_w``) at ``pose`` (3,), as
        :meth:`Sensors.read <pfnets.world.sensors.Sensors.read>` gives them."""
        other = set(sensors) - {"lidar", "lidar_w"}
        if other:
            raise ConfigError(
                f"GridLidar reads lidar and lidar_w only, got {sorted(other)}; the camera "
                "needs pfnets.world.sensors.Sensors"
            )
        return self.fill(SensorFrame(), pose, sensors)

    def fill(self, frame: SensorFrame, pose: np.ndarray, sensors: tuple[str, ...]) -> SensorFrame:
        """``frame`` with the scans named in ``sensors`` at ``pose`` (3,) set; other names
        (the camera's) are left to the caller. Returns ``frame``."""
        if "lidar" in sensors:
            frame.lidar = self.scan(pose)
        if "lidar_w" in sensors:
            frame.lidar_w = self.scan(pose, walls_only=True)
        return frame
