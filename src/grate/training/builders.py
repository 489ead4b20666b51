"""Plain-argument factories of the SAC pieces: env factory, loss, optimisers, replay buffer,
collector, and the collection policy.

Nothing here needs Hydra: another TorchRL project can build a GRATE training loop from these
functions (see ``examples/train_sac.py``)::

    from grate.envs import ExplorationEnvConfig
    from grate.modules import make_actor, make_critic
    from grate.training.builders import (CollectionPolicy, EnvFactory, make_collector, make_loss,
                                         make_optimisers, make_replay_buffer, make_target_updater)

    actor, critic = make_actor("grate_cpu"), make_critic("grate_cpu")
    loss = make_loss(actor, critic, num_actions=25)      # twin Q, auto temperature, gamma = 1
    target_updater = make_target_updater(loss, interval=64)
    optimisers = make_optimisers(loss)                   # {"actor", "critic", "alpha"}
    buffer = make_replay_buffer(10_000, batch_size=128)
    policy = CollectionPolicy(actor)
    collector = make_collector(EnvFactory(ExplorationEnvConfig()), policy, workers=2, frames_per_batch=64)
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import LazyMemmapStorage, LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import EnvBase, RewardSum, StepCounter, TransformedEnv
from torchrl.envs.transforms import Transform
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import DiscreteSACLoss, HardUpdate, ValueEstimators

from grate import keys
from grate.envs.exploration_env import ExplorationEnv, ExplorationEnvConfig
from grate.modules import GRAPH_IN_KEYS

__all__ = [
    "CollectionPolicy",
    "CompactTransitions",
    "EnvFactory",
    "default_target_entropy",
    "make_collector",
    "make_loss",
    "make_optimisers",
    "make_replay_buffer",
    "make_target_updater",
    "stored_bytes_per_transition",
    "sync_policy_weights",
]

logger = logging.getLogger(__name__)


# Entries of a transition that every stored transition keeps.
_TRANSITION_KEYS = (keys.ACTION,)
_NEXT_TRANSITION_KEYS = (keys.REWARD, keys.DONE, keys.TERMINATED, keys.TRUNCATED)
# What the networks read, minus edge_mask, which is derivable from neighbours.
_COMPACT_OBS_KEYS = tuple(k for k in GRAPH_IN_KEYS if k != keys.EDGE_MASK)
# Everything the env observes.
_FULL_OBS_KEYS = tuple(keys.OBSERVATION_KEYS) + (keys.TRAVEL_DISTANCE, keys.EXPLORED, keys.MAP_INDEX)


# ------------------------------------------------------------------------------- env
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
    """

    config: ExplorationEnvConfig
    threads: int | None = 1
    episode_stats: bool = True

    def __call__(self) -> EnvBase:
        if self.threads is not None:
            torch.set_num_threads(int(self.threads))
        config = self.config
        if config.map_order is None:
            config = dataclasses.replace(config, map_order="random")
        env: EnvBase = ExplorationEnv(config=config)
        if self.episode_stats:
            env = TransformedEnv(
                env, RewardSum(in_keys=[keys.REWARD], out_keys=[keys.EPISODE_REWARD]), auto_unwrap=False
            )
            env.append_transform(StepCounter(step_count_key=keys.EPISODE_STEPS))
        return env


# ------------------------------------------------------------------------------ loss
def default_target_entropy(num_actions: int, weight: float = 0.05) -> float:
    """The paper's target entropy ``weight · log K``."""
    return float(weight) * math.log(int(num_actions))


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
) -> DiscreteSACLoss:
    """:class:`~torchrl.objectives.DiscreteSACLoss` with the paper's settings.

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
            (same values; faster on CPU, where attention has no vmap batching rule).

    Returns:
        The loss module; ``loss.actor_network_params``, ``loss.qvalue_network_params`` and
        ``loss.log_alpha`` are the three parameter sets of :func:`make_optimisers`.
    """
    if target_entropy is None:
        target_entropy = default_target_entropy(num_actions, target_entropy_weight)
    loss = DiscreteSACLoss(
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


# ---------------------------------------------------------------------- replay buffer
def _edge_mask(neighbours: torch.Tensor) -> torch.Tensor:
    """``(..., N, K)`` bool: True where a slot holds a real edge.

    The env fills unused slots (and padded rows) with the node's own index and never stores a
    self-loop as an edge, so a slot is real exactly when it points at another node.
    """
    n = neighbours.shape[-2]
    own = torch.arange(n, device=neighbours.device, dtype=neighbours.dtype).unsqueeze(-1)
    return neighbours != own


class CompactTransitions(Transform):
    """Replay-buffer transform: store little, give the networks everything they read.

    On ``extend`` (the inverse pass) a transition is reduced to ``action``, the ``next``
    reward and done flags, the ``extra_keys``, and the observation entries the networks read
    (:data:`grate.modules.GRAPH_IN_KEYS`) for the state and, with ``next_obs``, the next
    state; ``edge_mask`` is dropped too, because it equals ``neighbours != own index``
    (checked on every write). On ``sample`` (the forward pass) ``edge_mask`` is rebuilt. With
    ``compact=False`` the full observation is stored (still without policy outputs such as
    ``logits`` or collector metadata).

    Args:
        compact: drop the entries the networks do not read, and ``edge_mask``.
        next_obs: store the next observation (SAC needs it; behaviour cloning does not).
        extra_keys: further root entries to keep (e.g. :data:`grate.keys.EXPERT_ACTION`).

    Examples:
        >>> from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        >>> rb = TensorDictReplayBuffer(storage=LazyTensorStorage(100), transform=CompactTransitions())
    """

    def __init__(self, compact: bool = True, *, next_obs: bool = True, extra_keys: Sequence[str] = ()):
        super().__init__(in_keys=[], out_keys=[])
        self.compact = bool(compact)
        self.next_obs = bool(next_obs)
        self.extra_keys = tuple(extra_keys)
        obs = _COMPACT_OBS_KEYS if self.compact else _FULL_OBS_KEYS
        self.stored_keys: list = [*_TRANSITION_KEYS, *self.extra_keys, *obs]
        self.stored_keys += [("next", k) for k in _NEXT_TRANSITION_KEYS]
        if self.next_obs:
            self.stored_keys += [("next", k) for k in obs]

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.compact:
            for prefix in ((), ("next",)) if self.next_obs else ((),):
                neighbours = tensordict.get((*prefix, keys.NEIGHBOURS))
                stored = tensordict.get((*prefix, keys.EDGE_MASK), None)
                if stored is not None and not torch.equal(stored, _edge_mask(neighbours)):
                    raise ValueError(
                        "edge_mask is not 'neighbours != own index' in the collected data, so it cannot be "
                        "rebuilt when sampling; set replay_buffer.compact=false"
                    )
        missing = [k for k in self.stored_keys if k not in tensordict.keys(True, True)]
        if missing:
            raise KeyError(f"transitions lack {missing}; the replay buffer stores {self.stored_keys}")
        return tensordict.select(*self.stored_keys)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.compact:
            tensordict.set(keys.EDGE_MASK, _edge_mask(tensordict.get(keys.NEIGHBOURS)))
            if self.next_obs:
                tensordict.set(("next", keys.EDGE_MASK), _edge_mask(tensordict.get(("next", keys.NEIGHBOURS))))
        return tensordict

    _call = forward

    def __repr__(self) -> str:
        return f"{type(self).__name__}(compact={self.compact}, next_obs={self.next_obs}, extra_keys={self.extra_keys})"


def make_replay_buffer(
    size: int = 10_000,
    *,
    batch_size: int = 128,
    storage: str = "tensor",
    scratch_dir: str | os.PathLike | None = None,
    compact: bool = True,
    next_obs: bool = True,
    extra_keys: Sequence[str] = (),
    generator: torch.Generator | None = None,
) -> TensorDictReplayBuffer:
    """A :class:`~torchrl.data.TensorDictReplayBuffer` of transitions, uniformly sampled.

    Args:
        size: capacity in transitions (the oldest are overwritten).
        batch_size: transitions per :meth:`sample`.
        storage: ``"tensor"`` (:class:`~torchrl.data.LazyTensorStorage`, RAM) or ``"memmap"``
            (:class:`~torchrl.data.LazyMemmapStorage`, memory-mapped files in ``scratch_dir``).
        scratch_dir: folder of the memory-mapped files (None: a temporary folder).
        compact: see :class:`CompactTransitions`.
        next_obs: store next observations.
        extra_keys: further root entries to store.
        generator: a dedicated sampling generator (saved with the buffer's ``dumps``).

    Returns:
        The buffer; ``buffer.dumps(path)`` / ``buffer.loads(path)`` save and restore its
        contents, write cursor and sampling generator.
    """
    if storage == "tensor":
        store = LazyTensorStorage(int(size))
    elif storage == "memmap":
        store = LazyMemmapStorage(int(size), scratch_dir=None if scratch_dir is None else os.fspath(scratch_dir))
    else:
        raise ValueError(f"replay buffer storage must be 'tensor' or 'memmap', got {storage!r}")
    return TensorDictReplayBuffer(
        storage=store,
        batch_size=int(batch_size),
        transform=CompactTransitions(compact, next_obs=next_obs, extra_keys=extra_keys),
        generator=generator,
    )


def stored_bytes_per_transition(buffer: TensorDictReplayBuffer) -> int:
    """Bytes one stored transition takes in ``buffer`` (0 before the first write)."""
    storage = buffer.storage
    if len(storage) == 0 or getattr(storage, "_storage", None) is None:
        return 0
    total = 0
    for value in storage._storage.values(True, True):
        total += value[0].numel() * value.element_size()
    return int(total)


# ------------------------------------------------------------------ collection policy
class CollectionPolicy(TensorDictModuleBase):
    """The actor as collectors run it, with optional random and planner-driven steps.

    At each step, per env: with probability ``random_prob`` a uniformly random valid slot is
    taken (the warm-up before SAC updates start), else with probability ``planner_prob``
    the planner's greedy action (DAgger's mixture), else the actor's action (sampled under
    the collector's ``ExplorationType.RANDOM``, or its argmax when ``sample`` is False). With
    a planner, every state is also labelled with the planner's greedy action
    (:data:`grate.keys.EXPERT_ACTION`). Both probabilities are buffers, so :func:`sync_policy_weights`
    sends new values to the workers with the weights.

    Args:
        actor: the probabilistic actor.
        planner: optional teacher (a planner writing ``action``).
        sample: when the actor acts, sample (True) or take the argmax.
        random_prob: initial ``random_prob``.
        planner_prob: initial ``planner_prob``.
    """

    def __init__(
        self,
        actor: TensorDictModuleBase,
        planner: TensorDictModuleBase | None = None,
        *,
        sample: bool = True,
        random_prob: float = 0.0,
        planner_prob: float = 0.0,
    ) -> None:
        super().__init__()
        self.actor = actor
        self.planner = planner
        self.sample = bool(sample)
        self.register_buffer("random_prob", torch.tensor(float(random_prob)))
        self.register_buffer("planner_prob", torch.tensor(float(planner_prob)))
        in_keys = list(actor.in_keys)
        if planner is not None:
            in_keys += [k for k in planner.in_keys if k not in in_keys]
        self.in_keys = in_keys
        self.out_keys = list(actor.out_keys) + ([keys.EXPERT_ACTION] if planner is not None else [])

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        expert = None
        if self.planner is not None:
            with torch.no_grad():
                expert = self.planner(tensordict.select(*self.planner.in_keys)).get(keys.ACTION)
            tensordict.set(keys.EXPERT_ACTION, expert)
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
            mask = tensordict.get(keys.ACTION_MASK)
            weights = mask.reshape(-1, mask.shape[-1]).to(torch.float32)
            weights = weights + (weights.sum(-1, keepdim=True) == 0).to(torch.float32)
            random_action = torch.multinomial(weights, 1).reshape(action.shape)
            take = torch.rand(action.shape, device=action.device) < p_random
            action = torch.where(take, random_action, action)
        tensordict.set(keys.ACTION, action)
        return tensordict


# ------------------------------------------------------------------------- collector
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
      ``workers`` remote collectors, synchronous. With ``address=None`` a local Ray instance
      is started (``num_cpus`` CPUs, no GPUs, no dashboard); otherwise the cluster at
      ``address`` is joined. Needs the ``grate[ray]`` extra.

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
    from torchrl.collectors import Collector, MultiSyncCollector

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
            collector_class=Collector,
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
    return collector


def sync_policy_weights(collector, policy: TensorDictModuleBase) -> None:
    """Send ``policy``'s current weights (and buffers) to the collector's workers.

    A single-process :class:`~torchrl.collectors.Collector` runs ``policy`` itself and needs
    nothing; multi-process and Ray collectors receive the weights explicitly.
    """
    from torchrl.collectors import MultiAsyncCollector, MultiSyncCollector

    if isinstance(collector, (MultiSyncCollector, MultiAsyncCollector)) or type(collector).__name__ == "RayCollector":
        collector.update_policy_weights_(policy)
