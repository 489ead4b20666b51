"""Planners that read the running episode, not only the observation.

Some planners need more than the graph observation: the belief itself (the next-best-view
planner casts rays in it), the frontier cells each node sees (the TARE-style planner) or
the ground truth (the privileged oracle). They decide on a
:class:`~grate.sim.exploration.Exploration` episode directly, through :meth:`decide`, which
returns a :class:`SlotDecision`; that is also the API for labelling simulator states
(imitation targets) without any env or tensordict.

As TensorDict policies they read the episode of the env they are *attached* to::

    planner = make_planner("oracle")
    planner.attach(env)                      # grate-eval's runner does this in each worker
    rollout = env.rollout(128, policy=planner)

The attachment is not pickled, so a planner is attached again in every process (the
evaluation runner attaches it after building its env). The tensordict must hold the state
of that env's episode (batch size 1): the planner checks the current node, the node count
and the distance travelled (``travel_distance``, where the tensordict holds it) and refuses a
mismatch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from tensordict import TensorDictBase

from grate import keys
from grate.envs.observation import ObservationLayout, path_distances
from grate.planners.base import Planner
from grate.planners.classical import INVALID_LOGIT, write_slot_policy
from grate.planners.guard import NodeHistoryGuard
from grate.sim.exploration import Exploration

__all__ = ["EpisodePlanner", "SlotDecision", "attach_planner", "slot_scores", "utility_slot_costs", "utility_values"]

BEST_SLOT_TOLERANCE = 1e-6
"""Slots whose score is within this of the best (1) are equally good first hops."""


@dataclass(frozen=True)
class SlotDecision:
    """A planner's choice among the current node's neighbour slots.

    Args:
        slot: the chosen slot (the greedy action).
        scores: ``(K,)`` float64 in ``[0, 1]``: 1 for the best slot(s), 0 for invalid slots
            and for slots through which the target cannot be reached. Planners score a slot
            by ``C_min / C_s``, ``C_s`` the path cost to their target through slot ``s``.
    """

    slot: int
    scores: np.ndarray

    @property
    def best_slots(self) -> np.ndarray:
        """``(S,)`` int64: every slot as good as the chosen one (ties of the first hop)."""
        return np.flatnonzero(self.scores >= self.scores.max() - BEST_SLOT_TOLERANCE)

    def logits(self, temperature: float, valid: np.ndarray) -> np.ndarray:
        """``(K,)`` float32 logits ``score / temperature`` on ``valid`` slots,
        :data:`~grate.planners.classical.INVALID_LOGIT` elsewhere (all 0 if none is valid)."""
        if not valid.any():
            return np.zeros(valid.shape, dtype=np.float32)
        return np.where(valid, self.scores / temperature, INVALID_LOGIT).astype(np.float32)

    def probs(self, temperature: float, valid: np.ndarray) -> np.ndarray:
        """``(K,)`` float32 distribution over the slots: ``softmax(score / temperature)`` on
        ``valid`` slots and exactly 0 elsewhere; one-hot on :attr:`slot` at temperature 0."""
        if temperature <= 0 or not valid.any():
            probs = np.zeros(valid.shape, dtype=np.float32)
            probs[self.slot] = 1.0
            return probs
        z = np.where(valid, self.scores / temperature, -np.inf)
        z = np.exp(z - z.max())
        return (z / z.sum()).astype(np.float32)


def slot_scores(valid: np.ndarray, slot_cost: np.ndarray) -> SlotDecision:
    """The decision that minimises ``slot_cost`` over the ``valid`` slots.

    Args:
        valid: ``(K,)`` bool, the current node's real neighbour slots (at least one).
        slot_cost: ``(K,)`` path cost to the target through each slot (``inf``: no path).

    Equal costs go to the lowest slot, i.e. the nearest neighbour.
    """
    cost = np.where(valid, slot_cost, np.inf)
    slot = int(np.argmin(cost))
    best = cost[slot]
    if not np.isfinite(best):
        return SlotDecision(slot, valid.astype(np.float64))
    scores = np.where(np.isfinite(cost), max(best, 1e-9) / np.maximum(cost, 1e-9), 0.0)
    return SlotDecision(slot, scores)


def utility_values(
    utility: np.ndarray, dist: np.ndarray, decay: float, utility_scale: float = ObservationLayout.utility_scale
) -> np.ndarray:
    """The utility planner's objective per node, as a log: ``log(min(u, utility_scale)) −
    decay · path`` (the log of ``min(u, utility_scale) · exp(-decay · path)``; a utility
    below 1 counts as 1). The utility is clipped as the observation the planner reads clips it.

    **Shapes:** ``utility (n,)`` frontier counts, ``dist (n,)`` px of path → ``(n,)`` float64.
    """
    return np.log(np.clip(utility.astype(np.float64), 1.0, utility_scale)) - decay * dist


def utility_slot_costs(
    episode: Exploration, decay: float, utility_scale: float = ObservationLayout.utility_scale
) -> np.ndarray:
    """The utility planner's choice on the episode itself: ``(K,)`` path cost through each
    slot to its target (``inf`` on invalid slots); the argmin is its greedy move.

    The target maximises ``min(u, utility_scale) · exp(-decay · path)`` over the reachable
    nodes with positive utility (the utility the planner reads from the observation); with
    none it is the nearest unvisited node, and with none of those every slot costs its edge.
    """
    graph = episode.graph
    current = episode.current_node
    valid = episode.valid_slots()
    dist = path_distances(graph.positions, graph.neighbours, graph.degree, current, lengths=graph.lengths)
    reachable = np.isfinite(dist)
    reachable[current] = False
    targets, unvisited = reachable & (graph.utility > 0), reachable & ~graph.visited
    if targets.any():
        value = utility_values(graph.utility, dist, decay, utility_scale)
        goal = int(np.argmax(np.where(targets, value, -np.inf)))
    elif unvisited.any():
        goal = int(np.argmin(np.where(unvisited, dist, np.inf)))
    else:
        return np.where(valid, graph.lengths[current], np.inf)
    from_goal = path_distances(graph.positions, graph.neighbours, graph.degree, goal, lengths=graph.lengths)
    return np.where(valid, graph.lengths[current] + from_goal[graph.neighbours[current]], np.inf)


class EpisodePlanner(Planner):
    """Base of the planners that decide on the attached env's episode.

    Subclasses implement :meth:`decide`. Class attribute :attr:`privileged` marks a
    planner that reads the ground truth (``episode.map``): allowed as a teacher and as a
    reference floor, never as a result of the method.

    Args:
        temperature: 0 writes only ``action``; > 0 also writes ``logits = score /
            temperature`` and ``probs`` over the ``K`` slots, and under the ``RANDOM``
            interaction type samples the action from ``probs``.

    Shapes:
        reads ``current_node`` / ``node_count`` (*B, 1) and ``action_mask`` (*B, K) with
        ``prod(B) == 1``; writes ``action`` (*B,) int64 [, ``probs`` / ``logits`` (*B, K)].
    """

    privileged: bool = False

    def __init__(self, temperature: float = 0.0):
        super().__init__()
        temperature = float(temperature)
        if not (math.isfinite(temperature) and temperature >= 0.0):
            raise ValueError(f"temperature must be a finite number >= 0, got {temperature!r}")
        self.temperature = temperature
        self.in_keys = [keys.CURRENT_NODE, keys.NODE_COUNT, keys.ACTION_MASK]
        self.out_keys = [keys.ACTION] + ([keys.PROBS, keys.LOGITS] if temperature > 0 else [])
        self.__dict__["_env"] = None  # not a submodule, and never pickled (see __getstate__)

    def options(self) -> dict[str, Any]:
        return {"temperature": self.temperature}

    def decide(self, episode: Exploration) -> SlotDecision:
        """The decision in the episode's current state (must not change the episode)."""
        raise NotImplementedError

    # ------------------------------------------------------------------ attachment
    def attach(self, env: Any) -> EpisodePlanner:
        """Read the episode of ``env`` (anything with an ``episode`` attribute holding an
        :class:`~grate.sim.exploration.Exploration`, e.g. an
        :class:`~grate.envs.ExplorationEnv`) from now on. Returns the planner."""
        if not hasattr(env, "episode"):
            raise TypeError(f"{type(self).__name__}.attach needs an env with an `episode` (an ExplorationEnv), got {env!r}")
        self.__dict__["_env"] = env
        return self

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_env"] = None  # the env stays in its process; attach again there
        return state

    def _episode(self, tensordict: TensorDictBase) -> Exploration:
        env = self.__dict__["_env"]
        name = type(self).__name__
        if env is None or env.episode is None:
            raise RuntimeError(
                f"{name} decides on the env's episode: call planner.attach(env) with the "
                "ExplorationEnv it acts in (after its reset)"
            )
        if tensordict.batch_size.numel() != 1:
            raise ValueError(f"{name} acts in one env at a time; got batch size {tuple(tensordict.batch_size)}")
        episode = env.episode
        current = int(tensordict.get(keys.CURRENT_NODE).reshape(-1)[0])
        count = int(tensordict.get(keys.NODE_COUNT).reshape(-1)[0])
        travelled = tensordict.get(keys.TRAVEL_DISTANCE, None)
        if travelled is not None and not math.isclose(
            float(travelled.reshape(-1)[0]), episode.travel_distance, rel_tol=1e-5, abs_tol=1e-3
        ):
            # Same node and graph size after moves that revealed nothing: only the odometer tells.
            raise RuntimeError(
                f"{name}: the tensordict ({float(travelled.reshape(-1)[0]):.1f} px travelled) is not the "
                f"state of the attached env's episode ({episode.travel_distance:.1f} px travelled); "
                "use the planner with the env it is attached to"
            )
        if (current, count) != (episode.current_node, episode.graph.num_nodes):
            layout = getattr(getattr(env, "config", None), "layout", None)
            if count < episode.graph.num_nodes and getattr(layout, "bounded", False):
                raise RuntimeError(
                    f"{name} needs the whole graph, but the observation shows a bounded view of it "
                    f"({count} of {episode.graph.num_nodes} nodes); set env.layout.bounded=false"
                )
            raise RuntimeError(
                f"{name}: the tensordict (node {current} of {count}) is not the state of the attached "
                f"env's episode (node {episode.current_node} of {episode.graph.num_nodes}); "
                "use the planner with the env it is attached to"
            )
        return episode

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        episode = self._episode(tensordict)
        decision = self.decide(episode)
        actions = np.array([decision.slot], dtype=np.int64)
        logits = None
        if self.temperature > 0:
            valid = tensordict.get(keys.ACTION_MASK).reshape(-1).cpu().numpy()
            logits = decision.logits(self.temperature, valid)[None, :]
        return write_slot_policy(tensordict, actions, logits)


def attach_planner(planner: Any, env: Any) -> None:
    """Attach every :class:`EpisodePlanner` that decides in ``planner`` to ``env``: ``planner``
    itself, and the planners and fallbacks its guards hold
    (:class:`~grate.planners.guard.NodeHistoryGuard`, nested to any depth). A planner that
    reads only the observation needs nothing."""
    if isinstance(planner, NodeHistoryGuard):
        attach_planner(planner.planner, env)
        attach_planner(planner.fallback, env)
    elif isinstance(planner, EpisodePlanner):
        planner.attach(env)
