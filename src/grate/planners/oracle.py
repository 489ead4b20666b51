"""The oracle: a **privileged** planner that knows the whole map, the floor of Table 1.

It reads the ground truth (``episode.map``), which no real planner may: a reference for
how much travel is left to win, and a teacher for imitation (a privileged teacher is
allowed in training, never at test time).

**What it knows of a map** (:func:`ground_truth_views`, computed once per map, ~0.1 s):
the informative graph of the fully known map (every free lattice node and the start, the
env's edge rule), its all-pairs path lengths, and the scan each node's LiDAR would make
(the sensor is deterministic and its rays stop at ground-truth walls, so a scan does not
depend on the belief). Free pixels seen by exactly the same set of nodes are merged into
one weighted *atom*, so covering pixels becomes covering a few thousand atoms.

**Each decision** (:meth:`OraclePlanner.decide`, ~2–10 ms):

1. weight every atom by its pixels the belief has not seen yet;
2. greedy set cover (:func:`~grate.planners.coverage.greedy_set_cover`) of that weight by
   the nodes reachable from the robot, until at most the benchmark's
   ``coverage_unseen_px`` pixels are left (none under the frontier done rule);
3. order the chosen viewpoints by an open route from the robot on path lengths
   (:func:`~grate.planners.routing.solve_open_route`);
4. take the neighbour slot ``s`` minimising ``e_s + d(n_s, v_1)`` — edge length plus the
   path length from that neighbour to the route's first viewpoint.

When no viewpoint adds a pixel (under the coverage rule the episode is over by then), it
heads for the nearest frontier node of the belief graph, so that under the frontier done
rule of training it finishes too instead of stepping in place.

It plans again after every move, so every move is one legal env action.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from grate.envs.observation import path_distances
from grate.maps.grid_map import GridMap
from grate.planners.base import register_planner
from grate.planners.coverage import greedy_set_cover
from grate.planners.episode import EpisodePlanner, SlotDecision, slot_scores
from grate.planners.routing import solve_open_route
from grate.sim.belief import FREE, OCCUPIED, UNKNOWN, new_belief, sense
from grate.sim.exploration import Exploration, SimConfig
from grate.sim.frontiers import pooled_shape
from grate.sim.graph import InformativeGraph

__all__ = ["GroundTruthViews", "OraclePlanner", "OraclePlannerConfig", "ground_truth_views"]


@dataclass(frozen=True)
class GroundTruthViews:
    """What the oracle knows of one map (``V`` graph nodes, ``P`` free pixels, ``A`` atoms).

    Attributes:
        positions: ``(V, 2)`` int32 pixel of each node of the fully known map's graph.
        node_at: ``(H, W)`` int32 node index at each pixel, -1 where there is none.
        distances: ``(V, V)`` float64 path lengths in px along the graph (``inf``: apart).
        free_pixels: ``(P,)`` int64 flat indices (``y * W + x``) of the free pixels.
        atom_of_pixel: ``(P,)`` int64 atom of each free pixel.
        atom_views: ``(A, V)`` bool, ``atom_views[a, v]``: node ``v``'s scan sees atom ``a``.
    """

    positions: np.ndarray
    node_at: np.ndarray
    distances: np.ndarray
    free_pixels: np.ndarray
    atom_of_pixel: np.ndarray
    atom_views: np.ndarray


def ground_truth_views(grid_map: GridMap, config: SimConfig = SimConfig()) -> GroundTruthViews:
    """The oracle's model of ``grid_map`` under the simulator settings ``config``."""
    free = grid_map.free
    h, w = free.shape
    truth = np.where(free, FREE, OCCUPIED).astype(np.uint8)
    graph = InformativeGraph(free.shape, grid_map.start, config.graph)
    no_frontiers = np.zeros(pooled_shape(free.shape, config.graph.frontier_cell), dtype=bool)
    graph.update(truth, no_frontiers, (0, 0, w - 1, h - 1))
    positions = graph.positions.copy()
    v = positions.shape[0]
    node_at = np.full((h, w), -1, dtype=np.int32)
    node_at[positions[:, 1], positions[:, 0]] = np.arange(v, dtype=np.int32)
    distances = path_distances(positions, graph.neighbours, graph.degree, np.arange(v))

    free_pixels = np.flatnonzero(free.ravel())
    pixel_index = np.full(h * w, -1, dtype=np.int64)
    pixel_index[free_pixels] = np.arange(free_pixels.size)
    # Bit v of a pixel's signature: node v's scan sees the pixel.
    words = (v + 63) // 64
    signature = np.zeros((free_pixels.size, words), dtype=np.uint64)
    scratch = new_belief(free.shape)
    for node, (x, y) in enumerate(positions):
        _, _, x0, y0, x1, y1 = sense(free, scratch, int(x), int(y), config.sensor_range, config.n_rays)
        box = scratch[y0 : y1 + 1, x0 : x1 + 1]
        rows, cols = np.nonzero(box == FREE)
        seen = pixel_index[(rows + y0) * w + cols + x0]
        signature[seen, node >> 6] |= np.uint64(1) << np.uint64(node & 63)
        box[:] = UNKNOWN
    packed = np.ascontiguousarray(signature).view(np.dtype((np.void, 8 * words))).ravel()
    unique, atom_of_pixel = np.unique(packed, return_inverse=True)
    atom_bits = unique.view(np.uint64).reshape(-1, words)  # (A, words)
    nodes = np.arange(v)
    atom_views = (atom_bits[:, nodes >> 6] >> (nodes & 63).astype(np.uint64)) & np.uint64(1) == 1
    return GroundTruthViews(positions, node_at, distances, free_pixels, atom_of_pixel.ravel(), atom_views)


@dataclass
class OraclePlannerConfig:
    """Options of :class:`OraclePlanner` (mirrored by ``conf/planner/oracle.yaml``).

    Args:
        name: registry name.
        temperature: 0 greedy; > 0 also emits ``probs`` / ``logits``.
    """

    name: str = "oracle"
    temperature: float = 0.0


@register_planner("oracle", config=OraclePlannerConfig)
class OraclePlanner(EpisodePlanner):
    """**Privileged**: greedy set cover of the unseen ground truth, ordered by a route.

    See :mod:`grate.planners.oracle`. As a policy it needs :meth:`attach` (the evaluation
    runner attaches it); as a teacher, :meth:`decide` labels any
    :class:`~grate.sim.exploration.Exploration` state.

    Args:
        temperature: 0 acts greedily; > 0 also writes ``probs`` and ``logits``
            (scores ``C_min / C_s``, ``C_s`` the path cost to the first viewpoint via slot
            ``s``).

    Examples:
        >>> from grate.maps import generate_dungeon
        >>> episode = Exploration(generate_dungeon(0, 320, 240))
        >>> decision = OraclePlanner().decide(episode)
        >>> bool(episode.valid_slots()[decision.slot])
        True
    """

    privileged = True

    def __init__(self, temperature: float = 0.0):
        super().__init__(temperature=temperature)
        self._views: tuple[GridMap, SimConfig, GroundTruthViews] | None = None

    def __getstate__(self) -> dict[str, Any]:
        state = super().__getstate__()
        state["_views"] = None  # rebuilt from the map where needed
        return state

    def views(self, episode: Exploration) -> GroundTruthViews:
        """The ground-truth model of the episode's map (cached for the last map)."""
        if self._views is None or self._views[0] is not episode.map or self._views[1] != episode.config:
            self._views = (episode.map, episode.config, ground_truth_views(episode.map, episode.config))
        return self._views[2]

    def decide(self, episode: Exploration) -> SlotDecision:
        views = self.views(episode)
        valid = episode.valid_slots()
        graph = episode.graph
        x, y = episode.position
        robot = int(views.node_at[y, x])
        unseen = episode.belief.ravel()[views.free_pixels] == UNKNOWN
        weight = np.bincount(views.atom_of_pixel[unseen], minlength=views.atom_views.shape[0])
        reachable = np.isfinite(views.distances[robot])
        # Under the coverage rule the episode ends with coverage_unseen_px pixels unseen;
        # under the frontier rule small unseen pockets still hold frontier: cover them all.
        leave = episode.config.coverage_unseen_px if episode.config.done_rule == "coverage" else 0
        chosen = greedy_set_cover(views.atom_views[:, reachable], weight, leave=leave, min_gain=1.0)
        neighbours = graph.neighbours[episode.current_node]
        neighbour_pixels = graph.positions[neighbours]
        edge = np.hypot(*(neighbour_pixels - graph.positions[episode.current_node]).T.astype(np.float64))
        if chosen.size == 0:
            return self._finish(episode, valid, edge)
        stops = np.concatenate([[robot], np.flatnonzero(reachable)[chosen]])
        order = solve_open_route(views.distances[np.ix_(stops, stops)])
        first = stops[order[1]]
        to_first = views.distances[views.node_at[neighbour_pixels[:, 1], neighbour_pixels[:, 0]], first]
        return slot_scores(valid, edge + to_first)

    @staticmethod
    def _finish(episode: Exploration, valid: np.ndarray, edge: np.ndarray) -> SlotDecision:
        """No viewpoint adds a pixel, yet the episode goes on (frontier rule: frontier cells
        next to pixels no node sees): the nearest frontier node of the belief graph, else the
        nearest move."""
        graph = episode.graph
        current = episode.current_node
        dist = path_distances(graph.positions, graph.neighbours, graph.degree, current)
        target = (graph.utility > 0) & np.isfinite(dist) & (np.arange(graph.num_nodes) != current)
        if not target.any():
            return slot_scores(valid, edge)
        goal = int(np.argmin(np.where(target, dist, np.inf)))
        from_goal = path_distances(graph.positions, graph.neighbours, graph.degree, goal)
        return slot_scores(valid, edge + from_goal[graph.neighbours[current]])
