"""ROS maps, CARMEN logs, mapping with known poses, the online Localizer and
``pfnets localize`` / ``pfnets map build`` (on synthetic logs and the shipped Radish logs)."""

from __future__ import annotations

import gzip
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from pfnets.cli import main
from pfnets.errors import ConfigError, LogFileError, MapFileError
from pfnets.geometry import compose, relative
from pfnets.io import OccupancyMap, read_carmen, read_ros_map, write_ros_map
from pfnets.localization import AMCLOdometryMotion, MapBatch, open_model
from pfnets.localization.classical import kernels
from pfnets.robot.localizer import Localizer
from pfnets.robot.log_localization import LocalizeConfig, localize_log, write_outputs
from pfnets.robot.log_mapping import MappingConfig, build_map

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "radish"


# ----------------------------------------------------------------- a synthetic world
def _room() -> OccupancyMap:
    """A 6 m x 4 m room (5 cm pixels) with an inner wall stub, origin (-1, -2)."""
    occ = np.zeros((80, 120), np.int8)
    occ[[0, -1], :] = 100
    occ[:, [0, -1]] = 100
    occ[40:80, 60] = 100  # a wall from the top down to the middle
    occ[55:65, 85:95] = 100  # a pillar (x 3.25..3.75 m, y 0.75..1.25 m), off the path
    return OccupancyMap(occ, 0.05, (-1.0, -2.0))


def _cast(grid: OccupancyMap, pose: np.ndarray, angles: np.ndarray, max_range: float) -> np.ndarray:
    """Exact-enough ranges by marching 1 cm steps (test reference, not the library's caster)."""
    out = np.full(len(angles), max_range)
    steps = np.arange(0.0, max_range, 0.01)
    for j, a in enumerate(angles):
        x = pose[0] + steps * math.cos(pose[2] + a)
        y = pose[1] + steps * math.sin(pose[2] + a)
        u = np.floor((x - grid.origin[0]) / grid.resolution).astype(int)
        v = np.floor((y - grid.origin[1]) / grid.resolution).astype(int)
        inside = (u >= 0) & (v >= 0) & (u < grid.shape[1]) & (v < grid.shape[0])
        hit = np.zeros(len(steps), bool)
        hit[inside] = grid.walls[v[inside], u[inside]]
        if hit.any():
            out[j] = steps[np.argmax(hit)]
    return out


def _path(n: int) -> np.ndarray:
    """(n, 3) a loop through the room's lower half and back."""
    t = np.linspace(0, 2 * math.pi, n, endpoint=False)
    x = 1.2 + 1.2 * np.cos(t)
    y = -1.0 + 0.5 * np.sin(t)
    theta = np.arctan2(0.5 * np.cos(t), -1.2 * np.sin(t))
    return np.stack([x, y, theta], 1)


def _write_log(
    path: Path,
    grid: OccupancyMap,
    n: int = 60,
    corrected: bool = True,
    beams: int = 61,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """A CARMEN log of the robot driving ``_path`` in ``grid``: three ODOM lines per scan
    (raw odometry with drift), FLASER lines at the true poses. ``corrected``: as a
    SLAM-corrected log, the ODOM line after each scan re-anchors to its pose.
    Returns (true poses (n, 3), raw odometry at the scans (n, 3))."""
    rng = np.random.default_rng(seed)
    truth = _path(n)
    angles = np.linspace(-math.pi / 2, math.pi / 2, beams)
    raw = np.zeros((n, 3))
    raw[0] = truth[0]
    lines = ["# a synthetic log", "PARAM robot_use_laser on nohost 0"]
    # Logs start with odometry: a raw log's at the start, a corrected log's zeros (as
    # the Radish logs: the first re-anchoring after scan 0 then is a jump too).
    first = raw[0] if not corrected else np.zeros(3)
    lines.append(f"ODOM {first[0]:.6f} {first[1]:.6f} {first[2]:.6f} 0 0 0 0 h 0")
    anchor = truth[0].copy()
    for t in range(n):
        if t:
            step = relative(truth[t - 1], truth[t])
            drifted = step * np.array([1.03, 1.0, 1.0]) + np.array([0.0, 0.0, 0.01])
            drifted += rng.normal(0, [0.005, 0.005, 0.003])
            raw[t] = compose(raw[t - 1], drifted)
            # Three ODOM lines along the step (the last one at the scan's time).
            base = anchor if corrected else raw[t - 1]
            for f in (1 / 3, 2 / 3, 1.0):
                o = compose(base, drifted * f)
                lines.append(f"ODOM {o[0]:.6f} {o[1]:.6f} {o[2]:.6f} 0 0 0 {t + f:.3f} h {t:.3f}")
        ranges = _cast(grid, truth[t], angles, 8.0)
        pose_fields = truth[t] if corrected else raw[t]
        p = " ".join(f"{v:.6f}" for v in pose_fields)
        lines.append(
            f"FLASER {beams} {' '.join(f'{r:.3f}' for r in ranges)} {p} {p} {t + 1:.3f} h {t:.3f}"
        )
        if corrected:
            anchor = truth[t]
            lines.append(f"ODOM {p} 0 0 0 0 h 0")
    path.write_text("\n".join(lines) + "\n")
    return truth, raw


# ------------------------------------------------------------------------ ROS maps
def test_ros_map_round_trip_keeps_origin_rows_and_values(tmp_path):
    grid = _room()
    occ = grid.occupancy.copy()
    occ[5, 5] = -1  # an unknown pixel
    grid = OccupancyMap(occ, 0.05, (-1.0, -2.0))
    for fmt in ("pgm", "png"):
        image = write_ros_map(grid, tmp_path / f"room-{fmt}.yaml", image_format=fmt)
        back = read_ros_map(tmp_path / f"room-{fmt}.yaml")
        assert image.suffix == f".{fmt}"
        assert back.origin == (-1.0, -2.0) and back.resolution == 0.05
        np.testing.assert_array_equal(back.occupancy, occ)
    # Row order: the image's first row is the map's top (largest y): the wall stub
    # that rises from the top edge of the map is in the image's upper half.
    from PIL import Image

    pixels = np.asarray(Image.open(tmp_path / "room-png.png"))
    assert pixels[5, 60] == 0 and pixels[-6, 60] == 254  # occupied black, free 254
    assert pixels[-6, 5] == 205  # unknown, map_saver's grey


def test_a_rotated_map_reads_into_the_world_aligned_grid(tmp_path):
    """map_server's origin yaw (counter-clockwise): a 40 x 20 pixel map (0.1 m) with a
    wall along its local x axis at local y = 1.05 m and one pixel at local (3.05, 0.55),
    turned by 90 degrees at origin (5, 0) and by 30 degrees at (1, 2): each wall pixel
    reads where the turn puts it (within a pixel), and yaw 0 reads as before."""
    occ = np.zeros((20, 40), np.int8)
    occ[10, :] = 100
    occ[5, 30] = 100
    write_ros_map(OccupancyMap(occ, 0.1), tmp_path / "m.yaml")
    for yaw, origin in ((math.pi / 2, (5.0, 0.0)), (math.radians(30), (1.0, 2.0))):
        text = (
            (tmp_path / "m.yaml")
            .read_text()
            .replace("origin: [0.0, 0.0, 0.0]", f"origin: [{origin[0]}, {origin[1]}, {yaw}]")
        )
        (tmp_path / "turned.yaml").write_text(text)
        got = read_ros_map(tmp_path / "turned.yaml")
        c, s = math.cos(yaw), math.sin(yaw)
        v, u = np.nonzero(got.walls)
        world = np.stack([got.origin[0] + (u + 0.5) * 0.1, got.origin[1] + (v + 0.5) * 0.1], 1)
        local = (world - origin) @ np.array([[c, -s], [s, c]])  # back into the map's frame
        on_wall = np.abs(local[:, 1] - 1.05) < 0.1
        assert on_wall.sum() >= 38 and (local[on_wall, 0] > -0.1).all()
        assert (local[on_wall, 0] < 4.1).all()
        dot = np.hypot(local[:, 0] - 3.05, local[:, 1] - 0.55) < 0.1
        assert dot.sum() >= 1 and (on_wall | dot).all()
        corners = np.array([[0, 0], [4, 0], [0, 2], [4, 2]]) @ np.array([[c, s], [-s, c]])
        assert got.origin == pytest.approx(tuple((corners + origin).min(0)))
        # A quarter turn fills its box; 30 degrees leaves corners outside: unknown.
        assert (got.occupancy == -1).any() == (yaw < 1)
    assert read_ros_map(tmp_path / "m.yaml").occupancy.shape == (20, 40)


def test_ros_map_reads_negate_and_the_three_modes(tmp_path):
    from PIL import Image

    values = np.array([[0, 100, 200, 255]], np.uint8)  # top row = the map's row 0 here
    Image.fromarray(values, mode="L").save(tmp_path / "m.pgm")
    base = "image: m.pgm\nresolution: 0.1\norigin: [1.0, 2.0, 0.0]\noccupied_thresh: 0.65\n"
    base += "free_thresh: 0.196\n"
    cases = {
        "negate: 0\nmode: trinary\n": [100, -1, -1, 0],  # p = 1, .61, .22, 0
        "negate: 1\nmode: trinary\n": [0, -1, 100, 100],  # p = 0, .39, .78, 1
        "negate: 0\n": [100, -1, -1, 0],  # trinary by default
        "negate: 0\nmode: scale\n": [100, 90, 4, 0],  # 99 (p - free) / (occ - free)
        "negate: 0\nmode: raw\n": [0, 100, -1, -1],  # v itself, > 100 unknown
    }
    for extra, want in cases.items():
        (tmp_path / "m.yaml").write_text(base + extra)
        got = read_ros_map(tmp_path / "m.yaml")
        assert got.occupancy[0].tolist() == want, extra
        assert got.origin == (1.0, 2.0)


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("image: m.pgm\n\tresolution: 0.1\n", "m.yaml:2: malformed YAML"),
        ("image: m.pgm\nresolution: 0.1\n", "missing field(s) ['origin', 'negate'"),
        (
            "image: m.pgm\nresolution: -1\norigin: [0,0,0]\nnegate: 0\noccupied_thresh: 0.65\n"
            "free_thresh: 0.2\n",
            "field 'resolution'",
        ),
        (
            "image: m.pgm\nresolution: 0.1\norigin: [0,0]\nnegate: 0\noccupied_thresh: 0.65\n"
            "free_thresh: 0.2\n",
            "field 'origin': expected [x, y, yaw]",
        ),
        (
            "image: m.pgm\nresolution: 0.1\norigin: [0,.nan,0.5]\nnegate: 0\n"
            "occupied_thresh: 0.65\nfree_thresh: 0.2\n",
            "field 'origin': expected a finite number, got nan",
        ),
        (
            "image: m.pgm\nresolution: 0.1\norigin: [0,0,0]\nnegate: 2\noccupied_thresh: 0.65\n"
            "free_thresh: 0.2\n",
            "field 'negate'",
        ),
        (
            "image: m.pgm\nresolution: 0.1\norigin: [0,0,0]\nnegate: 0\noccupied_thresh: 0.1\n"
            "free_thresh: 0.2\n",
            "free < occupied",
        ),
        (
            "image: m.pgm\nresolution: 0.1\norigin: [0,0,0]\nnegate: 0\noccupied_thresh: 0.65\n"
            "free_thresh: 0.2\nmode: fancy\n",
            "field 'mode'",
        ),
        (
            "image: none.pgm\nresolution: 0.1\norigin: [0,0,0]\nnegate: 0\noccupied_thresh: 0.65\n"
            "free_thresh: 0.2\n",
            "field 'image': no such file",
        ),
        (
            "image: bad.pgm\nresolution: 0.1\norigin: [0,0,0]\nnegate: 0\noccupied_thresh: 0.65\n"
            "free_thresh: 0.2\n",
            "bad.pgm: not a readable PGM/PNG image",
        ),
        (
            "image: m.pgm\nresolution: 0.1\norigin: [0,0,0]\nnegate: 0\noccupied_thresh: 0.65\n"
            "free_thresh: 0.2\nsize: [5, 1]\n",
            "field 'size' says [5, 1]",
        ),
        ("- just\n- a list\n", "expected a YAML mapping"),
    ],
)
def test_bad_ros_maps_fail_in_one_line_naming_file_and_field(tmp_path, text, fragment):
    from PIL import Image

    Image.fromarray(np.zeros((1, 4), np.uint8), mode="L").save(tmp_path / "m.pgm")
    (tmp_path / "bad.pgm").write_bytes(b"P5\n4 1\n255\n\x00")  # truncated pixel data
    (tmp_path / "m.yaml").write_text(text)
    with pytest.raises(MapFileError) as e:
        read_ros_map(tmp_path / "m.yaml")
    message = str(e.value)
    assert fragment in message and "\n" not in message
    assert "m.yaml" in message or "bad.pgm" in message


# --------------------------------------------------------------------- CARMEN logs
def test_carmen_reader_parses_fields_and_chains_raw_odometry(tmp_path):
    grid = _room()
    truth, raw = _write_log(tmp_path / "run.log", grid, n=20, corrected=True)
    plain = read_carmen(tmp_path / "run.log")
    # The same file gzipped reads the same.
    (tmp_path / "run.log.gz").write_bytes(gzip.compress((tmp_path / "run.log").read_bytes()))
    log = read_carmen(tmp_path / "run.log.gz")
    assert len(log.scans) == len(plain.scans) == 20 and len(log.odometry) == 1 + 19 * 3 + 20
    s = log.scans[3]
    assert s.ranges.shape == (61,) and s.angles[0] == pytest.approx(-math.pi / 2)
    assert s.angles[-1] == pytest.approx(math.pi / 2) and s.line > 0
    np.testing.assert_allclose(s.pose, truth[3], atol=1e-5)
    np.testing.assert_allclose(log.poses(), truth, atol=1e-5)
    # Corrected: the re-anchoring ODOM lines are found and are not motion, so the
    # chained odometry is the raw dead reckoning (which drifts), not the truth.
    assert log.corrected and log.anchors.sum() == 20
    np.testing.assert_allclose(log.odometry_at_scans(), raw, atol=1e-4)
    np.testing.assert_allclose(log.motions()[1:], relative(raw[:-1], raw[1:]), atol=1e-4)
    assert np.hypot(*(raw[-1, :2] - truth[-1, :2])) > 0.05  # it did drift


def test_carmen_raw_log_pairs_each_scan_with_the_odometry_before_it(tmp_path):
    grid = _room()
    truth, raw = _write_log(tmp_path / "raw.log", grid, n=12, corrected=False)
    log = read_carmen(tmp_path / "raw.log")
    assert not log.corrected and log.anchors.sum() == 0
    np.testing.assert_allclose(log.odometry_at_scans(), raw, atol=1e-4)


def test_carmen_robotlaser1_lines(tmp_path):
    n = 5
    ranges = " ".join(["2.5"] * n)
    line = (
        f"ROBOTLASER1 0 -0.5 1.0 0.25 20.0 0.01 0 {n} {ranges} 2 7 8 "
        "1.0 2.0 0.1 1.1 2.1 0.2 0.3 0.0 0.5 0.5 0.0 12.5 host 12.5"
    )
    (tmp_path / "r.log").write_text("ODOM 0 0 0 0 0 0 1 h 1\n" + line + "\n")
    log = read_carmen(tmp_path / "r.log")
    s = log.scans[0]
    np.testing.assert_allclose(s.angles, [-0.5, -0.25, 0.0, 0.25, 0.5])
    np.testing.assert_allclose(s.pose, [1.0, 2.0, 0.1])
    np.testing.assert_allclose(s.odometry, [1.1, 2.1, 0.2])
    assert s.timestamp == 12.5 and s.max_range == 20.0 and log.max_reading() == 20.0


def test_bad_log_lines_name_file_and_line_or_are_skipped_and_counted(tmp_path):
    grid = _room()
    _write_log(tmp_path / "run.log", grid, n=10)
    lines = (tmp_path / "run.log").read_text().splitlines()
    lines.insert(7, "ODOM 1 2 3 0 0 0 5 h")  # 9 fields
    lines.insert(12, "FLASER 3 1.0 2.0 x 0 0 0 0 0 0 1 h 1")  # not a number
    (tmp_path / "bad.log").write_text("\n".join(lines) + "\n")
    with pytest.raises(LogFileError, match=r"bad\.log:8: bad ODOM line: ODOM needs 10 fields"):
        read_carmen(tmp_path / "bad.log")
    log = read_carmen(tmp_path / "bad.log", skip_bad_lines=True)
    assert log.skipped_lines == 2 and len(log.scans) == 10
    with pytest.raises(LogFileError, match="no such log file"):
        read_carmen(tmp_path / "none.log")
    (tmp_path / "cut.log.gz").write_bytes(gzip.compress(b"ODOM 0 0 0 0 0 0 1 h 1\n" * 500)[:-30])
    with pytest.raises(LogFileError, match="cut.log.gz: cannot read"):
        read_carmen(tmp_path / "cut.log.gz")


# ------------------------------------------------------------------------- mapping
def test_build_map_puts_walls_where_the_scans_end(tmp_path):
    grid = _room()
    _write_log(tmp_path / "run.log", grid, n=60)
    log = read_carmen(tmp_path / "run.log")
    built = build_map(log, MappingConfig(resolution=0.05))
    # Every wall pixel of the built map is within 1.5 pixels of a true wall pixel, and
    # most of the true walls the robot could see are found.
    from scipy import ndimage

    def world(m: OccupancyMap, mask: np.ndarray) -> np.ndarray:
        v, u = np.nonzero(mask)
        return np.stack(
            [m.origin[0] + (u + 0.5) * m.resolution, m.origin[1] + (v + 0.5) * m.resolution], 1
        )

    d_true = ndimage.distance_transform_edt(~grid.walls) * grid.resolution
    pts = world(built, built.walls)
    u = np.floor((pts[:, 0] - grid.origin[0]) / grid.resolution).astype(int)
    v = np.floor((pts[:, 1] - grid.origin[1]) / grid.resolution).astype(int)
    ok = (u >= 0) & (v >= 0) & (u < grid.shape[1]) & (v < grid.shape[0])
    assert ok.all() and len(pts) > 200
    assert np.percentile(d_true[v, u], 99) <= 0.075
    # Free space where the robot drove; the default uses the even scans only.
    assert built.free.sum() > 2000
    odd = build_map(log, MappingConfig(scans="odd"))
    assert not np.array_equal(odd.occupancy, build_map(log, MappingConfig(scans="all")).occupancy)


# ---------------------------------------------------------------- motion and Localizer
def test_compiled_amcl_motion_matches_the_torch_model():
    alphas = (0.05, 0.02, 0.03, 0.01)
    states = torch.tensor([[[0.5, -1.0, 3.0], [2.0, 0.3, -0.4], [0.0, 0.0, 0.0]]])
    control = torch.tensor([[0.4, 0.05, -0.3]])
    g = torch.Generator().manual_seed(3)
    moved = AMCLOdometryMotion(alphas, g)(states, control)
    eps = torch.randn(states.shape, generator=torch.Generator().manual_seed(3))
    out = np.empty((3, 3), np.float32)
    kernels.amcl_motion(states[0].numpy(), 0.4, 0.05, -0.3, *alphas, eps[0].numpy(), out)
    np.testing.assert_allclose(out, moved[0].numpy(), atol=1e-5)


def test_compiled_online_methods_equal_the_base_class_ones():
    """The classical filters' compiled online_motion / online_scorer compute what the
    base class's defaults (their torch modules on a batch of one) compute."""
    from pfnets.localization import FilterSettings, LocalizationModel

    grid = _room()
    maps = MapBatch.from_grid(grid.walls, grid.resolution, grid.origin)
    rng = np.random.default_rng(0)
    states = np.stack(
        [rng.uniform(-0.5, 4.5, 300), rng.uniform(-1.5, 1.5, 300), rng.uniform(-3, 3, 300)], 1
    ).astype(np.float32)
    scan = rng.uniform(0.3, 8.0, 9).astype(np.float32)
    for kind in ("likelihood-field", "beam"):
        still = {f"alpha{i}": 0.0 for i in range(1, 5)}
        model = open_model(
            kind, sensor="lidar", beams=9, fov_deg=180.0, max_range=8.0, motion="amcl", **still
        )
        compiled = model.online_scorer(maps)
        torch_path = LocalizationModel.online_scorer(model, maps)
        want = torch_path(states, scan)
        assert want.shape == (300,) and want.dtype == np.float64
        np.testing.assert_allclose(compiled(states, scan), want, rtol=1e-6, atol=1e-5)
        np.testing.assert_allclose(compiled(states, {"lidar": scan}), want, rtol=1e-6, atol=1e-5)
        settings = FilterSettings()
        odometry = np.array([0.3, -0.05, 0.2])
        moved = model.online_motion(settings, np.random.default_rng(1))(states, odometry)
        base = LocalizationModel.online_motion(model, settings, np.random.default_rng(1))
        assert moved.dtype == np.float32 and moved.flags.c_contiguous
        np.testing.assert_allclose(moved, base(states, odometry), atol=1e-5)  # noise-free


def test_localizer_draws_every_number_from_its_one_generator():
    """Global initialization and a torch model's motion noise both come from loc.rng."""
    from pfnets.sampling import uniform_free_poses

    grid = _room()
    paper = open_model("likelihood-field", sensor="lidar", beams=5, fov_deg=180.0)
    loc = Localizer(paper, grid, particles=300, transition_noise=(0.1, 0.1), seed=5)
    loc.rng = np.random.default_rng(11)
    loc.initialize_global()
    want = uniform_free_poses(grid.free, 300, np.random.default_rng(11), 0.05, grid.origin)
    np.testing.assert_array_equal(loc.belief.states[0].numpy(), want.astype(np.float32))

    def run(reseed: int | None) -> np.ndarray:
        loc = Localizer(paper, grid, particles=50, transition_noise=(0.1, 0.1), seed=3)
        if reseed is not None:  # the torch noise's generator is seeded by the NumPy one
            loc.rng = np.random.default_rng(reseed)
            loc.set_model(paper)
        loc.initialize((1.0, -1.0, 0.0), (0.0, 0.0, 0.0))
        return np.stack([loc.update((0.2, 0.0, 0.1), None).pose for _ in range(3)])

    np.testing.assert_array_equal(run(None), run(None))
    assert not np.allclose(run(None), run(4)) and not np.allclose(run(4), run(5))


def test_localizer_tracks_reinitializes_and_swaps_maps(tmp_path):
    grid = _room()
    truth, _ = _write_log(tmp_path / "run.log", grid, n=40)
    log = read_carmen(tmp_path / "run.log")
    model = open_model(
        "likelihood-field",
        sensor="lidar",
        beams=61,
        fov_deg=180 * 61 / 60,
        max_range=8.0,
        sigma_hit=0.1,
        motion="amcl",
        alpha1=0.02,
        alpha2=0.01,
        alpha3=0.02,
        alpha4=0.01,
    )
    loc = Localizer(model, grid, particles=500, seed=1)
    with pytest.raises(RuntimeError, match="initialize"):
        loc.update(None, log.scans[0].ranges[::-1])
    loc.initialize(truth[0], (0.1, 0.1, 0.05))
    errors = []
    for t, m in enumerate(log.motions()):
        e = loc.update(m if t else None, log.scans[t].ranges[::-1].copy())
        errors.append(np.hypot(*(e.pose[:2] - truth[t, :2])))
        assert e.covariance.shape == (3, 3) and np.all(np.linalg.eigvalsh(e.covariance) >= -1e-12)
        assert 1 <= e.ess <= 500 and e.seconds > 0
    assert np.mean(errors) < 0.05 and max(errors[5:]) < 0.15
    # Re-initialization replaces the belief; a new map (a copy) keeps it.
    loc.initialize((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert np.allclose(loc.belief.states[0].numpy(), 0.0)
    loc.set_map(OccupancyMap(grid.occupancy.copy(), grid.resolution, grid.origin))
    assert loc.belief.states.shape == (1, 500, 3)


def test_localizer_runs_any_model_through_its_torch_modules():
    """A model without the compiled path (the paper's motion model; a PF-net) runs too."""
    from pfnets.localization import PFNetConfig, build_pfnet

    grid = _room()
    model = open_model("likelihood-field", sensor="lidar", beams=5, fov_deg=180.0)
    loc = Localizer(model, grid, particles=50, transition_noise=(0.0, 0.0))
    loc.initialize((1.0, -1.0, 0.0), (0.0, 0.0, 0.0))
    e = loc.update((0.5, 0.0, 0.0), np.full(5, 3.0, np.float32))
    np.testing.assert_allclose(e.pose, [1.5, -1.0, 0.0], atol=1e-5)  # noise-free motion
    net = build_pfnet(PFNetConfig(sensor="depth")).eval()
    loc = Localizer(net, grid, particles=20, seed=0)
    loc.initialize_global()
    states = loc.belief.states[0].numpy()
    assert grid.free[
        ((states[:, 1] - grid.origin[1]) / 0.05).astype(int),
        ((states[:, 0] - grid.origin[0]) / 0.05).astype(int),
    ].all()
    e = loc.update((0.1, 0.0, 0.05), {"depth": np.ones((1, 56, 56), np.float32)})
    assert np.isfinite(e.pose).all() and np.isfinite(e.covariance).all()


# ---------------------------------------------------------------- localize, map build
def test_localize_log_tracks_and_localizes_globally_on_a_synthetic_log(tmp_path):
    grid = _room()
    _write_log(tmp_path / "run.log", grid, n=60, beams=91)
    log = read_carmen(tmp_path / "run.log")
    built = build_map(log)
    track = localize_log(log, built, LocalizeConfig(particles=500), progress=False)
    m = track.metrics
    assert m["mean_error_m"] < 0.06 and m["converged_at_scan"] == 0
    assert m["scored_scans"] == 30 and "odd-numbered" in m["note"]
    assert m["odometry_final_error_m"] > m["mean_error_m"]
    glob = localize_log(
        log, built, LocalizeConfig(init="global", particles=5000, seed=2), progress=False
    ).metrics
    assert glob["converged_at_scan"] is not None and glob["converged_at_scan"] < 15
    assert glob["mean_error_m"] < 0.1
    paths = write_outputs(track, built, tmp_path / "out")
    assert json.loads(paths["json"].read_text())["mean_error_m"] == m["mean_error_m"]
    header = paths["csv"].read_text().splitlines()[0]
    assert header.startswith("scan,timestamp,x,y,theta") and "error_m" in header
    assert paths["png"].stat().st_size > 10_000


def test_log_metrics_wrap_the_heading_error_and_score_the_chosen_scans(tmp_path):
    """An estimate a full turn (and 0.01 rad) off the truth is 0.01 rad off; the scored
    scans are the odd ones from ``score_from`` on."""
    from pfnets.robot.log_localization import LocalizeResult
    from pfnets.robot.log_metrics import run_metrics

    _write_log(tmp_path / "run.log", _room(), n=20)
    log = read_carmen(tmp_path / "run.log")
    truth = log.poses()
    estimates = truth + np.array([0.0, 0.1, 2 * math.pi + 0.01])
    n = len(truth)
    result = LocalizeResult(
        estimates,
        np.zeros((n, 3, 3)),
        np.ones(n),
        np.full(n, 1e-3),
        log.odometry_at_scans(),
        truth,
        np.arange(n, dtype=float),
    )
    m = run_metrics(result, LocalizeConfig(score_from=10), log)
    assert m["mean_heading_error_deg"] == pytest.approx(math.degrees(0.01))
    assert m["mean_error_m"] == pytest.approx(0.1) and m["scored_scans"] == 5
    assert m["converged_at_scan"] == 0 and m["ms_per_scan"] == pytest.approx(1.0)


def test_outputs_of_a_log_without_corrected_poses_report_no_error(tmp_path):
    grid = _room()
    _write_log(tmp_path / "raw.log", grid, n=20, corrected=False)
    log = read_carmen(tmp_path / "raw.log")
    result = localize_log(log, grid, LocalizeConfig(particles=200), progress=False)
    assert result.truth is None and "mean_error_m" not in result.metrics
    paths = write_outputs(result, grid, tmp_path / "out", stem="raw")
    assert "no error reported" in json.loads(paths["json"].read_text())["note"]
    assert "error_m" not in paths["csv"].read_text().splitlines()[0]
    assert paths["png"].stat().st_size > 10_000


def test_cli_map_build_and_localize_on_a_synthetic_log(tmp_path, capsys):
    grid = _room()
    _write_log(tmp_path / "run.log", grid, n=30)
    assert (
        main(
            [
                "map",
                "build",
                "--log",
                str(tmp_path / "run.log"),
                "--out",
                str(tmp_path / "m.yaml"),
                "--json",
            ]
        )
        == 0
    )
    built = json.loads(capsys.readouterr().out)
    assert built["scans_used"] == 15 and Path(built["image"]).is_file()
    code = main(
        [
            "localize",
            "--map",
            str(tmp_path / "m.yaml"),
            "--log",
            str(tmp_path / "run.log"),
            "--particles",
            "300",
            "--out",
            str(tmp_path / "out"),
            "--json",
            "--quiet",
        ]
    )
    assert code == 0
    result = json.loads(capsys.readouterr().out)
    assert set(result) >= {"mean_error_m", "p95_error_m", "converged_at_scan", "ms_per_scan",
                           "first_scan_ms"}  # fmt: skip
    assert result["mean_error_m"] < 0.1
    # Bad input: one line naming the file and line; --skip-bad-lines counts.
    text = (tmp_path / "run.log").read_text().splitlines()
    text.insert(20, "FLASER 2 1.0")
    (tmp_path / "bad.log").write_text("\n".join(text) + "\n")
    args = [
        "localize",
        "--map",
        str(tmp_path / "m.yaml"),
        "--log",
        str(tmp_path / "bad.log"),
        "--particles",
        "100",
        "--out",
        str(tmp_path / "out2"),
        "--quiet",
    ]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("pfnets localize: error: ") and "bad.log:21: bad FLASER line" in err
    assert "\n" not in err
    assert main([*args, "--skip-bad-lines"]) == 0
    assert "1 bad lines skipped" in capsys.readouterr().out
    with pytest.raises(SystemExit) as e:  # argparse: the flag and its choices, status 2
        main(["localize", "--map", "m.yaml", "--log", "run.log", "--init", "sideways"])
    assert e.value.code == 2
    assert "--init: invalid choice" in capsys.readouterr().err


# ------------------------------------------------------------------- the Radish logs
@pytest.mark.parametrize(
    ("name", "mean", "p95"),
    [("aces", 0.05, 0.12), ("csail", 0.035, 0.09), ("freiburg-079", 0.06, 0.15)],
)
def test_shipped_radish_maps_and_tracking(name, mean, p95):
    """The shipped maps are the even scans' maps of the shipped logs, and the
    likelihood-field filter tracks the odd scans as the README reports (ACES 0.045 /
    0.104 m, CSAIL 0.030 / 0.074, freiburg-079 0.050 / 0.114; the bounds: the issue's
    for freiburg-079, the runs before the motion outliers for ACES and CSAIL)."""
    log = read_carmen(EXAMPLES / f"{name}-corrected.log.gz")
    shipped = read_ros_map(EXAMPLES / f"{name}.yaml")
    np.testing.assert_array_equal(build_map(log).occupancy, shipped.occupancy)
    m = localize_log(log, shipped, LocalizeConfig(), progress=False).metrics
    assert m["converged_at_scan"] == 0 and m["relocalized_at_scans"] == []
    assert m["mean_error_m"] < mean and m["p95_error_m"] < p95


def test_a_lidar_pfnet_runs_on_a_log_and_other_models_are_refused(tmp_path):
    """The plumbing of ``--model FILE``: the scan resampled to the model's 54 beams over
    its field of view (nearest real beam), the map to its 2 cm; an RGB model refused."""
    from pfnets.errors import ConfigError
    from pfnets.localization import PFNetConfig, build_pfnet, save_model
    from pfnets.robot.log_localization import model_scans, scan_ranges

    grid = _room()
    _write_log(tmp_path / "run.log", grid, n=8, beams=181)
    log = read_carmen(tmp_path / "run.log")
    torch.manual_seed(0)
    net = build_pfnet(PFNetConfig(sensor="lidar_w", map_features="global", observation_width=0.25))
    save_model(tmp_path / "lidar.pt", net)
    ranges = scan_ranges(log, LocalizeConfig())
    scans = model_scans(ranges, log, net)
    # 181 beams 1 degree apart, beam 0 leftmost after reversal: the model's beam i
    # (30 - (i + 0.5) * 60 / 54 degrees) takes the real beam nearest to it.
    assert scans.shape == (8, 54) and scans.max() <= 10.0
    want = 30 - (np.arange(54) + 0.5) * 60 / 54
    np.testing.assert_array_equal(
        scans[3], np.minimum(ranges[3, np.rint(90 - want).astype(int)], 10)
    )
    m = localize_log(
        log,
        build_map(log),
        LocalizeConfig(model=str(tmp_path / "lidar.pt"), particles=50),
        progress=False,
    ).metrics
    assert np.isfinite(m["mean_error_m"]) and m["scans"] == 8
    with pytest.raises(ConfigError, match="reads \\['rgb'\\]; a laser log needs a LIDAR model"):
        localize_log(log, grid, LocalizeConfig(model="staged-rgb"), progress=False)


def test_occupancy_map_resampling_and_set_model():
    grid = _room()
    fine = grid.resampled(0.02)
    assert fine.shape == (200, 300) and fine.origin == grid.origin
    # A point's pixel value is the same at both resolutions (away from pixel edges).
    for x, y in [(2.01, 0.5), (3.5, 1.0), (-0.97, -1.97), (0.3, 0.3)]:
        u, v = int((x + 1) / 0.05), int((y + 2) / 0.05)
        uf, vf = int((x + 1) / 0.02), int((y + 2) / 0.02)
        assert fine.occupancy[vf, uf] == grid.occupancy[v, u]
    field = open_model("likelihood-field", sensor="lidar", beams=5, fov_deg=180.0,
                            motion="amcl", sigma_hit=0.3)  # fmt: skip
    loc = Localizer(field, grid, particles=100)
    loc.initialize((1.0, -1.0, 0.0))
    before = loc.belief.states.clone()
    loc.set_model(open_model("beam", sensor="lidar", beams=5, fov_deg=180.0))
    assert torch.equal(loc.belief.states, before) and loc.model.kind == "beam"
    assert np.isfinite(loc.update(None, np.full(5, 2.0, np.float32)).pose).all()
    with pytest.raises(ValueError, match=r"lidar scan: expected \(5,\) ranges, got \(6,\)"):
        loc.update(None, np.full(6, 2.0, np.float32))


# ------------------------------------------- the Localizer's guards for real robots
def _half_known_room() -> OccupancyMap:
    """``_room`` with everything right of x = 2.5 m unknown (a map that ends there)."""
    grid = _room()
    occ = grid.occupancy.copy()
    occ[:, 70:] = -1
    return OccupancyMap(occ, grid.resolution, grid.origin)


def test_particles_driven_past_the_maps_edge_lose_their_weight_and_are_resampled_back():
    grid = _half_known_room()
    model = open_model("likelihood-field", sensor="lidar", beams=5, fov_deg=180.0)

    def drive(keep: float | None) -> np.ndarray:
        loc = Localizer(model, grid, particles=2000, transition_noise=(0.0, 0.0), seed=0,
                        keep_on_map=keep)  # fmt: skip
        loc.initialize((2.2, -1.0, 0.0), (0.3, 0.3, 0.0))
        for _ in range(4):  # odometry drives on, 0.2 m a step, past the map's end
            loc.update((0.2, 0.0, 0.0), None)
        return loc.belief.states[0].numpy()

    # Without the guard most particles end past the map's last known-free pixels (x
    # 2.45..2.5 m); with it every one lies on a pixel whose centre is within 0.3 m of
    # theirs (x < 2.8 m).
    assert (drive(None)[:, 0] > 2.8).mean() > 0.6
    kept = drive(0.3)
    assert kept[:, 0].max() < 2.8 and len(np.unique(kept[:, 0])) > 50
    # With no particle left on the map the weights stay as they were (no division by 0).
    loc = Localizer(model, grid, particles=100, transition_noise=(0.0, 0.0), keep_on_map=0.3)
    loc.initialize((20.0, 20.0, 0.0), (0.1, 0.1, 0.0))
    assert not loc.on_map(loc.states).any()
    e = loc.update((0.1, 0.0, 0.0), None)
    assert e.ess == pytest.approx(100) and np.isfinite(e.pose).all()


def test_motion_outliers_take_their_share_of_particles_along_the_path():
    grid = _room()
    model = open_model("likelihood-field", sensor="lidar", beams=5, fov_deg=180.0)
    loc = Localizer(model, grid, particles=20000, transition_noise=(0.0, 0.0), seed=3,
                    motion_outliers=0.2, outlier_std=(0.0, 0.0, 0.0))  # fmt: skip
    heading = math.pi / 2  # driving up the y axis: the path's direction is the world's y
    loc.initialize((1.0, -1.0, heading), (0.0, 0.0, 0.0))
    loc.update((0.3, 0.0, 0.0), None)
    states = loc.belief.states[0].numpy()
    moved = states[:, 1] - (-1.0)
    odd = ~np.isclose(moved, 0.3, atol=1e-5)
    # 20 % of 20,000, binomial sd 0.28 %; the outliers' translation 0.3 m x U(-1, 2):
    # mean 0.15 m, range -0.3..0.6 m, none sideways.
    assert odd.mean() == pytest.approx(0.2, abs=0.012)
    assert moved[odd].mean() == pytest.approx(0.15, abs=0.01)
    assert moved.min() >= -0.3 - 1e-5 and moved.max() <= 0.6 + 1e-5
    np.testing.assert_allclose(states[:, 0], 1.0, atol=1e-5)
    np.testing.assert_allclose(states[:, 2], heading, atol=1e-5)


def test_recovery_injects_random_particles_once_when_the_likelihood_drops():
    grid = _room()
    model = open_model("likelihood-field", sensor="lidar", beams=5, fov_deg=180.0)
    loc = Localizer(model, grid, particles=4000, transition_noise=(0.0, 0.0), seed=1,
                    recovery=(0.001, 0.1), resample_ess=1e-6)  # fmt: skip
    loc.initialize((1.0, -1.0, 0.0), (0.0, 0.0, 0.0))
    likelihood = {"now": -3.0}
    loc.score = lambda states, reading: np.full(len(states), likelihood["now"])
    for _ in range(20):  # a steady likelihood: no injection
        loc.update(None, "scan")
    assert loc.injection_probability < 1e-12
    loc.resample()
    assert loc.injected == 0
    likelihood["now"] = -6.0  # every particle explains the scan e^3 times worse
    loc.update(None, "scan")
    # w_fast / w_slow: (0.9 + 0.1 e^-3) / (0.999 + 0.001 e^-3) after one step.
    p = 1 - (0.9 + 0.1 * math.exp(-3)) / (0.999 + 0.001 * math.exp(-3))
    assert loc.injection_probability == pytest.approx(p, rel=1e-6)
    loc.resample()
    # About p K = 395 particles (binomial sd 19) drawn anew over the free space...
    assert abs(loc.injected - p * 4000) < 4 * math.sqrt(4000 * p * (1 - p))
    fresh = loc.states[~np.all(np.isclose(loc.states, [1.0, -1.0, 0.0]), axis=1)]
    assert len(fresh) == loc.injected and loc.on_map(fresh).all()
    # ...and the averages start over, as AMCL's do: one drop injects once.
    assert loc.injection_probability < 1e-12
    loc.update(None, "scan")
    loc.resample()
    assert loc.injected == 0


def test_bad_guard_settings_are_one_line_errors():
    model = open_model("likelihood-field", sensor="lidar", beams=5, fov_deg=180.0)
    for kwargs, fragment in [
        ({"keep_on_map": -1.0}, "keep_on_map"),
        ({"motion_outliers": 1.0}, "motion_outliers"),
        ({"recovery": (0.1, 0.01)}, "recovery"),
    ]:
        with pytest.raises(ConfigError, match=fragment):
            Localizer(model, _room(), **kwargs)


def test_the_odometry_check_flags_increments_no_robot_makes_with_their_log_lines(tmp_path):
    from pfnets.robot.log_localization import check_odometry

    grid = _room()
    _write_log(tmp_path / "run.log", grid, n=30)
    log = read_carmen(tmp_path / "run.log")
    odometry = log.odometry_at_scans()
    clean = check_odometry(log, odometry)
    assert clean["implausible_count"] == 0 and clean["untimed_increments"] == 0
    # The synthetic odometry drifts 3 % in distance and 0.01 rad a step.
    assert 0 < clean["drift_percent"] < 20 and clean["path_length_m"] > 3
    # A 5 m jump between scans 12 and 13 (1 s apart) and a turn of 3.1 rad at scan 20.
    jumped = odometry.copy()
    jumped[13:, 0] += 5.0
    jumped[20:, 2] += 3.1
    check = check_odometry(log, jumped, max_speed=2.0, max_turn_rate=3.0)
    flagged = {f["scan"]: f for f in check["implausible"]}
    assert set(flagged) == {13, 20} and check["implausible_count"] == 2
    assert flagged[13]["line"] == log.scans[13].line and flagged[13]["speed_m_s"] > 4.5
    assert 3.0 < flagged[20]["turn_rate_rad_s"] < 3.2
    # Untimed increments (timestamps that do not advance) are counted, not judged.
    frozen = read_carmen(tmp_path / "run.log")
    for i, s in enumerate(frozen.scans):
        frozen.scans[i] = type(s)(**{**vars(s), "timestamp": 7.0})
    assert check_odometry(frozen, jumped)["untimed_increments"] == 29
    assert check_odometry(frozen, jumped)["implausible_count"] == 0
    with pytest.raises(ConfigError, match="max_speed"):
        LocalizeConfig(max_speed=0.0)


def test_a_robot_kidnapped_on_a_real_log_is_found_again(monkeypatch):
    """ACES: at scan 200 the belief is moved 5 m (the robot carried off, as far as the
    filter can tell). The likelihood field's evidence drops; after 5 such scans
    `localize` starts a global localization afresh and is back on the robot within 10
    scans of the kidnap (measured: 8)."""
    from pfnets.robot import localizer

    update, calls = localizer.Localizer.update, {"n": 0}

    def kidnapping(self, odometry, observation):  # noqa: ANN001, ANN202
        if calls["n"] == 200:
            self.states = self.states + np.array([5.0, 0.0, 0.0], np.float32)
        calls["n"] += 1
        return update(self, odometry, observation)

    monkeypatch.setattr(localizer.Localizer, "update", kidnapping)
    log = read_carmen(EXAMPLES / "aces-corrected.log.gz")
    grid = read_ros_map(EXAMPLES / "aces.yaml")
    r = localize_log(log, grid, LocalizeConfig(), progress=False)
    error = np.hypot(*(r.estimates[:, :2] - r.truth[:, :2]).T)
    assert error[199] < 0.3 and error[200] > 4.0  # tracked, then kidnapped
    assert r.metrics["relocalized_at_scans"] == [204]
    assert (error[210:] < 0.5).all() and error[210:].mean() < 0.06
    # Without relocalization the filter stays lost.
    calls["n"] = 0
    lost = localize_log(log, grid, LocalizeConfig(relocalize=None), progress=False)
    assert np.hypot(*(lost.estimates[300:, :2] - lost.truth[300:, :2]).T).mean() > 2.0
    with pytest.raises(ConfigError, match="relocalize"):
        LocalizeConfig(relocalize=(60.0, 0))


def test_a_kidnapped_learned_filter_is_found_again_with_the_likelihood_fields_help():
    """ACES's first 300 scans, the learned filter (K = 1,000), its belief moved 5 m at
    scan 200 (``kidnap=``): its evidence falls more than 4 running spreads for 3 scans,
    the likelihood field localizes afresh from the poses where the scan fits the map
    best (``global_start`` search), and 20 steady scans later the learned model takes
    over again. Measured: relocalized at 202, back within 0.5 m 7 scans after the
    kidnap, handed back at 228; no relocalization before the kidnap (a uniform fresh
    start first settled in one of ACES's look-alike blocks: back after 21)."""
    log = read_carmen(EXAMPLES / "aces-corrected.log.gz").head(300)
    grid = read_ros_map(EXAMPLES / "aces.yaml")
    config = LocalizeConfig(model="staged-lidar-w", particles=1000)
    r = localize_log(log, grid, config, progress=False, kidnap=(200, (5.0, 0.0, 0.0)))
    error = np.hypot(*(r.estimates[:, :2] - r.truth[:, :2]).T)
    assert error[199] < 0.3 and error[200] > 4.0
    fired = r.metrics["relocalized_at_scans"]
    assert fired and min(fired) >= 200 and fired[0] <= 205
    back = next(t for t in range(200, 290) if (error[t : t + 10] < 0.5).all())
    assert back - 200 <= 12
    (handed,) = r.metrics["handed_back_at_scans"]
    assert handed < 240 and error[handed:].mean() < 0.15  # the learned model tracks again


def test_a_learned_filter_is_also_watched_on_the_likelihood_fields_evidence():
    """The learned filter's own rule off (``relocalize_learned`` None): the likelihood
    field's evidence of its belief (``relocalize_field``, 48 nats for 6 scans) still
    catches the 5 m kidnap at scan 200 of ACES (recorded without acting: from about -45
    to -100 nats; fires at 205) and not before; with both rules off the filter stays
    lost."""
    log = read_carmen(EXAMPLES / "aces-corrected.log.gz").head(300)
    grid = read_ros_map(EXAMPLES / "aces.yaml")
    config = LocalizeConfig(model="staged-lidar-w", particles=1000, relocalize_learned=None)
    kidnap = (200, (5.0, 0.0, 0.0))
    r = localize_log(log, grid, config, progress=False, kidnap=kidnap)
    error = np.hypot(*(r.estimates[:, :2] - r.truth[:, :2]).T)
    assert 203 <= r.metrics["relocalized_at_scans"][0] <= 206
    assert (error[230:] < 0.5).all()
    off = replace(config, relocalize_field=None)
    lost = localize_log(log, grid, off, progress=False, kidnap=kidnap)
    assert lost.metrics["relocalized_at_scans"] == []
    assert np.hypot(*(lost.estimates[230:, :2] - lost.truth[230:, :2]).T).mean() > 2.0
    with pytest.raises(ConfigError, match="relocalize_field"):
        LocalizeConfig(relocalize_field=(0.0, 5))
