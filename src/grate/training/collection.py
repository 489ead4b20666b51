"""Collection: the env factory, the policy the collectors run, and the collectors.

Plain-argument factories (no Hydra)::

    policy = CollectionPolicy(actor)
    collector = make_collector(EnvFactory(ExplorationEnvConfig()), policy, workers=2, frames_per_batch=64)

:func:`collector_from_config` builds the collector from a
:class:`~grate.training.config.CollectorConfig`.
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import Collector
from torchrl.envs import EnvBase, RewardSum, StepCounter, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type

from grate import keys
from grate.envs.actions import random_valid_slot
from grate.envs.exploration_env import ExplorationEnv, ExplorationEnvConfig
from grate.training.config import CollectorConfig

__all__ = [
    "CollectionPolicy",
    "EnvFactory",
    "SeededCollector",
    "collector_from_config",
    "make_collector",
    "sync_policy_weights",
]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class EnvFactory:
    """Picklable env constructor for collectors (spawned processes, Ray actors).

    Builds an :class:`~grate.envs.ExplorationEnv` from ``config``, wrapped with
    :class:`~torchrl.envs.RewardSum` (``episode_reward``) and
    :class:`~torchrl.envs.StepCounter` (``step_count``) for episode statistics. Endless or
    finite generated map sets are drawn in random order unless ``config.map_order`` says
    otherwise, so parallel workers do not replay the same map sequence.

    Args:
        config: env settings.
        threads: torch threads of the process that calls the factory (None: unchanged); one
            per worker keeps collection workers from competing for cores.
        episode_stats: add the ``episode_reward`` and ``step_count`` entries.
        teacher: a planner that reads the episode (:class:`~grate.planners.EpisodePlanner`);
            if given, :class:`~grate.transforms.TeacherLabels` writes its labels into every
            observation (for imitation of privileged or simulator-reading teachers).
        teacher_temperature: the labels' temperature (0: one-hot).
    """

    config: ExplorationEnvConfig
    threads: int | None = 1
    episode_stats: bool = True
    teacher: Any = None
    teacher_temperature: float = 0.0

    def __call__(self) -> EnvBase:
        if self.threads is not None:
            torch.set_num_threads(int(self.threads))
        config = self.config
        if config.map_order is None:
            config = dataclasses.replace(config, map_order="random")
        env: EnvBase = ExplorationEnv(config=config)
        if self.episode_stats or self.teacher is not None:
            env = TransformedEnv(env, auto_unwrap=False)
        if self.episode_stats:
            env.append_transform(RewardSum(in_keys=[keys.REWARD], out_keys=[keys.EPISODE_REWARD]))
            env.append_transform(StepCounter(step_count_key=keys.EPISODE_STEPS))
        if self.teacher is not None:
            from grate.transforms import TeacherLabels

            # A copy per env: the planner attaches to the episode it labels.
            env.append_transform(TeacherLabels(copy.deepcopy(self.teacher), self.teacher_temperature))
        return env



class CollectionPolicy(TensorDictModuleBase):
    """The actor as collectors run it, with optional random and planner-driven steps.

    At each step, per env: with probability ``random_prob`` a uniformly random valid slot is
    taken (the warm-up before SAC updates start), else with probability ``planner_prob``
    the planner's greedy action (DAgger's mixture), else the actor's action (sampled under
    the collector's ``ExplorationType.RANDOM``, or its argmax when ``sample`` is False). With
    a planner, every state is also labelled with the planner's greedy action
    (:data:`grate.keys.EXPERT_ACTION`) and its slot distribution (:data:`grate.keys.EXPERT_PROBS`:
    the planner's ``probs`` in its soft mode, else one-hot on the greedy action); with
    ``env_labels`` those labels come with the observation instead
    (:class:`~grate.transforms.TeacherLabels`, for teachers that read the simulator). Both
    probabilities are buffers, so :func:`sync_policy_weights` sends new values to the
    workers with the weights.

    Args:
        actor: the probabilistic actor.
        planner: optional teacher (a planner writing ``action``).
        sample: when the actor acts, sample (True) or take the argmax.
        random_prob: initial ``random_prob``.
        planner_prob: initial ``planner_prob``.
        env_labels: the observation carries the teacher's labels (no ``planner`` then).
    """

    def __init__(
        self,
        actor: TensorDictModuleBase,
        planner: TensorDictModuleBase | None = None,
        *,
        sample: bool = True,
        random_prob: float = 0.0,
        planner_prob: float = 0.0,
        env_labels: bool = False,
    ) -> None:
        super().__init__()
        if env_labels and planner is not None:
            raise ValueError("CollectionPolicy: give a planner or env_labels=True, not both")
        self.actor = actor
        self.planner = planner
        self.env_labels = bool(env_labels)
        self.sample = bool(sample)
        self.register_buffer("random_prob", torch.tensor(float(random_prob)))
        self.register_buffer("planner_prob", torch.tensor(float(planner_prob)))
        in_keys = list(actor.in_keys)
        if planner is not None:
            in_keys += [k for k in planner.in_keys if k not in in_keys]
        if self.env_labels:
            in_keys += [keys.EXPERT_ACTION, keys.EXPERT_PROBS]
        self.in_keys = in_keys
        self.out_keys = list(actor.out_keys) + ([keys.EXPERT_ACTION, keys.EXPERT_PROBS] if planner is not None else [])

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        expert = None
        if self.planner is not None:
            # The label is the planner's greedy choice, also inside a sampling collector.
            with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
                labelled = self.planner(tensordict.select(*self.planner.in_keys))
            expert = labelled.get(keys.ACTION)
            k = tensordict.get(keys.ACTION_MASK).shape[-1]
            probs = labelled.get(keys.PROBS, None)
            if probs is None:
                probs = torch.nn.functional.one_hot(expert, k)
            tensordict.set(keys.EXPERT_ACTION, expert)
            tensordict.set(keys.EXPERT_PROBS, probs.to(torch.float32))
        elif self.env_labels:
            expert = tensordict.get(keys.EXPERT_ACTION)
        if self.sample:
            tensordict = self.actor(tensordict)
        else:
            with set_exploration_type(ExplorationType.DETERMINISTIC):
                tensordict = self.actor(tensordict)
        action = tensordict.get(keys.ACTION)
        p_random, p_planner = float(self.random_prob), float(self.planner_prob)
        if p_planner > 0 and expert is not None:
            take = torch.rand(action.shape, device=action.device) < p_planner
            action = torch.where(take, expert.to(action.dtype), action)
        if p_random > 0:
            random_action = random_valid_slot(tensordict.get(keys.ACTION_MASK)).reshape(action.shape)
            take = torch.rand(action.shape, device=action.device) < p_random
            action = torch.where(take, random_action, action)
        tensordict.set(keys.ACTION, action)
        return tensordict


class SeededCollector(Collector):
    """A :class:`~torchrl.collectors.Collector` whose :meth:`set_seed` also seeds its
    process's torch and numpy generators with the seed it is given.

    TorchRL's multiprocess workers do that on their seed message, but a collector in a Ray
    actor only seeds its env, so the policy's sampled actions there came from an unseeded
    generator. :func:`make_collector` builds Ray's remote collectors from this class.
    """

    def set_seed(self, seed: int, static_seed: bool = False) -> int:
        out = super().set_seed(seed, static_seed=static_seed)
        torch.manual_seed(seed)
        np.random.seed(seed % 2**32)
        return out


def _ray_module():
    try:
        import ray  # noqa: F401
        from torchrl.collectors.distributed import RayCollector
    except ImportError as err:
        raise ImportError(
            f"collector=ray needs Ray ({err}); install the extra with: pip install 'grate[ray]'"
        ) from err
    return RayCollector


def make_collector(
    env_factory: Callable[[], EnvBase],
    policy: TensorDictModuleBase,
    *,
    workers: int = 2,
    frames_per_batch: int = 64,
    total_frames: int = -1,
    backend: str = "local",
    seed: int | None = None,
    address: str | None = None,
    num_cpus: int | None = None,
    cpus_per_worker: float = 1.0,
    memory_per_worker: int | None = None,
    ray_init_config: Mapping[str, Any] | None = None,
):
    """A TorchRL collector that runs ``policy`` in envs from ``env_factory``, sampling
    (``ExplorationType.RANDOM``: the actor draws from its masked distribution).

    * ``backend="local"``, ``workers >= 1``: :class:`~torchrl.collectors.MultiSyncCollector`
      over ``workers`` spawned processes; batches are stacked ``(workers, T)``. Workers keep a
      private copy of the weights (``SharedMemWeightSyncScheme(atomic=True)``) that
      :func:`sync_policy_weights` refreshes.
    * ``backend="local"``, ``workers = 0``: a single-process :class:`~torchrl.collectors.Collector`
      (debugging, tests); it runs ``policy`` itself, so updates are seen at once.
    * ``backend="ray"``: :class:`~torchrl.collectors.distributed.RayCollector` with
      ``workers`` remote collectors (:class:`SeededCollector`), synchronous. With
      ``address=None`` a local Ray instance is started (``num_cpus`` CPUs, no GPUs, no
      dashboard); otherwise the cluster at ``address`` is joined. Needs the ``grate[ray]``
      extra.

    Args:
        env_factory: picklable env constructor (e.g. :class:`EnvFactory`).
        policy: the collection policy.
        workers: env processes / remote collectors.
        frames_per_batch: frames per batch over all workers.
        total_frames: frames before the collector stops (-1: endless).
        backend: ``"local"`` or ``"ray"``.
        seed: seed of the envs (worker ``i`` gets a seed derived from ``seed`` and ``i``).
        address: Ray cluster address (None: local Ray instance).
        num_cpus: CPUs of the local Ray instance (None: ``workers · cpus_per_worker``).
        cpus_per_worker: Ray CPUs per remote collector.
        memory_per_worker: Ray memory (bytes) per remote collector (None: not reserved).
        ray_init_config: full ``ray.init`` keyword arguments (overrides the above).

    Raises:
        ImportError: ``backend="ray"`` without Ray installed (names the extra).
    """
    from torchrl.collectors import MultiSyncCollector

    workers = int(workers)
    frames_per_batch = int(frames_per_batch)
    if backend == "local" and workers == 0:
        collector = Collector(
            env_factory,
            policy,
            frames_per_batch=frames_per_batch,
            total_frames=total_frames,
            exploration_type=ExplorationType.RANDOM,
            auto_register_policy_transforms=False,
        )
    elif backend == "local":
        from torchrl.weight_update import SharedMemWeightSyncScheme

        per_worker = -(-frames_per_batch // workers)
        if per_worker * workers != frames_per_batch:
            logger.info("frames_per_batch %d rounded up to %d (a multiple of %d workers)",
                        frames_per_batch, per_worker * workers, workers)
        collector = MultiSyncCollector(
            [env_factory] * workers,
            policy,
            frames_per_batch=per_worker * workers,
            total_frames=total_frames,
            cat_results="stack",
            exploration_type=ExplorationType.RANDOM,
            num_threads=torch.get_num_threads(),
            auto_register_policy_transforms=False,
            weight_sync_schemes={"policy": SharedMemWeightSyncScheme(atomic=True)},
        )
    elif backend == "ray":
        RayCollector = _ray_module()
        if workers < 1:
            raise ValueError("collector=ray needs collector.workers >= 1")
        if ray_init_config is None:
            if address is None:
                ray_init_config = {
                    "num_cpus": int(num_cpus) if num_cpus is not None else max(1, math.ceil(workers * cpus_per_worker)),
                    "num_gpus": 0,
                    "include_dashboard": False,
                    "ignore_reinit_error": True,
                }
            else:
                ray_init_config = {"address": address, "ignore_reinit_error": True}
        remote = {"num_cpus": float(cpus_per_worker), "num_gpus": 0}
        if memory_per_worker is not None:
            remote["memory"] = int(memory_per_worker)
        per_worker = -(-frames_per_batch // workers)
        collector = RayCollector(
            [env_factory] * workers,
            policy,
            collector_class=SeededCollector,
            collector_kwargs={"auto_register_policy_transforms": False},
            exploration_type=ExplorationType.RANDOM,
            frames_per_batch=per_worker * workers,
            # RayCollector stops at once on total_frames=-1 (it compares frames < total).
            total_frames=total_frames if total_frames > 0 else 2**62,
            sync=True,
            ray_init_config=dict(ray_init_config),
            remote_configs=remote,
        )
    else:
        raise ValueError(f"collector backend must be 'local' or 'ray', got {backend!r}")
    if seed is not None:
        collector.set_seed(int(seed))
        # The collectors reset their envs when they were built, before they were seeded: that
        # first episode's map came from an unseeded draw, so runs did not repeat.
        if backend == "ray":
            import ray

            ray.get([remote.reset.remote() for remote in collector.remote_collectors])
        else:
            collector.reset()
    return collector


def sync_policy_weights(collector, policy: TensorDictModuleBase) -> None:
    """Send ``policy``'s current weights (and buffers) to the collector's workers.

    A single-process :class:`~torchrl.collectors.Collector` runs ``policy`` itself and needs
    nothing; multi-process and Ray collectors receive the weights explicitly.
    """
    from torchrl.collectors import MultiAsyncCollector, MultiSyncCollector

    if isinstance(collector, (MultiSyncCollector, MultiAsyncCollector)) or type(collector).__name__ == "RayCollector":
        collector.update_policy_weights_(policy)


def collector_from_config(
    env_factory: Callable[[], EnvBase],
    policy: TensorDictModuleBase,
    config: CollectorConfig,
    *,
    seed: int | None = None,
    frames_per_batch: int | None = None,
):
    """:func:`make_collector` with the settings of ``config`` (``frames_per_batch``: a
    smaller batch than the config's, e.g. for a short stage)."""
    return make_collector(
        env_factory,
        policy,
        workers=config.workers,
        frames_per_batch=config.frames_per_batch if frames_per_batch is None else frames_per_batch,
        backend=config.backend,
        seed=seed,
        address=config.address,
        num_cpus=config.num_cpus,
        cpus_per_worker=config.cpus_per_worker,
        memory_per_worker=config.memory_per_worker,
    )
