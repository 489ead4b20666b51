"""Environments: the TorchRL env, the Gymnasium adapter, rendering."""

from grate.envs.exploration_env import ExplorationEnv, ExplorationEnvConfig
from grate.envs.observation import NodeLimitError, ObservationLayout, build_observation

__all__ = ["ExplorationEnv", "ExplorationEnvConfig", "NodeLimitError", "ObservationLayout", "build_observation"]
