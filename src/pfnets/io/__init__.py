"""Real-world formats: ROS map_server maps and CARMEN robot logs."""

from pfnets.io.carmen import CarmenLog, LaserScan, read_carmen
from pfnets.io.rosmap import OccupancyMap, read_ros_map, write_ros_map

__all__ = ["CarmenLog", "LaserScan", "read_carmen", "OccupancyMap", "read_ros_map", "write_ros_map"]
