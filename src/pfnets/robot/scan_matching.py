"""Laser odometry: the motion between consecutive scans by scan matching (ICP), for logs
whose wheel odometry is missing or frozen.

Some logs carry no usable odometry: the Örebro log's ODOM lines are all re-anchorings to
the corrected poses, so the raw motion chained between them is zero for 220 of its 236
steps while the robot moves 0.94 m per scan on average. A filter driven by zero motion
is lost within a few scans. Point-to-point ICP between each scan and the one before it
(:func:`match_scans`) gives the motion instead, from the scans alone (no map, no
corrected pose).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from pfnets.io.carmen import CarmenLog

__all__ = ["match_scans", "scan_odometry", "scan_points", "still_odometry"]


def scan_points(ranges: np.ndarray, angles: np.ndarray, max_range: float) -> np.ndarray:
    """(M, 2) the endpoints (metres, the laser's frame) of the readings over 0.05 m and
    under ``max_range``."""
    ok = (ranges > 0.05) & (ranges < max_range)
    return np.stack([ranges[ok] * np.cos(angles[ok]), ranges[ok] * np.sin(angles[ok])], 1)


def _rigid(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rotation (2, 2) and translation (2,) that best map ``src`` onto ``dst`` (N, 2)
    in least squares (Kabsch)."""
    cs, cd = src.mean(0), dst.mean(0)
    h = (src - cs).T @ (dst - cd)
    u, _, vt = np.linalg.svd(h)
    r = vt.T @ u.T
    if np.linalg.det(r) < 0:  # a reflection: flip the last axis
        vt[-1] *= -1
        r = vt.T @ u.T
    return r, cd - r @ cs


def match_scans(
    previous: np.ndarray,
    current: np.ndarray,
    guess: tuple[float, float, float] = (0.0, 0.0, 0.0),
    iterations: int = 40,
    max_distance: float = 1.0,
) -> tuple[np.ndarray, float]:
    """The pose (x m, y m, theta rad) of ``current``'s frame in ``previous``'s, from their
    points (M, 2) and (P, 2): point-to-point ICP from ``guess``, pairs farther than a
    gate that shrinks from ``max_distance`` to a fifth of it left out. Returns (the pose,
    the share of ``current``'s points paired within the final gate)."""
    tree = cKDTree(previous)
    x, y, th = guess
    share = 0.0
    for i in range(iterations):
        gate = max_distance * (1.0 - 0.8 * i / max(iterations - 1, 1))
        c, s = math.cos(th), math.sin(th)
        moved = current @ np.array([[c, s], [-s, c]]) + (x, y)
        dist, idx = tree.query(moved, distance_upper_bound=gate)
        pair = np.isfinite(dist)
        share = float(pair.mean()) if len(pair) else 0.0
        if pair.sum() < 10:
            break
        r, t = _rigid(moved[pair], previous[idx[pair]])
        # Compose the correction (r, t) after the current estimate.
        th += math.atan2(r[1, 0], r[0, 0])
        x, y = r @ np.array([x, y]) + t
        if abs(math.atan2(r[1, 0], r[0, 0])) < 1e-6 and np.hypot(*t) < 1e-5:
            break
    return np.array([x, y, math.atan2(math.sin(th), math.cos(th))]), share


def still_odometry(motions: np.ndarray, share: float = 0.5) -> bool:
    """Whether the odometry motions (N, 3) are zero for more than ``share`` of the steps
    (a log without usable odometry)."""
    steps = np.abs(np.asarray(motions)[1:]).sum(1)
    return len(steps) > 0 and float((steps < 1e-9).mean()) > share


def _starts(guess: np.ndarray) -> list[tuple[float, float, float]]:
    """First guesses around ``guess``: turns of up to 1.5 rad and moves of up to 3 m
    ahead or 1 m back, for robots whose scans lie far apart (Örebro's: 0.94 m and up
    to 1.3 rad between scans; along a corridor a wrong start fits almost as well)."""
    out = []
    for dth in np.linspace(-1.5, 1.5, 13):
        for dx in (-1.0, 0.0, 1.0, 2.0, 3.0):
            out.append((float(guess[0] + dx), float(guess[1]), float(guess[2] + dth)))
    return out


def best_match(previous: np.ndarray, current: np.ndarray, guess: np.ndarray) -> np.ndarray:
    """:func:`match_scans` from ``guess`` and from each of :func:`_starts` around it: the
    pose whose final pairing shares the most points (the guess's own wins within 0.01)."""
    best, best_share = match_scans(previous, current, tuple(guess))
    rough = [match_scans(previous, current, start, iterations=12) for start in _starts(guess)]
    pose, share = max(rough, key=lambda r: r[1])
    if share > best_share + 0.01:
        pose, share = match_scans(previous, current, tuple(pose))
        if share > best_share + 0.01:
            best = pose
    return best


def scan_odometry(log: CarmenLog, max_range: float = 30.0) -> np.ndarray:
    """(N, 3) the motion from scan t-1 to scan t in the frame at t-1 (row 0 zero), as
    :meth:`~pfnets.io.carmen.CarmenLog.motions`, by matching each scan with the one
    before it from the log's own (possibly zero) motion as the first guess. The laser's
    frame stands for the robot's (a mounting offset only turns the motion slightly)."""
    no_return = min(log.no_return(), max_range)
    points = [scan_points(s.ranges, s.angles, no_return) for s in log.scans]
    guesses = log.motions()
    out = np.zeros((len(points), 3))
    for t in range(1, len(points)):
        g = guesses[t]
        out[t] = best_match(points[t - 1], points[t], g)
    return out
