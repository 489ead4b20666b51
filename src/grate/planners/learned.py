"""Learned planners: the GRATE and ARiADNE-style actors, greedy, as registered planners.

``planner=grate`` / ``planner=ariadne`` load trained weights with ``checkpoint=PATH`` (a
``policy.pt`` export or a training checkpoint of ``grate-train``); without a checkpoint they
use the policy shipped in :mod:`grate.policies` (``grate``), or an untrained actor of the
model preset where none is shipped; ``checkpoint=untrained`` always builds an untrained
one. The planner acts greedily (argmax of the masked policy) and also writes ``probs``
(``softmax(logits / temperature)``), so Kalman fusion can be composed onto it: the trained
actors are sharp, and a temperature above 1 leaves the fusion room to act. By default it is
wrapped in a :class:`~grate.planners.guard.LoopGuard` (a nearest-frontier fallback while it
circles, as in the ARiADNE authors' deployment planner); ``loop_guard.enabled=false`` runs
the policy alone.

``utility_prior=β > 0`` fuses the policy with the utility planner: the action maximises
``log π(s) + β · log score_u(s)``, ``score_u`` the utility planner's slot scores in
``[0, 1]`` (1 on its best slots; :mod:`grate.planners.classical`). Small β lets the utility
planner overrule confident mistakes; large β is the utility planner with the policy
choosing among its equally good slots. The fused planner is no longer the policy alone:
report it as the hybrid it is.

``first_hop="nearest"`` is the learned planners' counterpart of the frontier planners' option
of that name (:mod:`grate.planners.classical`): the lattice graph has straight runs where a
long edge spans several short ones, and when the chosen neighbour lies straight beyond a
nearer valid one (within :data:`COLLINEAR_PX` of the line), the robot steps to the nearest
such neighbour and the policy decides again from there, with the scan taken on the way.
Only the action changes; ``probs`` and ``logits`` stay the policy's.

``average_reflections=True`` runs the policy on the 8 reflections and rotations of the
robot-centred coordinates (:data:`~grate.envs.observation.SQUARE_SYMMETRIES`), under which
the task is the same, and acts on the mean of the 8 log-probabilities: a test-time ensemble
of views the network was trained on (``algorithm.bc.augment``), at 8 × the network's cost.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any, Optional, Union

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from grate import keys
from grate.envs.observation import SQUARE_SYMMETRIES, ObservationLayout, reflect_offsets
from grate.planners.base import Planner, register_planner
from grate.planners.classical import UtilityPlanner
from grate.planners.guard import LoopGuardConfig, guarded
from grate.policies import shipped_policy

logger = logging.getLogger(__name__)

#: ``checkpoint`` value that asks for fresh, untrained weights.
UNTRAINED = "untrained"

#: ``first_hop`` choices: the policy's own slot, or the nearest neighbour straight on its way.
LEARNED_FIRST_HOPS = ("policy", "nearest")

COLLINEAR_PX = 0.5
"""A neighbour lies on the way to the chosen one when it is this close (px) to the segment."""


@dataclass
class LearnedPlannerConfig:
    """Options of the learned planners (mirrored by ``conf/planner/grate.yaml`` / ``ariadne.yaml``).

    Args:
        name: ``grate`` or ``ariadne``: the model preset used when no checkpoint is given.
        checkpoint: weights to load (``policy.pt`` or a training checkpoint); None: the
            shipped policy (untrained where none is shipped); ``"untrained"``: fresh weights.
        model: model preset expected in the checkpoint (None: whatever the file holds).
        temperature: > 0; the written ``probs`` are ``softmax(logits / temperature)`` (the
            greedy action does not depend on it; Kalman fusion reads the probabilities).
        utility_prior: β ≥ 0, weight of the utility planner's log-scores added to the
            policy's log-probabilities (0: the policy alone; see the module docstring).
        first_hop: ``"policy"`` (the chosen slot) or ``"nearest"`` (the nearest valid
            neighbour straight on the way to it; see the module docstring).
        average_reflections: act on the mean log-probabilities over the 8 symmetries of the
            square (see the module docstring).
        loop_guard: the loop fallback (:class:`~grate.planners.guard.LoopGuardConfig`); on by
            default, ``loop_guard.enabled=false`` runs the policy alone.
    """

    name: str = "grate"
    checkpoint: Optional[str] = None
    model: Optional[str] = None
    temperature: float = 1.0
    utility_prior: float = 0.0
    first_hop: str = "policy"
    average_reflections: bool = False
    loop_guard: LoopGuardConfig = field(default_factory=lambda: LoopGuardConfig(enabled=True))


class LearnedPlanner(Planner):
    """A greedy learned actor that also writes ``probs`` (softmax of its masked logits).

    With ``utility_prior > 0`` the written ``logits`` are the fused ones,
    ``log_softmax(policy logits) + β · log score_u`` (``-inf`` on invalid slots), and the
    action is their argmax.

    Args:
        policy: a greedy policy writing ``action`` and ``logits`` (see
            :func:`grate.modules.policy_io.load_policy`).
        temperature: > 0; ``probs = softmax(logits / temperature)``.
        utility_prior: β ≥ 0, the weight of the utility planner's log-scores.
        first_hop: ``"policy"`` or ``"nearest"`` (see the module docstring).
        average_reflections: act on the mean of the policy's log-probabilities over the 8
            symmetries of the square (then written as ``logits``).
    """

    def __init__(self, policy: TensorDictModuleBase, temperature: float = 1.0, utility_prior: float = 0.0,
                 first_hop: str = "policy", average_reflections: bool = False):
        super().__init__()
        self.average_reflections = bool(average_reflections)
        if first_hop not in LEARNED_FIRST_HOPS:
            raise ValueError(f"planner.first_hop must be one of {', '.join(map(repr, LEARNED_FIRST_HOPS))}, "
                             f"got {first_hop!r}")
        self.first_hop = first_hop
        if not (math.isfinite(float(temperature)) and float(temperature) > 0):
            raise ValueError(f"planner.temperature must be a finite number > 0, got {temperature!r}")
        if not (math.isfinite(float(utility_prior)) and float(utility_prior) >= 0):
            raise ValueError(f"planner.utility_prior must be a finite number >= 0, got {utility_prior!r}")
        self.policy = policy
        self.temperature = float(temperature)
        self.utility_prior = float(utility_prior)
        # Soft, so that it writes its slot scores (as logits = score / 1); the greedy
        # first hop of the prior's best slots is left to the policy.
        self.prior = UtilityPlanner(temperature=1.0) if self.utility_prior > 0 else None
        extra = [keys.NODE_POSITIONS, keys.NEIGHBOURS, keys.CURRENT_NODE] if first_hop == "nearest" else []
        self.in_keys = list(dict.fromkeys([*policy.in_keys, *(self.prior.in_keys if self.prior else []), *extra]))
        self.out_keys = [keys.ACTION, keys.LOGITS, keys.PROBS]
        self._width = ObservationLayout(context=self.observation_layout == keys.CONTEXT_LAYOUT_VERSION).num_features

    @property
    def observation_layout(self) -> int:
        return getattr(self.policy, "observation_layout", keys.OBSERVATION_LAYOUT_VERSION)

    def options(self) -> dict:
        options = self.policy.options() if hasattr(self.policy, "options") else {}
        if self.temperature != 1.0:
            options = {**options, "temperature": self.temperature}
        if self.first_hop != "policy":
            options = {**options, "first_hop": self.first_hop}
        if self.average_reflections:
            options = {**options, "average_reflections": True}
        return options if self.prior is None else {**options, "utility_prior": self.utility_prior}

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        width = tensordict.get(keys.NODE_FEATURES).shape[-1]
        if width != self._width:
            raise ValueError(f"the observation has {width} feature columns per node, but the policy reads observation "
                             f"layout {self.observation_layout} ({self._width} columns): build the env with "
                             f"env.layout.context={str(self.observation_layout == keys.CONTEXT_LAYOUT_VERSION).lower()}")
        mask = tensordict.get(keys.ACTION_MASK)
        scores = None
        if self.prior is not None:
            scores = self.prior(tensordict.select(*self.prior.in_keys).clone()).get(keys.LOGITS)
        if self.average_reflections:
            tensordict.set(keys.LOGITS, self._mean_log_probs_over_reflections(tensordict, mask))
            tensordict.set(keys.ACTION, tensordict.get(keys.LOGITS).argmax(dim=-1))
        else:
            tensordict = self.policy(tensordict)
        logits = tensordict.get(keys.LOGITS).masked_fill(~mask, float("-inf"))
        if scores is not None:
            # A slot through which no target is reached scores 0: log 0 = -inf unless the
            # policy is alone there (every valid slot scores 0 only when nothing is left).
            log_scores = torch.log(torch.where(mask, scores, torch.zeros_like(scores)).clamp_min(1e-30))
            logits = (torch.log_softmax(logits, dim=-1) + self.utility_prior * log_scores).masked_fill(~mask, float("-inf"))
            tensordict.set(keys.LOGITS, logits)
            tensordict.set(keys.ACTION, logits.argmax(dim=-1).to(tensordict.get(keys.ACTION).dtype))
        tensordict.set(keys.PROBS, torch.softmax(logits / self.temperature, dim=-1))
        if self.first_hop == "nearest":
            action = tensordict.get(keys.ACTION)
            tensordict.set(keys.ACTION, nearest_on_the_way(tensordict, action, mask).to(action.dtype))
        return tensordict

    def _mean_log_probs_over_reflections(self, tensordict: TensorDictBase, mask: torch.Tensor) -> torch.Tensor:
        """``(*B, K)``: the policy's masked log-probabilities averaged over the 8 reflected views."""
        batch = tensordict.batch_size
        views = tensordict.select(*self.policy.in_keys).unsqueeze(0).expand(len(SQUARE_SYMMETRIES), *batch).clone()
        symmetry = SQUARE_SYMMETRIES.reshape(-1, *(1,) * len(batch), 3).expand(-1, *batch, 3)
        views.set(keys.NODE_FEATURES, reflect_offsets(views.get(keys.NODE_FEATURES), symmetry))
        logits = self.policy(views.reshape(-1)).get(keys.LOGITS).reshape(-1, *mask.shape)  # (8, *B, K)
        return torch.log_softmax(logits.masked_fill(~mask, float("-inf")), dim=-1).mean(0)


def nearest_on_the_way(tensordict: TensorDictBase, action: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """The nearest valid slot whose node lies on the straight segment from the robot's node
    to the node of ``action`` (within :data:`COLLINEAR_PX`), or ``action`` where there is none.

    **Shapes:** ``action (*B,)``, ``mask (*B, K)``; reads ``NODE_POSITIONS (*B, N, 2)``,
    ``NEIGHBOURS (*B, N, K)`` and ``CURRENT_NODE (*B,)``; returns ``(*B,)`` int64.
    """
    positions = tensordict.get(keys.NODE_POSITIONS)
    batch = action.shape
    positions = positions.reshape(-1, *positions.shape[-2:]).to(torch.float64)  # (B, N, 2)
    neighbours = tensordict.get(keys.NEIGHBOURS)
    neighbours = neighbours.reshape(-1, *neighbours.shape[-2:]).long()  # (B, N, K)
    current = tensordict.get(keys.CURRENT_NODE).reshape(-1).long()  # (B,)
    chosen, valid = action.reshape(-1).long(), mask.reshape(-1, mask.shape[-1])
    rows = torch.arange(current.numel())
    slots = neighbours[rows, current]  # (B, K) node of each slot
    offsets = positions[rows[:, None], slots] - positions[rows, current][:, None, :]  # (B, K, 2)
    target = offsets[rows, chosen]  # (B, 2)
    length = target.norm(dim=-1, keepdim=True)  # (B, 1)
    direction = target / length.clamp_min(1e-9)
    along = (offsets * direction[:, None, :]).sum(-1)  # (B, K)
    across = (offsets - along[..., None] * direction[:, None, :]).norm(dim=-1)
    on_the_way = valid & (across < COLLINEAR_PX) & (along > COLLINEAR_PX) & (along < length - COLLINEAR_PX)
    nearest = torch.where(on_the_way, along, torch.full_like(along, float("inf"))).argmin(-1)
    return torch.where(on_the_way.any(-1), nearest, chosen).reshape(batch)


def _make_learned(preset: str, checkpoint: Optional[str], model: Optional[str],
                  loop_guard: Union[LoopGuardConfig, dict[str, Any], None], **options: Any) -> Planner:
    """The learned planner of ``preset``; ``options`` are :class:`LearnedPlanner`'s."""
    return guarded(_load_learned(preset, checkpoint, model, **options), loop_guard)


def _load_learned(preset: str, checkpoint: Optional[str], model: Optional[str], **options: Any) -> LearnedPlanner:
    # The networks are imported on first use, so that the classical planners stay light.
    from grate.modules.actor_critic import make_actor, model_config
    from grate.modules.policy_io import GreedyPolicy, load_policy

    if checkpoint is None:
        shipped = shipped_policy(preset)
        if shipped is not None:
            return LearnedPlanner(load_policy(shipped, model=model), **options)
        logger.warning("no trained %s policy is shipped; using an untrained actor (give checkpoint=PATH)", preset)
    elif checkpoint != UNTRAINED:
        return LearnedPlanner(load_policy(checkpoint, model=model), **options)
    cfg = model_config(model or preset)
    return LearnedPlanner(GreedyPolicy(make_actor(cfg), cfg), **options)


def _learned_planner_factory(preset: str, summary: str):
    """The registry factory of the learned planner ``preset`` (its options are
    :class:`LearnedPlannerConfig`'s)."""

    def factory(checkpoint: Optional[str] = None, model: Optional[str] = None, temperature: float = 1.0,
                utility_prior: float = 0.0, first_hop: str = "policy", average_reflections: bool = False,
                loop_guard: Union[LoopGuardConfig, dict[str, Any], None] = None) -> Planner:
        return _make_learned(preset, checkpoint, model, loop_guard, temperature=temperature,
                             utility_prior=utility_prior, first_hop=first_hop,
                             average_reflections=average_reflections)

    factory.__name__ = factory.__qualname__ = f"{preset}_planner"
    factory.__doc__ = summary
    return register_planner(preset, config=LearnedPlannerConfig)(factory)


grate_planner = _learned_planner_factory(
    "grate", "The GRATE actor (graph-transformer encoder + pointer decoder), greedy.")
ariadne_planner = _learned_planner_factory(
    "ariadne", "The ARiADNE-style actor (neighbour-masked attention encoder + pointer decoder), greedy.")
