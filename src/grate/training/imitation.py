"""Behaviour-cloning warm start from a classical planner, DAgger style.

The actor first learns to imitate a teacher (by default the utility planner,
:func:`grate.planners.make_planner`): the states come from the learner's own rollouts (the
planner drives some steps, decaying to none over the rounds), and the planner labels each
visited state with its greedy action. The loss is the cross-entropy of the actor's masked
categorical distribution against the label::

    L = -mean_b log pi(a*_b | s_b)      (pi = MaskedCategorical over the valid slots)

Progress is logged per round as ``bc/loss`` and ``bc/accuracy`` (argmax agreement with the
teacher), both averaged over the round's gradient steps, ``bc/beta`` and ``bc/frames``; and
per collected batch as ``bc/episode_return`` and ``bc/agreement`` (how often the executed
action was the teacher's).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase

from grate import keys
from grate.planners.base import get_planner_entry, make_planner
from grate.training.buffer import make_replay_buffer
from grate.training.collection import CollectionPolicy, collector_from_config, sync_policy_weights
from grate.training.config import BCConfig, CollectorConfig

__all__ = ["BCResult", "bc_loss", "make_teacher", "warm_start"]

logger = logging.getLogger(__name__)


@dataclass
class BCResult:
    """What the warm start did."""

    frames: int
    steps: int
    loss: float
    accuracy: float
    wall_time_s: float


def make_teacher(name: str, options: dict[str, Any] | None = None, layout: Any = None) -> TensorDictModuleBase:
    """The teacher planner ``name`` (greedy), with the env's observation ``layout``."""
    options = dict(options or {})
    if layout is not None and get_planner_entry(name).accepts("layout"):
        options.setdefault("layout", layout)
    return make_planner(name, **options)


def bc_loss(actor: TensorDictModuleBase, batch) -> tuple[torch.Tensor, torch.Tensor]:
    """Cross-entropy of the actor's masked distribution against ``batch[grate.keys.EXPERT_ACTION]``.

    Returns:
        ``(loss, accuracy)``: the mean negative log-likelihood (differentiable) and the
        fraction of states where the actor's argmax is the teacher's action.
    """
    dist = actor.get_dist(batch)
    target = batch.get(keys.EXPERT_ACTION)
    loss = -dist.log_prob(target).mean()
    with torch.no_grad():
        logits = batch.get(keys.LOGITS)
        masked = logits.masked_fill(~batch.get(keys.ACTION_MASK), float("-inf"))
        accuracy = (masked.argmax(-1) == target).float().mean()
    return loss, accuracy


def warm_start(
    actor: TensorDictModuleBase,
    env_factory: Callable[[], EnvBase],
    config: BCConfig,
    *,
    collector: CollectorConfig,
    layout: Any = None,
    seed: int = 0,
    log: Callable[[str, float, int], None] | None = None,
    replay_buffer: Any = None,
    collect_actor: TensorDictModuleBase | None = None,
    progress: Any = None,
    generator: torch.Generator | None = None,
) -> BCResult:
    """Train ``actor`` to imitate the planner of ``config`` (see the module docstring).

    Args:
        actor: the actor to train (its parameters are updated in place).
        env_factory: picklable env constructor.
        config: the stage's settings.
        collector: collector settings (workers, batch size, backend).
        layout: the env's observation layout (given to the teacher).
        seed: seed of the stage's envs.
        log: ``log(name, value, step)`` metric sink (``step`` = frames collected in the stage).
        replay_buffer: if given (and ``config.fill_replay_buffer``), the stage's transitions
            are added to it too.
        collect_actor: the actor copy that runs in the collector (default: ``actor``); its
            weights are refreshed from ``actor`` before each round.
        progress: a tqdm bar to advance by the collected frames (optional).
        generator: generator of the dataset's sampling.

    Returns:
        A :class:`BCResult`.
    """
    start = time.perf_counter()
    log = log or (lambda name, value, step: None)
    teacher = make_teacher(config.planner, config.planner_options, layout)
    collect_actor = actor if collect_actor is None else collect_actor
    policy = CollectionPolicy(collect_actor, teacher, sample=config.sample)
    dataset = make_replay_buffer(
        config.dataset_size, batch_size=config.batch_size, next_obs=False, extra_keys=(keys.EXPERT_ACTION,),
        generator=generator,
    )
    optimiser = torch.optim.Adam(actor.parameters(), lr=config.lr)
    device = next(actor.parameters()).device
    frames_per_round = max(1, config.frames // config.rounds)
    steps_per_round = max(0, config.steps // config.rounds)
    sampler = collector_from_config(
        env_factory, policy, collector, seed=seed, frames_per_batch=min(collector.frames_per_batch, frames_per_round)
    )
    frames = steps = 0
    loss_value = accuracy_value = float("nan")
    logger.info("behaviour cloning from %r: %d rounds of %d frames and %d steps",
                config.planner, config.rounds, frames_per_round, steps_per_round)
    try:
        iterator = iter(sampler)
        for round_index in range(config.rounds):
            beta = config.beta * (1.0 - round_index / config.rounds)
            policy.planner_prob.fill_(beta)
            if collect_actor is not actor:
                collect_actor.load_state_dict(actor.state_dict())
            sync_policy_weights(sampler, policy)
            collected = 0
            while collected < frames_per_round:
                data = next(iterator).reshape(-1)
                collected += data.numel()
                frames += data.numel()
                dataset.extend(data)
                if replay_buffer is not None and config.fill_replay_buffer:
                    replay_buffer.extend(data)
                if progress is not None:
                    progress.update(data.numel())
                agreement = (data.get(keys.ACTION) == data.get(keys.EXPERT_ACTION)).float().mean().item()
                log("bc/agreement", agreement, frames)
                done = data.get(("next", keys.DONE)).reshape(-1)
                if done.any():
                    returns = data.get(("next", keys.EPISODE_REWARD)).reshape(-1)[done]
                    log("bc/episode_return", returns.mean().item(), frames)
            log("bc/beta", beta, frames)
            log("bc/frames", frames, frames)
            actor.train()
            loss_sum = accuracy_sum = 0.0
            for _ in range(steps_per_round):
                batch = dataset.sample().to(device)
                loss, accuracy = bc_loss(actor, batch)
                optimiser.zero_grad(set_to_none=True)
                loss.backward()
                optimiser.step()
                steps += 1
                loss_sum, accuracy_sum = loss_sum + loss.item(), accuracy_sum + accuracy.item()
            if steps_per_round:
                loss_value, accuracy_value = loss_sum / steps_per_round, accuracy_sum / steps_per_round
            log("bc/loss", loss_value, frames)
            log("bc/accuracy", accuracy_value, frames)
            logger.info("bc round %d/%d: beta=%.2f frames=%d loss=%.3f accuracy=%.2f",
                        round_index + 1, config.rounds, beta, frames, loss_value, accuracy_value)
    finally:
        sampler.shutdown()
    if collect_actor is not actor:
        collect_actor.load_state_dict(actor.state_dict())
    return BCResult(frames, steps, loss_value, accuracy_value, time.perf_counter() - start)
