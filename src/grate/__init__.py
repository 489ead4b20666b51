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
    "DungeonConfig": "grate.maps",
    "FolderMapSet": "grate.maps",
    "GeneratedMapSet": "grate.maps",
    "GridMap": "grate.maps",
    "MapFormatError": "grate.maps",
    "MapSet": "grate.maps",
    "generate_dungeon": "grate.maps",
    "load_map": "grate.maps",
    "make_map_set": "grate.maps",
    "save_map": "grate.maps",
    "Exploration": "grate.sim",
    "GraphConfig": "grate.sim",
    "InformativeGraph": "grate.sim",
    "RewardConfig": "grate.sim",
    "SimConfig": "grate.sim",
    "ExplorationEnv": "grate.envs",
    "ExplorationEnvConfig": "grate.envs",
    "NodeLimitError": "grate.envs",
    "ObservationLayout": "grate.envs",
    "make_planner": "grate.planners",
    "available_planners": "grate.planners",
    "make_actor": "grate.modules",
    "make_critic": "grate.modules",
    "model_config": "grate.modules",
    "load_policy": "grate.modules",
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
}


def __getattr__(name):
    if name in _SUBMODULES:
        return _importlib.import_module(f"{__name__}.{name}")
    if name in _LAZY:
        value = getattr(_importlib.import_module(_LAZY[name]), name)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


__all__ = sorted([*_LAZY, *_SUBMODULES])
