"""Planners: random, nearest-frontier, utility, TARE-style local, next-best-view, lookahead on a
predicted map, the privileged oracle and rollout planners, and (registered elsewhere) learned
planners behind one TensorDict-module interface and a name registry."""

from grate.planners.base import (
    Planner,
    PlannerEntry,
    UnknownPlannerError,
    available_planners,
    get_planner_entry,
    make_planner,
    register_planner,
)
from grate.planners.guard import LoopGuard, LoopGuardConfig
from grate.planners.learned import LearnedPlanner, LearnedPlannerConfig
from grate.planners.classical import (
    DEFAULT_UTILITY_DECAY,
    INVALID_LOGIT,
    FrontierPlanner,
    NearestFrontierPlanner,
    NearestPlannerConfig,
    UtilityPlanner,
    UtilityPlannerConfig,
)
from grate.planners.random_walk import RandomPlanner, RandomPlannerConfig
from grate.planners.episode import EpisodePlanner, SlotDecision
from grate.planners.oracle import OraclePlanner, OraclePlannerConfig
from grate.planners.rollout import RolloutPlanner, RolloutPlannerConfig
from grate.planners.lookahead import LookaheadPlanner, LookaheadPlannerConfig
from grate.planners.tare import TareLocalPlanner, TarePlannerConfig
from grate.planners.nbvp import NextBestViewConfig, NextBestViewPlanner

__all__ = [
    "LearnedPlanner",
    "LookaheadPlanner",
    "LookaheadPlannerConfig",
    "LoopGuard",
    "LoopGuardConfig",
    "LearnedPlannerConfig",
    "DEFAULT_UTILITY_DECAY",
    "EpisodePlanner",
    "INVALID_LOGIT",
    "FrontierPlanner",
    "NearestFrontierPlanner",
    "NearestPlannerConfig",
    "NextBestViewConfig",
    "NextBestViewPlanner",
    "OraclePlanner",
    "OraclePlannerConfig",
    "Planner",
    "PlannerEntry",
    "RandomPlanner",
    "RandomPlannerConfig",
    "RolloutPlanner",
    "RolloutPlannerConfig",
    "SlotDecision",
    "TareLocalPlanner",
    "TarePlannerConfig",
    "UnknownPlannerError",
    "UtilityPlanner",
    "UtilityPlannerConfig",
    "available_planners",
    "get_planner_entry",
    "make_planner",
    "register_planner",
]
