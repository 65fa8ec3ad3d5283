"""Real-world formats: ROS map_server maps, CARMEN robot logs, ROS bags and TUM
trajectories."""

from pfnets.io.carmen import CarmenLog, LaserScan, read_carmen
from pfnets.io.rosbag import BagLog, carmen_to_bag, read_bag, read_robot_log, write_pose_bag
from pfnets.io.rosmap import OccupancyMap, read_ros_map, write_ros_map
from pfnets.io.trajectory import write_tum

__all__ = [
    "CarmenLog",
    "LaserScan",
    "read_carmen",
    "BagLog",
    "read_bag",
    "read_robot_log",
    "write_pose_bag",
    "carmen_to_bag",
    "write_tum",
    "OccupancyMap",
    "read_ros_map",
    "write_ros_map",
]
