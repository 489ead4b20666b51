"""Invariants of the sensor, belief and informative graph on benchmark and random maps."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from grate.maps import GridMap, generate_dungeon, load_map
from grate.sim import Exploration, GraphConfig, SimConfig
from grate.sim.belief import first_blocking_code, new_belief, sense
from grate.testing import canonical_graph, rebuilt_graph
from tests.sim.helpers import (
    BENCHMARK_MAPS,
    assert_invariants,
    chase_frontiers,
)


def run_chaser(episode: Exploration, max_steps: int = 128, check_every: int = 0) -> bool:
    """Chase frontiers until completion; optionally check invariants along the way."""
    for step in range(max_steps):
        if check_every and step % check_every == 0:
            assert_invariants(episode)
            assert canonical_graph(episode.graph) == canonical_graph(rebuilt_graph(episode))
        slot = chase_frontiers(episode)
        if slot is None:
            return episode.complete
        if episode.step(slot).terminated:
            return True
    return False


def benchmark_paths():
    if not BENCHMARK_MAPS.is_dir():
        return []
    return sorted(BENCHMARK_MAPS.glob("*.png"))


@pytest.mark.slow
@pytest.mark.skipif(not BENCHMARK_MAPS.is_dir(), reason="benchmark maps not available")
@pytest.mark.parametrize("done_rule", ["coverage", "frontier"])
def test_benchmark_maps_invariants_and_completion(done_rule):
    """Over all 200 benchmark maps: invariants, incremental == rebuild, and a frontier
    chaser completes at least 99 % of the maps within 128 steps."""
    paths = benchmark_paths()
    assert len(paths) == 200
    completed = 0
    for index, path in enumerate(paths):
        episode = Exploration(load_map(path), SimConfig(done_rule=done_rule))
        # Full invariant checks on every 4th map keep the test within budget; the others are
        # checked at the end of the episode.
        completed += run_chaser(episode, check_every=16 if index % 4 == 0 else 0)
        assert_invariants(episode)
        assert canonical_graph(episode.graph) == canonical_graph(rebuilt_graph(episode))
    assert completed >= 198, f"the frontier chaser completed only {completed}/200 maps"


def random_block_map(seed: int, width: int, height: int) -> GridMap:
    """Free space minus random rectangles of any alignment (not tile-aligned like dungeons)."""
    rng = np.random.default_rng(seed)
    free = np.ones((height, width), dtype=bool)
    free[:2, :] = free[-2:, :] = False
    free[:, :2] = free[:, -2:] = False
    for _ in range(rng.integers(3, 12)):
        x, y = rng.integers(0, width), rng.integers(0, height)
        free[y : y + rng.integers(2, 30), x : x + rng.integers(2, 30)] = False
    ys, xs = np.nonzero(free)
    i = rng.integers(len(xs))
    return GridMap(free, (int(xs[i]), int(ys[i])), f"blocks_{seed}")


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10_000),
    kind=st.sampled_from(["dungeon", "blocks"]),
    spacing=st.sampled_from([9, 14, 18]),
    k=st.sampled_from([8, 25]),
)
def test_random_maps_invariants(seed, kind, spacing, k):
    if kind == "dungeon":
        grid_map = generate_dungeon(seed, width=320, height=240)
    else:
        grid_map = random_block_map(seed, 160, 120)
    config = SimConfig(graph=GraphConfig(node_spacing=spacing, k=k), n_rays=360)
    episode = Exploration(grid_map, config)
    rng = np.random.default_rng(seed)
    for step in range(30):
        slots = np.nonzero(episode.valid_slots())[0]
        if len(slots) == 0:
            break
        # Mix frontier chasing with random moves so that revisits and backtracking occur.
        slot = chase_frontiers(episode) if step % 2 else None
        episode.step(int(rng.choice(slots)) if slot is None else slot)
        if step % 5 == 0:
            assert_invariants(episode)
            assert canonical_graph(episode.graph) == canonical_graph(rebuilt_graph(episode))
    assert_invariants(episode)
    assert canonical_graph(episode.graph) == canonical_graph(rebuilt_graph(episode))


def test_sensor_reveals_nothing_behind_a_wall():
    free = np.ones((41, 101), dtype=bool)
    free[:, 50] = False  # a wall at x = 50
    belief = new_belief(free.shape)
    sense(free, belief, 20, 20, 80.0, 720)
    assert (belief[:, 51:] == 0).all(), "cells behind the wall were revealed"
    assert (belief[15:26, 50] == 2).all(), "the wall facing the robot was not revealed"
    assert (belief[20, 21:50] == 1).all()
    # Range: nothing beyond 80 px is revealed.
    free2 = np.ones((21, 201), dtype=bool)
    belief2 = new_belief(free2.shape)
    sense(free2, belief2, 10, 10, 80.0, 720)
    assert belief2[10, 10 + 80] == 1 and belief2[10, 10 + 82] == 0


def test_segment_check_blocks_diagonal_corner_slip():
    belief = np.ones((4, 4), dtype=np.uint8)
    belief[0, 1] = 2
    belief[1, 0] = 2
    # (0,0) -> (1,1) passes exactly through the corner between two occupied cells.
    assert first_blocking_code(belief, 0, 0, 1, 1) == 2
    assert first_blocking_code(belief, 2, 2, 3, 3) == 1
    belief[3, 3] = 0
    assert first_blocking_code(belief, 2, 2, 3, 3) == 0


def test_start_is_node_zero_and_visited():
    episode = Exploration(generate_dungeon(3))
    assert tuple(episode.graph.positions[0]) == episode.map.start
    assert episode.graph.visited[0] and episode.graph.utility[0] == 0
    assert episode.graph.degree[0] >= 1


def test_invalid_slot_raises():
    episode = Exploration(generate_dungeon(4))
    with pytest.raises(ValueError, match="action mask"):
        episode.step(int(episode.graph.degree[0]))


def test_rewards_add_up():
    episode = Exploration(generate_dungeon(5))
    total = 0.0
    for _ in range(20):
        slot = chase_frontiers(episode)
        if slot is None:
            break
        out = episode.step(slot)
        rw = episode.config.reward
        expected = rw.frontier_weight * out.observed_frontiers - rw.distance_weight * out.distance
        expected += rw.completion_bonus if out.terminated else 0.0
        assert out.reward == pytest.approx(expected)
        total += out.distance
        if out.terminated:
            break
    assert episode.travel_distance == pytest.approx(total)
