"""CARMEN robot logs: odometry and planar laser scans (plain text or gzip).

The lines read (one message per line, fields separated by blanks):

- ``ODOM x y theta tv rv accel timestamp host logger_timestamp``: wheel odometry,
  metres and radians.
- ``FLASER n r_1 .. r_n x y theta odom_x odom_y odom_theta timestamp host
  logger_timestamp``: a front scan of ``n`` ranges (metres) spread evenly from -90
  to +90 degrees (beam 0 on the right), the laser's pose and the odometry at the scan.
- ``ROBOTLASER1 type start_angle fov resolution max_range accuracy remission_mode
  n r_1 .. r_n m e_1 .. e_m laser_x laser_y laser_theta robot_x robot_y robot_theta
  tv rv forward_safety side_safety turn_axis timestamp host logger_timestamp``:
  a scan with its own angles (beam i at ``start_angle + i resolution``).

Every other message (``PARAM``, ``SYNC``, ``NEFF``, ``RLASER``, ``TRUEPOS``, ``#``
comments, ...) is skipped. A malformed line is a :class:`~pfnets.errors.LogFileError`
naming the file and line number, or, with ``skip_bad_lines``, counted and skipped.

Pairing scans with odometry (:meth:`CarmenLog.odometry_at_scans`): each scan gets the
odometry of the last ``ODOM`` line before it (log timestamps are often too coarse
to interpolate: the MIT CSAIL log prints them with 6 digits, 10^4 s apart). The
motion between two scans is the chain of the ``ODOM`` increments between them.
"Corrected" logs (a SLAM result written back into the log, as Radish's) re-anchor
the odometry after each scan: the ``ODOM`` line right after a scan repeats the
scan's corrected pose. Such a jump is not motion: the chain skips it, so the
odometry stays the robot's raw dead reckoning and drifts as it should. In such a
log the scans' poses are the corrected ones, usable as ground truth
(:attr:`CarmenLog.corrected`).
"""

from __future__ import annotations

import gzip
import math
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from pfnets.errors import LogFileError
from pfnets.geometry import compose, relative, robot_to_world, wrap_angle

__all__ = ["LaserScan", "CarmenLog", "read_carmen", "open_text", "SKIPPED_MESSAGES"]

#: Messages that are recognised and skipped (any other unknown tag is skipped too).
SKIPPED_MESSAGES = ("PARAM", "SYNC", "NEFF", "RLASER", "TRUEPOS", "RAWLASER1", "ROBOTLASER2")

# A re-anchoring ODOM line repeats the scan's pose to the printed precision (CARMEN
# prints 6 significant digits: at 40 m that is 1e-4 m).
_ANCHOR_TOL = 2e-3


@dataclass(frozen=True)
class LaserScan:
    """One planar scan.

    Attributes:
        ranges: (n,) metres.
        angles: (n,) radians in the laser's frame, counter-clockwise from ahead.
        pose: (3,) the laser pose written on the line (x m, y m, theta rad); in a
            corrected log, the SLAM-corrected pose.
        odometry: (3,) the robot pose written on the line (odometry in raw logs).
        timestamp: seconds (as printed).
        line: the 1-based line number in the file.
        max_range: the sensor's maximum (metres) where the line gives it, else None.
    """

    ranges: np.ndarray
    angles: np.ndarray
    pose: np.ndarray
    odometry: np.ndarray
    timestamp: float
    line: int
    max_range: float | None = None


@dataclass
class CarmenLog:
    """The scans and odometry of one log, in file order.

    Attributes:
        path: the file read.
        scans: the laser scans.
        odometry: (M, 3) every ``ODOM`` pose (x, y, theta).
        odometry_lines: (M,) their 1-based line numbers.
        odometry_after_scan: (M,) True where the ``ODOM`` line comes right after a
            scan (only messages that are skipped in between).
        skipped_lines: malformed lines skipped (with ``skip_bad_lines``).
        relabelled: None as read; set by :meth:`with_poses`, whether the scan poses it
            put in count as the truth (:attr:`corrected`).
    """

    path: Path
    scans: list[LaserScan]
    odometry: np.ndarray
    odometry_lines: np.ndarray
    odometry_after_scan: np.ndarray
    skipped_lines: int = 0
    _anchors: np.ndarray | None = field(default=None, repr=False)
    relabelled: bool | None = None

    # ------------------------------------------------------------------ odometry
    def _before(self, line: int) -> int:
        """Index of the last ODOM line before file line ``line`` (-1 if none)."""
        return int(np.searchsorted(self.odometry_lines, line)) - 1

    @property
    def anchors(self) -> np.ndarray:
        """(M,) True where an ``ODOM`` line re-anchors the odometry to the scan before
        it (a corrected log): it follows a scan and repeats that scan's pose."""
        if self._anchors is None:
            anchors = np.zeros(len(self.odometry), bool)
            for scan in self.scans:
                j = self._before(scan.line) + 1  # the first ODOM after the scan
                if j < len(self.odometry) and self.odometry_after_scan[j]:
                    gap = np.abs(self.odometry[j] - scan.odometry)
                    gap[2] = abs(float(wrap_angle(gap[2])))
                    # Only a jump counts: a robot standing still also repeats its pose.
                    # (The log's first ODOM line starts the chain: no jump to look for.)
                    moved = np.abs(relative(self.odometry[j - 1], self.odometry[j])) if j else None
                    jumped = moved is None or moved.max() > _ANCHOR_TOL
                    anchors[j] = bool(gap.max() < _ANCHOR_TOL and jumped)
            self._anchors = anchors
        return self._anchors

    @property
    def corrected(self) -> bool:
        """Whether the log's scan poses are corrected (SLAM) poses: most scans are
        followed by a re-anchoring ``ODOM`` line (or :meth:`with_poses` says so)."""
        if self.relabelled is not None:
            return self.relabelled
        return len(self.scans) > 1 and self.anchors.sum() >= 0.5 * (len(self.scans) - 1)

    def odometry_at_scans(self) -> np.ndarray:
        """(N, 3) the raw odometry pose at each scan, chained from the ``ODOM`` increments
        (re-anchoring jumps skipped), starting at the first scan's own odometry field.

        Raises :class:`LogFileError` when the log has no scan or no ``ODOM`` line.
        """
        if not self.scans or not len(self.odometry):
            raise LogFileError(
                f"{self.path}: needs ODOM and laser lines, got "
                f"{len(self.odometry)} ODOM and {len(self.scans)} scans"
            )
        steps = relative(self.odometry[:-1], self.odometry[1:])
        steps[self.anchors[1:]] = 0.0  # a jump into a re-anchoring line is not motion
        # The robot's dead-reckoned pose after ODOM line j, chained from line 0: the
        # headings are the running sum of the turns, the positions the running sum of
        # each step turned into the world at the heading before it (compose, vectorized).
        heading = self.odometry[0, 2] + np.concatenate([[0.0], np.cumsum(steps[:, 2])])
        moves = robot_to_world(steps, heading[:-1])[:, :2]
        chain = np.empty_like(self.odometry)
        chain[:, :2] = self.odometry[0, :2] + np.concatenate(
            [np.zeros((1, 2)), np.cumsum(moves, 0)]
        )
        chain[:, 2] = wrap_angle(heading)
        # A scan before the log's first ODOM line (there should be none) takes that line.
        at = np.array([max(self._before(s.line), 0) for s in self.scans])
        # The chain's motion since the first scan, applied from that scan's own pose field.
        motions = relative(chain[at[0]], chain[at])
        return compose(np.broadcast_to(self.scans[0].odometry, motions.shape), motions)

    def motions(self) -> np.ndarray:
        """(N, 3) the odometry motion from scan t-1 to scan t in the robot frame at t-1
        (row 0 zero): the filter's controls."""
        odom = self.odometry_at_scans()
        out = np.zeros_like(odom)
        out[1:] = relative(odom[:-1], odom[1:])
        return out

    def head(self, n: int) -> CarmenLog:
        """The log up to its ``n``-th scan: its first ``n`` scans and the ``ODOM`` lines
        before the next scan (the same odometry chain over those scans)."""
        if not 1 <= n <= len(self.scans):
            raise LogFileError(f"{self.path}: head: expected 1 to {len(self.scans)} scans, got {n}")
        end = self._before(self.scans[n].line) + 1 if n < len(self.scans) else len(self.odometry)
        return CarmenLog(
            self.path,
            self.scans[:n],
            self.odometry[:end],
            self.odometry_lines[:end],
            self.odometry_after_scan[:end],
            self.skipped_lines,
            relabelled=self.relabelled,
        )

    def with_poses(self, poses: np.ndarray | None) -> CarmenLog:
        """A copy of the log (its own type) whose scan poses are ``poses`` (N, 3) x m,
        y m, theta rad, taken as the truth (:attr:`corrected`): labels from another
        source, such as a filter's estimates. ``None``: NaN poses, no truth (a copy
        whose corrected poses cannot be read, not even by mistake). The odometry,
        its re-anchoring lines included, stays as read."""
        n = len(self.scans)
        given = np.full((n, 3), np.nan) if poses is None else np.asarray(poses, np.float64)
        if given.shape != (n, 3):
            raise LogFileError(f"{self.path}: with_poses: expected ({n}, 3), got {given.shape}")
        scans = [replace(s, pose=p.copy()) for s, p in zip(self.scans, given, strict=True)]
        return replace(self, scans=scans, relabelled=poses is not None)

    # --------------------------------------------------------------------- scans
    def poses(self) -> np.ndarray:
        """(N, 3) the laser poses written on the scan lines (ground truth when
        :attr:`corrected`)."""
        return np.stack([s.pose for s in self.scans]) if self.scans else np.zeros((0, 3))

    def ranges(self) -> np.ndarray:
        """(N, n) every scan's ranges; raises if the scans differ in beam count."""
        counts = {len(s.ranges) for s in self.scans}
        if len(counts) > 1:
            raise LogFileError(f"{self.path}: scans differ in beam count {sorted(counts)}")
        return np.stack([s.ranges for s in self.scans])

    def max_reading(self) -> float:
        """The largest range in the log: where many readings sit at it, the sensor's
        "no return" value (50 m, 81.91 m in the Radish logs)."""
        given = [s.max_range for s in self.scans if s.max_range]
        if given:
            return float(max(given))
        return float(max(float(s.ranges.max()) for s in self.scans)) if self.scans else math.inf

    def no_return(self) -> float:
        """Readings at or above this (metres) mean "no return": the sensor's saturation
        value, :meth:`max_reading`, less 1 mm (it is printed rounded). Mapping and the
        filters both read the log's scans this way."""
        return self.max_reading() - 1e-3


def open_text(path: Path) -> Iterator[str]:
    """The lines of a text file, plain or gzip-compressed (told by its first two bytes)."""
    with path.open("rb") as probe:
        gz = probe.read(2) == b"\x1f\x8b"
    opener = gzip.open if gz else open
    try:
        with opener(path, "rt", encoding="ascii", errors="replace") as f:
            yield from f
    except (OSError, EOFError) as e:  # a truncated gzip stream
        raise LogFileError(f"{path}: cannot read the log ({e})") from None


def _floats(tokens: list[str], what: str) -> np.ndarray:
    try:
        values = np.array([float(t) for t in tokens])
    except ValueError:
        raise LogFileError(f"{what}: expected numbers") from None
    if not np.isfinite(values).all():
        raise LogFileError(f"{what}: expected finite numbers")
    return values


def _flaser_angles(n: int) -> np.ndarray:
    return np.linspace(-math.pi / 2, math.pi / 2, n) if n > 1 else np.zeros(n)


def _parse_flaser(tokens: list[str], line: int) -> LaserScan:
    n = int(tokens[1])
    if n < 1 or len(tokens) != n + 11:
        raise LogFileError(f"FLASER with n = {n} needs {n + 11} fields, got {len(tokens)}")
    ranges = _floats(tokens[2 : 2 + n], "ranges")
    rest = _floats(tokens[2 + n : 2 + n + 7], "pose fields")
    return LaserScan(ranges, _flaser_angles(n), rest[0:3], rest[3:6], float(rest[6]), line)


def _parse_robotlaser(tokens: list[str], line: int) -> LaserScan:
    head = _floats(tokens[2:8], "header")
    start, _fov, res, max_range = head[0], head[1], head[2], head[3]
    n = int(tokens[8])
    if n < 1 or len(tokens) < 9 + n + 1:
        raise LogFileError(f"ROBOTLASER1 with n = {n} is too short ({len(tokens)} fields)")
    m = int(tokens[9 + n])
    if len(tokens) != 10 + n + m + 14:
        raise LogFileError(
            f"ROBOTLASER1 with n = {n}, m = {m} needs {24 + n + m} fields, got {len(tokens)}"
        )
    ranges = _floats(tokens[9 : 9 + n], "ranges")
    rest = _floats(tokens[10 + n + m : 10 + n + m + 12], "pose fields")
    angles = start + res * np.arange(n)
    return LaserScan(ranges, angles, rest[0:3], rest[3:6], float(rest[11]), line, max_range)


def read_carmen(path: str | Path, skip_bad_lines: bool = False) -> CarmenLog:
    """Read a CARMEN log (plain or gzip) into a :class:`CarmenLog`.

    Args:
        path: the log file.
        skip_bad_lines: skip (and count) a malformed ``ODOM``/``FLASER``/``ROBOTLASER1``
            line instead of raising :class:`~pfnets.errors.LogFileError`.
    """
    path = Path(path)
    if not path.is_file():
        raise LogFileError(f"{path}: no such log file")
    scans: list[LaserScan] = []
    odometry: list[np.ndarray] = []
    lines: list[int] = []
    after_scan: list[bool] = []
    skipped = 0
    last_was_scan = False
    for number, text in enumerate(open_text(path), 1):
        tokens = text.split()
        if not tokens or tokens[0].startswith("#"):
            continue
        tag = tokens[0]
        try:
            if tag == "ODOM":
                if len(tokens) != 10:
                    raise LogFileError(f"ODOM needs 10 fields, got {len(tokens)}")
                odometry.append(_floats(tokens[1:4], "x y theta"))
                lines.append(number)
                after_scan.append(last_was_scan)
                last_was_scan = False
            elif tag in ("FLASER", "ROBOTLASER1"):
                parse = _parse_flaser if tag == "FLASER" else _parse_robotlaser
                scans.append(parse(tokens, number))
                last_was_scan = True
        except (ValueError, IndexError) as e:
            if not skip_bad_lines:
                raise LogFileError(f"{path}:{number}: bad {tag} line: {e}") from None
            skipped += 1
    return CarmenLog(
        path=path,
        scans=scans,
        odometry=np.array(odometry).reshape(-1, 3),
        odometry_lines=np.array(lines, np.int64),
        odometry_after_scan=np.array(after_scan, bool),
        skipped_lines=skipped,
    )
