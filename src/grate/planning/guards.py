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

from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from grate import keys
from grate.planners.base import make_planner
from grate.planners.guard import NodeHistoryGuard, same_node

__all__ = ["BackAndForthGuard"]


class BackAndForthGuard(NodeHistoryGuard):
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
        super().__init__(planner, fallback if fallback is not None else make_planner("nearest"), window=3)

    def options(self) -> dict[str, Any]:
        inner = self.planner.options() if hasattr(self.planner, "options") else {}
        return {**inner, "back_and_forth_guard": True}

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict = self.planner(tensordict)
        batch = tensordict.batch_size
        mask = tensordict.get(keys.ACTION_MASK)
        k = mask.shape[-1]
        positions, neighbours, current, actions = self._record(tensordict)
        valid = mask.reshape(-1, k).cpu().numpy()
        scores = None
        for key in (keys.FUSED_PROBS, keys.PROBS):
            if key in tensordict.keys():
                scores = tensordict.get(key).reshape(-1, k).float().cpu().numpy()
                break
        shuttling = []
        for b in range(actions.shape[0]):
            history = self._history[b]
            if len(history) < 3:
                continue
            target = positions[b, neighbours[b, current[b], actions[b]]]
            if same_node(target, history[1]) and same_node(history[2], history[0]):
                shuttling.append(b)
        if not shuttling:
            return tensordict
        fallback_actions = None
        for b in shuttling:
            row = neighbours[b, current[b]]
            slots = np.flatnonzero(valid[b])
            back = [s for s in slots if same_node(positions[b, row[s]], self._history[b][1])]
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

