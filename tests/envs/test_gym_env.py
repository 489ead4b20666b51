"""The Gymnasium adapter."""

from __future__ import annotations

import gymnasium
import numpy as np
from gymnasium.utils.env_checker import check_env

import grate.envs  # noqa: F401  (registers the env)
from grate import keys


def test_gymnasium_check_env():
    env = gymnasium.make("grate/Exploration-v0", map_width=320, map_height=240, max_nodes=160)
    check_env(env.unwrapped, skip_render_check=True)


def test_same_dynamics_as_torchrl_env():
    from grate.envs import ExplorationEnv

    gym_env = gymnasium.make("grate/Exploration-v0").unwrapped
    obs, info = gym_env.reset(options={"map_index": 3})
    env = ExplorationEnv()
    from tensordict import TensorDict
    import torch

    td = env.reset(TensorDict({keys.MAP_INDEX: torch.tensor([3])}, batch_size=()))
    for _ in range(5):
        assert np.array_equal(obs[keys.NODE_FEATURES], td[keys.NODE_FEATURES].numpy())
        action = int(np.nonzero(obs[keys.ACTION_MASK])[0][-1])
        obs, reward, terminated, truncated, info = gym_env.step(action)
        td[keys.ACTION] = torch.tensor(action)
        td = env.step(td)["next"]
        assert reward == np.float32(td[keys.REWARD].item()) or abs(reward - td[keys.REWARD].item()) < 1e-5


def test_invalid_action_keeps_position_and_is_flagged():
    env = gymnasium.make("grate/Exploration-v0", max_steps=3).unwrapped
    for seed in range(20):
        obs, info = env.reset(seed=seed)
        invalid = np.nonzero(obs[keys.ACTION_MASK] == 0)[0]
        if len(invalid):
            break
    obs2, reward, terminated, truncated, info = env.step(int(invalid[0]))
    assert info["invalid_action"] and reward < 0
    assert np.array_equal(obs2[keys.ROBOT_POSITION], obs[keys.ROBOT_POSITION])
    env.step(int(invalid[0]))
    *_, truncated, _ = env.step(int(invalid[0]))
    assert truncated


def test_rgb_render():
    env = gymnasium.make("grate/Exploration-v0", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape[0] == 480 and frame.shape[1] > 640 and frame.shape[2] == 3  # map and legend panel
