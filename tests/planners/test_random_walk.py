"""The random planner: uniform over the valid slots, reproducible, never an invalid slot."""

import torch
from tensordict import TensorDict

from grate import keys
from grate.envs import ExplorationEnv
from grate.planners import RandomPlanner, make_planner


def _masks(rows):
    mask = torch.zeros(len(rows), 25, dtype=torch.bool)
    for i, valid in enumerate(rows):
        mask[i, :valid] = True
    return mask


def test_draws_only_valid_slots_uniformly():
    mask = _masks([3] * 3000 + [25] * 10)
    td = RandomPlanner(seed=0)(TensorDict({keys.ACTION_MASK: mask}, batch_size=[mask.shape[0]]))
    action = td[keys.ACTION]
    assert bool(mask.gather(-1, action[:, None]).all())
    counts = torch.bincount(action[:3000], minlength=3).float()
    assert counts.min() > 900 and counts.max() < 1100  # ~1000 each
    probs = td[keys.PROBS]
    assert torch.allclose(probs[0, :3], torch.full((3,), 1 / 3)) and bool((probs[0, 3:] == 0).all())
    assert bool((td[keys.LOGITS][0, 3:] < -1e7).all())


def test_seeded_and_batch_shapes():
    mask = _masks([5, 9, 2, 25, 13, 7]).reshape(2, 3, 25)
    a = make_planner("random", seed=4)(TensorDict({keys.ACTION_MASK: mask}, batch_size=[2, 3]))[keys.ACTION]
    b = make_planner("random", seed=4)(TensorDict({keys.ACTION_MASK: mask}, batch_size=[2, 3]))[keys.ACTION]
    assert a.shape == (2, 3) and torch.equal(a, b)


def test_env_rollout_with_the_global_rng_untouched():
    env = ExplorationEnv(seed=0, max_steps=6)
    state = torch.get_rng_state()
    rollout = env.rollout(6, policy=RandomPlanner(seed=1))
    assert torch.equal(state, torch.get_rng_state())
    assert bool(rollout[keys.ACTION_MASK].gather(-1, rollout[keys.ACTION][..., None]).all())
