"""Convert a CARMEN log (plain or .gz) into a ROS bag with the same content
(:func:`pfnets.io.rosbag.carmen_to_bag`): ``/scan`` (LaserScan), ``/odom`` (Odometry, the
raw odometry), ``/ground_truth`` (Odometry, the corrected poses of a corrected log) and
``/tf_static`` (``base_link -> laser``). ``pfnets.io.read_bag`` reads it back to the
log's scans, odometry and corrected poses.

    python scripts/carmen_to_bag.py LOG OUT.bag            # ROS 1
    python scripts/carmen_to_bag.py LOG OUT --ros2 [--mcap]  # ROS 2 folder (.db3 or .mcap)
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from pfnets.errors import PfnetsError
from pfnets.io.rosbag import bag_topics, carmen_to_bag


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("log", help="a CARMEN log (plain or .gz)")
    parser.add_argument("out", help="the bag: a .bag file, or with --ros2 a folder")
    parser.add_argument("--ros2", action="store_true", help="a ROS 2 bag (SQLite .db3)")
    parser.add_argument("--mcap", action="store_true", help="a ROS 2 bag in MCAP storage")
    parser.add_argument(
        "--skip-bad-lines",
        action="store_true",
        help="skip (and count) malformed log lines instead of failing",
    )
    args = parser.parse_args(argv)
    ros2 = args.ros2 or args.mcap
    try:
        path = carmen_to_bag(
            args.log,
            args.out,
            ros2=ros2,
            storage="mcap" if args.mcap else "sqlite3",
            skip_bad_lines=args.skip_bad_lines,
        )
        topics = bag_topics(path)
    except (PfnetsError, OSError) as e:
        print(f"carmen_to_bag: error: {e}", file=sys.stderr)
        return 2
    kind = "ROS 2 bag (MCAP)" if args.mcap else "ROS 2 bag" if ros2 else "ROS 1 bag"
    listed = ", ".join(f"{t} {n} x {m}" for t, (m, n) in sorted(topics.items()))
    print(f"wrote {path} ({kind}): {listed}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
