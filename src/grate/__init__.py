"""grate: GRATE graph-transformer planning for autonomous robot exploration, as TorchRL components."""

import gymnasium as _gym

from grate import keys
from grate.envs import ExplorationEnv, ExplorationEnvConfig, NodeLimitError, ObservationLayout
from grate.maps import (
    DungeonConfig,
    FolderMapSet,
    GeneratedMapSet,
    GridMap,
    MapFormatError,
    MapSet,
    generate_dungeon,
    load_map,
    make_map_set,
    save_map,
)
from grate.sim import Exploration, GraphConfig, InformativeGraph, RewardConfig, SimConfig

__version__ = "0.1.0"

if "grate/Exploration-v0" not in _gym.registry:
    _gym.register(id="grate/Exploration-v0", entry_point="grate.envs.gym_env:GymExplorationEnv")

__all__ = [
    "DungeonConfig",
    "Exploration",
    "ExplorationEnv",
    "ExplorationEnvConfig",
    "FolderMapSet",
    "GeneratedMapSet",
    "GraphConfig",
    "GridMap",
    "InformativeGraph",
    "MapFormatError",
    "MapSet",
    "NodeLimitError",
    "ObservationLayout",
    "RewardConfig",
    "SimConfig",
    "generate_dungeon",
    "keys",
    "load_map",
    "make_map_set",
    "save_map",
]
