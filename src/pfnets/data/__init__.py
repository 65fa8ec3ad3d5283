"""Trajectory datasets: generation, HDF5 files, the readers, initial beliefs.

The readers' names are re-exported here::

    from pfnets.data import Dataset, TrajectoryDataset, collate_trajectories, open_dataset

(:class:`~pfnets.data.tfrecord.TFRecordTrajectoryDataset` is not: it needs the
``tfrecord`` extra, and :func:`open_dataset` imports it when a directory holds
TFRecord files.)
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from pfnets.lazy import lazy_getattr

if TYPE_CHECKING:
    from pfnets.data.beliefs import TASKS, initial_particles, room_of, tracking_states
    from pfnets.data.cache import ProcessCache
    from pfnets.data.config import PRESETS, SPLITS, DatasetConfig, SplitConfig, preset
    from pfnets.data.dataset import (
        MAP_CHANNELS,
        TrajectoryDataset,
        collate_trajectories,
        split_files,
    )
    from pfnets.data.files import DatasetError
    from pfnets.data.formats import open_dataset
    from pfnets.data.generate import generate_dataset
    from pfnets.data.protocol import Dataset, spread_indices

# The names load with their module on first use (PEP 562), so that a process that uses
# only the generator (dataset generation's workers) never imports torch (~2 s each).
_MODULE_OF = {
    "TASKS": "beliefs",
    "initial_particles": "beliefs",
    "room_of": "beliefs",
    "tracking_states": "beliefs",
    "ProcessCache": "cache",
    "PRESETS": "config",
    "SPLITS": "config",
    "DatasetConfig": "config",
    "SplitConfig": "config",
    "preset": "config",
    "MAP_CHANNELS": "dataset",
    "TrajectoryDataset": "dataset",
    "collate_trajectories": "dataset",
    "split_files": "dataset",
    "DatasetError": "files",
    "open_dataset": "formats",
    "generate_dataset": "generate",
    "Dataset": "protocol",
    "spread_indices": "protocol",
}


__getattr__ = lazy_getattr(__name__, _MODULE_OF)


__all__ = [
    "TASKS",
    "initial_particles",
    "room_of",
    "tracking_states",
    "ProcessCache",
    "PRESETS",
    "SPLITS",
    "DatasetConfig",
    "SplitConfig",
    "preset",
    "MAP_CHANNELS",
    "TrajectoryDataset",
    "collate_trajectories",
    "split_files",
    "DatasetError",
    "open_dataset",
    "generate_dataset",
    "Dataset",
    "spread_indices",
]
