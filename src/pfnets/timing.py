"""Per-stage wall-clock times of a pipeline (``pfnets bench --only generation --profile``).

A pipeline takes an optional :class:`StageTimes` and wraps each stage in
``timed(times, name)``; with ``times=None`` that is a shared no-op context, so
an uninstrumented run pays one function call per stage and nothing else.
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Mapping
from contextlib import AbstractContextManager, contextmanager, nullcontext

__all__ = ["StageTimes", "timed"]

_NO_TIMING = nullcontext()


class StageTimes:
    """Seconds per named stage, summed over every time the stage ran.

    ``seconds`` maps a stage name to its total wall-clock seconds, in the order
    the stages first ran. Stages should not nest (each second is counted once).
    """

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Add the wall-clock time of the ``with`` block to stage ``name``."""
        start = time.perf_counter()
        try:
            yield
        finally:
            self.add(name, time.perf_counter() - start)

    def add(self, name: str, seconds: float) -> None:
        """Add ``seconds`` to stage ``name``."""
        self.seconds[name] = self.seconds.get(name, 0.0) + seconds

    def merge(self, seconds: Mapping[str, float]) -> None:
        """Add every stage of ``seconds`` (another collector's :attr:`seconds`)."""
        for name, value in seconds.items():
            self.add(name, value)


def timed(times: StageTimes | None, name: str) -> AbstractContextManager[None]:
    """``times.stage(name)``, or a no-op context when ``times`` is None."""
    return _NO_TIMING if times is None else times.stage(name)
