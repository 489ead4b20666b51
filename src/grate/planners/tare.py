"""A TARE-style local planner (Cao et al. 2021, TARE's local planner in 2D) on the informative graph.

TARE plans inside a local horizon around the robot: viewpoints that together cover the
frontier in the horizon, visited in the order of a travelling-salesman route from the
robot, whose start the robot executes; beyond the horizon a coarse global plan decides
where to go. On our graph, each decision:

1. **Viewpoint candidates**: nodes with positive utility whose path distance from the robot
   is at most ``horizon`` (``None``: every reachable node, the global variant).
2. **Coverage**: the frontier cells each candidate sees — within the utility range, in line
   of sight on the belief: the test behind the graph's utilities
   (:func:`visible_frontiers`).
3. **Viewpoints**: a greedy set cover of those frontier cells
   (:func:`~grate.planners.coverage.greedy_set_cover`); a viewpoint must add at least
   ``min_gain`` cells.
4. **Route**: an open route from the robot through the viewpoints on graph path lengths
   (:func:`~grate.planners.routing.solve_open_route`). When positive-utility nodes lie
   beyond the horizon, the route ends at the best of them (TARE's local path joins its
   global path), so the local order already heads towards the rest of the map.
5. **Move**: the neighbour slot ``s`` minimising ``e_s + d(n_s, v_1)`` towards the route's
   first viewpoint.

Without a viewpoint (no candidate in the horizon adds ``min_gain`` cells) it heads for the
best frontier node (the utility planner's ``utility · exp(-λ · path)``), and with no
frontier node left for the nearest unvisited node.

The planner reads the robot's own knowledge only — the graph, the frontier cells and the
belief of the episode (:class:`~grate.planners.episode.EpisodePlanner`) — never the map.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Optional

import numba
import numpy as np

from grate.envs.observation import path_distances
from grate.planners.base import register_planner
from grate.planners.classical import DEFAULT_UTILITY_DECAY
from grate.planners.coverage import greedy_set_cover
from grate.planners.episode import EpisodePlanner, SlotDecision, slot_scores, utility_values
from grate.planners.routing import solve_open_route
from grate.sim.belief import first_blocking_code
from grate.sim.exploration import Exploration

__all__ = ["TareLocalPlanner", "TarePlannerConfig", "visible_frontiers"]

DEFAULT_HORIZON = 160.0
"""Default local horizon in px of path: twice the 80 px sensor range."""

TIE_BREAK = 0.05
"""Largest utility bonus in px on the route's first leg (ties go to the higher utility)."""

UTILITY_SCALE = 50.0
"""Utility at which the tie-break bonus is full (the observation's utility scale)."""


@numba.njit(cache=True, nogil=True)
def visible_frontiers(belief, viewpoints, frontiers, utility_range):
    """Which frontier cells each viewpoint sees: within ``utility_range`` px and with a
    clear line of sight on the belief (the rule of the graph's utilities).

    **Shapes:** ``belief (H, W)`` uint8, ``viewpoints (C, 2)`` and ``frontiers (F, 2)`` int
    pixels → ``(C, F)`` bool.
    """
    c = viewpoints.shape[0]
    f = frontiers.shape[0]
    sees = np.zeros((c, f), dtype=np.bool_)
    r2 = utility_range * utility_range
    for i in range(c):
        x = viewpoints[i, 0]
        y = viewpoints[i, 1]
        for j in range(f):
            dx = frontiers[j, 0] - x
            dy = frontiers[j, 1] - y
            if dx * dx + dy * dy <= r2:
                sees[i, j] = first_blocking_code(belief, x, y, frontiers[j, 0], frontiers[j, 1]) == 1
    return sees


@dataclass
class TarePlannerConfig:
    """Options of :class:`TareLocalPlanner` (mirrored by ``conf/planner/tare_local.yaml``).

    Args:
        name: registry name.
        temperature: 0 greedy; > 0 also emits ``probs`` / ``logits``.
        horizon: local horizon, px of path from the robot; None: global (no horizon).
        min_gain: a viewpoint must add at least this many frontier cells to the cover.
        decay: λ per px of the fallback beyond the horizon, ``utility · exp(-λ · path)``.
    """

    name: str = "tare_local"
    temperature: float = 0.0
    horizon: Optional[float] = DEFAULT_HORIZON
    min_gain: int = 3
    decay: float = DEFAULT_UTILITY_DECAY


@register_planner("tare_local", config=TarePlannerConfig)
class TareLocalPlanner(EpisodePlanner):
    """TARE-style local planning: cover the frontier in the horizon, follow the route.

    See :mod:`grate.planners.tare`. As a policy it needs :meth:`attach` (the evaluation
    runner attaches it); :meth:`decide` labels any
    :class:`~grate.sim.exploration.Exploration` state (an imitation teacher).

    Args:
        temperature: 0 acts greedily; > 0 also writes ``probs`` and ``logits`` (scores
            ``C_min / C_s``, ``C_s`` the path cost to the first viewpoint via slot ``s``).
        horizon: px of path; None for the global variant.
        min_gain: smallest number of new frontier cells a viewpoint must add.
        decay: λ per px of the fallback beyond the horizon.

    Examples:
        >>> from grate.maps import generate_dungeon
        >>> episode = Exploration(generate_dungeon(0, 320, 240))
        >>> decision = TareLocalPlanner().decide(episode)
        >>> bool(episode.valid_slots()[decision.slot])
        True
    """

    def __init__(
        self,
        temperature: float = 0.0,
        horizon: float | None = DEFAULT_HORIZON,
        min_gain: int = 3,
        decay: float = DEFAULT_UTILITY_DECAY,
    ):
        super().__init__(temperature=temperature)
        if horizon is not None and not (math.isfinite(float(horizon)) and float(horizon) > 0):
            raise ValueError(f"horizon must be a positive number of px (or None for no horizon), got {horizon!r}")
        if not (math.isfinite(float(decay)) and float(decay) >= 0):
            raise ValueError(f"decay (λ, per pixel) must be a finite number >= 0, got {decay!r}")
        self.horizon = None if horizon is None else float(horizon)
        self.min_gain = int(min_gain)
        self.decay = float(decay)

    def options(self) -> dict[str, Any]:
        return {"temperature": self.temperature, "horizon": self.horizon, "min_gain": self.min_gain, "decay": self.decay}

    def decide(self, episode: Exploration) -> SlotDecision:
        graph = episode.graph
        n, current = graph.num_nodes, episode.current_node
        positions = graph.positions
        dist = path_distances(positions, graph.neighbours, graph.degree, current)  # (n,)
        target = (graph.utility > 0) & np.isfinite(dist) & (np.arange(n) != current)
        local = target & (dist <= self.horizon) if self.horizon is not None else target
        value = utility_values(graph.utility, dist, self.decay)
        beyond = target & ~local
        # The best frontier node beyond the horizon is where the local route ends.
        exit_node = int(np.argmax(np.where(beyond, value, -np.inf))) if beyond.any() else None
        goal = self._first_viewpoint(episode, np.flatnonzero(local), exit_node)
        if goal is None and target.any():
            goal = int(np.argmax(np.where(target, value, -np.inf)))
        if goal is None:
            unvisited = np.flatnonzero(~graph.visited & np.isfinite(dist))
            goal = int(unvisited[np.argmin(dist[unvisited])]) if unvisited.size else None
        valid = episode.valid_slots()
        neighbours = graph.neighbours[current]
        edge = np.hypot(*(positions[neighbours] - positions[current]).T.astype(np.float64))
        if goal is None:  # everything reachable is visited: the nearest move
            return slot_scores(valid, edge)
        from_goal = path_distances(positions, graph.neighbours, graph.degree, goal)
        return slot_scores(valid, edge + from_goal[neighbours])

    def _first_viewpoint(self, episode: Exploration, candidates: np.ndarray, exit_node: int | None) -> int | None:
        """The first viewpoint of the route through the cover of the candidates' frontier
        cells (None: no candidate adds ``min_gain`` cells)."""
        if candidates.size == 0:
            return None
        graph = episode.graph
        sees = visible_frontiers(
            episode.belief, graph.positions[candidates], episode.frontiers, float(episode.config.graph.utility_range)
        )
        chosen = candidates[greedy_set_cover(sees.T, np.ones(sees.shape[1]), min_gain=self.min_gain)]
        if chosen.size == 0:
            return None
        stops = np.concatenate([[episode.current_node], chosen] + ([[exit_node]] if exit_node is not None else []))
        dist = path_distances(graph.positions, graph.neighbours, graph.degree, stops)[:, stops]  # (S, S)
        if exit_node is not None:
            # Entering or leaving the exit costs a constant more than any route: the shortest
            # route enters it once and never leaves, i.e. ends there.
            big = 2.0 * dist[np.isfinite(dist)].sum() + 1.0
            dist[-1, :-1] += big
            dist[:-1, -1] += big
        # Routes of equal length (common on the lattice) start at the viewpoint of higher
        # utility, not at the lower node index: a bonus of at most TIE_BREAK px on the first leg.
        bonus = TIE_BREAK * np.minimum(graph.utility[stops] / UTILITY_SCALE, 1.0)
        bonus[0] = 0.0
        dist[0] -= bonus
        dist[:, 0] -= bonus
        order = solve_open_route(dist)
        return int(stops[order[1]])
