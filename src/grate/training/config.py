"""Settings of the discrete-SAC trainer, one dataclass per concern.

Each dataclass is mirrored by a YAML group of ``conf/`` (``algorithm/``, ``collector/``,
``replay_buffer/``, ``logger/``), and :class:`TrainConfig` by ``conf/train.yaml``. The
dataclasses are plain: :class:`~grate.training.trainer.Trainer` takes a :class:`TrainConfig`
built in Python just as well as one composed by Hydra (see :func:`train_config`).

The defaults are the paper's: twin Q critics, automatic temperature with target entropy
``0.05 · log K``, ``γ = 1``, batch 128, a 10 000-transition buffer, updates from 2 000
collected steps on, 8 gradient steps per finished episode, Adam at 5e-5 (actor, critic) and
1e-4 (temperature), and a hard target-critic copy every 64 updates.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional

from grate.config import to_dataclass
from grate.envs.exploration_env import ExplorationEnvConfig
from grate.envs.observation import follow_policy_layout

__all__ = [
    "BC_TARGETS",
    "BCConfig",
    "CheckpointConfig",
    "CollectorConfig",
    "CriticPretrainConfig",
    "EvalConfig",
    "LoggerConfig",
    "ReplayBufferConfig",
    "SACConfig",
    "TrainConfig",
    "changed_settings",
    "config_to_container",
    "train_config",
]

#: What the warm start fits (``algorithm.bc.target``): the teacher's slot distribution or its
#: per-slot scores (see :class:`BCConfig`).
BC_TARGETS = ("probs", "scores")

#: ``algorithm.bc.score_unscored`` choices: what the score regression does with slots scored 0.
SCORE_UNSCORED = ("floor", "ignore")


@dataclass
class BCConfig:
    """Behaviour-cloning warm start from a classical planner, DAgger style.

    The stage runs ``rounds`` rounds before SAC. Round ``r`` collects ``frames / rounds``
    env steps in which, at every step, the planner drives with probability
    ``beta_r = beta · (1 - r / rounds)`` and the actor (sampled if ``sample``, else greedy)
    drives otherwise; the planner labels every visited state with its greedy action. Then
    ``steps / rounds`` gradient steps minimise the cross-entropy of the actor's masked logits
    against the labels of everything collected so far. ``beta = 1, rounds = 1`` is plain
    behaviour cloning.

    Args:
        enabled: run the stage.
        planner: registry name of the teacher (:func:`grate.planners.make_planner`).
        planner_options: keyword options of the teacher (e.g. ``{decay: 0.01}``).
        frames: labelled env steps collected over all rounds.
        steps: gradient steps over all rounds.
        rounds: DAgger rounds.
        beta: probability that the planner drives in round 0.
        beta_end: probability that it drives in the last round, linear in between; None:
            ``beta · (1 - r / rounds)``. ``beta = beta_end = 0`` with ``sample = false`` is
            pure DAgger on the greedy actor's own states (where its loops are).
        sample: when the actor drives, sample from its distribution (else argmax).
        batch_size: states per gradient step.
        lr: Adam learning rate of the actor.
        dataset_size: capacity of the labelled-state buffer (oldest states drop out).
        fill_replay_buffer: also put the stage's transitions into the SAC replay buffer
            (they count towards ``algorithm.init_frames``).
        anchor_weight: weight ``w`` of ``KL(π_ref ‖ π)`` added to the SAC actor loss, where
            ``π_ref`` is the actor as the stage left it (frozen; with ``init_from``, the loaded
            actor when it carries no reference of its own); it keeps SAC's early,
            poorly fitted critic from undoing the warm start. 0 disables it.
        anchor_updates: the weight falls linearly from ``anchor_weight`` to 0 over this many
            actor updates (0: it stays constant).
        temperature: the teacher's soft-mode temperature; > 0 trains on its distribution over
            the slots (equally good first hops share the mass), 0 on its greedy slot only.
        target: ``"probs"``: cross-entropy against the teacher's slot distribution;
            ``"scores"``: the actor's logits, centred over the valid slots, regress the
            teacher's per-slot scores ``score_scale · (max(score, score_floor) - 1)``
            (centred too), so the policy ranks every slot as the teacher scores it, not only
            its best one (a teacher that reads the episode and scores each slot, e.g. the
            privileged ``rollout``).
        score_scale: logit units per unit of score (``"scores"`` target).
        score_floor: scores below it count as it: slots that bad need no finer ranking.
        score_unscored: valid slots the teacher scored 0 (not completed, e.g. outside a
            rollout's ``candidates``): ``"floor"`` regresses them to the floor, ``"ignore"``
            leaves them out of the regression (the logits are then centred over the scored
            slots; the reference KL alone holds the others).
        reference_weight: weight of ``KL(π_ref ‖ π)`` added to the stage's loss, ``π_ref`` the
            actor as the stage found it (frozen): it keeps a fine-tune near a trained actor
            where the new labels carry little information. 0 disables it.
        fit_min_explored: fit the labels of the states whose explored fraction (the env's
            ``explored``: the share of the ground truth's free pixels seen) is at least this;
            the other states stay in the dataset for the reference KL (``reference_weight``)
            alone, so a teacher that is better only late in an episode teaches only there.
            0: every state. Datasets must then keep that fraction: label files (``.npz``)
            replay it; a saved folder keeps it only when its stage ran with this option.
        augment: train on random reflections of the robot-centred coordinates (``dx`` and/or
            ``dy`` negated, or the two swapped): the exploration problem has these symmetries
            and the labels do not change under them.
        heldout_maps: generated maps (seeds from ``heldout_seed``) whose teacher-driven states
            score ``bc/heldout_accuracy`` after every round (0: none).
        heldout_seed: seed of the first held-out map.
        rerun: run the stage even when the state loaded by ``init_from`` has finished one
            (more DAgger rounds from a trained actor; the labelled-state buffer starts empty).
        save_dataset: write every labelled state the stage fitted on to
            ``out_dir/bc_datasets/<warm-start frames>`` (a memory-mapped TensorDict).
        datasets: folders written by ``save_dataset`` whose states join the stage's dataset
            before it collects; with ``frames = 0`` the stage fits on them alone.
    """

    enabled: bool = False
    planner: str = "utility"
    planner_options: Dict[str, Any] = field(default_factory=dict)
    frames: int = 4000
    steps: int = 600
    rounds: int = 4
    beta: float = 1.0
    beta_end: Optional[float] = None
    sample: bool = True
    batch_size: int = 64
    lr: float = 3e-4
    dataset_size: int = 20000
    fill_replay_buffer: bool = True
    anchor_weight: float = 0.0
    anchor_updates: int = 0
    temperature: float = 0.0
    target: str = "probs"
    score_scale: float = 30.0
    score_floor: float = 0.8
    score_unscored: str = "floor"
    reference_weight: float = 0.0
    fit_min_explored: float = 0.0
    augment: bool = False
    heldout_maps: int = 0
    heldout_seed: int = 1_500_000_000
    rerun: bool = False
    save_dataset: bool = False
    datasets: List[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.frames < 0 or (self.frames == 0 and not self.datasets):
            raise ValueError(f"algorithm.bc.frames must be > 0, or 0 with algorithm.bc.datasets to fit on, got "
                             f"{self.frames}")
        if self.temperature < 0 or self.heldout_maps < 0:
            raise ValueError("algorithm.bc.temperature and algorithm.bc.heldout_maps must be >= 0, got "
                             f"{self.temperature} and {self.heldout_maps}")
        if self.rounds < 1:
            raise ValueError(f"algorithm.bc.rounds must be >= 1, got {self.rounds}")
        if self.target not in BC_TARGETS:
            raise ValueError(f"algorithm.bc.target must be one of {BC_TARGETS}, got {self.target!r}")
        if self.score_unscored not in SCORE_UNSCORED:
            raise ValueError(f"algorithm.bc.score_unscored must be one of {SCORE_UNSCORED}, "
                             f"got {self.score_unscored!r}")
        if not (self.score_scale > 0 and 0.0 <= self.score_floor < 1.0 and self.reference_weight >= 0):
            raise ValueError("algorithm.bc.score_scale must be > 0, algorithm.bc.score_floor in [0, 1) and "
                             f"algorithm.bc.reference_weight >= 0, got {self.score_scale}, {self.score_floor} "
                             f"and {self.reference_weight}")
        if not 0.0 <= self.fit_min_explored < 1.0:
            raise ValueError(f"algorithm.bc.fit_min_explored must lie in [0, 1), got {self.fit_min_explored!r}")
        if self.anchor_weight < 0 or self.anchor_updates < 0:
            raise ValueError("algorithm.bc.anchor_weight and algorithm.bc.anchor_updates must be >= 0, got "
                             f"{self.anchor_weight} and {self.anchor_updates}")
        if not 0.0 <= self.beta <= 1.0:
            raise ValueError(f"algorithm.bc.beta must lie in [0, 1], got {self.beta}")
        if self.beta_end is not None and not 0.0 <= self.beta_end <= 1.0:
            raise ValueError(f"algorithm.bc.beta_end must lie in [0, 1] or be null, got {self.beta_end}")

    def round_beta(self, index: int) -> float:
        """Probability that the planner drives in round ``index`` (0-based)."""
        if self.beta_end is None:
            return self.beta * (1.0 - index / self.rounds)
        if self.rounds == 1:
            return self.beta
        return self.beta + (self.beta_end - self.beta) * index / (self.rounds - 1)


@dataclass
class CriticPretrainConfig:
    """Monte-Carlo pretraining of the critics before the SAC loop
    (:mod:`grate.training.critic_pretraining`).

    ``frames`` env steps are collected with the sampling actor (they also go into the replay
    buffer and count as SAC frames); every transition of an episode that terminated among them
    is labelled with its return-to-go, and ``steps`` gradient steps of the critic optimiser
    regress each critic's ``Q(s, a)`` on it before the target critics are copied.

    Args:
        frames: env steps to collect (0 disables the stage).
        steps: gradient steps.
        batch_size: transitions per step.
    """

    frames: int = 0
    steps: int = 2000
    batch_size: int = 64

    def __post_init__(self) -> None:
        for name in ("frames", "steps"):
            if getattr(self, name) < 0:
                raise ValueError(f"algorithm.critic_pretrain.{name} must be >= 0, got {getattr(self, name)}")
        if self.batch_size < 1:
            raise ValueError(f"algorithm.critic_pretrain.batch_size must be >= 1, got {self.batch_size}")


@dataclass
class SACConfig:
    """Discrete soft actor-critic (:class:`torchrl.objectives.DiscreteSACLoss`) and its schedule.

    Args:
        name: label of the preset.
        gamma: discount.
        num_qvalue_nets: critics (2: twin Q with the minimum as target).
        target_entropy_weight: target entropy is ``target_entropy_weight · log K``.
        target_entropy: explicit target entropy (overrides the weight when set).
        alpha_init: initial temperature.
        fixed_alpha: keep the temperature at ``alpha_init``.
        loss_function: critic regression loss, ``"l2"``, ``"smooth_l1"`` or ``"l1"``.
        batch_size: transitions per gradient step.
        init_frames: collected frames (all workers) before the first update.
        updates_per_episode: gradient steps per episode finished after ``init_frames``.
        target_update_interval: updates between hard copies of the critics into the targets.
        lr_actor, lr_critic, lr_alpha: Adam learning rates of the three optimisers.
        max_grad_norm: clip each optimiser's gradient norm (None: no clipping).
        warmup_policy: who acts before ``init_frames``: ``"actor"`` (the current actor,
            sampled; SAC-paper style) or ``"random"`` (uniform over the valid slots).
        critic_warmup_updates: the first updates train the critics and the temperature but not
            the actor (useful after a behaviour-cloning warm start, so a random critic does not
            undo it).
        critic_pretrain: Monte-Carlo pretraining of the critics, after the warm start and
            before the first SAC update.
        bc: the behaviour-cloning warm start.
    """

    name: str = "sac"
    gamma: float = 1.0
    num_qvalue_nets: int = 2
    target_entropy_weight: float = 0.05
    target_entropy: Optional[float] = None
    alpha_init: float = 1.0
    fixed_alpha: bool = False
    loss_function: str = "l2"
    batch_size: int = 128
    init_frames: int = 2000
    updates_per_episode: int = 8
    target_update_interval: int = 64
    lr_actor: float = 5e-5
    lr_critic: float = 5e-5
    lr_alpha: float = 1e-4
    max_grad_norm: Optional[float] = None
    warmup_policy: str = "actor"
    critic_warmup_updates: int = 0
    critic_pretrain: CriticPretrainConfig = field(default_factory=CriticPretrainConfig)
    bc: BCConfig = field(default_factory=BCConfig)

    def __post_init__(self) -> None:
        if self.warmup_policy not in ("actor", "random"):
            raise ValueError(f"algorithm.warmup_policy must be 'actor' or 'random', got {self.warmup_policy!r}")
        if self.loss_function not in ("l2", "smooth_l1", "l1"):
            raise ValueError(f"algorithm.loss_function must be 'l2', 'smooth_l1' or 'l1', got {self.loss_function!r}")
        for name in ("batch_size", "target_update_interval", "num_qvalue_nets"):
            if getattr(self, name) < 1:
                raise ValueError(f"algorithm.{name} must be >= 1, got {getattr(self, name)}")


@dataclass
class CollectorConfig:
    """Where and how transitions are collected.

    Args:
        name: label of the preset.
        backend: ``"local"`` (:class:`torchrl.collectors.MultiSyncCollector` over ``workers``
            processes; ``workers = 0``: a single-process :class:`torchrl.collectors.Collector`)
            or ``"ray"`` (:class:`torchrl.collectors.distributed.RayCollector`, needs the
            ``grate[ray]`` extra).
        workers: env worker processes (Ray: remote collectors).
        frames_per_batch: frames per collected batch, summed over the workers.
        worker_threads: torch threads in each worker.
        address: Ray cluster to join (e.g. ``"auto"`` or ``"ray://host:10001"``); None starts
            a local Ray instance.
        num_cpus: CPUs of the local Ray instance (None: ``workers · cpus_per_worker``).
        cpus_per_worker: Ray CPUs reserved per remote collector.
        memory_per_worker: Ray memory reserved per remote collector, in bytes (None: none).
    """

    name: str = "local"
    backend: str = "local"
    workers: int = 2
    frames_per_batch: int = 64
    worker_threads: int = 1
    address: Optional[str] = None
    num_cpus: Optional[int] = None
    cpus_per_worker: float = 1.0
    memory_per_worker: Optional[int] = None

    def __post_init__(self) -> None:
        if self.backend not in ("local", "ray"):
            raise ValueError(f"collector.backend must be 'local' or 'ray', got {self.backend!r}")
        if self.workers < 0 or (self.backend == "ray" and self.workers < 1):
            raise ValueError(f"collector.workers must be >= 0 (>= 1 with Ray), got {self.workers}")
        if self.frames_per_batch < max(1, self.workers):
            raise ValueError(
                f"collector.frames_per_batch={self.frames_per_batch} must be at least collector.workers={self.workers}"
            )


@dataclass
class ReplayBufferConfig:
    """The SAC replay buffer (:class:`torchrl.data.TensorDictReplayBuffer`).

    Args:
        name: label of the preset.
        size: capacity in transitions.
        storage: ``"tensor"`` (:class:`~torchrl.data.LazyTensorStorage`, in RAM) or
            ``"memmap"`` (:class:`~torchrl.data.LazyMemmapStorage`, memory-mapped files).
        scratch_dir: folder of the memory-mapped files (None: a temporary folder).
        compact: store only the entries the networks read, and ``edge_mask`` not at all
            (it is rebuilt from ``neighbours`` when sampling); see
            :class:`~grate.training.buffer.CompactTransitions`.
    """

    name: str = "tensor"
    size: int = 10000
    storage: str = "tensor"
    scratch_dir: Optional[str] = None
    compact: bool = True

    def __post_init__(self) -> None:
        if self.storage not in ("tensor", "memmap"):
            raise ValueError(f"replay_buffer.storage must be 'tensor' or 'memmap', got {self.storage!r}")
        if self.size < 1:
            raise ValueError(f"replay_buffer.size must be >= 1, got {self.size}")


@dataclass
class LoggerConfig:
    """Metric logging through a TorchRL logger.

    Args:
        name: label of the preset.
        backend: ``"csv"`` (:class:`torchrl.record.loggers.CSVLogger`) or ``"tensorboard"``
            (:class:`torchrl.record.loggers.TensorboardLogger`, needs ``grate[tensorboard]``).
        exp_name: experiment name (the logger's sub-folder of ``out_dir/logs``).
    """

    name: str = "csv"
    backend: str = "csv"
    exp_name: str = "grate"

    def __post_init__(self) -> None:
        if self.backend not in ("csv", "tensorboard"):
            raise ValueError(f"logger.backend must be 'csv' or 'tensorboard', got {self.backend!r}")


@dataclass
class EvalConfig:
    """Periodic greedy evaluation through :func:`grate.evaluation.evaluate_planner`.

    The maps are held out: generated maps with seeds ``[map_seed, map_seed + map_count)``,
    which must not overlap the training maps (checked), or the first ``map_count`` PNGs of
    ``map_dir``.

    Args:
        every_frames: evaluate each time this many more frames have been collected (0: never
            during training).
        map_count: evaluation maps.
        map_seed: seed of the first generated evaluation map.
        map_dir: folder of PNG evaluation maps (None: generated maps of the env's size).
        done_rule: the env's done rule during evaluation (the benchmark's ``"coverage"``).
        max_steps: episode cap (None: the env's).
        workers: evaluation processes (1: in the training process).
        at_start: also evaluate before the first SAC update (after the warm start), and the
            untrained actor before the warm start (unless ``untrained`` is false).
        untrained: with ``at_start``, score the untrained actor too (it runs every episode to
            the step cap, so it is the slowest evaluation of a run).
        at_end: evaluate when training ends.
        keep_policies: also export the evaluated actor of every evaluation to
            ``out_dir/policies/policy_<frames>.pt`` (for re-evaluating the learning curve
            later, e.g. on the benchmark maps with a ``grate-eval -m`` sweep).
    """

    every_frames: int = 20000
    map_count: int = 20
    map_seed: int = 1_000_000_000
    map_dir: Optional[str] = None
    done_rule: str = "coverage"
    max_steps: Optional[int] = None
    workers: int = 1
    at_start: bool = False
    untrained: bool = True
    at_end: bool = True
    keep_policies: bool = False


@dataclass
class CheckpointConfig:
    """Checkpoints in ``out_dir/checkpoints``.

    Args:
        every_frames: checkpoint each time this many more frames have been collected
            (0: only at the end).
        keep_last: checkpoints kept (older ones are deleted).
        save_buffer: save the replay buffer beside the newest checkpoint (needed to resume
            exactly; only the newest checkpoint keeps its buffer).
        at_end: checkpoint when training ends.
    """

    every_frames: int = 20000
    keep_last: int = 3
    save_buffer: bool = True
    at_end: bool = True


@dataclass
class TrainConfig:
    """Everything a training run needs (mirrored by ``conf/train.yaml``).

    Args:
        env: the training env (:class:`~grate.envs.ExplorationEnvConfig`); the default done
            rule is the training rule ``sim.done_rule="frontier"``.
        model: actor and critic architecture (a :class:`~grate.modules.ModelConfig`, a preset
            name or a mapping; see :func:`grate.modules.model_config`).
        algorithm: SAC settings and the warm start.
        collector, replay_buffer, logger, eval, checkpoint: see their classes.
        total_frames: frames to collect (all workers); the run stops after the batch that
            reaches it.
        seed: seed of everything (networks, envs, sampling).
        out_dir: run folder (checkpoints, logs, ``policy.pt``).
        resume: continue from the newest checkpoint in ``out_dir/checkpoints``.
        init_from: a checkpoint file to continue from when ``out_dir`` holds none (for
            example the compact training state committed with the repository): networks,
            targets, temperature, optimisers and counters; the replay buffer starts empty
            and refills.
        device: device of the learner (networks, loss); collection runs on CPU.
        threads: torch threads of the learner (None: torch's default).
        progress: show a tqdm bar.
        run_name: label of the run (the experiment presets set it).
    """

    env: ExplorationEnvConfig = field(default_factory=ExplorationEnvConfig)
    model: Any = "grate"
    algorithm: SACConfig = field(default_factory=SACConfig)
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    replay_buffer: ReplayBufferConfig = field(default_factory=ReplayBufferConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)
    total_frames: int = 1_500_000
    seed: int = 0
    out_dir: Optional[str] = None
    resume: bool = False
    init_from: Optional[str] = None
    device: str = "cpu"
    threads: Optional[int] = None
    progress: bool = True
    run_name: str = "default"


def _build(cls: type, values: Any) -> Any:
    """Dataclass ``cls`` from ``values`` (a mapping, or already an instance); nested too."""
    if dataclasses.is_dataclass(values) and not isinstance(values, type):
        return values
    if not isinstance(values, Mapping) and hasattr(values, "items"):
        values = dict(values.items())
    return to_dataclass(cls, values)


def train_config(cfg: Any = None, **overrides: Any) -> TrainConfig:
    """Normalise a training config.

    Args:
        cfg: a :class:`TrainConfig`, a mapping with its fields (e.g. ``conf/train.yaml``
            composed and turned into containers), or None for the defaults.
        **overrides: top-level fields to replace (e.g. ``out_dir="runs/a"``).

    Returns:
        A :class:`TrainConfig` whose sections are dataclasses (``model`` a
        :class:`~grate.modules.ModelConfig`).
    """
    from grate.modules import model_config
    from grate.modules.policy_io import model_layout_version

    if cfg is None:
        cfg = TrainConfig()
    if not isinstance(cfg, TrainConfig):
        values = dict(cfg)
        hints = {f.name: f for f in dataclasses.fields(TrainConfig)}
        unknown = sorted(set(values) - set(hints))
        if unknown:
            raise ValueError(f"unknown training config key(s) {unknown}; valid keys: {sorted(hints)}")
        kwargs = {}
        sections = {
            "env": ExplorationEnvConfig,
            "algorithm": SACConfig,
            "collector": CollectorConfig,
            "replay_buffer": ReplayBufferConfig,
            "logger": LoggerConfig,
            "eval": EvalConfig,
            "checkpoint": CheckpointConfig,
        }
        for name, value in values.items():
            kwargs[name] = _build(sections[name], value) if name in sections else value
        cfg = TrainConfig(**kwargs)
    if overrides:
        cfg = dataclasses.replace(cfg, **overrides)
    model = model_config(cfg.model)
    # The model's input width fixes the observation layout it reads (6: 2, 10: 3).
    try:
        version = model_layout_version(model)
    except ValueError as error:
        raise ValueError(f"model.node_dim: {error}") from None
    layout = follow_policy_layout(cfg.env.layout, version, source=f"model.node_dim={model.node_dim}")
    return dataclasses.replace(cfg, model=model, env=dataclasses.replace(cfg.env, layout=layout))


def config_to_container(cfg: TrainConfig) -> dict[str, Any]:
    """The config as plain JSON-able containers (dataclasses to dicts)."""
    return json.loads(json.dumps(dataclasses.asdict(cfg), default=str))


def _flatten(tree: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(tree, dict):
        out: dict[str, Any] = {}
        for key, value in tree.items():
            out.update(_flatten(value, f"{prefix}{key}."))
        return out
    return {prefix[:-1]: tree}


def changed_settings(saved: Mapping[str, Any], current: TrainConfig,
                     ignore: tuple[str, ...] = ("resume", "out_dir", "init_from")) -> list[str]:
    """Dotted names of the settings of ``current`` that differ from ``saved`` (a
    :func:`config_to_container` of an earlier config), except those in ``ignore``.

    A setting ``saved`` lacks (it was written before the setting existed, and ran as its
    default) counts as changed only where ``current`` sets it to something else."""
    old, new = _flatten(dict(saved)), _flatten(config_to_container(current))
    defaults = _flatten(config_to_container(train_config()))
    return [k for k in new if k not in ignore and old.get(k, defaults.get(k, "<absent>")) != new[k]]
