"""The TorchRL exploration env: specs, batching, seeding, errors, rendering."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import ActionMask, ParallelEnv, SerialEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

from grate import keys
from grate.envs.observation import FEATURE_NAMES
from grate.envs import ExplorationEnv, ExplorationEnvConfig, NodeLimitError
from grate.sim.exploration import SimConfig
from grate.envs.rendering import write_gif
from grate.maps import GeneratedMapSet
from tests.sim.helpers import BENCHMARK_MAPS

needs_benchmark = pytest.mark.skipif(not BENCHMARK_MAPS.is_dir(), reason="benchmark maps not available")


def small_env(**kwargs) -> ExplorationEnv:
    return ExplorationEnv(map_width=320, map_height=240, max_nodes=160, **kwargs)


def make_small_env() -> ExplorationEnv:
    """Picklable factory for ParallelEnv workers."""
    return small_env(max_steps=8)


def test_check_env_specs_generated():
    check_env_specs(ExplorationEnv(seed=0))


@needs_benchmark
def test_check_env_specs_folder():
    env = ExplorationEnv(BENCHMARK_MAPS, seed=0)
    check_env_specs(env)
    td = env.reset()
    assert td[keys.MAP_INDEX].item() == 1  # check_env_specs played map 0 already
    assert env.episode.map.name == "img_9801"


def test_observation_layout():
    env = small_env(seed=1)
    td = env.reset()
    n = td[keys.NODE_COUNT].item()
    assert td[keys.NODE_MASK][:n].all() and not td[keys.NODE_MASK][n:].any()
    assert td[keys.NEIGHBOURS].dtype == torch.int16
    features, positions = td[keys.NODE_FEATURES], td[keys.NODE_POSITIONS]
    assert features.shape[-1] == len(FEATURE_NAMES)
    assert (features[n:] == 0).all() and (positions[n:] == 0).all()
    column = {name: features[:n, i] for i, name in enumerate(FEATURE_NAMES)}
    assert ((column["utility"] >= 0) & (column["utility"] <= 1)).all()
    current = td[keys.CURRENT_NODE].item()
    assert torch.equal(td[keys.ACTION_MASK], td[keys.EDGE_MASK][current])
    assert column["visited"][current] == 1  # the start node is visited
    assert torch.equal(torch.nonzero(column["current"]).flatten(), torch.tensor([current]))
    # Robot-centred coordinates in units of 100 px; the robot stands on its node.
    position = td[keys.ROBOT_POSITION]
    assert torch.equal(positions[current], position)
    assert torch.allclose(features[:n, :2] * 100.0 + position, positions[:n], atol=1e-3)
    # Path distances: 0 at the robot, at least the straight line, exactly the edge for a neighbour.
    straight = torch.linalg.norm(positions[:n] - position, dim=-1) / 100.0
    assert column["path_distance"][current] == 0
    assert (column["path_distance"] >= torch.clamp(straight, max=20.0) - 1e-5).all()
    slots = td[keys.NEIGHBOURS][current][td[keys.ACTION_MASK]].long()
    assert torch.allclose(column["path_distance"][slots], straight[slots], atol=1e-5)
    # Neighbour slots of real edges point at real nodes; padded slots point at the node itself.
    neighbours, edges = td[keys.NEIGHBOURS].long(), td[keys.EDGE_MASK]
    assert (neighbours[edges] < n).all()
    rows = torch.arange(neighbours.shape[0])[:, None].expand_as(neighbours)
    assert torch.equal(neighbours[~edges], rows[~edges])


def test_seeding_is_deterministic():
    def rollout(seed):
        env = small_env(seed=seed)
        torch.manual_seed(seed)
        return env.rollout(20, break_when_any_done=False)

    a, b, c = rollout(3), rollout(3), rollout(4)
    assert (a == b).all()
    assert not torch.equal(a[keys.MAP_INDEX], c[keys.MAP_INDEX])


def test_reset_with_map_index_selects_map():
    env = small_env(seed=0)
    td = env.reset(TensorDict({keys.MAP_INDEX: torch.tensor([7])}, batch_size=()))
    assert td[keys.MAP_INDEX].item() == 7
    assert env.episode.map.name == "dungeon_7"


def test_reset_with_map_index_selects_map_through_a_transformed_env():
    from torchrl.envs import StepCounter, TransformedEnv

    env = TransformedEnv(small_env(seed=0, max_steps=8), StepCounter())
    td = env.reset(TensorDict({keys.MAP_INDEX: torch.tensor([5])}, batch_size=()))
    assert td[keys.MAP_INDEX].item() == 5 and env.base_env.episode.map.name == "dungeon_5"
    # Automatic resets do not replay the last map.
    rollout = env.rollout(20, break_when_any_done=False)
    assert len(set(rollout[keys.MAP_INDEX].reshape(-1).tolist())) > 1


def test_node_limit_error_names_the_setting():
    env = ExplorationEnv(max_nodes=4, seed=0)
    with pytest.raises(NodeLimitError, match="max_nodes"):  # a chosen map is never skipped
        td = env.reset(TensorDict({keys.MAP_INDEX: torch.tensor([0])}, batch_size=()))
        env.rollout(50, auto_reset=False, tensordict=td)


def test_random_draws_skip_maps_that_can_outgrow_the_padding():
    from grate.envs import graph_node_bound
    from grate.planners import make_planner

    maps = GeneratedMapSet(width=320, height=240)
    bounds = [graph_node_bound(maps.get(i), ExplorationEnvConfig()) for i in range(40)]
    limit = sorted(bounds)[len(bounds) // 2]  # about half the maps can outgrow it
    env = ExplorationEnv(map_set=maps, max_nodes=limit, max_steps=400, seed=1, sim=SimConfig(done_rule="frontier"))
    for _ in range(6):  # whole episodes: no graph outgrows the padding
        td = env.rollout(400, policy=make_planner("nearest"), break_when_any_done=True)
        assert graph_node_bound(env.episode.map, env.config) <= limit
        assert td[-1]["next", keys.NODE_COUNT].item() <= limit
    assert env.skipped_maps > 0
    with pytest.raises(NodeLimitError, match=r"100 maps drawn in a row .*env\.layout\.max_nodes=4"):
        ExplorationEnv(map_set=maps, max_nodes=4, seed=0).reset()


def test_invalid_action_raises():
    env = small_env(seed=0)
    td = env.reset()
    invalid = (~td[keys.ACTION_MASK]).nonzero()
    if len(invalid):
        td[keys.ACTION] = invalid[0, 0]
        with pytest.raises(ValueError, match="action mask"):
            env.step(td)


def test_unknown_setting_is_rejected():
    with pytest.raises(TypeError, match="max_node"):
        ExplorationEnv(max_node=10)


def test_truncation_at_max_steps():
    env = small_env(seed=0, max_steps=5)
    td = env.rollout(10, break_when_any_done=True)
    assert td.shape[0] <= 5
    last = td[-1]["next"]
    assert last[keys.DONE].item()
    assert last[keys.TERMINATED].item() or last[keys.TRUNCATED].item()


def test_serial_and_parallel_env_rollouts():
    # Batched envs sample random actions from the stacked spec; ActionMask on the outside
    # makes those samples respect each env's mask.
    serial = TransformedEnv(SerialEnv(2, make_small_env), ActionMask())
    td = serial.rollout(4, break_when_any_done=False)
    assert td.shape == (2, 4)
    parallel = TransformedEnv(ParallelEnv(2, make_small_env, mp_start_method="spawn"), ActionMask())
    try:
        check_env_specs(parallel)
        td = parallel.rollout(10, break_when_any_done=False)
        assert td[keys.NODE_FEATURES].shape == (2, 10, 160, len(FEATURE_NAMES))
        # max_steps=8: each worker's first episode ends (by the cap or by finishing) and resets.
        assert td["next", keys.DONE].any(-2).all()
    finally:
        parallel.close()


def test_render_and_gif(tmp_path):
    env = small_env(seed=0)
    td = env.reset()
    frames = [env.render()]
    for _ in range(3):
        td = env.step(env.rand_action(td))["next"]
        frames.append(env.render())
    # The 320 x 240 map drawing with the legend panel on its right.
    assert frames[0].shape[0] >= 240 and frames[0].shape[1] > 320 and frames[0].shape[2] == 3
    assert frames[0].dtype.name == "uint8"
    path = write_gif(frames, tmp_path / "episode.gif")
    assert (tmp_path / "episode.gif").stat().st_size > 0 and path.endswith(".gif")


def test_custom_map_set():
    env = ExplorationEnv(map_set=GeneratedMapSet(seed=100, width=320, height=240, count=2), max_nodes=160)
    names = [None, None, None]
    for i in range(3):
        env.reset()
        names[i] = env.episode.map.name
    assert names == ["dungeon_100", "dungeon_101", "dungeon_100"]


def test_fit_to_maps_sizes_padding_and_step_cap_for_large_maps_only():
    from grate.envs import fit_to_maps, graph_node_bound
    from grate.maps import GeneratedMapSet

    config = ExplorationEnvConfig()
    small = GeneratedMapSet(count=3).get(0)
    assert fit_to_maps(config, [small]) == config  # the default padding fits a 640 x 480 dungeon
    large = GeneratedMapSet(count=1, width=1200, height=900).get(0)
    bound = graph_node_bound(large, config)
    assert bound > config.layout.max_nodes
    fitted = fit_to_maps(config, [small, large])
    assert fitted.layout.max_nodes == bound and fitted.max_steps == bound
    # Settings the user chose are kept.
    chosen = fit_to_maps(ExplorationEnvConfig(max_steps=50), [large])
    assert chosen.max_steps == 50 and chosen.layout.max_nodes == bound


def test_graph_node_bound_bounds_a_full_exploration():
    from grate.envs import graph_node_bound
    from grate.maps import GeneratedMapSet
    from grate.planners import make_planner

    maps = GeneratedMapSet(count=1, width=320, height=240, seed=3)
    env = ExplorationEnv(map_set=maps, max_steps=200, sim=SimConfig(done_rule="frontier"))
    td = env.rollout(200, policy=make_planner("nearest"), break_when_any_done=True)
    nodes = int(td[-1]["next", "node_count"].item())
    assert nodes <= graph_node_bound(maps.get(0), env.config)
