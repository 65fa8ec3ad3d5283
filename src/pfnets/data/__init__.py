"""Trajectory datasets: generation, HDF5 files, the PyTorch reader, initial beliefs.

The reader's names are re-exported here::

    from pfnets.data import TrajectoryDataset, collate_trajectories
"""

from pfnets.data.beliefs import TASKS, initial_particles, room_of, tracking_states
from pfnets.data.config import PRESETS, SPLITS, DatasetConfig, SplitConfig, preset
from pfnets.data.dataset import MAP_CHANNELS, TrajectoryDataset, collate_trajectories, split_files
from pfnets.data.files import DatasetError
from pfnets.data.generate import generate_dataset

__all__ = [
    "TASKS",
    "initial_particles",
    "room_of",
    "tracking_states",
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
    "generate_dataset",
]
