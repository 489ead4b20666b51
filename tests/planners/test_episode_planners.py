"""Behaviour shared by the planners that decide on the episode (oracle, tare_local, nbvp, rollout)."""

import pickle

import numpy as np
import pytest
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from grate import keys
from grate.envs import ExplorationEnv
from grate.maps import GeneratedMapSet, generate_dungeon
from grate.planners import EpisodePlanner, make_planner
from grate.planners.episode import utility_slot_costs, utility_values
from grate.sim.exploration import Exploration, SimConfig

PLANNERS = ["oracle", "tare_local", "nbvp", "rollout"]
COVERAGE = SimConfig(done_rule="coverage")


def run_decisions(planner, episode, max_steps=128):
    """Step ``episode`` with the planner's decisions; returns the chosen slots."""
    slots = []
    while not episode.complete and episode.steps < max_steps:
        decision = planner.decide(episode)
        valid = episode.valid_slots()
        assert valid[decision.slot], "an illegal action"
        assert decision.scores.shape == valid.shape
        assert (decision.scores[~valid] == 0).all() and decision.scores[decision.slot] == pytest.approx(1.0)
        assert decision.slot in decision.best_slots
        slots.append(decision.slot)
        episode.step(decision.slot)
    return slots


@pytest.mark.parametrize("name", PLANNERS)
def test_completes_small_map_and_repeats_exactly(name):
    grid_map = generate_dungeon(3, 320, 240)
    first = Exploration(grid_map, COVERAGE)
    slots = run_decisions(make_planner(name), first)
    assert first.complete
    second = Exploration(grid_map, COVERAGE)
    assert run_decisions(make_planner(name), second) == slots
    assert second.travel_distance == first.travel_distance


@pytest.mark.parametrize("seed", [1, 3, 8])
def test_oracle_also_completes_under_the_frontier_rule(seed):
    # Training's done rule needs every frontier gone, not only the pixels the oracle covers.
    episode = Exploration(generate_dungeon(seed, 320, 240), SimConfig(done_rule="frontier"))
    run_decisions(make_planner("oracle"), episode)
    assert episode.complete and episode.steps < 128


@pytest.mark.parametrize("name", PLANNERS)
def test_env_rollout_when_attached(name):
    env = ExplorationEnv(map_set=GeneratedMapSet(seed=5, width=320, height=240, count=1), max_steps=100)
    planner = make_planner(name, temperature=0.5)
    assert isinstance(planner, EpisodePlanner)
    with pytest.raises(RuntimeError, match="attach"):
        planner(env.reset())
    planner.attach(env)
    rollout = env.rollout(100, policy=planner)
    assert rollout["next", keys.TERMINATED][-1].item() or rollout.shape[0] == 100
    mask = rollout[keys.ACTION_MASK]
    assert mask.gather(-1, rollout[keys.ACTION][:, None]).all()
    probs = rollout[keys.PROBS]
    assert (probs[~mask] == 0).all() and torch.allclose(probs.sum(-1), torch.ones(probs.shape[0]))
    assert torch.equal(probs.argmax(-1), rollout[keys.ACTION])
    # Sampling draws valid slots too.
    torch.manual_seed(0)
    with set_exploration_type(ExplorationType.RANDOM):
        sampled = env.rollout(5, policy=planner)
    assert sampled[keys.ACTION_MASK].gather(-1, sampled[keys.ACTION][:, None]).all()
    # A state of another episode is refused, also one at the same node of a graph as large.
    with pytest.raises(RuntimeError, match="not the state"):
        planner(rollout[0].clone())
    now = sampled[-1]["next"].clone()
    planner(now.clone())
    now[keys.TRAVEL_DISTANCE] += 20.0
    with pytest.raises(RuntimeError, match="px travelled"):
        planner(now)


@pytest.mark.parametrize("name", PLANNERS)
def test_pickles_without_its_env(name):
    env = ExplorationEnv(map_set=GeneratedMapSet(seed=1, width=320, height=240, count=1))
    planner = make_planner(name).attach(env)
    td = env.reset()
    planner(td)
    copy = pickle.loads(pickle.dumps(planner))
    with pytest.raises(RuntimeError, match="attach"):
        copy(td)
    assert int(copy.attach(env)(td)[keys.ACTION]) == int(planner(td)[keys.ACTION])


class _MapWithoutTruth:
    """Stands in for the episode's map while a planner decides: only its name is readable."""

    def __init__(self, name):
        self.name = name

    @property
    def free(self):
        raise AssertionError("the planner read the ground truth")


@pytest.mark.parametrize("name", ["tare_local", "nbvp"])
def test_only_the_oracle_reads_the_ground_truth(name):
    planner = make_planner(name)
    assert not planner.privileged and make_planner("oracle").privileged and make_planner("rollout").privileged
    episode = Exploration(generate_dungeon(2, 320, 240), COVERAGE)
    truth = episode.map
    for _ in range(5):
        episode.map = _MapWithoutTruth(truth.name)
        slot = planner.decide(episode).slot
        episode.map = truth
        episode.step(slot)


def test_oracle_labels_equally_good_first_hops():
    episode = Exploration(generate_dungeon(4, 320, 240), COVERAGE)
    decision = make_planner("oracle").decide(episode)
    best = decision.best_slots
    assert decision.slot == best[0] and np.all(decision.scores[best] > 1 - 1e-6)


@pytest.mark.parametrize("name", PLANNERS)
def test_config_group_round_trip(name):
    from hydra import compose, initialize_config_dir

    from grate.cli import evaluate as app

    with initialize_config_dir(str(app.CONF_DIR), version_base="1.3"):
        cfg = compose("evaluate", overrides=[f"planner={name}", "planner.temperature=0.5"])
    planner_name, planner = app.build_planner(cfg.planner)
    assert planner_name == name and planner.options()["temperature"] == 0.5


@pytest.mark.slow
def test_evaluation_app_attaches_in_worker_processes(tmp_path):
    from hydra import compose, initialize_config_dir

    from grate.cli import evaluate as app

    overrides = ["planner=oracle", "maps.count=2", "maps.width=320", "maps.height=240", "workers=2", "progress=false"]
    with initialize_config_dir(str(app.CONF_DIR), version_base="1.3"):
        cfg = compose("evaluate", overrides=overrides)
    summary = app.run(cfg, out_dir=tmp_path)
    assert summary["success_rate"] == 1.0


def test_the_utility_objective_clips_the_utility_as_the_observation_does():
    value = utility_values(np.array([0.0, 1.0, 50.0, 80.0]), np.array([0.0, 0.0, 10.0, 10.0]), decay=0.1)
    assert value[0] == value[1] == 0.0 and value[2] == value[3] == pytest.approx(np.log(50.0) - 1.0)


def test_tare_without_a_viewpoint_heads_for_the_utility_planners_target():
    # No viewpoint reaches this minimum gain, so every move is the fallback: the utility
    # planner's move (its objective and target, as the rollout planner computes them).
    episode = Exploration(generate_dungeon(3, 640, 480), COVERAGE)
    planner = make_planner("tare_local", min_gain=10**6)
    while not episode.complete and episode.steps < 40:
        costs = utility_slot_costs(episode, planner.decay)
        slot = planner.decide(episode).slot
        assert costs[slot] <= costs.min() + 1e-9
        episode.step(slot)
    assert episode.steps > 10
