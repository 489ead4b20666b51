"""Lookahead on a predicted map: the imagined episode, the predicted map's invariants, and the
planner's decisions."""

import numpy as np
import pytest
import torch
from scipy.ndimage import distance_transform_edt

from grate.envs.observation import ObservationLayout
from grate.evaluation.runner import evaluate_planner
from grate.maps import GridMap, generate_dungeon, make_map_set
from grate.modules.map_completion import MapCompletionConfig, MapCompletionNet, save_map_completion
from grate.planners import LookaheadPlanner, LoopGuard, RolloutPlanner, make_planner
from grate.planners.episode import slot_scores, utility_slot_costs
from grate.planners.lookahead import predicted_map
from grate.planners.rollout import stacked_observations
from grate.sim.exploration import Exploration, SimConfig

COVERAGE = SimConfig(done_rule="coverage")


@pytest.fixture(scope="module")
def tiny_completion(tmp_path_factory) -> str:
    """The file of a small untrained network."""
    torch.manual_seed(0)
    net = MapCompletionNet(MapCompletionConfig(width=8))
    return str(save_map_completion(net, tmp_path_factory.mktemp("completion") / "tiny.pt"))


class ConstantNet(MapCompletionNet):
    """Every block free with probability ``p``."""

    def __init__(self, p: float, block: int = 4):
        super().__init__(MapCompletionConfig(block=block, width=8))
        self.p = p

    def free_probability(self, belief):
        return np.full((-(-belief.shape[0] // self.config.block), -(-belief.shape[1] // self.config.block)), self.p,
                       np.float32)


def explored(seed: int, moves: int) -> Exploration:
    episode = Exploration(generate_dungeon(seed, 320, 240), COVERAGE)
    for _ in range(moves):
        episode.step(slot_scores(episode.valid_slots(), utility_slot_costs(episode, 0.015)).slot)
    return episode


def test_an_imagined_episode_keeps_the_state_and_scans_the_imagined_map():
    episode = explored(2, 4)
    free = episode.belief != 2  # every unknown pixel imagined free
    imagined = episode.imagine(free)
    assert imagined.map is not episode.map and imagined.map.free is not episode.map.free
    assert (imagined.steps, imagined.travel_distance, imagined.current_node) == (
        episode.steps, episode.travel_distance, episode.current_node)
    np.testing.assert_array_equal(imagined.belief, episode.belief)
    assert imagined.unseen_free == int(free.sum() - (episode.belief == 1).sum())
    imagined.step(int(np.flatnonzero(imagined.valid_slots())[0]))
    assert episode.steps == 4 and imagined.steps == 5
    # Its scans see the imagined free space only, never the real map's walls behind it.
    assert not ((imagined.belief == 1) & ~free).any()


def test_imagining_the_true_map_goes_on_as_the_episode_itself():
    episode = explored(3, 3)
    imagined, copied = episode.imagine(episode.map.free), episode.copy()
    for _ in range(6):
        slot = slot_scores(copied.valid_slots(), utility_slot_costs(copied, 0.015)).slot
        assert imagined.step(slot) == copied.step(slot)
        np.testing.assert_array_equal(imagined.belief, copied.belief)
        assert (imagined.complete, imagined.unseen_free) == (copied.complete, copied.unseen_free)


def test_an_imagined_map_must_agree_with_the_belief():
    episode = explored(2, 2)
    with pytest.raises(ValueError, match="agree with the belief"):
        episode.imagine(np.zeros_like(episode.map.free))  # known free space imagined as wall
    with pytest.raises(ValueError, match="agree with the belief"):
        episode.imagine(np.ones_like(episode.map.free))  # known walls imagined free
    with pytest.raises(ValueError, match="shape"):
        episode.imagine(np.ones((3, 3), bool))


@pytest.mark.parametrize("seed", [0, 5])
@pytest.mark.parametrize("reach", [0.0, 30.0])
def test_the_predicted_map_extends_the_belief_only_within_reach(seed, reach):
    episode = explored(seed, 5)
    belief = episode.belief
    within = (belief == 0) & (distance_transform_edt(belief == 0) <= reach)
    torch.manual_seed(seed)
    net = MapCompletionNet(MapCompletionConfig(width=8)).eval()
    for threshold in (0.01, 0.5, 0.99):
        free = predicted_map(net, belief, reach, threshold)
        np.testing.assert_array_equal(free[belief != 0], belief[belief != 0] == 1)  # the belief, unchanged
        assert not (free & (belief == 0) & ~within).any()
    np.testing.assert_array_equal(predicted_map(ConstantNet(1.0), belief, reach, 0.5), (belief == 1) | within)
    np.testing.assert_array_equal(predicted_map(ConstantNet(0.0), belief, reach, 0.5), belief == 1)


def test_with_nothing_imagined_it_makes_the_utility_planners_move(tiny_completion):
    planner = LookaheadPlanner(completion=tiny_completion, reach=80.0)
    planner.net = ConstantNet(0.0)
    for seed in (1, 3):
        episode = explored(seed, 3)
        expected = slot_scores(episode.valid_slots(), utility_slot_costs(episode, planner.rollout.decay))
        assert planner.decide(episode).slot == expected.slot


def test_with_the_true_map_imagined_it_decides_as_the_rollout_planner(tiny_completion):
    # A network that knew the map would make the lookahead the (privileged) rollout planner.
    class Truth(MapCompletionNet):
        def __init__(self, free):
            super().__init__(MapCompletionConfig(block=1, width=8))
            self.free = free

        def free_probability(self, belief):
            return self.free.astype(np.float32)

    episode = explored(4, 3)
    planner = LookaheadPlanner(completion=tiny_completion, reach=1e6, candidates=4)
    planner.net = Truth(episode.map.free)
    rollout = RolloutPlanner(candidates=4)
    for _ in range(3):
        decision = planner.decide(episode)
        assert decision.slot == rollout.decide(episode).slot
        episode.step(decision.slot)


def test_it_explores_a_small_map(tiny_completion):
    planner = make_planner("lookahead", completion=tiny_completion, candidates=3)
    assert isinstance(planner, LookaheadPlanner) and not planner.privileged
    episode = Exploration(generate_dungeon(7, 320, 240), COVERAGE)
    while not episode.complete and episode.steps < 128:
        before = episode.travel_distance
        slot = planner.decide(episode).slot
        assert episode.travel_distance == before and episode.valid_slots()[slot]
        episode.step(slot)
    assert episode.complete


@pytest.mark.parametrize("seed,policy", [(2, None), (6, None), (2, "grate")])
def test_its_decisions_do_not_depend_on_the_unseen_ground_truth(seed, policy, tiny_completion):
    # The same state over another ground truth (every unseen pixel free): the same move.
    planner = LookaheadPlanner(completion=tiny_completion, candidates=4, policy=policy)
    episode = explored(seed, 4)
    other = episode.copy()
    other.map = GridMap(free=episode.map.free | (episode.belief == 0), start=episode.map.start)
    for _ in range(3):
        first, second = planner.decide(episode), planner.decide(other)
        assert first.slot == second.slot
        np.testing.assert_array_equal(first.scores, second.scores)
        episode.step(first.slot)
        other = episode.copy()
        other.map = GridMap(free=episode.map.free | (episode.belief == 0), start=episode.map.start)


def test_bad_options_are_named(tiny_completion):
    with pytest.raises(ValueError, match="planner.reach"):
        LookaheadPlanner(completion=tiny_completion, reach=-1)
    with pytest.raises(ValueError, match="planner.threshold"):
        LookaheadPlanner(completion=tiny_completion, threshold=1.0)
    with pytest.raises(ValueError, match="planner.policy must be null or one of 'grate', 'ariadne'"):
        LookaheadPlanner(completion=tiny_completion, policy="utility")
    with pytest.raises(ValueError, match="planner.checkpoint='p.pt' needs a planner.policy"):
        LookaheadPlanner(completion=tiny_completion, checkpoint="p.pt")
    with pytest.raises(ValueError, match="planner.weight"):
        LookaheadPlanner(completion=tiny_completion, policy="grate", weight=-1.0)
    with pytest.raises(ValueError, match="planner.search_unseen_px=100 needs a planner.policy"):
        LookaheadPlanner(completion=tiny_completion, search_unseen_px=100)
    with pytest.raises(ValueError, match="planner.search_unseen_px must be null or a finite number"):
        LookaheadPlanner(completion=tiny_completion, policy="grate", search_unseen_px=-1)


@pytest.fixture(scope="module")
def policy_move():
    """The shipped GRATE policy's greedy move in an episode, alone."""
    policy = make_planner("grate", loop_guard={"enabled": False})
    layout = ObservationLayout(bounded=True)
    return lambda episode: int(policy(stacked_observations([episode], layout)).get("action").reshape(-1)[0])


def test_weighing_nothing_it_makes_the_policys_move_and_weighing_much_the_completions(tiny_completion, policy_move):
    alone = LookaheadPlanner(completion=tiny_completion, candidates=4)
    unweighted = LookaheadPlanner(completion=tiny_completion, candidates=4, policy="grate", weight=0.0)
    heavy = LookaheadPlanner(completion=tiny_completion, candidates=4, policy="grate", weight=1e4)
    unique = 0
    for seed in (1, 4, 8):
        episode = explored(seed, 4)
        valid = episode.valid_slots()
        decision = unweighted.decide(episode)
        assert decision.slot == policy_move(episode)
        assert decision.scores[decision.slot] == 1.0 and (decision.scores[~valid] == 0).all()
        assert ((decision.scores >= 0) & (decision.scores <= 1)).all()
        completions = alone.decide(episode)
        if completions.best_slots.size == 1:  # the completions' move wins over any distribution
            unique += 1
            assert heavy.decide(episode).slot == completions.slot
        # A slot the completions scored 0 (left out of the candidates) is never taken.
        assert completions.scores[heavy.decide(episode).slot] > 0
    assert unique > 0


def test_it_completes_only_once_the_imagined_map_is_small_enough(tiny_completion, policy_move):
    def no_completions(episode):
        raise AssertionError("the completions ran while the imagined map held more than search_unseen_px")

    late = LookaheadPlanner(completion=tiny_completion, reach=1e6, policy="grate", search_unseen_px=0)
    always = LookaheadPlanner(completion=tiny_completion, reach=1e6, policy="grate")
    never_reached = LookaheadPlanner(completion=tiny_completion, reach=1e6, policy="grate", search_unseen_px=1e12)
    late.net = always.net = never_reached.net = ConstantNet(1.0)
    late.rollout.decide = no_completions
    assert late.options()["search_unseen_px"] == 0 and "search_unseen_px" not in always.options()
    for seed in (2, 6):
        episode = explored(seed, 3)
        assert episode.imagine(predicted_map(late.net, episode.belief, 1e6, 0.5)).unseen_free > 0
        decision = late.decide(episode)
        assert decision.slot == policy_move(episode) and decision.scores[decision.slot] == 1.0
        assert (decision.scores[~episode.valid_slots()] == 0).all()
        weighed, unreached = always.decide(episode), never_reached.decide(episode)
        assert unreached.slot == weighed.slot
        np.testing.assert_array_equal(unreached.scores, weighed.scores)
    # With nothing imagined beyond the belief the limit is met: the utility planner's scores
    # (the completions of an imagined map with nothing left) weigh the policy, as without it.
    late.net = always.net = ConstantNet(0.0)
    episode = explored(2, 3)
    np.testing.assert_array_equal(late.decide(episode).scores, always.decide(episode).scores)


def test_with_a_policy_it_runs_in_a_loop_guard_and_explores(tiny_completion):
    guarded = make_planner("lookahead", completion=tiny_completion, candidates=3, policy="grate")
    assert isinstance(guarded, LoopGuard) and isinstance(guarded.planner, LookaheadPlanner)
    assert isinstance(make_planner("lookahead", completion=tiny_completion, policy="grate",
                                   loop_guard={"enabled": False}), LookaheadPlanner)
    assert isinstance(make_planner("lookahead", completion=tiny_completion), LookaheadPlanner)
    assert guarded.options()["policy"] == "grate" and "loop_guard" in guarded.options()
    # The evaluation attaches the planner inside the guard to each episode.
    [result] = evaluate_planner(guarded, make_map_set(count=1, seed=7, width=320, height=240))
    assert result.success


def test_it_weighs_the_ariadne_policy_too(tiny_completion):
    planner = LookaheadPlanner(completion=tiny_completion, candidates=3, policy="ariadne")
    episode = explored(3, 3)
    decision = planner.decide(episode)
    assert episode.valid_slots()[decision.slot] and decision.scores[decision.slot] == 1.0


def test_a_margin_no_completion_can_save_keeps_the_utility_planners_move(tiny_completion):
    planner = LookaheadPlanner(completion=tiny_completion, reach=1e6, margin=1e6)
    planner.net = ConstantNet(1.0)
    episode = explored(5, 2)
    for _ in range(3):
        expected = slot_scores(episode.valid_slots(), utility_slot_costs(episode, planner.rollout.decay))
        assert planner.decide(episode).slot == expected.slot
        episode.step(expected.slot)
