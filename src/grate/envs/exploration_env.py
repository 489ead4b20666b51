"""The TorchRL exploration environment."""

from __future__ import annotations

import logging
import os
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from grate import keys
from grate.envs.actions import random_valid_slot
from grate.envs.observation import NodeLimitError, ObservationLayout, build_observation
from grate.maps import GridMap, MapSet, make_map_set
from grate.sim.exploration import Exploration, SimConfig

logger = logging.getLogger(__name__)

MAX_MAP_DRAWS = 100
"""Random map draws a reset makes before it gives up on finding one that fits ``max_nodes``."""

MapOrder = Literal["sequential", "random"]


@dataclass
class ExplorationEnvConfig:
    """Settings of :class:`ExplorationEnv` (mirrored by ``conf/env/*.yaml``).

    Args:
        map_dir: folder of PNG maps, or None for generated dungeon maps.
        map_count: use only the first ``map_count`` maps (None: all / endless).
        map_seed: seed of the first generated map.
        map_width, map_height: generated map size in pixels.
        map_order: ``"sequential"`` plays the maps in order, cycling; ``"random"`` draws each
            episode's map from the env's seeded generator. None: sequential for folders and
            finite sets, random for endless generated maps.
        max_steps: decision steps before truncation.
        sim: sensor, graph, done rule and reward settings.
        layout: observation padding and normalisation.
    """

    map_dir: str | None = None
    map_count: int | None = None
    map_seed: int = 0
    map_width: int = 640
    map_height: int = 480
    map_order: MapOrder | None = None
    max_steps: int = 128
    sim: SimConfig = field(default_factory=SimConfig)
    layout: ObservationLayout = field(default_factory=ObservationLayout)


def resolve_config(config: ExplorationEnvConfig | None, overrides: dict) -> ExplorationEnvConfig:
    """``config`` (default settings if None) with keyword ``overrides`` applied.

    ``max_nodes`` is accepted as a shortcut for ``layout.max_nodes``.

    Raises:
        TypeError: an override names no setting.
    """
    config = ExplorationEnvConfig() if config is None else config
    overrides = dict(overrides)
    if "max_nodes" in overrides:
        overrides["layout"] = replace(config.layout, max_nodes=int(overrides.pop("max_nodes")))
    fields = set(ExplorationEnvConfig.__dataclass_fields__)
    unknown = set(overrides) - fields
    if unknown:
        raise TypeError(
            f"unknown env settings {sorted(unknown)}; valid settings: {sorted(fields | {'max_nodes'})}"
        )
    return replace(config, **overrides) if overrides else config


def graph_node_bound(grid: GridMap, config: ExplorationEnvConfig) -> int:
    """The most nodes the informative graph of ``grid`` can ever have: its free lattice points
    (spacing ``sim.graph.node_spacing``, offset half a spacing) plus the start node. Exact at
    full exploration, since nodes are the lattice points the belief knows to be free and the
    belief never contradicts the map (one too many when the start is itself a lattice point)."""
    s = config.sim.graph.node_spacing
    return int(np.count_nonzero(grid.free[s // 2 :: s, s // 2 :: s])) + 1


def fit_to_maps(config: ExplorationEnvConfig, maps: Iterable[GridMap]) -> ExplorationEnvConfig:
    """``config`` with ``layout.max_nodes`` and ``max_steps`` raised for maps that outgrow them.

    The rule: when the largest :func:`graph_node_bound` of ``maps`` exceeds
    ``layout.max_nodes``, both settings that are still at their defaults become that bound (a
    graph cannot have more nodes, and an exploration that needs more decisions than the graph
    has nodes is going round in circles). Maps that fit the default padding (every benchmark
    test map: at most 305 for 320) keep the defaults, and a setting that is not at its
    default is never changed: a graph that outgrows a smaller ``layout.max_nodes`` then stops
    with :class:`~grate.envs.NodeLimitError`, naming the key to raise. A ``layout.bounded``
    observation keeps its ``max_nodes`` (large graphs are rarefied to fit it).
    """
    bound = max((graph_node_bound(grid, config) for grid in maps), default=0)
    if bound <= config.layout.max_nodes:
        return config
    defaults = ExplorationEnvConfig()
    if config.layout.max_nodes == defaults.layout.max_nodes and not config.layout.bounded:
        config = replace(config, layout=replace(config.layout, max_nodes=bound))
    if config.max_steps == defaults.max_steps:
        config = replace(config, max_steps=max(config.max_steps, bound))
    return config


class ExplorationEnv(EnvBase):
    """Autonomous exploration of an unknown occupancy map on an informative graph.

    **Description.** A robot with a 360° LiDAR explores an unknown 2D map. Each step it moves
    from its current graph node to one of the node's neighbours, scans, and the belief,
    frontiers and graph are updated.

    **Action.** ``action``: index of a neighbour slot of the current node, ``Categorical(K)``;
    only slots with ``action_mask`` set are valid (others raise ``ValueError``).

    **Observation.** Padded graph tensors plus masks, see :mod:`grate.keys` (layout version
    :data:`grate.keys.OBSERVATION_LAYOUT_VERSION`): ``node_features`` ``(N, 6)`` = [dx, dy
    relative to the robot, utility, visited, current-node flag, graph path distance from the
    robot] (:data:`~grate.envs.observation.FEATURE_NAMES`; scales in
    :class:`~grate.envs.ObservationLayout`), ``(N, 10)`` with ``layout.context`` (layout
    3: four belief-context columns follow), ``node_positions`` ``(N, 2)`` px (for the
    classical planners, not the networks), ``node_mask`` ``(N,)``, ``neighbours`` ``(N, K)``
    int16, ``edge_mask`` ``(N, K)``, ``current_node`` ``(1,)``, ``node_count`` ``(1,)``,
    ``robot_position`` ``(2,)`` px, ``action_mask`` ``(K,)``, and for evaluation
    ``travel_distance`` (px), ``explored`` (fraction of free pixels seen) and ``map_index``.

    **Reward.** ``a·r_o + b·r_c + r_f``: ``r_o`` frontier cells observed, ``r_c`` minus the
    distance travelled (px), ``r_f`` a bonus on completion (see :class:`RewardConfig`).

    **Episode end.** Terminated when exploration is complete under ``sim.done_rule``
    (``"frontier"``: every node's utility is zero; ``"coverage"``: at most 250 free pixels
    unseen; ``"explored"``: the explored fraction reaches ``sim.explored_threshold``);
    truncated after ``max_steps`` steps.

    **Maps.** Generated dungeon maps by default, or the maps of ``map_dir`` (PNGs, or map_server
    YAMLs with a ``starts.yaml`` sidecar) in sorted order.
    A reset tensordict holding ``map_index`` selects that map for the episode. Random draws
    pass over maps whose graph can outgrow ``layout.max_nodes`` (counted in
    :attr:`skipped_maps`); see :func:`fit_to_maps` to size the padding for a finite set.

    Args:
        map_dir: folder of maps (shortcut for ``config.map_dir``).
        config: all settings; keyword overrides below take precedence.
        map_set: a ready :class:`~grate.maps.MapSet` (overrides the map settings).
        seed: seed of the env's random generator (map draws).
        device: torch device of the emitted tensors.
        **overrides: fields of :class:`ExplorationEnvConfig` (e.g. ``max_steps=64``), and
            ``max_nodes`` for ``layout.max_nodes``.

    Examples:
        >>> from torchrl.envs.utils import check_env_specs
        >>> env = ExplorationEnv(seed=0)
        >>> check_env_specs(env)
        >>> td = env.rollout(5)
    """

    batch_locked = True

    def __init__(
        self,
        map_dir: str | os.PathLike | None = None,
        *,
        config: ExplorationEnvConfig | None = None,
        map_set: MapSet | None = None,
        seed: int | None = None,
        device: torch.device | str = "cpu",
        **overrides,
    ):
        if map_dir is not None:
            overrides["map_dir"] = os.fspath(map_dir)
        config = resolve_config(config, overrides)
        if config.layout.k != config.sim.graph.k:
            raise ValueError(f"layout.k={config.layout.k} must equal sim.graph.k={config.sim.graph.k}")
        super().__init__(device=device, batch_size=torch.Size([]))
        self.config = config
        self.map_set = map_set if map_set is not None else make_map_set(
            config.map_dir, config.map_count, config.map_seed, config.map_width, config.map_height
        )
        order = config.map_order
        if order is None:
            order = "sequential" if self.map_set.is_finite else "random"
        if order not in ("sequential", "random"):
            raise ValueError(f"map_order must be 'sequential' or 'random', got {order!r}")
        self._map_order = order
        self._episodes = 0
        self.skipped_maps = 0
        """Maps a random draw passed over because their graph can outgrow ``max_nodes``."""
        self._episode: Exploration | None = None
        self._rng = np.random.default_rng(seed)
        self._make_specs()
        if seed is not None:
            self.set_seed(seed)

    # ----------------------------------------------------------------------------- specs
    def _make_specs(self) -> None:
        n, k = self.config.layout.max_nodes, self.config.layout.k
        self.observation_spec = Composite(
            {
                keys.NODE_FEATURES: Unbounded((n, self.config.layout.num_features), dtype=torch.float32),
                keys.NODE_POSITIONS: Unbounded((n, 2), dtype=torch.float32),
                keys.NODE_MASK: Binary(n=n, shape=(n,), dtype=torch.bool),
                keys.NEIGHBOURS: Bounded(0, n - 1, shape=(n, k), dtype=torch.int16),
                keys.EDGE_MASK: Binary(n=k, shape=(n, k), dtype=torch.bool),
                keys.CURRENT_NODE: Bounded(0, n - 1, shape=(1,), dtype=torch.int64),
                keys.NODE_COUNT: Bounded(1, n, shape=(1,), dtype=torch.int64),
                keys.ROBOT_POSITION: Unbounded((2,), dtype=torch.float32),
                keys.ACTION_MASK: Binary(n=k, shape=(k,), dtype=torch.bool),
                keys.TRAVEL_DISTANCE: Unbounded((1,), dtype=torch.float32),
                keys.EXPLORED: Bounded(0.0, 1.0, shape=(1,), dtype=torch.float32),
                keys.MAP_INDEX: Unbounded((1,), dtype=torch.int64),
            },
            shape=(),
        )
        # The map a reset plays is an input of the reset: declared as state, so that a
        # TransformedEnv, which hands its base env only the reset and state entries of the
        # tensordict, passes it on (TorchRL never carries it into an automatic reset).
        self.state_spec = Composite({keys.MAP_INDEX: Unbounded((1,), dtype=torch.int64)}, shape=())
        self.action_spec = Categorical(k, shape=(), dtype=torch.int64)
        self.reward_spec = Unbounded((1,), dtype=torch.float32)
        self.done_spec = Composite(
            {
                key: Categorical(2, shape=(1,), dtype=torch.bool)
                for key in (keys.DONE, keys.TERMINATED, keys.TRUNCATED)
            },
            shape=(),
        )

    # ------------------------------------------------------------------------- dynamics
    @property
    def episode(self) -> Exploration | None:
        """The running :class:`~grate.sim.exploration.Exploration` (None before reset)."""
        return self._episode

    def _next_map_index(self) -> int:
        if self._map_order == "sequential":
            return self._episodes
        high = len(self.map_set) if self.map_set.is_finite else 2**31 - 1
        return int(self._rng.integers(high))

    def _draw_map(self) -> tuple[int, GridMap]:
        """The next map; a random draw skips maps whose graph can outgrow ``max_nodes``.

        A generator or a large folder holds the odd map with more free lattice points than
        the padding (3 of the 1000 training maps at 320): its episode would stop with
        :class:`NodeLimitError` part-way, taking a collector down with it. Drawing another
        map instead keeps long runs alive; the skips are counted in :attr:`skipped_maps`.
        Sequential order and maps chosen by ``map_index`` are never skipped.
        """
        for _ in range(MAX_MAP_DRAWS):
            index = self._next_map_index()
            grid = self.map_set.get(index)
            if self._map_order == "sequential" or self.config.layout.bounded:
                return index, grid
            bound = graph_node_bound(grid, self.config)
            if bound <= self.config.layout.max_nodes:
                return index, grid
            if self.skipped_maps == 0:
                logger.warning(
                    "skipping map %r: its graph can reach %d nodes, over env.layout.max_nodes=%d "
                    "(raise that setting to keep such maps); further skips are counted in skipped_maps",
                    grid.name, bound, self.config.layout.max_nodes,
                )
            self.skipped_maps += 1
        raise NodeLimitError(
            f"{MAX_MAP_DRAWS} maps drawn in a row can all outgrow env.layout.max_nodes="
            f"{self.config.layout.max_nodes} (the last: {grid.name!r}, up to {bound} nodes); raise that setting"
        )

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        if tensordict is not None and keys.MAP_INDEX in tensordict.keys():
            index = int(tensordict.get(keys.MAP_INDEX).reshape(-1)[0])
            grid = self.map_set.get(index)
        else:
            index, grid = self._draw_map()
        self._episodes += 1
        self._map_index = index
        self._episode = Exploration(grid, self.config.sim)
        return self._observation()

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        episode = self._episode
        if episode is None:
            raise RuntimeError("ExplorationEnv.step called before reset")
        outcome = episode.step(int(tensordict.get(keys.ACTION)))
        truncated = not outcome.terminated and episode.steps >= self.config.max_steps
        td = self._observation()
        td.set(keys.REWARD, torch.tensor([outcome.reward], dtype=torch.float32, device=self.device))
        td.set(keys.TERMINATED, torch.tensor([outcome.terminated], device=self.device))
        td.set(keys.TRUNCATED, torch.tensor([truncated], device=self.device))
        td.set(keys.DONE, torch.tensor([outcome.terminated or truncated], device=self.device))
        return td

    def _observation(self) -> TensorDictBase:
        obs = build_observation(self._episode, self.config.layout)
        obs[keys.MAP_INDEX] = np.array([self._map_index], dtype=np.int64)
        return TensorDict(
            {key: torch.from_numpy(value) for key, value in obs.items()}, batch_size=(), device=self.device
        )

    def _set_seed(self, seed: int | None) -> None:
        self._rng = np.random.default_rng(seed)
        self._episodes = 0

    def rand_action(self, tensordict: TensorDictBase | None = None) -> TensorDictBase:
        """A uniformly random valid action (respects ``action_mask`` when ``tensordict`` has it)."""
        if tensordict is None or keys.ACTION_MASK not in tensordict.keys():
            return super().rand_action(tensordict)
        tensordict.set(keys.ACTION, random_valid_slot(tensordict.get(keys.ACTION_MASK)))
        return tensordict

    def render(self) -> np.ndarray:
        """An RGB frame of the current state: the ``(H, W)`` map drawing with the legend and
        overlay panel on its right (:func:`~grate.envs.rendering.render_frame`), uint8
        ``(max(H, ph), W + 2 + pw, 3)``."""
        from grate.envs.rendering import render_frame

        if self._episode is None:
            raise RuntimeError("ExplorationEnv.render called before reset")
        return render_frame(self._episode, step_limit=self.config.max_steps)
