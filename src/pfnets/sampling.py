"""Initial particles: uniform over a grid's free pixels (the one sampler of "anywhere
free") or Gaussian around a pose.

Used for a global initial belief (:meth:`pfnets.robot.localizer.Localizer.initialize_global`)
and for a trajectory's start and a belief's particles in data generation
(:meth:`pfnets.world.house_maps.FreeSpace.sample`); the authors' one-room particles of the
TFRecord reader are the same draws with origin (-res / 2, -res / 2) (pixel centres on
multiples of res). Also :func:`inverse_softplus`, where a learned noise scale starts.
It imports nothing of pfnets but :mod:`pfnets.geometry` and :mod:`pfnets.errors`, so
any layer may use it.

Convention: a grid ``free`` (H, W) bool with a resolution ``res`` (metres per
pixel) and an origin (origin_x, origin_y) metres; pixel (row v, column u) covers
x in ``[u, u + 1) * res + origin_x`` and y in ``[v, v + 1) * res + origin_y`` (row 0
at the bottom). A point is a free pixel drawn uniformly (every free pixel equally
likely), then a position uniform inside it; a pose adds a heading uniform in
[-pi, pi). Every draw comes from the NumPy generator given, in a fixed order (the
pixels, then the positions in them, then the headings), so a caller's stream is
reproducible.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from pfnets.errors import ConfigError, ShapeError, check_count
from pfnets.geometry import wrap_angle

__all__ = ["uniform_free_points", "uniform_free_poses", "gaussian_poses", "inverse_softplus"]


def uniform_free_points(
    free: np.ndarray,
    n: int,
    rng: np.random.Generator,
    resolution: float,
    origin: tuple[float, float],
) -> np.ndarray:
    """(n, 2) float64 points (x m, y m) uniform over the True pixels of ``free`` (H, W).

    Draws ``rng.integers`` (n,) for the pixels, then ``rng.random`` (n, 2) for the
    positions inside them. Raises ConfigError for n < 0 or a grid with no free pixel.
    """
    check_count("n", n, minimum=0)
    cells = np.flatnonzero(free)  # row-major: pixel (v, u) is v * W + u
    if cells.size == 0:
        raise ConfigError(f"free: the grid {free.shape} has no free pixel to sample from")
    v, u = np.divmod(cells[rng.integers(cells.size, size=n)], free.shape[1])
    # Uniform within the pixel: every point of a free pixel is free.
    uv = np.stack([u, v], axis=-1) + rng.random((n, 2))
    return uv * resolution + np.asarray(origin, np.float64)


def uniform_free_poses(
    free: np.ndarray,
    n: int,
    rng: np.random.Generator,
    resolution: float,
    origin: tuple[float, float],
) -> np.ndarray:
    """(n, 3) float64 poses (x m, y m, theta rad): :func:`uniform_free_points`, then
    headings ``rng.uniform(-pi, pi)`` (n,), wrapped to [-pi, pi)."""
    xy = uniform_free_points(free, n, rng, resolution, origin)
    theta = wrap_angle(rng.uniform(-math.pi, math.pi, (n, 1)))
    return np.concatenate([xy, theta], 1)


def gaussian_poses(pose: ArrayLike, std: ArrayLike, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) float64 poses ``pose + std * rng.standard_normal((n, 3))`` around ``pose``
    (x m, y m, theta rad) with ``std`` (m, m, rad), headings wrapped to [-pi, pi)."""
    mean, sd = np.asarray(pose, np.float64), np.asarray(std, np.float64)
    if mean.shape != (3,) or sd.shape != (3,) or (sd < 0).any():
        got = f"got {mean.tolist()}, {sd.tolist()}"
        raise ShapeError(f"pose and std: expected 3 values each (std >= 0), {got}")
    states = mean + sd * rng.standard_normal((n, 3))
    states[:, 2] = wrap_angle(states[:, 2])
    return states


def inverse_softplus(x: float) -> float:
    """The raw value r with softplus(r) = log(1 + e^r) = ``x`` (> 0): where a positive scale
    learned as the softplus of a free parameter starts (a motion noise sigma in metres or
    radians, a ray's predicted range and scale in metres).

    Written ``x + log(1 - e^-x)``, which neither overflows for a large ``x`` nor loses
    digits for a small one. Raises ValueError (math domain error) for ``x <= 0``.
    """
    return x + math.log(-math.expm1(-x))
