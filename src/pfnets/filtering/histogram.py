"""The histogram filter: a belief over a grid of poses, kept as log-probabilities.

A histogram filter (Jonschkowski and Brock, 2016, "End-to-end learnable histogram
filters") represents the belief over poses (x, y, theta) as the probability of each
cell of a grid: ``O`` heading bins times ``H x W`` square cells of side ``cell``
metres. It knows nothing of robots, maps or networks: give it the grid, the
transition noise and any :class:`~pfnets.filtering.filter.ObservationModel`
(``observation(states (B, K, 3), reading) -> log-likelihood (B, K)``, the particle
filter's protocol: the histogram filter asks it about cell centres).

The grid (:class:`HistogramGrid`): cell (o, i, j) is heading bin o, row i (along y)
and column j (along x); its centre is ``origin + ((j + 1/2) cell, (i + 1/2) cell)``
at heading ``theta_o = 2 pi o / O`` (wrapped to [-pi, pi)); it holds the headings
within half a bin of ``theta_o``. A belief is a tensor (B, O, H, W) of natural-log
probabilities that sum to one over (O, H, W) after every update (log 0 = -inf: an
empty cell). ``valid`` (B, H, W) marks the cells that exist for each batch element
(a batch of maps of different sizes shares one grid); the others stay empty.

The updates, differentiable w.r.t. the belief, the log-likelihoods, the odometry's
fractional part and the noise:

- **motion** (:func:`motion_update`): odometry (dx, dy, dtheta) in the robot frame at
  the previous pose. Each heading bin's slice moves by the translation rotated into
  the world by the bin's heading, ``R(theta_o) (dx, dy)`` (the bin's centre stands for
  every heading in it), by separable linear interpolation: a shift of ``k + f`` cells
  (k whole, 0 <= f < 1) sends a cell's mass ``1 - f`` to k cells on and ``f`` to
  k + 1, on each axis. The heading then shifts by ``dtheta / (2 pi / O)`` bins the
  same way, circularly. Then a Gaussian blur (:func:`blur`) with the stated stds,
  metres -> cells, radians -> bins. Mass shifted or blurred off the grid (or onto
  cells that are not ``valid``) is dropped and the rest renormalized, as the
  filter's belief must lie on the grid. Linear interpolation itself spreads the
  mass: a shift of fractional part f adds ``f (1 - f)`` cells^2 of variance on its
  axis (at most 1/4), beside the blur's.
- **blur**: each axis convolved with the discrete Gaussian kernel
  (Lindeberg's discrete analogue of the Gaussian, ``e^{-t} I_n(t)`` for variance
  ``t = sigma^2`` in cells^2), whose variance is exactly ``sigma^2`` for any sigma, a
  fraction of a cell included (a sampled Gaussian has almost none below a cell); it
  is computed from its Fourier series, ``exp(t (cos w - 1))``, so it is
  differentiable w.r.t. sigma (learned noise), and on the heading ring it is the
  exact wrapped kernel of ``O`` taps. In x and y it is cut at ``4 sigma + 2`` cells
  (the tail beyond weighs < 1e-4 of the mass) and zero-padded: mass blurred off the
  grid is dropped.
- **observation** (:func:`observation_update`): ``log b + log f`` renormalized by
  logsumexp. :class:`HistogramFilter` scores only the cells that hold mass (an empty
  cell stays empty whatever its likelihood), batched as one call of the observation
  model on the most cells any element holds.
- **estimate** (:func:`estimate`): the belief's mean: x and y means over the cell
  centres, the circular mean of the bins' headings (as the particle belief's mean).

:class:`HistogramFilter` runs it with the particle filter's interface (``run``,
``run_truncated``, ``step``, callbacks, the same :class:`RunOutput`, :class:`Segment`
and :class:`StepRecord`): the belief it hands out is a :class:`Belief` whose states are
the cell centres (B, N, 3), N = O H W in (O, H, W) order, and whose log-weights are the
histogram (B, N), so everything that reads particle beliefs reads it. A run starts
from particles (B, K, 3) (every method starts from the same initial particles), which
are histogrammed into the grid (:meth:`HistogramGrid.histogram`): that is the
filter's initial belief.

Shapes: B batch, O heading bins, H x W cells, N = O H W, K particles. Units: metres,
radians.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor, nn

from pfnets.errors import ConfigError, check_count, check_shape
from pfnets.filtering.belief import (
    Belief,
    DegenerateBeliefError,
    OnDegenerate,
    normalize_log_weights,
)
from pfnets.filtering.filter import ObservationModel, ParticleFilter, RunOutput, Segment
from pfnets.filtering.numerics import exp_flushed, logsumexp
from pfnets.geometry import wrap_angle

__all__ = [
    "HistogramGrid",
    "HistogramMotion",
    "HistogramFilter",
    "normalize",
    "safe_log",
    "diffusion_kernel",
    "blur",
    "motion_update",
    "observation_update",
    "estimate",
    "prune",
]

#: Cells of the discrete Gaussian kept beyond 4 sigma on the x and y axes.
_EXTRA_TAPS = 2


@dataclass(frozen=True)
class HistogramGrid:
    """The grid of a histogram belief (see the module).

    Attributes:
        origin: (B, 2) world (x, y) metres of the lower-left corner of cell (row 0,
            column 0), one per batch element.
        cell: the cells' side, metres.
        bins: O, heading bins; bin o is centred on ``2 pi o / O``.
        height: H, rows (along y).
        width: W, columns (along x).
        valid: (B, H, W) bool, the cells that exist for each element (None: all).
    """

    origin: Tensor
    cell: float
    bins: int
    height: int
    width: int
    valid: Tensor | None = None

    def __post_init__(self) -> None:
        check_shape("origin", self.origin, (None, 2), "(B, 2)")
        if not self.cell > 0:
            raise ConfigError(f"cell: expected a side > 0 metres, got {self.cell}")
        for name in ("bins", "height", "width"):
            check_count(name, getattr(self, name))
        if self.valid is not None:
            check_shape("valid", self.valid, (self.batch_size, self.height, self.width),
                        "(B, H, W)")  # fmt: skip

    @classmethod
    def covering(cls, origin: Tensor, extent: Tensor, cell: float, bins: int) -> HistogramGrid:
        """The grid of ``cell`` m cells covering each element's rectangle ``[origin,
        origin + extent]`` ((B, 2) each, metres, (x, y)): as many cells as the largest
        needs, the cells beyond an element's own rectangle not ``valid``. A cell that
        the rectangle covers in part is valid."""
        check_shape("extent", extent, (origin.shape[0], 2), "(B, 2)")
        # A whisker below 1e-6 cell: an extent of exactly n cells (up to float rounding)
        # needs n cells, not n + 1.
        cells = torch.ceil(extent.double() / cell - 1e-6).clamp_min(1).long()  # (B, 2) x, y
        width, height = int(cells[:, 0].max()), int(cells[:, 1].max())
        rows = torch.arange(height, device=origin.device)
        cols = torch.arange(width, device=origin.device)
        valid = (rows[None, :, None] < cells[:, 1, None, None].to(origin.device)) & (
            cols[None, None, :] < cells[:, 0, None, None].to(origin.device)
        )
        return cls(origin, cell, bins, height, width, valid)

    @property
    def batch_size(self) -> int:
        """B."""
        return self.origin.shape[0]

    @property
    def shape(self) -> tuple[int, int, int]:
        """(O, H, W)."""
        return (self.bins, self.height, self.width)

    @property
    def size(self) -> int:
        """N = O H W, the cells of one element's belief."""
        return self.bins * self.height * self.width

    @property
    def bin_width(self) -> float:
        """Radians per heading bin, 2 pi / O."""
        return 2 * math.pi / self.bins

    def headings(self) -> Tensor:
        """(O,) the bins' centre headings ``2 pi o / O``, wrapped to [-pi, pi)."""
        o = torch.arange(self.bins, dtype=torch.float64, device=self.origin.device)
        return wrap_angle(o * self.bin_width).to(self.origin.dtype)

    def axes(self) -> tuple[Tensor, Tensor]:
        """The cell centres' x (B, W) and y (B, H), metres."""
        dtype, device = self.origin.dtype, self.origin.device
        cols = (torch.arange(self.width, dtype=dtype, device=device) + 0.5) * self.cell
        rows = (torch.arange(self.height, dtype=dtype, device=device) + 0.5) * self.cell
        return self.origin[:, :1] + cols, self.origin[:, 1:] + rows

    def centres(self) -> Tensor:
        """(B, N, 3) every cell's centre pose, in (O, H, W) order (a belief's flat order)."""
        x, y = self.axes()
        b, (o, h, w) = self.batch_size, self.shape
        xs = x[:, None, None, :].expand(b, o, h, w)
        ys = y[:, None, :, None].expand(b, o, h, w)
        ts = self.headings()[None, :, None, None].expand(b, o, h, w)
        return torch.stack([xs, ys, ts], -1).reshape(b, self.size, 3)

    def mask(self) -> Tensor | None:
        """``valid`` as (B, 1, H, W) floats, to multiply a belief's probabilities by."""
        return None if self.valid is None else self.valid[:, None].to(self.origin.dtype)

    def flat_valid(self) -> Tensor | None:
        """``valid`` as (B, N) bool over the flat cells (every heading bin of a valid cell)."""
        if self.valid is None:
            return None
        return self.valid[:, None].expand(-1, self.bins, -1, -1).reshape(self.batch_size, -1)

    def uniform(self) -> Tensor:
        """The uniform belief over the valid cells: (B, O, H, W) log-probabilities."""
        zeros = self.origin.new_zeros(self.batch_size, *self.shape)
        return normalize(self._masked(zeros), self)

    def histogram(
        self,
        states: Tensor,
        log_weights: Tensor | None = None,
        on_degenerate: OnDegenerate = "raise",
    ) -> Tensor:
        """Weighted particles (B, K, 3), log-weights (B, K) (None: uniform) as a belief
        on this grid: (B, O, H, W) log-probabilities.

        Each particle's weight goes to the cell that holds its position and to the
        heading bin nearest its heading. Particles off the grid, or on a cell that is
        not ``valid``, are dropped and the rest renormalized; when none is left the
        belief is degenerate (``on_degenerate``: raise, or the uniform belief).
        Differentiable w.r.t. the log-weights.
        """
        b = self.batch_size
        check_shape("states", states, (b, None, 3), "(B, K, 3)")
        if log_weights is None:
            log_weights = states.new_zeros(states.shape[:2])
        check_shape("log_weights", log_weights, tuple(states.shape[:2]), "(B, K)")
        weights = exp_flushed(normalize_log_weights(log_weights, on_degenerate))
        x, y, theta = states.detach().to(self.origin.dtype).unbind(-1)
        col = torch.floor((x - self.origin[:, :1]) / self.cell)
        row = torch.floor((y - self.origin[:, 1:]) / self.cell)
        inside = (col >= 0) & (col < self.width) & (row >= 0) & (row < self.height)
        col = col.clamp(0, self.width - 1).long()
        row = row.clamp(0, self.height - 1).long()
        if self.valid is not None:
            batch = torch.arange(b, device=states.device)[:, None].expand_as(row)
            inside = inside & self.valid[batch, row, col]
        heading = torch.round(torch.remainder(theta, 2 * math.pi) / self.bin_width).long()
        heading = heading % self.bins
        index = (heading * self.height + row) * self.width + col
        mass = torch.where(inside, weights, torch.zeros_like(weights)).to(self.origin.dtype)
        flat = mass.new_zeros(b, self.size).scatter_add(1, index, mass)
        return normalize(safe_log(flat).view(b, *self.shape), self, on_degenerate)

    def belief(self, log_belief: Tensor, centres: Tensor | None = None) -> Belief:
        """The histogram as a :class:`Belief`: states the cell centres (B, N, 3) (``centres``
        when given: :meth:`centres`, computed once), log-weights the histogram (B, N)."""
        states = self.centres() if centres is None else centres
        return Belief(states, log_belief.reshape(self.batch_size, self.size))

    def check(self, log_belief: Tensor, name: str = "belief") -> None:
        """ShapeError unless ``log_belief`` is (B, O, H, W) of this grid."""
        check_shape(name, log_belief, (self.batch_size, *self.shape), "(B, O, H, W)")

    def _masked(self, log_belief: Tensor) -> Tensor:
        if self.valid is None:
            return log_belief
        return log_belief.masked_fill(~self.valid[:, None], -math.inf)


def safe_log(p: Tensor) -> Tensor:
    """``log p`` of probabilities >= 0, -inf where p = 0, with a gradient that is finite
    everywhere (zero at the empty cells, not 0 * inf)."""
    full = p > 0
    return torch.where(full, torch.log(torch.where(full, p, torch.ones_like(p))), -math.inf)


def normalize(
    log_belief: Tensor, grid: HistogramGrid | None = None, on_degenerate: OnDegenerate = "raise"
) -> Tensor:
    """(B, O, H, W) log-masses -> log-probabilities summing to one per element (logsumexp).

    NaN or +inf raise :class:`~pfnets.filtering.belief.DegenerateBeliefError`; an
    element with no mass left (all -inf) raises too, or with ``on_degenerate="uniform"``
    becomes the uniform belief over ``grid``'s valid cells (zero gradient).
    """
    b = log_belief.shape[0]
    flat = log_belief.reshape(b, -1)
    total = logsumexp(flat, -1, keepdim=True)  # (B, 1)
    # A finite total has no NaN, no +inf and some mass: the common case costs the
    # logsumexp alone; the checks below run only when it is not.
    if bool(torch.isfinite(total).all()):
        return (flat - total).view_as(log_belief)
    return _normalize_checked(flat, grid, on_degenerate).view_as(log_belief)


def _normalize_checked(
    flat: Tensor, grid: HistogramGrid | None, on_degenerate: OnDegenerate
) -> Tensor:
    """:func:`normalize` of flat (B, N) log-masses with a NaN, a +inf or no mass: raises,
    or resets the dead elements to the uniform belief (``on_degenerate``)."""
    invalid = (torch.isnan(flat) | torch.isposinf(flat)).any(-1)
    if invalid.any():
        raise DegenerateBeliefError(
            f"histogram belief: NaN or +inf log-masses in batch elements "
            f"{invalid.nonzero().flatten().tolist()}"
        )
    dead = torch.isneginf(flat).all(-1)
    if on_degenerate == "raise":
        raise DegenerateBeliefError(
            f"histogram belief: no mass left on the grid in batch elements "
            f"{dead.nonzero().flatten().tolist()}; pass on_degenerate='uniform' to reset such "
            "elements to the uniform belief instead"
        )
    out = normalize_log_weights(flat, "uniform")
    valid = grid.flat_valid() if grid is not None else None
    if valid is not None:
        # The reset made every cell equal; the uniform belief lies on the valid cells only.
        count = valid.sum(-1, keepdim=True).clamp_min(1).to(out.dtype)
        uniform = torch.where(valid, -torch.log(count), torch.full_like(out, -math.inf))
        out = torch.where(dead[:, None], uniform, out)
    return out


def diffusion_kernel(sigma: Tensor | float, taps: int, periodic: bool = False) -> Tensor:
    """The discrete Gaussian kernel of variance ``sigma^2`` (in cells^2) on ``taps`` cells.

    Offsets -R..R (``taps = 2 R + 1``) on a line, or 0..taps-1 on a ring of ``taps``
    cells (``periodic``: the exact wrapped kernel). Computed from the Fourier series
    ``exp(sigma^2 (cos w - 1))`` at ``taps`` frequencies: on a line this wraps the
    kernel's tail beyond R onto the taps, so R should reach well past sigma (the
    callers take R >= 4 sigma + 2). Sums to one; differentiable w.r.t. ``sigma``.
    Returns (taps,) in ``sigma``'s dtype (float32 for a number).
    """
    check_count("taps", taps)
    sigma = sigma if isinstance(sigma, Tensor) else torch.tensor(float(sigma))
    if not periodic and taps % 2 == 0:
        raise ConfigError(f"taps: a kernel on a line needs an odd count (2 R + 1), got {taps}")
    k = torch.arange(taps, dtype=torch.float64, device=sigma.device)
    offsets = k if periodic else k - taps // 2
    omega = 2 * math.pi * k / taps
    spectrum = torch.exp(sigma.to(torch.float64).square() * (torch.cos(omega) - 1))  # (taps,)
    basis = torch.cos(omega[None, :] * offsets[:, None])  # (taps offsets, taps frequencies)
    kernel = (basis * spectrum[None, :]).sum(-1) / taps
    # Rounding can leave -1e-17 where the kernel is ~0: a probability must not be negative.
    return kernel.clamp_min(0).to(sigma.dtype)


def _line_blur_matrix(sigma: Tensor, cells: int) -> Tensor:
    """(cells, cells) ``M[i', i]`` = the discrete Gaussian's tap at ``i' - i`` (zero
    beyond its reach: the grid's ends drop what is blurred past them)."""
    radius = int(math.ceil(4 * float(sigma.detach()))) + _EXTRA_TAPS
    kernel = diffusion_kernel(sigma, 2 * radius + 1)
    i = torch.arange(cells, device=sigma.device)
    d = i[:, None] - i[None, :]
    taps = kernel[(d + radius).clamp(0, 2 * radius)]
    return torch.where(d.abs() <= radius, taps, torch.zeros_like(taps))


def _ring_blur_matrix(sigma: Tensor, bins: int) -> Tensor:
    """(bins, bins) ``M[o', o]`` = the wrapped discrete Gaussian at ``(o' - o) mod bins``."""
    kernel = diffusion_kernel(sigma, bins, periodic=True)
    o = torch.arange(bins, device=sigma.device)
    return kernel[(o[:, None] - o[None, :]) % bins]


def _is_zero(sigma: Tensor) -> bool:
    """Whether a noise std is exactly 0 and learns nothing (its blur can be skipped)."""
    return not sigma.requires_grad and bool(sigma.detach() == 0)


def blur(p: Tensor, sigma_xy: Tensor | float = 0.0, sigma_theta: Tensor | float = 0.0) -> Tensor:
    """Probabilities (B, O, H, W) blurred by Gaussians of std ``sigma_xy`` *cells* on x and
    y (zero-padded: mass blurred off the grid is lost) and ``sigma_theta`` *bins* on the
    heading (circular), with the discrete Gaussian kernel (see the module: its variance
    is exactly sigma^2). Not renormalized. Differentiable w.r.t. ``p`` and the stds."""
    _, bins, height, width = p.shape
    sx = torch.as_tensor(sigma_xy, dtype=p.dtype, device=p.device)
    st = torch.as_tensor(sigma_theta, dtype=p.dtype, device=p.device)
    if not _is_zero(sx):
        p = torch.einsum("xj,bohj->bohx", _line_blur_matrix(sx, width).to(p.dtype), p)
        p = torch.einsum("yi,boiw->boyw", _line_blur_matrix(sx, height).to(p.dtype), p)
    if not _is_zero(st) and bins > 1:
        p = torch.einsum("po,bohw->bphw", _ring_blur_matrix(st, bins).to(p.dtype), p)
    return p


def _hat(d: Tensor) -> Tensor:
    """Linear interpolation's weight at a distance of ``d`` cells: ``max(0, 1 - |d|)``."""
    return (1 - d.abs()).clamp_min(0)


def _shift_matrix(shift: Tensor, cells: int) -> Tensor:
    """(..., cells, cells) ``M[i', i] = hat(i' - i - shift)``: mass at i goes to the two
    cells around ``i + shift`` (shift (...) in cells); what passes an end is lost."""
    i = torch.arange(cells, dtype=shift.dtype, device=shift.device)
    return _hat(i[:, None] - i[None, :] - shift[..., None, None])


def _ring_shift_matrix(shift: Tensor, bins: int) -> Tensor:
    """(B, bins, bins) ``M[o', o] = hat(wrap(o' - o - shift))``, circular (shift (B,) bins)."""
    o = torch.arange(bins, dtype=shift.dtype, device=shift.device)
    d = o[:, None] - o[None, :] - shift[:, None, None]
    return _hat(d - bins * torch.floor(d / bins + 0.5))


def motion_update(
    log_belief: Tensor,
    grid: HistogramGrid,
    control: Tensor,
    sigma_xy: Tensor | float = 0.0,
    sigma_theta: Tensor | float = 0.0,
    on_degenerate: OnDegenerate = "raise",
) -> Tensor:
    """The belief (B, O, H, W) moved by the odometry ``control`` (B, 3) (dx m, dy m,
    dtheta rad in the robot frame at the previous pose), then blurred by Gaussians of
    std ``sigma_xy`` metres and ``sigma_theta`` radians; renormalized (see the module:
    each bin's translation rotated by its heading, linear interpolation, mass off the
    grid dropped). An element whose whole mass leaves the grid is degenerate
    (``on_degenerate``). Returns log-probabilities (B, O, H, W).
    """
    grid.check(log_belief)
    check_shape("control (odometry)", control, (grid.batch_size, 3), "(B, 3)")
    p = exp_flushed(log_belief)
    control = control.to(p.dtype)
    dx, dy, dtheta = control[:, 0:1], control[:, 1:2], control[:, 2]
    heading = grid.headings().to(p.dtype)[None, :]  # (1, O)
    cos, sin = torch.cos(heading), torch.sin(heading)
    along_x = (dx * cos - dy * sin) / grid.cell  # (B, O) columns
    along_y = (dx * sin + dy * cos) / grid.cell  # (B, O) rows
    p = torch.einsum("boxj,bohj->bohx", _shift_matrix(along_x, grid.width), p)
    p = torch.einsum("boyi,boiw->boyw", _shift_matrix(along_y, grid.height), p)
    if grid.bins > 1:
        turn = _ring_shift_matrix(dtheta / grid.bin_width, grid.bins)  # (B, O, O)
        p = torch.einsum("bpo,bohw->bphw", turn, p)
    sx = torch.as_tensor(sigma_xy, dtype=p.dtype, device=p.device) / grid.cell
    st = torch.as_tensor(sigma_theta, dtype=p.dtype, device=p.device) / grid.bin_width
    p = blur(p, sx, st)
    mask = grid.mask()
    if mask is not None:
        p = p * mask
    return normalize(safe_log(p), grid, on_degenerate)


def observation_update(
    log_belief: Tensor,
    log_likelihood: Tensor,
    grid: HistogramGrid | None = None,
    on_degenerate: OnDegenerate = "raise",
) -> Tensor:
    """``log b + log f`` renormalized: the belief (B, O, H, W) weighed by the
    log-likelihood of one observation at every cell (B, O, H, W) (up to a constant per
    element). NaN or +inf log-likelihoods raise
    :class:`~pfnets.filtering.belief.DegenerateBeliefError`; -inf empties a cell."""
    check_shape("log_likelihood", log_likelihood, tuple(log_belief.shape), "(B, O, H, W)")
    # One pass: a sum is NaN or +inf exactly when some term is NaN or +inf (-inf, an
    # empty cell, is allowed; -inf + inf is NaN).
    total = log_likelihood.detach().sum()
    if bool(torch.isnan(total) | torch.isposinf(total)):
        invalid = torch.isnan(log_likelihood) | torch.isposinf(log_likelihood)
        bad = invalid.flatten(1).any(-1).nonzero().flatten().tolist()
        raise DegenerateBeliefError(
            f"observation model returned NaN or +inf log-likelihoods in batch elements {bad}"
        )
    return normalize(log_belief + log_likelihood, grid, on_degenerate)


def prune(log_belief: Tensor, threshold: float, grid: HistogramGrid | None = None) -> Tensor:
    """The belief with every cell holding less than ``threshold`` of the mass emptied
    (never the fullest cell), renormalized; ``threshold`` 0: unchanged."""
    if threshold <= 0:
        return log_belief
    flat = log_belief.flatten(1)
    floor = torch.minimum(flat.detach().amax(-1, keepdim=True),
                          flat.new_tensor(math.log(threshold)))  # fmt: skip
    kept = torch.where(flat >= floor, flat, torch.full_like(flat, -math.inf))
    return normalize(kept.view_as(log_belief), grid)


def estimate(log_belief: Tensor, grid: HistogramGrid) -> Tensor:
    """The belief's mean pose (B, 3): the x and y means of the cell centres, the circular
    mean of the bins' headings, wrapped to [-pi, pi) (the mean of :meth:`HistogramGrid.belief`
    as :meth:`Belief.mean` takes it, from the marginals)."""
    p = exp_flushed(log_belief)
    x, y = grid.axes()
    mean_x = (p.sum((1, 2)) * x.to(p.dtype)).sum(-1)
    mean_y = (p.sum((1, 3)) * y.to(p.dtype)).sum(-1)
    heading = p.sum((2, 3))  # (B, O)
    angles = grid.headings().to(p.dtype)
    theta = torch.atan2(
        (heading * torch.sin(angles)).sum(-1), (heading * torch.cos(angles)).sum(-1)
    )
    return torch.stack([mean_x, mean_y, wrap_angle(theta)], -1)


class HistogramMotion(nn.Module):
    """The histogram's transition: ``motion(log_belief (B, O, H, W), control (B, 3))``,
    :func:`motion_update` on ``grid`` with the noise ``(sigma_xy m, sigma_theta rad)``:
    a tensor (2,), or a function returning one at each step (learned noise, read with
    the parameters of the moment)."""

    def __init__(
        self,
        grid: HistogramGrid,
        noise: Tensor | Sequence[float] | Callable[[], Tensor] = (0.0, 0.0),
        on_degenerate: OnDegenerate = "raise",
    ) -> None:
        super().__init__()
        self.grid = grid
        self.noise = noise
        self.on_degenerate: OnDegenerate = on_degenerate

    def sigmas(self) -> Tensor:
        """(sigma_xy m, sigma_theta rad), shape (2,)."""
        noise = self.noise() if callable(self.noise) else self.noise
        out = torch.as_tensor(noise, dtype=self.grid.origin.dtype)
        check_shape("noise (sigma_xy, sigma_theta)", out, (2,), "(2,)")
        return out.to(self.grid.origin.device)

    def forward(self, log_belief: Tensor, control: Tensor) -> Tensor:
        sigma_xy, sigma_theta = self.sigmas().unbind()
        return motion_update(
            log_belief, self.grid, control, sigma_xy, sigma_theta, self.on_degenerate
        )


class HistogramFilter(ParticleFilter):
    """A histogram filter with the particle filter's interface (see the module).

    Its beliefs are :class:`Belief` s whose states are the grid's cell centres (fixed,
    computed once: :attr:`centres`) and whose log-weights are the histogram; ``run``
    and ``run_truncated`` also take particles, which they histogram into the grid
    first. The histogram filter never resamples; its ``resampled`` flags are False.

    Args:
        grid: the grid.
        observation: an :class:`~pfnets.filtering.filter.ObservationModel`, asked for
            the log-likelihoods of the cells that hold mass (their centres, (B, K, 3)),
            or None (no observation updates).
        noise: the motion's Gaussian stds (sigma_xy m, sigma_theta rad), see
            :class:`HistogramMotion`.
        prune: after every update, empty the cells holding less than this share of the
            mass (0: never; an approximation that keeps the cells to score few).
        on_degenerate: an element whose mass all leaves the grid, or whose every
            cell is ruled out: ``"raise"``, or reset to the uniform belief over the grid.
    """

    transition: HistogramMotion

    def __init__(
        self,
        grid: HistogramGrid,
        observation: ObservationModel | None,
        *,
        noise: Tensor | Sequence[float] | Callable[[], Tensor] = (0.0, 0.0),
        prune: float = 0.0,
        on_degenerate: OnDegenerate = "raise",
    ) -> None:
        if not 0 <= prune < 1:
            raise ConfigError(f"prune: expected a share in [0, 1), got {prune}")
        super().__init__(
            HistogramMotion(grid, noise, on_degenerate),
            observation,  # type: ignore[arg-type]  # None: no observation updates
            resampler=None,
            angular=(2,),
            on_degenerate=on_degenerate,
        )
        self.grid = grid
        self.prune = prune
        self.centres = grid.centres()

    def extra_repr(self) -> str:
        o, h, w = self.grid.shape
        return f"cells={o}x{h}x{w}, cell={self.grid.cell} m, prune={self.prune}"

    # ------------------------------------------------------------------ beliefs
    def on_grid(self, belief: Belief) -> Belief:
        """``belief`` as this filter's belief: unchanged (normalized) if its states are
        the cell centres, else its particles histogrammed into the grid."""
        if belief.states.shape == self.centres.shape and torch.equal(belief.states, self.centres):
            log = normalize(belief.log_weights.view(-1, *self.grid.shape), self.grid,
                            self.on_degenerate)  # fmt: skip
        else:
            log = self.grid.histogram(belief.states, belief.log_weights, self.on_degenerate)
        return self.as_belief(log)

    def as_belief(self, log_belief: Tensor) -> Belief:
        """The histogram (B, O, H, W) as a Belief on the cell centres."""
        return self.grid.belief(log_belief, self.centres)

    def histogram(self, belief: Belief) -> Tensor:
        """This filter's belief as its histogram (B, O, H, W) of log-probabilities."""
        if belief.states is not self.centres:
            check_shape("states", belief.states, tuple(self.centres.shape), "(B, N, 3)")
        return belief.log_weights.view(-1, *self.grid.shape)

    # ------------------------------------------------------------------ updates
    def predict(self, belief: Belief, control: Any) -> Belief:
        """The motion update (:func:`motion_update`), then pruning when configured."""
        log = self.transition(self.histogram(belief), control)
        return self.as_belief(prune(log, self.prune, self.grid))

    def log_likelihood(self, belief: Belief, observation: Any) -> Tensor:
        """The observation model's log-likelihood (B, O, H, W) at the cells that hold mass
        (0 at the others, which stay empty whatever it is): one call on the centres
        (B, K, 3) of the K cells of the element that holds most (an element with fewer
        also scores a few empty ones)."""
        if self.observation is None:
            raise ConfigError("this histogram filter has no observation model; pass none")
        flat = belief.log_weights
        b, n = flat.shape
        full = torch.isfinite(flat)
        counts = full.sum(-1)
        most = int(counts.max())
        if most == n:
            scored = self.observation(self.centres, observation)
            check_shape("observation model output (log-likelihood)", scored, (b, most), "(B, K)")
            return scored.to(flat.dtype).view(-1, *self.grid.shape)
        # Each element's full cells packed in flat order (a cumulative count gives each its
        # slot, O(N), no sort); slots past an element's count score cell 0 and are dropped.
        slot = torch.where(full, torch.cumsum(full, -1) - 1, torch.full_like(counts[:, None], most))
        cells = torch.arange(n, device=flat.device).expand(b, n)
        index = torch.zeros(b, most + 1, dtype=torch.long, device=flat.device)
        index = index.scatter(1, slot, cells)[:, :most]
        states = self.centres.gather(1, index[..., None].expand(-1, -1, 3))
        scored = self.observation(states, observation)
        check_shape("observation model output (log-likelihood)", scored, (b, most), "(B, K)")
        used = torch.arange(most, device=flat.device)[None, :] < counts[:, None]
        # The unused slots go to a spare column n, cut off after the scatter.
        target = torch.where(used, index, torch.full_like(index, n))
        ll = flat.new_zeros(b, n + 1).scatter(1, target, scored.to(flat.dtype))[:, :n]
        return ll.reshape(-1, *self.grid.shape)

    def update(self, belief: Belief, observation: Any) -> Belief:
        """The observation update (:func:`observation_update`), then pruning."""
        log = self.histogram(belief)
        log = observation_update(log, self.log_likelihood(belief, observation), self.grid,
                                 self.on_degenerate)  # fmt: skip
        return self.as_belief(prune(log, self.prune, self.grid))

    def estimate(self, belief: Belief) -> Tensor:
        """The belief's mean pose (B, 3) (:func:`estimate`)."""
        return estimate(self.histogram(belief), self.grid)

    # ------------------------------------------------------------------ runs
    def run(
        self,
        belief: Belief,
        controls: Any = None,
        observations: Any = None,
        **kwargs: Any,
    ) -> RunOutput:
        """:meth:`ParticleFilter.run` from ``belief`` histogrammed into the grid
        (:meth:`on_grid`); the beliefs returned are on the cell centres."""
        return super().run(self.on_grid(belief), controls, observations, **kwargs)

    def run_truncated(
        self,
        belief: Belief,
        controls: Any = None,
        observations: Any = None,
        **kwargs: Any,
    ) -> Iterator[Segment]:
        """:meth:`ParticleFilter.run_truncated` from ``belief`` histogrammed into the grid."""
        return super().run_truncated(self.on_grid(belief), controls, observations, **kwargs)

    def step(self, belief: Belief, control: Any = None, observation: Any = None,
             **kwargs: Any) -> Belief:  # fmt: skip
        """:meth:`ParticleFilter.step` from ``belief`` on the grid (:meth:`on_grid`)."""
        return super().step(self.on_grid(belief), control, observation, **kwargs)
