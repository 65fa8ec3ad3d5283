"""Summary statistics of a generated dataset, per split (``pfnets data stats``).

Besides the houses' counts and areas, the motion and what it shows (read from
each house file's ``poses``, ``odometry_true`` and, where the dataset has it,
``lidar_w``):

- ``turn_share``: the share of steps that are turns in place, i.e. whose true
  odometry has no translation;
- ``near_wall_share_0.5m`` and ``near_wall_share_1m``: the share of frames
  whose median LIDAR-W range (over the beams) is under 0.5 m and 1.0 m: the
  robot faces a wall that close (None where the dataset has no ``lidar_w``);
- ``mean_path_area_m2``: the area a trajectory covers, as the mean over
  trajectories of the area of the union of the :data:`COVER_CELL` (0.25 m)
  grid cells the robot's centre passes through on its T moves (each straight
  move sampled every 5 cm; the last ends at the last pose composed with the
  last odometry);
- ``mean_seen_area_m2``: the area a trajectory sees, as the mean over
  trajectories of the area of the union of the same cells that a LIDAR-W beam
  crosses on its way to its hit (sampled every half cell; None without
  ``lidar_w``). A robot that faces walls from close up sees little of the house.

And what the map does not show:

- ``furniture_per_room``: the plans' furniture pieces per room; ``objects_per_room``:
  the furniture and the fixtures (closets, counters, islands, baths, ...), every
  object the map does not show but the scene holds;
- ``open_share_0.3m`` and ``open_share_1.2m`` (the camera's height): of those objects'
  cross-section at that height, the share (by area) of the parts that stand more than
  :data:`OPEN_M` (0.15 m) clear of every wall the map shows: how much of the clutter
  stands in the open, not against a wall (a piece against a wall only shortens the
  beams that hit that wall);
- ``unmapped_beam_share``: the share of ``lidar`` beams that read more than
  :data:`UNMAPPED_M` (0.2 m) short of LIDAR-W at the same pose, i.e. that hit an
  object the map does not show (None without both scans).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from pfnets.data.config import SPLITS
from pfnets.data.files import DatasetError, open_house_file
from pfnets.data.layout import house_files
from pfnets.geometry import compose, scan_angles
from pfnets.world.plan import FloorPlan, Rect

__all__ = [
    "COVER_CELL",
    "NEAR_WALL_M",
    "OPEN_M",
    "SECTION_HEIGHTS",
    "cross_section_area",
    "section_key",
    "UNMAPPED_M",
    "dataset_stats",
    "house_motion_stats",
    "motion_stats",
    "near_key",
    "split_motion_stats",
    "stats_markdown",
]

#: Side of the grid cells the covered and seen areas count, metres.
COVER_CELL = 0.25
#: Median LIDAR-W ranges under which a frame counts as facing a wall, metres.
NEAR_WALL_M: tuple[float, ...] = (0.5, 1.0)
#: How much shorter than LIDAR-W a LIDAR beam reads when it hits an unmapped object, metres.
UNMAPPED_M = 0.2
#: Spacing of the samples along a move (path area), metres.
_PATH_STEP = 0.05
#: Cross-sections: their heights (the planar scanner's, the camera's), and how far clear
#: of the map's walls a part stands "in the open", metres.
SECTION_HEIGHTS: tuple[float, ...] = (0.3, 1.2)
OPEN_M = 0.15


def cross_section_area(plan: FloorPlan, height: float) -> tuple[float, float]:
    """Of the objects the map does not show (furniture and fixtures), the area of their
    cross-section at ``height`` metres, m^2: (that of the parts that stand clear, more
    than :data:`OPEN_M`, of every map wall; all of it). A part against a wall counts
    whole as against it (a sofa's base, its back), a leg or a table's top in the open
    as in the open."""
    rects = [w.rect for w in plan.walls if not w.on_map and w.height >= height]
    rects += [Rect(p.x0, p.y0, p.x1, p.y1) for f in plan.furniture for p in f.parts
              if p.z0 <= height <= p.z1]  # fmt: skip
    if not rects:
        return 0.0, 0.0
    parts = np.array([(r.x0, r.y0, r.x1, r.y1) for r in rects])  # (P, 4)
    walls = np.array([(w.rect.x0, w.rect.y0, w.rect.x1, w.rect.y1) for w in plan.map_walls()])
    # The gap between two axis-aligned rectangles along x and y (0 where they overlap).
    gx = np.maximum(0.0, np.maximum(walls[None, :, 0] - parts[:, None, 2],
                                    parts[:, None, 0] - walls[None, :, 2]))  # fmt: skip
    gy = np.maximum(0.0, np.maximum(walls[None, :, 1] - parts[:, None, 3],
                                    parts[:, None, 1] - walls[None, :, 3]))  # fmt: skip
    clear = np.hypot(gx, gy).min(axis=1) > OPEN_M
    area = (parts[:, 2] - parts[:, 0]) * (parts[:, 3] - parts[:, 1])
    return float(area[clear].sum()), float(area.sum())


def section_key(height: float) -> str:
    """The stats key of the open share of the cross-section at ``height`` metres."""
    return f"open_share_{height:g}m"


def _cells_area(xy: np.ndarray) -> float:
    """Area (m^2) of the union of the COVER_CELL cells holding the points ``xy`` (N, 2) m."""
    ij = np.floor(xy / COVER_CELL).astype(np.int64)
    ij -= ij.min(axis=0)
    w = int(ij[:, 0].max()) + 1
    seen = np.zeros((int(ij[:, 1].max()) + 1) * w, bool)
    seen[ij[:, 1] * w + ij[:, 0]] = True
    return float(seen.sum()) * COVER_CELL**2


def _path_points(poses: np.ndarray) -> np.ndarray:
    """(M, 2) points every <= 5 cm along the straight moves between the poses (T, 3)."""
    a, b = poses[:-1, :2], poses[1:, :2]
    n = max(1, math.ceil(float(np.linalg.norm(b - a, axis=1).max(initial=0.0)) / _PATH_STEP))
    f = np.linspace(0.0, 1.0, n + 1)
    return (a[:, None] + f[None, :, None] * (b - a)[:, None]).reshape(-1, 2)


def _beam_points(poses: np.ndarray, ranges: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """(M, 2) points along each beam (T, n) from its pose (T, 3) to its hit, half a cell apart."""
    step = COVER_CELL / 2
    r = ranges.ravel()
    counts = np.maximum(1, np.ceil(r / step).astype(np.int64))
    beam = np.repeat(np.arange(r.size), counts)
    # The k-th sample of a beam lies (k + 1/2) steps out, the last one at most at its hit.
    k = np.arange(beam.size) - np.repeat(np.cumsum(counts) - counts, counts)
    d = np.minimum((k + 0.5) * step, r[beam])
    heading = (poses[:, 2:3] + angles[None, :]).ravel()
    unit = np.stack([np.cos(heading), np.sin(heading)], axis=1)
    origin = np.repeat(poses[:, :2], ranges.shape[1], axis=0)
    return origin[beam] + d[:, None] * unit[beam]


def motion_stats(
    poses: np.ndarray,
    odometry_true: np.ndarray,
    lidar_w: np.ndarray | None = None,
    lidar_angles: np.ndarray | None = None,
    near: tuple[float, ...] = NEAR_WALL_M,
    lidar: np.ndarray | None = None,
) -> dict:
    """Sums over trajectories of the motion figures (module docstring), to be pooled.

    Args:
        poses: (N, T, 3) metres and radians; odometry_true: (N, T, 3).
        lidar_w: (N, T, n) ranges in metres, or None; lidar_angles: (n,) beam directions
            relative to the heading, radians (needed with ``lidar_w``).
        near: the near-wall thresholds, metres.
        lidar: (N, T, n) the LIDAR's ranges in metres at the same poses, or None.

    Returns:
        ``trajectories``, ``steps``, ``turns``, ``path_area_m2`` (summed over
        trajectories) and, with ``lidar_w``, ``frames``, ``near`` (one count per
        threshold) and ``seen_area_m2``; with both scans ``beams`` and ``unmapped``
        (the beams :data:`UNMAPPED_M` short of LIDAR-W).
    """
    poses = np.asarray(poses, np.float64)
    odo = np.asarray(odometry_true, np.float64)
    # The last recorded step's motion leads to one more pose.
    path = np.concatenate([poses, compose(poses[:, -1:], odo[:, -1:])], axis=1)
    out: dict = {
        "trajectories": int(poses.shape[0]),
        "steps": int(odo.shape[0] * odo.shape[1]),
        # A forward move is >= forward_min; a turn's translation is exactly 0.
        "turns": int((np.hypot(odo[..., 0], odo[..., 1]) < 1e-6).sum()),
        "path_area_m2": sum(_cells_area(_path_points(p)) for p in path),
    }
    if lidar_w is not None:
        if lidar_angles is None:
            raise DatasetError("motion_stats: lidar_w needs lidar_angles")
        ranges = np.asarray(lidar_w, np.float64)
        median = np.median(ranges, axis=-1)
        out["frames"] = int(median.size)
        out["near"] = [int((median < m).sum()) for m in near]
        out["seen_area_m2"] = sum(
            _cells_area(_beam_points(p, r, lidar_angles))
            for p, r in zip(poses, ranges, strict=True)
        )
        if lidar is not None:
            short = ranges - np.asarray(lidar, np.float64)
            out["beams"], out["unmapped"] = int(short.size), int((short > UNMAPPED_M).sum())
    return out


def near_key(metres: float) -> str:
    """The name of the near-wall share for ``metres``: ``near_wall_share_0.5m``, ``..._1m``."""
    return f"near_wall_share_{metres:g}m"


def _pooled(parts: list[dict], near: tuple[float, ...]) -> dict[str, float | None]:
    """The figures of the module docstring from :func:`motion_stats` sums (None where absent)."""
    n = sum(p["trajectories"] for p in parts)
    steps = sum(p["steps"] for p in parts)
    lidar = all("frames" in p for p in parts)
    frames = sum(p["frames"] for p in parts) if lidar else 0
    out: dict[str, float | None] = {
        "turn_share": round(sum(p["turns"] for p in parts) / steps, 4),
        "mean_path_area_m2": round(sum(p["path_area_m2"] for p in parts) / n, 2),
    }
    for i, m in enumerate(near):
        out[near_key(m)] = round(sum(p["near"][i] for p in parts) / frames, 4) if lidar else None
    out["mean_seen_area_m2"] = (
        round(sum(p["seen_area_m2"] for p in parts) / n, 2) if lidar else None
    )
    both = all("beams" in p for p in parts)
    out["unmapped_beam_share"] = (
        round(sum(p["unmapped"] for p in parts) / sum(p["beams"] for p in parts), 4)
        if both
        else None
    )
    return out


def house_motion_stats(f, near: tuple[float, ...] = NEAR_WALL_M) -> dict:
    """:func:`motion_stats` of one open house file ``f`` (h5py.File), lidar_w and lidar
    where it has them."""
    lidar_w = f["lidar_w"][()] if "lidar_w" in f else None
    lidar = f["lidar"][()] if "lidar" in f and lidar_w is not None else None
    angles = None
    if lidar_w is not None:
        sensor = json.loads(f.attrs["config"])["sensor"]
        angles = scan_angles(int(sensor["lidar_beams"]), float(sensor["lidar_fov_deg"]))
    return motion_stats(f["poses"][()], f["odometry_true"][()], lidar_w, angles, near, lidar)


def split_motion_stats(
    files: list[Path], near: tuple[float, ...] = NEAR_WALL_M
) -> dict[str, float | None]:
    """The motion figures (module docstring) pooled over the house files ``files``."""
    parts = []
    for path in files:
        with open_house_file(path) as f:
            parts.append(house_motion_stats(f, near))
    return _pooled(parts, near)


def dataset_stats(root: str | Path) -> dict:
    """Houses, rooms, trajectories, steps, areas, bytes per step and the motion figures
    (module docstring), per split and overall.

    Reads each house file's attributes, floor plan, poses, true odometry and LIDAR-W
    (no image data).
    """
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{root}: no such dataset directory")
    out: dict = {"root": str(root), "splits": {}}
    # Counts (int) and, once filled in, means and ratios (float).
    totals: dict[str, Any] = {
        "houses": 0,
        "rooms": 0,
        "furniture": 0,
        "objects": 0,
        "trajectories": 0,
        "steps": 0,
        "bytes": 0,
        **{f"{kind}_{h:g}": 0 for h in SECTION_HEIGHTS for kind in ("open", "section")},
    }
    building, room, motion = [], [], []
    for split in SPLITS:
        files = house_files(root / split)
        if not files:
            continue
        s: dict[str, Any] = dict.fromkeys(totals, 0)
        b_areas, r_areas, s_motion = [], [], []
        for path in files:
            with open_house_file(path) as f:
                plan = FloorPlan.from_json(bytes(f["plan"][()]).decode())
                n, t = f["poses"].shape[:2]
                s_motion.append(house_motion_stats(f))
            s["houses"] += 1
            s["rooms"] += len(plan.rooms)
            s["furniture"] += len(plan.furniture)
            s["objects"] += len(plan.furniture) + len(plan.walls) - len(plan.map_walls())
            for h in SECTION_HEIGHTS:
                open_m2, all_m2 = cross_section_area(plan, h)
                s[f"open_{h:g}"] += open_m2
                s[f"section_{h:g}"] += all_m2
            s["trajectories"] += n
            s["steps"] += n * t
            s["bytes"] += path.stat().st_size
            b_areas.append(plan.building_area)
            r_areas += [r.rect.area for r in plan.rooms]
        s["mean_building_area_m2"] = round(sum(b_areas) / len(b_areas), 2)
        s["mean_room_area_m2"] = round(sum(r_areas) / len(r_areas), 2)
        _object_shares(s)
        s["bytes_per_step"] = round(s["bytes"] / s["steps"], 1) if s["steps"] else 0.0
        out["splits"][split] = {**s, **_pooled(s_motion, NEAR_WALL_M)}
        for k in totals:
            totals[k] += s[k]
        building += b_areas
        room += r_areas
        motion += s_motion
    if not out["splits"]:
        raise DatasetError(f"{root}: no house files under train/, valid/ or test/")
    totals["mean_building_area_m2"] = round(sum(building) / len(building), 2)
    totals["mean_room_area_m2"] = round(sum(room) / len(room), 2)
    _object_shares(totals)
    totals["bytes_per_step"] = round(totals["bytes"] / totals["steps"], 1)
    out.update(totals)
    out.update(_pooled(motion, NEAR_WALL_M))
    return out


def _object_shares(s: dict[str, Any]) -> None:
    """Fill in the per-room counts and the open shares of the cross-sections of ``s``."""
    s["furniture_per_room"] = round(s["furniture"] / s["rooms"], 2)
    s["objects_per_room"] = round(s["objects"] / s["rooms"], 2)
    for h in SECTION_HEIGHTS:
        area = s[f"section_{h:g}"]
        s[section_key(h)] = round(s[f"open_{h:g}"] / area, 4) if area else None


def stats_markdown(stats: dict) -> str:
    """A Markdown table of :func:`dataset_stats`'s result."""
    cols = [
        "houses",
        "rooms",
        "trajectories",
        "steps",
        "mean_building_area_m2",
        "mean_room_area_m2",
        "bytes_per_step",
        "turn_share",
        near_key(0.5),
        near_key(1.0),
        "mean_path_area_m2",
        "mean_seen_area_m2",
        "furniture_per_room",
        "objects_per_room",
        *(section_key(h) for h in SECTION_HEIGHTS),
        "unmapped_beam_share",
    ]
    heads = [
        "houses",
        "rooms",
        "trajectories",
        "steps",
        "building m^2",
        "room m^2",
        "bytes/step",
        "turns",
        "median LIDAR-W < 0.5 m",
        "< 1.0 m",
        "path m^2",
        "seen m^2",
        "furniture / room",
        "objects / room",
        *(f"open at {h:g} m" for h in SECTION_HEIGHTS),
        "LIDAR beams on unmapped objects",
    ]
    lines = ["| split | " + " | ".join(heads) + " |", "|---" * (len(cols) + 1) + "|"]
    rows = [(name, s) for name, s in stats["splits"].items()] + [("all", stats)]
    for name, s in rows:
        cells = ("-" if s[c] is None else str(s[c]) for c in cols)
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
