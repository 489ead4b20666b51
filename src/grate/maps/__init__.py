"""Occupancy maps: the map type, PNG input/output, ROS map_server maps and metric occupancy
grids, the dungeon generator and map sets."""

from grate.maps.dungeon import DungeonConfig, generate_dungeon, map_statistics
from grate.maps.grid_map import GridMap, MapFormatError
from grate.maps.io import FREE_COLOR, MARKER_SIZE, OBSTACLE_COLOR, START_COLOR, load_map, save_map
from grate.maps.map_set import FolderMapSet, GeneratedMapSet, ListMapSet, MapSet, make_map_set
from grate.maps.occupancy import PLANNER_RESOLUTION, OccupancyGrid, occupancy_ranks, resample_ranks
from grate.maps.ros import ground_truth, load_ros_map, read_map_yaml, read_starts

__all__ = [
    "FREE_COLOR",
    "PLANNER_RESOLUTION",
    "MARKER_SIZE",
    "OBSTACLE_COLOR",
    "START_COLOR",
    "DungeonConfig",
    "FolderMapSet",
    "GeneratedMapSet",
    "GridMap",
    "ListMapSet",
    "MapFormatError",
    "MapSet",
    "OccupancyGrid",
    "generate_dungeon",
    "ground_truth",
    "load_map",
    "load_ros_map",
    "make_map_set",
    "map_statistics",
    "occupancy_ranks",
    "read_map_yaml",
    "read_starts",
    "resample_ranks",
    "save_map",
]
