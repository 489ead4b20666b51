"""Rollout: a **privileged** one-step lookahead over the utility planner's completions.

Bertsekas' rollout algorithm on the simulator: for every valid neighbour slot, copy the
episode, take that move, let the utility planner (``utility · exp(-λ · path)``, see
:func:`~grate.planners.episode.utility_slot_costs`) finish the exploration in the copy, and score
the slot by the distance that takes; the robot takes the slot of the shortest completion.
The completions sense the ground truth, so the planner is privileged: a teacher whose
every label is a measured improvement on its base planner (a policy that always chose
as it does would travel no more than the utility planner), never a test-time planner.

Unlike the oracle's choices, which follow a plan on the whole map, a rollout label only
says which first move the utility planner would have been better off making; a learner
that sees the belief alone learns the move that is best on average over the maps that
belief allows.

**Cost** (:meth:`RolloutPlanner.decide`): ``C_s`` is the edge of slot ``s`` plus the
utility planner's travel until the episode's done rule holds, cut after ``horizon`` moves
(an unfinished completion scores 0). Slots are tried in the utility planner's order; a
completion is stopped once it has travelled ``prune`` times the best finished one (it
cannot be best, and its score, at most ``1 / prune``, is reported as that bound).
Scores are ``C_min / C_s`` as for the other episode planners. With ``margin > 0`` the
planner keeps the utility planner's own decision (its first hop, scored by the path cost to
its target) unless some completion is shorter than the utility planner's own by more than
``margin`` px: a teacher that departs from its base only where the simulator shows a clear
gain. One decision costs a few completions of the episode (about 1 s on a 640 × 480 map).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from grate.planners.base import register_planner
from grate.planners.classical import DEFAULT_UTILITY_DECAY
from grate.planners.episode import EpisodePlanner, SlotDecision, slot_scores, utility_slot_costs
from grate.sim.exploration import Exploration

__all__ = ["RolloutPlanner", "RolloutPlannerConfig"]


@dataclass
class RolloutPlannerConfig:
    """Options of :class:`RolloutPlanner` (mirrored by ``conf/planner/rollout.yaml``).

    Args:
        name: registry name.
        temperature: 0 greedy; > 0 also emits ``probs`` / ``logits``.
        decay: λ per px of the utility planner that completes the episode.
        horizon: most moves of one completion.
        prune: a completion stops once it has travelled this times the best finished one.
        margin: px a completion must save over the utility planner's own to be taken.
    """

    name: str = "rollout"
    temperature: float = 0.0
    decay: float = DEFAULT_UTILITY_DECAY
    horizon: int = 128
    prune: float = 1.25
    margin: float = 0.0


@register_planner("rollout", config=RolloutPlannerConfig)
class RolloutPlanner(EpisodePlanner):
    """The slot whose utility-planner completion travels least (privileged, see
    :mod:`grate.planners.rollout`).

    Args:
        temperature: 0 acts greedily; > 0 also writes ``probs`` and ``logits``.
        decay: λ per px of the completing utility planner.
        horizon: most moves of one completion (≥ 1).
        prune: > 1; a completion stops at ``prune`` times the best finished travel.
        margin: ≥ 0 px; the utility planner's decision stands unless a completion saves more.

    Examples:
        >>> from grate.maps import generate_dungeon
        >>> episode = Exploration(generate_dungeon(0, 320, 240))
        >>> decision = RolloutPlanner().decide(episode)
        >>> bool(episode.valid_slots()[decision.slot]), episode.steps
        (True, 0)
    """

    privileged = True

    def __init__(
        self,
        temperature: float = 0.0,
        decay: float = DEFAULT_UTILITY_DECAY,
        horizon: int = 128,
        prune: float = 1.25,
        margin: float = 0.0,
    ):
        super().__init__(temperature=temperature)
        if not (math.isfinite(float(decay)) and float(decay) >= 0):
            raise ValueError(f"decay (λ, per pixel) must be a finite number >= 0, got {decay!r}")
        if int(horizon) < 1:
            raise ValueError(f"horizon must be at least 1 move, got {horizon!r}")
        if not (math.isfinite(float(prune)) and float(prune) > 1):
            raise ValueError(f"prune must be a finite number > 1, got {prune!r}")
        if not float(margin) >= 0:
            raise ValueError(f"margin must be a number of px >= 0, got {margin!r}")
        self.decay = float(decay)
        self.horizon = int(horizon)
        self.prune = float(prune)
        self.margin = float(margin)

    def options(self) -> dict[str, Any]:
        return {
            "temperature": self.temperature,
            "decay": self.decay,
            "horizon": self.horizon,
            "prune": self.prune,
            "margin": self.margin,
        }

    def decide(self, episode: Exploration) -> SlotDecision:
        valid = episode.valid_slots()
        base = utility_slot_costs(episode, self.decay)  # (K,) path cost to the utility target
        cost = np.full(valid.shape, np.inf)
        best = np.inf
        order = np.flatnonzero(valid)[np.argsort(base[valid], kind="stable")]  # the utility planner's move first
        if order.size == 0:  # a node without edges: nothing to try
            return slot_scores(valid, base)
        for slot in order:
            cost[slot], finished = self._complete(episode, int(slot), self.prune * best)
            if finished:
                best = min(best, cost[slot])
        saving = cost[order[0]] - best
        if not np.isfinite(best) or (self.margin > 0 and saving <= self.margin):
            return slot_scores(valid, base)  # no completion finished, or none saves enough
        return slot_scores(valid, cost)

    def _complete(self, episode: Exploration, slot: int, bound: float) -> tuple[float, bool]:
        """Travel of ``slot`` then the utility planner, until done (True), the bound
        (its travel so far, False) or the horizon (inf, False)."""
        trial = episode.copy()
        start = trial.travel_distance
        trial.step(slot)
        for _ in range(self.horizon - 1):
            travelled = trial.travel_distance - start
            if trial.complete:
                return travelled, True
            if travelled > bound:
                return travelled, False
            trial.step(int(np.argmin(utility_slot_costs(trial, self.decay))))
        return (trial.travel_distance - start, True) if trial.complete else (np.inf, False)
