"""Dataset configs and the presets ``tiny``, ``small`` and ``paper``.

A dataset has three splits of disjoint houses (each house is generated from
its own seed, derived from the dataset seed, the split and the house index).
A split's trajectories are spread over its houses as evenly as possible.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from pfnets.errors import ConfigError, check_count
from pfnets.world.details import DetailConfig
from pfnets.world.fitout import FitOutConfig
from pfnets.world.floorplan import FloorPlanConfig
from pfnets.world.furniture import FurnitureConfig
from pfnets.world.house_maps import ROBOT_RADIUS, MapConfig
from pfnets.world.motion import MotionConfig
from pfnets.world.sensors import SENSOR_NAMES, SensorConfig

__all__ = ["SplitConfig", "DatasetConfig", "PRESETS", "SPLITS", "preset"]

#: Split names, in the order their seeds are derived.
SPLITS: tuple[str, ...] = ("train", "valid", "test")


@dataclass(frozen=True)
class SplitConfig:
    """``trajectories`` trajectories of ``steps`` steps spread over ``houses`` houses."""

    houses: int = 1
    trajectories: int = 1
    steps: int = 24

    def __post_init__(self) -> None:
        for name in ("houses", "trajectories", "steps"):
            check_count(name, getattr(self, name), minimum=0)
        if self.houses and self.trajectories < self.houses:
            raise ConfigError(
                f"trajectories ({self.trajectories}) must be >= houses ({self.houses})"
            )
        check_count("steps", self.steps)

    def trajectories_in(self, house: int) -> int:
        """How many trajectories house ``house`` (0-based) holds."""
        if not 0 <= house < self.houses:
            raise IndexError(f"house {house} out of range for {self.houses} houses")
        base, extra = divmod(self.trajectories, self.houses)
        return base + (1 if house < extra else 0)


@dataclass(frozen=True)
class DatasetConfig:
    """Everything that determines a dataset's bytes, with the seed."""

    train: SplitConfig = SplitConfig(4, 8, 24)
    valid: SplitConfig = SplitConfig(1, 4, 24)
    test: SplitConfig = SplitConfig(2, 4, 100)
    sensors: tuple[str, ...] = SENSOR_NAMES
    robot_radius: float = ROBOT_RADIUS
    #: Resolution of the collision grid used to keep trajectories free, metres.
    collision_resolution: float = 0.02
    map: MapConfig = field(default_factory=MapConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    motion: MotionConfig = field(default_factory=MotionConfig)
    floorplan: FloorPlanConfig = field(default_factory=FloorPlanConfig)
    furniture: FurnitureConfig = field(default_factory=FurnitureConfig)
    fit_out: FitOutConfig = field(default_factory=FitOutConfig)
    details: DetailConfig = field(default_factory=DetailConfig)

    def __post_init__(self) -> None:
        unknown = [s for s in self.sensors if s not in SENSOR_NAMES]
        if unknown or not self.sensors:
            raise ConfigError(
                f"sensors: expected a non-empty subset of {list(SENSOR_NAMES)}, "
                f"got {list(self.sensors)}"
            )
        if self.robot_radius <= 0:
            raise ConfigError(f"robot_radius must be > 0, got {self.robot_radius}")

    def split(self, name: str) -> SplitConfig:
        """The config of split ``name`` (one of :data:`SPLITS`)."""
        if name not in SPLITS:
            raise ConfigError(f"unknown split {name!r}; expected one of {SPLITS}")
        return getattr(self, name)


PRESETS: dict[str, DatasetConfig] = {
    # For tests and smoke runs: a few houses, a couple of thousand steps.
    "tiny": DatasetConfig(
        train=SplitConfig(4, 8, 24), valid=SplitConfig(1, 4, 24), test=SplitConfig(2, 4, 100)
    ),
    # The CPU default for training here.
    "small": DatasetConfig(
        train=SplitConfig(200, 4000, 24),
        valid=SplitConfig(20, 400, 100),
        test=SplitConfig(47, 820, 100),
    ),
    # The paper's sizes: 45,000 training trajectories from 200 houses, 820 test
    # trajectories in 47 unseen houses.
    "paper": DatasetConfig(
        train=SplitConfig(200, 45000, 24),
        valid=SplitConfig(20, 2000, 24),
        test=SplitConfig(47, 820, 100),
    ),
}


def preset(name: str) -> DatasetConfig:
    """The preset called ``name``; an unknown name raises ConfigError listing the valid ones."""
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; expected one of {sorted(PRESETS)}")
    return replace(PRESETS[name])
