"""Helpers shared by several test modules (importable because pytest puts tests/ on sys.path)."""

from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np


def clearance(plan, xy: np.ndarray) -> np.ndarray:
    """Exact distance (m) from each point (N, 2) to the nearest wall or furniture footprint."""
    rects = [w.rect for w in plan.walls] + [f.footprint for f in plan.furniture]
    lo = np.array([[r.x0, r.y0] for r in rects])
    hi = np.array([[r.x1, r.y1] for r in rects])
    d = np.maximum(np.maximum(lo[None] - xy[:, None], xy[:, None] - hi[None]), 0.0)
    return np.linalg.norm(d, axis=-1).min(axis=1)


def carmen_head(src: Path, dst: Path, scans: int, offset: float | None = None) -> Path:
    """Write to ``dst`` the lines of the CARMEN log ``src`` (.gz) up to its ``scans``-th
    scan (and the ODOM lines after it, before the next scan); ``offset``: rewrite the
    front laser's mounting offset (metres) as well. Returns ``dst``."""
    out, n = [], 0
    for line in gzip.open(src, "rt"):
        if line.startswith("FLASER"):
            n += 1
            if n > scans:
                break
        if offset is not None and line.startswith("PARAM robot_frontlaser_offset"):
            line = f"PARAM robot_frontlaser_offset {offset} nohost 0\n"
        out.append(line)
    dst.write_text("".join(out))
    return dst
