"""Training: discrete SAC (TorchRL) with a behaviour-cloning warm start, and checkpoints.

* :mod:`grate.training.config` -- the settings dataclasses (:class:`TrainConfig` and its sections).
* :mod:`grate.training.loss` -- the discrete-SAC loss, target updater, optimisers and the
  warm-start anchor.
* :mod:`grate.training.buffer` -- the replay buffer and its compact storage transform.
* :mod:`grate.training.collection` -- the env factory, the collection policy, the collectors.
* :mod:`grate.training.held_out` -- the held-out evaluation maps and env settings.
* :mod:`grate.training.logs` -- the metric logger.
* :mod:`grate.training.trainer` -- :class:`Trainer`: collect, update, evaluate, checkpoint, resume.
* :mod:`grate.training.imitation` -- the DAgger-style warm start.
* :mod:`grate.training.label_store` -- labelled states as replayable episodes (label files).
* :mod:`grate.training.critic_pretraining` -- Monte-Carlo pretraining of the critics before SAC.
* :mod:`grate.training.checkpoint` -- checkpoint files (the policy export is
  :mod:`grate.modules.policy_io`).
* :mod:`grate.training.plots` -- learning curves.
* :mod:`grate.training.map_completion` -- the map-completion network of ``planner=lookahead``
  (states of simulated episodes, labelled by their ground truth).

The ``grate-train``, ``grate-train-completion`` and ``grate-plots`` apps live in :mod:`grate.cli`.
"""

from grate.training.buffer import CompactTransitions, make_replay_buffer, stored_bytes_per_transition
from grate.training.checkpoint import latest_checkpoint, load_checkpoint, save_checkpoint
from grate.training.collection import (
    CollectionPolicy,
    EnvFactory,
    SeededCollector,
    collector_from_config,
    make_collector,
    sync_policy_weights,
)
from grate.training.config import (
    BCConfig,
    CheckpointConfig,
    CollectorConfig,
    CriticPretrainConfig,
    EvalConfig,
    LoggerConfig,
    ReplayBufferConfig,
    SACConfig,
    TrainConfig,
    train_config,
)
from grate.training.critic_pretraining import pretrain_critics, returns_to_go
from grate.training.imitation import bc_loss, warm_start
from grate.training.loss import (
    SharedPassSACLoss,
    WarmStartAnchor,
    default_target_entropy,
    loss_from_config,
    make_loss,
    make_optimisers,
    make_target_updater,
)
from grate.training.map_completion import (
    CompletionStates,
    CompletionTrainingConfig,
    collect_completion_states,
    train_map_completion,
)
from grate.training.trainer import Counters, Trainer, train

__all__ = [
    "BCConfig",
    "CheckpointConfig",
    "CollectionPolicy",
    "CollectorConfig",
    "CompactTransitions",
    "CompletionStates",
    "CompletionTrainingConfig",
    "Counters",
    "CriticPretrainConfig",
    "EnvFactory",
    "EvalConfig",
    "LoggerConfig",
    "ReplayBufferConfig",
    "SACConfig",
    "SeededCollector",
    "SharedPassSACLoss",
    "TrainConfig",
    "Trainer",
    "WarmStartAnchor",
    "bc_loss",
    "collect_completion_states",
    "collector_from_config",
    "default_target_entropy",
    "latest_checkpoint",
    "load_checkpoint",
    "loss_from_config",
    "make_collector",
    "make_loss",
    "make_optimisers",
    "make_replay_buffer",
    "make_target_updater",
    "pretrain_critics",
    "returns_to_go",
    "save_checkpoint",
    "stored_bytes_per_transition",
    "sync_policy_weights",
    "train",
    "train_config",
    "train_map_completion",
    "warm_start",
]
