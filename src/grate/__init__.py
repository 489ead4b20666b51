"""grate: GRATE graph-transformer planning for autonomous robot exploration, as TorchRL components.

Every public name is reached lazily (``grate.ExplorationEnv``, ``grate.make_planner``,
``grate.Trainer``, …): ``import grate`` imports nothing heavy, and importing a lower layer
(``grate.maps``, ``grate.sim``) never loads torch, TorchRL or Gymnasium. The Gymnasium env
``"grate/Exploration-v0"`` is registered when :mod:`grate.envs` is imported.
"""

import importlib as _importlib

__version__ = "0.1.0"

_SUBMODULES = ("keys",)

_LAZY = {
    "DungeonConfig": ".maps",
    "FolderMapSet": ".maps",
    "GeneratedMapSet": ".maps",
    "GridMap": ".maps",
    "MapFormatError": ".maps",
    "MapSet": ".maps",
    "generate_dungeon": ".maps",
    "load_map": ".maps",
    "make_map_set": ".maps",
    "save_map": ".maps",
    "OccupancyGrid": ".maps",
    "read_map_yaml": ".maps",
    "WaypointPlanner": ".planning",
    "WaypointPlannerConfig": ".planning",
    "Exploration": ".sim",
    "GraphConfig": ".sim",
    "InformativeGraph": ".sim",
    "RewardConfig": ".sim",
    "SimConfig": ".sim",
    "ExplorationEnv": ".envs",
    "ExplorationEnvConfig": ".envs",
    "NodeLimitError": ".envs",
    "ObservationLayout": ".envs",
    "make_planner": ".planners",
    "available_planners": ".planners",
    "make_actor": ".modules",
    "make_critic": ".modules",
    "model_config": ".modules",
    "load_policy": ".modules",
    "KalmanConfig": ".transforms",
    "KalmanFusion": ".transforms",
    "KalmanWaypointTransform": ".transforms",
    "with_kalman_fusion": ".transforms",
    "evaluate_planner": ".evaluation",
    "summarise": ".evaluation",
    "Trainer": ".training",
    "TrainConfig": ".training",
    "train": ".training",
    "train_config": ".training",
}


def __getattr__(name):
    if name in _SUBMODULES:
        return _importlib.import_module(f".{name}", __name__)
    if name in _LAZY:
        value = getattr(_importlib.import_module(_LAZY[name], __name__), name)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


__all__ = sorted([*_LAZY, *_SUBMODULES])
