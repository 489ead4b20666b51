"""grate: GRATE graph-transformer planning for autonomous robot exploration, as TorchRL components.

The maps, the simulation and the env are imported eagerly; the planners, networks, Kalman
transforms, evaluation and training are reached lazily (``grate.make_planner``,
``grate.Trainer``, …) so that ``import grate`` stays light.
"""

import importlib as _importlib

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

_LAZY = {
    "make_planner": "grate.planners",
    "available_planners": "grate.planners",
    "make_actor": "grate.modules",
    "make_critic": "grate.modules",
    "model_config": "grate.modules",
    "KalmanConfig": "grate.transforms",
    "KalmanFusion": "grate.transforms",
    "KalmanWaypointFilter": "grate.transforms",
    "with_kalman_fusion": "grate.transforms",
    "evaluate_planner": "grate.evaluation",
    "summarise": "grate.evaluation",
    "Trainer": "grate.training",
    "TrainConfig": "grate.training",
    "train": "grate.training",
    "train_config": "grate.training",
    "load_policy": "grate.training",
}


def __getattr__(name):
    if name in _LAZY:
        value = getattr(_importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    *_LAZY,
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
