"""The discrete-SAC trainer: collect, store, update, evaluate, checkpoint, resume.

One :class:`Trainer` owns the networks, the loss, the three optimisers, the replay buffer,
the logger and the counters. :meth:`Trainer.run` does, in order:

1. resume from the newest checkpoint of ``out_dir/checkpoints`` when ``resume`` is set;
2. the behaviour-cloning warm start (:mod:`grate.training.imitation`) if enabled and not
   done yet;
3. the Monte-Carlo pretraining of the critics (:mod:`grate.training.critic_pretraining`)
   if ``algorithm.critic_pretrain.frames`` > 0 and not done yet;
4. the SAC loop: for each collected batch (all workers), extend the buffer, count the
   episodes that finished in it, and once ``algorithm.init_frames`` frames have been
   collected run ``algorithm.updates_per_episode`` gradient steps per finished episode, then
   send the new weights to the workers; evaluate every ``eval.every_frames`` and checkpoint
   every ``checkpoint.every_frames``;
5. a final evaluation, checkpoint and ``policy.pt`` export.

**Exact resume.** A checkpoint restores the learner exactly: networks, target critics,
temperature, optimiser moments, the target-copy counter, all counters, the evaluation
history, the replay buffer (contents, write cursor, sampling generator) and the python,
numpy and torch RNG states, so the updates that follow draw the same batches and produce the
same parameters as an uninterrupted run would from the same buffer. Collection is *not*
continued mid-episode: the collector is rebuilt and its envs are re-seeded from
``(seed, frames)``, so the episodes that were running at the checkpoint are abandoned (their
transitions so far stay in the buffer) and fresh ones start; resuming the same checkpoint
twice gives the same run.

**Stopping and restarting.** A SIGINT (Ctrl-C) asks the run to stop after the batch being
collected (after the warm start, when it comes during it): :meth:`Trainer.run` then writes a
checkpoint and ``policy.pt`` and returns a summary with ``"interrupted": True``; a second
SIGINT interrupts at once. Collection workers ignore SIGINT, so a Ctrl-C in a terminal, which
reaches the whole process group, stops the run the same way. A run that starts in a folder
that already holds one (``policy.pt``, ``checkpoints/``, ``logs/``) refuses to overwrite it
unless ``resume`` is set.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import logging
import math
import contextlib
import os
import random
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase

from grate import keys
from grate.modules import policy_io
from grate.training import checkpoint as ckpt
from grate.training.buffer import make_replay_buffer, stored_bytes_per_transition
from grate.training.collection import CollectionPolicy, EnvFactory, collector_from_config, sync_policy_weights
from grate.training.config import TrainConfig, changed_settings, config_to_container, train_config
from grate.training.held_out import check_held_out, evaluation_env_config, evaluation_maps
from grate.training.logs import make_logger, rewind_csv_logs
from grate.training.loss import WarmStartAnchor, loss_from_config, make_optimisers, make_target_updater, min_q_spread

__all__ = ["Counters", "Trainer", "train"]

logger = logging.getLogger(__name__)

Callback = Callable[["Trainer", str], None]
"""``callback(trainer, event)``, called after each ``"batch"``, ``"eval"`` and ``"checkpoint"``."""

_EVAL_METRICS = (
    "success_rate",
    "distance_mean",
    "distance_std",
    "distance_median",
    "distance_success_mean",
    "steps_mean",
    "explored_mean",
    "time_mean_s",
    "velocity_mean_mps",
)


@dataclasses.dataclass
class Counters:
    """Progress of a run (saved in checkpoints).

    Attributes:
        frames: env steps collected for SAC (all workers), warm-start frames excluded.
        updates: SAC gradient steps.
        episodes: episodes finished during SAC collection.
        batches: collected batches.
        bc_frames, bc_steps: frames and gradient steps of the warm start (done when > 0 or
            the stage is disabled).
        bc_done: the warm start has finished.
        critic_pretrain_done: the critics' Monte-Carlo pretraining has run (its frames count
            in ``frames``).
        pending_updates: updates owed to finished episodes but not run yet (the buffer was
            smaller than a batch).
        last_eval_frames, last_checkpoint_frames: frames at the last evaluation / checkpoint.
        resumes: how many times the run was resumed.
        wall_time_s: training time summed over the run and its resumptions.
    """

    frames: int = 0
    updates: int = 0
    episodes: int = 0
    batches: int = 0
    bc_frames: int = 0
    bc_steps: int = 0
    bc_done: bool = False
    critic_pretrain_done: bool = False
    pending_updates: int = 0
    last_eval_frames: int = -1
    last_checkpoint_frames: int = -1
    resumes: int = 0
    wall_time_s: float = 0.0


class _StopRequest:
    """While entered (in the main thread): the first SIGINT sets :attr:`requested`, the run
    stops at its next check; a second one raises ``KeyboardInterrupt``."""

    def __init__(self) -> None:
        self.requested = False
        self._previous: Any = None

    def __enter__(self) -> _StopRequest:
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handle)
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None

    def _handle(self, signum: int, frame: Any) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        logger.warning("interrupt: stopping after the current batch with a checkpoint (interrupt again to stop now)")

    @contextlib.contextmanager
    def children_ignore(self) -> Iterator[None]:
        """Processes started inside inherit an ignored SIGINT (Python keeps it ignored), so a
        terminal's Ctrl-C reaches only this process and stops the run cleanly."""
        if self._previous is None:
            yield
            return
        handler = signal.signal(signal.SIGINT, signal.SIG_IGN)
        try:
            yield
        finally:
            signal.signal(signal.SIGINT, handler)


def _segment_seed(seed: int, frames: int, stage: int = 0) -> int:
    """Env seed of a collection segment, derived from the run seed, the stage (0: SAC, 1: the
    warm start) and the frame counter at the segment's start."""
    return int(np.random.SeedSequence([int(seed), int(stage), int(frames)]).generate_state(1)[0]) // 2


class Trainer:
    """Discrete SAC on :class:`~grate.envs.ExplorationEnv` (see the module docstring).

    Args:
        config: a :class:`~grate.training.config.TrainConfig` (or anything
            :func:`~grate.training.config.train_config` accepts).
        out_dir: run folder (default: ``config.out_dir``).
        callbacks: called as ``callback(trainer, event)`` after each processed batch
            (``"batch"``), evaluation (``"eval"``) and checkpoint (``"checkpoint"``).

    Attributes:
        actor, critic: the networks (the critic is the template of the loss's copies).
        loss: the :class:`~torchrl.objectives.DiscreteSACLoss`.
        target_updater: the :class:`~torchrl.objectives.HardUpdate`.
        optimisers: ``{"actor", "critic", "alpha"}``.
        buffer: the replay buffer.
        counters: a :class:`Counters`.
        eval_history: one dict per evaluation.

    Examples:
        >>> from grate.training import Trainer, train_config
        >>> trainer = Trainer(train_config(out_dir="runs/demo"))  # doctest: +SKIP
        >>> trainer.run()  # doctest: +SKIP
    """

    def __init__(self, config: Any, out_dir: str | os.PathLike | None = None, *,
                 callbacks: Sequence[Callback] = ()) -> None:
        from grate.modules import make_actor, make_critic

        self.config: TrainConfig = train_config(config)
        cfg = self.config
        out = out_dir if out_dir is not None else cfg.out_dir
        if out is None:
            raise ValueError("the trainer needs an output folder: set out_dir=PATH")
        self.out_dir = Path(out)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.checkpoint_dir = self.out_dir / "checkpoints"
        self.callbacks = list(callbacks)
        self.device = torch.device(cfg.device)
        if cfg.threads is not None:
            torch.set_num_threads(int(cfg.threads))
        self._initial_threads = torch.get_num_threads()
        check_held_out(cfg.env, cfg.eval)

        self._seed_everything(cfg.seed)
        self.actor = make_actor(cfg.model).to(self.device)
        self.critic = make_critic(cfg.model).to(self.device)
        # Collection runs on CPU; with a CPU learner it uses the actor itself.
        self.collect_actor = self.actor if self.device.type == "cpu" else copy.deepcopy(self.actor).cpu()
        algo = cfg.algorithm
        self.loss = loss_from_config(self.actor, self.critic, algo, num_actions=cfg.env.layout.k).to(self.device)
        self.target_updater = make_target_updater(self.loss, algo.target_update_interval)
        self.optimisers = make_optimisers(
            self.loss, lr_actor=algo.lr_actor, lr_critic=algo.lr_critic, lr_alpha=algo.lr_alpha
        )
        generator = torch.Generator().manual_seed(int(cfg.seed) + 1)  # saved with the buffer
        rb = cfg.replay_buffer
        self.buffer = make_replay_buffer(
            rb.size,
            batch_size=algo.batch_size,
            storage=rb.storage,
            scratch_dir=rb.scratch_dir,
            compact=rb.compact,
            generator=generator,
        )
        self.policy = CollectionPolicy(self.collect_actor)
        # With workers=0 the envs live in this process: leave its thread settings alone.
        in_process = cfg.collector.workers == 0 and cfg.collector.backend == "local"
        worker_threads = None if in_process else cfg.collector.worker_threads
        self.env_factory = EnvFactory(cfg.env, threads=worker_threads)
        self.counters = Counters(bc_done=not algo.bc.enabled)
        self.anchor = WarmStartAnchor(algo.bc.anchor_weight, algo.bc.anchor_updates)
        if algo.bc.anchor_weight > 0 and not algo.bc.enabled:
            logger.warning("algorithm.bc.anchor_weight > 0 has no effect without the warm start (algorithm.bc.enabled)")
        self.eval_history: list[dict[str, Any]] = []
        self.best_eval: dict[str, Any] | None = None
        self._logger = None
        self._bar = None
        self._collector = None
        self._segment_start = time.perf_counter()
        self._wall_offset = 0.0
        self._stop = _StopRequest()

    # ------------------------------------------------------------------ set-up helpers
    @staticmethod
    def _seed_everything(seed: int) -> None:
        random.seed(seed)
        np.random.seed(seed % 2**32)
        torch.manual_seed(seed)

    @property
    def logger(self):
        """The TorchRL logger (created on first use in ``out_dir/logs``)."""
        if self._logger is None:
            self._logger = make_logger(self.config.logger.backend, self.config.logger.exp_name, self.out_dir / "logs")
        return self._logger

    def log(self, name: str, value: float, step: int | None = None) -> None:
        """Log scalar ``name`` at ``step`` (default: the frame counter)."""
        if value is None or (isinstance(value, float) and math.isnan(value)):
            return
        self.logger.log_scalar(name, float(value), step=self.counters.frames if step is None else int(step))

    def _emit(self, event: str) -> None:
        for callback in self.callbacks:
            callback(self, event)

    # ---------------------------------------------------------------------- the run
    def _refuse_to_overwrite(self) -> None:
        """A fresh run into a folder holding another run's files would overwrite its policies
        and append to its logs."""
        found = [name for name in ("policy.pt", "policy_best.pt", "train_summary.json", "checkpoints", "logs")
                 if (self.out_dir / name).exists()
                 and not ((self.out_dir / name).is_dir() and not any((self.out_dir / name).iterdir()))]
        if found:
            raise FileExistsError(
                f"out_dir={self.out_dir} already holds a training run ({', '.join(found)}); continue it with "
                "resume=true, or choose another out_dir (or delete the folder) to start afresh"
            )

    def run(self) -> dict[str, Any]:
        """Train until ``total_frames`` (resuming first if configured); returns a summary.

        Raises:
            FileExistsError: ``out_dir`` already holds a run and ``resume`` is not set.
        """
        cfg = self.config
        if not cfg.resume:
            self._refuse_to_overwrite()
        with self._stop:
            return self._run()

    def _run(self) -> dict[str, Any]:
        cfg = self.config
        path = ckpt.latest_checkpoint(self.checkpoint_dir) if cfg.resume else None
        if cfg.resume and path is None and cfg.init_from is None:
            logger.warning("resume=true but %s holds no checkpoint; starting from scratch", self.checkpoint_dir)
        initialising = path is None and cfg.init_from is not None
        if initialising:
            path = Path(cfg.init_from)
            logger.info("initialising from %s", path)
        if path is not None:
            self.restore(path, widen=initialising)
        if (initialising and cfg.algorithm.bc.anchor_weight > 0 and self.anchor.reference is None
                and self.counters.bc_done and not cfg.algorithm.bc.rerun):
            # A state from another run: its actor is the policy the anchor keeps SAC near.
            self.anchor.set_reference(self.actor)
            logger.info("warm-start anchor: the actor of %s is the reference", path)
        if initialising and cfg.algorithm.bc.enabled and cfg.algorithm.bc.rerun:
            self.counters.bc_done = False
            self.counters.last_eval_frames = -1  # score the actor the rerun leaves
        self._segment_start = time.perf_counter()
        try:
            if not self.counters.bc_done:
                if cfg.eval.at_start and cfg.eval.untrained and self.counters.bc_frames == 0:
                    self.evaluate(before_warm_start=True)
                self.warm_start()
                if cfg.algorithm.bc.enabled:  # a milestone: a resumed run never repeats the warm start
                    self.save()
            if not self.counters.critic_pretrain_done and cfg.algorithm.critic_pretrain.frames > 0:
                self.pretrain_critics()
                self.save()
            if cfg.progress:
                from tqdm.auto import tqdm

                self._bar = tqdm(total=cfg.total_frames, initial=min(self.counters.frames, cfg.total_frames),
                                 unit="frame", dynamic_ncols=True, desc="train")
            if cfg.eval.at_start and self.counters.last_eval_frames < 0:
                self.evaluate()
            if self.counters.frames < cfg.total_frames and not self._stop.requested:
                self._train_loop()
            stopped = self._stop.requested
            if cfg.eval.at_end and not stopped and self.counters.last_eval_frames != self.counters.frames:
                self.evaluate()
            if (cfg.checkpoint.at_end or stopped) and self.counters.last_checkpoint_frames != self.counters.frames:
                self.save()
            self.export_policy(self.out_dir / "policy.pt")
        finally:
            self._close()
        summary = self.summary()
        summary["interrupted"] = stopped
        latest = ckpt.latest_checkpoint(self.checkpoint_dir)
        summary["checkpoint"] = None if latest is None else str(latest)
        (self.out_dir / "train_summary.json").write_text(json.dumps(summary, indent=2))
        logger.info("training finished: %s", json.dumps(summary["counters"]))
        return summary

    def _restore_threads(self) -> None:
        # A multi-process collector's shutdown raises this process's torch thread count by
        # its worker count; put the configured learner threads back.
        torch.set_num_threads(self._initial_threads)

    def _close(self) -> None:
        if self._collector is not None:
            try:
                self._collector.shutdown()
            finally:
                self._collector = None
                self._restore_threads()
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        self.counters.wall_time_s = self._wall_time()
        self._wall_offset = self.counters.wall_time_s
        self._segment_start = time.perf_counter()

    def _wall_time(self) -> float:
        return self._wall_offset + time.perf_counter() - self._segment_start

    def summary(self) -> dict[str, Any]:
        """Counters, the last and best evaluation, and storage figures."""
        return {
            "counters": dataclasses.asdict(self.counters),
            "last_eval": self.eval_history[-1] if self.eval_history else None,
            "best_eval": self.best_eval,
            "buffer_size": len(self.buffer),
            "bytes_per_transition": stored_bytes_per_transition(self.buffer),
            "out_dir": str(self.out_dir),
        }

    def warm_start(self) -> None:
        """The behaviour-cloning stage (:func:`grate.training.imitation.warm_start`)."""
        from grate.training.imitation import warm_start

        cfg = self.config
        bar = None
        if cfg.progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=cfg.algorithm.bc.frames, unit="frame", dynamic_ncols=True, desc="warm start",
                       leave=False)
        # A rerun (algorithm.bc.rerun) continues the frame axis and draws other maps.
        offset = self.counters.bc_frames
        # An interrupt ends the stage early and keeps what it labelled (a rerun can refit on
        # it: algorithm.bc.save_dataset / datasets); the run then stops with a checkpoint.
        result = warm_start(
            self.actor,
            self.env_factory,
            cfg.algorithm.bc,
            collector=cfg.collector,
            layout=cfg.env.layout,
            seed=_segment_seed(cfg.seed, offset, stage=1),
            log=lambda name, value, step: self.log(name, value, offset + step),
            replay_buffer=self.buffer,
            collect_actor=None if self.collect_actor is self.actor else self.collect_actor,
            progress=bar,
            generator=torch.Generator().manual_seed(int(cfg.seed) + 2 + offset),
            on_round=self._export_round_policy if cfg.eval.keep_policies else None,
            stop=lambda: self._stop.requested,
            start_workers=self._stop.children_ignore,
        )
        if bar is not None:
            bar.close()
        self._restore_threads()
        self.counters.bc_frames += result.frames
        self.counters.bc_steps += result.steps
        self.counters.bc_done = True
        if result.states is not None:
            from grate.training.imitation import save_labelled_states
            from grate.training.label_store import export_label_file

            path = save_labelled_states(result.states, self.out_dir / "bc_datasets" / f"{self.counters.bc_frames:010d}")
            logger.info("labelled states: %d in %s", result.states.numel(), path)
            # The same labels as a few bytes a state, replayable from the repository alone.
            bc = cfg.algorithm.bc
            teacher = {"planner": bc.planner, "options": dict(bc.planner_options), "target": bc.target}
            try:
                label_file = export_label_file(result.states, self.env_factory.config, path.with_suffix(".npz"),
                                               teacher)
                logger.info("label file: %s", label_file)
            except (KeyError, RuntimeError, ValueError) as error:  # the stage's actor and states are kept
                logger.error("no label file written: %s", error)
        if cfg.algorithm.bc.anchor_weight > 0:
            self.anchor.set_reference(self.actor)
        logger.info("warm start done: %d frames, %d steps, loss %.3f, accuracy %.2f, %.0fs",
                    result.frames, result.steps, result.loss, result.accuracy, result.wall_time_s)

    def pretrain_critics(self) -> None:
        """The critics' Monte-Carlo stage (:mod:`grate.training.critic_pretraining`): collect
        ``algorithm.critic_pretrain.frames`` frames with the sampling actor into the replay
        buffer, then regress the critics on the returns-to-go of the episodes that terminated."""
        from grate.training.critic_pretraining import pretrain_critics, returns_to_go

        cfg = self.config
        pre = cfg.algorithm.critic_pretrain
        start = time.perf_counter()
        self.policy.random_prob.fill_(0.0)
        with self._stop.children_ignore():
            collector = self._make_collector()
            self._sync_weights()
        batches, collected = [], 0
        try:
            for data in collector:
                data = data.reshape(-1)
                self.buffer.extend(data)
                batches.append(data)
                collected += data.numel()
                self.counters.episodes += int(data.get(("next", keys.DONE)).sum())
                if collected >= pre.frames or self._stop.requested:
                    break
        finally:
            collector.shutdown()
            self._restore_threads()
        self.counters.frames += collected
        self.counters.batches += len(batches)
        if self._stop.requested:  # the frames stay in the buffer; a resumed run collects afresh
            return
        episodes = returns_to_go(torch.cat(batches), gamma=cfg.algorithm.gamma)
        self.counters.critic_pretrain_done = True
        if episodes.numel() == 0:
            logger.warning("critic pretraining: no episode terminated in %d frames; the critics start untrained "
                           "(raise algorithm.critic_pretrain.frames)", collected)
            return
        result = pretrain_critics(
            self.loss, episodes, steps=pre.steps, batch_size=pre.batch_size, optimiser=self.optimisers["critic"],
            generator=torch.Generator().manual_seed(int(cfg.seed) + 3 + self.counters.frames),
            log=self.log,  # against the stage's gradient steps
        )
        self.log("critic_pretrain/explained_variance", result.explained_variance)
        logger.info("critic pretraining done: %d frames, %d transitions of terminated episodes, %d steps, "
                    "loss %.3f, explained variance %.2f, %.0fs", collected, episodes.numel(), result.steps,
                    result.loss, result.explained_variance, time.perf_counter() - start)

    def _export_round_policy(self, frames: int) -> None:
        """Keep the actor of each warm-start round (``policies/policy_bc_<frames>.pt``, where
        ``frames`` counts every warm-start frame so far) for the learning curve."""
        total = self.counters.bc_frames + frames
        self.export_policy(self.out_dir / "policies" / f"policy_bc_{total:010d}.pt", extra={"bc_frames": total})

    def anchor_weight(self) -> float:
        """Current weight of the warm-start anchor (:class:`~grate.training.loss.WarmStartAnchor`)."""
        return self.anchor.weight(self.counters.updates - self.config.algorithm.critic_warmup_updates)

    def _make_collector(self):
        cfg = self.config
        col = cfg.collector
        seed = _segment_seed(cfg.seed, self.counters.frames)
        logger.info("collector: %s, %d worker(s), %d frames per batch, env seed %d",
                    col.backend, col.workers, col.frames_per_batch, seed)
        return collector_from_config(self.env_factory, self.policy, col, seed=seed)

    def _sync_weights(self) -> None:
        if self.collect_actor is not self.actor:
            self.collect_actor.load_state_dict(self.actor.state_dict())
        if self._collector is not None:
            sync_policy_weights(self._collector, self.policy)

    def _train_loop(self) -> None:
        cfg = self.config
        algo = cfg.algorithm
        warming_up = self._sac_frames() < algo.init_frames
        self.policy.random_prob.fill_(1.0 if warming_up and algo.warmup_policy == "random" else 0.0)
        with self._stop.children_ignore():
            self._collector = self._make_collector()
            self._sync_weights()
            iterator = iter(self._collector)
        while self.counters.frames < cfg.total_frames and not self._stop.requested:
            t0 = time.perf_counter()
            data = next(iterator)
            collect_s = time.perf_counter() - t0
            updates = self.counters.updates
            self._process_batch(data, collect_s)
            changed = self.counters.updates != updates
            if warming_up and self._sac_frames() >= algo.init_frames:
                warming_up, changed = False, True
                self.policy.random_prob.fill_(0.0)
            if changed:
                self._sync_weights()
            self._maybe_evaluate_and_checkpoint()
            self._emit("batch")

    def _sac_frames(self) -> int:
        """Frames towards ``algorithm.init_frames``: SAC frames, plus warm-start frames that went
        into the replay buffer."""
        bc = self.config.algorithm.bc
        return self.counters.frames + (self.counters.bc_frames if bc.fill_replay_buffer else 0)

    def _process_batch(self, data: TensorDictBase, collect_s: float) -> None:
        cfg = self.config
        algo = cfg.algorithm
        data = data.reshape(-1)
        n = data.numel()
        self.buffer.extend(data)
        self.counters.frames += n
        self.counters.batches += 1
        done = data.get(("next", keys.DONE)).reshape(-1)
        finished = int(done.sum())
        self.counters.episodes += finished
        self.log("train/steps_per_s", n / max(collect_s, 1e-9))
        if finished:
            nxt = data.get("next")
            self.log("train/episode_return", nxt.get(keys.EPISODE_REWARD).reshape(-1)[done].mean().item())
            self.log("train/episode_distance", nxt.get(keys.TRAVEL_DISTANCE).reshape(-1)[done].mean().item())
            self.log("train/episode_explored", nxt.get(keys.EXPLORED).reshape(-1)[done].mean().item())
            self.log("train/episode_success", nxt.get(keys.TERMINATED).reshape(-1)[done].float().mean().item())
            self.log("train/episode_steps", nxt.get(keys.EPISODE_STEPS).reshape(-1)[done].float().mean().item())
            self.log("train/episodes", self.counters.episodes)
        if self._sac_frames() >= algo.init_frames:
            self.counters.pending_updates += finished * algo.updates_per_episode
        metrics = None
        if self.counters.pending_updates and len(self.buffer) >= algo.batch_size:
            count = self.counters.pending_updates
            t0 = time.perf_counter()
            metrics = self.update(count)
            self.counters.pending_updates = 0
            self.log("train/updates_per_s", count / max(time.perf_counter() - t0, 1e-9))
            for name, value in metrics.items():
                self.log(f"train/{name}", value)
            self.log("train/updates", self.counters.updates)
        self.log("train/buffer_size", len(self.buffer))
        if self._bar is not None:
            self._bar.update(min(n, max(0, cfg.total_frames - self._bar.n)))
            postfix = {"upd": self.counters.updates, "ep": self.counters.episodes}
            if finished:
                postfix["ret"] = f"{data.get(('next', keys.EPISODE_REWARD)).reshape(-1)[done].mean().item():.1f}"
            if metrics:
                postfix["alpha"] = f"{metrics['alpha']:.3f}"
            self._bar.set_postfix(postfix)

    def update(self, count: int = 1) -> dict[str, float]:
        """Run ``count`` SAC gradient steps; returns the metrics averaged over them."""
        algo = self.config.algorithm
        sums: dict[str, float] = {}
        self.loss.train()
        for _ in range(int(count)):
            batch = self.buffer.sample().to(self.device)
            out = self.loss(batch)
            train_actor = self.counters.updates >= algo.critic_warmup_updates
            total = out["loss_qvalue"] + out["loss_alpha"] + (out["loss_actor"] if train_actor else 0.0)
            anchor = self.anchor_weight() if train_actor else 0.0
            if anchor > 0:
                kl = self.anchor.kl(self.actor, batch)
                total = total + anchor * kl
                sums["anchor_kl"] = sums.get("anchor_kl", 0.0) + float(kl.detach())
                sums["anchor_weight"] = sums.get("anchor_weight", 0.0) + anchor
            for opt in self.optimisers.values():
                opt.zero_grad(set_to_none=True)
            total.backward()
            for name, opt in self.optimisers.items():
                if name == "actor" and not train_actor:
                    continue
                if algo.max_grad_norm is not None:
                    params = [p for group in opt.param_groups for p in group["params"]]
                    torch.nn.utils.clip_grad_norm_(params, algo.max_grad_norm)
                opt.step()
            self.target_updater.step()
            self.counters.updates += 1
            for key in ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy"):
                sums[key] = sums.get(key, 0.0) + float(out[key].detach())
        metrics = {k: v / max(1, int(count)) for k, v in sums.items()}
        if count:
            # Beside alpha: whether the critic separates the moves at all (on the last batch).
            metrics["q_spread"] = min_q_spread(self.loss, batch)
        return metrics

    def _maybe_evaluate_and_checkpoint(self) -> None:
        cfg = self.config
        frames = self.counters.frames
        if cfg.eval.every_frames > 0 and frames - max(self.counters.last_eval_frames, 0) >= cfg.eval.every_frames:
            self.evaluate()
        if (cfg.checkpoint.every_frames > 0
                and frames - max(self.counters.last_checkpoint_frames, 0) >= cfg.checkpoint.every_frames):
            self.save()

    # ------------------------------------------------------------------- evaluation
    def evaluate(self, *, before_warm_start: bool = False) -> dict[str, Any]:
        """Greedy evaluation of the current actor on the held-out maps; logs ``eval/...``.

        With ``before_warm_start`` it scores the untrained actor instead: the entry is marked
        ``"stage": "untrained"`` in the history and logged as ``eval_untrained/...``, and it
        neither counts as the run's last evaluation nor competes for ``policy_best.pt``.
        """
        from grate.evaluation import evaluate_planner, summarise

        cfg = self.config
        actor = copy.deepcopy(self.actor).cpu().eval()
        planner = policy_io.GreedyPolicy(actor, cfg.model)
        maps = evaluation_maps(cfg.env, cfg.eval)
        t0 = time.perf_counter()
        results = evaluate_planner(planner, maps, evaluation_env_config(cfg.env, cfg.eval), workers=cfg.eval.workers)
        summary = summarise(results, planner=cfg.model.name, wall_time_s=time.perf_counter() - t0)
        entry = {"frames": self.counters.frames, "bc_frames": self.counters.bc_frames, "updates": self.counters.updates,
                 "stage": "untrained" if before_warm_start else "training",
                 **{k: summary[k] for k in _EVAL_METRICS if k in summary}}
        self.eval_history.append(entry)
        prefix = "eval_untrained" if before_warm_start else "eval"
        for key in _EVAL_METRICS:
            self.log(f"{prefix}/{key}", summary.get(key))
        logger.info("%s at %d frames: success %.2f, distance %.1f +- %.1f (%d maps, %.0fs)",
                    "eval of the untrained actor" if before_warm_start else "eval", self.counters.frames,
                    summary["success_rate"], summary["distance_mean"], summary["distance_std"], len(results),
                    summary["wall_time_s"])
        if cfg.eval.keep_policies:
            name = "policy_untrained.pt" if before_warm_start else f"policy_{self.counters.frames:010d}.pt"
            self.export_policy(self.out_dir / "policies" / name, extra={"eval": entry})
        if before_warm_start:
            return summary
        self.counters.last_eval_frames = self.counters.frames
        if self._is_best(entry):
            self.best_eval = entry
            self.export_policy(self.out_dir / "policy_best.pt", extra={"eval": entry})
        self._emit("eval")
        return summary

    def _is_best(self, entry: dict[str, Any]) -> bool:
        best = self.best_eval
        if best is None:
            return True
        # Higher success first, then shorter distance.
        return (entry["success_rate"], -entry["distance_mean"]) > (best["success_rate"], -best["distance_mean"])

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """Everything a checkpoint holds except the replay buffer."""
        self.counters.wall_time_s = self._wall_time()
        return {
            "config": config_to_container(self.config),
            "observation_layout": self.config.env.layout.version,
            "model": dataclasses.asdict(self.config.model),
            "loss": self.loss.state_dict(),
            "target_updater": self.target_updater.state_dict(),
            "optimisers": {name: opt.state_dict() for name, opt in self.optimisers.items()},
            "counters": dataclasses.asdict(self.counters),
            "eval_history": list(self.eval_history),
            "best_eval": self.best_eval,
            "rng": {
                "python": random.getstate(),
                "numpy": np.random.get_state(),
                "torch": torch.get_rng_state(),
            },  # the buffer's sampling generator is saved with the buffer

            "collection_policy": {k: v.clone() for k, v in self.policy.named_buffers(recurse=False)},
            "reference_actor": None if self.anchor.reference is None else self.anchor.reference.state_dict(),
        }

    def save(self) -> Path:
        """Write a checkpoint (and the buffer beside it) to ``out_dir/checkpoints``."""
        cfg = self.config
        self.counters.last_checkpoint_frames = self.counters.frames
        path = ckpt.save_checkpoint(
            self.checkpoint_dir,
            self.state_dict(),
            frames=self.counters.frames,
            buffer=self.buffer if cfg.checkpoint.save_buffer and len(self.buffer) else None,
            keep_last=cfg.checkpoint.keep_last,
        )
        self.export_policy(self.out_dir / "policy.pt")
        self._emit("checkpoint")
        return path

    def restore(self, path: str | os.PathLike, *, widen: bool = False) -> None:
        """Load a checkpoint written by :meth:`save` (see "Exact resume" above).

        With ``widen``, a state of observation layout 2 also continues a run on layout 3
        (the belief context): :func:`~grate.training.checkpoint.widen_to_context` gives its
        input layers zero weights on the new columns, so the networks start out computing
        what they computed before.

        Raises:
            CheckpointMismatchError: it was written for another model or observation layout
                (the message names the mismatching config fields and state-dict entries).
        """
        path = Path(path)
        state = ckpt.load_checkpoint(path)
        layout = self.config.env.layout.version
        if (widen and state["observation_layout"] == keys.OBSERVATION_LAYOUT_VERSION
                and layout == keys.CONTEXT_LAYOUT_VERSION):
            state = ckpt.widen_to_context(state, self.optimisers)
            logger.info("%s: layout-2 networks widened to the belief context (zero weights on its columns)", path)
        policy_io.check_observation_layout(state, source=f"checkpoint {path.name}", expected=layout)
        policy_io.check_model_config(state["model"], self.config.model, source=f"checkpoint {path.name}")
        policy_io.check_state_dict(state["loss"], self.loss, source=f"checkpoint {path.name}")
        self.loss.load_state_dict(state["loss"])
        self.target_updater.load_state_dict(state["target_updater"])
        saved_opts = state["optimisers"]
        if set(saved_opts) != set(self.optimisers):
            raise policy_io.CheckpointMismatchError(
                f"checkpoint {path.name} has optimisers {sorted(saved_opts)}, the config {sorted(self.optimisers)} "
                "(algorithm.fixed_alpha differs)"
            )
        for name, opt in self.optimisers.items():
            opt.load_state_dict(saved_opts[name])
        self.counters = Counters(**state["counters"])
        self._wall_offset = self.counters.wall_time_s
        self.eval_history = list(state["eval_history"])
        self.best_eval = state.get("best_eval")
        rng = state["rng"]
        random.setstate(rng["python"])
        np.random.set_state(rng["numpy"])
        torch.set_rng_state(rng["torch"])
        for name, value in state.get("collection_policy", {}).items():
            getattr(self.policy, name).copy_(value)
        if state.get("reference_actor") is not None:
            self.anchor.set_reference(self.actor, state["reference_actor"])
        if state.get("buffer"):
            folder = path.parent / state["buffer"]
            if folder.is_dir():
                self.buffer.loads(folder)
            else:
                logger.warning("the replay buffer of %s (%s) is missing; continuing with an empty buffer",
                               path.name, folder)
        else:
            logger.warning("checkpoint %s holds no replay buffer; continuing with an empty buffer", path.name)
        self.counters.resumes += 1
        if self.config.logger.backend == "csv":
            rewind_csv_logs(self.out_dir / "logs" / self.config.logger.exp_name / "scalars", self.counters.frames)
        changed = changed_settings(state["config"], self.config)
        if changed:
            logger.warning("resuming with changed settings: %s", ", ".join(changed))
        if self.collect_actor is not self.actor:
            self.collect_actor.load_state_dict(self.actor.state_dict())
        logger.info("resumed from %s: %d frames, %d updates, %d episodes, buffer %d", path, self.counters.frames,
                    self.counters.updates, self.counters.episodes, len(self.buffer))

    def export_policy(self, path: str | os.PathLike, extra: dict[str, Any] | None = None) -> Path:
        """Write the policy-only file (:func:`grate.modules.policy_io.export_policy`)."""
        metadata = {
            "frames": self.counters.frames,
            "updates": self.counters.updates,
            "episodes": self.counters.episodes,
            "bc_frames": self.counters.bc_frames,
            "layout": dataclasses.asdict(self.config.env.layout),
            **(extra or {}),
        }
        return policy_io.export_policy(path, self.actor, self.config.model, metadata=metadata)


def train(config: Any = None, out_dir: str | os.PathLike | None = None, **overrides: Any) -> dict[str, Any]:
    """Build a :class:`Trainer` from ``config`` (with top-level ``overrides``) and run it."""
    return Trainer(train_config(config, **overrides), out_dir=out_dir).run()
