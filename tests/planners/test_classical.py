import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import SerialEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type

from grate import keys
from grate.envs import ExplorationEnv, ObservationLayout
from grate.envs.observation import UTILITY_COLUMN, VISITED_COLUMN
from grate.maps import GeneratedMapSet, GridMap, MapSet
from grate.planners import INVALID_LOGIT, NearestFrontierPlanner, UtilityPlanner, make_planner

LAYOUT = ObservationLayout()


def observation(positions, edges, utility, visited, current, n_max=10, k=4):
    """A hand-made observation with the env's layout: nodes at integer ``positions`` (px),
    undirected ``edges``; slots ordered by distance like the env's graph."""
    positions = np.asarray(positions, dtype=np.float64)
    n = len(positions)
    neighbours = np.broadcast_to(np.arange(n_max)[:, None], (n_max, k)).copy()
    edge_mask = np.zeros((n_max, k), dtype=bool)
    adjacency = {i: [] for i in range(n)}
    for i, j in edges:
        adjacency[i].append(j)
        adjacency[j].append(i)
    for i, nbrs in adjacency.items():
        nbrs = sorted(nbrs, key=lambda j: (np.hypot(*(positions[j] - positions[i])), j))
        neighbours[i, : len(nbrs)] = nbrs
        edge_mask[i, : len(nbrs)] = True
    # The planners read utility and guidepost columns and the pixel positions only.
    features = np.zeros((n_max, LAYOUT.num_features), dtype=np.float32)
    features[:n, UTILITY_COLUMN] = np.minimum(np.asarray(utility) / LAYOUT.utility_scale, 1.0)
    features[:n, VISITED_COLUMN] = np.asarray(visited, dtype=np.float32)
    node_positions = np.zeros((n_max, 2), dtype=np.float32)
    node_positions[:n] = positions
    return TensorDict(
        {
            keys.NODE_FEATURES: torch.from_numpy(features),
            keys.NODE_POSITIONS: torch.from_numpy(node_positions),
            keys.NODE_MASK: torch.arange(n_max) < n,
            keys.NEIGHBOURS: torch.from_numpy(neighbours.astype(np.int16)),
            keys.EDGE_MASK: torch.from_numpy(edge_mask),
            keys.CURRENT_NODE: torch.tensor([current]),
            keys.NODE_COUNT: torch.tensor([n]),
            keys.ACTION_MASK: torch.from_numpy(edge_mask[current].copy()),
        },
        batch_size=(),
    )


def neighbour_of(td, action):
    return int(td[keys.NEIGHBOURS][int(td[keys.CURRENT_NODE]), int(action)])


# A line of nodes 18 px apart: 0 - 1 - [2 current] - 3 - 4 - 5.
LINE = [(100 + 18 * i, 200) for i in range(6)]
LINE_EDGES = [(i, i + 1) for i in range(5)]


def test_nearest_goes_to_closest_positive_utility():
    # Small frontier 2 hops left, big one 3 hops right.
    td = observation(LINE, LINE_EDGES, utility=[4, 0, 0, 0, 0, 45], visited=[0, 1, 1, 1, 0, 0], current=2)
    out = NearestFrontierPlanner()(td.clone())
    assert out[keys.ACTION].dtype == torch.int64 and out[keys.ACTION].shape == ()
    assert neighbour_of(td, out[keys.ACTION]) == 1


def test_utility_trades_utility_against_distance():
    td = observation(LINE, LINE_EDGES, utility=[4, 0, 0, 0, 0, 45], visited=[0, 1, 1, 1, 0, 0], current=2)
    # Small λ: the large frontier is worth the extra hop.
    assert neighbour_of(td, UtilityPlanner(decay=0.001)(td.clone())[keys.ACTION]) == 3
    # Large λ: distance dominates, as for the nearest-frontier planner.
    assert neighbour_of(td, UtilityPlanner(decay=0.5)(td.clone())[keys.ACTION]) == 1


def test_shortest_path_not_straight_line():
    # Target 5 is close in a straight line but only reachable the long way round.
    positions = [(100, 100), (118, 100), (136, 100), (136, 118), (136, 136), (100, 136), (82, 100)]
    edges = [(0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (0, 6)]
    td = observation(positions, edges, utility=[0, 0, 0, 0, 0, 10, 3], visited=[1, 1, 0, 0, 0, 0, 0], current=0)
    # Node 6 (one hop) beats node 5 (five hops) for nearest; with little decay 5's utility wins.
    assert neighbour_of(td, NearestFrontierPlanner()(td.clone())[keys.ACTION]) == 6
    assert neighbour_of(td, UtilityPlanner(decay=0.001)(td.clone())[keys.ACTION]) == 1


def test_current_node_is_not_a_target_and_fallback_goes_to_unvisited():
    # No positive utility anywhere except the current node (ignored): go to the nearest
    # unvisited node, 4, through 3.
    td = observation(LINE, LINE_EDGES, utility=[0, 0, 9, 0, 0, 0], visited=[1, 1, 1, 1, 0, 0], current=2)
    for planner in (NearestFrontierPlanner(), UtilityPlanner()):
        assert neighbour_of(td, planner(td.clone())[keys.ACTION]) == 3


def test_everything_visited_takes_slot_zero():
    td = observation(LINE, LINE_EDGES, utility=[0] * 6, visited=[1] * 6, current=2)
    out = NearestFrontierPlanner(temperature=1.0)(td.clone())
    assert int(out[keys.ACTION]) == 0
    probs = out[keys.PROBS]
    assert torch.allclose(probs[:2], torch.full((2,), 0.5)) and (probs[2:] == 0).all()


def test_nearest_ties_prefer_higher_utility():
    # Two targets at the same path cost (18 px): the one with more utility wins.
    positions = [(200, 200), (182, 200), (218, 200)]
    td = observation(positions, [(0, 1), (0, 2)], utility=[0, 3, 20], visited=[1, 0, 0], current=0)
    assert neighbour_of(td, NearestFrontierPlanner()(td.clone())[keys.ACTION]) == 2


@pytest.mark.parametrize("planner_cls", [NearestFrontierPlanner, UtilityPlanner])
def test_soft_scores_on_hand_made_graph(planner_cls):
    td = observation(LINE, LINE_EDGES, utility=[4, 0, 0, 0, 0, 45], visited=[0, 1, 1, 1, 0, 0], current=2)
    out = planner_cls(temperature=0.2)(td.clone())
    probs, logits, mask = out[keys.PROBS], out[keys.LOGITS], td[keys.ACTION_MASK]
    assert probs.shape == (4,) and logits.shape == (4,)
    assert (probs[~mask] == 0).all() and (logits[~mask] == INVALID_LOGIT).all()
    assert probs.sum().item() == pytest.approx(1.0, abs=1e-6)
    # The greedy slot has score 1, i.e. the largest logit (1 / temperature).
    assert logits[out[keys.ACTION]].item() == pytest.approx(1.0 / 0.2)
    assert probs.argmax() == out[keys.ACTION]


def test_nearest_soft_score_is_cost_ratio():
    td = observation(LINE, LINE_EDGES, utility=[4, 0, 0, 0, 0, 45], visited=[0, 1, 1, 1, 0, 0], current=2)
    out = NearestFrontierPlanner(temperature=1.0)(td.clone())
    slot_left = int((td[keys.NEIGHBOURS][2] == 1).nonzero()[0])
    slot_right = 1 - slot_left
    # Through the left slot the nearest target costs 36 px, through the right 54 px.
    assert out[keys.LOGITS][slot_left].item() == pytest.approx(1.0)
    assert out[keys.LOGITS][slot_right].item() == pytest.approx(36.0 / 54.0, rel=1e-3)


class ListMapSet(MapSet):
    def __init__(self, maps):
        self.maps = list(maps)

    @property
    def is_finite(self):
        return True

    def _size(self):
        return len(self.maps)

    def get(self, index):
        return self.maps[int(index) % len(self.maps)]


def corridor_map():
    """A 32-px corridor 440 px long; the robot starts near its closed left end."""
    free = np.zeros((80, 480), dtype=bool)
    free[24:56, 16:456] = True
    return GridMap(free, start=(27, 45), name="corridor")


@pytest.mark.parametrize("name", ["nearest", "utility"])
def test_corridor_moves_towards_unexplored_side(name):
    env = ExplorationEnv(map_set=ListMapSet([corridor_map()]), max_steps=40)
    planner = make_planner(name)
    td = env.reset()
    x0 = float(td[keys.ROBOT_POSITION][0])
    rollout = env.rollout(5, policy=planner, auto_reset=False, tensordict=td)
    xs = rollout["next", keys.ROBOT_POSITION][:, 0]
    assert (xs > x0).all() and xs[-1] > x0 + 50
    # And it finishes the corridor.
    rollout = env.rollout(40, policy=planner)
    assert rollout["next", keys.TERMINATED][-1].item()


def small_env(seed=0):
    return ExplorationEnv(map_set=GeneratedMapSet(seed=seed, width=320, height=240, count=2), max_steps=30)


@pytest.mark.parametrize("name", ["nearest", "utility"])
def test_distribution_on_env_states_and_batch_shapes(name):
    env = small_env()
    planner = make_planner(name, temperature=0.5)
    rollout = env.rollout(12, policy=planner)
    obs = rollout.select(*planner.in_keys)
    mask = obs[keys.ACTION_MASK]
    probs = rollout[keys.PROBS]
    assert probs.shape == mask.shape
    assert (probs[~mask] == 0).all()
    assert torch.allclose(probs.sum(-1), torch.ones(probs.shape[:-1]), atol=1e-6)
    assert mask.gather(-1, rollout[keys.ACTION][:, None]).all()
    # The greedy action is a best-scored slot.
    best = rollout[keys.LOGITS].max(-1).values
    chosen = rollout[keys.LOGITS].gather(-1, rollout[keys.ACTION][:, None]).squeeze(-1)
    assert torch.allclose(chosen, best)
    # Batched calls ((T,) and (2, T/2)) agree with per-step calls.
    batched = planner(obs.clone())
    assert torch.equal(batched[keys.ACTION], rollout[keys.ACTION])
    assert torch.allclose(batched[keys.PROBS], probs)
    t = obs.shape[0] // 2 * 2
    folded = planner(obs[:t].clone().reshape(2, t // 2))
    assert folded[keys.ACTION].shape == (2, t // 2)
    assert torch.equal(folded[keys.ACTION].reshape(-1), rollout[keys.ACTION][:t])
    # The greedy planner takes the same actions.
    greedy = make_planner(name)(obs.clone())
    assert set(greedy.keys()) >= {keys.ACTION} and keys.PROBS not in greedy.keys()
    assert torch.equal(greedy[keys.ACTION], rollout[keys.ACTION])


# Two rows 18 px apart; the direct edges 0-2 (36 px) and 0-4 (36 px) run along nodes 1 and 3.
GRID = [(100, 100), (118, 100), (136, 100), (100, 118), (100, 136)]
GRID_EDGES = [(0, 1), (1, 2), (0, 2), (0, 3), (3, 4), (0, 4)]


@pytest.mark.parametrize("planner_cls", [NearestFrontierPlanner, UtilityPlanner])
def test_first_hop_nearest_steps_to_the_nearer_node_of_an_equal_route(planner_cls):
    # The target 2 is reached as cheaply straight (36 px) as through node 1 (18 + 18 px).
    td = observation(GRID, GRID_EDGES, utility=[0, 0, 20, 0, 0], visited=[1, 0, 0, 0, 0], current=0)
    assert neighbour_of(td, planner_cls(first_hop="nearest")(td.clone())[keys.ACTION]) == 1
    hop = neighbour_of(td, planner_cls(first_hop="path")(td.clone())[keys.ACTION])
    assert hop in (1, 2)  # whichever route Dijkstra kept; never node 3 or 4


@pytest.mark.parametrize("name", ["nearest", "utility"])
def test_first_hop_nearest_is_the_nearest_best_scored_slot(name):
    env = small_env(seed=1)
    soft = make_planner(name, temperature=1.0, first_hop="nearest")
    rollout = env.rollout(20, policy=soft)
    obs = rollout.select(*soft.in_keys)
    logits, actions = rollout[keys.LOGITS], rollout[keys.ACTION]
    best = logits.max(-1, keepdim=True).values
    # Slots are sorted nearest first: the action is the first slot of the best score.
    first_best = (logits >= best - 1e-6).float().argmax(-1)
    assert torch.equal(actions, first_best)
    # Its hop is never longer than the path hop, which reaches a best target as well.
    path = make_planner(name, first_hop="path")(obs.clone())[keys.ACTION]
    greedy = make_planner(name, first_hop="nearest")(obs.clone())[keys.ACTION]
    assert torch.equal(greedy, actions)
    assert (greedy <= path).all()


def test_random_interaction_samples_valid_actions():
    env = small_env(seed=3)
    planner = UtilityPlanner(temperature=5.0)
    torch.manual_seed(0)
    with set_exploration_type(ExplorationType.RANDOM):
        rollout = env.rollout(10, policy=planner)
    actions = rollout[keys.ACTION]
    assert rollout[keys.ACTION_MASK].gather(-1, actions[:, None]).all()


def test_batched_env_rollout():
    env = SerialEnv(2, small_env)
    rollout = env.rollout(4, policy=NearestFrontierPlanner(temperature=1.0), break_when_any_done=False)
    assert rollout.batch_size == (2, 4)
    assert rollout[keys.ACTION].shape == (2, 4) and rollout[keys.PROBS].shape == (2, 4, 25)
    env.close()


def test_invalid_options():
    with pytest.raises(ValueError, match="temperature"):
        NearestFrontierPlanner(temperature=-1)
    with pytest.raises(ValueError, match="first_hop must be one of 'path', 'nearest'"):
        UtilityPlanner(first_hop="shortest")
    with pytest.raises(ValueError, match="decay"):
        UtilityPlanner(decay=float("nan"))
