"""Shared fixtures: a hand-made room with furniture, and a tiny generated dataset."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from pfnets.world.plan import Box3, FloorPlan, Furniture, Rect, Room, Surface, Wall

WALL_T = 0.15


def box_room(width: float = 6.0, depth: float = 4.0, furniture: bool = True) -> FloorPlan:
    """One closed room [0, width] x [0, depth] with 15 cm walls, a table and a sofa."""
    t = WALL_T
    paint = Surface((0.8, 0.75, 0.6), "stripes", 1, 0.5)
    walls = (
        Wall(Rect(-t, -t, width + t, 0), 2.5, paint, True),
        Wall(Rect(-t, depth, width + t, depth + t), 2.5, paint, True),
        Wall(Rect(-t, 0, 0, depth), 2.5, Surface((0.6, 0.7, 0.8), "noise", 2), True),
        Wall(Rect(width, 0, width + t, depth), 2.5, Surface((0.7, 0.5, 0.5), "tiles", 3), True),
    )
    room = Room(0, "living_room", Rect(0, 0, width, depth), Surface((0.5, 0.35, 0.2), "planks", 4))
    items = (
        Furniture(
            "table",
            0,
            (
                Box3(3.0, 1.5, 0.7, 4.0, 2.5, 0.75, (0.3, 0.2, 0.1)),
                Box3(3.0, 1.5, 0.0, 3.05, 1.55, 0.7, (0.3, 0.2, 0.1)),
            ),
        ),
        Furniture("cabinet", 0, (Box3(1.0, 3.2, 0.0, 2.5, 4.0, 1.6, (0.2, 0.3, 0.6)),)),
    )
    return FloorPlan(
        (Rect(-t, -t, width + t, depth + t),), (room,), walls, (), items if furniture else ()
    )


@pytest.fixture(scope="session")
def room_plan() -> FloorPlan:
    return box_room()


def tiny_config():
    from pfnets.data.config import SplitConfig, preset

    return replace(
        preset("tiny"),
        train=SplitConfig(2, 4, 6),
        valid=SplitConfig(1, 2, 5),
        test=SplitConfig(1, 2, 8),
    )


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory) -> Path:
    """A very small dataset with every sensor, generated once per test session."""
    from pfnets.data.generate import generate_dataset

    root = tmp_path_factory.mktemp("tiny-dataset")
    generate_dataset(root, tiny_config(), seed=7, workers=1, progress=False)
    return root


@pytest.fixture(scope="session")
def make_room():
    """The :func:`box_room` factory, for tests that need another size."""
    return box_room


@pytest.fixture(scope="session")
def train_data(tmp_path_factory) -> Path:
    """Two houses, 8 depth trajectories of 8 steps each (train = valid = test houses);
    shared by the training tests of the paper's and the fast recipe."""
    from pfnets.data.config import SplitConfig, preset
    from pfnets.data.generate import generate_dataset

    root = tmp_path_factory.mktemp("train-data")
    config = replace(
        preset("tiny"),
        sensors=("depth",),
        train=SplitConfig(2, 8, 8),
        valid=SplitConfig(1, 4, 8),
        test=SplitConfig(1, 2, 8),
    )
    generate_dataset(root, config, seed=21, progress=False)
    return root
