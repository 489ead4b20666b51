"""The discrete-SAC objective: loss, target-critic updater, optimisers, and the warm-start
anchor.

Plain-argument factories (no Hydra), so another TorchRL project can use them::

    loss = make_loss(actor, critic, num_actions=25)      # twin Q, auto temperature, gamma = 1
    target_updater = make_target_updater(loss, interval=64)
    optimisers = make_optimisers(loss)                   # {"actor", "critic", "alpha"}

:func:`loss_from_config` builds the loss from a :class:`~grate.training.config.SACConfig`.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.objectives import DiscreteSACLoss, HardUpdate, ValueEstimators

from grate import keys
from grate.training.config import SACConfig

__all__ = [
    "SharedPassSACLoss",
    "WarmStartAnchor",
    "critic_values",
    "default_target_entropy",
    "min_q_spread",
    "loss_from_config",
    "make_loss",
    "make_optimisers",
    "make_target_updater",
]


def default_target_entropy(num_actions: int, weight: float = 0.05) -> float:
    """The paper's target entropy ``weight · log K``."""
    return float(weight) * math.log(int(num_actions))


class SharedPassSACLoss(DiscreteSACLoss):
    """:class:`~torchrl.objectives.DiscreteSACLoss` that evaluates the critics on the batch's
    observations once per call instead of twice.

    TorchRL's loss runs the critic copies on ``s`` for the value loss (with their parameters)
    and again for the actor loss (with the same parameters detached): the second pass gives the
    same numbers, without a graph. Here the actor loss reads the first pass's action values,
    detached, so losses and gradients are unchanged and one forward of the critic ensemble is
    saved (two of an update's eight network evaluations, counting each critic copy and the
    target copies, and the actor on ``s`` and on the next observation). Where the
    two calls do not meet in one ``forward`` (the value and actor losses called on their own,
    or on different tensordicts), each does its own pass as in TorchRL.
    """

    _online_values: dict | None = None

    def _make_vmap(self) -> None:
        super()._make_vmap()
        evaluate = self._vmap_qnetworkN0

        def shared(tensordict: TensorDictBase, params: TensorDictBase) -> TensorDictBase:
            memo = self._online_values
            if memo is None:
                return evaluate(tensordict, params)
            key = tuple(id(tensordict.get(k, None)) for k in self.qvalue_network.in_keys)
            if params is self.qvalue_network_params:
                out = evaluate(tensordict, params)
                memo[key] = out.get(self.tensor_keys.action_value)
                return out
            if key in memo and params is self._cached_detached_qvalue_params:
                values = memo[key].detach()
                return TensorDict({self.tensor_keys.action_value: values}, batch_size=values.shape[:-1])
            return evaluate(tensordict, params)

        self._vmap_qnetworkN0 = shared

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        self._online_values = {}
        try:
            return super().forward(tensordict)
        finally:
            self._online_values = None


def make_loss(
    actor: TensorDictModuleBase,
    critic: TensorDictModuleBase,
    *,
    num_actions: int = 25,
    gamma: float = 1.0,
    num_qvalue_nets: int = 2,
    target_entropy: float | None = None,
    target_entropy_weight: float = 0.05,
    alpha_init: float = 1.0,
    fixed_alpha: bool = False,
    loss_function: str = "l2",
    deactivate_vmap: bool = True,
) -> SharedPassSACLoss:
    """:class:`SharedPassSACLoss` (TorchRL's discrete SAC loss) with the paper's settings.

    Twin critics (``num_qvalue_nets``), index actions (``action_space="categorical"``), a
    delayed target critic (``delay_qvalue=True``; copy it with :func:`make_target_updater`)
    and a TD(0) target with discount ``gamma``.

    Args:
        actor: the probabilistic actor (masked categorical over the ``K`` slots).
        critic: a module writing ``action_value`` ``(..., K)``.
        num_actions: ``K``.
        gamma: discount.
        num_qvalue_nets: critic copies.
        target_entropy: explicit target entropy; None: ``target_entropy_weight · log K``.
        target_entropy_weight: weight of ``log K`` in the default target entropy.
        alpha_init: initial temperature.
        fixed_alpha: do not learn the temperature.
        loss_function: critic loss, ``"l2"``, ``"smooth_l1"`` or ``"l1"``.
        deactivate_vmap: evaluate the critic copies in a loop instead of under ``vmap``
            (same values; faster on CPU, where attention has no vmap batching rule). The
            trainer keeps the default; ``benchmarks/policy_speed.py --vmap`` times ``False``.

    Returns:
        The loss module; ``loss.actor_network_params``, ``loss.qvalue_network_params`` and
        ``loss.log_alpha`` are the three parameter sets of :func:`make_optimisers`.
    """
    if target_entropy is None:
        target_entropy = default_target_entropy(num_actions, target_entropy_weight)
    loss = SharedPassSACLoss(
        actor,
        critic,
        action_space="categorical",
        num_actions=int(num_actions),
        num_qvalue_nets=int(num_qvalue_nets),
        loss_function=loss_function,
        alpha_init=float(alpha_init),
        fixed_alpha=bool(fixed_alpha),
        target_entropy=float(target_entropy),
        delay_qvalue=True,
        deactivate_vmap=bool(deactivate_vmap),
    )
    loss.make_value_estimator(ValueEstimators.TD0, gamma=float(gamma))
    return loss


def make_target_updater(loss: DiscreteSACLoss, interval: int = 64) -> HardUpdate:
    """Hard copy of the critics into the target critics every ``interval`` :meth:`step` calls.

    Build it before the first loss call (TorchRL's requirement); call ``step()`` after every
    gradient step.
    """
    return HardUpdate(loss, value_network_update_interval=int(interval))


def make_optimisers(
    loss: DiscreteSACLoss, *, lr_actor: float = 5e-5, lr_critic: float = 5e-5, lr_alpha: float = 1e-4
) -> dict[str, torch.optim.Optimizer]:
    """Three Adam optimisers: ``"actor"``, ``"critic"`` and ``"alpha"`` (absent with a fixed
    temperature), over ``loss.actor_network_params``, ``loss.qvalue_network_params`` and
    ``[loss.log_alpha]``."""
    optimisers = {
        "actor": torch.optim.Adam(list(loss.actor_network_params.values(True, True)), lr=float(lr_actor)),
        "critic": torch.optim.Adam(list(loss.qvalue_network_params.values(True, True)), lr=float(lr_critic)),
    }
    if isinstance(loss.log_alpha, torch.nn.Parameter):
        optimisers["alpha"] = torch.optim.Adam([loss.log_alpha], lr=float(lr_alpha))
    return optimisers


def loss_from_config(
    actor: TensorDictModuleBase, critic: TensorDictModuleBase, config: SACConfig, *, num_actions: int
) -> SharedPassSACLoss:
    """:func:`make_loss` with the settings of ``config``; ``num_actions`` is the env's ``K``."""
    return make_loss(
        actor,
        critic,
        num_actions=num_actions,
        gamma=config.gamma,
        num_qvalue_nets=config.num_qvalue_nets,
        target_entropy=config.target_entropy,
        target_entropy_weight=config.target_entropy_weight,
        alpha_init=config.alpha_init,
        fixed_alpha=config.fixed_alpha,
        loss_function=config.loss_function,
    )


def critic_values(loss: DiscreteSACLoss, batch: TensorDictBase) -> list[torch.Tensor]:
    """Each critic copy's action values on ``batch``: ``num_qvalue_nets`` tensors ``(B, K)``
    (differentiable with respect to ``loss.qvalue_network_params``; ``batch`` is not written)."""
    network = loss.qvalue_network
    values = []
    for params in loss.qvalue_network_params.unbind(0):
        with params.to_module(network):
            values.append(network(batch.select(*network.in_keys).clone(False)).get(keys.ACTION_VALUE))
    return values


@torch.no_grad()
def min_q_spread(loss: DiscreteSACLoss, batch: TensorDictBase) -> float:
    """Mean over states of ``max_a min_i Q_i(s, a) − min_a min_i Q_i(s, a)`` on the valid slots.

    The policy improvement step can only separate slots whose values differ by more than
    about the temperature α; a spread far below α means the critic does not tell the moves
    apart yet. States with a single valid slot are left out (their spread is 0 by
    construction); NaN when no state has two.

    **Shapes:** ``batch`` holds ``B`` observations; each critic writes ``(B, K)`` values.
    """
    q = torch.stack(critic_values(loss, batch)).amin(0)  # (B, K)
    mask = batch.get(keys.ACTION_MASK)
    several = mask.sum(-1) > 1
    if not several.any():
        return float("nan")
    high = q.masked_fill(~mask, float("-inf")).amax(-1)
    low = q.masked_fill(~mask, float("inf")).amin(-1)
    return float((high - low)[several].mean())


class WarmStartAnchor:
    """The warm-start anchor ``w · KL(π_ref ‖ π)``, added to the SAC actor loss.

    ``π_ref`` is a frozen copy of the actor as the warm start left it; it keeps SAC's early,
    poorly fitted critic from undoing the warm start. The weight falls linearly from
    ``weight`` to 0 over ``decay_updates`` actor updates (0: it stays constant).

    Args:
        weight: ``w`` at the first actor update (0 disables the anchor).
        decay_updates: actor updates over which ``w`` falls to 0.

    Attributes:
        reference: the frozen ``π_ref`` (None until :meth:`set_reference`).
    """

    def __init__(self, weight: float = 0.0, decay_updates: int = 0) -> None:
        self.initial_weight = float(weight)
        self.decay_updates = int(decay_updates)
        self.reference: torch.nn.Module | None = None

    def set_reference(self, actor: torch.nn.Module, state_dict: Mapping[str, torch.Tensor] | None = None) -> None:
        """Freeze a copy of ``actor`` (with ``state_dict`` loaded, if given) as ``π_ref``."""
        reference = copy.deepcopy(actor)
        if state_dict is not None:
            reference.load_state_dict(state_dict)
        self.reference = reference.eval().requires_grad_(False)

    def weight(self, actor_updates: int) -> float:
        """``w`` after ``actor_updates`` actor updates (0 without a reference)."""
        if self.reference is None or self.initial_weight <= 0:
            return 0.0
        if self.decay_updates <= 0:
            return self.initial_weight
        return self.initial_weight * max(0.0, 1.0 - max(0, actor_updates) / self.decay_updates)

    def kl(self, actor: TensorDictModuleBase, batch: TensorDictBase, *, reuse_logits: bool = False) -> torch.Tensor:
        """Mean ``KL(π_ref ‖ π)`` over the batch's states (gradient w.r.t. ``actor`` only).

        With ``reuse_logits``, ``π`` is built from the logits ``actor`` already wrote into
        ``batch`` (a loss that ran it on this batch), instead of running ``actor`` again.

        **Shapes:** both distributions are ``(B, K)`` over the neighbour slots -> a scalar.
        """
        with torch.no_grad():
            ref_probs = self.reference.get_dist(batch.clone(False)).probs
        dist = actor.build_dist_from_params(batch) if reuse_logits else actor.get_dist(batch.clone(False))
        log_probs = dist.logits
        # Invalid slots have ref_probs == 0 exactly and contribute nothing.
        terms = torch.where(ref_probs > 0, ref_probs * (ref_probs.clamp_min(1e-30).log() - log_probs), 0.0)
        return terms.sum(-1).mean()
