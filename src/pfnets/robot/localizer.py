"""Online localization for a robot loop: :class:`Localizer`, one robot's belief on one map::

    loc = Localizer(classical_model("likelihood-field", ...), occupancy_map, particles=2000)
    loc.initialize(pose=(x, y, theta), std=(0.1, 0.1, 0.05))   # or loc.initialize_global()
    for odometry, scan in robot:
        estimate = loc.update(odometry, scan)      # estimate.pose (3,), .covariance (3, 3)

Any :class:`~pfnets.localization.model.LocalizationModel` (its ``online_motion`` and
``online_scorer``, with :mod:`pfnets.filtering.numpy_belief`, on NumPy arrays). It
resamples (systematic) when ESS < ``resample_ess`` x K, as AMCL does.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from numpy.typing import ArrayLike

from pfnets.errors import ConfigError, check_count
from pfnets.filtering import Belief, numpy_belief
from pfnets.io.rosmap import OccupancyMap
from pfnets.localization.model import FilterSettings, LocalizationModel, MapBatch
from pfnets.sampling import gaussian_poses, uniform_free_poses

__all__ = ["Estimate", "Localizer"]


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
    (None: its own). ``seed`` seeds ``rng``, the one generator of every draw."""

    def __init__(
        self,
        model: LocalizationModel,
        grid: OccupancyMap,
        particles: int = 1000,
        transition_noise: tuple[float, float] | None = None,
        resample_ess: float = 0.5,
        seed: int = 0,
    ) -> None:
        if not 0 < resample_ess <= 1:
            raise ConfigError(f"resample_ess: expected a share in (0, 1], got {resample_ess}")
        self.particles, self.resample_ess = check_count("particles", particles), resample_ess
        self.grid = grid
        self.transition_noise, self.rng = transition_noise, np.random.default_rng(seed)
        self.states: np.ndarray | None = None
        self.log_weights: np.ndarray | None = None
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

    def update(self, odometry: ArrayLike | None, observation: Any) -> Estimate:
        """Move by ``odometry`` (dx m, dy m, dtheta rad, robot frame; None: no motion), weigh
        by ``observation`` (one reading, no batch: a scan (n,) metres or {sensor: frame};
        None: none), resample if due; the :class:`Estimate` is of the weighted belief."""
        states, log_w = self._current()
        start = time.perf_counter()
        if odometry is not None:
            states = self.motion(states, np.asarray(odometry, np.float64).reshape(3))
        if observation is not None:
            log_w = log_w + self.score(states, observation)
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
        self._reset(states[picked])
        self.particles = n
