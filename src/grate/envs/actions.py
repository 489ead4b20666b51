"""Uniformly random valid actions: one neighbour slot among those the action mask allows."""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["random_valid_slot"]


def random_valid_slot(action_mask: Tensor, generator: torch.Generator | None = None) -> Tensor:
    """A uniformly drawn valid slot per row of ``action_mask``.

    The env's :meth:`~grate.envs.ExplorationEnv.rand_action`, the random planner and the
    collectors' warm-up steps all draw here. A row without any valid slot (a spec's all-zero
    placeholder) draws among all ``K`` slots. (TorchRL's masked ``Categorical.rand`` draws the
    same way but cannot take a seeded generator, which keeps the random planner reproducible
    without touching the global RNG.)

    Args:
        action_mask: ``(..., K)`` bool, True for selectable slots.
        generator: the random source (None: torch's global one); on ``action_mask``'s device.

    Returns:
        ``(...)`` int64 slot indices.
    """
    k = action_mask.shape[-1]
    weights = action_mask.reshape(-1, k).to(torch.float32)
    weights = weights + (weights.sum(-1, keepdim=True) == 0).to(torch.float32)
    probs = weights / weights.sum(-1, keepdim=True)
    return torch.multinomial(probs, 1, generator=generator).reshape(action_mask.shape[:-1])
