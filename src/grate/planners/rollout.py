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

**Base planner** (``base``): the utility planner by default; ``base="grate"`` (or
``"ariadne"``) completes with that learned planner as deployed (greedy, loop guard on;
``checkpoint`` as for ``planner=grate``, None: the shipped policy). Its labels then score
each first move by what *the policy* would travel after it, the policy-evaluation half of a
policy-iteration step: a regression on them improves on the policy itself, whereas a
regression on utility completions can only ever reach the rollout of the utility planner.
The completions of all slots run in lockstep, one batched network call per move, and the
batch drops each completion as it finishes or is pruned (pruned at ``prune`` times the
first finished one, as they are not tried in order).

**Candidates** (``candidates=K``): only the base planner's ``K`` best slots are completed
(the utility planner's order, or the learned base's ``K`` most probable slots), the others
score 0. Labelling costs about ``K / valid slots`` of the full decision; a regression on
the scores then learns nothing about the slots left out but that they rank below the tried
ones, which is what a policy-iteration step needs of the moves its policy would not take.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Optional

import numpy as np
import torch
from tensordict import TensorDict

from grate import keys
from grate.envs.observation import ObservationLayout, build_observation, follow_policy_layout
from grate.planners.base import make_planner, register_planner
from grate.planners.classical import DEFAULT_UTILITY_DECAY
from grate.planners.episode import EpisodePlanner, SlotDecision, slot_scores, utility_slot_costs
from grate.planners.guard import NodeHistoryGuard
from grate.sim.exploration import Exploration

__all__ = ["ROLLOUT_BASES", "RolloutPlanner", "RolloutPlannerConfig", "policy_layout", "stacked_observations"]

#: Planners a rollout can complete the episode with.
ROLLOUT_BASES = ("utility", "grate", "ariadne")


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
        base: the planner that completes the episode (:data:`ROLLOUT_BASES`).
        checkpoint: the learned base's weights (as ``planner=grate``'s; None: shipped).
        candidates: complete only the base planner's this many best slots (None: all).
    """

    name: str = "rollout"
    temperature: float = 0.0
    decay: float = DEFAULT_UTILITY_DECAY
    horizon: int = 128
    prune: float = 1.25
    margin: float = 0.0
    base: str = "utility"
    checkpoint: Optional[str] = None
    candidates: Optional[int] = None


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
        base: the completing planner, one of :data:`ROLLOUT_BASES`.
        checkpoint: weights of a learned base (None: its shipped policy).
        layout: the observation layout a learned base reads (its training env's; None: the
            default); its ``context`` follows the base policy. Graphs larger than its
            ``max_nodes`` are shown bounded.
        candidates: ≥ 1; complete only the base planner's this many best slots, the others
            score 0 (None: every valid slot).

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
        base: str = "utility",
        checkpoint: Optional[str] = None,
        layout: Optional[ObservationLayout] = None,
        candidates: Optional[int] = None,
    ):
        super().__init__(temperature=temperature)
        if base not in ROLLOUT_BASES:
            raise ValueError(f"planner.base must be one of {', '.join(map(repr, ROLLOUT_BASES))}, got {base!r}")
        if checkpoint is not None and base == "utility":
            raise ValueError(f"planner.checkpoint={checkpoint!r} needs a learned planner.base "
                             f"({', '.join(map(repr, ROLLOUT_BASES[1:]))}), not 'utility'")
        if not (math.isfinite(float(decay)) and float(decay) >= 0):
            raise ValueError(f"decay (λ, per pixel) must be a finite number >= 0, got {decay!r}")
        if int(horizon) < 1:
            raise ValueError(f"horizon must be at least 1 move, got {horizon!r}")
        if not (math.isfinite(float(prune)) and float(prune) > 1):
            raise ValueError(f"prune must be a finite number > 1, got {prune!r}")
        if candidates is not None and int(candidates) < 1:
            raise ValueError(f"planner.candidates must be at least 1 slot (or null for all), got {candidates!r}")
        if not float(margin) >= 0:
            raise ValueError(f"margin must be a number of px >= 0, got {margin!r}")
        self.decay = float(decay)
        self.horizon = int(horizon)
        self.prune = float(prune)
        self.margin = float(margin)
        self.base, self.checkpoint = base, checkpoint
        self.candidates = None if candidates is None else int(candidates)
        self.completer = None if base == "utility" else make_planner(base, checkpoint=checkpoint)
        self.layout = policy_layout(layout, self.completer, source=f"planner.base={base}")

    def options(self) -> dict[str, Any]:
        options = {
            "temperature": self.temperature,
            "decay": self.decay,
            "horizon": self.horizon,
            "prune": self.prune,
            "margin": self.margin,
        }
        if self.completer is not None:
            options.update(base=self.base, checkpoint=self.checkpoint)
        if self.candidates is not None:
            options.update(candidates=self.candidates)
        return options

    def decide(self, episode: Exploration) -> SlotDecision:
        valid = episode.valid_slots()
        base = utility_slot_costs(episode, self.decay)  # (K,) path cost to the utility target
        cost = np.full(valid.shape, np.inf)
        best = np.inf
        order = np.flatnonzero(valid)[np.argsort(base[valid], kind="stable")]  # the utility planner's move first
        if order.size == 0:  # a node without edges: nothing to try
            return slot_scores(valid, base)
        if self.completer is not None:
            tried = order if self.candidates is None else self._most_probable(episode, order)
            cost[tried], best = self._complete_with_policy(episode, tried)
        else:
            for slot in order[: self.candidates]:
                cost[slot], finished = self._complete(episode, int(slot), self.prune * best)
                if finished:
                    best = min(best, cost[slot])
        if not np.isfinite(best):
            return slot_scores(valid, base)  # no completion finished
        if self.margin > 0 and cost[order[0]] - best <= self.margin:
            return slot_scores(valid, base)  # none saves enough over the utility planner's own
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

    @torch.no_grad()
    def _most_probable(self, episode: Exploration, slots: np.ndarray) -> np.ndarray:
        """The learned base's :attr:`candidates` most probable of ``slots`` (its greedy move
        first), read from the policy itself so that the loop guard's history is untouched."""
        if slots.size <= self.candidates:
            return slots
        policy = self.completer.planner if isinstance(self.completer, NodeHistoryGuard) else self.completer
        probs = policy(stacked_observations([episode], self.layout)).get(keys.PROBS).reshape(-1).numpy()
        return slots[np.argsort(-probs[slots], kind="stable")[: self.candidates]]

    @torch.no_grad()
    def _complete_with_policy(self, episode: Exploration, slots: np.ndarray) -> tuple[np.ndarray, float]:
        """Travel ``(S,)`` of each of ``slots`` then the learned base, all in lockstep, and
        the best finished travel (inf if none finished). Costs as :meth:`_complete`'s: the
        travel so far once pruned, inf at the horizon."""
        trials = [episode.copy() for _ in slots]
        start = episode.travel_distance
        for trial, slot in zip(trials, slots):
            trial.step(int(slot))
        cost = np.full(len(slots), np.inf)
        best = np.inf
        active = list(range(len(slots)))
        if isinstance(self.completer, NodeHistoryGuard):
            self.completer.reset()
        for _ in range(self.horizon - 1):
            travelled = np.array([trials[i].travel_distance - start for i in active])
            finished = np.array([trials[i].complete for i in active])
            best = min(best, travelled[finished].min(initial=np.inf))
            cost[active] = np.where(finished | (travelled > self.prune * best), travelled, np.inf)  # pruned: a bound
            kept = np.flatnonzero(np.isinf(cost[active])).tolist()
            if isinstance(self.completer, NodeHistoryGuard):
                self.completer.keep_elements(kept)
            active = [active[j] for j in kept]
            if not active:
                break
            batch = stacked_observations([trials[i] for i in active], self.layout)
            actions = self.completer(batch).get(keys.ACTION).reshape(-1).tolist()
            for i, action in zip(active, actions):
                trials[i].step(int(action))
        for i in active:  # at the horizon
            if trials[i].complete:
                cost[i] = trials[i].travel_distance - start
                best = min(best, cost[i])
        return cost, best


_NODE_TABLES = (keys.NODE_FEATURES, keys.NODE_POSITIONS, keys.NODE_MASK, keys.NEIGHBOURS, keys.EDGE_MASK)


def policy_layout(layout: Optional[ObservationLayout], policy: Any, source: str) -> ObservationLayout:
    """The layout in which an episode planner shows its episodes to the learned ``policy``
    it holds (None: no policy): ``layout``'s sizes (None: the defaults), bounded, and the
    belief context as the policy was trained. The observations reach only that policy, so
    they follow it rather than the env. ``source`` names the option in an error."""
    layout = dataclasses.replace(layout or ObservationLayout(), bounded=True, context=None)
    return layout if policy is None else follow_policy_layout(layout, policy.observation_layout, source=source)


def stacked_observations(episodes: list[Exploration], layout: ObservationLayout) -> TensorDict:
    """The observations of ``episodes`` as one batch ``(B,)``, the node tables cut to the
    largest graph among them: the networks mask padded nodes, so the cut changes nothing but
    the cost of attention over the padding."""
    observations = [build_observation(episode, layout) for episode in episodes]
    nodes = max(int(o[keys.NODE_COUNT][0]) for o in observations)
    return TensorDict({k: torch.from_numpy(np.stack([o[k][:nodes] if k in _NODE_TABLES else o[k] for o in observations]))
                       for k in observations[0]}, batch_size=[len(episodes)])
