"""Which reader a dataset directory needs: :func:`open_dataset`.

The TFRecord reader is imported only when a directory holds TFRecord files, so
HDF5 datasets need none of the ``tfrecord`` extra's packages.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pfnets.data.config import SPLITS
from pfnets.data.dataset import TrajectoryDataset
from pfnets.data.layout import HOUSE_GLOB, house_files, is_tfrecord, split_tfrecord_files
from pfnets.data.protocol import Dataset
from pfnets.errors import ConfigError, DatasetError

__all__ = ["open_dataset"]

#: Options only the TFRecord reader takes, and only the HDF5 reader.
_TFRECORD_ONLY = ("steps", "resolution", "depth_scale", "image_size", "verify")
_HDF5_ONLY = ("generation",)


def open_dataset(root: str | Path, split: str, **kwargs: Any) -> Dataset:
    """The dataset of ``split`` under ``root``: the HDF5 :class:`TrajectoryDataset` when
    ``root/split`` holds house files, else a
    :class:`~pfnets.data.tfrecord.TFRecordTrajectoryDataset` of ``root/split/*.tfrecord(s)``
    or of the authors' ``root/split.tfrecord(s)``.

    ``kwargs`` go to the dataset; the options of the other reader (``generation``; the
    TFRecord-only ``steps``, ``resolution``, ``depth_scale``, ``image_size``, ``verify``)
    are dropped.

    Raises:
        DatasetError: ``root`` holds neither for ``split``.
        ConfigError: TFRecord files, and the ``tfrecord`` extra is not installed.
    """
    if split not in SPLITS:
        raise ConfigError(f"split: expected one of {SPLITS}, got {split!r}")
    root = Path(root)
    folder = root / split
    if house_files(folder):
        return TrajectoryDataset(root, split, **_without(kwargs, _TFRECORD_ONLY))
    source = _tfrecord_source(root, split)
    if source is None:
        raise DatasetError(
            f"{folder}: no house files ({HOUSE_GLOB}) and no TFRecord files ({split}/*.tfrecords "
            f"or {split}.tfrecords); generate the dataset first"
        )
    from pfnets.data.tfrecord import TFRecordTrajectoryDataset

    return TFRecordTrajectoryDataset(source, **_without(kwargs, _HDF5_ONLY))


def _tfrecord_source(root: Path, split: str) -> Path | None:
    """``root/split`` when it holds TFRecord files, else the first ``root/split.tfrecord(s)``
    file, else None."""
    folder = root / split
    if folder.is_dir() and any(is_tfrecord(p) for p in folder.iterdir()):
        return folder
    return next((f for f in split_tfrecord_files(root, split) if f.is_file()), None)


def _without(kwargs: dict[str, Any], names: tuple[str, ...]) -> dict[str, Any]:
    return {k: v for k, v in kwargs.items() if k not in names}
