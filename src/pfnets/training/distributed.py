"""Training on several processes (``torchrun``): ranks, gradient averaging, data shares.

A run on N ranks with ``batch_size`` B is one run with a global batch of N * B:

- **Data.** Every rank builds the same seeded epoch order; global batch j is
  ``order[j*N*B : (j+1)*N*B]`` (the batch j of a single process of batch N * B)
  and rank r reads its slice ``[r*B : (r+1)*B]`` of it (:func:`rank_share`), so
  the ranks' shares are disjoint and together cover the epoch.
- **Gradients.** After each backward, :meth:`Ranks.average_gradients` all-reduces
  the gradients and divides by N. We do not wrap the model in
  ``DistributedDataParallel``: DDP's gradient hooks are armed by the wrapper's
  ``forward``, and a localization model is never called through ``forward``: the
  particle filter calls its observation and transition submodules step by step,
  several BPTT segments (backward passes) per batch. One explicit all-reduce per
  optimizer step is robust to that, and costs little at this model's size
  (it gives up DDP's overlap of communication with the backward pass).
- **Weights.** Every rank starts from rank 0's weights (broadcast; they are
  equal anyway, same seed or same checkpoint), and since every rank applies the
  same averaged gradients with the same optimizer they stay equal;
  :meth:`Ranks.check_in_sync` verifies it at every checkpoint.
- **Files.** Only rank 0 writes (checkpoints, model, logs, config, TensorBoard)
  and only rank 0 reads the checkpoint on resume (:meth:`Ranks.from_main`
  broadcasts it), so several machines need not share a filesystem.

Launched by ``torchrun`` (``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``,
``MASTER_ADDR``, ``MASTER_PORT`` set) with ``WORLD_SIZE`` > 1, or with
``distributed=on``, :func:`setup` joins the process group: gloo for CPU tensors
and, where CUDA is available, NCCL for CUDA tensors, each rank on the GPU of its
``LOCAL_RANK``.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import torch
import torch.distributed as dist
from torch import Tensor, nn

from pfnets.atomic import atomic_write_text
from pfnets.errors import ConfigError, PfnetsError
from pfnets.runtime import resolve_device

__all__ = ["MODES", "LAYOUT_FILE", "Ranks", "wanted", "setup", "rank_share"]

#: Values of ``TrainConfig.distributed``.
MODES: tuple[str, ...] = ("auto", "on", "off")
#: The variables ``torchrun`` sets that :func:`setup` reads (``env://``).
_ENV: tuple[str, ...] = ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT")
#: A run directory's record of its ranks (only for runs on more than one).
LAYOUT_FILE = "distributed.json"

T = TypeVar("T")


@dataclass
class Ranks:
    """This process's place in the run: rank, world size, device, and the collectives.

    With ``world_size`` 1 (a plain run) every collective is a no-op, so the loop
    calls them unconditionally and a single process computes exactly what it did
    before distributed training existed.
    """

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))
    #: Whether :func:`setup` created the process group (then :meth:`close` ends it).
    owns_group: bool = False

    @property
    def active(self) -> bool:
        """Whether there are other ranks to talk to."""
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        """Rank 0: the one that reads and writes the run's files."""
        return self.rank == 0

    def use_device(self, name: str) -> torch.device:
        """Bind the training device ``name`` (a ``TrainConfig.device``): a CUDA rank
        takes the GPU of its ``LOCAL_RANK``."""
        device = resolve_device(name)
        if device.type == "cuda" and (self.active or self.owns_group):
            if self.local_rank >= torch.cuda.device_count():
                raise ConfigError(
                    f"distributed: LOCAL_RANK {self.local_rank} but only "
                    f"{torch.cuda.device_count()} CUDA devices on this machine"
                )
            device = torch.device("cuda", self.local_rank)
            torch.cuda.set_device(device)
        self.device = device
        return device

    def close(self) -> None:
        """Leave the process group if :func:`setup` joined it."""
        if self.owns_group and dist.is_initialized():
            dist.destroy_process_group()
        self.owns_group = False

    # -- collectives -------------------------------------------------------------

    def sum(self, values: Sequence[float]) -> list[float]:
        """The sum over ranks of each of ``values`` (float64)."""
        if not self.active:
            return [float(v) for v in values]
        t = torch.tensor([float(v) for v in values], dtype=torch.float64, device=self.device)
        dist.all_reduce(t)
        return t.tolist()

    def mean(self, values: Sequence[float]) -> list[float]:
        """The mean over ranks of each of ``values``."""
        return [v / self.world_size for v in self.sum(values)]

    def any(self, *flags: bool) -> tuple[bool, ...]:
        """Each flag, true when it is true on any rank: decisions that every rank must
        take together (stop, checkpoint), though each rank's clock may say otherwise."""
        return tuple(v > 0 for v in self.sum([float(f) for f in flags]))

    def average_gradients(self, module: nn.Module) -> None:
        """Replace every gradient of ``module`` by its mean over ranks (in place).

        Each rank's loss is the mean over its B trajectories (and the steps), and
        every rank has B of them (the loader drops incomplete batches), so the
        mean over ranks of the gradients is the gradient of the mean over the
        N * B trajectories of the global batch: the single-process update. The L2
        penalty, added on every rank, averages to itself. A gradient missing on
        a rank (a parameter its loss did not reach) counts as zero there, as it
        would in the single-process sum; one missing on every rank stays None,
        so the optimizer skips the parameter as a single process would.
        Gradient-norm clipping, if added, belongs after this call: it must see
        the global gradient.
        """
        if not self.active:
            return
        params = [p for p in module.parameters() if p.requires_grad]
        for group in _by_dtype(params).values():
            if any(p.grad is not None and p.grad.is_sparse for p in group):
                raise ConfigError("distributed: sparse gradients are not supported")
            present = [p.grad is not None for p in group]
            # One buffer: every gradient (zeros where missing), then one presence count
            # per parameter, so a single all-reduce per dtype does everything.
            flat = torch.cat(
                [(p.grad if p.grad is not None else torch.zeros_like(p)).reshape(-1) for p in group]
                + [torch.tensor(present, dtype=group[0].dtype, device=group[0].device)]
            )
            dist.all_reduce(flat)
            counts = flat[-len(group) :].tolist()
            offset = 0
            for p, count in zip(group, counts, strict=True):
                chunk = flat[offset : offset + p.numel()].view(p.shape)
                offset += p.numel()
                if count == 0:
                    continue
                if p.grad is None:
                    p.grad = torch.empty_like(p)  # the parameter's memory layout
                p.grad.copy_(chunk).div_(self.world_size)

    @torch.no_grad()
    def broadcast_module(self, module: nn.Module) -> None:
        """Give every rank rank 0's parameters and buffers (one flat broadcast, so that
        channels-last weights need no special case)."""
        if not self.active:
            return
        tensors = [*module.parameters(), *module.buffers()]
        for group in _by_dtype(tensors).values():
            flat = torch.cat([t.reshape(-1) for t in group])
            dist.broadcast(flat, src=0)
            offset = 0
            for t in group:
                t.copy_(flat[offset : offset + t.numel()].view(t.shape))
                offset += t.numel()

    @torch.no_grad()
    def check_in_sync(self, module: nn.Module, rtol: float = 1e-9) -> None:
        """Raise RuntimeError if a rank's weights differ from rank 0's.

        Compares, per parameter, the float64 sum and sum of absolute values: equal
        bit for bit when the ranks are in step (they apply the same averaged
        gradients); ``rtol`` only forgives a device's summation order.
        """
        if not self.active:
            return
        names, params = zip(*module.named_parameters(), strict=True)
        mine = torch.stack(
            [torch.stack([p.double().sum(), p.double().abs().sum()]) for p in params]
        ).to(self.device)
        every = [torch.empty_like(mine) for _ in range(self.world_size)]
        dist.all_gather(every, mine)
        reference = every[0]
        tol = rtol * (reference[:, 1:].abs() + 1e-30)
        for r, theirs in enumerate(every[1:], 1):
            bad = ((theirs - reference).abs() > tol).any(1)
            if bool(bad.any()):
                name = names[int(bad.nonzero()[0])]
                raise RuntimeError(
                    f"distributed: rank {r}'s weights differ from rank 0's (first: {name}); "
                    "the ranks are out of step"
                )

    def from_main(self, fn: Callable[[], T]) -> T:
        """``fn()`` run on rank 0 and its result sent to every rank (e.g. a checkpoint
        only rank 0's machine holds). An error on rank 0 is raised on every rank
        (pfnets' own errors as :class:`~pfnets.errors.PfnetsError` with the same
        message), so no rank is left waiting."""
        if not self.active:
            return fn()
        payload: list[Any] = [None]
        error: BaseException | None = None
        if self.is_main:
            try:
                payload = [("ok", fn())]
            except Exception as e:  # sent to the other ranks, then raised here as it was
                payload, error = [("error", isinstance(e, PfnetsError), str(e))], e
        dist.broadcast_object_list(payload, src=0, device=_object_device())
        if error is not None:
            raise error
        if payload[0][0] == "error":
            _, ours, message = payload[0]
            if ours:
                raise PfnetsError(message)
            raise RuntimeError(f"distributed: rank 0 failed: {message}")
        return payload[0][1]

    # -- the run directory's record of the ranks ------------------------------------

    def write_layout(self, out: Path, batch_size: int) -> None:
        """Rank 0: record the ranks in ``out/distributed.json`` (runs on several ranks)."""
        if not (self.is_main and self.active):
            return
        layout = {
            "world_size": self.world_size,
            "batch_size_per_rank": batch_size,
            "global_batch_size": batch_size * self.world_size,
            "backend": dist.get_backend(),
        }
        atomic_write_text(out / LAYOUT_FILE, json.dumps(layout, indent=1, sort_keys=True))

    def check_layout(self, out: Path) -> None:
        """On resume: the run must continue on as many ranks as it started with, since
        its position counts global batches (no record: a single-process run)."""
        path = out / LAYOUT_FILE
        saved = json.loads(path.read_text())["world_size"] if path.exists() else 1
        if saved != self.world_size:
            raise ConfigError(
                f"resume: {out} was trained on {saved} rank(s); resume it on {saved}, not "
                f"{self.world_size} (the run's position counts global batches of that many)"
            )


def _by_dtype(tensors: Sequence[Tensor]) -> dict[tuple[torch.dtype, torch.device], list[Tensor]]:
    groups: dict[tuple[torch.dtype, torch.device], list[Tensor]] = {}
    for t in tensors:
        groups.setdefault((t.dtype, t.device), []).append(t)
    return groups


def _object_device() -> torch.device:
    """Where pickled objects travel: gloo's CPU when the group has it, else this GPU."""
    backend = str(dist.get_backend())
    if "gloo" in backend or not torch.cuda.is_available():
        return torch.device("cpu")
    return torch.device("cuda", torch.cuda.current_device())


def wanted(mode: str, env: Mapping[str, str] | None = None) -> bool:
    """Whether ``TrainConfig.distributed`` = ``mode`` asks for a process group here:
    ``on`` always, ``off`` never, ``auto`` when launched by torchrun on several ranks."""
    if mode not in MODES:
        raise ConfigError(f"distributed: expected one of {list(MODES)}, got {mode!r}")
    env = os.environ if env is None else env
    if mode == "auto":
        return int(env.get("WORLD_SIZE", "1")) > 1
    return mode == "on"


def setup(mode: str) -> Ranks:
    """This process's :class:`Ranks`, joining the process group when :func:`wanted`.

    Uses a group that is already initialized (then leaves it to its owner), else
    initializes one from torchrun's environment (``env://``): gloo for CPU
    tensors, plus NCCL for CUDA tensors where CUDA is available. The training
    device is bound later (:meth:`Ranks.use_device`), once the run's config (a
    resumed one's) is known.
    """
    if not wanted(mode):
        return Ranks()
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    if torch.cuda.is_available() and local_rank < torch.cuda.device_count():
        # Before any CUDA work, so that NCCL and every tensor of this rank use its GPU.
        torch.cuda.set_device(local_rank)
    if dist.is_initialized():
        return Ranks(dist.get_rank(), dist.get_world_size(), local_rank, owns_group=False)
    missing = [k for k in _ENV if k not in os.environ]
    if missing:
        raise ConfigError(
            f"distributed={mode}: launch with torchrun (e.g. torchrun --nproc_per_node=2 "
            f"-m pfnets.cli train ...); missing environment: {', '.join(missing)}"
        )
    backend = "cpu:gloo,cuda:nccl" if torch.cuda.is_available() else "gloo"
    rank, world_size = int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"])
    dist.init_process_group(backend, init_method="env://", rank=rank, world_size=world_size)
    return Ranks(rank, world_size, local_rank, owns_group=True)


def rank_share(order: Sequence[int], batch_size: int, rank: int, world_size: int) -> list[int]:
    """Rank ``rank``'s items of an epoch ``order``: its slice ``[rank*B : (rank+1)*B]``
    of each global batch of ``world_size`` * B (an incomplete last one is dropped)."""
    if not 0 <= rank < world_size:
        raise ConfigError(f"rank {rank} out of range for world size {world_size}")
    g = batch_size * world_size
    whole = len(order) - len(order) % g
    lo, hi = rank * batch_size, (rank + 1) * batch_size
    return [i for j in range(0, whole, g) for i in order[j + lo : j + hi]]
