"""A loop guard for any planner: hand the wheel to a fallback planner while the robot circles.

A greedy policy is a deterministic function of the observation, and the observation barely
changes while the robot shuttles between nodes that reveal nothing new; so once it enters a
cycle it can stay there until the step cap (``ExplorationEnv.max_steps``). The guard
remembers the nodes the robot stood on during the last ``window`` decisions (by position,
so it does not depend on the graph's node numbering, which changes as the graph grows). When
the planner's next node is one the robot stood on at least ``max_visits`` times in that
window, the fallback planner (nearest frontier by default) decides instead, for ``hold``
decisions. Optionally (``far_frontier_px``) the fallback also drives while every frontier is
farther along the graph than the policy was trained to look, which on large maps keeps a
policy trained on small ones from wandering between distant leftovers. Backtracking out of a dead end passes each node once more and is left alone; a
cycle is caught on its second lap.

Where the guard overrides a decision it also rewrites ``probs`` / ``logits`` (when the
planner wrote them) as a one-hot on the executed slot, so downstream modules (Kalman
fusion, logging) see the action that was taken.

The guard keeps episode state per batch element. It forgets it when it sees a new episode
(``travel_distance`` back at 0, when the observation has it) or when :meth:`reset` is
called.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any, Mapping, Optional, Union

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase, TensorDictSequential

from grate import keys
from grate.envs.observation import UTILITY_COLUMN, path_distances
from grate.planners.base import Planner, make_planner
from grate.planners.classical import INVALID_LOGIT

__all__ = [
    "LARGE_MAP_FAR_FRONTIER_PX", "LoopGuard", "LoopGuardConfig", "NodeHistoryGuard", "fallback_decisions", "guarded",
    "same_node",
]

#: Node positions closer than this (px) are the same node.
_SAME_NODE_PX = 0.5

LARGE_MAP_FAR_FRONTIER_PX = 300.0
"""``far_frontier_px`` for a learned planner on maps whose graph outgrows its view (what
``grate-eval`` and ``grate-explore`` set there, and the planning API's default): on a
2000 × 2000 map the shipped policy with its loop guard circled at 67 % explored until the
step cap; with the fallback also driving whenever every frontier is farther than this, it
completed the map with 88 % of the decisions its own. On maps within the view it changes
next to nothing (100 held-out generated maps: 1284.1 px with it, 1284.4 px without)."""


def same_node(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two node positions ``(2,)`` px are the same node."""
    return bool(np.abs(np.asarray(a) - np.asarray(b)).max() < _SAME_NODE_PX)


@dataclass
class LoopGuardConfig:
    """Settings of :class:`LoopGuard` (``planner.loop_guard.*`` of the learned planners).

    Args:
        enabled: wrap the planner in the guard.
        window: decisions of position history the guard remembers.
        max_visits: the planner's next node counts as a loop when the robot stood on it this
            many times within the window.
        hold: decisions the fallback keeps driving once a loop is detected.
        fallback: registry name of the fallback planner.
        far_frontier_px: the fallback also drives while the nearest node with utility lies
            farther than this along the graph (px) — farther than the policy was trained to
            look on 640 × 480 maps, a situation of large maps only; None: never.
    """

    enabled: bool = False
    window: int = 16
    max_visits: int = 2
    hold: int = 4
    fallback: str = "nearest"
    far_frontier_px: Optional[float] = None

    def __post_init__(self) -> None:
        if self.window < 1 or self.max_visits < 1 or self.hold < 1:
            raise ValueError("planner.loop_guard: window, max_visits and hold must be >= 1, got "
                             f"{self.window}, {self.max_visits} and {self.hold}")
        if self.far_frontier_px is not None and not self.far_frontier_px > 0:
            raise ValueError(f"planner.loop_guard.far_frontier_px must be > 0 px (or null), got {self.far_frontier_px!r}")


class NodeHistoryGuard(Planner):
    """Base of the guards: ``planner`` and a ``fallback``, and per batch element the positions
    of the last ``window`` nodes the robot stood on (forgotten on a new episode:
    ``travel_distance`` back at 0, or :meth:`reset`).

    Args:
        planner: the planner to guard (any TensorDict module writing ``action``).
        fallback: the planner that decides where the guard steps in.
        window: positions remembered per batch element.

    Attributes:
        overrides: decisions the guard changed since construction (all batch elements).
    """

    def __init__(self, planner: TensorDictModuleBase, fallback: TensorDictModuleBase, window: int):
        super().__init__()
        self.planner = planner
        self.fallback = fallback
        self.window = int(window)
        self.in_keys = list(dict.fromkeys([*planner.in_keys, *self.fallback.in_keys, keys.NODE_POSITIONS]))
        self.out_keys = list(planner.out_keys)
        self.overrides = 0
        self._history: dict[int, deque] = {}

    @property
    def observation_layout(self) -> int | None:
        return getattr(self.planner, "observation_layout", None)

    def reset(self) -> None:
        """Forget every episode's history."""
        self._history.clear()

    def _new_episode(self, b: int) -> None:
        self._history.pop(b, None)

    def keep_elements(self, elements: list[int]) -> None:
        """Keep the state of batch elements ``elements`` only, renumbered ``0 … len − 1`` in
        that order: for a caller whose batch drops the episodes that have ended."""
        self._history = {new: self._history[old] for new, old in enumerate(elements) if old in self._history}

    def _record(self, tensordict: TensorDictBase) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Append each element's current node to its history.

        Returns ``positions (M, N, 2)``, ``neighbours (M, N, K)`` int64, ``current (M,)`` and
        the planner's ``actions (M,)`` (a copy), ``M`` the elements of the batch.
        """
        k = tensordict.get(keys.ACTION_MASK).shape[-1]
        n_max = tensordict.get(keys.NODE_POSITIONS).shape[-2]
        positions = tensordict.get(keys.NODE_POSITIONS).reshape(-1, n_max, 2).cpu().numpy()
        neighbours = tensordict.get(keys.NEIGHBOURS).reshape(-1, n_max, k).cpu().numpy().astype(np.int64)
        current = tensordict.get(keys.CURRENT_NODE).reshape(-1).cpu().numpy()
        actions = tensordict.get(keys.ACTION).reshape(-1).cpu().numpy().copy()
        travelled = tensordict.get(keys.TRAVEL_DISTANCE, None)
        travelled = None if travelled is None else travelled.reshape(-1).cpu().numpy()
        for b in range(actions.shape[0]):
            if travelled is not None and travelled[b] <= 0.0:
                self._new_episode(b)
            self._history.setdefault(b, deque(maxlen=self.window)).append(positions[b, current[b]].copy())
        return positions, neighbours, current, actions


class LoopGuard(NodeHistoryGuard):
    """``planner`` with a loop fallback (see the module docstring).

    Args:
        planner: the planner to guard (any TensorDict module writing ``action``).
        config: the guard's settings.
        fallback: the fallback planner (default: ``make_planner(config.fallback)``).

    Attributes:
        overrides: decisions the fallback took since construction (all batch elements).
        far_overrides: those of them taken because the nearest frontier was farther than
            ``config.far_frontier_px``.
    """

    def __init__(self, planner: TensorDictModuleBase, config: LoopGuardConfig | None = None,
                 fallback: TensorDictModuleBase | None = None):
        config = config or LoopGuardConfig(enabled=True)
        super().__init__(planner, fallback if fallback is not None else make_planner(config.fallback), config.window)
        self.config = config
        self.far_overrides = 0
        if config.far_frontier_px is not None:
            self.in_keys = list(dict.fromkeys([*self.in_keys, keys.NODE_FEATURES, keys.EDGE_MASK]))
        self._hold: dict[int, int] = {}

    def options(self) -> dict[str, Any]:
        inner = self.planner.options() if hasattr(self.planner, "options") else {}
        c = self.config
        return {**inner, "loop_guard": {"window": c.window, "max_visits": c.max_visits, "hold": c.hold,
                                        "fallback": c.fallback, "far_frontier_px": c.far_frontier_px}}

    def reset(self) -> None:
        super().reset()
        self._hold.clear()

    def _new_episode(self, b: int) -> None:
        super()._new_episode(b)
        self._hold.pop(b, None)

    def keep_elements(self, elements: list[int]) -> None:
        super().keep_elements(elements)
        self._hold = {new: self._hold[old] for new, old in enumerate(elements) if old in self._hold}

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict = self.planner(tensordict)
        batch = tensordict.batch_size
        k = tensordict.get(keys.ACTION_MASK).shape[-1]
        positions, neighbours, current, actions = self._record(tensordict)
        override = np.zeros(actions.shape[0], dtype=bool)
        far = self._far_frontier(tensordict, positions, neighbours, current)
        for b in range(actions.shape[0]):
            if far[b]:
                override[b] = True
                self.far_overrides += 1
                continue
            if self._hold.get(b, 0) > 0:
                self._hold[b] -= 1
                override[b] = True
                continue
            target = positions[b, neighbours[b, current[b], actions[b]]]
            visits = sum(same_node(target, seen) for seen in self._history[b])
            if visits >= self.config.max_visits:
                self._hold[b] = self.config.hold - 1
                override[b] = True
        if override.any():
            self.overrides += int(override.sum())
            fallback_action = self.fallback(tensordict.select(*self.fallback.in_keys).clone()).get(keys.ACTION)
            fallback_action = fallback_action.reshape(-1).cpu().numpy()
            actions = np.where(override, fallback_action, actions)
            action = torch.from_numpy(actions).to(tensordict.get(keys.ACTION).device)
            tensordict.set(keys.ACTION, action.reshape(batch))
            self._rewrite_distribution(tensordict, torch.from_numpy(override), action, k)
        return tensordict

    def _far_frontier(self, tensordict: TensorDictBase, positions: np.ndarray, neighbours: np.ndarray,
                      current: np.ndarray) -> np.ndarray:
        """``(M,)`` bool: the nearest node with utility lies farther than ``far_frontier_px``
        along the observed graph (False where no node has utility: the fallback cannot help)."""
        limit = self.config.far_frontier_px
        far = np.zeros(current.shape[0], dtype=bool)
        if limit is None:
            return far
        n_max, k = neighbours.shape[-2:]
        utility = tensordict.get(keys.NODE_FEATURES)[..., UTILITY_COLUMN].reshape(-1, n_max).cpu().numpy()
        degree = tensordict.get(keys.EDGE_MASK).reshape(-1, n_max, k).sum(-1).cpu().numpy()
        for b in range(current.shape[0]):
            targets = utility[b] > 0
            if targets.any():
                distance = path_distances(positions[b], neighbours[b], degree[b], int(current[b]), limit=limit)
                far[b] = not np.isfinite(distance[targets]).any()
        return far

    @staticmethod
    def _rewrite_distribution(tensordict: TensorDictBase, override: torch.Tensor, action: torch.Tensor, k: int) -> None:
        one_hot = torch.nn.functional.one_hot(action, k)
        rows = override.to(one_hot.device)[:, None]
        if keys.PROBS in tensordict.keys():
            probs = tensordict.get(keys.PROBS)
            flat = probs.reshape(-1, k)
            flat = torch.where(rows, one_hot.to(probs.dtype), flat)
            tensordict.set(keys.PROBS, flat.reshape(probs.shape))
        if keys.LOGITS in tensordict.keys():
            logits = tensordict.get(keys.LOGITS)
            flat = logits.reshape(-1, k)
            hot = torch.where(one_hot.bool(), 0.0, INVALID_LOGIT).to(logits.dtype)
            tensordict.set(keys.LOGITS, torch.where(rows, hot, flat).reshape(logits.shape))


def guarded(planner: TensorDictModuleBase,
            loop_guard: Union[LoopGuardConfig, Mapping[str, Any], None] = None) -> TensorDictModuleBase:
    """``planner`` inside a :class:`LoopGuard` of the ``loop_guard`` settings (a config or a
    plain or OmegaConf mapping of its fields; None: the defaults, switched on), or ``planner``
    itself where they are disabled."""
    if loop_guard is None:
        loop_guard = LoopGuardConfig(enabled=True)
    elif not isinstance(loop_guard, LoopGuardConfig):
        loop_guard = LoopGuardConfig(**dict(loop_guard))
    return LoopGuard(planner, loop_guard) if loop_guard.enabled else planner


def fallback_decisions(planner: Any) -> int:
    """Decisions the guards around ``planner`` have handed to their fallbacks so far: the
    ``overrides`` of every :class:`NodeHistoryGuard` on the way to the deciding planner
    (through guards and :class:`~tensordict.nn.TensorDictSequential` chains such as Kalman
    fusion), 0 without one. Guards inside the deciding planner (a rollout's completer, say)
    decide in imagined episodes and do not count."""
    if isinstance(planner, NodeHistoryGuard):
        return planner.overrides + fallback_decisions(planner.planner)
    if isinstance(planner, TensorDictSequential):
        return sum(fallback_decisions(module) for module in planner.module)
    return 0
