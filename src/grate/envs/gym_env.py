"""Gymnasium adapter: the same dynamics and observation as :class:`ExplorationEnv`."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from grate import keys
from grate.envs.exploration_env import ExplorationEnvConfig, resolve_config
from grate.envs.observation import build_observation
from grate.maps import MapSet, make_map_set
from grate.sim.exploration import Exploration


class GymExplorationEnv(gym.Env):
    """Autonomous exploration on an informative graph, for Gymnasium users.

    Registered as ``"grate/Exploration-v0"`` when :mod:`grate.envs` is imported.

    **Action space.** ``Discrete(K)``: a neighbour slot of the current node; only slots with
    ``observation["action_mask"]`` set are valid (``info["action_mask"]`` holds the same mask,
    ready for ``action_space.sample(mask=...)``). An invalid action leaves the robot where it
    is, costs ``invalid_action_penalty`` and still counts towards ``max_steps``, so generic
    Gymnasium agents that ignore the mask keep running (the TorchRL env raises instead).

    **Observation space.** ``Dict`` of the padded graph arrays of :mod:`grate.keys`.

    **Rewards, episode end, maps.** As :class:`grate.envs.ExplorationEnv`; ``truncated`` after
    ``max_steps`` decisions.

    Args:
        config: env settings.
        map_set: maps to play (default: built from the config's map settings).
        render_mode: ``"rgb_array"`` or None.
        invalid_action_penalty: reward of an invalid action.
        **overrides: fields of :class:`ExplorationEnvConfig`.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 5}

    def __init__(
        self,
        config: ExplorationEnvConfig | None = None,
        map_set: MapSet | None = None,
        render_mode: str | None = None,
        invalid_action_penalty: float = 1.0,
        **overrides,
    ):
        config = resolve_config(config, overrides)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.config = config
        self.render_mode = render_mode
        self.invalid_action_penalty = float(invalid_action_penalty)
        self._steps = 0
        self.map_set = map_set or make_map_set(
            config.map_dir, config.map_count, config.map_seed, config.map_width, config.map_height
        )
        self._sequential = config.map_order == "sequential" or (config.map_order is None and self.map_set.is_finite)
        self._episodes = 0
        self._episode: Exploration | None = None
        n, k = config.layout.max_nodes, config.layout.k
        self.action_space = spaces.Discrete(k)
        self.observation_space = spaces.Dict(
            {
                keys.NODE_FEATURES: spaces.Box(-np.inf, np.inf, shape=(n, config.layout.num_features), dtype=np.float32),
                keys.NODE_POSITIONS: spaces.Box(0.0, np.inf, shape=(n, 2), dtype=np.float32),
                keys.NODE_MASK: spaces.MultiBinary(n),
                keys.NEIGHBOURS: spaces.Box(0, n - 1, shape=(n, k), dtype=np.int16),
                keys.EDGE_MASK: spaces.MultiBinary((n, k)),
                keys.CURRENT_NODE: spaces.Box(0, n - 1, shape=(1,), dtype=np.int64),
                keys.NODE_COUNT: spaces.Box(1, n, shape=(1,), dtype=np.int64),
                keys.ROBOT_POSITION: spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32),
                keys.ACTION_MASK: spaces.MultiBinary(k),
                keys.TRAVEL_DISTANCE: spaces.Box(0.0, np.inf, shape=(1,), dtype=np.float32),
                keys.EXPLORED: spaces.Box(0.0, 1.0, shape=(1,), dtype=np.float32),
            }
        )

    def _obs(self) -> dict[str, np.ndarray]:
        obs = build_observation(self._episode, self.config.layout)
        for key in (keys.NODE_MASK, keys.EDGE_MASK, keys.ACTION_MASK):
            obs[key] = obs[key].astype(np.int8)
        return obs

    def _info(self) -> dict:
        ep = self._episode
        return {
            "map_name": ep.map.name,
            "map_index": self._map_index,
            "action_mask": ep.valid_slots().astype(np.int8),
            "travel_distance": ep.travel_distance,
            "explored": ep.explored_fraction,
        }

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._episodes = 0
        if options and "map_index" in options:
            index = int(options["map_index"])
        elif self._sequential:
            index = self._episodes
        else:
            high = len(self.map_set) if self.map_set.is_finite else 2**31 - 1
            index = int(self.np_random.integers(high))
        self._episodes += 1
        self._steps = 0
        self._map_index = index
        self._episode = Exploration(self.map_set.get(index), self.config.sim)
        return self._obs(), self._info()

    def step(self, action):
        if self._episode is None:
            raise RuntimeError("GymExplorationEnv.step called before reset")
        self._steps += 1
        action = int(action)
        valid = 0 <= action < self.action_space.n and bool(self._episode.valid_slots()[action])
        if valid:
            outcome = self._episode.step(action)
            reward, terminated = float(outcome.reward), outcome.terminated
        else:
            reward, terminated = -self.invalid_action_penalty, False
        truncated = not terminated and self._steps >= self.config.max_steps
        info = self._info()
        info["invalid_action"] = not valid
        return self._obs(), reward, terminated, truncated, info

    def render(self):
        if self.render_mode != "rgb_array" or self._episode is None:
            return None
        from grate.envs.rendering import render_frame

        return render_frame(self._episode, step_limit=self.config.max_steps)
