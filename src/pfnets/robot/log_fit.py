"""How well a run's scans fit the map at its estimates, and the warnings that follow.

A filter always returns an estimate, even on a map of another building, a map read at
the wrong resolution, or scans with no valid range; without corrected poses to score
against, nothing else would say so. The filter's own evidence does: where the estimate
is right, nearly every beam ends at a wall of the map. Measured on the shared Radish
logs (the likelihood field, tracking; the median over the scans of the share of a
scan's valid beams that end within 0.15 m of an occupied pixel):

| run | mean error (m) | beams at a wall | beams in unknown space |
|---|---|---|---|
| ACES on its own map | 0.045 | 0.99 | 0.17 |
| ACES on MIT CSAIL's map | 29.0 | 0.50 | 0.47 |
| ACES on its map read at 1.25 x its resolution | 34.1 | 0.41 | 0.59 |
| ACES on its map read at 0.8 x | 22.5 | 0.45 | 0.63 |

(at the corrected poses: 0.98 ACES, 1.00 MIT CSAIL, 0.98 freiburg-079.) So a median under
:data:`MIN_WALL_SHARE` warns that the scans do not fit the map.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from pfnets.io import CarmenLog, OccupancyMap

__all__ = ["MIN_VALID_SHARE", "MIN_WALL_SHARE", "fit_warnings", "scan_fit"]

#: The median share of a scan's valid beams ending at a wall under which a run warns.
MIN_WALL_SHARE = 0.8
#: The share of valid readings (0 < r < "no return") under which a run warns.
MIN_VALID_SHARE = 0.1


def scan_fit(
    log: CarmenLog, grid: OccupancyMap, poses: np.ndarray, tolerance: float = 0.15
) -> dict[str, Any]:
    """The fit of ``log``'s scans seen from ``poses`` (N, 3) laser poses (x m, y m,
    theta rad) on ``grid``: per scan, the share of its readings that are valid (over
    0.01 m and under the log's "no return" value) and, of those, the shares whose
    endpoint lies within ``tolerance`` metres of an occupied pixel (``at a wall``) and in
    unknown space or off the map; the medians over the scans (None where no scan has a
    valid reading)."""
    from scipy.ndimage import distance_transform_edt

    gap = distance_transform_edt(~grid.walls) * grid.resolution
    h, w = grid.shape
    no_return = log.no_return()
    valid, wall, unknown = [], [], []
    for scan, (x, y, theta) in zip(log.scans, np.asarray(poses, np.float64), strict=True):
        ok = (scan.ranges > 0.01) & (scan.ranges < no_return)
        valid.append(ok.mean() if len(ok) else 0.0)
        if not ok.any():
            continue
        r, a = scan.ranges[ok], theta + scan.angles[ok]
        u = np.floor((x + r * np.cos(a) - grid.origin[0]) / grid.resolution).astype(int)
        v = np.floor((y + r * np.sin(a) - grid.origin[1]) / grid.resolution).astype(int)
        inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        ui, vi = u[inside], v[inside]
        wall.append(float((gap[vi, ui] < tolerance).sum()) / len(r))
        unknown.append(1.0 - float((grid.occupancy[vi, ui] >= 0).sum()) / len(r))
    median = lambda xs: float(np.median(xs)) if xs else None  # noqa: E731
    return {
        "tolerance_m": tolerance,
        "valid_share": float(np.mean(valid)) if valid else 0.0,
        "scans_without_valid_reading": int(sum(1 for s in valid if s == 0)),
        "wall_share_median": median(wall),
        "unknown_share_median": median(unknown),
    }


def fit_warnings(fit: dict[str, Any], map_name: str) -> list[str]:
    """One line per problem :func:`scan_fit`'s ``fit`` shows, naming the map."""
    out = []
    if fit["valid_share"] < MIN_VALID_SHARE:
        out.append(
            f"only {fit['valid_share']:.0%} of the scans' readings are valid ranges (the "
            f"rest 0, negative or 'no return'): the estimate is the odometry's alone"
        )
    wall = fit["wall_share_median"]
    if wall is not None and wall < MIN_WALL_SHARE:
        out.append(
            f"the scans do not fit {map_name} at the estimates: a median {wall:.0%} of a "
            f"scan's beams end within {fit['tolerance_m']:g} m of its walls (a run that "
            f"tracks: 98-99 %) and {fit['unknown_share_median']:.0%} in unknown space; "
            f"a map of another place, or read at the wrong resolution?"
        )
    return out
