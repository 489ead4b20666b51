"""The random planner: a uniform choice among the valid neighbour slots.

The floor every learned planner must beat: it moves to a uniformly drawn neighbour of the
current node at each decision, using nothing of the graph but the action mask.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDictBase

from grate import keys
from grate.envs.actions import random_valid_slot
from grate.planners.base import Planner, register_planner
from grate.planners.classical import INVALID_LOGIT

__all__ = ["RandomPlanner", "RandomPlannerConfig"]


@dataclass
class RandomPlannerConfig:
    """Options of :class:`RandomPlanner` (mirrored by ``conf/planner/random.yaml``).

    Args:
        name: registry name.
        seed: seed of the planner's own generator.
    """

    name: str = "random"
    seed: int = 0


@register_planner("random", config=RandomPlannerConfig)
class RandomPlanner(Planner):
    """Uniformly random valid neighbour slot at every decision.

    The draws come from the planner's own ``torch.Generator`` (seeded by ``seed``), so an
    evaluation in one process is reproducible and does not disturb the global RNG. It also
    writes ``probs`` / ``logits`` (uniform over the valid slots), so the Kalman fusion can
    follow it.

    Args:
        seed: seed of the generator.

    Shapes:
        reads ``action_mask`` (*B, K); writes ``action`` (*B,) int64, ``probs`` and
        ``logits`` (*B, K).

    Examples:
        >>> from grate.envs import ExplorationEnv
        >>> env = ExplorationEnv(seed=0, max_steps=4)
        >>> rollout = env.rollout(4, policy=RandomPlanner(seed=1))
        >>> bool(rollout["action_mask"].gather(-1, rollout["action"][..., None]).all())
        True
    """

    def __init__(self, seed: int = 0) -> None:
        super().__init__()
        self.in_keys = [keys.ACTION_MASK]
        self.out_keys = [keys.ACTION, keys.PROBS, keys.LOGITS]
        self.seed = int(seed)
        self._generator = torch.Generator().manual_seed(self.seed)

    def options(self) -> dict[str, int]:
        return {"seed": self.seed}

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        mask = tensordict.get(keys.ACTION_MASK)
        batch, k = mask.shape[:-1], mask.shape[-1]
        flat = mask.reshape(-1, k).cpu()
        if not bool(flat.any(-1).all()):
            raise ValueError("the random planner got an observation without any valid neighbour slot")
        probs = flat.float() / flat.sum(-1, keepdim=True)
        action = random_valid_slot(flat, self._generator)
        logits = torch.where(flat, torch.zeros_like(probs), torch.full_like(probs, INVALID_LOGIT))
        device = mask.device
        tensordict.set(keys.PROBS, probs.reshape(batch + (k,)).to(device))
        tensordict.set(keys.LOGITS, logits.reshape(batch + (k,)).to(device))
        tensordict.set(keys.ACTION, action.reshape(batch).to(device))
        return tensordict
