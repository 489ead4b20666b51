"""Environments: the TorchRL env, the Gymnasium adapter, rendering.

Importing this package registers the Gymnasium env ``"grate/Exploration-v0"``
(:class:`~grate.envs.gym_env.GymExplorationEnv`, imported only when ``gymnasium.make``
builds it).
"""

import gymnasium as _gym

from grate.envs.exploration_env import ExplorationEnv, ExplorationEnvConfig, fit_to_maps, graph_node_bound
from grate.envs.observation import NodeLimitError, ObservationLayout, build_observation

GYM_ENV_ID = "grate/Exploration-v0"

if GYM_ENV_ID not in _gym.registry:
    _gym.register(id=GYM_ENV_ID, entry_point="grate.envs.gym_env:GymExplorationEnv")

__all__ = [
    "GYM_ENV_ID",
    "ExplorationEnv",
    "ExplorationEnvConfig",
    "NodeLimitError",
    "ObservationLayout",
    "build_observation",
    "fit_to_maps",
    "graph_node_bound",
]
