"""Online localization for a robot loop: :class:`Localizer`.

A :class:`Localizer` holds one robot's belief (K particles) on one map and advances
it one reading at a time::

    loc = Localizer(classical_model("likelihood-field", ...), occupancy_map, particles=2000)
    loc.initialize(pose=(x, y, theta), std=(0.1, 0.1, 0.05))   # or loc.initialize_global()
    for odometry, scan in robot:
        estimate = loc.update(odometry, scan)      # estimate.pose (3,), .covariance (3, 3)

Any :class:`~pfnets.localization.model.LocalizationModel` works: the classical beam
and likelihood-field filters and trained PF-nets (whose ``observation`` is then one
sensor frame, as in the dataset). ``set_map`` swaps the map (the belief is kept:
re-initialize if the frames differ); ``initialize`` / ``initialize_global`` restart
the belief. Resampling (systematic) runs when the effective sample size falls
below ``resample_ess`` x K, as AMCL does, rather than every step: a filter that is
sure of its pose is not thinned needlessly. Every draw comes from the Localizer's
own generator (``seed``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from pfnets.filtering import Belief
from pfnets.geometry import wrap_angle
from pfnets.io.rosmap import OccupancyMap
from pfnets.localization.classical import kernels
from pfnets.localization.classical.models import CLASSICAL_KINDS, ScanObservation
from pfnets.localization.model import FilterSettings, LocalizationModel, MapBatch

__all__ = ["Estimate", "Localizer", "free_space_poses"]


@dataclass(frozen=True)
class Estimate:
    """The belief's summary after an update.

    Attributes:
        pose: (3,) the weighted mean (x m, y m, theta rad; circular mean of theta).
        covariance: (3, 3) the weighted covariance about it (m^2, m rad, rad^2; heading
            residuals wrapped to [-pi, pi)).
        ess: the effective sample size after the update, in particles.
        seconds: wall time of the update (motion, observation, resampling).
    """

    pose: np.ndarray
    covariance: np.ndarray
    ess: float
    seconds: float


def free_space_poses(grid: OccupancyMap, n: int, generator: torch.Generator) -> Tensor:
    """(n, 3) poses uniform over the map's known-free pixels (uniform within a pixel) with
    uniform headings: the global initial belief."""
    v, u = np.nonzero(grid.free)
    if len(u) == 0:
        raise ValueError("the map has no free pixel to place particles in")
    pick = torch.randint(len(u), (n,), generator=generator).numpy()
    cells = torch.from_numpy(np.stack([u[pick], v[pick]], 1).astype(np.float32))
    xy = (cells + torch.rand(n, 2, generator=generator)) * grid.resolution
    xy = xy + torch.tensor(grid.origin, dtype=torch.float32)
    theta = (torch.rand(n, 1, generator=generator) * 2 - 1) * math.pi
    return torch.cat([xy, theta], 1)


class Localizer:
    """One robot's belief on one map, advanced by :meth:`update`.

    Args:
        model: the localization model (its transition and observation models).
        grid: the map: an :class:`~pfnets.io.rosmap.OccupancyMap` or a one-map
            :class:`~pfnets.localization.model.MapBatch`.
        particles: K.
        transition_noise: (sigma_t m, sigma_r rad) for models that take the task's
            noise (the classical filters with ``motion=paper``, PF-net); None for the
            model's own.
        resample_ess: resample (systematic) when ESS < this x K (1.0: every update).
        seed: the seed of every random draw.

    The belief lives in NumPy arrays (K particles of one robot: no batch); the
    classical filters with AMCL's motion run their motion and observation models as
    compiled kernels on them directly, any other model through its torch modules.
    """

    def __init__(
        self,
        model: LocalizationModel,
        grid: OccupancyMap | MapBatch,
        particles: int = 1000,
        transition_noise: tuple[float, float] | None = None,
        resample_ess: float = 0.5,
        seed: int = 0,
    ) -> None:
        if particles < 1:
            raise ValueError(f"particles: expected >= 1, got {particles}")
        if not 0 < resample_ess <= 1:
            raise ValueError(f"resample_ess: expected in (0, 1], got {resample_ess}")
        self.particles = particles
        self.resample_ess = resample_ess
        self.rng = np.random.default_rng(seed)
        self.generator = torch.Generator().manual_seed(seed)
        self.transition_noise = transition_noise
        self.states: np.ndarray | None = None  # (K, 3) float32
        self.log_weights: np.ndarray | None = None  # (K,) float64, normalized
        self.grid: OccupancyMap | None = None
        self.maps: MapBatch | None = None
        self.set_model(model, grid)

    # ------------------------------------------------------------------- model, map
    def set_model(
        self, model: LocalizationModel, grid: OccupancyMap | MapBatch | None = None
    ) -> None:
        """Filter with ``model`` from the next update on (on ``grid``, default the current
        map); the belief is kept, e.g. to narrow the likelihood once a global belief
        has converged."""
        self.model = model.eval()
        settings = FilterSettings(transition_noise=self.transition_noise)
        self.transition = model.transition_model(settings, self.generator)
        config = getattr(model, "config", None)
        # AMCL's motion has a compiled form for one robot (kernels.amcl_motion).
        self._amcl = (
            (config.alpha1, config.alpha2, config.alpha3, config.alpha4)
            if model.kind in CLASSICAL_KINDS and config.motion == "amcl"
            else None
        )
        if grid is None and self.maps is None:
            raise ValueError("set_model: no map yet; pass grid")
        self.set_map(grid if grid is not None else (self.grid or self.maps))

    def set_map(self, grid: OccupancyMap | MapBatch) -> None:
        """Use ``grid`` from the next update on (the belief is kept)."""
        if isinstance(grid, OccupancyMap):
            self.grid, maps = grid, grid.map_batch()
        else:
            if grid.batch_size != 1:
                raise ValueError(f"grid: expected one map, got a batch of {grid.batch_size}")
            self.grid, maps = None, grid
        self.maps = maps
        self.observation = self.model.observation_model(maps)

    # ------------------------------------------------------------------ the belief
    @property
    def belief(self) -> Belief:
        """The current belief as a batch of one (states (1, K, 3), log-weights (1, K))."""
        if self.states is None or self.log_weights is None:
            raise RuntimeError("Localizer: call initialize() or initialize_global() first")
        return Belief(
            torch.from_numpy(self.states)[None], torch.from_numpy(self.log_weights).float()[None]
        )

    def _reset(self, states: np.ndarray) -> None:
        self.states = np.ascontiguousarray(states, dtype=np.float32)
        self.log_weights = np.full(len(states), -math.log(len(states)))

    def initialize(self, pose: Sequence[float], std: Sequence[float] = (0.1, 0.1, 0.05)) -> None:
        """A Gaussian belief around ``pose`` (x m, y m, theta rad) with ``std`` (m, m, rad)."""
        mean, sd = np.asarray(pose, np.float64), np.asarray(std, np.float64)
        if mean.shape != (3,) or sd.shape != (3,) or (sd < 0).any():
            raise ValueError(f"pose and std: expected 3 values each (std >= 0), got {pose}, {std}")
        states = mean + sd * self.rng.standard_normal((self.particles, 3))
        states[:, 2] = wrap_angle(states[:, 2])
        self._reset(states)

    def initialize_global(self) -> None:
        """A uniform belief over the map's free space (an OccupancyMap's known-free
        pixels; a MapBatch's pixels off the walls)."""
        grid = self.grid
        if grid is None:  # a MapBatch: every pixel that is not a wall counts as free
            walls = self.maps.map[0, 0].numpy() > 0.5
            occ = np.where(walls, 100, 0).astype(np.int8)
            grid = OccupancyMap(
                occ, float(self.maps.resolution[0]), tuple(self.maps.origin[0].tolist())
            )  # type: ignore[arg-type]
        self._reset(free_space_poses(grid, self.particles, self.generator).numpy())

    # --------------------------------------------------------------------- update
    def update(
        self, odometry: Sequence[float] | np.ndarray | Tensor | None, observation: Any
    ) -> Estimate:
        """Move the particles by ``odometry`` (dx m, dy m, dtheta rad in the robot frame
        at the previous update; None: no motion), weigh them by ``observation`` (the
        model's one-step reading without the batch dimension, e.g. a scan (n,) metres
        or a dict {sensor: frame}; None: no update), resample if due; returns the
        :class:`Estimate` of the weighted belief (before resampling)."""
        if self.states is None or self.log_weights is None:
            raise RuntimeError("Localizer: call initialize() or initialize_global() first")
        start = time.perf_counter()
        states = self.states
        if odometry is not None:
            states = self._predict(states, np.asarray(odometry, np.float64).reshape(3))
        log_w = self.log_weights
        if observation is not None:
            log_w = log_w + self._observe(states, observation)
        log_w = np.array(log_w, np.float64)  # a copy: normalized in place below
        pose, covariance = np.empty(3), np.empty((3, 3))
        ess = float(kernels.belief_summary(states, log_w, pose, covariance))
        self.states, self.log_weights = states, log_w
        if ess < self.resample_ess * len(log_w):
            self.resample()
        self.states = np.ascontiguousarray(self.states)
        return Estimate(pose, covariance, ess, time.perf_counter() - start)

    def resample(self, particles: int | None = None) -> None:
        """Resample the belief now (systematic), to ``particles`` particles (default K;
        another count changes K from here on: e.g. a global belief of many particles
        thinned to a tracking belief once it has gathered). Weights become uniform."""
        if self.states is None or self.log_weights is None:
            raise RuntimeError("Localizer: call initialize() or initialize_global() first")
        n = self.particles if particles is None else particles
        if n < 1:
            raise ValueError(f"particles: expected >= 1, got {n}")
        picked = np.empty(n, np.int64)
        kernels.systematic_indices(self.log_weights, self.rng.random(), picked)
        self.states = np.ascontiguousarray(self.states[picked])
        self.log_weights = np.full(n, -math.log(n))
        self.particles = n

    def _predict(self, states: np.ndarray, odometry: np.ndarray) -> np.ndarray:
        if self._amcl is not None:
            eps = self.rng.standard_normal(states.shape, dtype=np.float32)
            out = np.empty_like(states)
            kernels.amcl_motion(states, *odometry, *self._amcl, eps, out)
            return out
        with torch.no_grad():
            moved = self.transition(
                torch.from_numpy(states)[None], torch.from_numpy(odometry).float()[None]
            )
        return np.ascontiguousarray(moved[0].numpy(), dtype=np.float32)

    def _observe(self, states: np.ndarray, observation: Any) -> np.ndarray:
        if isinstance(self.observation, ScanObservation) and not isinstance(observation, dict):
            out = np.empty(len(states), np.float32)
            self.observation.score(0, states, np.asarray(observation, np.float32), out)
            ll = out
        else:
            with torch.no_grad():
                ll = self.observation(torch.from_numpy(states)[None], _batched(observation))
            ll = ll[0].double().numpy()
        if np.isnan(ll).any() or np.isposinf(ll).any():
            raise ValueError("observation model returned NaN or +inf log-likelihoods")
        return ll.astype(np.float64)


def _batched(observation: Any) -> Any:
    """One reading with a batch dimension of 1 added (tensors, arrays, dicts of them)."""
    if isinstance(observation, dict):
        return {k: _batched(v) for k, v in observation.items()}
    return torch.as_tensor(np.asarray(observation, np.float32))[None]
