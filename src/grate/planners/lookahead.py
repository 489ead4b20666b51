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

**Weighing a policy** (``policy="grate"`` or ``"ariadne"``): the completions' slot scores
``C_min / C_s`` then weigh the learned policy's distribution instead of deciding alone; the
robot takes ``argmax_s log π(s) + weight · log score(s)`` (a slot left out of the
candidates scores 0 and is never taken). The policy reads the episode's observation in the
layout it was trained on. Like the learned planners, the combination runs inside a loop
guard (:class:`~grate.planners.guard.LoopGuard`, ``loop_guard``) by default. With
``search_unseen_px`` the completions run only once the imagined map holds at most that many
unseen free pixels; before, the policy decides alone (most of the completions' gain over the
policy lies in the last part of an episode, and they take about half of a decision's time).
"""

from __future__ import annotations

import inspect
import math
from dataclasses import dataclass, field
from typing import Any, Optional, Union

import numpy as np
import torch
from scipy.ndimage import distance_transform_edt
from tensordict.nn import TensorDictModuleBase

from grate import keys
from grate.envs.observation import ObservationLayout
from grate.planners.base import make_planner, register_planner
from grate.planners.classical import DEFAULT_UTILITY_DECAY
from grate.planners.episode import EpisodePlanner, SlotDecision, slot_scores, utility_slot_costs
from grate.planners.guard import LoopGuardConfig, guarded
from grate.planners.rollout import RolloutPlanner, policy_layout, stacked_observations
from grate.sim.exploration import Exploration

__all__ = ["LOOKAHEAD_POLICIES", "LookaheadPlanner", "LookaheadPlannerConfig", "lookahead_planner", "predicted_map"]

LOOKAHEAD_POLICIES = ("grate", "ariadne")
"""The learned planners whose distribution the completions may weigh (``policy``)."""

DEFAULT_POLICY_WEIGHT = 64.0
"""``weight`` of the completion scores' log against the policy's log-probabilities."""

MIN_SCORE = 1e-30
"""Scores are clipped to this before their log is taken."""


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
        policy: None, or the learned planner (one of :data:`LOOKAHEAD_POLICIES`) whose
            distribution the completion scores weigh.
        checkpoint: that policy's file (None: the shipped one).
        weight: ``β`` in ``log π + β · log score``.
        search_unseen_px: with a policy, weigh it only while the imagined map holds at most
            this many unseen free px; the policy alone before (None: always weigh).
        loop_guard: the loop fallback around the combination (with a policy only).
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
    policy: Optional[str] = None
    checkpoint: Optional[str] = None
    weight: float = DEFAULT_POLICY_WEIGHT
    search_unseen_px: Optional[float] = None
    loop_guard: LoopGuardConfig = field(default_factory=lambda: LoopGuardConfig(enabled=True))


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
        policy: None (the completions decide), or one of :data:`LOOKAHEAD_POLICIES`: the
            completions weigh that learned planner's distribution.
        checkpoint: the policy's file (None: the shipped one).
        weight: ≥ 0; ``β`` in ``log π + β · log score`` (0: the policy alone).
        search_unseen_px: ≥ 0 or None; with a policy, run the completions only while the
            imagined map holds at most this many unseen free px (None: at every decision).
        layout: the observation layout the policy reads (None: the default); its
            ``context`` follows the policy. Graphs larger than its ``max_nodes`` are shown bounded.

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
        policy: Optional[str] = None,
        checkpoint: Optional[str] = None,
        weight: float = DEFAULT_POLICY_WEIGHT,
        search_unseen_px: Optional[float] = None,
        layout: Optional[ObservationLayout] = None,
    ):
        super().__init__(temperature=temperature)
        if policy is not None and policy not in LOOKAHEAD_POLICIES:
            raise ValueError(f"planner.policy must be null or one of {', '.join(map(repr, LOOKAHEAD_POLICIES))}, "
                             f"got {policy!r}")
        if checkpoint is not None and policy is None:
            raise ValueError(f"planner.checkpoint={checkpoint!r} needs a planner.policy "
                             f"({', '.join(map(repr, LOOKAHEAD_POLICIES))})")
        if not (math.isfinite(float(weight)) and float(weight) >= 0):
            raise ValueError(f"planner.weight must be a finite number >= 0, got {weight!r}")
        if search_unseen_px is not None:
            if policy is None:
                raise ValueError(f"planner.search_unseen_px={search_unseen_px!r} needs a planner.policy "
                                 f"({', '.join(map(repr, LOOKAHEAD_POLICIES))}): without one the completions decide")
            if not (math.isfinite(float(search_unseen_px)) and float(search_unseen_px) >= 0):
                raise ValueError(f"planner.search_unseen_px must be null or a finite number of px >= 0, "
                                 f"got {search_unseen_px!r}")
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
        self.policy_name, self.checkpoint, self.weight = policy, checkpoint, float(weight)
        self.search_unseen_px = None if search_unseen_px is None else float(search_unseen_px)
        self.policy = None if policy is None else make_planner(policy, checkpoint=checkpoint,
                                                               loop_guard={"enabled": False})
        self.layout = policy_layout(layout, self.policy, source=f"planner.policy={policy}")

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
            **({} if self.policy is None else
               {"policy": self.policy_name, "checkpoint": self.checkpoint, "weight": self.weight}),
            **({} if self.search_unseen_px is None else {"search_unseen_px": self.search_unseen_px}),
        }

    def decide(self, episode: Exploration) -> SlotDecision:
        imagined = episode.imagine(predicted_map(self.net, episode.belief, self.reach, self.threshold))
        if self.search_unseen_px is not None and imagined.unseen_free > self.search_unseen_px:
            return self._weigh(episode, None)
        if imagined.complete:
            decision = slot_scores(episode.valid_slots(), utility_slot_costs(episode, self.rollout.decay))
        else:
            decision = self.rollout.decide(imagined)
        return decision if self.policy is None else self._weigh(episode, decision)

    @torch.no_grad()
    def _weigh(self, episode: Exploration, decision: Optional[SlotDecision]) -> SlotDecision:
        """The policy's distribution weighed by ``decision``'s scores: the slot maximising
        ``log π + weight · log score``, scored by ``exp`` of that less its maximum (1 at the
        chosen slot, 0 on invalid slots, about 0 on those the completions scored 0). Without
        a ``decision``, the policy's own move and ``π / max π``."""
        valid = episode.valid_slots()
        logits = self.policy(stacked_observations([episode], self.layout)).get(keys.LOGITS).reshape(-1)
        log_probs = torch.log_softmax(logits.double().masked_fill(~torch.from_numpy(valid), -torch.inf), -1).numpy()
        # A score of 0 (a slot the completions left out) costs weight · 69 nats: with any
        # weight > 0 it is never taken while another slot scores more.
        if decision is not None:
            log_probs = log_probs + self.weight * np.log(np.maximum(decision.scores, MIN_SCORE))
        fused = np.where(valid, log_probs, -np.inf)
        slot = int(np.argmax(fused))
        return SlotDecision(slot, np.exp(fused - fused[slot]))


@register_planner("lookahead", config=LookaheadPlannerConfig)
def lookahead_planner(loop_guard: Union[LoopGuardConfig, dict[str, Any], None] = None,
                      **options: Any) -> TensorDictModuleBase:
    """The :class:`LookaheadPlanner` of ``options``; with a ``policy``, inside its loop guard
    unless ``loop_guard.enabled`` is false (the guard is the learned planners')."""
    planner = LookaheadPlanner(**options)
    return planner if planner.policy is None else guarded(planner, loop_guard)


# The registry checks option names against the factory's signature: the planner's own and loop_guard.
_OPTIONS = list(inspect.signature(LookaheadPlanner.__init__).parameters.values())[1:]
lookahead_planner.__signature__ = inspect.Signature(
    [*_OPTIONS, inspect.Parameter("loop_guard", inspect.Parameter.KEYWORD_ONLY, default=None)],
    return_annotation=TensorDictModuleBase)
