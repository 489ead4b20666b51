"""Behaviour-cloning warm start from a classical planner, DAgger style.

The actor first learns to imitate a teacher (by default the utility planner,
:func:`grate.planners.make_planner`; a teacher that reads the simulator, such as the
privileged ``oracle``, labels the states inside the envs through
:class:`~grate.transforms.TeacherLabels`): the states come from the learner's own rollouts (the
planner drives some steps, decaying to none over the rounds), and the planner labels each
visited state with its slot distribution ``q`` (its soft mode at ``temperature > 0``, where
equally good first hops share the mass, else one-hot on its greedy action). The loss is the
cross-entropy of the actor's masked categorical distribution against it::

    L = -mean_b sum_a q_b(a) log pi(a | s_b)      (pi = MaskedCategorical over the valid slots)

With ``target = "scores"`` the actor instead ranks every slot as a teacher that scores each
one (:class:`~grate.transforms.TeacherLabels`' ``expert_scores``, e.g. the privileged rollout
planner's ``C_min / C_s``) does: its logits ``z``, centred over the valid slots, regress
``t = scale · (max(score, floor) - 1)``, centred too (:func:`score_regression_loss`), so
the greedy policy is the argmax of a learned estimate of the score. ``reference_weight``
adds ``KL(π_ref ‖ π)`` towards the actor as the stage found it, and ``augment`` trains on
random reflections of the robot-centred coordinates.

Progress is logged per round as ``bc/loss`` and ``bc/accuracy`` (the actor's argmax is one
of the teacher's best slots), both averaged over the round's gradient steps,
``bc/heldout_accuracy`` (the same on states of held-out maps, visited by the teacher; best
slots by the teacher's scores with ``target = "scores"``), ``bc/heldout_score`` (for teachers
that score every slot: the mean score of the actor's argmax slot on those states, 1 = always
one of the teacher's best),
``bc/beta``, ``bc/frames`` and, with a reference, ``bc/reference_kl``; and
per collected batch as ``bc/episode_return`` and ``bc/agreement`` (how often the executed
action was the teacher's).

Labelled states outlive their stage where asked (``save_dataset``: the trainer writes them to
``out_dir/bc_datasets/<frames>``), and a stage can start from such folders
(``datasets``), with ``frames = 0`` only fitting on them: other losses or step counts are
then tried on the same labels without labelling again.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ContextManager

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase

from grate import keys
from grate.envs.exploration_env import ExplorationEnv
from grate.envs.observation import reflect_offsets
from grate.planners.base import get_planner_entry, make_planner
from grate.planners.episode import EpisodePlanner
from grate.training.buffer import make_replay_buffer
from grate.training.collection import CollectionPolicy, EnvFactory, collector_from_config, sync_policy_weights
from grate.training.config import BCConfig, CollectorConfig
from grate.training.label_store import REPLAY_KEYS, replay_label_file, without_trajectories
from grate.training.loss import WarmStartAnchor

__all__ = [
    "BCResult",
    "bc_loss",
    "heldout_metrics",
    "load_labelled_states",
    "make_teacher",
    "reflect_coordinates",
    "save_labelled_states",
    "score_regression_loss",
    "teacher_states",
    "warm_start",
]

#: Teacher probabilities within this of the largest mark equally good slots.
BEST_SLOT_TOLERANCE = 1e-6

logger = logging.getLogger(__name__)


@dataclass
class BCResult:
    """What the warm start did."""

    frames: int
    steps: int
    loss: float
    accuracy: float
    wall_time_s: float
    states: TensorDictBase | None = None  # every labelled state the stage fitted on, as stored


def save_labelled_states(states: TensorDictBase, path: str | os.PathLike) -> Path:
    """Write a stage's labelled states (:attr:`BCResult.states`) to the folder ``path`` as a
    memory-mapped TensorDict, atomically (a half-written folder never takes the name).

    Labelling is the expensive part of a stage (a rollout-scored state costs about half a
    second of one core); a saved folder lets later stages fit on it again (``algorithm.bc.datasets``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    scratch = path.with_name(path.name + ".partial")
    if scratch.exists():
        shutil.rmtree(scratch)
    states.memmap(scratch)
    if path.exists():
        shutil.rmtree(path)
    os.replace(scratch, path)
    return path


def load_labelled_states(path: str | os.PathLike, labels: tuple[str, ...],
                         env_config: Any = None) -> TensorDictBase:
    """The labelled states in ``path``, batch ``(T,)``: a folder saved by
    :func:`save_labelled_states` (memory-mapped; a dataset copies them in), or a label file
    (``.npz``, :mod:`grate.training.label_store`) replayed on the maps of ``env_config``
    (the stage's env settings). Refuses a path that is neither, or that lacks one of ``labels``."""
    path = Path(path)
    if path.suffix == ".npz" and path.is_file():
        if env_config is None:
            raise ValueError(f"algorithm.bc.datasets: {path} is a label file; replaying it needs the env settings")
        states = replay_label_file(path, env_config, map_dir=env_config.map_dir)
    elif (path / "meta.json").is_file():
        states = TensorDict.load_memmap(path)
    else:
        raise FileNotFoundError(f"algorithm.bc.datasets: {path} is neither a folder of labelled states "
                                "(written by algorithm.bc.save_dataset=true) nor a label file (.npz)")
    missing = [k for k in labels if k not in states.keys()]
    if missing:
        raise KeyError(f"algorithm.bc.datasets: {path} has no {', '.join(missing)} labels "
                       f"(this stage's target {labels[-1]!r} needs them)")
    return states


def make_teacher(
    name: str, options: dict[str, Any] | None = None, layout: Any = None, *, temperature: float = 0.0
) -> TensorDictModuleBase:
    """The teacher planner ``name`` with the env's observation ``layout``; ``temperature > 0``
    asks for its soft mode (it then also writes ``probs``)."""
    options = dict(options or {})
    entry = get_planner_entry(name)
    if layout is not None and entry.accepts("layout"):
        options.setdefault("layout", layout)
    if temperature > 0:
        if not entry.accepts("temperature"):
            raise ValueError(f"algorithm.bc.temperature: teacher {name!r} has no soft mode; set it to 0")
        options["temperature"] = float(temperature)
    return make_planner(name, **options)


def bc_loss(
    actor: TensorDictModuleBase, batch, state_mask: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Cross-entropy of the actor's masked distribution against the teacher's labels.

    Reads ``batch[grate.keys.EXPERT_PROBS]`` ``(B, K)`` (zero on invalid slots); without it,
    the one-hot of ``batch[grate.keys.EXPERT_ACTION]`` ``(B,)``. ``state_mask`` ``(B,)``
    bool, if given, selects the states whose labels count (None: all).

    Returns:
        ``(loss, accuracy)``: the mean cross-entropy over the fitted states (differentiable;
        0 when there are none) and the fraction of them where the actor's argmax is one of
        the teacher's best slots (NaN when there are none).
    """
    actor.get_dist(batch)  # writes the logits
    mask = batch.get(keys.ACTION_MASK)
    logits = batch.get(keys.LOGITS).masked_fill(~mask, float("-inf"))
    target = batch.get(keys.EXPERT_PROBS, None)
    if target is None:
        target = torch.nn.functional.one_hot(batch.get(keys.EXPERT_ACTION), mask.shape[-1]).to(logits.dtype)
    log_probs = torch.log_softmax(logits, dim=-1).masked_fill(~mask, 0.0)
    fitted = _all_states(mask) if state_mask is None else state_mask.reshape(-1)
    loss = _mean_over(-(target * log_probs).sum(-1), fitted)
    with torch.no_grad():
        best = (target >= target.max(-1, keepdim=True).values - BEST_SLOT_TOLERANCE) & mask
        accuracy = best.gather(-1, logits.argmax(-1, keepdim=True)).reshape(-1)[fitted].float().mean()
    return loss, accuracy


def _all_states(mask: torch.Tensor) -> torch.Tensor:
    """``(B,)`` True: every state of a batch whose action mask is ``mask`` ``(B, K)``."""
    return torch.ones(mask.shape[0], dtype=torch.bool, device=mask.device)


def _mean_over(values: torch.Tensor, fitted: torch.Tensor) -> torch.Tensor:
    """Mean of ``values`` ``(B,)`` over the ``fitted`` ``(B,)`` states; 0 (still
    differentiable) when there are none."""
    return values.masked_fill(~fitted, 0.0).sum() / fitted.sum().clamp_min(1)


def score_regression_loss(
    actor: TensorDictModuleBase, batch, scale: float = 30.0, floor: float = 0.8, ignore_unscored: bool = False,
    state_mask: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Smooth-L1 regression of the actor's centred logits on the teacher's centred scores.

    With ``m`` the valid slots of a state and ``c(x) = x - mean_m(x)``, the loss averages
    ``smooth_l1(c(z), c(t))`` over every valid slot of the batch, where ``z`` are the
    actor's logits and ``t = scale · (max(score, floor) - 1)``; only differences between
    slots are fitted (a softmax ignores a common shift). Reads
    ``batch[grate.keys.EXPERT_SCORES]`` ``(B, K)`` in [0, 1]. With ``ignore_unscored``, ``m``
    is the valid slots the teacher scored above 0 (those it completed). ``state_mask``
    ``(B,)`` bool, if given, selects the states whose scores count (None: all).

    Returns:
        ``(loss, accuracy)``: the loss (differentiable; 0 without fitted states) and the
        fraction of fitted states whose argmax slot is one of the teacher's best (NaN
        without any).
    """
    actor.get_dist(batch)  # writes the logits
    mask = batch.get(keys.ACTION_MASK)
    scores = batch.get(keys.EXPERT_SCORES, None)
    if scores is None:
        raise KeyError(f"score regression needs the teacher's per-slot scores ({keys.EXPERT_SCORES!r}) in the batch")
    states = _all_states(mask) if state_mask is None else state_mask.reshape(-1)
    fitted = (mask & (scores > 0) if ignore_unscored else mask) & states[:, None]
    count = fitted.sum(-1, keepdim=True).clamp_min(1)

    def centred(x: torch.Tensor) -> torch.Tensor:
        x = x.masked_fill(~fitted, 0.0)
        return (x - x.sum(-1, keepdim=True) / count).masked_fill(~fitted, 0.0)

    logits = batch.get(keys.LOGITS)
    target = scale * (scores.to(logits.dtype).clamp_min(floor) - 1.0)
    error = torch.nn.functional.smooth_l1_loss(centred(logits), centred(target), reduction="none")
    loss = error.masked_fill(~fitted, 0.0).sum() / fitted.sum().clamp_min(1)
    with torch.no_grad():
        masked = scores.masked_fill(~mask, -1.0)
        best = (masked >= masked.max(-1, keepdim=True).values - BEST_SLOT_TOLERANCE) & mask
        choice = logits.masked_fill(~mask, float("-inf")).argmax(-1, keepdim=True)
        accuracy = best.gather(-1, choice).reshape(-1)[states].float().mean()
    return loss, accuracy


#: ``algorithm.bc.target`` -> ``(actor, batch, config: BCConfig, state_mask) -> (loss, accuracy)``,
#: ``state_mask`` the ``(B,)`` states whose labels count (None: all).
_OBJECTIVES = {
    "probs": lambda actor, batch, config, state_mask=None: bc_loss(actor, batch, state_mask),
    "scores": lambda actor, batch, config, state_mask=None: score_regression_loss(
        actor, batch, config.score_scale, config.score_floor, ignore_unscored=config.score_unscored == "ignore",
        state_mask=state_mask),
}


def fitted_states(batch: TensorDictBase, config: BCConfig) -> torch.Tensor | None:
    """``(B,)`` bool: the states of ``batch`` whose labels the stage fits
    (``config.fit_min_explored``); None when it fits them all."""
    if config.fit_min_explored <= 0:
        return None
    return batch.get(keys.EXPLORED).reshape(-1) >= config.fit_min_explored


def reflect_coordinates(batch: TensorDictBase, generator: torch.Generator | None = None) -> TensorDictBase:
    """The batch with each state's robot-centred coordinates randomly reflected.

    Each state draws one of the 8 symmetries of the square (``dx`` and ``dy`` each negated or
    not, then swapped or not; :func:`~grate.envs.observation.reflect_offsets`). Distances, the
    graph and hence the slot order and every label are unchanged, so the labels stay valid.
    Only ``NODE_FEATURES`` changes (the actor reads no absolute position); the batch is
    modified in place and returned.

    **Shapes:** ``NODE_FEATURES (B, N, F)``.
    """
    features = batch.get(keys.NODE_FEATURES)
    draw = torch.rand(features.shape[0], 3, generator=generator, device=features.device) < 0.5
    features = reflect_offsets(features, draw)
    batch.set(keys.NODE_FEATURES, features)
    return batch


def teacher_states(env: EnvBase, teacher: TensorDictModuleBase | None, episodes: int) -> TensorDictBase:
    """The states of ``episodes`` teacher-driven episodes of ``env``, labelled like the warm
    start's (``EXPERT_ACTION``, ``EXPERT_PROBS``), stacked: batch size ``(T,)``.

    With ``teacher=None`` the env labels its own states (:class:`~grate.transforms.TeacherLabels`,
    which also writes ``EXPERT_SCORES``) and its ``EXPERT_ACTION`` drives."""
    if teacher is None:
        labeller = CollectionPolicy(_NoActor(), env_labels=True, planner_prob=1.0)
    else:
        labeller = CollectionPolicy(_NoActor(), teacher, sample=False, planner_prob=1.0)
    states = []
    with torch.no_grad():
        for _ in range(episodes):
            rollout = env.rollout(env.config.max_steps, labeller, break_when_any_done=True)
            states.append(rollout.exclude("next"))
    return torch.cat(states)


def heldout_metrics(actor: TensorDictModuleBase, states: TensorDictBase, config: BCConfig | None = None,
                    chunk: int = 256) -> tuple[float, float]:
    """``(accuracy, score)`` of the actor's greedy slot on labelled ``states`` ``(T,)``.

    ``accuracy``: the fraction of states whose argmax is one of the teacher's best slots (by
    its scores with ``config.target == "scores"``, else by its slot distribution); ``score``:
    the mean teacher score (``EXPERT_SCORES``, 1 = the teacher's best) of the argmax slot, NaN
    where the states carry no scores. Both count the states the stage fits
    (``config.fit_min_explored``) only."""
    config = config or BCConfig()
    objective = _OBJECTIVES[config.target]
    fitted = fitted_states(states, config)
    if fitted is not None:
        states = states[fitted]
    has_scores = keys.EXPERT_SCORES in states.keys()
    correct = score = 0.0
    was_training = actor.training
    actor.eval()
    with torch.no_grad():
        for part in states.split(chunk):
            part = part.clone()
            correct += objective(actor, part, config)[1].item() * part.numel()
            if has_scores:
                logits = part.get(keys.LOGITS).masked_fill(~part.get(keys.ACTION_MASK), float("-inf"))
                score += part.get(keys.EXPERT_SCORES).gather(-1, logits.argmax(-1, keepdim=True)).sum().item()
    actor.train(was_training)
    n = max(1, states.numel())
    return correct / n, (score / n if has_scores else float("nan"))


class _NoActor(TensorDictModuleBase):
    """A stand-in actor for the teacher-only labeller: writes slot 0 (always overridden)."""

    in_keys = [keys.ACTION_MASK]
    out_keys = [keys.ACTION]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set(keys.ACTION, torch.zeros(tensordict.batch_size, dtype=torch.int64))
        return tensordict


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
    on_round: Callable[[int], None] | None = None,
    stop: Callable[[], bool] | None = None,
    start_workers: Callable[[], ContextManager[Any]] = contextlib.nullcontext,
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
        generator: generator of the dataset's sampling and of the reflections.
        on_round: called after each round's gradient steps with the stage's frames so far.
        stop: checked after every collected batch; once it returns True the stage labels no
            more: the round in progress fits on what it has (its gradient steps scaled to the
            share of its frames collected) and the later rounds are skipped, so an interrupted
            stage keeps every state it paid for.
        start_workers: the context in which the collector's processes start (the trainer's
            makes them ignore SIGINT, so that a Ctrl-C reaches only the main process).

    Returns:
        A :class:`BCResult`.
    """
    start = time.perf_counter()
    log = log or (lambda name, value, step: None)
    teacher = make_teacher(config.planner, config.planner_options, layout, temperature=config.temperature)
    collect_actor = actor if collect_actor is None else collect_actor
    reads_episode = isinstance(teacher, EpisodePlanner)
    if reads_episode:
        # The teacher needs the simulator: the envs label their own states.
        if not isinstance(env_factory, EnvFactory):
            raise TypeError(f"teacher {config.planner!r} reads the episode; the warm start then needs a "
                            f"grate.training.EnvFactory, got {env_factory!r}")
        env_factory = dataclasses.replace(env_factory, teacher=teacher, teacher_temperature=config.temperature)
        policy = CollectionPolicy(collect_actor, sample=config.sample, env_labels=True)
    elif config.target == "scores":
        raise ValueError(f"algorithm.bc.target=scores needs a teacher that scores every slot on the episode "
                         f"(a grate.planners.EpisodePlanner such as 'rollout'); {config.planner!r} labels only "
                         "its slot distribution")
    else:
        policy = CollectionPolicy(collect_actor, teacher, sample=config.sample)
    labels = (keys.EXPERT_ACTION, keys.EXPERT_PROBS) + ((keys.EXPERT_SCORES,) if config.target == "scores" else ())
    if config.frames > config.dataset_size:
        logger.warning("algorithm.bc.frames=%d exceeds algorithm.bc.dataset_size=%d: the stage fits on its last %d "
                       "states only", config.frames, config.dataset_size, config.dataset_size)
    env_config = getattr(env_factory, "config", None)
    loaded = [load_labelled_states(path, labels, env_config) for path in config.datasets]
    # A saved stage also keeps what replays its episodes (grate.training.label_store); states
    # joined from earlier datasets are marked as not replayable there (trajectory -1).
    stored = labels + (REPLAY_KEYS if config.save_dataset else ())
    if config.fit_min_explored > 0:
        stored = stored + (keys.EXPLORED,)
        for path, states in zip(config.datasets, loaded):
            if keys.EXPLORED not in states.keys():
                raise KeyError(f"algorithm.bc.datasets: {path} keeps no {keys.EXPLORED!r} fraction of its states, "
                               "which algorithm.bc.fit_min_explored selects by; use its label file (.npz), "
                               "which replays them")
    if config.save_dataset:
        loaded = [without_trajectories(states) for states in loaded]
    dataset = make_replay_buffer(
        config.dataset_size + sum(states.numel() for states in loaded), batch_size=config.batch_size,
        next_obs=False, extra_keys=stored, generator=generator,
    )
    for path, states in zip(config.datasets, loaded):
        dataset.extend(states)
        fitted = fitted_states(states, config)
        logger.info("behaviour cloning: %d labelled states from %s%s", states.numel(), path,
                    "" if fitted is None else f", {int(fitted.sum())} of them explored >= {config.fit_min_explored:g}")
    objective = _OBJECTIVES[config.target]
    reference = WarmStartAnchor(config.reference_weight)
    if config.reference_weight > 0:
        reference.set_reference(actor)
    optimiser = torch.optim.Adam(actor.parameters(), lr=config.lr)
    device = next(actor.parameters()).device
    frames_per_round = max(1, config.frames // config.rounds) if config.frames > 0 else 0
    steps_per_round = max(0, config.steps // config.rounds)
    sampler = None
    if frames_per_round > 0:  # frames = 0: fit on the loaded datasets only
        with start_workers():
            sampler = collector_from_config(
                env_factory, policy, collector, seed=seed,
                frames_per_batch=min(collector.frames_per_batch, frames_per_round),
            )
    heldout = None
    if config.heldout_maps > 0 and not hasattr(env_factory, "config"):
        logger.warning("algorithm.bc.heldout_maps needs an env factory with a 'config' (grate.training.EnvFactory); "
                       "no held-out accuracy is measured")
    elif config.heldout_maps > 0:
        heldout_config = dataclasses.replace(
            env_factory.config, map_seed=config.heldout_seed, map_count=config.heldout_maps, map_order="sequential"
        )
        if reads_episode:  # the env labels its states (with the scores), as in collection
            heldout_env = dataclasses.replace(env_factory, config=heldout_config, threads=None, episode_stats=False)()
            heldout = teacher_states(heldout_env, None, config.heldout_maps).to(device)
        else:
            heldout = teacher_states(ExplorationEnv(config=heldout_config), teacher, config.heldout_maps).to(device)
        logger.info("behaviour cloning: %d held-out states from %d maps", heldout.numel(), config.heldout_maps)
    frames = steps = 0
    loss_value = accuracy_value = float("nan")
    logger.info("behaviour cloning from %r: %d rounds of %d frames and %d steps",
                config.planner, config.rounds, frames_per_round, steps_per_round)
    try:
        with start_workers():
            iterator = iter(sampler) if sampler is not None else None
        for round_index in range(config.rounds):
            beta = config.round_beta(round_index)
            policy.planner_prob.fill_(beta)
            if collect_actor is not actor:
                collect_actor.load_state_dict(actor.state_dict())
            if sampler is not None:
                sync_policy_weights(sampler, policy)
            collected = 0
            stopping = False
            while collected < frames_per_round and not stopping:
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
                stopping = stop is not None and stop()
            if stopping:
                logger.warning("behaviour cloning stopped after %d frames: fitting on them, skipping the later rounds",
                               frames)
            log("bc/beta", beta, frames)
            log("bc/frames", frames, frames)
            last_round = round_index == config.rounds - 1 or stopping
            if last_round and sampler is not None:
                # Its workers would go on labelling states nobody uses, beside the gradient steps.
                sampler.shutdown()
                sampler = None
            actor.train()
            loss_sum = accuracy_sum = kl_sum = 0.0
            accuracy_steps = 0  # steps whose batch held a fitted state
            round_steps = math.ceil(steps_per_round * collected / frames_per_round) if stopping else steps_per_round
            for _ in range(round_steps):
                batch = dataset.sample().to(device)
                if config.augment:
                    reflect_coordinates(batch, generator)
                loss, accuracy = objective(actor, batch, config, fitted_states(batch, config))
                if config.reference_weight > 0:
                    kl = reference.kl(actor, batch, reuse_logits=True)  # the objective wrote them
                    loss = loss + config.reference_weight * kl
                    kl_sum += kl.item()
                optimiser.zero_grad(set_to_none=True)
                loss.backward()
                optimiser.step()
                steps += 1
                loss_sum += loss.item()
                step_accuracy = accuracy.item()  # NaN when the batch held no fitted state
                if not math.isnan(step_accuracy):
                    accuracy_sum, accuracy_steps = accuracy_sum + step_accuracy, accuracy_steps + 1
            if round_steps:
                loss_value = loss_sum / round_steps
                accuracy_value = accuracy_sum / accuracy_steps if accuracy_steps else float("nan")
            log("bc/loss", loss_value, frames)
            log("bc/accuracy", accuracy_value, frames)
            if config.reference_weight > 0 and round_steps:
                log("bc/reference_kl", kl_sum / round_steps, frames)
            heldout_accuracy = heldout_score = float("nan")
            if heldout is not None:
                heldout_accuracy, heldout_score = heldout_metrics(actor, heldout, config)
                log("bc/heldout_accuracy", heldout_accuracy, frames)
                if not math.isnan(heldout_score):
                    log("bc/heldout_score", heldout_score, frames)
            logger.info("bc round %d/%d: beta=%.2f frames=%d loss=%.3f accuracy=%.2f held-out accuracy=%.2f "
                        "score=%.4f", round_index + 1, config.rounds, beta, frames, loss_value, accuracy_value,
                        heldout_accuracy, heldout_score)
            if on_round is not None:
                on_round(frames)
            if stopping:
                break
    finally:
        if sampler is not None:
            sampler.shutdown()
    if collect_actor is not actor:
        collect_actor.load_state_dict(actor.state_dict())
    states = dataset.storage.get(torch.arange(len(dataset))) if config.save_dataset and len(dataset) else None
    return BCResult(frames, steps, loss_value, accuracy_value, time.perf_counter() - start, states)
