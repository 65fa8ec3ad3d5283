"""Online localization for a robot loop: :class:`Localizer`, one robot's belief on one map::

    loc = Localizer(open_model("likelihood-field", ...), occupancy_map, particles=2000)
    loc.initialize(pose=(x, y, theta), std=(0.1, 0.1, 0.05))   # or loc.initialize_global()
    for odometry, scan in robot:
        estimate = loc.update(odometry, scan)      # estimate.pose (3,), .covariance (3, 3)

Any :class:`~pfnets.localization.model.LocalizationModel` (its ``online_motion`` and
``online_scorer``, with :mod:`pfnets.filtering.numpy_belief`, on NumPy arrays). It
resamples (systematic) when ESS < ``resample_ess`` x K, as AMCL does.

Three guards for a robot on a real map (each off unless asked for; ``pfnets
localize`` turns them on, :class:`~pfnets.robot.log_localization.LocalizeConfig`):

- ``keep_on_map`` (metres): a particle farther than this from the map's known-free
  space (on unknown or occupied cells, or off the grid) gets zero weight, so the
  next resampling moves it back among the particles where a robot can be. While no
  particle is on the map the weights are left alone (there is nothing to move back
  to: recovery has to find the robot).
- ``motion_outliers`` (a share): each update gives that share of the particles the
  odometry's translation scaled by u ~ U(-1, 2) instead of 1, plus a Gaussian jump of
  ``outlier_std`` (m, m, rad): wheel odometry is now and then wrong by far more than
  its noise, along the path (a slip, a stall, a reversal logged as forward motion),
  and those particles are the ones that follow.
- ``recovery`` (alpha_slow, alpha_fast): Augmented MCL's random-particle injection,
  as ROS AMCL runs it (:mod:`pfnets.filtering.recovery`): slow and fast averages of
  the observation's evidence (the weighted mean likelihood); at each resampling a
  particle is replaced by a uniform pose on the free space with probability
  ``max(0, 1 - w_fast / w_slow)``, and after an injection both averages start over
  (as AMCL does), so one drop injects once.

A ``proposal`` (off unless given) changes the moved particles before the scan weighs
them: ``proposal(before, moved, log_weights, observation, rng)`` returns the particles
(K, 3) to weigh, e.g. :class:`~pfnets.robot.map_matching.MatchedProposal`, which puts a
share of them where the scan fits the map best near the belief.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import torch
from numpy.typing import ArrayLike

from pfnets.errors import ConfigError, check_count
from pfnets.filtering import Belief, numpy_belief
from pfnets.io.rosmap import OccupancyMap
from pfnets.localization import FilterSettings, LocalizationModel, MapBatch
from pfnets.sampling import gaussian_poses, uniform_free_poses

__all__ = ["Estimate", "Localizer", "Proposal"]


class Proposal(Protocol):
    """Redraws moved particles from the observation: ``before`` and ``moved`` (K, 3)
    the particles before and after the motion, ``log_weights`` (K,) theirs (normalized),
    ``observation`` the update's; returns (K, 3) the particles to weigh."""

    def __call__(
        self,
        before: np.ndarray,
        moved: np.ndarray,
        log_weights: np.ndarray,
        observation: Any,
        rng: np.random.Generator,
    ) -> np.ndarray: ...


@dataclass(frozen=True)
class Estimate:
    """After an update: ``pose`` (3,) the weighted mean (x m, y m, theta rad; circular in
    theta), ``covariance`` (3, 3) about it (m^2, m rad, rad^2; heading residuals wrapped),
    ``ess`` in particles, ``seconds`` the update's wall time."""

    pose: np.ndarray
    covariance: np.ndarray
    ess: float
    seconds: float


class Localizer:
    """``states`` (K, 3) float32, normalized ``log_weights`` (K,) float64 on ``grid``.
    ``transition_noise`` (sigma_t m, sigma_r rad): for a model that takes the task's noise
    (None: its own). ``seed`` seeds ``rng``, the one generator of every draw.
    ``keep_on_map``, ``motion_outliers`` / ``outlier_std`` and ``recovery``: the guards
    of the module docs (None / 0: off); ``proposal``: the module docs' (None: off)."""

    def __init__(
        self,
        model: LocalizationModel,
        grid: OccupancyMap,
        particles: int = 1000,
        transition_noise: tuple[float, float] | None = None,
        resample_ess: float = 0.5,
        seed: int = 0,
        keep_on_map: float | None = None,
        motion_outliers: float = 0.0,
        outlier_std: tuple[float, float, float] = (0.05, 0.05, 0.05),
        recovery: tuple[float, float] | None = None,
        proposal: Proposal | None = None,
    ) -> None:
        if not 0 < resample_ess <= 1:
            raise ConfigError(f"resample_ess: expected a share in (0, 1], got {resample_ess}")
        if keep_on_map is not None and not keep_on_map >= 0:
            raise ConfigError(f"keep_on_map: expected metres >= 0 or None, got {keep_on_map}")
        if not 0 <= motion_outliers < 1 or len(outlier_std) != 3 or min(outlier_std) < 0:
            raise ConfigError(
                f"motion_outliers, outlier_std: expected a share in [0, 1) and 3 values >= 0 "
                f"(m, m, rad), got {motion_outliers}, {outlier_std}"
            )
        if recovery is not None and not 0 < recovery[0] < recovery[1] <= 1:
            raise ConfigError(
                f"recovery: expected (alpha_slow, alpha_fast) with 0 < alpha_slow < alpha_fast "
                f"<= 1, got {recovery}"
            )
        self.particles, self.resample_ess = check_count("particles", particles), resample_ess
        self.keep_on_map, self.recovery, self.proposal = keep_on_map, recovery, proposal
        self.motion_outliers, self.outlier_std = motion_outliers, tuple(outlier_std)
        self.grid = grid
        self.transition_noise, self.rng = transition_noise, np.random.default_rng(seed)
        self.states: np.ndarray | None = None
        self.log_weights: np.ndarray | None = None
        #: Recovery's log averages of the evidence (None until the first scored update).
        self.log_w_slow: float | None = None
        self.log_w_fast: float | None = None
        #: Particles injected by recovery at the last resampling.
        self.injected = 0
        #: log sum_k w_k p(z | x_k) of the last scored update (None before one, or when no
        #: particle explains the scan at all): the scan's evidence, e.g. to tell when
        #: the robot is lost.
        self.log_evidence: float | None = None
        numpy_belief.warm_up()
        self.set_model(model)

    def set_model(self, model: LocalizationModel, grid: OccupancyMap | None = None) -> None:
        """Filter with ``model`` from the next update on (on ``grid``, default the current
        map); the belief is kept, e.g. to narrow the likelihood once it has gathered."""
        settings = FilterSettings(transition_noise=self.transition_noise)
        self.model, self.motion = model.eval(), model.online_motion(settings, self.rng)
        self.set_map(grid if grid is not None else self.grid)

    def set_map(self, grid: OccupancyMap) -> None:
        """Use ``grid`` from the next update on (the belief kept: re-initialize if need be)."""
        maps = MapBatch.from_grid(grid.walls, grid.resolution, grid.origin)
        self.grid, self.score = grid, self.model.online_scorer(maps)
        self.reachable = None
        if self.keep_on_map is not None:
            from scipy.ndimage import distance_transform_edt

            # Pixels within keep_on_map of a known-free pixel's centre.
            gap = distance_transform_edt(~grid.free) * grid.resolution
            self.reachable = gap <= self.keep_on_map

    def on_map(self, states: np.ndarray) -> np.ndarray:
        """(K,) bool: poses (K, 3) within ``keep_on_map`` of the map's free space (all True
        when the guard is off)."""
        if self.reachable is None:
            return np.ones(len(states), bool)
        g = self.grid
        u = np.floor((states[:, 0] - g.origin[0]) / g.resolution).astype(np.int64)
        v = np.floor((states[:, 1] - g.origin[1]) / g.resolution).astype(np.int64)
        h, w = g.shape
        inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        out = np.zeros(len(states), bool)
        out[inside] = self.reachable[v[inside], u[inside]]
        return out

    def _current(self) -> tuple[np.ndarray, np.ndarray]:
        if self.states is None or self.log_weights is None:
            raise RuntimeError("Localizer: call initialize() or initialize_global() first")
        return self.states, self.log_weights

    @property
    def belief(self) -> Belief:
        """The current belief as a batch of one (states (1, K, 3), log-weights (1, K))."""
        states, log_w = self._current()
        return Belief(torch.from_numpy(states)[None], torch.from_numpy(log_w).float()[None])

    def _reset(self, states: np.ndarray) -> None:
        self.states = np.ascontiguousarray(states, dtype=np.float32)
        self.log_weights = np.full(len(states), -math.log(len(states)))

    def initialize(self, pose: ArrayLike, std: ArrayLike = (0.1, 0.1, 0.05)) -> None:
        """A Gaussian belief around ``pose`` (x m, y m, theta rad) with ``std`` (m, m, rad)."""
        self._reset(gaussian_poses(pose, std, self.particles, self.rng))

    def initialize_global(self) -> None:
        """A uniform belief over the map's known-free pixels (``uniform_free_poses``)."""
        g = self.grid
        self._reset(uniform_free_poses(g.free, self.particles, self.rng, g.resolution, g.origin))

    def initialize_poses(self, poses: ArrayLike) -> None:
        """A belief of the given particles (K', 3) (x m, y m, theta rad), equally weighted;
        K becomes K'."""
        states = np.asarray(poses, np.float32)
        if states.ndim != 2 or states.shape[1] != 3 or not len(states):
            raise ConfigError(f"poses: expected (K, 3) with K >= 1, got {states.shape}")
        self.particles = len(states)
        self._reset(states)

    def update(self, odometry: ArrayLike | None, observation: Any) -> Estimate:
        """Move by ``odometry`` (dx m, dy m, dtheta rad, robot frame; None: no motion), weigh
        by ``observation`` (one reading, no batch: a scan (n,) metres or {sensor: frame};
        None: none), resample if due; the :class:`Estimate` is of the weighted belief."""
        states, log_w = self._current()
        before, start = states, time.perf_counter()
        if odometry is not None:
            step = np.asarray(odometry, np.float64).reshape(3)
            states = self.motion(states, step)
            if self.motion_outliers > 0:
                states = self._jump(states, step)
            if self.proposal is not None and observation is not None:
                states = self.proposal(before, states, log_w, observation, self.rng)
        if observation is not None:
            score = self.score(states, observation)
            self.log_evidence = numpy_belief.log_sum_exp(log_w + score)
            if self.recovery is not None:
                self._track_evidence(*self.recovery)
            log_w = log_w + score
        if self.reachable is not None:
            kept = self.on_map(states)
            if kept.any() and not kept.all():
                log_w = np.where(kept, log_w, -np.inf)
        summary = numpy_belief.summarize(states, log_w, self.model.angular)
        self.states, self.log_weights = np.ascontiguousarray(states), summary.log_weights
        if summary.ess < self.resample_ess * len(log_w):
            self.resample()
        return Estimate(summary.mean, summary.covariance, summary.ess, time.perf_counter() - start)

    def resample(self, particles: int | None = None) -> None:
        """Resample now (systematic) to ``particles`` (default K; another count changes K
        from here on, e.g. to thin a gathered global belief). Weights become uniform."""
        states, log_w = self._current()
        n = self.particles if particles is None else check_count("particles", particles)
        picked = numpy_belief.systematic(log_w, self.rng.random(), n)
        fresh = states[picked]
        self.injected = 0
        p = self.injection_probability
        if p > 0:
            replace = self.rng.random(n) < p
            self.injected = int(replace.sum())
            if self.injected:
                g = self.grid
                fresh = fresh.copy()
                fresh[replace] = uniform_free_poses(
                    g.free, self.injected, self.rng, g.resolution, g.origin
                )
                self.log_w_slow = self.log_w_fast = None  # AMCL starts the averages over
        self._reset(fresh)
        self.particles = n

    @property
    def injection_probability(self) -> float:
        """Recovery's chance that a resampled particle is replaced, ``max(0, 1 - w_fast /
        w_slow)`` (0 with recovery off or before two scored updates)."""
        if self.log_w_slow is None or self.log_w_fast is None:
            return 0.0
        return max(0.0, 1.0 - math.exp(self.log_w_fast - self.log_w_slow))

    def _track_evidence(self, slow: float, fast: float) -> None:
        """Update recovery's averages (rates ``slow``, ``fast``) with this scan's log
        evidence (AMCL's w_avg with non-uniform weights)."""
        log_x = self.log_evidence
        if log_x is None:  # no particle explains the scan at all: no evidence
            return
        if self.log_w_slow is None or self.log_w_fast is None:
            self.log_w_slow = self.log_w_fast = log_x
            return
        self.log_w_slow = _log_average(self.log_w_slow, log_x, slow)
        self.log_w_fast = _log_average(self.log_w_fast, log_x, fast)

    def _jump(self, states: np.ndarray, odometry: np.ndarray) -> np.ndarray:
        """``motion_outliers`` of the moved particles (K, 3) given the odometry's translation
        scaled by u ~ U(-1, 2) instead of 1 (a reversal, a stall, an overshoot: the wheel
        odometry's gross errors lie along the path), then an N(0, outlier_std) jump."""
        jump = self.rng.random(len(states)) < self.motion_outliers
        n = int(jump.sum())
        if not n:
            return states
        out = states.copy()
        dx, dy, dtheta = odometry
        # The translation's direction in the world: each particle's heading before the
        # move (its heading now less the odometry's turn) plus the move's own bearing.
        bearing = out[jump, 2] - dtheta + math.atan2(dy, dx)
        extra = (self.rng.uniform(-1.0, 2.0, n) - 1.0) * math.hypot(dx, dy)
        out[jump, 0] += (extra * np.cos(bearing)).astype(np.float32)
        out[jump, 1] += (extra * np.sin(bearing)).astype(np.float32)
        noise = self.rng.standard_normal((n, 3)) * np.asarray(self.outlier_std)
        out[jump] += noise.astype(np.float32)
        out[jump, 2] = (out[jump, 2] + math.pi) % (2 * math.pi) - math.pi
        return out


def _log_average(log_w: float, log_x: float, rate: float) -> float:
    """log(w + rate (x - w)) from log w and log x (the NumPy twin of
    :meth:`pfnets.filtering.recovery.Injection._average`)."""
    if rate >= 1:  # log1p(-1) is -inf: the average is the new value
        return log_x
    return float(np.logaddexp(log_w + math.log1p(-rate), log_x + math.log(rate)))
