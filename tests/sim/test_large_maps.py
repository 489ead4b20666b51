"""The graph's local update on large maps and dense node sets: exactness and memory."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from grate.maps import generate_dungeon
from grate.sim import Exploration, GraphConfig
from grate.sim.belief import FREE, OCCUPIED, new_belief
from grate.sim.frontiers import frontier_mask, pooled_shape
from grate.sim.graph import InformativeGraph
from grate.testing import canonical_graph, rebuilt_graph
from tests.sim.helpers import assert_invariants, chase_frontiers


@pytest.mark.parametrize(("seed", "spacing", "k"), [(0, 9, 8), (1, 9, 25), (2, 14, 25), (3, 18, 25), (4, 6, 25)])
def test_random_reveals_keep_the_graph_equal_to_a_rebuild(seed, spacing, k):
    """Boxes of ground truth revealed anywhere, in any order, after every update the graph
    equals one built from scratch on the same belief. The truth has blocky random free space
    (nodes whose k-th neighbour is near) beside one pixel wide corridors along lattice lines
    (nodes whose k-th neighbour is many lattice steps away), and a start off the lattice."""
    rng = np.random.default_rng(seed)
    size = 80 * spacing  # an 80 x 80 lattice
    blocks = rng.random((size // 12, size // 12)) < 0.55
    free = np.kron(blocks, np.ones((12, 12), dtype=bool))
    free[:, size // 2 :] = False
    lines = spacing // 2 + spacing * rng.choice(80, size=6, replace=False)
    free[lines[:3], size // 3 :] = True
    free[size // 3 :, lines[3:]] = True
    truth = np.where(free, FREE, OCCUPIED).astype(np.uint8)
    ys, xs = np.nonzero(truth == FREE)
    pick = rng.integers(len(xs))
    start = (int(xs[pick]), int(ys[pick]))
    config = GraphConfig(node_spacing=spacing, k=k)
    belief = new_belief(truth.shape)
    graph = InformativeGraph(truth.shape, start, config)
    for _ in range(100):
        w, h = rng.integers(3 * spacing, 15 * spacing, size=2)
        x0, y0 = rng.integers(0, size - w), rng.integers(0, size - h)
        box = (int(x0), int(y0), int(x0 + w - 1), int(y0 + h - 1))
        belief[y0 : y0 + h, x0 : x0 + w] = truth[y0 : y0 + h, x0 : x0 + w]
        mask = frontier_mask(belief, config.frontier_cell)
        graph.update(belief, mask, box)
        fresh = InformativeGraph(truth.shape, start, config)
        fresh.update(belief, mask, (0, 0, size - 1, size - 1))
        assert canonical_graph(graph) == canonical_graph(fresh)
    assert graph.num_nodes > 1000


def test_incremental_graph_equals_rebuild_on_a_large_map():
    """On a 2000 x 2000 map the graph found by the local searches (lattice windows around
    the sensed box) equals a rebuild from scratch, step after step, and the frontier cells
    a step reports as observed are those that left the frontier grid."""
    episode = Exploration(generate_dungeon(5, 2000, 2000))
    for step in range(300):
        before = episode.frontier_mask.copy()
        slot = chase_frontiers(episode)
        assert slot is not None, "the chaser ran out of frontiers early"
        outcome = episode.step(slot)
        assert outcome.observed_frontiers == np.count_nonzero(before & ~episode.frontier_mask)
        if step % 50 == 49:
            assert canonical_graph(episode.graph) == canonical_graph(rebuilt_graph(episode))
    # Far enough for the local searches to be taken (more nodes than their windows hold).
    assert episode.graph.num_nodes > 400
    assert_invariants(episode)


def graph_peak_bytes(size: int) -> tuple[int, int]:
    """Peak bytes traced while building the graph of a fully known ``size`` x ``size`` map,
    and its number of lattice points."""
    grid = generate_dungeon(0, size, size)
    truth = np.where(grid.free, FREE, OCCUPIED).astype(np.uint8)
    no_frontiers = np.zeros(pooled_shape(truth.shape, 4), dtype=bool)
    tracemalloc.start()
    try:
        graph = InformativeGraph(truth.shape, grid.start)
        graph.update(truth, no_frontiers, (0, 0, size - 1, size - 1))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    s = graph.config.node_spacing
    return peak, len(range(s // 2, size, s)) ** 2


def test_graph_memory_is_linear_in_the_lattice():
    """The graph's arrays grow with the lattice points, not their square (a pair table over
    a 2000 x 2000 map's 12 300 lattice points alone would take 150 MB)."""
    small, small_points = graph_peak_bytes(1000)
    large, large_points = graph_peak_bytes(2000)
    assert large_points > 3.9 * small_points
    assert large < 1.2 * (large_points / small_points) * small
    assert large / large_points < 1024, f"{large / large_points:.0f} bytes per lattice point"
