"""Shared test helpers for the simulation core: a frontier chaser and invariant checks."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from grate.sim.belief import FREE, OCCUPIED, UNKNOWN
from grate.sim.exploration import Exploration
from grate.sim.frontiers import frontier_mask, frontier_points

BENCHMARK_MAPS = Path(__file__).resolve().parents[2].parent / "shared" / "maps" / "dungeon" / "test"


def chase_frontiers(episode: Exploration, decay_per_px: float = 0.02) -> int | None:
    """Slot of the first hop towards the node maximising utility · exp(−decay · path length)."""
    g = episode.graph
    n, k = g.num_nodes, g.config.k
    real = (np.arange(k)[None, :] < g.degree[:, None]).ravel()
    src = np.repeat(np.arange(n), k)[real]
    dst = g.neighbours.ravel()[real]
    weights = np.hypot(*(g.positions[src] - g.positions[dst]).T.astype(float)) + 1e-9
    dist, pred = dijkstra(csr_matrix((weights, (src, dst)), shape=(n, n)), indices=episode.current_node, return_predecessors=True)
    candidates = np.nonzero((g.utility > 0) & np.isfinite(dist))[0]
    candidates = candidates[candidates != episode.current_node]
    if len(candidates) == 0:
        return None
    target = candidates[np.argmax(g.utility[candidates] * np.exp(-decay_per_px * dist[candidates]))]
    while pred[target] != episode.current_node:
        target = pred[target]
    return int(np.nonzero(g.neighbours[episode.current_node, : g.degree[episode.current_node]] == target)[0][0])


def chased(episode: Exploration, steps: int) -> Exploration:
    """``episode`` after up to ``steps`` moves of :func:`chase_frontiers` (fewer once no
    frontier is left), stepped in place and returned."""
    for _ in range(steps):
        slot = chase_frontiers(episode)
        if slot is None:
            break
        episode.step(slot)
    return episode


def segment_cells(p0: np.ndarray, p1: np.ndarray, samples_per_px: int = 4) -> np.ndarray:
    """Cells ``(M, 2)`` (x, y) under densely sampled points of the centre-to-centre segment."""
    length = max(abs(p1 - p0).max(), 1)
    t = np.linspace(0.0, 1.0, int(length * samples_per_px) + 1)[:, None]
    points = (p0 + 0.5) + t * (p1 - p0)
    return np.floor(points).astype(np.int64)


def assert_invariants(episode: Exploration) -> None:
    """Belief agrees with the ground truth; nodes are free; every edge is collision-free."""
    free, belief = episode.map.free, episode.belief
    assert not np.any((belief == FREE) & ~free), "belief marks an obstacle free"
    assert not np.any((belief == OCCUPIED) & free), "belief marks free space occupied"
    g = episode.graph
    pos = g.positions
    assert free[pos[:, 1], pos[:, 0]].all(), "a node lies on an obstacle"
    assert (belief[pos[:, 1], pos[:, 0]] == FREE).all(), "a node lies outside known free space"
    assert len(np.unique(pos, axis=0)) == len(pos), "two nodes share a pixel"
    assert (g.degree <= g.config.k).all()
    edges = g.edges()
    adjacency = set(map(tuple, edges.tolist()))
    for i in range(g.num_nodes):
        for j in g.neighbours[i, : g.degree[i]]:
            assert (min(i, j), max(i, j)) in adjacency and i != j
            # Symmetric: i is also a neighbour of j.
            assert i in g.neighbours[j, : g.degree[j]], f"edge {i}->{j} is not symmetric"
    for i, j in edges:
        cells = segment_cells(pos[i], pos[j])
        assert free[cells[:, 1], cells[:, 0]].all(), f"edge {pos[i]}-{pos[j]} crosses an obstacle"
        assert (belief[cells[:, 1], cells[:, 0]] != UNKNOWN).all(), f"edge {pos[i]}-{pos[j]} crosses unknown space"
    assert (g.utility[g.visited] == 0).all()
    cfg = episode.config
    fresh = frontier_mask(belief, cfg.graph.frontier_cell, cfg.frontier_min_unknown, cfg.frontier_max_unknown)
    assert np.array_equal(episode.frontier_mask, fresh), "incremental frontiers differ from a recomputation"
    # The listed frontier pixels are those of the current grid, not of an earlier one.
    assert np.array_equal(episode.frontiers, frontier_points(fresh, cfg.graph.frontier_cell))
