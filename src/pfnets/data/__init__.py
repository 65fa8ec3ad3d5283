"""Trajectory datasets: generation, HDF5 files, the readers, initial beliefs.

The readers' names are re-exported here::

    from pfnets.data import Dataset, TrajectoryDataset, collate_trajectories, open_dataset

(:class:`~pfnets.data.tfrecord.TFRecordTrajectoryDataset` is not: it needs the
``tfrecord`` extra, and :func:`open_dataset` imports it when a directory holds
TFRecord files.)
"""

from pfnets.data.beliefs import TASKS, initial_particles, room_of, tracking_states
from pfnets.data.cache import ProcessCache
from pfnets.data.config import PRESETS, SPLITS, DatasetConfig, SplitConfig, preset
from pfnets.data.dataset import MAP_CHANNELS, TrajectoryDataset, collate_trajectories, split_files
from pfnets.data.files import DatasetError
from pfnets.data.formats import open_dataset
from pfnets.data.generate import generate_dataset
from pfnets.data.protocol import Dataset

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
]
