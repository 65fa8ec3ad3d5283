"""``exp`` and ``logsumexp`` of log-probabilities without the CPU's slow path.

On x86 CPUs, PyTorch's vectorized float32 ``exp`` is 5-30x slower on arguments
whose result lies below the smallest normal float (about ``exp(-87.3)``) or is
zero (``-inf``) than on any other: a belief's log-weights after a sharp
observation, and a pruned histogram's empty cells (``-inf``), are mostly such
arguments. Clamping the arguments at the log of the smallest normal number first
gives the same floats wherever it matters: a flushed term is below
``finfo.tiny`` (1.2e-38 for float32), which no sum that holds a term of 1 (the
maximum, after the shift) can show, and its gradient is below that too.

Shapes: any; ``dim`` as in :func:`torch.logsumexp`.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor
from torch.nn import functional as F

__all__ = ["exp_flushed", "logsumexp", "exp_floor"]


def exp_floor(dtype: torch.dtype) -> float:
    """The argument below which :func:`exp_flushed` gives 0: one above the ``log`` of
    the smallest normal number of ``dtype`` (-86.3 for float32, -707.4 for float64),
    so that the clamped argument's ``exp`` is itself normal (no slow path)."""
    return math.log(torch.finfo(dtype).tiny) + 1.0


def exp_flushed(x: Tensor) -> Tensor:
    """``exp(x)``, with 0 for ``x`` below ``exp_floor + 0.01`` (results under about
    3.2e-38 for float32; ``-inf`` -> 0 as ``exp``). Differentiable: the gradient is
    ``exp(x)`` where kept, 0 where flushed."""
    floor = exp_floor(x.dtype)
    # threshold (one vectorized pass) rather than a boolean mask: where / masked_fill
    # run several times slower than exp itself on a CPU. The 0.01 margin puts the
    # clamped arguments' exp (floor, rounded) safely under the threshold.
    return F.threshold(torch.exp(x.clamp(min=floor)), math.exp(floor + 0.01), 0.0)


def logsumexp(x: Tensor, dim: int = -1, keepdim: bool = False) -> Tensor:
    """:func:`torch.logsumexp` over ``dim``, each term at least the largest plus
    :func:`exp_floor` (a term that far below adds under 1e-37 to a sum of at least 1):
    the same float, -inf for an all -inf slice, +inf or NaN for a slice holding one.
    Differentiable: the gradient is the softmax, 0 for the raised terms."""
    # Each term raised to the largest's exp_floor below it: torch.logsumexp then never
    # meets an argument below exp_floor (it subtracts that largest itself). A slice
    # whose largest is -inf, +inf or NaN has that bound too and keeps torch's value.
    low = x.detach().amax(dim, keepdim=True) + exp_floor(x.dtype)
    return torch.logsumexp(torch.maximum(x, low), dim, keepdim)
