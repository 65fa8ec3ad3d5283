"""Scan-to-map matching: where on the map a scan fits best, by an exhaustive
(correlative) search over a window of poses, coarse to fine (after Olson 2009,
"Real-time correlative scan matching").

Two uses, both for robots whose motion between scans is poorly known (the Örebro log:
no wheel odometry, about 1 m and up to 76 degrees between scans; laser odometry from
consecutive scans slides along corridors and now and then turns the wrong way round):

- :class:`MatchedProposal`: a particle filter's proposal that puts a share of the
  particles, after each motion, around the pose where the scan fits the map best near
  the belief (sensor-resetting, Lenser & Veloso 2000; a mixture proposal, Thrun et al.
  2001). The observation update then weighs them as every other particle: a match
  that fits worse than the moved belief dies at the next resampling.
- :meth:`MapMatcher.global_poses`: a global start from the poses of the whole map
  where the first scan fits best, instead of a uniform belief.

Scores are the mean, over the scan's endpoints, of a Gaussian log-likelihood of the
endpoint's distance to the nearest wall (clipped at ``far``, so that clutter the map
lacks costs a bounded amount). The coarse level scores the field's maximum over each
coarse cell: a bound of every pose within half a cell at the same heading, so the best
coarse candidates hold the best fine pose, and refining stops once no candidate's bound
beats the best pose found (the branch-and-bound argument of Olson's matcher; the fine
level's half-degree turns about a coarse heading can exceed it slightly).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy.ndimage import distance_transform_edt, maximum_filter

from pfnets.errors import ConfigError
from pfnets.filtering import numpy_belief
from pfnets.geometry import wrap_angle
from pfnets.io.rosmap import OccupancyMap
from pfnets.robot.scan_matching import scan_points

__all__ = ["MapMatcher", "MatchedProposal", "endpoints"]


def endpoints(
    ranges: np.ndarray, angles: np.ndarray, max_range: float, count: int = 90
) -> np.ndarray:
    """(M, 2) float32 endpoints (metres, the laser's frame) of about ``count`` evenly
    chosen readings over 0.05 m and under ``max_range``
    (:func:`~pfnets.robot.scan_matching.scan_points`, thinned)."""
    points = scan_points(ranges, angles, max_range)
    return points[:: max(1, len(points) // count)].astype(np.float32)


class MapMatcher:
    """The likelihood field of ``grid``'s walls (``sigma`` metres, clipped at ``far``
    metres) and searches over it. ``coarse`` metres: the coarse level's cell."""

    def __init__(
        self, grid: OccupancyMap, sigma: float = 0.1, far: float = 0.2, coarse: float = 0.25
    ) -> None:
        if not (sigma > 0 and far > 0 and coarse >= grid.resolution):
            raise ConfigError(
                f"sigma, far, coarse: expected > 0 and coarse >= the map's resolution "
                f"({grid.resolution} m), got {sigma}, {far}, {coarse}"
            )
        if not grid.walls.any():
            raise ConfigError("grid: the map has no occupied pixel to match a scan against")
        self.grid, self.coarse = grid, coarse
        gap = distance_transform_edt(~grid.walls) * grid.resolution
        self.field = (-0.5 * (np.minimum(gap, far) / sigma) ** 2).astype(np.float32)
        self.floor = -0.5 * (far / sigma) ** 2  # an endpoint off the map scores as far
        k = max(1, int(round(coarse / grid.resolution)))
        # Centred on the pixel: a pose within half a coarse cell of a candidate moves
        # an endpoint by at most that much, so the maximum bounds its score.
        self.upper = maximum_filter(self.field, size=2 * (k // 2) + 1, mode="nearest")
        # The padded, flattened copies (_padded), made for the first scan scored.
        self._reach = -1
        self._flat: list[np.ndarray] = []

    def _padded(self, reach: int) -> tuple[np.ndarray, np.ndarray, int]:
        """The field and its coarse bound, flattened, with ``reach`` pixels of ``floor``
        around (so that no endpoint's index leaves them), and their padded width."""
        if reach > self._reach:
            pad = [(reach, reach), (reach, reach)]
            self._flat = [np.pad(f, pad, constant_values=self.floor).ravel()
                          for f in (self.field, self.upper)]  # fmt: skip
            self._reach = reach
        return self._flat[0], self._flat[1], self.field.shape[1] + 2 * self._reach

    def scores(
        self, points: np.ndarray, xy: np.ndarray, thetas: np.ndarray, coarse: bool = False
    ) -> np.ndarray:
        """(T, C) the mean endpoint score of ``points`` (M, 2) at positions ``xy`` (C, 2)
        metres, each taken at the centre of its map pixel, with headings ``thetas``
        (T,) rad (the coarse level's bound if ``coarse``).

        An endpoint's pixel is its offset from the pose in whole pixels (rounded) plus
        the pose's pixel: exact for a pose at a pixel centre, and it lets every
        position share one rounding per heading and endpoint."""
        g, res = self.grid, self.grid.resolution
        th = np.atleast_1d(np.asarray(thetas, np.float64))[:, None]
        c, s = np.cos(th), np.sin(th)  # (T, 1)
        px, py = points[:, 0].astype(np.float64), points[:, 1].astype(np.float64)
        du = np.floor((c * px - s * py) / res + 0.5).astype(np.intp)  # (T, M)
        dv = np.floor((s * px + c * py) / res + 0.5).astype(np.intp)
        h, w = self.field.shape
        margin = 64  # positions this far off the grid still index the padding
        iu = np.clip(np.floor((xy[:, 0] - g.origin[0]) / res).astype(np.intp), -margin, w + margin)
        iv = np.clip(np.floor((xy[:, 1] - g.origin[1]) / res).astype(np.intp), -margin, h + margin)
        reach = int(max(np.abs(du).max(initial=0), np.abs(dv).max(initial=0))) + margin + 1
        field, upper, wp = self._padded(reach)
        r = self._reach
        base = (dv + r) * wp + du + r  # (T, M)
        at = iv * wp + iu  # (C,)
        vals = (upper if coarse else field)[base[:, None, :] + at[None, :, None]]
        return vals.mean(2)

    def _grid_search(
        self, points: np.ndarray, xy: np.ndarray, thetas: np.ndarray, coarse: bool, top: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """The ``top`` best poses (top, 3) and their scores of ``xy`` (C, 2) x ``thetas``,
        the positions at their pixels' centres (where :meth:`scores` takes them)."""
        g = self.grid
        xy = (np.floor((xy - g.origin) / g.resolution) + 0.5) * g.resolution + g.origin
        table = self.scores(points, xy, thetas, coarse)
        flat = np.argsort(table, axis=None)[::-1][:top]
        ti, ci = np.unravel_index(flat, table.shape)
        return np.column_stack([xy[ci], thetas[ti]]), table[ti, ci]

    def search(
        self,
        points: np.ndarray,
        centres: np.ndarray,
        half_xy: float = 2.0,
        half_theta: float = math.radians(90.0),
        keep: int = 8,
    ) -> tuple[np.ndarray, float]:
        """The pose (3,) where ``points`` (M, 2) fit best within ``half_xy`` metres and
        ``half_theta`` rad of any of ``centres`` (S, 3), and its score: coarse cells
        (``coarse`` m, 2 degrees), then the ``keep`` best refined at the map's resolution
        and 0.5 degrees."""
        step, res = self.coarse, self.grid.resolution
        offs = np.arange(-half_xy, half_xy + 1e-9, step)
        ox, oy = np.meshgrid(offs, offs)
        grid_xy = np.column_stack([ox.ravel(), oy.ravel()])
        turns = np.arange(-half_theta, half_theta + 1e-9, math.radians(2.0))
        cands, bounds = [], []
        for c in np.atleast_2d(centres):
            p, b = self._grid_search(points, grid_xy + c[:2], c[2] + turns, True, keep)
            cands.append(p)
            bounds.append(b)
        cand, bound = np.concatenate(cands), np.concatenate(bounds)
        fine = np.arange(-step / 2, step / 2 + 1e-9, res)
        fx, fy = np.meshgrid(fine, fine)
        fine_xy = np.column_stack([fx.ravel(), fy.ravel()])
        fine_t = np.arange(-1.0, 1.0 + 1e-9, 0.5) * math.radians(1.0)
        best, best_score = cand[0], -math.inf
        for i in np.argsort(bound)[::-1]:
            if bound[i] <= best_score:  # no finer pose inside can beat the best found
                break
            p, s = self._grid_search(points, fine_xy + cand[i, :2], cand[i, 2] + fine_t, False, 1)
            if s[0] > best_score:
                best, best_score = p[0], float(s[0])
        best = best.copy()
        best[2] = wrap_angle(best[2])
        return best, best_score

    def global_poses(
        self, points: np.ndarray, count: int, theta_step: float = math.radians(5.0)
    ) -> tuple[np.ndarray, np.ndarray]:
        """The ``count`` poses (count, 3) of the whole map's free space (cells of
        ``coarse`` metres holding a known-free pixel, headings every ``theta_step``
        rad) where ``points`` (M, 2) fit best, by the coarse level's bound, and their
        bounds (count,)."""
        g, k = self.grid, max(1, int(round(self.coarse / self.grid.resolution)))
        h, w = g.free.shape
        blocks = g.free[: h // k * k, : w // k * k].reshape(h // k, k, w // k, k).any((1, 3))
        v, u = np.nonzero(blocks)
        xy = np.column_stack([(u + 0.5) * k, (v + 0.5) * k]) * g.resolution + g.origin
        thetas = np.arange(-math.pi, math.pi, theta_step)
        per = max(1, min(len(xy), count))  # a heading keeps at most ``count`` of its cells
        poses, scores = [], []
        for t in thetas:
            s = self.scores(points, xy, np.array([t]), coarse=True)[0]
            idx = np.argpartition(s, -per)[-per:]
            poses.append(np.column_stack([xy[idx], np.full(per, t)]))
            scores.append(s[idx])
        pose, score = np.concatenate(poses), np.concatenate(scores)
        order = np.argsort(score)[::-1][:count]
        return pose[order], score[order]


class MatchedProposal:
    """After each motion, ``share`` of the K particles (a random choice) are drawn from
    N(match, ``std``) (m, m, rad), ``match`` being :meth:`MapMatcher.search`'s pose of
    the scan near the belief's weighted mean before and after the motion (within
    ``half_xy`` m, ``half_theta`` rad). Only while the belief before the motion is
    gathered (position spread under ``gathered`` metres): a spread-out belief has no
    mean to search near.

    The scan's endpoints: from the observation's ranges (n,) metres (or {sensor:
    ranges}) at ``angles`` (n,) rad, no return at or past ``max_range`` metres; or, with
    ``angles`` None, :attr:`points`, which the caller sets before each update (a log run
    whose model reads its own layout of the scan)."""

    def __init__(
        self,
        matcher: MapMatcher,
        angles: np.ndarray | None,
        max_range: float,
        share: float = 0.1,
        std: tuple[float, float, float] = (0.05, 0.05, 0.02),
        half_xy: float = 2.0,
        half_theta: float = math.radians(90.0),
        gathered: float = 1.0,
    ) -> None:
        if not 0 < share < 1:
            raise ConfigError(f"share: expected a share in (0, 1), got {share}")
        self.matcher, self.max_range = matcher, max_range
        self.angles = None if angles is None else np.asarray(angles, np.float64)
        self.share, self.std = share, np.asarray(std, np.float64)
        self.half_xy, self.half_theta, self.gathered = half_xy, half_theta, gathered
        #: The current scan's endpoints (M, 2) metres in the laser's frame, where
        #: ``angles`` is None.
        self.points: np.ndarray | None = None
        #: The last match (pose, score), None when none was searched.
        self.last: tuple[np.ndarray, float] | None = None

    def _points(self, observation: Any) -> np.ndarray:
        if self.angles is None:
            if self.points is None:
                raise RuntimeError("MatchedProposal: set points before the update")
            return self.points
        ranges = next(iter(observation.values())) if isinstance(observation, dict) else observation
        return endpoints(np.asarray(ranges, np.float64), self.angles, self.max_range)

    def __call__(
        self,
        before: np.ndarray,
        moved: np.ndarray,
        log_weights: np.ndarray,
        observation: Any,
        rng: np.random.Generator,
    ) -> np.ndarray:
        """The moved particles (K, 3) with a share redrawn around the match (the
        replaced particles' weights kept: they are a random choice); ``before`` (K, 3)
        the particles before the motion, ``log_weights`` (K,) their normalized log-weights."""
        self.last = None
        start = numpy_belief.summarize(before, log_weights, 2)
        # The belief before the motion must be gathered; the moved one may not be (a
        # wrong turn of the odometry spreads it), its mean is searched near all the same.
        if math.sqrt(start.covariance[0, 0] + start.covariance[1, 1]) > self.gathered:
            return moved
        centres = [start.mean, numpy_belief.summarize(moved, log_weights, 2).mean]
        points = self._points(observation)
        if len(points) < 10:  # too few readings to place the scan
            return moved
        self.last = self.matcher.search(points, np.array(centres), self.half_xy, self.half_theta)
        n = int(round(self.share * len(moved)))
        pick = rng.choice(len(moved), n, replace=False)
        out = moved.copy()
        drawn = self.last[0] + rng.standard_normal((n, 3)) * self.std
        drawn[:, 2] = wrap_angle(drawn[:, 2])
        out[pick] = drawn.astype(out.dtype)
        return out
