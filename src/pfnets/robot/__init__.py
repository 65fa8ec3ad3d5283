"""pfnets on a real robot: the online :class:`Localizer` (one robot's belief held across
``update(odometry, observation)``), localization over a recorded laser log
(:func:`localize_log`, ``pfnets localize``) and occupancy maps from a log with known
poses (:func:`build_map`, ``pfnets map build``). The file formats they read (ROS
map_server maps, CARMEN logs) are :mod:`pfnets.io`'s.
"""

from pfnets.robot.localizer import Estimate, Localizer
from pfnets.robot.log_localization import LocalizeConfig, LocalizeResult, localize_log
from pfnets.robot.log_mapping import MappingConfig, build_map

__all__ = [
    "Estimate",
    "Localizer",
    "LocalizeConfig",
    "LocalizeResult",
    "localize_log",
    "MappingConfig",
    "build_map",
]
