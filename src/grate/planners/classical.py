"""Classical frontier planners on the env's informative graph: nearest frontier and utility.

Both planners read the graph from the observation (node pixels, utilities, guideposts and
the neighbour table), compute shortest paths on it with
:func:`scipy.sparse.csgraph.dijkstra` (edge weight = Euclidean length in pixels) and move
one hop along the best path; they replan every step and keep no state.

* **Nearest frontier** (Yamauchi 1997): the target is the closest node (by path cost)
  with positive utility, other than the current node. Costs within 0.05 px of each other
  are ties, broken towards the higher utility (then the lower node index): on the
  lattice many costs are exactly equal, and an index tie-break makes the robot zig-zag
  across corridors (a third more travel on 100 training maps).
* **Utility** (González-Baños & Latombe 2002): the target maximises
  ``utility · exp(-λ · path cost)``; λ (``decay``) is per pixel.

**First hop.** Lattice routes often tie: three collinear 18 px edges cost what the one
54 px edge beside them costs. ``first_hop="path"`` (the default) moves to the first node
of the shortest path Dijkstra returns to the best target, along a straight run its
farthest node; ``first_hop="nearest"`` moves to the nearest neighbour slot through which
a best target is reached (the first slot of the best score below; slots are sorted
nearest first) and decides again from there: on the benchmark maps the utility planner
travels 0.5 % less with it (README, "Which first hop"), at the cost of a second Dijkstra.

**Fallback.** Targets are the nodes with positive utility reachable from the current
node. If there is none, both planners head for the nearest reachable unvisited node
(guidepost 0) instead; if every reachable node has been visited, they take slot 0 (the
nearest neighbour) and score all valid slots equally.

**Scores and the soft policy** (``temperature > 0``). Each valid neighbour slot ``s``
(neighbour node ``n_s``, edge length ``e_s``) is scored by the best target reachable
through it, with path cost ``c_s(t) = e_s + d(n_s, t)`` (one Dijkstra from all ``K``
neighbours at once):

* utility: ``V_s = max_t u_t · exp(-λ · c_s(t))``, and ``score_s = V_s / max_s' V_s'``;
* nearest: ``C_s = min_t c_s(t)``, and ``score_s = min_s' C_s' / C_s``;

so ``score`` lies in ``[0, 1]``, equals 1 for the best slot(s) (the greedy first hop) and
0 for a slot through which no target can be reached; relative, so one temperature
suits maps of any size. The planner writes ``logits = score / temperature`` on valid
slots and ``-1e8`` on invalid ones (finite, like ``MaskedCategorical(neg_inf=-1e8)``) and
``probs = softmax(logits)``, exactly 0 on invalid slots. The action is the greedy first
hop, unless the interaction type is ``RANDOM`` (e.g. inside a TorchRL collector, or
under ``set_exploration_type(ExplorationType.RANDOM)``), in which case it is drawn from
``probs``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from tensordict import TensorDictBase
from tensordict.nn import InteractionType, interaction_type

from grate import keys
from grate.envs.observation import UTILITY_COLUMN, VISITED_COLUMN, ObservationLayout
from grate.planners.base import GRAPH_KEYS, Planner, register_planner

__all__ = [
    "DEFAULT_UTILITY_DECAY",
    "INVALID_LOGIT",
    "FrontierPlanner",
    "NearestFrontierPlanner",
    "NearestPlannerConfig",
    "UtilityPlanner",
    "UtilityPlannerConfig",
    "write_slot_policy",
]

logger = logging.getLogger(__name__)

INVALID_LOGIT = -1e8
"""Logit written on invalid neighbour slots (its probability is exactly 0)."""

FIRST_HOPS = ("path", "nearest")
"""``first_hop`` choices: the first node of the shortest path to the target, as Dijkstra
returns it, or the nearest neighbour slot through which a best target is reached."""

FIRST_HOP_TOLERANCE = 1e-9
"""Log-values within this of the best count as equal for ``first_hop="nearest"`` (float
rounding of equal path sums on the lattice)."""

DEFAULT_UTILITY_DECAY = 0.015
"""Default λ of the utility planner, per pixel: the value of a target halves every 46 px of
path. Chosen on 200 training maps (``dungeon/train``, not the test set): travel distance
is flat within 1 % for λ in [0.0075, 0.03] and rises below it (λ = 0.003: +7.5 %); the
kinematic travel time is lowest at 0.0075–0.01, about 1 % below its value at 0.015."""


@dataclass
class _Graph:
    """One decoded observation (``n`` real nodes, ``K`` slots).

    Attributes:
        matrix: ``(n, n)`` CSR edge lengths in px.
        utility: ``(n,)`` frontier counts (clipped at the layout's ``utility_scale``).
        visited: ``(n,)`` guideposts.
        current: index of the current node.
        slot_nodes: ``(S,)`` neighbour node of each valid slot of the current node.
        slot_index: ``(S,)`` slot index of each of them (``S`` ≤ ``K``).
        slot_length: ``(S,)`` edge length of each of them in px.
    """

    matrix: csr_matrix
    utility: np.ndarray
    visited: np.ndarray
    current: int
    slot_nodes: np.ndarray
    slot_index: np.ndarray
    slot_length: np.ndarray


def _decode(
    features: np.ndarray,
    positions: np.ndarray,
    neighbours: np.ndarray,
    edge_mask: np.ndarray,
    current: int,
    count: int,
    action_mask: np.ndarray,
    layout: ObservationLayout,
) -> _Graph:
    """Rebuild the graph of one observation.

    **Shapes:** ``features (N, F)``, ``positions (N, 2)`` px, ``neighbours`` / ``edge_mask``
    ``(N, K)``, ``action_mask (K,)``.
    """
    n = int(count)
    positions = positions[:n].astype(np.float64)
    # Utilities are integer frontier counts: rounding undoes the normalisation exactly (the
    # feature is clipped at 1, so counts above utility_scale read as utility_scale).
    utility = np.rint(features[:n, UTILITY_COLUMN].astype(np.float64) * layout.utility_scale)
    visited = features[:n, VISITED_COLUMN] > 0.5
    real = edge_mask[:n] & (neighbours[:n] < n)  # (n, K); padded slots never point past n
    rows = np.nonzero(real)[0]  # row-major, so already sorted by source node
    cols = neighbours[:n][real].astype(np.int64)
    length = np.hypot(*(positions[rows] - positions[cols]).T)
    length = np.maximum(length, 1e-6)  # csgraph ignores zero-weight entries
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(real.sum(axis=1), out=indptr[1:])
    matrix = csr_matrix((length, cols, indptr), shape=(n, n))
    slot_index = np.nonzero(action_mask)[0]
    slot_nodes = neighbours[current, slot_index].astype(np.int64)
    keep = slot_nodes < n
    slot_index, slot_nodes = slot_index[keep], slot_nodes[keep]
    slot_length = np.hypot(*(positions[slot_nodes] - positions[current]).T).reshape(-1)
    return _Graph(matrix, utility, visited, int(current), slot_nodes, slot_index, slot_length)


class FrontierPlanner(Planner):
    """Common machinery of the graph planners: decoding, Dijkstra, first hop, soft scores.

    Subclasses define the objective through :meth:`_log_value`: the log of the value of
    reaching target nodes at the given path costs (higher is better).

    Args:
        temperature: 0 acts greedily and writes only ``action``; > 0 also writes
            ``probs`` and ``logits`` over the ``K`` slots (see the module docstring).
        layout: the observation layout of the env (for the coordinate and utility scales).
        first_hop: ``"path"`` or ``"nearest"`` (see the module docstring).
    """

    def __init__(self, temperature: float = 0.0, layout: ObservationLayout | None = None, first_hop: str = "path"):
        super().__init__()
        temperature = float(temperature)
        if not (math.isfinite(temperature) and temperature >= 0.0):
            raise ValueError(f"temperature must be a finite number >= 0, got {temperature!r}")
        if first_hop not in FIRST_HOPS:
            raise ValueError(f"first_hop must be one of {', '.join(map(repr, FIRST_HOPS))}, got {first_hop!r}")
        self.temperature = temperature
        self.first_hop = first_hop
        self.layout = ObservationLayout() if layout is None else layout
        self.in_keys = list(GRAPH_KEYS)
        self.out_keys = [keys.ACTION] + ([keys.PROBS, keys.LOGITS] if temperature > 0 else [])

    def options(self) -> dict[str, Any]:
        return {"temperature": self.temperature, "first_hop": self.first_hop}

    # ------------------------------------------------------------------ objective
    def _log_value(self, utility: np.ndarray, cost: np.ndarray) -> np.ndarray:
        """Log-value of targets with ``utility`` (broadcast) reached at path ``cost``."""
        raise NotImplementedError

    def _targets(self, graph: _Graph, dist: np.ndarray) -> np.ndarray:
        """``(n,)`` target weights: utility where positive (reachable, not the current node);
        else 1 on reachable unvisited nodes; else all zero."""
        reachable = np.isfinite(dist)
        reachable[graph.current] = False
        weights = np.where(reachable & (graph.utility > 0), graph.utility, 0.0)
        if not weights.any():
            weights = (reachable & ~graph.visited).astype(np.float64)
        return weights

    # ---------------------------------------------------------------------- plan
    def _plan_one(self, graph: _Graph) -> tuple[int, np.ndarray | None]:
        """Greedy slot, and the ``(S,)`` normalised scores of the valid slots when soft."""
        if graph.slot_index.size == 0:
            return 0, None
        dist, pred = dijkstra(graph.matrix, directed=True, indices=graph.current, return_predecessors=True)
        weights = self._targets(graph, dist)
        targets = np.nonzero(weights)[0]
        if targets.size == 0:
            slot = int(graph.slot_index[0])
            scores = np.ones(graph.slot_index.size) if self.temperature > 0 else None
            return slot, scores
        best = None
        if self.temperature > 0 or self.first_hop == "nearest":
            # (S, n) costs from each neighbour; (S, T) through each slot to each target.
            from_slots = dijkstra(graph.matrix, directed=True, indices=graph.slot_nodes)
            cost = graph.slot_length[:, None] + from_slots[:, targets]
            best = self._log_value(weights[targets][None, :], cost).max(axis=1)  # (S,)
        if self.first_hop == "nearest":
            # Slots are sorted nearest first: the first one on a best route is the shortest hop.
            slot = int(graph.slot_index[np.argmax(best >= best.max() - FIRST_HOP_TOLERANCE)])
        else:
            log_value = self._log_value(weights[targets], dist[targets])
            hop = int(targets[np.argmax(log_value)])
            while pred[hop] != graph.current:
                hop = int(pred[hop])
            slot = int(graph.slot_index[np.nonzero(graph.slot_nodes == hop)[0][0]])
        return slot, (None if best is None or self.temperature <= 0 else self._normalise(best))

    def _normalise(self, best_log_value: np.ndarray) -> np.ndarray:
        top = best_log_value.max()
        return np.exp(best_log_value - top)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        features = tensordict.get(keys.NODE_FEATURES)
        n_max, k = features.shape[-2], tensordict.get(keys.NEIGHBOURS).shape[-1]
        flat = (-1,)

        def array(key, *tail):
            return tensordict.get(key).reshape(flat + tail).detach().cpu().numpy()

        features_np = array(keys.NODE_FEATURES, n_max, features.shape[-1])
        positions = array(keys.NODE_POSITIONS, n_max, 2)
        neighbours = array(keys.NEIGHBOURS, n_max, k)
        edge_mask = array(keys.EDGE_MASK, n_max, k)
        current = array(keys.CURRENT_NODE)
        count = array(keys.NODE_COUNT)
        action_mask = array(keys.ACTION_MASK, k)
        size = features_np.shape[0]
        actions = np.zeros(size, dtype=np.int64)
        soft = self.temperature > 0
        logits = np.full((size, k), INVALID_LOGIT, dtype=np.float32) if soft else None
        for b in range(size):
            graph = _decode(
                features_np[b], positions[b], neighbours[b], edge_mask[b], int(current[b]), int(count[b]), action_mask[b], self.layout
            )
            actions[b], scores = self._plan_one(graph)
            if soft:
                if scores is None:  # no valid slot at all: a flat distribution
                    logits[b] = 0.0
                else:
                    logits[b, graph.slot_index] = scores / self.temperature
        return write_slot_policy(tensordict, actions, logits)


def write_slot_policy(tensordict: TensorDictBase, actions: np.ndarray, logits: np.ndarray | None) -> TensorDictBase:
    """Write a planner's decisions into ``tensordict``: ``action``, and with ``logits`` also
    ``probs`` (their softmax, exactly 0 on slots at :data:`INVALID_LOGIT`); under the
    ``RANDOM`` interaction type the action is then drawn from ``probs``.

    **Shapes:** ``actions (M,)`` int64 and ``logits (M, K)`` float32 with ``M`` the number of
    elements of ``tensordict.batch_size``; written as ``(*B,)`` and ``(*B, K)``.
    """
    batch = tensordict.batch_size
    device = tensordict.get(keys.ACTION_MASK).device
    action = torch.from_numpy(actions).to(device)
    if logits is not None:
        k = logits.shape[-1]
        logits_t = torch.from_numpy(logits).to(device)
        probs = torch.softmax(logits_t, dim=-1)
        # Exact zeros on invalid slots (softmax of -1e8 underflows, but make it explicit).
        valid = torch.from_numpy(logits > INVALID_LOGIT).to(device)
        probs = torch.where(valid | ~valid.any(-1, keepdim=True), probs, torch.zeros_like(probs))
        if interaction_type() is InteractionType.RANDOM:
            action = torch.multinomial(probs, 1).squeeze(-1)
        tensordict.set(keys.PROBS, probs.reshape(batch + (k,)))
        tensordict.set(keys.LOGITS, logits_t.reshape(batch + (k,)))
    tensordict.set(keys.ACTION, action.reshape(batch))
    return tensordict


@dataclass
class NearestPlannerConfig:
    """Options of :class:`NearestFrontierPlanner` (mirrored by ``conf/planner/nearest.yaml``).

    Args:
        name: registry name.
        temperature: 0 greedy; > 0 also emits ``probs`` / ``logits``.
        first_hop: ``"path"`` (Dijkstra's first node) or ``"nearest"`` (the nearest slot on a best route).
    """

    name: str = "nearest"
    temperature: float = 0.0
    first_hop: str = "path"


@register_planner("nearest", config=NearestPlannerConfig)
class NearestFrontierPlanner(FrontierPlanner):
    """Nearest-frontier exploration (Yamauchi 1997) on the informative graph.

    Moves towards the node with positive utility that is closest by shortest path on the
    current graph (excluding the current node); see :mod:`grate.planners.classical` for
    the fallback and the soft scores (``score_s = min_s' C_s' / C_s``, ``C_s`` the path
    cost to the nearest target through slot ``s``).

    Args:
        temperature: 0 acts greedily; > 0 also writes ``probs`` and ``logits``.
        layout: the env's observation layout (coordinate and utility scales).

    Shapes:
        reads ``node_features`` (*B, N, F), ``node_positions`` (*B, N, 2), ``neighbours`` / ``edge_mask`` (*B, N, K),
        ``current_node`` / ``node_count`` (*B, 1), ``action_mask`` (*B, K);
        writes ``action`` (*B,) int64 [, ``probs`` / ``logits`` (*B, K)].

    Examples:
        >>> from grate.envs import ExplorationEnv
        >>> env = ExplorationEnv(seed=0, max_steps=8)
        >>> rollout = env.rollout(8, policy=NearestFrontierPlanner())
        >>> rollout["action"].dtype
        torch.int64
    """

    TIE_BREAK = 0.05
    """Largest utility bonus in px: costs closer than this count as ties, won by utility."""

    def _log_value(self, utility: np.ndarray, cost: np.ndarray) -> np.ndarray:
        # Path cost, with near-ties (a lattice has many equal costs) broken towards the
        # target of higher utility: a bonus of at most TIE_BREAK px (utility ≤ utility_scale).
        return -cost + (self.TIE_BREAK / self.layout.utility_scale) * utility

    def _normalise(self, best_log_value: np.ndarray) -> np.ndarray:
        cost = np.maximum(-best_log_value, 0.0)  # (S,) cost to the nearest target via each slot (inf: none)
        return np.where(np.isfinite(cost), cost.min() / np.maximum(cost, 1e-12), 0.0)


@dataclass
class UtilityPlannerConfig:
    """Options of :class:`UtilityPlanner` (mirrored by ``conf/planner/utility.yaml``).

    Args:
        name: registry name.
        temperature: 0 greedy; > 0 also emits ``probs`` / ``logits``.
        decay: λ per pixel in ``utility · exp(-λ · path cost)``.
        first_hop: ``"path"`` (Dijkstra's first node) or ``"nearest"`` (the nearest slot on a best route).
    """

    name: str = "utility"
    temperature: float = 0.0
    decay: float = DEFAULT_UTILITY_DECAY
    first_hop: str = "path"


@register_planner("utility", config=UtilityPlannerConfig)
class UtilityPlanner(FrontierPlanner):
    """Utility-driven exploration (González-Baños & Latombe 2002) on the informative graph.

    Moves towards the node maximising ``utility · exp(-λ · path cost)`` (``λ`` =
    ``decay``, per pixel); λ → 0 chases the largest utility anywhere, large λ approaches
    the nearest-frontier planner. See :mod:`grate.planners.classical` for the fallback and
    the soft scores (``score_s = V_s / max_s' V_s'``).

    Args:
        temperature: 0 acts greedily; > 0 also writes ``probs`` and ``logits``.
        decay: λ, per pixel of path cost (default :data:`DEFAULT_UTILITY_DECAY`).
        layout: the env's observation layout (coordinate and utility scales).
        first_hop: ``"path"`` or ``"nearest"`` (see :mod:`grate.planners.classical`).

    Shapes:
        as :class:`NearestFrontierPlanner`.

    Examples:
        >>> from grate.envs import ExplorationEnv
        >>> env = ExplorationEnv(seed=0, max_steps=8)
        >>> td = UtilityPlanner(temperature=0.5)(env.reset())
        >>> float(td["probs"].sum())
        1.0
    """

    def __init__(
        self,
        temperature: float = 0.0,
        decay: float = DEFAULT_UTILITY_DECAY,
        layout: ObservationLayout | None = None,
        first_hop: str = "path",
    ):
        super().__init__(temperature=temperature, layout=layout, first_hop=first_hop)
        decay = float(decay)
        if not (math.isfinite(decay) and decay >= 0.0):
            raise ValueError(f"decay (λ, per pixel) must be a finite number >= 0, got {decay!r}")
        self.decay = decay

    def options(self) -> dict[str, Any]:
        return {**super().options(), "decay": self.decay}

    def _log_value(self, utility: np.ndarray, cost: np.ndarray) -> np.ndarray:
        return np.log(utility) - self.decay * cost
