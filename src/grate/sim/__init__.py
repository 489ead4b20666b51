"""The simulation core: sensor and belief, frontiers, informative graph, episode, kinematics.

Plain numpy with numba kernels; no torch.
"""

from grate.sim.exploration import Exploration, RewardConfig, SimConfig, StepOutcome
from grate.sim.graph import GraphConfig, InformativeGraph
from grate.sim.kinematics import KinematicsConfig, KinematicsResult, trajectory_time

__all__ = [
    "Exploration",
    "GraphConfig",
    "InformativeGraph",
    "KinematicsConfig",
    "KinematicsResult",
    "RewardConfig",
    "SimConfig",
    "StepOutcome",
    "trajectory_time",
]
