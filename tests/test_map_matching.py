"""Scan-to-map matching (pfnets.robot.map_matching): the search finds a scan's pose from
2 m and 60 degrees off, the global search ranks the true pose among its best, the
matched proposal moves its share of the particles there, and on the Örebro log (no
wheel odometry; laser odometry turns the wrong way round at scans 24 and 41) it keeps
the filter on the robot where the laser odometry alone loses it."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from pfnets.errors import ConfigError
from pfnets.geometry import wrap_angle
from pfnets.io import read_carmen, read_ros_map
from pfnets.io.rosmap import OccupancyMap
from pfnets.localization import open_model
from pfnets.robot.localizer import Localizer
from pfnets.robot.log_localization import LocalizeConfig, localize_log
from pfnets.robot.log_proposal import SEARCH_POSES, initialize_global
from pfnets.robot.map_matching import MapMatcher, MatchedProposal, endpoints

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "radish"
WALLS = [((0, 0), (8, 0)), ((8, 0), (8, 3)), ((8, 3), (3, 3)), ((3, 3), (3, 6)),
         ((3, 6), (0, 6)), ((0, 6), (0, 0)), ((5, 1), (6, 1)), ((1, 4), (1, 5))]  # fmt: skip
TRUE = (2.0, 1.5, 0.3)


def _room() -> tuple[OccupancyMap, np.ndarray]:
    """An L-shaped room with two short walls inside (0.05 m pixels, 1 m of free margin
    around, inside free) and points on every wall (the world frame)."""
    pts = np.concatenate([np.linspace(a, b, int(60 * math.dist(a, b))) for a, b in WALLS])
    res, origin = 0.05, (-1.0, -1.0)
    occ = np.full((160, 200), -1, np.int8)
    occ[20:140, 20:180] = 0
    u = np.floor((pts[:, 0] - origin[0]) / res).astype(int)
    v = np.floor((pts[:, 1] - origin[1]) / res).astype(int)
    occ[v, u] = 100
    return OccupancyMap(occ, res, origin), pts


def _seen_from(points: np.ndarray, pose: tuple[float, float, float]) -> np.ndarray:
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    return ((points - (x, y)) @ np.array([[c, -s], [s, c]])).astype(np.float32)


def test_the_search_finds_the_pose_from_two_metres_and_sixty_degrees_off():
    grid, world = _room()
    scan = _seen_from(world, TRUE)[::7]
    matcher = MapMatcher(grid)
    centre = np.array([TRUE[0] + 1.4, TRUE[1] - 1.2, TRUE[2] + math.radians(60)])
    pose, score = matcher.search(scan, centre[None], half_xy=2.0, half_theta=math.radians(90))
    assert pose[:2] == pytest.approx(TRUE[:2], abs=0.05)
    assert abs(wrap_angle(pose[2] - TRUE[2])) < math.radians(1.0)
    # The found pose scores its scan near the best possible (0: every endpoint on a
    # wall), the centre far below.
    assert score > -0.2 > matcher.scores(scan, centre[None, :2], centre[2:])[0, 0]


def test_the_global_search_ranks_the_true_pose_among_its_best():
    grid, world = _room()
    scan = _seen_from(world, TRUE)[::7]
    poses, bounds = MapMatcher(grid).global_poses(scan, 20)
    assert poses.shape == (20, 3) and np.all(np.diff(bounds) <= 0)
    near = (np.hypot(*(poses[:, :2] - TRUE[:2]).T) < 0.2) & (
        np.abs(wrap_angle(poses[:, 2] - TRUE[2])) < math.radians(3)
    )
    assert near[:5].any()


def test_the_matched_proposal_moves_its_share_to_the_match():
    grid, world = _room()
    scan = _seen_from(world, TRUE)[::7]
    proposal = MatchedProposal(MapMatcher(grid), None, 30.0, share=0.2)
    proposal.points = scan
    rng = np.random.default_rng(0)
    # A gathered belief 1 m off: a fifth of it lands within 0.2 m of the true pose.
    before = (np.array(TRUE) + (1.0, 0.0, 0.0) + rng.normal(0, 0.1, (500, 3))).astype(np.float32)
    log_w = np.full(500, -math.log(500))
    out = proposal(before, before, log_w, None, rng)
    near = np.hypot(*(out[:, :2] - TRUE[:2]).T) < 0.2
    assert near.sum() == pytest.approx(100, abs=5)
    assert np.array_equal(out[~near], before[~near])
    # A spread-out belief is left alone, and says so.
    spread = before.copy()
    spread[:, :2] += rng.normal(0, 3.0, (500, 2)).astype(np.float32)
    assert np.array_equal(proposal(spread, spread, log_w, None, rng), spread)
    assert proposal.last is None
    with pytest.raises(ConfigError, match="share"):
        MatchedProposal(MapMatcher(grid), None, 30.0, share=1.0)


def test_the_localizer_calls_the_proposal_between_motion_and_scan():
    grid, _ = _room()
    seen = []

    def proposal(before, moved, log_w, observation, rng):
        seen.append((before.copy(), moved.copy(), observation))
        return moved + np.float32(1.0)

    loc = Localizer(open_model("likelihood-field", beams=8), grid, particles=50, proposal=proposal)
    loc.initialize(TRUE, (0.01, 0.01, 0.01))
    start = loc.states.copy()
    loc.update((0.5, 0.0, 0.0), np.full(8, 2.0, np.float32))
    ((before, moved, obs),) = seen
    assert np.array_equal(before, start) and obs.shape == (8,)
    assert np.mean(moved[:, 0] - before[:, 0]) == pytest.approx(0.5 * math.cos(TRUE[2]), abs=0.05)
    assert np.allclose(loc.states, moved + 1.0)  # weighed where the proposal put them


@pytest.fixture(scope="module")
def orebro_head():
    log = read_carmen(EXAMPLES / "orebro-corrected.log.gz")
    return log.head(60), read_ros_map(EXAMPLES / "orebro.yaml")


def test_on_orebro_the_matched_proposal_keeps_the_robot(orebro_head):
    log, grid = orebro_head
    base = LocalizeConfig(odometry="scans", relocalize=None)
    lost = localize_log(log, grid, base, progress=False)
    kept = localize_log(log, grid, replace(base, scan_match=0.1), progress=False)
    err = [np.hypot(*(r.estimates[:, :2] - r.truth[:, :2]).T) for r in (lost, kept)]
    assert err[0].max() > 2.0  # the laser odometry's wrong turn at scan 24
    assert err[1].max() < 0.3 and kept.metrics["mean_error_m"] < 0.1


def test_on_orebro_a_global_start_converges_on_the_first_scan(orebro_head):
    """From the poses where the first scan fits the map best (``global_start`` search,
    the default; K = 20,000 here) the belief is on the robot from the first scans, and
    every particle of the start lies at one of the search's best poses."""
    log, grid = orebro_head
    base = LocalizeConfig(init="global", odometry="scans", scan_match=0.1, particles=20000)
    found = localize_log(log, grid, base, progress=False).metrics
    assert found["converged_at_scan"] is not None and found["converged_at_scan"] <= 3
    assert found["mean_error_m"] < 0.1
    loc = Localizer(open_model("likelihood-field"), grid, particles=4000)
    initialize_global(loc, base, log, grid)
    assert loc.particles == 4000 and loc.states is not None
    s = log.scans[0]
    best, _ = MapMatcher(grid).global_poses(endpoints(s.ranges, s.angles, 30.0), SEARCH_POSES)
    gap = np.abs(loc.states[:, None, :2] - best[None, :, :2]).max(2).min(1)
    assert gap.max() <= 0.125 + 1e-4  # within each candidate's 0.25 m cell
