"""The privileged rollout planner and the utility planner's choice on an episode."""

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from grate import keys
from grate.envs import ExplorationEnv
from grate.envs.observation import build_observation
from grate.maps import GeneratedMapSet, generate_dungeon
from grate.planners import RolloutPlanner, UtilityPlanner
from grate.planners.guard import LoopGuard
from grate.planners.episode import slot_scores, utility_slot_costs
from grate.sim.exploration import Exploration, SimConfig

COVERAGE = SimConfig(done_rule="coverage")


def utility_completion(episode: Exploration, decay: float = 0.015, max_steps: int = 128) -> Exploration:
    while not episode.complete and episode.steps < max_steps:
        episode.step(int(np.argmin(utility_slot_costs(episode, decay))))
    return episode


def test_utility_slot_costs_pick_the_utility_planners_move():
    env = ExplorationEnv(map_set=GeneratedMapSet(seed=11, width=320, height=240, count=1), max_steps=60)
    planner = UtilityPlanner()
    td = env.reset()
    for _ in range(60):
        costs = utility_slot_costs(env.episode, planner.decay)
        valid = env.episode.valid_slots()
        assert np.isinf(costs[~valid]).all() and np.isfinite(costs[valid]).any()
        action = int(planner(td)[keys.ACTION])
        # The planner's first hop lies on a shortest path to the same target (ties aside).
        assert costs[action] == pytest.approx(costs.min(), abs=1e-6)
        td = env.step(td)["next"]
        if td[keys.DONE].item():
            break


def test_a_copy_of_the_episode_is_independent_and_shares_the_map():
    episode = Exploration(generate_dungeon(2, 320, 240), COVERAGE)
    trial = episode.copy()
    assert trial.map is episode.map
    trial.step(0)
    assert (trial.steps, episode.steps, episode.travel_distance) == (1, 0, 0.0)
    assert trial.travel_distance > 0 and trial.graph is not episode.graph and trial.belief is not episode.belief


@pytest.mark.parametrize("seed", [0, 4, 9])
def test_rollout_never_travels_more_than_the_utility_planner_it_completes_with(seed):
    # Rollout improvement: the utility planner's own move is always among the completions
    # tried, so the chosen one is never longer and the episode's total never grows.
    grid_map = generate_dungeon(seed, 320, 240)
    base = utility_completion(Exploration(grid_map, COVERAGE))
    episode = Exploration(grid_map, COVERAGE)
    planner = RolloutPlanner()
    while not episode.complete and episode.steps < 128:
        before = (episode.steps, episode.travel_distance, episode.belief.copy())
        decision = planner.decide(episode)
        assert (episode.steps, episode.travel_distance) == before[:2] and np.array_equal(episode.belief, before[2])
        episode.step(decision.slot)
    assert base.complete and episode.complete
    assert episode.travel_distance <= base.travel_distance + 1e-6


def test_scores_rank_the_completions():
    episode = Exploration(generate_dungeon(6, 320, 240), COVERAGE)
    for _ in range(3):
        episode.step(int(np.argmin(utility_slot_costs(episode, 0.015))))
    decision = RolloutPlanner(prune=1e9).decide(episode)  # no pruning: every completion is exact
    valid = np.flatnonzero(episode.valid_slots())
    travel = {}
    for slot in valid:
        trial = episode.copy()
        start = trial.travel_distance
        trial.step(int(slot))
        travel[int(slot)] = utility_completion(trial).travel_distance - start
    best = min(travel.values())
    for slot, distance in travel.items():
        assert decision.scores[slot] == pytest.approx(best / distance)
    assert travel[decision.slot] == pytest.approx(best)


@pytest.mark.parametrize("options", [{"horizon": 0}, {"prune": 1.0}, {"decay": -1.0}, {"margin": -1.0},
                                     {"base": "nearest"}, {"checkpoint": "policy.pt"}, {"candidates": 0}])
def test_bad_options_are_refused(options):
    with pytest.raises(ValueError, match=next(iter(options))):
        RolloutPlanner(**options)


def policy_completion(completer, episode: Exploration, layout, max_moves: int) -> Exploration:
    """The learned base alone on ``episode``, one observation at a time."""
    completer.reset()
    for _ in range(max_moves):
        if episode.complete:
            break
        observation = build_observation(episode, layout)
        td = TensorDict({k: torch.from_numpy(v[None]) for k, v in observation.items()}, batch_size=[1])
        episode.step(int(completer(td)[keys.ACTION]))
    return episode


def test_policy_completions_in_lockstep_equal_one_at_a_time():
    # The batch drops each completion as it finishes, and the loop guard's state must follow
    # its episode through the renumbering: every slot's cost equals that of its completion
    # run alone with a fresh guard.
    episode = Exploration(generate_dungeon(6, 320, 240), COVERAGE)
    for _ in range(3):
        episode.step(int(np.argmin(utility_slot_costs(episode, 0.015))))
    planner = RolloutPlanner(base="grate", prune=1e9, horizon=60)  # the shipped policy completes
    assert isinstance(planner.completer, LoopGuard)
    decision = planner.decide(episode)
    valid = np.flatnonzero(episode.valid_slots())
    travel = {}
    for slot in valid:
        trial = episode.copy()
        trial.step(int(slot))
        trial = policy_completion(planner.completer, trial, planner.layout, 59)
        travel[int(slot)] = trial.travel_distance - episode.travel_distance if trial.complete else np.inf
    finished = [t for t in travel.values() if np.isfinite(t)]
    assert len(set(np.round(finished, 3))) > 1, "the completions should end at different lengths"
    best = min(finished)
    for slot, distance in travel.items():
        assert decision.scores[slot] == pytest.approx(best / distance if np.isfinite(distance) else 0.0)
    assert travel[decision.slot] == pytest.approx(best)
    assert planner.options()["base"] == "grate"


@pytest.mark.parametrize("base", ["utility", "grate"])
def test_candidates_complete_only_the_base_planners_best_slots(base):
    episode = Exploration(generate_dungeon(6, 320, 240), COVERAGE)
    for _ in range(3):
        episode.step(int(np.argmin(utility_slot_costs(episode, 0.015))))
    valid = np.flatnonzero(episode.valid_slots())
    full = RolloutPlanner(base=base, prune=1e9, horizon=60)
    planner = RolloutPlanner(base=base, prune=1e9, horizon=60, candidates=3)
    if base == "utility":
        ranked = valid[np.argsort(utility_slot_costs(episode, 0.015)[valid], kind="stable")]
    else:
        observation = build_observation(episode, planner.layout)
        td = TensorDict({k: torch.from_numpy(v[None]) for k, v in observation.items()}, batch_size=[1])
        probs = planner.completer.planner(td)[keys.PROBS].reshape(-1).numpy()
        ranked = valid[np.argsort(-probs[valid], kind="stable")]
    tried = ranked[:3]
    assert valid.size > 3
    decision, every = planner.decide(episode), full.decide(episode)
    assert decision.slot in tried and np.all(decision.scores[np.setdiff1d(valid, tried)] == 0)
    # Without pruning the tried slots' completions are those of the full decision.
    completed = every.scores[tried] > 0
    best = (every.scores[tried] / every.scores[tried].max())[completed]
    assert decision.scores[tried][completed] == pytest.approx(best)
    assert planner.options()["candidates"] == 3
    assert RolloutPlanner(base=base, candidates=valid.size).decide(episode).scores == pytest.approx(
        RolloutPlanner(base=base).decide(episode).scores)


def test_an_infinite_margin_keeps_the_utility_planners_moves():
    grid_map = generate_dungeon(5, 320, 240)
    base = utility_completion(Exploration(grid_map, COVERAGE))
    episode = Exploration(grid_map, COVERAGE)
    planner = RolloutPlanner(margin=float("inf"))
    while not episode.complete and episode.steps < 128:
        episode.step(planner.decide(episode).slot)
    assert episode.path == base.path


@pytest.mark.filterwarnings("error::RuntimeWarning")  # no inf - inf on the way
def test_with_no_completion_finished_it_scores_the_slots_as_the_utility_planner():
    # One move cannot finish exploring a 640 x 480 map: every completion runs out of horizon.
    episode = Exploration(generate_dungeon(5), COVERAGE)
    decision = RolloutPlanner(horizon=1).decide(episode)
    expected = slot_scores(episode.valid_slots(), utility_slot_costs(episode, RolloutPlanner().decay))
    assert decision.slot == expected.slot and decision.scores == pytest.approx(expected.scores)


def test_the_learned_base_is_chosen_on_the_command_line():
    from hydra import compose, initialize_config_dir

    from grate.cli import evaluate as app

    with initialize_config_dir(str(app.CONF_DIR), version_base="1.3"):
        cfg = compose("evaluate", overrides=["planner=rollout", "planner.base=grate", "planner.candidates=8"])
    _, planner = app.build_planner(cfg.planner)
    assert planner.options()["base"] == "grate" and isinstance(planner.completer, LoopGuard)
    assert planner.candidates == 8
