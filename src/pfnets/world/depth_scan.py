"""The paper's simulated LIDAR: a planar laser scan made from a depth image.

The paper's LIDAR "transforms a depth image to a 2-D laser scan" (following SeDAR,
Mendez et al. 2017): 54 beams over the camera's 60 degrees. It is not a plane cast
at one height: it sees what the camera sees, so furniture of any height inside the
camera's view shortens a beam (a table top as well as a chair leg), and an object
below the camera's view near the robot is not seen at all.

The transformation (:func:`depth_to_scan`), as depth-image-to-laser-scan converters
with a height band do it:

1. back-project every pixel (row v, column u) of the planar depth image to 3-D:
   with ``f = (W / 2) / tan(fov / 2)`` and the pixel's centre, its height above the
   floor is ``z = camera_height + d (H / 2 - v - 1/2) / f``;
2. keep the pixels whose point lies in the height band
   ``min_height <= z <= max_height`` (the floor and what is above the robot's
   reach are left out) and whose depth is a return (``d < depth_max``);
3. per image column, the nearest kept point: its planar depth ``d_u`` (no point:
   no return);
4. beam i, at ``a_i = fov_scan / 2 - (i + 1/2) fov_scan / n`` from the heading (left
   positive, :func:`pfnets.geometry.scan_angles`), crosses the image at
   ``u* = W / 2 - f tan(a_i)``, between the centres of columns ``u0`` and ``u0 + 1``
   (``u0 + 1/2 <= u* < u0 + 3/2``). The beam's planar depth is interpolated between
   the two linearly in inverse depth, which is exact for a plane seen in both (the
   inverse planar depth of a plane is affine in the image coordinates), capped at
   ``1 + SAME_SURFACE`` times the nearer column's depth (:data:`SAME_SURFACE`): within
   a surface the cap never binds; across an edge (a chair before a wall, or a column
   with no point) the beam reads at most 15 % beyond the nearer column. The beam reads
   ``d / cos(a_i)``, ``max_range`` when it has no point or the range is beyond. The
   rule grows with each column's depth, so adding an object to a scene never
   lengthens a beam: LIDAR <= LIDAR-W, beam by beam.

Shapes: depth (H, W) float metres, planar (along the optical axis, as a depth camera
reports it), row 0 the top, column 0 the left; the scan (n,) float32 metres, beam 0
leftmost.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pfnets.errors import ConfigError, ShapeError, check_count
from pfnets.geometry import scan_angles

__all__ = ["DepthScanConfig", "depth_to_scan", "SAME_SURFACE"]

#: How far beyond the nearer of its two columns a beam may read, as a share of that
#: column's depth: above the change of depth between neighbouring columns on one surface
#: (a wall seen at 80 degrees incidence changes by ~10 % per column at 56 columns over
#: 60 degrees), below that across an object's edge.
SAME_SURFACE = 0.15


@dataclass(frozen=True)
class DepthScanConfig:
    """The depth-image LIDAR's layout (the paper's: 54 beams over the camera's 60 degrees).

    Attributes:
        beams: the scan's beam count.
        fov_deg: the scan's field of view, degrees (at most the camera's).
        min_height, max_height: the height band above the floor, metres, whose points
            make the scan (the floor below it, what the robot passes under above it).
        max_range: metres read by a beam with no point (and the farthest range read).
    """

    beams: int = 54
    fov_deg: float = 60.0
    min_height: float = 0.1
    max_height: float = 2.0
    max_range: float = 10.0

    def __post_init__(self) -> None:
        check_count("beams", self.beams)
        if not 0 < self.fov_deg < 180:
            raise ConfigError(f"fov_deg: expected 0 < fov_deg < 180, got {self.fov_deg}")
        if not 0 <= self.min_height < self.max_height:
            raise ConfigError(
                f"min_height, max_height: expected 0 <= min_height < max_height, got "
                f"{self.min_height}, {self.max_height}"
            )
        if not self.max_range > 0:
            raise ConfigError(f"max_range: expected > 0, got {self.max_range}")


def depth_to_scan(
    depth: np.ndarray,
    camera_fov_deg: float,
    camera_height: float,
    depth_max: float,
    config: DepthScanConfig = DepthScanConfig(),  # noqa: B008 (frozen)
) -> np.ndarray:
    """The laser scan (n,) float32 metres of a planar ``depth`` image (H, W) metres, taken
    by a level camera of horizontal field of view ``camera_fov_deg`` (square pixels)
    ``camera_height`` metres above the floor; depths ``>= depth_max`` (or not finite)
    are no return. The transformation is the module's."""
    if depth.ndim != 2:
        raise ShapeError(f"depth: expected a (H, W) image, got shape {depth.shape}")
    if config.fov_deg > camera_fov_deg:
        raise ConfigError(
            f"fov_deg: the scan's {config.fov_deg} degrees exceed the camera's {camera_fov_deg}"
        )
    h, w = depth.shape
    f = (w / 2) / math.tan(math.radians(camera_fov_deg) / 2)
    d = np.asarray(depth, np.float64)
    rise = (h / 2 - np.arange(h) - 0.5) / f  # (H,): height gained per metre of depth
    z = camera_height + d * rise[:, None]
    kept = np.isfinite(d) & (d < depth_max) & (z >= config.min_height) & (z <= config.max_height)
    nearest = np.where(kept, d, np.inf).min(axis=0)  # (W,) planar depth per column
    angles = scan_angles(config.beams, config.fov_deg)
    at = w / 2 - f * np.tan(angles) - 0.5  # (n,) the beam's place in column-centre units
    u0 = np.clip(np.floor(at).astype(np.int64), 0, w - 1)
    u1 = np.minimum(u0 + 1, w - 1)
    t = np.clip(at - u0, 0.0, 1.0)
    d0, d1 = nearest[u0], nearest[u1]
    with np.errstate(divide="ignore"):  # 1 / 0 where both columns miss: no return
        blended = 1.0 / ((1.0 - t) / d0 + t / d1)
    # Both terms grow with each column's depth, so their minimum does too: an object
    # added to the scene never lengthens a beam. Within a surface the interpolation is
    # below the cap; across an edge the cap keeps the beam near the nearer column.
    planar = np.minimum(blended, (1.0 + SAME_SURFACE) * np.minimum(d0, d1))
    ranges = planar / np.cos(angles)
    return np.minimum(ranges, config.max_range).astype(np.float32)
