"""The padded, fixed-size graph observation shared by the TorchRL and Gymnasium envs."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from grate import keys
from grate.sim.exploration import Exploration


class NodeLimitError(RuntimeError):
    """The graph outgrew the observation's ``max_nodes`` padding."""


@dataclass(frozen=True)
class ObservationLayout:
    """Padding sizes and the fixed normalisation constants of node features.

    Args:
        max_nodes: ``N``, rows of the padded node tables.
        k: ``K``, neighbour slots per node.
        x_scale, y_scale: node x / y are divided by these (the benchmark map size).
        utility_scale: utility is divided by this and clipped to 1.
    """

    max_nodes: int = 320
    k: int = 25
    x_scale: float = 640.0
    y_scale: float = 480.0
    utility_scale: float = 50.0

    def __post_init__(self) -> None:
        if self.max_nodes < 2 or self.max_nodes > np.iinfo(np.int16).max:
            raise ValueError(f"max_nodes must be in [2, 32767] (the neighbour table is int16), got {self.max_nodes}")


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
            f"raise the env's max_nodes setting (env.max_nodes=...)"
        )
    features = np.zeros((n_max, 4), dtype=np.float32)
    features[:n, 0] = graph.positions[:, 0] / layout.x_scale
    features[:n, 1] = graph.positions[:, 1] / layout.y_scale
    features[:n, 2] = np.minimum(graph.utility / layout.utility_scale, 1.0)
    features[:n, 3] = graph.visited
    node_mask = np.zeros(n_max, dtype=bool)
    node_mask[:n] = True
    # Padded rows and slots point at their own node so any gather over them stays in range.
    neighbours = np.broadcast_to(np.arange(n_max, dtype=np.int16)[:, None], (n_max, k)).copy()
    neighbours[:n] = graph.neighbours
    edge_mask = np.zeros((n_max, k), dtype=bool)
    edge_mask[:n] = np.arange(k)[None, :] < graph.degree[:, None]
    current = episode.current_node
    x, y = episode.position
    return {
        keys.NODE_FEATURES: features,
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
