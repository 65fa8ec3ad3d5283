"""A per-process cache for the dataset readers' maps, file handles and free spaces.

Both readers keep what is costly to rebuild per house (decoded maps, open HDF5
handles, free-space grids) and both are used by ``DataLoader`` workers that fork
from the process that built the dataset. A forked worker must start empty: an
inherited h5py handle must never be used (or closed) in two processes, and the
parent's cached entries are memory the worker should not pin.
"""

from __future__ import annotations

import os
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Generic, TypeVar

from pfnets.errors import check_count

__all__ = ["ProcessCache"]

K = TypeVar("K", bound=Hashable)
V = TypeVar("V")


class ProcessCache(Generic[K, V]):
    """Least-recently-used entries of at most ``capacity`` keys (None: no limit; 0: keep
    none), emptied whenever it is used from another process than the one that filled it
    (a fork)."""

    def __init__(self, capacity: int | None = None) -> None:
        if capacity is not None:
            check_count("capacity", capacity, minimum=0)
        self.capacity = capacity
        self._entries: OrderedDict[K, V] = OrderedDict()
        self._pid = os.getpid()

    def _here(self) -> OrderedDict[K, V]:
        """This process's entries (a fresh, empty dict after a fork)."""
        if os.getpid() != self._pid:
            self._entries, self._pid = OrderedDict(), os.getpid()
        return self._entries

    def get(self, key: K, build: Callable[[], V]) -> V:
        """The entry of ``key``; ``build()`` makes it when this process has none. The least
        recently used entry is dropped once there are more than ``capacity``."""
        entries = self._here()
        if key in entries:
            entries.move_to_end(key)
            return entries[key]
        value = build()
        entries[key] = value
        if self.capacity is not None and len(entries) > self.capacity:
            entries.popitem(last=False)
        return value

    def values(self) -> list[V]:
        """This process's entries, least recently used first."""
        return list(self._here().values())

    def clear(self) -> None:
        """Forget this process's entries."""
        self._here().clear()

    def __len__(self) -> int:
        return len(self._here())
