"""ROS bags as robot logs, and localization results as bags (:mod:`rosbags`: no ROS needed).

Reading (:func:`read_bag`): a ROS 1 ``.bag`` file or a ROS 2 bag folder (SQLite ``.db3``
or ``.mcap`` storage) becomes a :class:`BagLog`, a :class:`~pfnets.io.carmen.CarmenLog`
whose scans, odometry and ground truth every command that reads a CARMEN log takes as it
is (``pfnets localize``, ``pfnets map build``, ``pfnets finetune``):

- scans: the ``sensor_msgs/msg/LaserScan`` topic (the bag's only one unless named);
- odometry: the ``nav_msgs/msg/Odometry`` topic (the bag's only one, the truth topic
  left out, unless named), or else the ``odom -> base`` transforms on ``/tf``;
- ground truth (optional, named): ``nav_msgs/msg/Odometry``, ``geometry_msgs/msg/
  PoseStamped`` or ``PoseWithCovarianceStamped``: the base frame's pose in the map frame;
- the laser's mounting pose in the base frame: the ``/tf_static`` transforms (a chain is
  composed) from the odometry's base frame (the Odometry's ``child_frame_id``) to the
  scans' ``header.frame_id``, or the ``laser_pose`` argument (x, y, yaw).

As in a CARMEN log, a scan's ``pose`` is the laser's pose (the truth, or the odometry
where there is no truth, composed with the mounting pose) and its ``odometry`` the
robot's (base frame) odometry. A scan takes the **last odometry at or before its
stamp** (header stamps, nanoseconds; no interpolation, as the CARMEN reader takes the
last ``ODOM`` line before a scan); the truth is **interpolated** at the scan's stamp
between the two truth messages around it (exact where a message has the scan's
stamp). Scans before the first odometry message, or outside the truth's time span,
are left out (:attr:`BagLog.dropped_scans`).

**Beams.** A LaserScan's beam i points at ``angle_min + i angle_increment`` in the
laser's frame. pfnets' :class:`~pfnets.io.carmen.LaserScan` holds beams in CARMEN's
order, **beam 0 the rightmost, angles ascending counter-clockwise**, which is ROS's
order for the usual ``angle_increment > 0``; a clockwise scan (``angle_increment < 0``)
or a laser mounted upside down (its z axis down in ``/tf_static``: its angles turn the
other way in the robot's frame) is reordered here, ranges and angles together. A reading
that is NaN, infinite, below ``range_min`` or above ``range_max`` is "no return" and reads
as ``range_max``, the scan's :attr:`~pfnets.io.carmen.LaserScan.max_range` (CARMEN's
saturation value: :meth:`~pfnets.io.carmen.CarmenLog.no_return` is ``range_max`` less
1 mm).

Writing: :func:`write_pose_bag` writes a run's estimates as ROS AMCL publishes them
(``/amcl_pose``, ``/particlecloud``); :func:`carmen_to_bag` converts a CARMEN log into a
bag that :func:`read_bag` reads back to the same scans, odometry and corrected poses.
Every bag is written atomically (a temporary name beside it, then a rename; a ROS 2
bag is a folder).
"""

from __future__ import annotations

import gzip
import math
import os
import shutil
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from pfnets.atomic import atomic_path
from pfnets.errors import ConfigError, LogFileError, ShapeError
from pfnets.geometry import compose, relative, robot_to_world, wrap_angle
from pfnets.io.carmen import CarmenLog, LaserScan, read_carmen
from pfnets.io.trajectory import quaternion_yaw, yaw_quaternion

__all__ = [
    "BagLog",
    "read_bag",
    "read_robot_log",
    "bag_topics",
    "write_pose_bag",
    "carmen_to_bag",
    "LASER_SCAN",
    "ODOMETRY",
    "TRUTH_TYPES",
]

LASER_SCAN = "sensor_msgs/msg/LaserScan"
ODOMETRY = "nav_msgs/msg/Odometry"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POSE_WITH_COVARIANCE = "geometry_msgs/msg/PoseWithCovarianceStamped"
POSE_ARRAY = "geometry_msgs/msg/PoseArray"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
#: The message types a ground-truth topic may have.
TRUTH_TYPES = (ODOMETRY, POSE_STAMPED, POSE_WITH_COVARIANCE)
TF, TF_STATIC = "/tf", "/tf_static"
# ROS 1 Noetic's typestore lacks tf2_msgs; this is its definition (md5 94810edd...).
_TF_MESSAGE_MSG = "geometry_msgs/TransformStamped[] transforms\n"
# A laser counts as level when its z axis is within ~8 degrees of the base's (or, upside
# down, of the opposite).
_LEVEL = 0.99
_STORAGES = ("sqlite3", "mcap")
_NS = 10**9


@dataclass
class BagLog(CarmenLog):
    """A bag read by :func:`read_bag`: a :class:`~pfnets.io.carmen.CarmenLog` (the scans,
    the odometry messages and their order) that has no re-anchoring ``ODOM`` lines and is
    :attr:`corrected` exactly when a truth topic was read.

    ``line`` (of a scan) and ``odometry_lines`` number the scan and odometry messages
    1, 2, ... in stamp order (an odometry message before a scan of the same stamp).

    Attributes (besides CarmenLog's):
        scan_topic, odom_topic: the topics read (``/tf`` when the odometry came from TF).
        truth_topic: the ground-truth topic, or None.
        base_frame: the robot frame the odometry moves.
        laser_pose: (3,) the laser's mounting pose in ``base_frame`` (x m, y m, yaw rad).
        dropped_scans: scans left out (before the first odometry, outside the truth's span).
    """

    scan_topic: str = ""
    odom_topic: str = ""
    truth_topic: str | None = None
    base_frame: str = "base_link"
    laser_pose: np.ndarray = field(default_factory=lambda: np.zeros(3))
    dropped_scans: int = 0

    @property
    def anchors(self) -> np.ndarray:
        """(M,) all False: a bag's odometry is never re-anchored."""
        return np.zeros(len(self.odometry), bool)

    @property
    def corrected(self) -> bool:
        """Whether the scans' poses are ground truth (a truth topic was read, or
        :meth:`~pfnets.io.carmen.CarmenLog.with_poses` says so)."""
        if self.relabelled is not None:
            return self.relabelled
        return self.truth_topic is not None and len(self.scans) > 1

    def head(self, n: int) -> BagLog:
        """The log up to its ``n``-th scan (:meth:`CarmenLog.head`), still a BagLog."""
        part = super().head(n)
        return replace(
            self,
            scans=part.scans,
            odometry=part.odometry,
            odometry_lines=part.odometry_lines,
            odometry_after_scan=part.odometry_after_scan,
        )


@dataclass(frozen=True)
class _Track:
    """Planar poses over time: one topic's (or one /tf pair's) messages."""

    name: str
    stamps: np.ndarray  # (M,) int64 ns, non-decreasing
    poses: np.ndarray  # (M, 3)
    frame: str  # the frame whose pose it is (Odometry's child_frame_id)


# ------------------------------------------------------------------------------ reading


def _frame(name: str) -> str:
    """A frame id without ROS 1's leading slash."""
    return name.lstrip("/")


def _ns(header: Any) -> int:
    return int(header.stamp.sec) * _NS + int(header.stamp.nanosec)


def _seconds(ns: int | np.integer) -> float:
    return int(ns) // _NS + (int(ns) % _NS) * 1e-9


def _to_ns(t: float) -> int:
    """Seconds to integer nanoseconds (the whole seconds kept exact)."""
    sec = math.floor(t)
    return int(sec) * _NS + round((t - sec) * 1e9)


def _pose2d(pose: Any) -> tuple[float, float, float]:
    """(x, y, yaw) of a geometry_msgs Pose."""
    q = pose.orientation
    return float(pose.position.x), float(pose.position.y), quaternion_yaw(q.x, q.y, q.z, q.w)


def _matrix(transform: Any) -> np.ndarray:
    """The 4 x 4 homogeneous matrix of a geometry_msgs Transform."""
    q = np.array(
        [transform.rotation.x, transform.rotation.y, transform.rotation.z, transform.rotation.w],
        np.float64,
    )
    x, y, z, w = q / (np.linalg.norm(q) or 1.0)
    out = np.eye(4)
    out[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    t = transform.translation
    out[:3, 3] = [t.x, t.y, t.z]
    return out


def _listing(names: Sequence[str], limit: int = 12) -> str:
    names = sorted(names)
    more = f" and {len(names) - limit} more" if len(names) > limit else ""
    return f"{names[:limit]}{more}"


@contextmanager
def _open_reader(path: Path) -> Iterator[Any]:
    """An open rosbags AnyReader of the bag ``path`` (a ROS 2 bag's .db3 / .mcap file
    stands for its folder); unreadable bags are LogFileErrors."""
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.rosbag1 import ReaderError as Reader1Error
    from rosbags.rosbag2 import ReaderError as Reader2Error
    from rosbags.typesys import Stores, get_typestore

    if not path.exists():
        raise LogFileError(f"{path}: no such bag (a ROS 1 .bag file or a ROS 2 bag folder)")
    bag = path.parent if path.is_file() and path.suffix in (".db3", ".mcap") else path
    try:
        reader = AnyReader([bag], default_typestore=get_typestore(Stores.LATEST))
        reader.open()
    except (AnyReaderError, Reader1Error, Reader2Error) as e:
        raise LogFileError(f"{path}: cannot read the bag ({e})") from None
    try:
        yield reader
    finally:
        reader.close()


def bag_topics(path: str | Path) -> dict[str, tuple[str | None, int]]:
    """{topic: (message type, message count)} of the bag ``path``."""
    with _open_reader(Path(path)) as reader:
        return {name: (info.msgtype, info.msgcount) for name, info in reader.topics.items()}


def _choose(
    path: Path,
    types: dict[str, str | None],
    wanted: Sequence[str],
    given: str | None,
    name: str,
    exclude: str | None = None,
) -> str | None:
    """The topic of type(s) ``wanted`` to read: ``given`` (checked), else the bag's only
    one (``exclude`` left out); None when there is none. ``name`` is the argument."""
    kinds = " or ".join(wanted)
    found = sorted(t for t, m in types.items() if m in wanted and t != exclude)
    if given is not None:
        if given not in types:
            raise ConfigError(f"{name}: {path} has no topic {given!r}; its {kinds} topics: {found}")
        if types[given] not in wanted:
            raise ConfigError(f"{name}: {given} in {path} is a {types[given]}; expected {kinds}")
        return given
    if len(found) > 1:
        raise ConfigError(
            f"{name}: {path} has {len(found)} {kinds} topics {found}; name the one to read"
        )
    return found[0] if found else None


def _topics(
    path: Path, reader: Any, scan: str | None, odom: str | None, truth: str | None
) -> tuple[str, str | None, str | None]:
    """(scan topic, odometry topic or None for /tf, truth topic or None), checked: each
    exists, has its type and holds messages."""
    types = {name: info.msgtype for name, info in reader.topics.items()}
    counts = {name: info.msgcount for name, info in reader.topics.items()}
    scan_topic = _choose(path, types, (LASER_SCAN,), scan, "scan_topic")
    if scan_topic is None:
        raise LogFileError(f"{path}: no {LASER_SCAN} topic (topics: {_listing(list(types))})")
    truth_topic = None if truth is None else _choose(path, types, TRUTH_TYPES, truth, "truth_topic")
    odom_topic = _choose(path, types, (ODOMETRY,), odom, "odom_topic", exclude=truth_topic)
    if odom_topic is None and not counts.get(TF):
        raise LogFileError(
            f"{path}: no odometry: no {ODOMETRY} topic and no {TF} transforms "
            f"(topics: {_listing(list(types))})"
        )
    for topic in (scan_topic, odom_topic, truth_topic):
        if topic is not None and not counts[topic]:
            raise LogFileError(f"{path}: topic {topic} has no messages")
    return scan_topic, odom_topic, truth_topic


def _messages(path: Path, reader: Any, topics: set[str]) -> dict[str, list[Any]]:
    """The messages of ``topics``, deserialized, each topic's in the bag's order."""
    from rosbags.highlevel import AnyReaderError

    out: dict[str, list[Any]] = {t: [] for t in topics}
    connections = [c for c in reader.connections if c.topic in topics]
    for connection, _, raw in reader.messages(connections=connections):
        try:
            out[connection.topic].append(reader.deserialize(raw, connection.msgtype))
        except AnyReaderError as e:
            raise LogFileError(
                f"{path}: topic {connection.topic}: cannot decode a {connection.msgtype} ({e})"
            ) from None
    return out


def _check_clock(path: Path, topic: str, stamps: np.ndarray) -> None:
    back = np.flatnonzero(np.diff(stamps) < 0)
    if back.size:
        i = int(back[0]) + 1
        raise LogFileError(
            f"{path}: topic {topic}: the clock jumps back at message {i + 1} of {len(stamps)} "
            f"(stamp {_seconds(stamps[i]):.9f} s after {_seconds(stamps[i - 1]):.9f} s)"
        )


def _pose_track(path: Path, topic: str, msgs: list[Any]) -> _Track:
    """The poses of an Odometry, PoseStamped or PoseWithCovarianceStamped topic."""
    stamps = np.array([_ns(m.header) for m in msgs], np.int64)
    _check_clock(path, topic, stamps)
    poses = [_pose2d(m.pose.pose if hasattr(m.pose, "pose") else m.pose) for m in msgs]
    frame = _frame(getattr(msgs[0], "child_frame_id", "") or "")
    return _Track(topic, stamps, np.array(poses, np.float64).reshape(-1, 3), frame)


def _tf_track(path: Path, msgs: list[Any], odom_frame: str, base_frame: str | None) -> _Track:
    """The odometry of the ``odom_frame -> base_frame`` transforms on /tf (``base_frame``
    None: the one frame /tf moves from ``odom_frame``)."""
    rows = [
        (_frame(t.header.frame_id), _frame(t.child_frame_id), t) for m in msgs for t in m.transforms
    ]
    if base_frame is None:
        children = sorted({c for p, c, _ in rows if p == odom_frame})
        if len(children) > 1:
            raise ConfigError(
                f"base_frame: {path}: {TF} moves {children} from {odom_frame!r}; name one"
            )
        base_frame = children[0] if children else "base_link"
    picked = [t for p, c, t in rows if p == odom_frame and c == _frame(base_frame)]
    if not picked:
        pairs = sorted({f"{p} -> {c}" for p, c, _ in rows})
        raise LogFileError(
            f"{path}: no odometry: no {ODOMETRY} topic and no {odom_frame} -> {base_frame} "
            f"transforms on {TF} (it has {_listing(pairs)})"
        )
    name = f"{TF} ({odom_frame} -> {base_frame})"
    stamps = np.array([_ns(t.header) for t in picked], np.int64)
    _check_clock(path, name, stamps)
    poses = []
    for t in picked:
        m = _matrix(t.transform)
        poses.append((m[0, 3], m[1, 3], math.atan2(m[1, 0], m[0, 0])))
    return _Track(TF, stamps, np.array(poses, np.float64), _frame(base_frame))


def _mount(
    path: Path, links: dict[str, tuple[str, np.ndarray]], base: str, laser: str
) -> tuple[np.ndarray, bool]:
    """(the laser's planar pose in ``base``, whether it is upside down) from the static
    transforms ``links`` (child: (parent, 4 x 4 pose of the child in the parent))."""
    chain, frame, seen = np.eye(4), laser, set()
    while frame != base:
        if frame not in links or frame in seen:
            raise ConfigError(
                f"laser_pose: {path} has no {TF_STATIC} transforms from {base!r} to the "
                f"scans' frame {laser!r}; expected them, or the laser's mounting pose "
                f"(x, y, yaw) given"
            )
        seen.add(frame)
        frame, step = links[frame]
        chain = step @ chain
    rot = chain[:3, :3]
    if abs(rot[2, 2]) < _LEVEL:
        raise LogFileError(
            f"{path}: {TF_STATIC}: the laser frame {laser!r} is tilted against {base!r} "
            f"(its z axis at {math.degrees(math.acos(min(1.0, abs(rot[2, 2])))):.0f} "
            f"degrees); expected a planar laser, level or upside down"
        )
    yaw = math.atan2(rot[1, 0], rot[0, 0])
    return np.array([chain[0, 3], chain[1, 3], yaw]), bool(rot[2, 2] < 0)


def _static_links(msgs: list[Any]) -> dict[str, tuple[str, np.ndarray]]:
    links: dict[str, tuple[str, np.ndarray]] = {}
    for m in msgs:
        for t in m.transforms:
            links[_frame(t.child_frame_id)] = (_frame(t.header.frame_id), _matrix(t.transform))
    return links


def _check_pose(name: str, value: ArrayLike) -> np.ndarray:
    pose = np.asarray(value, np.float64).reshape(-1)
    if pose.shape != (3,) or not np.isfinite(pose).all():
        raise ConfigError(f"{name}: expected (x, y, yaw), 3 finite numbers, got {value!r}")
    return pose


def read_bag(
    path: str | Path,
    scan_topic: str | None = None,
    odom_topic: str | None = None,
    truth_topic: str | None = None,
    laser_pose: ArrayLike | None = None,
    *,
    base_frame: str | None = None,
    odom_frame: str = "odom",
) -> BagLog:
    """Read a ROS 1 ``.bag`` or a ROS 2 bag folder (``.db3`` or ``.mcap``) as a log.

    Args:
        path: the bag (a ROS 2 bag's folder, or its .db3 / .mcap file).
        scan_topic, odom_topic: the LaserScan and Odometry topics; None: the bag's only
            one (the truth topic is not an odometry candidate). Without an Odometry
            topic the odometry is ``odom_frame -> base_frame`` on ``/tf``.
        truth_topic: a ground-truth topic (Odometry, PoseStamped or
            PoseWithCovarianceStamped: the base frame in the map); None: no truth.
        laser_pose: the laser's mounting pose (x m, y m, yaw rad) in the base frame;
            None: from ``/tf_static``.
        base_frame: the robot frame of ``/tf`` odometry (None: the one frame /tf moves
            from ``odom_frame``); an Odometry topic names its own (``child_frame_id``).

    Raises :class:`~pfnets.errors.ConfigError` (naming the argument: ``scan_topic``, ...)
    for a topic that is missing, of another type, or not the only candidate, and
    :class:`~pfnets.errors.LogFileError` (naming the bag and the topic) for an unreadable
    bag, no scan or odometry topic, an empty topic, stamps going backwards, or no scan
    with odometry (and truth) around it.
    """
    path = Path(path)
    mount = None if laser_pose is None else _check_pose("laser_pose", laser_pose)
    with _open_reader(path) as reader:
        scan_t, odom_t, truth_t = _topics(path, reader, scan_topic, odom_topic, truth_topic)
        wanted = {scan_t, odom_t or TF, TF_STATIC} | ({truth_t} if truth_t else set())
        msgs = _messages(path, reader, wanted & set(reader.topics))
    if odom_t is None:
        odometry = _tf_track(path, msgs[TF], _frame(odom_frame), base_frame)
    else:
        odometry = _pose_track(path, odom_t, msgs[odom_t])
    base = odometry.frame or _frame(base_frame or "base_link")
    frames = sorted({_frame(m.header.frame_id) for m in msgs[scan_t]})
    if len(frames) > 1:
        raise LogFileError(
            f"{path}: topic {scan_t}: scans in {len(frames)} frames {frames}; "
            f"expected one laser frame"
        )
    mirrored = False
    if mount is None:
        mount, mirrored = _mount(path, _static_links(msgs.get(TF_STATIC, [])), base, frames[0])
    truth = None if truth_t is None else _pose_track(path, truth_t, msgs[truth_t])
    log = _assemble(path, scan_t, msgs[scan_t], odometry, truth, mount, mirrored)
    log.base_frame = base
    return log


def read_robot_log(
    log: str | Path | None = None,
    bag: str | Path | None = None,
    *,
    skip_bad_lines: bool = False,
    scan_topic: str | None = None,
    odom_topic: str | None = None,
    truth_topic: str | None = None,
    laser_pose: ArrayLike | None = None,
) -> CarmenLog:
    """A CARMEN ``log`` (:func:`~pfnets.io.carmen.read_carmen`) or a ROS ``bag``
    (:func:`read_bag`, with the topics and the laser pose): exactly one of the two. The
    bag's options with a CARMEN log, or ``skip_bad_lines`` with a bag, are refused."""
    options = {
        "scan_topic": scan_topic,
        "odom_topic": odom_topic,
        "truth_topic": truth_topic,
        "laser_pose": laser_pose,
    }
    given = [k for k, v in options.items() if v is not None]
    if log is not None and bag is None:
        if given:
            raise ConfigError(f"{', '.join(given)}: a bag's options; a CARMEN log has no topics")
        return read_carmen(log, skip_bad_lines=skip_bad_lines)
    if bag is not None and log is None:
        if skip_bad_lines:
            raise ConfigError("skip_bad_lines: a CARMEN log's option; a bag has no lines")
        return read_bag(bag, scan_topic, odom_topic, truth_topic, laser_pose)
    raise ConfigError("log, bag: expected one of a CARMEN log and a ROS bag")


def _interpolate(track: _Track, stamps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(poses (N, 3) of ``track`` at ``stamps``, linear in x, y and the yaw's shortest
    turn; (N,) whether each stamp lies in the track's span)."""
    t = track.stamps
    after = np.searchsorted(t, stamps, side="right")
    lo = np.clip(after - 1, 0, len(t) - 1)
    hi = np.clip(after, 0, len(t) - 1)
    gap = (t[hi] - t[lo]).astype(np.float64)
    w = np.where(gap > 0, (stamps - t[lo]) / np.where(gap > 0, gap, 1.0), 0.0)
    a, b = track.poses[lo], track.poses[hi]
    out = a + w[:, None] * (b - a)
    out[:, 2] = wrap_angle(a[:, 2] + w * wrap_angle(b[:, 2] - a[:, 2]))
    return out, (stamps >= t[0]) & (stamps <= t[-1])


def _scan_arrays(msg: Any, mirrored: bool) -> tuple[np.ndarray, np.ndarray]:
    """(ranges, angles) of a LaserScan in pfnets' order (beam 0 rightmost, angles
    ascending); readings outside [range_min, range_max] or not finite at range_max."""
    ranges = np.asarray(msg.ranges, np.float64)
    angles = float(msg.angle_min) + float(msg.angle_increment) * np.arange(len(ranges))
    valid = np.isfinite(ranges) & (ranges >= msg.range_min) & (ranges <= msg.range_max)
    ranges = np.where(valid, ranges, float(msg.range_max))
    if mirrored:
        angles = -angles
    if len(angles) > 1 and angles[1] < angles[0]:
        ranges, angles = ranges[::-1].copy(), angles[::-1].copy()
    return ranges, angles


def _check_scan(path: Path, topic: str, index: int, msg: Any) -> None:
    n = len(msg.ranges)
    limits = (msg.range_max, msg.angle_min, msg.angle_increment)
    if (
        n < 1
        or not all(math.isfinite(v) for v in limits)
        or not msg.range_max > 0
        or (n > 1 and msg.angle_increment == 0)
    ):
        raise LogFileError(
            f"{path}: topic {topic}: message {index + 1}: expected >= 1 beams, a finite "
            f"range_max > 0 and a finite, non-zero angle_increment; got {n} beams, "
            f"range_max {msg.range_max}, angle_increment {msg.angle_increment}"
        )


def _assemble(
    path: Path,
    topic: str,
    scans: list[Any],
    odometry: _Track,
    truth: _Track | None,
    mount: np.ndarray,
    mirrored: bool,
) -> BagLog:
    """The BagLog of ``scans`` with the odometry at or before each and the truth at each."""
    stamps = np.array([_ns(m.header) for m in scans], np.int64)
    _check_clock(path, topic, stamps)
    count = np.searchsorted(odometry.stamps, stamps, side="right")  # odometry at or before
    keep = count > 0
    base = odometry.poses[np.maximum(count - 1, 0)]
    if truth is not None:
        base, inside = _interpolate(truth, stamps)
        keep &= inside
    if not keep.any():
        what = f"odometry on {odometry.name} at or before it" + (
            f" and truth on {truth.name} around it" if truth is not None else ""
        )
        raise LogFileError(
            f"{path}: no scan on {topic} has {what} (scans {_seconds(stamps[0]):.3f}-"
            f"{_seconds(stamps[-1]):.3f} s, odometry from {_seconds(odometry.stamps[0]):.3f} s)"
        )
    kept = np.flatnonzero(keep)
    lines = count[kept] + np.arange(len(kept)) + 1
    laser = compose(base[kept], np.broadcast_to(mount, (len(kept), 3)))
    out = []
    for j, i in enumerate(kept):
        _check_scan(path, topic, int(i), scans[i])
        ranges, angles = _scan_arrays(scans[i], mirrored)
        out.append(
            LaserScan(
                ranges,
                angles,
                laser[j],
                odometry.poses[count[i] - 1].copy(),
                _seconds(stamps[i]),
                int(lines[j]),
                float(scans[i].range_max),
            )
        )
    before = np.searchsorted(stamps[kept], odometry.stamps, side="left")  # scans before
    return BagLog(
        path=path,
        scans=out,
        odometry=odometry.poses,
        odometry_lines=np.arange(len(odometry.stamps)) + before + 1,
        odometry_after_scan=np.zeros(len(odometry.stamps), bool),
        scan_topic=topic,
        odom_topic=odometry.name,
        truth_topic=None if truth is None else truth.name,
        laser_pose=mount,
        dropped_scans=int(len(scans) - len(kept)),
    )


# ------------------------------------------------------------------------------ writing


class _Writer:
    """One bag being written, with the messages pfnets writes: ROS 1 (Noetic's message
    definitions, ROS 1 serialization) or ROS 2 (Humble's, CDR; metadata version 8)."""

    def __init__(self, path: Path, ros2: bool, storage: str = "sqlite3") -> None:
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        self.ros2 = ros2
        self.bag: Any
        if ros2:
            from rosbags.rosbag2 import StoragePlugin, Writer

            plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
            self.store = get_typestore(Stores.ROS2_HUMBLE)
            self.bag = Writer(path, version=8, storage_plugin=plugin)
        else:
            from rosbags.rosbag1 import Writer as Writer1

            self.store = get_typestore(Stores.ROS1_NOETIC)
            self.store.register(get_types_from_msg(_TF_MESSAGE_MSG, TF_MESSAGE))
            self.bag = Writer1(path)
        self.types = self.store.types
        self.connections: dict[str, Any] = {}

    def __enter__(self) -> _Writer:
        self.bag.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        self.bag.__exit__(*exc)

    def write(self, topic: str, msgtype: str, ns: int, msg: Any, latched: bool = False) -> None:
        """Write ``msg`` on ``topic`` at bag time ``ns``."""
        connection = self.connections.get(topic)
        if connection is None:
            extra = {"latching": 1} if latched and not self.ros2 else {}
            connection = self.bag.add_connection(topic, msgtype, typestore=self.store, **extra)
            self.connections[topic] = connection
        if self.ros2:
            data = self.store.serialize_cdr(msg, msgtype)
        else:
            data = self.store.serialize_ros1(msg, msgtype)
        self.bag.write(connection, ns, data)

    # The messages, built from the bag's own message classes.
    def header(self, ns: int, frame: str) -> Any:
        stamp = self.types["builtin_interfaces/msg/Time"](sec=ns // _NS, nanosec=ns % _NS)
        kind = self.types["std_msgs/msg/Header"]
        return kind(stamp=stamp, frame_id=frame) if self.ros2 else kind(0, stamp, frame)

    def pose(self, pose: ArrayLike) -> Any:
        x, y, yaw = (float(v) for v in np.asarray(pose, np.float64).reshape(3))
        qx, qy, qz, qw = yaw_quaternion(yaw)
        return self.types["geometry_msgs/msg/Pose"](
            position=self.types["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
            orientation=self.types["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
        )

    def with_covariance(self, pose: ArrayLike, covariance: np.ndarray | None = None) -> Any:
        """A PoseWithCovariance: ``covariance`` (3, 3) over x, y, yaw goes into the 6 x 6
        row-major (x, y, z, roll, pitch, yaw) matrix, the rest zero."""
        full = np.zeros((6, 6))
        if covariance is not None:
            full[np.ix_([0, 1, 5], [0, 1, 5])] = covariance
        kind = self.types["geometry_msgs/msg/PoseWithCovariance"]
        return kind(pose=self.pose(pose), covariance=full.reshape(36))

    def odometry(self, ns: int, frame: str, child: str, pose: ArrayLike) -> Any:
        t = self.types
        zero = t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
        twist = t["geometry_msgs/msg/TwistWithCovariance"](
            twist=t["geometry_msgs/msg/Twist"](linear=zero, angular=zero), covariance=np.zeros(36)
        )
        return t[ODOMETRY](
            header=self.header(ns, frame),
            child_frame_id=child,
            pose=self.with_covariance(pose),
            twist=twist,
        )

    def transforms(self, ns: int, links: Sequence[tuple[str, str, ArrayLike]]) -> Any:
        """A TFMessage of planar ``(parent, child, (x, y, yaw))`` transforms."""
        t = self.types
        out = []
        for parent, child, pose in links:
            p = self.pose(pose)
            move = t["geometry_msgs/msg/Vector3"](x=p.position.x, y=p.position.y, z=0.0)
            out.append(
                t["geometry_msgs/msg/TransformStamped"](
                    header=self.header(ns, parent),
                    child_frame_id=child,
                    transform=t["geometry_msgs/msg/Transform"](
                        translation=move, rotation=p.orientation
                    ),
                )
            )
        return t[TF_MESSAGE](transforms=out)

    def laser_scan(
        self, ns: int, frame: str, angles: np.ndarray, ranges: np.ndarray, range_max: float
    ) -> Any:
        """A LaserScan of evenly spaced ``angles`` (range_min 0)."""
        n = len(angles)
        step = float(angles[-1] - angles[0]) / (n - 1) if n > 1 else 0.0
        return self.types[LASER_SCAN](
            header=self.header(ns, frame),
            angle_min=float(angles[0]),
            angle_max=float(angles[-1]),
            angle_increment=step,
            time_increment=0.0,
            scan_time=0.0,
            range_min=0.0,
            range_max=float(range_max),
            ranges=np.asarray(ranges, np.float32),
            intensities=np.zeros(0, np.float32),
        )


def _bag_path(path: str | Path, ros2: bool, storage: str) -> Path:
    path = Path(path)
    if storage not in _STORAGES:
        raise ConfigError(f"storage: expected one of {list(_STORAGES)}, got {storage!r}")
    if not ros2 and path.suffix != ".bag":
        raise ConfigError(f"path: a ROS 1 bag's name ends in .bag, got {path}")
    if ros2 and path.suffix == ".bag":
        raise ConfigError(f"path: a ROS 2 bag is a folder; its name must not end in .bag ({path})")
    return path


@contextmanager
def _atomic_bag(path: Path, ros2: bool) -> Iterator[Path]:
    """A temporary path to write the bag ``path`` at; on success it replaces ``path``. A
    ROS 1 bag is a file (:func:`~pfnets.atomic.atomic_path`); a ROS 2 bag is a folder,
    written inside a temporary folder beside ``path`` (so that its files take their final
    names) and moved into place, an older bag of that name moved aside first and then
    removed."""
    if not ros2:
        with atomic_path(path) as tmp:
            tmp.unlink(missing_ok=True)
            yield tmp
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    work = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    old = path.with_name(f".{path.name}.old-{os.getpid()}")
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir()
    try:
        yield work / path.name
        moved = path.exists() or path.is_symlink()
        if moved:
            os.replace(path, old)
        try:
            os.replace(work / path.name, path)
        except OSError:
            if moved:
                os.replace(old, path)
            raise
        if moved and old.is_dir() and not old.is_symlink():
            shutil.rmtree(old)
        elif moved:
            old.unlink()
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _stamps_ns(stamps: ArrayLike, n: int) -> list[int]:
    t = np.asarray(stamps, np.float64)
    if t.shape != (n,):
        raise ShapeError(f"stamps: expected ({n},) for {n} poses, got {t.shape}")
    if not np.isfinite(t).all() or (n and t.min() < 0) or (np.diff(t) < 0).any():
        raise ConfigError("stamps: expected finite, non-decreasing seconds >= 0")
    return [_to_ns(float(v)) for v in t]


def write_pose_bag(
    path: str | Path,
    stamps: ArrayLike,
    poses: ArrayLike,
    covariances: ArrayLike,
    particles: Sequence[ArrayLike] | None = None,
    frame_id: str = "map",
    ros2: bool = False,
    *,
    storage: str = "sqlite3",
    laser_pose: ArrayLike | None = None,
) -> Path:
    """Write a run's estimates as ROS AMCL publishes them; returns the bag's path.

    One ``geometry_msgs/msg/PoseWithCovarianceStamped`` on ``/amcl_pose`` per estimate
    (``covariances`` (N, 3, 3) over x, y, yaw placed in the 6 x 6 row-major covariance at
    rows and columns 0, 1 and 5) and, with ``particles`` (N arrays (K, 3); K may change),
    a ``geometry_msgs/msg/PoseArray`` on ``/particlecloud``; each in ``frame_id``, stamped
    (header and bag time) at ``stamps`` (N,) seconds, orientations the yaw about +z.

    ``ros2``: a ROS 2 bag folder (``storage`` ``sqlite3`` or ``mcap``) instead of a ROS 1
    ``.bag`` file. ``laser_pose`` (x, y, yaw; :attr:`BagLog.laser_pose`): the poses and
    particles are the laser's (as ``pfnets localize``'s estimates: a scan's pose is the
    laser's) and are written as the base frame's, as AMCL's are (the covariances as they
    are). Written atomically.
    """
    path = _bag_path(path, ros2, storage)
    p = np.asarray(poses, np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ShapeError(f"poses: expected (N, 3), got {p.shape}")
    cov = np.asarray(covariances, np.float64)
    if cov.shape != (len(p), 3, 3):
        raise ShapeError(f"covariances: expected ({len(p)}, 3, 3), got {cov.shape}")
    ns = _stamps_ns(stamps, len(p))
    clouds = None if particles is None else [np.asarray(c, np.float64) for c in particles]
    if clouds is not None and (
        len(clouds) != len(p) or any(c.ndim != 2 or c.shape[1] != 3 for c in clouds)
    ):
        raise ShapeError(
            f"particles: expected {len(p)} arrays (K, 3), got {[c.shape for c in clouds][:3]}..."
        )
    if laser_pose is not None:  # laser pose (+) unmount = base pose
        unmount = relative(_check_pose("laser_pose", laser_pose), np.zeros(3))
        p = compose(p, np.broadcast_to(unmount, p.shape))
        clouds = clouds and [compose(c, np.broadcast_to(unmount, c.shape)) for c in clouds]
    with _atomic_bag(path, ros2) as tmp, _Writer(tmp, ros2, storage) as w:
        for i, t in enumerate(ns):
            msg = w.types[POSE_WITH_COVARIANCE](
                header=w.header(t, frame_id), pose=w.with_covariance(p[i], cov[i])
            )
            w.write("/amcl_pose", POSE_WITH_COVARIANCE, t, msg)
            if clouds is not None:
                cloud = w.types[POSE_ARRAY](
                    header=w.header(t, frame_id), poses=[w.pose(q) for q in clouds[i]]
                )
                w.write("/particlecloud", POSE_ARRAY, t, cloud)
    return path


# ------------------------------------------------------------------- CARMEN to a bag


def _carmen_extras(path: Path, odometry_lines: np.ndarray) -> tuple[float, np.ndarray]:
    """(the log's ``robot_frontlaser_offset`` PARAM, metres, 0 if none; (M,) the timestamp
    of each ``ODOM`` line of ``odometry_lines``), read from the file (read_carmen keeps
    neither)."""
    wanted = {int(v): i for i, v in enumerate(odometry_lines)}
    stamps = np.zeros(len(odometry_lines))
    offset = 0.0
    with path.open("rb") as probe:
        opener = gzip.open if probe.read(2) == b"\x1f\x8b" else open
    # Opened as read_carmen opens it, so that the lines are numbered the same.
    with opener(path, "rt", encoding="ascii", errors="replace") as f:
        for number, text in enumerate(f, 1):
            if number in wanted:
                stamps[wanted[number]] = float(text.split()[7])
            elif text.startswith("PARAM robot_frontlaser_offset"):
                try:
                    offset = float(text.split()[2])
                except (IndexError, ValueError):
                    raise LogFileError(f"{path}:{number}: bad robot_frontlaser_offset") from None
    return offset, stamps


def _raw_odometry(log: CarmenLog) -> np.ndarray:
    """(M, 3) the raw odometry after each ``ODOM`` line, chained as
    :meth:`~pfnets.io.carmen.CarmenLog.odometry_at_scans` chains it (re-anchoring jumps
    skipped) and started at the first scan's odometry: at each scan's last ``ODOM`` line,
    that method's value."""
    odom = log.odometry
    steps = relative(odom[:-1], odom[1:])
    steps[log.anchors[1:]] = 0.0
    heading = odom[0, 2] + np.concatenate([[0.0], np.cumsum(steps[:, 2])])
    moves = robot_to_world(steps, heading[:-1])[:, :2]
    chain = np.empty_like(odom)
    chain[:, :2] = odom[0, :2] + np.concatenate([np.zeros((1, 2)), np.cumsum(moves, 0)])
    chain[:, 2] = wrap_angle(heading)
    first = max(int(np.searchsorted(log.odometry_lines, log.scans[0].line)) - 1, 0)
    motions = relative(chain[first], chain)
    return compose(np.broadcast_to(log.scans[0].odometry, motions.shape), motions)


def _log_events(log: CarmenLog, odometry_stamps: np.ndarray) -> list[tuple[int, int, int]]:
    """(kind, index, stamp ns) of the log's messages in file order: kind 0 an ``ODOM``
    line (re-anchoring ones left out: they are not odometry), 1 a scan. A stamp that is
    not after the one before (Radish's re-anchoring lines are stamped 0, MIT CSAIL's
    timestamps have 6 digits) is raised to it, plus 1 ns for odometry right after a scan,
    so that the stamps keep the file's order and the reader's "odometry at or before the
    scan" finds the ``ODOM`` line before it."""
    anchors = log.anchors
    items = [(int(line), 0, j) for j, line in enumerate(log.odometry_lines) if not anchors[j]]
    items += [(s.line, 1, i) for i, s in enumerate(log.scans)]
    events: list[tuple[int, int, int]] = []
    for line, kind, i in sorted(items):
        t = _to_ns(float(odometry_stamps[i] if kind == 0 else log.scans[i].timestamp))
        if events:
            last_kind, _, last = events[-1]
            t = max(t, last + (1 if last_kind == 1 and kind == 0 else 0))
        elif t < 0:
            raise LogFileError(f"{log.path}:{line}: timestamp {_seconds(t)} s; a bag's start at 0")
        events.append((kind, i, t))
    return events


def carmen_to_bag(
    log_path: str | Path,
    bag_path: str | Path,
    ros2: bool = False,
    *,
    storage: str = "sqlite3",
    skip_bad_lines: bool = False,
) -> Path:
    """Convert a CARMEN log into a bag that :func:`read_bag` reads back to the same scans
    (ranges to float32, angles to float32 ``angle_min`` and ``angle_increment``), raw
    odometry (:meth:`~pfnets.io.carmen.CarmenLog.odometry_at_scans`) and corrected poses.

    Topics: ``/scan`` (``sensor_msgs/msg/LaserScan``, frame ``laser``, range_max the
    scan's maximum or the log's largest reading, range_min 0), ``/odom``
    (``nav_msgs/msg/Odometry``, ``odom -> base_link``: the raw odometry of every ``ODOM``
    line but the re-anchoring ones, chained as the CARMEN reader chains it), in a corrected
    log ``/ground_truth`` (``nav_msgs/msg/Odometry``, ``map -> base_link``, one per scan)
    and ``/tf_static`` (``base_link -> laser``: the log's ``robot_frontlaser_offset``
    ahead, 0 if it has none; a scan's pose is the laser's, so the truth is that pose less
    the offset). Stamps: the log's timestamps, kept in the file's order (see
    ``_log_events``). Returns the bag's path; ``ros2`` / ``storage`` as in
    :func:`write_pose_bag`.
    """
    path = _bag_path(bag_path, ros2, storage)
    log = read_carmen(log_path, skip_bad_lines=skip_bad_lines)
    if not log.scans or not len(log.odometry):
        raise LogFileError(
            f"{log.path}: needs ODOM and laser lines, got "
            f"{len(log.odometry)} ODOM and {len(log.scans)} scans"
        )
    offset, odometry_stamps = _carmen_extras(log.path, log.odometry_lines)
    mount = np.array([offset, 0.0, 0.0])
    unmount = relative(mount, np.zeros(3))  # laser pose (+) unmount = base pose
    odometry, events = _raw_odometry(log), _log_events(log, odometry_stamps)
    log_max = log.max_reading()
    with _atomic_bag(path, ros2) as tmp, _Writer(tmp, ros2, storage) as w:
        start = events[0][2]
        tf = w.transforms(start, [("base_link", "laser", mount)])
        w.write(TF_STATIC, TF_MESSAGE, start, tf, latched=True)
        for kind, i, t in events:
            if kind == 0:
                w.write("/odom", ODOMETRY, t, w.odometry(t, "odom", "base_link", odometry[i]))
                continue
            scan = log.scans[i]
            if len(scan.angles) > 1 and np.ptp(np.diff(scan.angles)) > 1e-9:
                raise LogFileError(
                    f"{log.path}:{scan.line}: beams not evenly spaced; a LaserScan cannot hold them"
                )
            msg = w.laser_scan(t, "laser", scan.angles, scan.ranges, scan.max_range or log_max)
            w.write("/scan", LASER_SCAN, t, msg)
            if log.corrected:
                truth = compose(scan.pose, unmount)
                w.write("/ground_truth", ODOMETRY, t, w.odometry(t, "map", "base_link", truth))
    return path
