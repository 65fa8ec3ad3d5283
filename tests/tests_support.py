"""Helpers shared by several test modules (importable because pytest puts tests/ on sys.path)."""

from __future__ import annotations

import numpy as np


def clearance(plan, xy: np.ndarray) -> np.ndarray:
    """Exact distance (m) from each point (N, 2) to the nearest wall or furniture footprint."""
    rects = [w.rect for w in plan.walls] + [f.footprint for f in plan.furniture]
    lo = np.array([[r.x0, r.y0] for r in rects])
    hi = np.array([[r.x1, r.y1] for r in rects])
    d = np.maximum(np.maximum(lo[None] - xy[:, None], xy[:, None] - hi[None]), 0.0)
    return np.linalg.norm(d, axis=-1).min(axis=1)
