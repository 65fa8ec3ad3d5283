"""pybullet, imported without the banner its C extension prints.

``import pybullet`` prints ``pybullet build time: ...`` from C, straight to a
file descriptor (2, stderr, in the build pinned here; some builds use 1), where
no Python-level redirection reaches it. Every pfnets module that needs pybullet
imports it from here, so the banner never reaches a command's output.
"""

from __future__ import annotations

import ctypes
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["pybullet", "fd_silenced"]


def _flush_c_stdio() -> None:
    """Flush C's stdio buffers (a pipe is fully buffered, so text may still sit there)."""
    if os.name == "posix":
        ctypes.CDLL(None).fflush(None)


@contextmanager
def fd_silenced(fd: int) -> Iterator[None]:
    """Point file descriptor ``fd`` at ``os.devnull`` for the block, then restore it.

    Python's ``sys.stdout`` and ``sys.stderr`` are flushed first and C's buffers
    before the restore, so nothing written outside the block is lost or
    swallowed. Without such a descriptor (a closed stream) there is nothing to
    silence.
    """
    for stream in (sys.stdout, sys.stderr):
        if stream is not None:
            stream.flush()
    try:
        saved = os.dup(fd)
    except OSError:
        yield
        return
    try:
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, fd)
        os.close(null)
        yield
    finally:
        _flush_c_stdio()
        os.dup2(saved, fd)
        os.close(saved)


with fd_silenced(1), fd_silenced(2):
    import pybullet
