"""What training and evaluation may ask of a trajectory dataset: the :class:`Dataset` protocol.

Two readers implement it: :class:`~pfnets.data.dataset.TrajectoryDataset` (pfnets'
HDF5 house files) and :class:`~pfnets.data.tfrecord.TFRecordTrajectoryDataset` (the
PF-net authors' TFRecord files); :func:`~pfnets.data.formats.open_dataset` picks
one for a dataset directory. Code that takes "a dataset" types it as
:class:`Dataset` and calls nothing else.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol, runtime_checkable

if TYPE_CHECKING:
    import numpy as np
    import torch

    from pfnets.world.plan import FloorPlan

__all__ = ["Dataset", "spread_indices"]


@runtime_checkable
class Dataset(Protocol):
    """Trajectories (or segments of them) with their maps, as a map-style PyTorch dataset.

    Items (``ds[i]``) are dicts of CPU tensors, T steps each:

    ========================  ====================  =========  ================================
    key                       shape                 dtype      meaning, units
    ========================  ====================  =========  ================================
    ``map``                   (C, H, W)             float32    channels in {0, 1}; row 0 at the
                                                               lowest y, column 0 at the lowest x
    ``map_size``              (2,)                  int64      (H, W), kept through padding
    ``map_resolution``        ()                    float32    metres per pixel
    ``map_origin``            (2,)                  float32    metres: the lower-left corner of
                                                               pixel (0, 0)
    ``room_ids``              (H, W)                int64      room id of each pixel (HDF5: -1
                                                               outside rooms; TFRecord: the
                                                               file's ids)
    ``poses``                 (T, 3)                float32    x, y (m), theta (rad, [-pi, pi))
    ``odometry``              (T, 3)                float32    robot-frame motion t -> t+1
                                                               (m, m, rad)
    ``rgb``                   (T, 3, S, S)          uint8      R, G, B; row 0 at the top
    ``depth``                 (T, 1, S, S)          float32    metres
    ``lidar``, ``lidar_w``    (T, n)                float32    metres
    ``house``                 ()                    int64      the house the map belongs to
    ``trajectory``, ``start`` ()                    int64      trajectory in its file, first step
    ========================  ====================  =========  ================================

    :func:`~pfnets.data.dataset.collate_trajectories` stacks items into a batch.
    """

    #: The sensors the items carry (keys of ``ds[i]``).
    sensors: tuple[str, ...]
    #: The map channels stacked into ``map`` (``rooms`` counts 8).
    map_channels: tuple[str, ...]

    def __len__(self) -> int:
        """Number of items."""
        ...

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        """Item ``i`` (see the class docstring); IndexError outside ``range(len(self))``."""
        ...

    def houses_of_items(self) -> list[int]:
        """The ``house`` of every item, in item order (for sampling by house)."""
        ...

    def plan(self, h: int) -> FloorPlan | None:
        """The floor plan of house ``h`` (for drawing), or None when the files hold none."""
        ...

    def initial_particles(
        self,
        task: str,
        house: int,
        pose: np.ndarray,
        k: int,
        rng: np.random.Generator,
        support: str | None = None,
    ) -> np.ndarray:
        """K particles (K, 3) float64 (m, m, rad) of ``task``'s initial belief for a robot
        at ``pose`` (3,) in house ``house``, every draw from ``rng``; a room task's
        positions over ``support`` (:data:`~pfnets.data.beliefs.BELIEF_SUPPORTS`; None:
        the dataset's own). ConfigError for a task or support the files cannot give."""
        ...

    def close(self) -> None:
        """Release open files (the dataset stays usable: files reopen on the next read)."""
        ...


def spread_indices(total: int, n: int | None) -> list[int]:
    """``n`` of ``range(total)`` evenly spread, first and last included (all when ``n`` is None).

    The splits store a house's trajectories one after another, so the first ``n``
    would come from the first few houses only.
    """
    if n is None or n >= total:
        return list(range(total))
    if n == 1:
        return [0]
    return [round(j * (total - 1) / (n - 1)) for j in range(n)]
