import numpy as np
import pytest
import torch
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import check_env_specs

from grate import keys
from grate.envs import ExplorationEnv
from grate.maps import GeneratedMapSet
from grate.planners import make_planner
from grate.transforms import TeacherLabels


def labelled_env(temperature):
    base = ExplorationEnv(map_set=GeneratedMapSet(seed=5, width=320, height=240, count=2), max_steps=40)
    return TransformedEnv(base, TeacherLabels(make_planner("oracle"), temperature))


def test_labels_are_the_oracles_decision_in_every_state():
    env = labelled_env(0.05)
    check_env_specs(env)
    oracle = make_planner("oracle").attach(env.base_env)
    td = env.reset()
    for _ in range(8):
        decision = oracle.decide(env.base_env.episode)
        assert int(td[keys.EXPERT_ACTION]) == decision.slot
        probs = td[keys.EXPERT_PROBS]
        mask = td[keys.ACTION_MASK]
        assert torch.all(probs[~mask] == 0) and probs.sum().item() == pytest.approx(1.0, abs=1e-5)
        assert int(probs.argmax()) in set(decision.best_slots.tolist())
        scores = td[keys.EXPERT_SCORES].numpy()
        assert np.all(scores[~mask.numpy()] == 0)
        np.testing.assert_allclose(scores[mask.numpy()], decision.scores[mask.numpy()], rtol=1e-6)
        td["action"] = td[keys.EXPERT_ACTION]
        td = env.step(td)["next"]
        if td["done"].item():
            break


def test_zero_temperature_gives_one_hot_labels():
    td = labelled_env(0.0).reset()
    probs = td[keys.EXPERT_PROBS].numpy()
    assert np.count_nonzero(probs) == 1 and probs[int(td[keys.EXPERT_ACTION])] == 1.0


def test_needs_a_planner_that_reads_the_episode():
    with pytest.raises(TypeError, match="EpisodePlanner"):
        TeacherLabels(make_planner("utility"))
