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
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from grate import keys
from grate.sim.exploration import Exploration

__all__ = ["FEATURE_NAMES", "NodeLimitError", "ObservationLayout", "build_observation", "path_distances"]

#: Column names of ``NODE_FEATURES``, in order (see the module docstring).
FEATURE_NAMES = ("dx", "dy", "utility", "visited", "current", "path_distance")
UTILITY_COLUMN = FEATURE_NAMES.index("utility")
VISITED_COLUMN = FEATURE_NAMES.index("visited")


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

    def __post_init__(self) -> None:
        if self.max_nodes < 2 or self.max_nodes > np.iinfo(np.int16).max:
            raise ValueError(f"max_nodes must be in [2, 32767] (the neighbour table is int16), got {self.max_nodes}")
        for name in ("position_scale", "utility_scale", "distance_cap"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")


def path_distances(positions: np.ndarray, neighbours: np.ndarray, degree: np.ndarray, source: int) -> np.ndarray:
    """Shortest path lengths in px from node ``source`` along the graph's edges.

    **Shapes:** ``positions (n, 2)``, ``neighbours (n, K)``, ``degree (n,)`` -> ``(n,)``
    (``inf`` where unreachable).
    """
    n, k = neighbours.shape
    real = np.arange(k)[None, :] < degree[:, None]
    rows = np.repeat(np.arange(n), degree)
    cols = neighbours[real].astype(np.int64)
    # csgraph drops explicit zeros; two nodes never share a pixel, but keep lengths positive.
    length = np.maximum(np.hypot(*(positions[rows] - positions[cols]).T.astype(np.float64)), 1e-6)
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(degree, out=indptr[1:])
    return dijkstra(csr_matrix((length, cols, indptr), shape=(n, n)), indices=source)


def build_observation(episode: Exploration, layout: ObservationLayout) -> dict[str, np.ndarray]:
    """The observation of ``episode`` as numpy arrays (shapes in :mod:`grate.keys`).

    Raises:
        NodeLimitError: the graph has more nodes than ``layout.max_nodes``.
    """
    graph = episode.graph
    n, n_max, k = graph.num_nodes, layout.max_nodes, layout.k
    if n > n_max:
        raise NodeLimitError(
            f"map {episode.map.name!r} needs {n} graph nodes but max_nodes={n_max}; "
            f"raise the env's max_nodes setting (env.layout.max_nodes=...)"
        )
    current = episode.current_node
    positions = graph.positions
    degree = graph.degree
    node_positions = np.zeros((n_max, 2), dtype=np.float32)
    node_positions[:n] = positions
    features = np.zeros((n_max, layout.num_features), dtype=np.float32)
    features[:n, :2] = (positions - positions[current]) / layout.position_scale
    features[:n, UTILITY_COLUMN] = np.minimum(graph.utility / layout.utility_scale, 1.0)
    features[:n, VISITED_COLUMN] = graph.visited
    features[current, FEATURE_NAMES.index("current")] = 1.0
    distance = path_distances(positions, graph.neighbours, degree, current) / layout.position_scale
    features[:n, FEATURE_NAMES.index("path_distance")] = np.minimum(distance, layout.distance_cap)
    node_mask = np.zeros(n_max, dtype=bool)
    node_mask[:n] = True
    # Padded rows and slots point at their own node so any gather over them stays in range.
    neighbours = np.broadcast_to(np.arange(n_max, dtype=np.int16)[:, None], (n_max, k)).copy()
    neighbours[:n] = graph.neighbours
    edge_mask = np.zeros((n_max, k), dtype=bool)
    edge_mask[:n] = np.arange(k)[None, :] < degree[:, None]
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
