"""Monte-Carlo pretraining of the critics before SAC.

With TD(0), ``γ = 1`` and a hard target copy every ``target_update_interval`` updates, the
completion bonus reaches back one step per target copy: a few hundred updates after a
behaviour-cloning warm start the critics still tell the moves of a 40–70-step episode apart by
less than the temperature, and the first actor updates follow noise. This stage gives them the
values of the policy they start from instead: whole episodes are collected with the (sampling)
actor, each transition is labelled with its return-to-go ``G_t = Σ_{t' ≥ t} γ^{t'-t} r_{t'}``
(with ``γ = 1`` exactly ``Q^π(s_t, a_t)``), and every critic copy regresses
``Q_i(s_t, a_t)`` on it. The target critics are then copied from the trained ones, so the
first TD targets already carry the episode's end.

Plain-argument functions, usable outside the trainer::

    episodes = returns_to_go(collected_transitions, gamma=1.0)
    pretrain_critics(loss, episodes, steps=2000, batch_size=64, optimiser=critic_adam)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.objectives import DiscreteSACLoss

from grate import keys
from grate.training.loss import critic_values

__all__ = ["RETURN_TO_GO", "CriticPretrainResult", "returns_to_go", "pretrain_critics"]

RETURN_TO_GO = "return_to_go"
TRAJ_IDS = ("collector", "traj_ids")


@dataclass
class CriticPretrainResult:
    """Outcome of :func:`pretrain_critics`.

    Attributes:
        steps: gradient steps taken.
        loss: mean squared error of the last 10 % of the steps (mean over the critics).
        explained_variance: ``1 − Var(G − Q) / Var(G)`` of the smaller critic over all
            labelled transitions after training (1: perfect, 0: no better than the mean).
    """

    steps: int
    loss: float
    explained_variance: float


def returns_to_go(transitions: TensorDictBase, gamma: float = 1.0) -> TensorDictBase:
    """The transitions of the episodes that end in ``transitions``, with their returns-to-go.

    Trajectories are told apart by the collectors' ``("collector", "traj_ids")``; within one
    the transitions must come in the order they were collected (what concatenating a
    collector's batches, each flattened, gives). A trajectory is kept only if it *terminated*
    inside the data: one cut by the step cap, or still running when collection stopped, has no
    exact return and is dropped.

    Args:
        transitions: ``(B,)`` transitions with ``("collector", "traj_ids")``,
            ``("next", "reward")`` ``(B, 1)``, ``("next", "done")`` and
            ``("next", "terminated")`` ``(B, 1)``.
        gamma: discount of the return.

    Returns:
        ``(B',)`` transitions (``B' ≤ B``, grouped by trajectory, each in time order) with
        ``"return_to_go"`` ``(B', 1)`` float32.
    """
    flat = transitions.reshape(-1)
    ids = flat.get(TRAJ_IDS).reshape(-1)
    order = torch.sort(ids, stable=True).indices
    flat = flat[order]
    ids = ids[order].numpy()
    reward = flat.get(("next", keys.REWARD)).reshape(-1).double().numpy()
    done = flat.get(("next", keys.DONE)).reshape(-1).numpy()
    terminated = flat.get(("next", keys.TERMINATED)).reshape(-1).numpy()
    ret = np.zeros_like(reward)
    keep = np.zeros(len(reward), dtype=bool)
    running, valid = 0.0, False
    for i in range(len(reward) - 1, -1, -1):
        if i == len(reward) - 1 or ids[i] != ids[i + 1] or done[i]:
            # The last transition of a trajectory's stretch in the data: an episode end only
            # if it terminated here.
            running, valid = 0.0, bool(terminated[i])
        running = reward[i] + gamma * running
        ret[i], keep[i] = running, valid
    index = torch.from_numpy(np.flatnonzero(keep))
    out = flat[index]
    out.set(RETURN_TO_GO, torch.from_numpy(ret[keep]).float().unsqueeze(-1))
    return out


def pretrain_critics(
    loss: DiscreteSACLoss,
    episodes: TensorDictBase,
    *,
    steps: int,
    batch_size: int,
    optimiser: torch.optim.Optimizer,
    generator: torch.Generator | None = None,
    log=None,
) -> CriticPretrainResult:
    """Regress every critic copy's ``Q_i(s, a)`` on the return-to-go; copy them to the targets.

    Args:
        loss: the SAC loss whose ``qvalue_network_params`` (and target copies) are trained.
        episodes: the output of :func:`returns_to_go` (``B ≥ 1`` transitions).
        steps: gradient steps.
        batch_size: transitions per step (drawn uniformly with replacement).
        optimiser: an optimiser over ``loss.qvalue_network_params`` (the trainer's critic Adam,
            so its moments carry on into SAC).
        generator: generator of the batch draws.
        log: ``log(name, value, step)`` metric sink (optional).

    Returns:
        A :class:`CriticPretrainResult`.
    """
    n = episodes.numel()
    if n == 0:
        raise ValueError("critic pretraining needs at least one terminated episode; collect more frames")
    device = loss.log_alpha.device
    targets_all = episodes.get(RETURN_TO_GO)
    actions_all = episodes.get(keys.ACTION).reshape(-1)
    tail = max(1, steps // 10)
    tail_losses: list[float] = []
    loss.train()
    for step in range(int(steps)):
        index = torch.randint(n, (int(batch_size),), generator=generator)
        batch = episodes[index].to(device)
        target = targets_all[index].to(device).reshape(-1)
        action = actions_all[index].to(device).unsqueeze(-1)
        values = critic_values(loss, batch)
        error = sum(torch.mean((q.gather(-1, action).squeeze(-1) - target) ** 2) for q in values) / len(values)
        optimiser.zero_grad(set_to_none=True)
        error.backward()
        optimiser.step()
        if step >= steps - tail:
            tail_losses.append(float(error.detach()))
        if log is not None and (step + 1) % 100 == 0:
            log("critic_pretrain/loss", float(error.detach()), step + 1)
    loss.target_qvalue_network_params.data.copy_(loss.qvalue_network_params.data)
    explained = _explained_variance(loss, episodes, device)
    return CriticPretrainResult(int(steps), float(np.mean(tail_losses)) if tail_losses else float("nan"), explained)


@torch.no_grad()
def _explained_variance(loss: DiscreteSACLoss, episodes: TensorDictBase, device: torch.device) -> float:
    errors, targets = [], []
    for chunk in episodes.split(256):
        chunk = chunk.to(device)
        action = chunk.get(keys.ACTION).reshape(-1, 1)
        q = torch.stack([v.gather(-1, action).squeeze(-1) for v in critic_values(loss, chunk)]).amin(0)
        target = chunk.get(RETURN_TO_GO).reshape(-1)
        errors.append(target - q)
        targets.append(target)
    error, target = torch.cat(errors), torch.cat(targets)
    if target.numel() < 2 or float(target.var()) == 0.0:
        return float("nan")
    return float(1.0 - error.var() / target.var())
