"""A run's scan-to-map fit (pfnets.robot.log_fit) and the warnings it raises: a map of
another building, a map read at the wrong resolution, scans with no valid range."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from tests_support import carmen_head

from pfnets.cli import main
from pfnets.io import read_carmen, read_ros_map, write_ros_map
from pfnets.robot.log_fit import MIN_WALL_SHARE, fit_warnings, scan_fit

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "radish"


@pytest.fixture(scope="module")
def aces(tmp_path_factory) -> Path:
    """ACES up to its 120th scan."""
    dst = tmp_path_factory.mktemp("log") / "aces120.log"
    return carmen_head(EXAMPLES / "aces-corrected.log.gz", dst, 120)


def test_the_fit_at_the_corrected_poses_and_on_wrong_maps(aces):
    log = read_carmen(aces)
    grid = read_ros_map(EXAMPLES / "aces.yaml")
    good = scan_fit(log, grid, log.poses())
    assert good["valid_share"] > 0.95 and good["wall_share_median"] > 0.95
    assert fit_warnings(good, "aces.yaml") == []
    for wrong in (read_ros_map(EXAMPLES / "csail.yaml"), replace(grid, resolution=0.0625)):
        fit = scan_fit(log, wrong, log.poses())
        assert fit["wall_share_median"] < MIN_WALL_SHARE
        (warning,) = fit_warnings(fit, "m.yaml")
        assert warning.startswith("the scans do not fit m.yaml at the estimates")
    zero = replace(log, scans=[replace(s, ranges=np.zeros_like(s.ranges)) for s in log.scans])
    fit = scan_fit(zero, grid, log.poses())
    assert fit["valid_share"] == 0 and fit["wall_share_median"] is None
    assert fit["scans_without_valid_reading"] == 120
    (warning,) = fit_warnings(fit, "aces.yaml")
    assert "0% of the scans' readings are valid" in warning and "odometry's alone" in warning


def test_localize_warns_on_another_buildings_map(aces, tmp_path, capsys):
    args = ["localize", "--log", str(aces), "--particles", "300", "--quiet"]
    assert main([*args, "--map", str(EXAMPLES / "aces.yaml"), "--out", str(tmp_path / "a")]) == 0
    assert "warning" not in capsys.readouterr().out
    report = json.loads((tmp_path / "a" / "localize.json").read_text())
    assert report["warnings"] == [] and report["fit"]["wall_share_median"] > 0.9
    other = ["--map", str(EXAMPLES / "csail.yaml"), "--out", str(tmp_path / "b")]
    assert main([*args, *other]) == 0
    assert "warning: the scans do not fit the map" in capsys.readouterr().out
    assert main([*args, *other, "--json"]) == 0
    out, err = capsys.readouterr()
    assert json.loads(out)["warnings"][0].startswith("the scans do not fit the map")
    assert err.startswith("pfnets localize: warning: the scans do not fit the map")
    # A map read at the wrong resolution (its YAML says 6.25 cm, the image is 5 cm).
    grid = read_ros_map(EXAMPLES / "aces.yaml")
    write_ros_map(replace(grid, resolution=0.0625), tmp_path / "coarse.yaml")
    coarse = ["--map", str(tmp_path / "coarse.yaml"), "--out", str(tmp_path / "c")]
    assert main([*args, *coarse]) == 0
    assert "warning: the scans do not fit the map" in capsys.readouterr().out


def test_settings_the_model_does_not_read_are_refused(aces, tmp_path, capsys):
    """As `evaluate` refuses them: a learned model's own beams, likelihood and motion noise
    leave the classical settings unread, the classical filters read no views."""
    base = ["localize", "--map", str(EXAMPLES / "aces.yaml"), "--log", str(aces),
            "--out", str(tmp_path / "run"), "--quiet"]  # fmt: skip
    cases = [
        (["--model", "staged-lidar-w", "--sigma-hit", "0.2"], "argument --sigma-hit: staged"),
        (["--model", "staged-lidar-w", "--beams", "30"], "argument --beams: staged-lidar-w"),
        (["--model", "staged-lidar-w", "z_rand=0.1"], "overrides: staged-lidar-w does not"),
        (["--sectors", "0"], "argument --sectors: likelihood-field does not read them"),
        (["--model", "beam", "--sectors", "ahead"], "argument --sectors: beam does not"),
    ]
    for flags, words in cases:
        assert main([*base, *flags]) == 2, flags
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and words in err, err
    assert not (tmp_path / "run").exists()
