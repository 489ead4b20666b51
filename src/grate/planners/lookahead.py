"""Lookahead on a predicted map: the rollout planner run on the belief's learned completion.

The rollout planner (:mod:`grate.planners.rollout`) shows how much a one-step lookahead over
the utility planner's completions can save when it simulates on the ground truth; it is
privileged. This planner runs the same lookahead on a map it predicts from the belief alone,
so it may be used at test time:

1. A :class:`~grate.modules.map_completion.MapCompletionNet` predicts which unknown blocks
   are free (:func:`predicted_map`); unknown pixels within ``reach`` px of the known region
   whose block is free with probability above ``threshold`` are taken as free, everything
   farther as wall. Known pixels keep the belief.
2. On a copy of the episode over that imagined map (:meth:`Exploration.imagine`), the
   rollout planner completes the exploration after each of the base planner's
   ``candidates`` best moves and takes the move of the shortest completion.

Where the imagined map holds nothing left to explore although the belief still has
frontiers, the planner makes the utility planner's move.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Optional

import numpy as np
from scipy.ndimage import distance_transform_edt

from grate.planners.base import register_planner
from grate.planners.classical import DEFAULT_UTILITY_DECAY
from grate.planners.episode import EpisodePlanner, SlotDecision, slot_scores, utility_slot_costs
from grate.planners.rollout import RolloutPlanner
from grate.sim.exploration import Exploration

__all__ = ["LookaheadPlanner", "LookaheadPlannerConfig", "predicted_map"]


@dataclass
class LookaheadPlannerConfig:
    """Options of :class:`LookaheadPlanner` (mirrored by ``conf/planner/lookahead.yaml``).

    Args:
        name: registry name.
        temperature: 0 greedy; > 0 also emits ``probs`` / ``logits``.
        completion: the map-completion network's file (None: the one shipped).
        reach: px beyond the known region that the imagined map extends.
        threshold: probability above which an unknown block is imagined free.
        candidates: complete only the base planner's this many best slots (None: all).
        margin: px a completion must save over the utility planner's own to be taken.
        decay: λ per px of the completing utility planner.
        horizon: most moves of one completion.
        prune: a completion stops once it has travelled this times the best finished one.
    """

    name: str = "lookahead"
    temperature: float = 0.0
    completion: Optional[str] = None
    reach: float = 80.0
    threshold: float = 0.5
    candidates: Optional[int] = 8
    margin: float = 0.0
    decay: float = DEFAULT_UTILITY_DECAY
    horizon: int = 128
    prune: float = 1.25


def predicted_map(net: Any, belief: np.ndarray, reach: float, threshold: float) -> np.ndarray:
    """The imagined ground truth of ``belief``.

    Args:
        net: the completion network (a :class:`~grate.modules.map_completion.MapCompletionNet`).
        belief: ``(H, W)`` uint8, 0 unknown / 1 free / 2 occupied.
        reach: px beyond the known region that may be imagined free.
        threshold: the free probability above which an unknown block is imagined free.

    Returns:
        ``(H, W)`` bool: the belief's free pixels, and the unknown pixels within ``reach`` of a
        known pixel whose block the network finds free.
    """
    h, w = belief.shape
    block = net.config.block
    free_block = net.free_probability(belief) > threshold
    free = np.repeat(np.repeat(free_block, block, 0), block, 1)[:h, :w]
    unknown = belief == 0
    near = distance_transform_edt(unknown) <= reach
    return (belief == 1) | (unknown & near & free)


@register_planner("lookahead", config=LookaheadPlannerConfig)
class LookaheadPlanner(EpisodePlanner):
    """The move whose utility-planner completion is shortest on the map predicted from the
    belief (see :mod:`grate.planners.lookahead`). Reads only the belief.

    Args:
        temperature: 0 acts greedily; > 0 also writes ``probs`` and ``logits``.
        completion: map-completion file (None: the shipped network).
        reach: ≥ 0 px beyond the known region that the imagined map extends.
        threshold: in (0, 1); the probability above which a block is imagined free.
        candidates: ≥ 1; complete only the utility planner's this many best slots (None: all).
        margin, decay, horizon, prune: of the rollout (see :class:`~grate.planners.rollout.RolloutPlanner`).

    Examples:
        >>> from grate.maps import generate_dungeon
        >>> episode = Exploration(generate_dungeon(0, 320, 240))
        >>> decision = LookaheadPlanner().decide(episode)
        >>> bool(episode.valid_slots()[decision.slot]), episode.steps
        (True, 0)
    """

    def __init__(
        self,
        temperature: float = 0.0,
        completion: Optional[str] = None,
        reach: float = 80.0,
        threshold: float = 0.5,
        candidates: Optional[int] = 8,
        margin: float = 0.0,
        decay: float = DEFAULT_UTILITY_DECAY,
        horizon: int = 128,
        prune: float = 1.25,
    ):
        super().__init__(temperature=temperature)
        if not (math.isfinite(float(reach)) and float(reach) >= 0):
            raise ValueError(f"planner.reach must be a finite number of px >= 0, got {reach!r}")
        if not 0 < float(threshold) < 1:
            raise ValueError(f"planner.threshold must lie strictly between 0 and 1, got {threshold!r}")
        # The network's module pulls in the graph layers' dependencies: load it only when used.
        from grate.modules.map_completion import load_map_completion

        self.rollout = RolloutPlanner(decay=decay, horizon=horizon, prune=prune, margin=margin,
                                      candidates=candidates)
        path = completion
        if path is None:
            from grate.policies import shipped_completion

            path = shipped_completion()
        self.completion = completion
        self.net, self.completion_metadata = load_map_completion(path)
        self.reach, self.threshold = float(reach), float(threshold)

    def options(self) -> dict[str, Any]:
        return {
            "temperature": self.temperature,
            "completion": self.completion,
            "reach": self.reach,
            "threshold": self.threshold,
            "candidates": self.rollout.candidates,
            "margin": self.rollout.margin,
            "decay": self.rollout.decay,
            "horizon": self.rollout.horizon,
            "prune": self.rollout.prune,
        }

    def decide(self, episode: Exploration) -> SlotDecision:
        imagined = episode.imagine(predicted_map(self.net, episode.belief, self.reach, self.threshold))
        if imagined.complete:
            return slot_scores(episode.valid_slots(), utility_slot_costs(episode, self.rollout.decay))
        return self.rollout.decide(imagined)
