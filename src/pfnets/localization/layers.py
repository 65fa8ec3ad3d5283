"""The building blocks of PF-net's observation model, in TensorFlow-1's semantics.

The authors' network is TensorFlow 1 code; these layers reproduce what its
layers compute, in PyTorch, channels-last friendly:

- :class:`ParallelConv`: parallel 'same' convolutions, outputs concatenated on
  the channel axis (the paper's multi-scale, multi-dilation convolutions).
- :class:`LayerNorm2d`: layer normalization of each sample over (H, W, C) with
  an affine scale and shift per element (the (H, W, C)-shaped parameters give
  the ~1.7 M parameters of ``docs/network.md``), followed by an optional ReLU.
- :func:`max_pool_same`: TensorFlow's 3x3 stride-2 'same' max-pooling, which
  pads only after (bottom/right): ``ceil_mode`` pooling without padding computes
  exactly that (windows start at 0, 2, 4, ...), unlike PyTorch's symmetric
  ``padding=1`` which shifts every window by one pixel.
- :class:`LocallyConnected2d`: Keras' LocallyConnected2D, a convolution whose
  weights are untied (one kernel per output position), 'valid' padding.

Shapes: N samples, C channels, H x W pixels. Kernels are initialized as TF1's
``variance_scaling_initializer`` (truncated normal, std sqrt(1 / fan_in)), biases 0.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from pfnets.errors import ConfigError
from pfnets.localization.pfnet_core import patches

__all__ = [
    "ParallelConv",
    "LayerNorm2d",
    "max_pool_same",
    "LocallyConnected2d",
    "init_kernel",
    "as_channels_last",
]


def init_kernel(weight: Tensor, fan_in: int) -> None:
    """TF1 ``variance_scaling_initializer()``: truncated normal (+-2 std), std sqrt(1/fan_in)."""
    # 0.8796... is the std of a standard normal truncated at +-2: TF divides it out.
    std = math.sqrt(1.0 / fan_in) / 0.87962566103423978
    nn.init.trunc_normal_(weight, 0.0, std, -2 * std, 2 * std)


def as_channels_last(x: Tensor) -> Tensor:
    """``x`` (N, C, H, W) in channels-last memory, with channels-last strides even for C = 1.

    A contiguous tensor with C = 1 is in both formats, and oneDNN then picks NCHW
    for the convolution's output, which for 1 input and 48 output channels is 5x
    slower here than channels-last: the explicit (H*W, 1, W, 1) strides (a view)
    make it choose channels-last.
    """
    x = x.contiguous(memory_format=torch.channels_last)
    if x.shape[1] == 1:
        n, _, h, w = x.shape
        x = x.reshape(n, h, w, 1).permute(0, 3, 1, 2)
    return x


class ParallelConv(nn.Module):
    """Parallel 'same' convolutions of one input, concatenated: (N, C, H, W) -> (N, sum F, H, W).

    ``specs``: (filters, kernel, dilation) per branch, odd kernels, stride 1, with
    bias. With ``merge=True`` the branches of equal dilation run as one convolution
    whose smaller kernels are zero-padded to the largest (fewer calls and no
    concatenation copy for those branches; equal up to float rounding).
    """

    def __init__(
        self, in_channels: int, specs: Sequence[tuple[int, int, int]], merge: bool = True
    ) -> None:
        super().__init__()
        for filters, kernel, dilation in specs:
            if kernel % 2 != 1 or filters < 1 or dilation < 1:
                raise ConfigError(
                    "ParallelConv: expected (filters >= 1, an odd kernel, dilation >= 1), "
                    f"got {(filters, kernel, dilation)}"
                )
        self.specs = tuple(tuple(s) for s in specs)
        self.merge = merge
        self.weights = nn.ParameterList(
            nn.Parameter(torch.empty(f, in_channels, k, k)) for f, k, _ in self.specs
        )
        self.biases = nn.ParameterList(nn.Parameter(torch.zeros(f)) for f, _, _ in self.specs)
        for w, (_, k, _) in zip(self.weights, self.specs, strict=True):
            init_kernel(w, in_channels * k * k)

    @property
    def out_channels(self) -> int:
        """The concatenated number of filters."""
        return sum(f for f, _, _ in self.specs)

    def extra_repr(self) -> str:
        return f"specs={self.specs}, merge={self.merge}"

    def _groups(self) -> list[list[int]]:
        """Branch indices run together: consecutive branches of equal dilation if merging."""
        groups: list[list[int]] = []
        for i, (_, _, dilation) in enumerate(self.specs):
            if self.merge and groups and self.specs[groups[-1][0]][2] == dilation:
                groups[-1].append(i)
            else:
                groups.append([i])
        return groups

    def forward(self, x: Tensor) -> Tensor:
        outs = self.parts(x)
        return outs[0] if len(outs) == 1 else torch.cat(outs, 1)

    def parts(self, x: Tensor) -> list[Tensor]:
        """The convolutions' outputs before concatenation, (N, F_g, H, W) per group of
        branches run together, in order: a per-channel operation that follows (a
        max-pool) can run on each before the concatenation, which then copies less."""
        outs = []
        for group in self._groups():
            kernel = max(self.specs[i][1] for i in group)
            dilation = self.specs[group[0]][2]
            weight = torch.cat(
                [F.pad(self.weights[i], [(kernel - self.specs[i][1]) // 2] * 4) for i in group]
            )
            bias = torch.cat([self.biases[i] for i in group])
            pad = dilation * (kernel - 1) // 2
            outs.append(F.conv2d(x, weight, bias, padding=pad, dilation=dilation))
        return outs


class LayerNorm2d(nn.Module):
    """Layer norm of each sample over (H, W, C), affine per element, then ReLU if asked.

    Input and output (N, C, H, W); fastest on channels-last tensors, whose (N, H, W, C)
    view is contiguous and normalized without a copy. ``eps`` 1e-12 as TF1's
    ``tf.contrib.layers.layer_norm``. Parameters ``weight``, ``bias``: (H, W, C).
    """

    def __init__(
        self, channels: int, height: int, width: int, relu: bool = True, eps: float = 1e-12
    ) -> None:
        super().__init__()
        self.shape = (height, width, channels)
        self.relu = relu
        self.eps = eps
        self.weight = nn.Parameter(torch.ones(self.shape))
        self.bias = nn.Parameter(torch.zeros(self.shape))

    def extra_repr(self) -> str:
        return f"(H, W, C)={self.shape}, relu={self.relu}, eps={self.eps}"

    def forward(self, x: Tensor) -> Tensor:
        y = F.layer_norm(x.permute(0, 2, 3, 1), self.shape, self.weight, self.bias, self.eps)
        if self.relu:
            y = F.relu_(y)  # in place: layer_norm's backward does not need its output
        return y.permute(0, 3, 1, 2)


def max_pool_same(x: Tensor, kernel: int = 3, stride: int = 2) -> Tensor:
    """TensorFlow 'same' max-pooling: out = ceil(H / stride), padding only after.

    Exact for the sizes used here (odd ``kernel`` = stride + 1, even H): TF pads one
    row and column of -inf at the bottom/right, which ``ceil_mode`` reproduces.
    """
    return F.max_pool2d(x, kernel, stride, ceil_mode=True)


class LocallyConnected2d(nn.Module):
    """Keras ``LocallyConnected2D``, 'valid': untied ``kernel`` x ``kernel`` weights per position.

    ``out[n, p, f] = relu?(bias[p, f] + sum_{c, dy, dx} weight[p, c, dy, dx, f] *
    x[n, c, y_p + dy, x_p + dx])`` for the P = out_h * out_w output positions p
    (row-major). Parameters ``weight`` (P, C, k, k, F) and ``bias`` (P, F).
    The layer is linear in its input, so it can be applied to channel groups
    separately and summed (:meth:`patches` and :func:`torch.bmm` with a slice of
    ``weight``); :meth:`forward` applies it to a whole input.
    """

    def __init__(
        self, in_channels: int, out_channels: int, in_size: tuple[int, int], kernel: int
    ) -> None:
        super().__init__()
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.kernel = kernel
        self.out_size = (in_size[0] - kernel + 1, in_size[1] - kernel + 1)
        if min(self.out_size) < 1:
            raise ConfigError(f"LocallyConnected2d: kernel {kernel} larger than input {in_size}")
        positions = self.out_size[0] * self.out_size[1]
        self.weight = nn.Parameter(
            torch.empty(positions, in_channels, kernel, kernel, out_channels)
        )
        self.bias = nn.Parameter(torch.zeros(positions, out_channels))
        init_kernel(self.weight, in_channels * kernel * kernel)

    def extra_repr(self) -> str:
        return (
            f"{self.in_channels}, {self.out_channels}, kernel={self.kernel}, "
            f"out_size={self.out_size}"
        )

    @staticmethod
    def patches(x: Tensor, kernel: int) -> Tensor:
        """im2col: (N, C, H, W) -> (P, N, C * kernel^2), columns ordered (c, dy, dx).

        Position-major so that :func:`torch.bmm` over positions needs no further copy
        (:func:`~pfnets.localization.pfnet_core.patches`).
        """
        return patches(x, kernel)

    def forward(self, x: Tensor, relu: bool = True) -> Tensor:
        """(N, C, H, W) -> (N, F, out_h, out_w)."""
        cols = self.patches(x, self.kernel)
        weight = self.weight.reshape(cols.shape[0], -1, self.out_channels)
        out = torch.baddbmm(self.bias[:, None, :], cols, weight)  # (P, N, F)
        if relu:
            out = F.relu(out)
        return out.permute(1, 2, 0).reshape(x.shape[0], self.out_channels, *self.out_size)
