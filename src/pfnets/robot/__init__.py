"""pfnets on a real robot: the online :class:`Localizer` (one robot's belief held across
``update(odometry, observation)``), localization over a recorded laser log
(:func:`localize_log`, ``pfnets localize``) and occupancy maps from a log with known
poses (:func:`build_map`, ``pfnets map build``). The file formats they read (ROS
map_server maps, CARMEN logs) are :mod:`pfnets.io`'s.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from pfnets.lazy import lazy_getattr

if TYPE_CHECKING:
    from pfnets.robot.localizer import Estimate, Localizer
    from pfnets.robot.log_localization import LocalizeConfig, LocalizeResult, localize_log
    from pfnets.robot.log_mapping import MappingConfig, build_map

# The names load with their module on first use (PEP 562): mapping a log and reading
# MappingConfig's defaults (``pfnets map build --help``) need no torch.
_MODULE_OF = {
    "Estimate": "localizer",
    "Localizer": "localizer",
    "LocalizeConfig": "log_localization",
    "LocalizeResult": "log_localization",
    "localize_log": "log_localization",
    "MappingConfig": "log_mapping",
    "build_map": "log_mapping",
}


__getattr__ = lazy_getattr(__name__, _MODULE_OF)


__all__ = [
    "Estimate",
    "Localizer",
    "LocalizeConfig",
    "LocalizeResult",
    "localize_log",
    "MappingConfig",
    "build_map",
]
