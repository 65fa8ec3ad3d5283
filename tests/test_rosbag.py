"""ROS bags (pfnets.io.rosbag): a CARMEN log converted into ROS 1 and ROS 2 bags reads
back to the same scans, odometry and corrected poses; beam order, topic choice and the
bag errors; the AMCL-style pose bag and the TUM trajectory.

The log is the first 200 scans of the ACES log. Tolerances (the bag holds float32
ranges and float32 ``angle_min`` / ``angle_increment``, float64 poses):

- ranges: relative 1e-7 (float32 rounding, 2**-24 = 6e-8);
- angles: 5e-7 rad (float32 angle_min plus 179 float32 increments: 1.7e-7 measured);
- poses, odometry and motions: 1e-9 m and rad, headings compared wrapped (the log
  prints some headings past pi; a quaternion gives them back in [-pi, pi));
- timestamps: 1e-9 s; ``no_return``: 1e-5 m (the float32 range_max).
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from tests_support import carmen_head

from pfnets.cli_base import with_flag
from pfnets.errors import ConfigError, LogFileError, ShapeError
from pfnets.geometry import compose, wrap_angle
from pfnets.io import (
    BagLog,
    read_bag,
    read_carmen,
    read_robot_log,
    read_ros_map,
    write_pose_bag,
    write_tum,
)
from pfnets.io.rosbag import (
    LASER_SCAN,
    POSE_STAMPED,
    TF_MESSAGE,
    _Writer,
    bag_topics,
    carmen_to_bag,
)

ROOT = Path(__file__).resolve().parents[1]
ACES = ROOT / "examples" / "radish" / "aces-corrected.log.gz"
SCANS = 200
TRUTH = "/ground_truth"


@pytest.fixture(scope="module")
def aces(tmp_path_factory) -> Path:
    return carmen_head(ACES, tmp_path_factory.mktemp("log") / "aces200.log", SCANS)


@pytest.fixture(scope="module")
def aces_bag(aces, tmp_path_factory) -> Path:
    return carmen_to_bag(aces, tmp_path_factory.mktemp("bag") / "aces.bag")


def _rewrite(src: Path, dst: Path, edit, ros2: bool = False, empty=()) -> Path:
    """Copy the bag ``src`` into ``dst``, each message through ``edit(topic, ns, msg)``
    (an iterable of (topic, ns, msg) written instead); ``empty``: topics of (name, type)
    added without messages."""
    from rosbags.highlevel import AnyReader

    with AnyReader([src]) as reader, _Writer(dst, ros2) as w:
        for topic, msgtype in empty:
            w.connections[topic] = w.bag.add_connection(topic, msgtype, typestore=w.store)
        for connection, ns, raw in reader.messages():
            msg = reader.deserialize(raw, connection.msgtype)
            for topic, t, out in edit(connection.topic, ns, msg):
                w.write(topic, out.__msgtype__, t, out)
    return dst


def _stamps(path: Path) -> list[tuple[str, int]]:
    from rosbags.highlevel import AnyReader

    with AnyReader([path]) as reader:
        return [(c.topic, ns) for c, ns, _ in reader.messages()]


def _same(a, b, angle_tol: float = 5e-7, time_tol: float = 1e-9) -> None:
    """The scans, odometry and truth of logs ``a`` and ``b`` agree to the tolerances."""
    assert len(a.scans) == len(b.scans)
    for s, t in zip(a.scans, b.scans, strict=True):
        np.testing.assert_allclose(s.ranges, t.ranges, rtol=1e-7, atol=0)
        np.testing.assert_allclose(s.angles, t.angles, rtol=0, atol=angle_tol)
        assert s.timestamp == pytest.approx(t.timestamp, abs=time_tol)
    for f in ("poses", "odometry_at_scans", "motions"):
        d = getattr(a, f)() - getattr(b, f)()
        d[:, 2] = wrap_angle(d[:, 2])
        assert np.abs(d).max() < 1e-9, f
    assert a.no_return() == pytest.approx(b.no_return(), abs=1e-5)


@pytest.mark.parametrize(
    ("name", "ros2", "storage"),
    [("aces.bag", False, "sqlite3"), ("aces2", True, "sqlite3"), ("aces-mcap", True, "mcap")],
)
def test_a_converted_bag_reads_back_as_its_carmen_log(aces, tmp_path, name, ros2, storage):
    log = read_carmen(aces)
    path = carmen_to_bag(aces, tmp_path / name, ros2=ros2, storage=storage)
    topics = bag_topics(path)
    assert topics["/scan"] == (LASER_SCAN, SCANS) and topics[TRUTH][1] == SCANS
    assert topics["/tf_static"] == (TF_MESSAGE, 1)
    if ros2:
        assert (path / "metadata.yaml").is_file()
        assert (path / f"{name}.{'mcap' if storage == 'mcap' else 'db3'}").is_file()
    bag = read_bag(path, truth_topic=TRUTH)
    assert isinstance(bag, BagLog) and bag.corrected and log.corrected
    assert (bag.scan_topic, bag.odom_topic, bag.truth_topic) == ("/scan", "/odom", TRUTH)
    assert bag.base_frame == "base_link" and bag.dropped_scans == 0
    np.testing.assert_array_equal(bag.laser_pose, 0.0)
    _same(bag, log)
    # A scan's odometry field is the odometry at it (the log's line repeats the corrected
    # pose there); the ranges keep CARMEN's order, beam 0 on the right.
    np.testing.assert_allclose(
        np.stack([s.odometry for s in bag.scans]), log.odometry_at_scans(), atol=1e-9
    )
    assert bag.scans[0].angles[0] == pytest.approx(-math.pi / 2, abs=1e-6)
    assert bag.scans[0].max_range == pytest.approx(log.max_reading(), abs=1e-5)
    # The bag's .db3 / .mcap file stands for its folder.
    if ros2:
        inner = next(p for p in path.iterdir() if p.suffix in (".db3", ".mcap"))
        assert len(read_bag(inner, truth_topic=TRUTH).scans) == SCANS


def test_coarse_timestamps_keep_the_logs_order(tmp_path):
    """MIT CSAIL's log prints timestamps with 6 digits: a scan and the ODOM lines after it
    share one. The bag's stamps keep the file's order (1 ns steps where they tie), so the
    reader's "odometry at or before the scan" still finds the ODOM line before it."""
    lines = []
    for line in carmen_head(ACES, tmp_path / "aces40.log", 40).read_text().splitlines(True):
        tokens = line.split()
        if tokens and tokens[0] in ("ODOM", "FLASER"):  # to whole 10 s
            tokens[-3] = tokens[-1] = f"{math.floor(float(tokens[-3]) / 10) * 10}"
            line = " ".join(tokens) + "\n"
        lines.append(line)
    coarse = tmp_path / "coarse.log"
    coarse.write_text("".join(lines))
    log = read_carmen(coarse)
    assert log.corrected and len({s.timestamp for s in log.scans}) < 20
    bag = read_bag(carmen_to_bag(coarse, tmp_path / "coarse.bag"), truth_topic=TRUTH)
    _same(bag, log, time_tol=1e-6)


def test_a_bag_maps_and_localizes_as_its_carmen_log(aces, aces_bag):
    from pfnets.robot.log_localization import LocalizeConfig, localize_log
    from pfnets.robot.log_mapping import build_map

    log, bag = read_carmen(aces), read_bag(aces_bag, truth_topic=TRUTH)
    np.testing.assert_array_equal(build_map(bag).occupancy, build_map(log).occupancy)
    grid = read_ros_map(ROOT / "examples" / "radish" / "aces.yaml")
    config = LocalizeConfig(particles=300)
    ours = localize_log(bag.head(100), grid, config, progress=False)
    theirs = localize_log(log.head(100), grid, config, progress=False)
    np.testing.assert_allclose(ours.estimates, theirs.estimates, atol=1e-4)
    assert ours.metrics["mean_error_m"] == pytest.approx(theirs.metrics["mean_error_m"], abs=1e-6)


def _scan_edit(change):
    def edit(topic, ns, msg):
        if topic == "/scan":
            change(msg)
        yield topic, ns, msg

    return edit


def test_beams_written_in_reverse_do_not_read_as_the_log(aces, aces_bag, tmp_path):
    """A converter that took CARMEN's beam 0 for the leftmost writes every scan mirrored:
    the reader keeps the bag's order (beam i at angle_min + i increment), so such a bag
    reads as mirrored scans, never as the log's."""
    log = read_carmen(aces)

    def flip(msg):
        msg.ranges = msg.ranges[::-1].copy()

    bag = read_bag(
        _rewrite(aces_bag, tmp_path / "mirrored.bag", _scan_edit(flip)), truth_topic=TRUTH
    )
    with pytest.raises(AssertionError):
        _same(bag, log)
    for s, t in zip(bag.scans, log.scans, strict=True):
        assert not np.allclose(s.ranges, t.ranges)
        np.testing.assert_allclose(s.ranges, t.ranges[::-1], rtol=1e-7)


def test_a_clockwise_scan_reads_in_pfnets_order(aces, aces_bag, tmp_path):
    """The same scans written clockwise (angle_min +90 degrees, a negative increment, so
    beam 0 is the leftmost) read back as the log's: ranges and angles reordered together."""

    def clockwise(msg):
        msg.ranges = msg.ranges[::-1].copy()
        msg.angle_min, msg.angle_max = msg.angle_max, msg.angle_min
        msg.angle_increment = -msg.angle_increment

    bag = read_bag(
        _rewrite(aces_bag, tmp_path / "cw.bag", _scan_edit(clockwise)), truth_topic=TRUTH
    )
    _same(bag, read_carmen(aces))


def test_an_upside_down_laser_reads_in_pfnets_order(aces, aces_bag, tmp_path):
    """A laser mounted upside down (rolled by pi in /tf_static) sees the robot's left on
    its right: its counter-clockwise scan holds the log's beams in reverse."""

    def edit(topic, ns, msg):
        if topic == "/scan":
            msg.ranges = msg.ranges[::-1].copy()
        if topic == "/tf_static":
            r = msg.transforms[0].transform.rotation
            r.x, r.y, r.z, r.w = 1.0, 0.0, 0.0, 0.0
        yield topic, ns, msg

    bag = read_bag(_rewrite(aces_bag, tmp_path / "flipped.bag", edit), truth_topic=TRUTH)
    _same(bag, read_carmen(aces))


def test_the_laser_offset_goes_into_tf_static_and_back(tmp_path):
    """A laser 0.25 m ahead: /tf_static holds it, /ground_truth the base (0.25 m behind
    each scan's laser pose), and the reader composes them back to the laser poses."""
    from rosbags.highlevel import AnyReader

    log_path = carmen_head(ACES, tmp_path / "offset.log", 30, offset=0.25)
    log = read_carmen(log_path)
    path = carmen_to_bag(log_path, tmp_path / "offset.bag")
    bag = read_bag(path, truth_topic=TRUTH)
    np.testing.assert_allclose(bag.laser_pose, [0.25, 0.0, 0.0])
    _same(bag, log)
    with AnyReader([path]) as reader:
        truth = [
            reader.deserialize(raw, c.msgtype)
            for c, _, raw in reader.messages()
            if c.topic == TRUTH
        ]
    p, pose = truth[0].pose.pose.position, log.scans[0].pose
    x, y = pose[0] - 0.25 * math.cos(pose[2]), pose[1] - 0.25 * math.sin(pose[2])
    assert (p.x, p.y) == (pytest.approx(x, abs=1e-9), pytest.approx(y, abs=1e-9))
    # Without /tf_static the mount is an argument.
    bare = _rewrite(
        path, tmp_path / "bare.bag", lambda t, ns, m: [] if t == "/tf_static" else [(t, ns, m)]
    )
    with pytest.raises(ConfigError, match=r"laser_pose: .*bare\.bag.*/tf_static.*'laser'"):
        read_bag(bare, truth_topic=TRUTH)
    _same(read_bag(bare, truth_topic=TRUTH, laser_pose=(0.25, 0.0, 0.0)), log)


def test_default_topics_and_their_errors(aces, aces_bag, tmp_path):
    log = read_carmen(aces)
    # Two Odometry topics (/odom and /ground_truth) and no truth named: which is odometry?
    with pytest.raises(
        ConfigError,
        match=r"odom_topic: .*2 nav_msgs/msg/Odometry topics "
        r"\['/ground_truth', '/odom'\]",
    ):
        read_bag(aces_bag)
    assert not read_bag(aces_bag, odom_topic="/odom").corrected  # truth only when named
    # Two LaserScan topics: the error lists them; the CLI turns the name into the flag.

    def twice(topic, ns, msg):
        yield topic, ns, msg
        if topic == "/scan":
            yield "/scan2", ns, msg

    two = _rewrite(aces_bag, tmp_path / "two.bag", twice)
    with pytest.raises(
        ConfigError,
        match=r"scan_topic: .*two\.bag has 2 sensor_msgs/msg/"
        r"LaserScan topics \['/scan', '/scan2'\]",
    ) as e:
        read_bag(two, truth_topic=TRUTH)
    assert with_flag(str(e.value), {"scan_topic": "--scan-topic"}).startswith(
        "argument --scan-topic: "
    )
    _same(read_bag(two, scan_topic="/scan2", truth_topic=TRUTH), log)
    with pytest.raises(ConfigError, match=r"scan_topic: /odom in .* is a nav_msgs/msg/Odometry"):
        read_bag(two, scan_topic="/odom")
    with pytest.raises(ConfigError, match=r"truth_topic: .*has no topic '/gt'"):
        read_bag(two, scan_topic="/scan", truth_topic="/gt")


def test_odometry_from_tf_and_no_odometry_at_all(aces, aces_bag, tmp_path):
    def to_tf(w):
        def edit(topic, ns, msg):
            if topic == "/odom":
                p = msg.pose.pose
                yaw = 2 * math.atan2(p.orientation.z, p.orientation.w)
                yield (
                    "/tf",
                    ns,
                    w.transforms(ns, [("odom", "base_link", (p.position.x, p.position.y, yaw))]),
                )
            else:
                yield topic, ns, msg

        return edit

    tf = _rewrite(aces_bag, tmp_path / "tf.bag", to_tf(_Writer(tmp_path / "unused.bag", False)))
    bag = read_bag(tf, truth_topic=TRUTH)
    assert bag.odom_topic == "/tf" and bag.base_frame == "base_link"
    _same(bag, read_carmen(aces))
    none = _rewrite(
        aces_bag, tmp_path / "none.bag", lambda t, ns, m: [] if t == "/odom" else [(t, ns, m)]
    )
    with pytest.raises(LogFileError, match=r"none\.bag: no odometry: no nav_msgs/msg/Odometry"):
        read_bag(none, truth_topic=TRUTH)


def test_an_empty_topic_a_clock_jump_and_missing_bags(aces_bag, tmp_path):
    keep_odom = lambda t, ns, m: [(t, ns, m)] if t != "/scan" else []  # noqa: E731
    empty = _rewrite(aces_bag, tmp_path / "empty.bag", keep_odom, empty=[("/scan", LASER_SCAN)])
    assert bag_topics(empty)["/scan"] == (LASER_SCAN, 0)
    with pytest.raises(LogFileError, match=r"empty\.bag: topic /scan has no messages"):
        read_bag(empty, truth_topic=TRUTH)
    last = max(ns for c, ns in _stamps(aces_bag) if c == "/scan")
    late = _rewrite(
        aces_bag,
        tmp_path / "late.bag",
        lambda t, ns, m: [] if t == "/odom" and ns <= last else [(t, ns, m)],
    )
    with pytest.raises(
        LogFileError,
        match=r"late\.bag: no scan on /scan has odometry on /odom "
        r"at or before it",
    ):
        read_bag(late, truth_topic=TRUTH)
    no_scans = _rewrite(aces_bag, tmp_path / "noscan.bag", keep_odom)
    with pytest.raises(LogFileError, match=r"noscan\.bag: no sensor_msgs/msg/LaserScan topic"):
        read_bag(no_scans)
    seen = []

    def jump(topic, ns, msg):  # scan 11's header stamp 1 s before scan 10's
        if topic == "/scan":
            seen.append(msg)
            if len(seen) == 11:
                msg.header.stamp.sec = seen[9].header.stamp.sec - 1
        yield topic, ns, msg

    back = _rewrite(aces_bag, tmp_path / "jump.bag", jump)
    with pytest.raises(
        LogFileError,
        match=r"jump\.bag: topic /scan: the clock jumps back at "
        r"message 11 of 200",
    ):
        read_bag(back, truth_topic=TRUTH)
    with pytest.raises(LogFileError, match=r"nothere\.bag: no such bag"):
        read_bag(tmp_path / "nothere.bag")
    (tmp_path / "junk.bag").write_bytes(b"not a bag")
    with pytest.raises(LogFileError, match=r"junk\.bag: cannot read the bag"):
        read_bag(tmp_path / "junk.bag")


def test_truth_is_interpolated_and_scans_without_odometry_are_dropped(aces, aces_bag, tmp_path):
    """Truth as PoseStamped at every other scan's stamp: those scans take it exactly, the
    ones between it interpolated at their stamps; the last scan (past the truth) and the
    scans before the first odometry are left out."""
    log = read_carmen(aces)
    count = [0]
    odometry_from = _ns_of(log.scans[4].timestamp) + 10**6  # 1 ms after scan 4
    w = _Writer(tmp_path / "unused.bag", False)  # for its message classes

    def edit(topic, ns, msg):
        if topic == TRUTH:
            count[0] += 1
            if count[0] % 2 and count[0] < SCANS:  # scans 0, 2, ..., 198
                yield "/gt", ns, w.types[POSE_STAMPED](header=msg.header, pose=msg.pose.pose)
        elif topic != "/odom" or ns >= odometry_from:
            yield topic, ns, msg

    bag = read_bag(_rewrite(aces_bag, tmp_path / "gt.bag", edit), truth_topic="/gt")
    assert bag.truth_topic == "/gt" and bag.dropped_scans == 5 + 1
    ours, theirs = bag.poses(), log.poses()[5:199]  # scans 5 to 198
    np.testing.assert_allclose(ours[1::2, :2], theirs[1::2, :2], atol=1e-9)  # 6, 8, ...
    t = np.array([s.timestamp for s in log.scans[5:199]])
    w_mid = (t[2:193:2] - t[1:192:2]) / (t[3:194:2] - t[1:192:2])  # 7 between 6 and 8, ...
    expected = theirs[1:192:2, :2] + w_mid[:, None] * (theirs[3:194:2, :2] - theirs[1:192:2, :2])
    np.testing.assert_allclose(ours[2:193:2, :2], expected, atol=1e-6)
    assert not np.allclose(ours[2:193:2, :2], theirs[2:193:2, :2], atol=1e-3)


def _ns_of(t: float) -> int:
    sec = math.floor(t)
    return sec * 10**9 + round((t - sec) * 1e9)


def test_the_pose_bag_holds_one_amcl_pose_per_scan(aces, tmp_path):
    from rosbags.highlevel import AnyReader

    log = read_carmen(aces)
    stamps = np.array([s.timestamp for s in log.scans])
    poses = log.poses()
    rng = np.random.default_rng(0)
    a = rng.normal(size=(len(poses), 3, 3))
    cov = a @ a.transpose(0, 2, 1)
    clouds = [poses[i] + rng.normal(0, 0.1, size=(4 + i % 3, 3)) for i in range(len(poses))]
    for ros2, name in ((False, "amcl.bag"), (True, "amcl2")):
        path = write_pose_bag(tmp_path / name, stamps, poses, cov, clouds, ros2=ros2)
        with AnyReader([path]) as reader:
            got = {"/amcl_pose": [], "/particlecloud": []}
            for c, ns, raw in reader.messages():
                got[c.topic].append((ns, reader.deserialize(raw, c.msgtype)))
        assert len(got["/amcl_pose"]) == len(poses) == len(got["/particlecloud"])
        for i, (ns, msg) in enumerate(got["/amcl_pose"]):
            assert msg.header.frame_id == "map" and abs(ns * 1e-9 - stamps[i]) < 1e-6
            q = msg.pose.pose.orientation
            assert (q.x, q.y) == (0.0, 0.0)
            assert wrap_angle(2 * math.atan2(q.z, q.w) - poses[i, 2]) == pytest.approx(0, abs=1e-9)
            assert msg.pose.pose.position.x == pytest.approx(poses[i, 0])
            full = msg.pose.covariance.reshape(6, 6)
            np.testing.assert_allclose(full[np.ix_([0, 1, 5], [0, 1, 5])], cov[i])
            assert full[2:5].sum() == 0 and full[:, 2:5].sum() == 0
        cloud = got["/particlecloud"][7][1]
        assert len(cloud.poses) == len(clouds[7]) and cloud.header.frame_id == "map"
    # Written again: the folder is replaced whole, nothing left beside it.
    write_pose_bag(tmp_path / "amcl2", stamps[:3], poses[:3], cov[:3], ros2=True)
    assert bag_topics(tmp_path / "amcl2") == {
        "/amcl_pose": ("geometry_msgs/msg/PoseWithCovarianceStamped", 3)
    }
    assert sorted(p.name for p in tmp_path.iterdir()) == ["amcl.bag", "amcl2"]
    # Laser poses (a mount 0.3 m ahead, turned 0.1 rad) are written as the base's.
    mount = np.array([0.3, 0.0, 0.1])
    path = write_pose_bag(
        tmp_path / "base.bag", stamps[:3], poses[:3], cov[:3], clouds[:3], laser_pose=mount
    )
    with AnyReader([path]) as reader:
        msgs = [(c.topic, reader.deserialize(raw, c.msgtype)) for c, _, raw in reader.messages()]
    base = [m.pose.pose for t, m in msgs if t == "/amcl_pose"][0]
    yaw = 2 * math.atan2(base.orientation.z, base.orientation.w)
    np.testing.assert_allclose(
        compose(np.array([base.position.x, base.position.y, yaw]), mount), poses[0], atol=1e-9
    )
    with pytest.raises(ShapeError, match=r"covariances: expected \(3, 3, 3\)"):
        write_pose_bag(tmp_path / "bad.bag", stamps[:3], poses[:3], cov[:2])
    with pytest.raises(ConfigError, match=r"path: a ROS 1 bag's name ends in \.bag"):
        write_pose_bag(tmp_path / "bad", stamps[:3], poses[:3], cov[:3])
    assert not (tmp_path / "bad.bag").exists()


def test_tum_trajectory_lines(tmp_path):
    poses = np.array([[1.0, 2.0, 0.0], [3.5, -1.25, math.pi / 2], [0.0, 0.0, -3.0]])
    stamps = np.array([0.5, 1234567890.123456789, 1234567891.0])
    path = write_tum(tmp_path / "traj.txt", stamps, poses)
    lines = path.read_text().splitlines()
    assert lines[0] == "# timestamp tx ty tz qx qy qz qw" and len(lines) == 4
    assert lines[1] == "0.500000000 1.000000000 2.000000000 0.0 0.0 0.0 0.000000000 1.000000000"
    table = np.loadtxt(path)
    assert table.shape == (3, 8)
    np.testing.assert_allclose(table[:, 1:3], poses[:, :2])
    np.testing.assert_allclose(table[:, 3:6], 0.0)
    np.testing.assert_allclose(2 * np.arctan2(table[:, 6], table[:, 7]), poses[:, 2], atol=1e-8)
    np.testing.assert_allclose(np.hypot(table[:, 6], table[:, 7]), 1.0, atol=1e-8)
    with pytest.raises(ShapeError, match=r"stamps: expected \(3,\)"):
        write_tum(tmp_path / "bad.txt", stamps[:2], poses)


def test_the_conversion_script(aces, tmp_path):
    out = tmp_path / "script2"
    path = os.pathsep.join([str(ROOT / "src"), *filter(None, [os.environ.get("PYTHONPATH")])])
    env = {**os.environ, "PYTHONPATH": path}
    run = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "carmen_to_bag.py"), str(aces), str(out), "--ros2"],
        capture_output=True,
        text=True,
        check=False,
        env=env,
    )
    assert run.returncode == 0, run.stderr
    assert "ROS 2 bag" in run.stdout and "/scan 200 x sensor_msgs/msg/LaserScan" in run.stdout
    assert len(read_bag(out, truth_topic=TRUTH).scans) == SCANS
    bad = subprocess.run(
        [
            sys.executable,
            str(ROOT / "scripts" / "carmen_to_bag.py"),
            str(tmp_path / "missing.log"),
            str(tmp_path / "x.bag"),
        ],
        capture_output=True,
        text=True,
        check=False,
        env=env,
    )
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "no such log" in bad.stderr


def test_read_robot_log_takes_a_log_or_a_bag(aces, aces_bag):
    """What a command calls with its flags: ``--log`` or ``--bag`` and the bag's options."""
    _same(read_robot_log(bag=aces_bag, truth_topic=TRUTH), read_robot_log(log=aces))
    with pytest.raises(ConfigError, match=r"^log, bag: expected one of"):
        read_robot_log(log=aces, bag=aces_bag)
    with pytest.raises(ConfigError, match=r"^log, bag: expected one of"):
        read_robot_log()
    with pytest.raises(ConfigError, match=r"^truth_topic: a bag's options"):
        read_robot_log(log=aces, truth_topic=TRUTH)
    with pytest.raises(ConfigError, match=r"^skip_bad_lines: a CARMEN log's option"):
        read_robot_log(bag=aces_bag, skip_bad_lines=True)
