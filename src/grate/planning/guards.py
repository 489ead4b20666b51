"""A back-and-forth guard for any planner: no second reversal in a row.

A robot that goes A → B → A has reversed once, which is how it leaves a dead end; if it then
heads for B again it is shuttling, and a deterministic planner that does so once will do so
for ever. The guard remembers the last three nodes the robot stood on (by position, as
:class:`~grate.planners.guard.LoopGuard` does) and, when the planner's next node is the one
before the current node *and* the current node is the one before that, replaces the decision
by the best other valid slot: the highest of ``fused_probs`` (Kalman fusion) or ``probs``
where the planner wrote a distribution, else the fallback planner's choice (nearest frontier
by default) when that is a different node; if neither offers another node, the decision
stands.

It catches a shuttle one decision earlier than the loop guard (which waits for a node to
recur ``max_visits`` times in its window) and hands back to the planner at once. The two
compose: ``LoopGuard(BackAndForthGuard(planner))``.

The guard keeps episode state per batch element and forgets it on a new episode
(``travel_distance`` back at 0, when the observation has it) or on :meth:`reset`.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from grate import keys
from grate.planners.base import Planner, make_planner

__all__ = ["BackAndForthGuard"]

_SAME_NODE_PX = 0.5


class BackAndForthGuard(Planner):
    """``planner`` that never reverses twice in a row (see the module docstring).

    Args:
        planner: the planner to guard (any TensorDict module writing ``action``).
        fallback: planner asked for another slot when ``planner`` writes no distribution
            (default: ``make_planner("nearest")``).

    Attributes:
        overrides: decisions the guard changed since construction (all batch elements).

    Shapes:
        reads the planner's keys and ``node_positions`` (*B, N, 2), ``neighbours`` (*B, N, K),
        ``current_node`` (*B, 1), ``action_mask`` (*B, K); writes ``action`` (*B,).
    """

    def __init__(self, planner: TensorDictModuleBase, fallback: TensorDictModuleBase | None = None):
        super().__init__()
        self.planner = planner
        self.fallback = fallback if fallback is not None else make_planner("nearest")
        self.in_keys = list(dict.fromkeys([*planner.in_keys, *self.fallback.in_keys, keys.NODE_POSITIONS]))
        self.out_keys = list(planner.out_keys)
        self.overrides = 0
        self._history: dict[int, deque] = {}

    def options(self) -> dict[str, Any]:
        inner = self.planner.options() if hasattr(self.planner, "options") else {}
        return {**inner, "back_and_forth_guard": True}

    def reset(self) -> None:
        """Forget every episode's history."""
        self._history.clear()

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict = self.planner(tensordict)
        batch = tensordict.batch_size
        mask = tensordict.get(keys.ACTION_MASK)
        k = mask.shape[-1]
        n_max = tensordict.get(keys.NODE_POSITIONS).shape[-2]
        positions = tensordict.get(keys.NODE_POSITIONS).reshape(-1, n_max, 2).cpu().numpy()
        neighbours = tensordict.get(keys.NEIGHBOURS).reshape(-1, n_max, k).cpu().numpy().astype(np.int64)
        current = tensordict.get(keys.CURRENT_NODE).reshape(-1).cpu().numpy()
        actions = tensordict.get(keys.ACTION).reshape(-1).cpu().numpy().copy()
        valid = mask.reshape(-1, k).cpu().numpy()
        scores = None
        for key in (keys.FUSED_PROBS, keys.PROBS):
            if key in tensordict.keys():
                scores = tensordict.get(key).reshape(-1, k).float().cpu().numpy()
                break
        travelled = tensordict.get(keys.TRAVEL_DISTANCE, None)
        travelled = None if travelled is None else travelled.reshape(-1).cpu().numpy()
        shuttling = []
        for b in range(actions.shape[0]):
            if travelled is not None and travelled[b] <= 0.0:
                self._history.pop(b, None)
            history = self._history.setdefault(b, deque(maxlen=3))
            history.append(positions[b, current[b]].copy())
            if len(history) < 3:
                continue
            target = positions[b, neighbours[b, current[b], actions[b]]]
            if _same(target, history[1]) and _same(history[2], history[0]):
                shuttling.append(b)
        if not shuttling:
            return tensordict
        fallback_actions = None
        for b in shuttling:
            row = neighbours[b, current[b]]
            slots = np.flatnonzero(valid[b])
            back = [s for s in slots if _same(positions[b, row[s]], self._history[b][1])]
            others = np.array([s for s in slots if s not in back], dtype=np.int64)
            choice = None
            if scores is not None and others.size:
                choice = int(others[np.argmax(scores[b, others])])
            elif others.size:
                if fallback_actions is None:
                    picked = self.fallback(tensordict.select(*self.fallback.in_keys).clone()).get(keys.ACTION)
                    fallback_actions = picked.reshape(-1).cpu().numpy()
                if int(fallback_actions[b]) in set(others.tolist()):
                    choice = int(fallback_actions[b])
            if choice is not None and choice != actions[b]:
                actions[b] = choice
                self.overrides += 1
        tensordict.set(keys.ACTION, torch.from_numpy(actions).to(tensordict.get(keys.ACTION).device).reshape(batch))
        return tensordict


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.abs(np.asarray(a) - np.asarray(b)).max() < _SAME_NODE_PX)
