"""Path distances of the observation against scipy's Dijkstra."""

from __future__ import annotations

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from grate.envs.observation import path_distances
from grate.maps import generate_dungeon
from grate.sim import Exploration
from tests.sim.helpers import chase_frontiers


def scipy_distances(positions, neighbours, degree, source, limit=np.inf):
    n, k = neighbours.shape
    real = np.arange(k)[None, :] < degree[:, None]
    rows = np.repeat(np.arange(n), degree)
    length = np.maximum(np.hypot(*(positions[rows] - positions[neighbours[real]]).T.astype(np.float64)), 1e-6)
    indptr = np.concatenate([[0], np.cumsum(degree)])
    return dijkstra(csr_matrix((length, neighbours[real], indptr), shape=(n, n)), indices=source, limit=limit)


def test_path_distances_equal_scipy_bit_for_bit():
    episode = Exploration(generate_dungeon(2, 1000, 800))
    cut = False
    for step in range(120):
        if step % 30 == 0:
            g = episode.graph
            args = (g.positions, g.neighbours, g.degree)
            for source in [episode.current_node, 0, np.arange(min(g.num_nodes, 12))]:
                expected = scipy_distances(*args, source)
                np.testing.assert_array_equal(path_distances(*args, source), expected)
                np.testing.assert_array_equal(path_distances(*args, source, lengths=g.lengths), expected)
                # Past the limit every node reads inf, as with scipy.
                limited = path_distances(*args, source, lengths=g.lengths, limit=300.0)
                np.testing.assert_array_equal(limited, scipy_distances(*args, source, limit=300.0))
                cut |= bool(np.isinf(limited).any())
        slot = chase_frontiers(episode)
        if slot is None:
            break
        episode.step(slot)
    assert cut, "the limit never cut a search short"


def test_path_distances_on_float_positions_and_unreachable_nodes():
    positions = np.array([[0.0, 0.0], [3.0, 4.0], [6.0, 8.0], [50.0, 50.0]], dtype=np.float32)
    neighbours = np.array([[1, 0], [0, 2], [1, 2], [3, 3]], dtype=np.int16)
    degree = np.array([1, 2, 1, 0])
    np.testing.assert_array_equal(path_distances(positions, neighbours, degree, 0), [0.0, 5.0, 10.0, np.inf])
    np.testing.assert_array_equal(path_distances(positions, neighbours, degree, [2, 3])[1], [np.inf] * 3 + [0.0])
