"""The scan-to-map matching of a log run (:mod:`~pfnets.robot.map_matching`), set up from
its :class:`~pfnets.robot.log_run.LocalizeConfig`: the matched proposal
(``scan_match``, a share of the particles) and the searched global start
(``global_start`` ``search``)."""

from __future__ import annotations

import math

import numpy as np

from pfnets.geometry import wrap_angle
from pfnets.io.carmen import CarmenLog
from pfnets.io.rosmap import OccupancyMap
from pfnets.robot.localizer import Localizer
from pfnets.robot.log_run import LocalizeConfig
from pfnets.robot.map_matching import MapMatcher, MatchedProposal, endpoints

__all__ = ["initialize_global", "matched_proposal", "set_scan", "SEARCH_POSES"]

#: A searched global start's candidate poses (the best of the map for the first scan);
#: each holds K / SEARCH_POSES particles.
SEARCH_POSES = 2000


def _no_return(log: CarmenLog, config: LocalizeConfig) -> float:
    return min(log.no_return(), config.max_range)


def matched_proposal(
    config: LocalizeConfig, log: CarmenLog, grid: OccupancyMap
) -> MatchedProposal | None:
    """The matched proposal of ``config.scan_match`` (None when 0) for ``log``'s scans."""
    if not config.scan_match:
        return None
    return MatchedProposal(MapMatcher(grid), None, _no_return(log, config), config.scan_match)


def set_scan(loc: Localizer, log: CarmenLog, t: int) -> None:
    """Give ``loc``'s matched proposal (if any) scan ``t``'s endpoints, before its update."""
    if isinstance(loc.proposal, MatchedProposal):
        s, proposal = log.scans[t], loc.proposal
        # The proposal's own max_range: the log's "no return" is a maximum over every
        # scan, too costly to take per scan.
        ranges = np.asarray(s.ranges, np.float64)
        proposal.points = endpoints(ranges, np.asarray(s.angles), proposal.max_range)


def initialize_global(
    loc: Localizer, config: LocalizeConfig, log: CarmenLog, grid: OccupancyMap, scan: int = 0
) -> None:
    """A global belief on ``loc``: uniform over the free space, or (``global_start``
    ``search``) K particles around the :data:`SEARCH_POSES` poses where scan ``scan``
    fits ``grid`` best (each candidate's share spread uniformly over its coarse cell and
    heading step), K kept."""
    if config.global_start == "uniform":
        loc.initialize_global()
        return
    matcher, step = MapMatcher(grid), math.radians(5.0)
    s = log.scans[scan]
    points = endpoints(
        np.asarray(s.ranges, np.float64), np.asarray(s.angles), _no_return(log, config)
    )
    poses, _ = matcher.global_poses(points, SEARCH_POSES, step)
    k = loc.particles
    picked = poses[np.arange(k) % len(poses)]
    half = np.array([matcher.coarse / 2, matcher.coarse / 2, step / 2])
    jitter = loc.rng.uniform(-1.0, 1.0, (k, 3)) * half
    states = picked + jitter
    states[:, 2] = wrap_angle(states[:, 2])
    loc.initialize_poses(states)
