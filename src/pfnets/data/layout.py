"""Where a dataset's files sit under its root: the one place the layout is spelled.

::

    ROOT/<split>/house-<index>.h5     pfnets' HDF5 house files (index 5 digits, 00000...)
    ROOT/<split>/*.tfrecord(s)        TFRecord files in a split folder
    ROOT/<split>.tfrecord(s)          the authors' one TFRecord file per split

Only names and paths here, no file is opened: every reader and writer imports this
module, and it imports nothing of pfnets but :mod:`pfnets.errors`, so it closes no
import circle.
"""

from __future__ import annotations

from pathlib import Path

from pfnets.errors import DatasetError

__all__ = [
    "HOUSE_GLOB",
    "TFRECORD_SUFFIXES",
    "TFRECORD_GLOBS",
    "house_name",
    "house_index",
    "house_path",
    "house_files",
    "is_tfrecord",
    "split_tfrecord_files",
]

_HOUSE_PREFIX = "house-"
_HOUSE_SUFFIX = ".h5"
#: The glob of a split folder's house files.
HOUSE_GLOB = f"{_HOUSE_PREFIX}*{_HOUSE_SUFFIX}"
#: File name endings of TFRecord files.
TFRECORD_SUFFIXES = (".tfrecord", ".tfrecords")
#: The globs of TFRecord files, as error messages name them: ``*.tfrecord, *.tfrecords``.
TFRECORD_GLOBS = ", ".join(f"*{suffix}" for suffix in TFRECORD_SUFFIXES)


def house_name(index: int) -> str:
    """The file name of house ``index`` (``house-00012.h5``)."""
    return f"{_HOUSE_PREFIX}{index:05d}{_HOUSE_SUFFIX}"


def house_index(path: str | Path) -> int:
    """The index of the house file ``path`` (the inverse of :func:`house_name`).

    Raises:
        DatasetError: ``path`` is not named as a house file.
    """
    name = Path(path).name
    digits = name.removeprefix(_HOUSE_PREFIX).removesuffix(_HOUSE_SUFFIX)
    if f"{_HOUSE_PREFIX}{digits}{_HOUSE_SUFFIX}" != name or not digits.isdigit():
        raise DatasetError(f"{name}: not a house file name ({HOUSE_GLOB})")
    return int(digits)


def house_path(root: str | Path, split: str, index: int) -> Path:
    """Where house ``index`` of ``split`` lives under the dataset root."""
    return Path(root) / split / house_name(index)


def house_files(folder: Path) -> list[Path]:
    """The house files in a split folder, sorted (so by index); empty when there are none."""
    return sorted(folder.glob(HOUSE_GLOB))


def is_tfrecord(path: Path) -> bool:
    """Whether ``path`` is named as a TFRecord file (by its suffix only)."""
    return path.suffix in TFRECORD_SUFFIXES


def split_tfrecord_files(root: Path, split: str) -> list[Path]:
    """Where the authors' one TFRecord file of ``split`` may be, in order of preference
    (``root/split.tfrecord``, ``root/split.tfrecords``); they need not exist."""
    return [root / f"{split}{suffix}" for suffix in TFRECORD_SUFFIXES]
