"""Occupancy maps: the map type, PNG input/output, the dungeon generator and map sets."""

from grate.maps.dungeon import DungeonConfig, generate_dungeon, map_statistics
from grate.maps.grid_map import GridMap, MapFormatError
from grate.maps.io import FREE_COLOR, MARKER_SIZE, OBSTACLE_COLOR, START_COLOR, load_map, save_map
from grate.maps.map_set import FolderMapSet, GeneratedMapSet, MapSet, make_map_set

__all__ = [
    "FREE_COLOR",
    "MARKER_SIZE",
    "OBSTACLE_COLOR",
    "START_COLOR",
    "DungeonConfig",
    "FolderMapSet",
    "GeneratedMapSet",
    "GridMap",
    "MapFormatError",
    "MapSet",
    "generate_dungeon",
    "load_map",
    "make_map_set",
    "map_statistics",
    "save_map",
]
