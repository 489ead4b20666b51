"""Teacher labels from the simulator: a TorchRL transform that writes a planner's decision
into every observation.

Imitation needs the teacher's choice in every visited state. Planners that read only the
observation label states inside the collection policy; planners that read the episode
itself (the privileged oracle, the TARE-style and next-best-view planners, see
:mod:`grate.planners.episode`) cannot, because the policy never sees the simulator. This
transform runs where the simulator is, in each env (collector worker), and adds the labels
to the observation; :class:`~grate.training.collection.CollectionPolicy` then uses them as
they are.
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Categorical, Composite
from torchrl.envs.transforms import Transform

from grate import keys
from grate.planners.episode import EpisodePlanner

__all__ = ["TeacherLabels"]


class TeacherLabels(Transform):
    """Env transform: the teacher's greedy slot, its slot distribution and its slot scores in
    every state.

    Args:
        teacher: an :class:`~grate.planners.episode.EpisodePlanner`; it decides on the episode
            of the parent's base env (an :class:`~grate.envs.ExplorationEnv`).
        temperature: > 0: the labels are ``softmax(score / temperature)`` over the valid slots
            (equally good first hops share the mass); 0: one-hot on the greedy slot.

    Shapes:
        writes ``expert_action`` ``()`` int64, ``expert_probs`` ``(K,)`` float32 and
        ``expert_scores`` ``(K,)`` float32 (the :class:`~grate.planners.episode.SlotDecision`
        scores in [0, 1]; both zero on invalid slots) at reset and after every step; the base
        env is unbatched.
    """

    def __init__(self, teacher: EpisodePlanner, temperature: float = 0.0):
        if not isinstance(teacher, EpisodePlanner):
            raise TypeError(f"TeacherLabels needs a planner that reads the episode (an EpisodePlanner), got {teacher!r}")
        super().__init__(
            in_keys=[keys.ACTION_MASK], out_keys=[keys.EXPERT_ACTION, keys.EXPERT_PROBS, keys.EXPERT_SCORES]
        )
        self.teacher = teacher
        self.temperature = float(temperature)

    def _label(self, td: TensorDictBase) -> TensorDictBase:
        episode = self.parent.base_env.episode
        valid = td.get(keys.ACTION_MASK).reshape(-1).cpu().numpy()
        decision = self.teacher.decide(episode)
        td.set(keys.EXPERT_ACTION, torch.tensor(decision.slot, dtype=torch.int64, device=td.device))
        td.set(keys.EXPERT_PROBS, torch.from_numpy(decision.probs(self.temperature, valid)).to(td.device))
        td.set(keys.EXPERT_SCORES, torch.from_numpy(decision.scores.astype(np.float32)).to(td.device))
        return td

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._label(tensordict_reset)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._label(next_tensordict)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        k = observation_spec[keys.ACTION_MASK].shape[-1]
        shape, device = observation_spec.shape, observation_spec.device
        observation_spec[keys.EXPERT_ACTION] = Categorical(k, shape=shape, dtype=torch.int64, device=device)
        observation_spec[keys.EXPERT_PROBS] = Bounded(0.0, 1.0, shape=(*shape, k), dtype=torch.float32, device=device)
        observation_spec[keys.EXPERT_SCORES] = Bounded(0.0, 1.0, shape=(*shape, k), dtype=torch.float32, device=device)
        return observation_spec

    def __repr__(self) -> str:
        return f"{type(self).__name__}(teacher={self.teacher!r}, temperature={self.temperature})"
