"""Training: discrete SAC (TorchRL) with a behaviour-cloning warm start, and checkpoints.

* :mod:`grate.training.config` -- the settings dataclasses (:class:`TrainConfig` and its sections).
* :mod:`grate.training.builders` -- plain-argument factories: env factory, loss, optimisers,
  replay buffer, collector, collection policy.
* :mod:`grate.training.loop` -- :class:`Trainer`: collect, update, evaluate, checkpoint, resume.
* :mod:`grate.training.imitation` -- the DAgger-style warm start.
* :mod:`grate.training.checkpoint` -- checkpoint files (the policy export is
  :mod:`grate.modules.policy_io`).
* :mod:`grate.training.plots` -- learning curves.

The ``grate-train`` and ``grate-plots`` apps live in :mod:`grate.cli`.
"""

from grate.training.builders import (
    CollectionPolicy,
    CompactTransitions,
    EnvFactory,
    default_target_entropy,
    make_collector,
    make_loss,
    make_optimisers,
    make_replay_buffer,
    make_target_updater,
    stored_bytes_per_transition,
    sync_policy_weights,
)
from grate.training.checkpoint import latest_checkpoint, load_checkpoint, save_checkpoint
from grate.training.config import (
    BCConfig,
    CheckpointConfig,
    CollectorConfig,
    EvalConfig,
    LoggerConfig,
    ReplayBufferConfig,
    SACConfig,
    TrainConfig,
    train_config,
)
from grate.training.imitation import bc_loss, warm_start
from grate.training.loop import Counters, Trainer, TrainingInterrupted, train

__all__ = [
    "BCConfig",
    "CheckpointConfig",
    "CollectionPolicy",
    "CollectorConfig",
    "CompactTransitions",
    "Counters",
    "EnvFactory",
    "EvalConfig",
    "LoggerConfig",
    "ReplayBufferConfig",
    "SACConfig",
    "TrainConfig",
    "Trainer",
    "TrainingInterrupted",
    "bc_loss",
    "default_target_entropy",
    "latest_checkpoint",
    "load_checkpoint",
    "make_collector",
    "make_loss",
    "make_optimisers",
    "make_replay_buffer",
    "make_target_updater",
    "save_checkpoint",
    "stored_bytes_per_transition",
    "sync_policy_weights",
    "train",
    "train_config",
    "warm_start",
]
