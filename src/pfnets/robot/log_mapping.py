"""Occupancy grid mapping with known poses: a map from laser scans and their poses.

The textbook inverse sensor model in log-odds: every scan's beams are traced from the
laser's pixel to the endpoint's pixel (Bresenham); the pixels passed get
``log_odds_free`` (evidence of free space), the endpoint's pixel ``log_odds_hit``,
each clamped to +-``clamp``. A reading at the sensor's maximum (no return) or past
``usable_range`` marks free space up to ``usable_range`` and no hit. A pixel then is
occupied where its probability exceeds ``occupied_thresh``, free below
``free_thresh`` and unknown in between (untouched pixels are unknown).

Scored against the same scans the map was built from, a filter looks better than it
is: :func:`build_map` uses the even-numbered scans by default, and
``pfnets localize`` reports its errors on the odd-numbered ones.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from pfnets.errors import ConfigError, LogFileError
from pfnets.io.carmen import CarmenLog
from pfnets.io.rosmap import FREE, OCCUPIED, UNKNOWN, OccupancyMap

__all__ = ["MappingConfig", "RESOLUTIONS", "build_map", "scan_indices", "integrate_scans"]

#: The resolutions a map is built at, metres per pixel (least, most): finer makes a
#: building's map gigabytes (1e-6 m does not fit in memory), coarser a few pixels.
RESOLUTIONS = (0.01, 1.0)


@dataclass(frozen=True)
class MappingConfig:
    """How :func:`build_map` turns scans into an occupancy grid.

    Attributes:
        resolution: metres per pixel, within :data:`RESOLUTIONS`.
        scans: ``even`` (scans 0, 2, 4, ...: the default, so that the odd ones stay
            unseen for scoring), ``odd`` or ``all``.
        usable_range: beams are trusted up to this range, metres.
        no_return: a reading at or above this is "no return" (None: the log's
            largest reading minus 1 mm, the sensor's saturation value).
        log_odds_hit, log_odds_free, clamp: the inverse sensor model.
        occupied_thresh, free_thresh: probabilities for occupied / free pixels.
        margin: metres of unknown border around the scanned area.
    """

    resolution: float = 0.05
    scans: str = "even"
    usable_range: float = 30.0
    no_return: float | None = None
    log_odds_hit: float = 3.0
    log_odds_free: float = -0.4
    clamp: float = 5.0
    occupied_thresh: float = 0.65
    free_thresh: float = 0.196
    margin: float = 1.0

    def __post_init__(self) -> None:
        if self.scans not in ("even", "odd", "all"):
            raise ConfigError(f"scans: expected even, odd or all, got {self.scans!r}")
        least, most = RESOLUTIONS
        if not least <= self.resolution <= most:
            raise ConfigError(
                f"resolution: expected {least} to {most} metres per pixel, got {self.resolution}"
            )
        if not (self.usable_range > 0 and self.margin >= 0):
            raise ConfigError(
                f"usable_range, margin: expected > 0 and >= 0, got {self.usable_range}, "
                f"{self.margin}"
            )
        if not (self.log_odds_hit > 0 > self.log_odds_free and self.clamp > 0):
            raise ConfigError(
                "log_odds_hit, log_odds_free, clamp: expected log_odds_hit > 0 > log_odds_free "
                f"and clamp > 0, got {self.log_odds_hit}, {self.log_odds_free}, {self.clamp}"
            )
        if not 0 <= self.free_thresh < self.occupied_thresh <= 1:
            raise ConfigError(
                "free_thresh, occupied_thresh: expected 0 <= free_thresh < occupied_thresh <= 1, "
                f"got {self.free_thresh}, {self.occupied_thresh}"
            )


def scan_indices(count: int, which: str) -> np.ndarray:
    """The scan indices ``which`` (``even``, ``odd``, ``all``) of ``count`` scans."""
    if which == "all":
        return np.arange(count)
    return np.arange(0 if which == "even" else 1, count, 2)


@njit(cache=True)
def integrate_scans(log_odds, origin_x, origin_y, res, poses, ranges, angles, usable, no_return,
                    hit, free, clamp):  # fmt: skip  # pragma: no cover (compiled)
    """Add scans to ``log_odds`` (H, W) float32 in place.

    ``poses`` (N, 3) laser poses, ``ranges`` (N, n) metres, ``angles`` (n,) radians in
    the laser frame. Pixels outside the grid are skipped.
    """
    h, w = log_odds.shape
    for s in range(poses.shape[0]):
        x, y, th = poses[s, 0], poses[s, 1], poses[s, 2]
        u0 = int(math.floor((x - origin_x) / res))
        v0 = int(math.floor((y - origin_y) / res))
        for j in range(angles.shape[0]):
            z = ranges[s, j]
            endpoint = z < no_return and z <= usable and z > 0.0
            reach = z if endpoint else usable
            a = th + angles[j]
            u1 = int(math.floor((x + reach * math.cos(a) - origin_x) / res))
            v1 = int(math.floor((y + reach * math.sin(a) - origin_y) / res))
            # Bresenham from (u0, v0) to (u1, v1): free on the way, a hit at the end.
            du, dv = abs(u1 - u0), -abs(v1 - v0)
            su = 1 if u0 < u1 else -1
            sv = 1 if v0 < v1 else -1
            err = du + dv
            u, v = u0, v0
            while True:
                last = u == u1 and v == v1
                if 0 <= u < w and 0 <= v < h:
                    value = log_odds[v, u] + (hit if (last and endpoint) else free)
                    log_odds[v, u] = min(max(value, -clamp), clamp)
                if last:
                    break
                e2 = 2 * err
                if e2 >= dv:
                    err += dv
                    u += su
                if e2 <= du:
                    err += du
                    v += sv


def build_map(
    log: CarmenLog,
    config: MappingConfig = MappingConfig(),  # noqa: B008 (immutable)
    indices: Sequence[int] | None = None,
) -> OccupancyMap:
    """The occupancy map of ``log``'s scans at their poses (the corrected poses of a
    corrected log), the scans chosen by ``config.scans`` or explicit ``indices``.

    Raises LogFileError when the log has no scan or the scans differ in beam layout.
    """
    if not log.scans:
        raise LogFileError(f"{log.path}: no laser scans to build a map from")
    picked = np.asarray(
        indices if indices is not None else scan_indices(len(log.scans), config.scans)
    )
    scans = [log.scans[i] for i in picked]
    layouts = {(len(s.angles), float(s.angles[0]), float(s.angles[-1])) for s in scans}
    if len(layouts) > 1:
        raise LogFileError(f"{log.path}: scans differ in beam layout {sorted(layouts)}")
    poses = np.stack([s.pose for s in scans]).astype(np.float64)
    ranges = np.stack([s.ranges for s in scans]).astype(np.float64)
    angles = scans[0].angles.astype(np.float64)
    no_return = config.no_return if config.no_return is not None else log.no_return()
    # The grid covers every pose and every trusted endpoint, plus the margin.
    reach = np.where((ranges < no_return) & (ranges <= config.usable_range), ranges, 0.0)
    a = poses[:, 2:3] + angles[None]
    xs = np.concatenate([poses[:, 0], (poses[:, 0:1] + reach * np.cos(a)).ravel()])
    ys = np.concatenate([poses[:, 1], (poses[:, 1:2] + reach * np.sin(a)).ravel()])
    res = config.resolution
    x0 = math.floor((xs.min() - config.margin) / res) * res
    y0 = math.floor((ys.min() - config.margin) / res) * res
    w = int(math.ceil((xs.max() + config.margin - x0) / res))
    h = int(math.ceil((ys.max() + config.margin - y0) / res))
    log_odds = np.zeros((h, w), np.float32)
    integrate_scans(
        log_odds,
        x0,
        y0,
        res,
        poses,
        ranges,
        angles,
        config.usable_range,
        no_return,
        config.log_odds_hit,
        config.log_odds_free,
        config.clamp,
    )
    p = 1.0 / (1.0 + np.exp(-log_odds.astype(np.float64)))
    grid = np.full((h, w), UNKNOWN, np.int8)
    touched = log_odds != 0
    grid[touched & (p < config.free_thresh)] = FREE
    grid[touched & (p > config.occupied_thresh)] = OCCUPIED
    return OccupancyMap(grid, res, (x0, y0), config.occupied_thresh, config.free_thresh)
