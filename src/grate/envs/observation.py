"""The padded, fixed-size graph observation shared by the TorchRL and Gymnasium envs.

Node features are robot-centred and independent of the map's size, so one policy serves
maps of any extent: a node's row of ``NODE_FEATURES`` is

=====  ==================  =====================================================
col    name                value
=====  ==================  =====================================================
0, 1   ``dx``, ``dy``      ``(p - p_robot) / position_scale``  (px → units of 100 px)
2      ``utility``         ``min(utility / utility_scale, 1)``
3      ``visited``         1 once the robot has stood on the node (the guidepost)
4      ``current``         1 on the node the robot stands on
5      ``path_distance``   shortest-path length from the robot along graph edges,
                           ``/ position_scale``, capped at ``distance_cap``
                           (also for nodes the robot cannot reach)
=====  ==================  =====================================================

Absolute node positions in pixels travel beside them in ``NODE_POSITIONS`` for planners
and transforms that work in map coordinates (the classical planners, Kalman fusion).

A graph with more nodes than ``max_nodes`` raises :class:`NodeLimitError`, or with
``bounded`` set is shown as a full-density window around the robot plus a rarefied rest
(:mod:`grate.envs.window`); ``node_count`` and ``current_node`` then count and index the
rows shown.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Optional

import numba
import numpy as np
import torch

from grate import keys
from grate.envs.window import bounded_view
from grate.sim.exploration import Exploration

__all__ = [
    "FEATURE_NAMES",
    "SQUARE_SYMMETRIES",
    "NodeLimitError",
    "ObservationLayout",
    "build_observation",
    "path_distances",
    "reflect_offsets",
]

#: Column names of ``NODE_FEATURES``, in order (see the module docstring).
FEATURE_NAMES = ("dx", "dy", "utility", "visited", "current", "path_distance")
UTILITY_COLUMN = FEATURE_NAMES.index("utility")
VISITED_COLUMN = FEATURE_NAMES.index("visited")
CURRENT_COLUMN = FEATURE_NAMES.index("current")
PATH_DISTANCE_COLUMN = FEATURE_NAMES.index("path_distance")
DX_COLUMN, DY_COLUMN = FEATURE_NAMES.index("dx"), FEATURE_NAMES.index("dy")

SQUARE_SYMMETRIES = torch.tensor([[fx, fy, swap] for swap in (0, 1) for fy in (0, 1) for fx in (0, 1)], dtype=torch.bool)
"""``(8, 3)`` bool: the 8 symmetries of the square as (negate ``dx``, negate ``dy``, then swap
them); row 0 is the identity."""


def reflect_offsets(features: torch.Tensor, symmetry: torch.Tensor) -> torch.Tensor:
    """``features`` with each state's robot-centred offsets mapped by one symmetry of the square.

    Every other column (distances, utility, flags) is invariant under these maps, and so is
    the slot order, which follows the neighbour table, not directions.

    **Shapes:** ``features (*B, N, F)``, ``symmetry (*B, 3)`` bool (rows of
    :data:`SQUARE_SYMMETRIES`) → a new ``(*B, N, F)`` tensor.
    """
    signs = torch.where(symmetry[..., :2], -1.0, 1.0).to(features.dtype)  # (*B, 2)
    dx, dy = features[..., DX_COLUMN] * signs[..., :1], features[..., DY_COLUMN] * signs[..., 1:]
    swap = symmetry[..., 2:]
    features = features.clone()
    features[..., DX_COLUMN] = torch.where(swap, dy, dx)
    features[..., DY_COLUMN] = torch.where(swap, dx, dy)
    return features


class NodeLimitError(RuntimeError):
    """The graph outgrew the observation's ``max_nodes`` padding."""


@dataclass(frozen=True)
class ObservationLayout:
    """Padding sizes and the normalisation constants of node features.

    Args:
        max_nodes: ``N``, rows of the padded node tables.
        k: ``K``, neighbour slots per node.
        position_scale: pixels per unit of the relative coordinates and path distances.
        utility_scale: utility is divided by this and clipped to 1.
        distance_cap: path distances (in units of ``position_scale``) are clipped to this;
            unreachable nodes get it too.
        bounded: a graph larger than ``max_nodes`` is shown as a window around the robot plus
            a rarefied rest instead of raising :class:`NodeLimitError` (for policies, which
            act among the robot's neighbours only; the planners that check the observation
            against the episode need the whole graph). None: off in the env; ``grate-eval``
            and ``grate-explore`` turn it on for the learned planners.
        window_share: share of ``max_nodes`` shown at full density when ``bounded``.

    Attributes:
        version: the feature layout's version, stored with every exported policy so that a
            network trained on another layout is refused (1: absolute ``x/640, y/480``
            coordinates; 2: the robot-centred features above).
    """

    version: ClassVar[int] = keys.OBSERVATION_LAYOUT_VERSION
    num_features: ClassVar[int] = len(FEATURE_NAMES)

    max_nodes: int = 320
    k: int = 25
    position_scale: float = 100.0
    utility_scale: float = 50.0
    distance_cap: float = 20.0
    bounded: Optional[bool] = None
    window_share: float = 0.7

    def __post_init__(self) -> None:
        if self.max_nodes < 2 or self.max_nodes > np.iinfo(np.int16).max:
            raise ValueError(f"max_nodes must be in [2, 32767] (the neighbour table is int16), got {self.max_nodes}")
        for name in ("position_scale", "utility_scale", "distance_cap"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if not 0 < self.window_share < 1:
            raise ValueError(f"window_share must lie strictly between 0 and 1, got {self.window_share!r}")


@numba.njit(cache=True, nogil=True)
def _shortest_paths(lengths, neighbours, degree, sources, limit, out):
    """Dijkstra from each of ``sources`` ``(S,)`` into ``out`` ``(S, n)``, on the first
    ``degree`` slots of each row of ``neighbours`` ``(n, K)`` with edge ``lengths`` ``(n, K)``;
    nodes farther than ``limit`` are left at ``inf``.

    A binary heap with lazy deletion (at most one entry per relaxation, so ``E + 1``).
    Settling order does not change the distances: each is the least over all paths of the
    left-to-right float sum of its edge lengths, however the search reaches it.
    """
    n = neighbours.shape[0]
    capacity = 1
    for u in range(n):
        capacity += degree[u]
    heap_d = np.empty(capacity, dtype=np.float64)
    heap_v = np.empty(capacity, dtype=np.int64)
    settled = np.empty(n, dtype=np.bool_)
    for q in range(sources.shape[0]):
        dist = out[q]
        dist[:] = np.inf
        settled[:] = False
        dist[sources[q]] = 0.0
        heap_d[0] = 0.0
        heap_v[0] = sources[q]
        size = 1
        while size > 0:
            d = heap_d[0]
            u = heap_v[0]
            size -= 1
            # Sift the last entry down from the root.
            last_d = heap_d[size]
            last_v = heap_v[size]
            i = 0
            while True:
                c = 2 * i + 1
                if c >= size:
                    break
                if c + 1 < size and heap_d[c + 1] < heap_d[c]:
                    c += 1
                if heap_d[c] >= last_d:
                    break
                heap_d[i] = heap_d[c]
                heap_v[i] = heap_v[c]
                i = c
            heap_d[i] = last_d
            heap_v[i] = last_v
            if settled[u]:
                continue
            if d > limit:
                # Every node left is farther still; drop their tentative distances.
                for v in range(n):
                    if not settled[v]:
                        dist[v] = np.inf
                break
            settled[u] = True
            for s in range(degree[u]):
                v = neighbours[u, s]
                if settled[v]:
                    continue
                nd = d + lengths[u, s]
                if nd < dist[v]:
                    dist[v] = nd
                    # Sift the new entry up from the end.
                    i = size
                    size += 1
                    while i > 0:
                        p = (i - 1) // 2
                        if heap_d[p] <= nd:
                            break
                        heap_d[i] = heap_d[p]
                        heap_v[i] = heap_v[p]
                        i = p
                    heap_d[i] = nd
                    heap_v[i] = v


def path_distances(
    positions: np.ndarray,
    neighbours: np.ndarray,
    degree: np.ndarray,
    source,
    *,
    lengths: np.ndarray | None = None,
    limit: float = np.inf,
) -> np.ndarray:
    """Shortest path lengths in px from node ``source`` along the graph's edges.

    **Shapes:** ``positions (n, 2)``, ``neighbours (n, K)``, ``degree (n,)``, ``source`` an
    int -> ``(n,)``, or ``(S,)`` ints -> ``(S, n)`` (``inf`` where unreachable, or farther
    than ``limit``). ``lengths (n, K)``: the slots' edge lengths when already known (as
    :attr:`InformativeGraph.lengths <grate.sim.graph.InformativeGraph.lengths>`), else
    computed from ``positions``.
    """
    degree = np.asarray(degree, dtype=np.int64)
    if lengths is None:
        n, k = neighbours.shape
        real = np.arange(k)[None, :] < degree[:, None]
        rows = np.repeat(np.arange(n), degree)
        lengths = np.zeros((n, k), dtype=np.float64)
        # Nodes that share a position (never in the env's graphs) stay 1e-6 px apart.
        lengths[real] = np.maximum(
            np.hypot(*(positions[rows] - positions[neighbours[real]]).T.astype(np.float64)), 1e-6
        )
    sources = np.atleast_1d(np.asarray(source, dtype=np.int64))
    out = np.empty((sources.shape[0], neighbours.shape[0]), dtype=np.float64)
    _shortest_paths(lengths, neighbours, degree, sources, float(limit), out)
    return out[0] if np.ndim(source) == 0 else out


@numba.njit(cache=True, nogil=True)
def _fill_nodes(
    positions, neighbours, degree, utility, visited, distance, current, position_scale, utility_scale,
    distance_cap, features, node_positions, node_mask, neighbour_table, edge_mask,
):
    """Write the node rows of the padded tables (all zero on entry; ``neighbour_table``
    uninitialised): ``features (N, F)``, ``node_positions (N, 2)``, ``node_mask (N,)``,
    ``neighbour_table (N, K)`` int16 and ``edge_mask (N, K)`` from the graph's ``(n, ...)``
    arrays and the path ``distance (n,)`` in px (see the module docstring)."""
    n = positions.shape[0]
    n_max, k = neighbour_table.shape
    cx = positions[current, 0]
    cy = positions[current, 1]
    for i in range(n):
        node_positions[i, 0] = positions[i, 0]
        node_positions[i, 1] = positions[i, 1]
        features[i, 0] = np.float64(positions[i, 0] - cx) / position_scale
        features[i, 1] = np.float64(positions[i, 1] - cy) / position_scale
        features[i, UTILITY_COLUMN] = min(utility[i] / utility_scale, 1.0)
        features[i, VISITED_COLUMN] = visited[i]
        features[i, PATH_DISTANCE_COLUMN] = min(distance[i] / position_scale, distance_cap)
        node_mask[i] = True
        for s in range(k):
            neighbour_table[i, s] = neighbours[i, s]
            edge_mask[i, s] = s < degree[i]
    features[current, CURRENT_COLUMN] = 1.0
    # Padded rows and slots point at their own node so any gather over them stays in range.
    for i in range(n, n_max):
        for s in range(k):
            neighbour_table[i, s] = i


def build_observation(episode: Exploration, layout: ObservationLayout) -> dict[str, np.ndarray]:
    """The observation of ``episode`` as numpy arrays (shapes in :mod:`grate.keys`).

    Raises:
        NodeLimitError: the graph has more nodes than ``layout.max_nodes`` (and
            ``layout.bounded`` is off).
    """
    graph = episode.graph
    n, n_max, k = graph.num_nodes, layout.max_nodes, layout.k
    current = episode.current_node
    if n <= n_max:
        # Nodes past the cap all read distance_cap, so the search stops there.
        limit = layout.distance_cap * layout.position_scale
        distance = path_distances(graph.positions, graph.neighbours, graph.degree, current, lengths=graph.lengths,
                                  limit=limit)
        rows = (graph.positions, graph.neighbours, graph.degree, graph.utility, graph.visited, distance, current)
    elif layout.bounded:
        distance = path_distances(graph.positions, graph.neighbours, graph.degree, current, lengths=graph.lengths)
        view = bounded_view(graph.positions, graph.neighbours, graph.degree, graph.utility, graph.visited, distance,
                            current, max_nodes=n_max, window_share=layout.window_share,
                            cell=2.0 * episode.config.graph.node_spacing)
        rows = (view.positions, view.neighbours, view.degree, view.utility, view.visited, view.distance, view.current)
        n, current = view.positions.shape[0], view.current
    else:
        raise NodeLimitError(
            f"map {episode.map.name!r} needs {n} graph nodes but max_nodes={n_max}; "
            "raise the env's max_nodes setting (env.layout.max_nodes=...), or show large graphs "
            "as a window plus a rarefied rest (env.layout.bounded=true)"
        )
    features = np.zeros((n_max, layout.num_features), dtype=np.float32)
    node_positions = np.zeros((n_max, 2), dtype=np.float32)
    node_mask = np.zeros(n_max, dtype=bool)
    neighbours = np.empty((n_max, k), dtype=np.int16)
    edge_mask = np.zeros((n_max, k), dtype=bool)
    _fill_nodes(
        *rows,
        layout.position_scale,
        layout.utility_scale,
        layout.distance_cap,
        features,
        node_positions,
        node_mask,
        neighbours,
        edge_mask,
    )
    x, y = episode.position
    return {
        keys.NODE_FEATURES: features,
        keys.NODE_POSITIONS: node_positions,
        keys.NODE_MASK: node_mask,
        keys.NEIGHBOURS: neighbours,
        keys.EDGE_MASK: edge_mask,
        keys.CURRENT_NODE: np.array([current], dtype=np.int64),
        keys.NODE_COUNT: np.array([n], dtype=np.int64),
        keys.ROBOT_POSITION: np.array([x, y], dtype=np.float32),
        keys.ACTION_MASK: edge_mask[current].copy(),
        keys.TRAVEL_DISTANCE: np.array([episode.travel_distance], dtype=np.float32),
        keys.EXPLORED: np.array([episode.explored_fraction], dtype=np.float32),
    }
