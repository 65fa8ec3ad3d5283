"""The commands over ROS bags: ``pfnets map build --bag`` and ``pfnets localize --bag``
give what ``--log`` gives for the CARMEN log the bag was converted from, ``--pose-bag``
writes AMCL's topics (one pose and one particle cloud per scan), and the bag's faults
(no odometry, two scan topics and none named, an empty topic) stop with one line.

The log is the first 120 scans of the ACES log; the bag holds float32 ranges, so the
estimates agree to 1e-4 m / rad rather than bit for bit (``tests/test_rosbag.py``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from tests_support import carmen_head

from pfnets.cli import main
from pfnets.io import read_ros_map
from pfnets.io.rosbag import LASER_SCAN, _Writer, carmen_to_bag

ROOT = Path(__file__).resolve().parents[1]
ACES = ROOT / "examples" / "radish" / "aces-corrected.log.gz"
MAP = ROOT / "examples" / "radish" / "aces.yaml"
SCANS = 120
TRUTH = "/ground_truth"


@pytest.fixture(scope="module")
def aces(tmp_path_factory) -> Path:
    """The ACES log up to its 120th scan."""
    return carmen_head(ACES, tmp_path_factory.mktemp("log") / "aces120.log", SCANS)


@pytest.fixture(scope="module")
def bags(aces, tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("bags")
    return {
        "ros1": carmen_to_bag(aces, root / "aces.bag"),
        "ros2": carmen_to_bag(aces, root / "aces2", ros2=True),
    }


def _json(capsys, argv: list[str]) -> dict:
    quiet = [] if argv[0] == "map" else ["--quiet"]  # map build shows no progress bar
    assert main([*argv, "--json", *quiet]) == 0
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def _topics(path: Path) -> dict[str, list]:
    from rosbags.highlevel import AnyReader

    got: dict[str, list] = {}
    with AnyReader([path]) as reader:
        for c, _, raw in reader.messages():
            got.setdefault(c.topic, []).append(reader.deserialize(raw, c.msgtype))
    return got


def _estimates(csv: Path) -> np.ndarray:
    """The estimates (N, 3) x m, y m, theta rad of a ``localize.csv``."""
    header = csv.read_text().splitlines()[0].split(",")
    rows = np.loadtxt(csv, delimiter=",", skiprows=1)
    return rows[:, [header.index(k) for k in ("x", "y", "theta")]]


@pytest.mark.parametrize("kind", ["ros1", "ros2"])
def test_a_bag_localizes_as_its_carmen_log(aces, bags, kind, tmp_path, capsys):
    common = ["localize", "--map", str(MAP), "--particles", "300", "--seed", "3"]
    log = _json(capsys, [*common, "--log", str(aces), "--out", str(tmp_path / "log")])
    bag = _json(capsys, [*common, "--bag", str(bags[kind]), "--truth-topic", TRUTH,
                         "--out", str(tmp_path / "bag")])  # fmt: skip
    assert bag["mean_error_m"] == pytest.approx(log["mean_error_m"], abs=1e-5)
    assert log["mean_error_m"] < 0.2  # the ACES log is tracked (0.045 m over all of it)
    ours, theirs = (_estimates(tmp_path / d / "localize.csv") for d in ("bag", "log"))
    np.testing.assert_allclose(ours, theirs, atol=1e-4)


def test_the_pose_bag_shows_the_run_as_amcl_does(bags, tmp_path, capsys):
    out = tmp_path / "amcl.bag"
    summary = _json(capsys, ["localize", "--map", str(MAP), "--bag", str(bags["ros1"]),
                             "--truth-topic", TRUTH, "--particles", "300", "--cloud", "50",
                             "--pose-bag", str(out), "--out", str(tmp_path / "run")])  # fmt: skip
    assert summary["pose_bag"] == str(out)
    got = _topics(out)
    assert len(got["/amcl_pose"]) == SCANS == len(got["/particlecloud"])
    assert all(len(c.poses) == 50 for c in got["/particlecloud"])
    est = _estimates(tmp_path / "run" / "localize.csv")
    # The bag's laser sits at the base frame's origin (the ACES log has no offset), so the
    # written poses are the estimates.
    last = got["/amcl_pose"][-1].pose.pose
    yaw = 2 * math.atan2(last.orientation.z, last.orientation.w)
    assert (last.position.x, last.position.y) == pytest.approx(tuple(est[-1, :2]), abs=1e-6)
    assert math.remainder(yaw - est[-1, 2], 2 * math.pi) == pytest.approx(0, abs=1e-6)
    # A ROS 2 bag folder, and no cloud at --cloud 0.
    folder = tmp_path / "amcl2"
    _json(capsys, ["localize", "--map", str(MAP), "--bag", str(bags["ros2"]),
                   "--truth-topic", TRUTH, "--particles", "100", "--cloud", "0",
                   "--pose-bag", str(folder), "--out", str(tmp_path / "run2")])  # fmt: skip
    assert set(_topics(folder)) == {"/amcl_pose"}


def test_map_build_from_a_bag_is_the_logs_map(aces, bags, tmp_path, capsys):
    _json(capsys, ["map", "build", "--log", str(aces), "--out", str(tmp_path / "log.yaml")])
    _json(capsys, ["map", "build", "--bag", str(bags["ros2"]), "--truth-topic", TRUTH,
                   "--out", str(tmp_path / "bag.yaml")])  # fmt: skip
    a, b = read_ros_map(tmp_path / "log.yaml"), read_ros_map(tmp_path / "bag.yaml")
    np.testing.assert_array_equal(a.occupancy, b.occupancy)
    assert a.origin == pytest.approx(b.origin)


def _one_line_error(capsys, argv: list[str], *words: str) -> str:
    """``argv`` ends with status 2 and one line on stderr holding ``words`` (a flag error
    ends in the parser, by SystemExit; a library error is returned by ``main``)."""
    try:
        status = main(argv)
    except SystemExit as e:
        status = e.code
    assert status == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    for w in words:
        assert w in err, err
    return err


def _rewrite(src: Path, dst: Path, edit, empty=()) -> Path:
    """``src`` copied into the ROS 1 bag ``dst``, each message through ``edit(topic)``
    (the topics it is written on); ``empty``: (topic, type) added with no messages."""
    from rosbags.highlevel import AnyReader

    with AnyReader([src]) as reader, _Writer(dst, False) as w:
        for topic, msgtype in empty:
            w.connections[topic] = w.bag.add_connection(topic, msgtype, typestore=w.store)
        for c, ns, raw in reader.messages():
            msg = reader.deserialize(raw, c.msgtype)
            for topic in edit(c.topic):
                w.write(topic, msg.__msgtype__, ns, msg)
    return dst


def test_bag_faults_stop_with_one_line(bags, tmp_path, capsys):
    base = ["localize", "--map", str(MAP), "--out", str(tmp_path / "run")]
    src = bags["ros1"]
    # No odometry: neither /odom nor the ground truth (also an Odometry topic) is kept.
    drop = ("/odom", TRUTH)
    no_odom = _rewrite(src, tmp_path / "noodom.bag", lambda t: [] if t in drop else [t])
    _one_line_error(capsys, [*base, "--bag", str(no_odom)], "noodom.bag", "no odometry")
    two = _rewrite(src, tmp_path / "two.bag", lambda t: [t, "/scan2"] if t == "/scan" else [t])
    _one_line_error(capsys, [*base, "--bag", str(two), "--odom-topic", "/odom"],
                    "--scan-topic", "'/scan', '/scan2'")  # fmt: skip
    empty = _rewrite(src, tmp_path / "empty.bag", lambda t: [] if t == "/scan" else [t],
                     empty=[("/scan", LASER_SCAN)])  # fmt: skip
    _one_line_error(capsys, [*base, "--bag", str(empty), "--odom-topic", "/odom"],
                    "empty.bag", "/scan has no messages")  # fmt: skip
    _one_line_error(capsys, [*base, "--bag", str(src), "--log", str(src)], "--log", "--bag")
    _one_line_error(capsys, [*base, "--bag", str(src), "--odom-topic", "/odom", "--cloud", "5"],
                    "--cloud", "--pose-bag")  # fmt: skip
    assert not (tmp_path / "run").exists()  # nothing written by a refused run
