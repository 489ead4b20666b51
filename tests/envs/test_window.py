"""Bounded observations: a full-density window around the robot plus a rarefied rest."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from torchrl.envs.utils import check_env_specs

from grate import keys
from grate.envs import ExplorationEnv, NodeLimitError, ObservationLayout, build_observation
from grate.envs.observation import path_distances
from grate.envs.window import bounded_view
from grate.maps import GeneratedMapSet, generate_dungeon
from grate.planners import make_planner
from grate.sim.exploration import Exploration, SimConfig
from tests.sim.helpers import chased


@lru_cache(maxsize=4)
def explored(seed: int, steps: int) -> Exploration:
    """A 1000 x 750 map after ``steps`` frontier-chasing moves (graphs of 150-300 nodes)."""
    return chased(Exploration(generate_dungeon(seed, 1000, 750)), steps)


def view_of(episode: Exploration, max_nodes: int, window_share: float = 0.7):
    g = episode.graph
    distance = path_distances(g.positions, g.neighbours, g.degree, episode.current_node, lengths=g.lengths)
    view = bounded_view(g.positions, g.neighbours, g.degree, g.utility, g.visited, distance, episode.current_node,
                        max_nodes=max_nodes, window_share=window_share, cell=2.0 * g.config.node_spacing)
    return view, distance


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 3), steps=st.sampled_from([40, 80]), fraction=st.floats(0.2, 0.9),
       window_share=st.floats(0.3, 0.9))
def test_bounded_view_keeps_moves_window_utility_and_distance(seed, steps, fraction, window_share):
    episode = explored(seed, steps)
    g, k = episode.graph, episode.graph.config.k
    max_nodes = max(k + 3, int(fraction * g.num_nodes))
    if int(window_share * max_nodes) >= max_nodes or max_nodes >= g.num_nodes:
        return
    view, distance = view_of(episode, max_nodes, window_share)
    rows = view.positions.shape[0]
    assert rows <= max_nodes
    # The robot's slots lead to the same nodes in the same order: an action is the same move.
    current = episode.current_node
    assert view.nodes[view.current] == current
    assert view.degree[view.current] == g.degree[current]
    np.testing.assert_array_equal(view.nodes[view.neighbours[view.current, : view.degree[view.current]]],
                                  g.neighbours[current, : g.degree[current]])
    # The window: the nodes nearest along the graph, as they are.
    window = view.nodes[: view.window]
    must = np.append(g.neighbours[current, : g.degree[current]], current)
    chosen = np.setdiff1d(window, must)
    outside = np.setdiff1d(np.arange(g.num_nodes), window)
    if chosen.size and outside.size:
        assert distance[outside].min() >= distance[chosen].max()
    np.testing.assert_array_equal(view.utility[: view.window], g.utility[window])
    np.testing.assert_array_equal(view.visited[: view.window], g.visited[window])
    # Each rarefied row keeps what it replaces: the best utility, all visited, nearest member.
    for row in range(view.window, rows):
        members = np.flatnonzero(view.row_of == row)
        assert members.size and view.nodes[row] in members
        assert view.distance[row] == distance[members].min()
        assert view.visited[row] == g.visited[members].all()
        assert view.utility[row] == g.utility[members].max()
        # ... and stands for a connected part of the graph (no row joins two sides of a wall).
        reached, frontier = {int(view.nodes[row])}, [int(view.nodes[row])]
        while frontier:
            u = frontier.pop()
            for v in g.neighbours[u, : g.degree[u]]:
                if view.row_of[v] == row and int(v) not in reached:
                    reached.add(int(v))
                    frontier.append(int(v))
        assert reached == set(members.tolist())
    # Edges: in range, no self loops, no repeats, at most K; every window edge is kept.
    for row in range(rows):
        slots = view.neighbours[row, : view.degree[row]]
        assert view.degree[row] <= k and np.all((slots >= 0) & (slots < rows)) and row not in slots
        assert len(set(slots.tolist())) == slots.size
    for a, node in enumerate(window):
        reached = {int(view.row_of[v]) for v in g.neighbours[node, : g.degree[node]]} - {a}
        assert reached == set(view.neighbours[a, : view.degree[a]].tolist())


def test_observation_is_unchanged_when_the_graph_fits():
    env = ExplorationEnv(map_width=640, map_height=480, max_nodes=320, seed=2, sim=SimConfig(done_rule="frontier"))
    planner = make_planner("nearest")
    bounded = ObservationLayout(max_nodes=320, bounded=True)
    td = env.reset()
    for _ in range(60):
        plain = build_observation(env.episode, env.config.layout)
        shown = build_observation(env.episode, bounded)
        assert plain.keys() == shown.keys()
        for key in plain:
            np.testing.assert_array_equal(plain[key], shown[key], err_msg=key)
        td = env.step(planner(td))["next"]
        if td[keys.DONE].item():
            break


def test_bounded_env_explores_a_map_larger_than_its_padding():
    maps = GeneratedMapSet(count=1, width=1000, height=750, seed=5)
    env = ExplorationEnv(map_set=maps, max_steps=600, seed=0, sim=SimConfig(done_rule="frontier"),
                         layout=ObservationLayout(max_nodes=120, bounded=True))
    check_env_specs(env)
    rollout = env.rollout(600, policy=make_planner("nearest"), break_when_any_done=True)
    assert rollout[-1]["next", keys.TERMINATED].item()
    assert env.episode.graph.num_nodes > 120
    assert rollout["next", keys.NODE_COUNT].max().item() <= 120


def test_unbounded_overflow_names_both_settings():
    episode = explored(0, 40)
    with pytest.raises(NodeLimitError, match=r"env\.layout\.max_nodes.*env\.layout\.bounded=true"):
        build_observation(episode, ObservationLayout(max_nodes=40))


def test_window_share_is_checked():
    with pytest.raises(ValueError, match="window_share"):
        ObservationLayout(window_share=1.0)


def test_episode_planners_refuse_a_bounded_view():
    maps = GeneratedMapSet(count=1, width=1000, height=750, seed=5)
    env = ExplorationEnv(map_set=maps, max_steps=600, seed=0, layout=ObservationLayout(max_nodes=60, bounded=True))
    td = env.reset()
    nearest = make_planner("nearest")
    while td[keys.NODE_COUNT].item() < 60 or env.episode.graph.num_nodes <= 60:
        td = env.step(nearest(td))["next"]
    planner = make_planner("tare_local").attach(env)
    with pytest.raises(RuntimeError, match="whole graph.*env.layout.bounded=false"):
        planner(td)
