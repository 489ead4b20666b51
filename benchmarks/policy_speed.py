"""Speed of the actor/critic networks: one decision, and one discrete-SAC update.

Prints one JSON line, for example::

    python benchmarks/policy_speed.py --model grate_cpu --threads 2

Fields:
    forward_ms_b1       median time of one actor decision (batch 1, ~200 real nodes,
                        torch.no_grad), over many observations.
    sac_update_ms_b{B}  median time of one full discrete-SAC update at batch B: loss,
                        backward, and the actor, critic and temperature Adam steps
                        (``..._min``: the fastest repeat, less sensitive to other load). The
                        loss is the trainer's (:func:`grate.training.make_loss`, which runs
                        the critics on the batch once, the twin critics one after the
                        other); ``--loss torchrl`` times TorchRL's ``DiscreteSACLoss`` as it
                        comes (a second critic pass for the actor), and ``--vmap`` evaluates
                        the twin critics under ``torch.vmap`` instead.
    param_count         trainable parameters of the actor plus one critic (the loss keeps
                        two critic copies and a target copy on top).

With ``--dense-reference`` (models with an ARiADNE-style encoder) the same measurements are
repeated, in the same run and on the same observations, with the neighbour attention computed
as a dense per-graph attention masked by the adjacency matrix
(:class:`grate.testing.MaskedDenseNeighbourAttention`, same weights): fields ``dense_...``
and ``speedup_...`` (dense time / sparse time, the figure that stays meaningful on a busy
machine)::

    python benchmarks/policy_speed.py --model ariadne_cpu --threads 1 --batch-sizes 64 --dense-reference

Observation sources are pluggable (``--source``): ``synthetic`` draws random lattice graphs
with the env's layout (:func:`grate.modules.testing.synthetic_observation`); ``env`` takes
real observations, recorded while the utility planner explores generated maps (or the PNG
maps of ``--maps DIR``), e.g.::

    python benchmarks/policy_speed.py --model grate_cpu --source env --maps MAPS

A source is a callable ``(batch_size, seed, **kw) -> TensorDict`` of observations; register
more in ``SOURCES``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import time
from collections.abc import Callable

import torch
from tensordict import TensorDict
from torchrl.objectives import DiscreteSACLoss

from grate import keys
from grate.envs import ExplorationEnv
from grate.keys import GRAPH_IN_KEYS
from grate.modules import make_actor, make_critic, model_config, numba_available
from grate.testing import synthetic_observation, use_masked_dense_attention
from grate.planners import make_planner
from grate.training import make_loss, make_optimisers

ObservationSource = Callable[..., TensorDict]


def synthetic_source(batch_size: int, seed: int, *, max_nodes: int, num_slots: int, node_count) -> TensorDict:
    return synthetic_observation(
        (batch_size,), max_nodes=max_nodes, num_slots=num_slots, node_count=node_count, seed=seed
    )


_ENV_POOLS: dict[tuple, TensorDict] = {}


def _env_pool(max_nodes: int, num_slots: int, maps: str | None, episodes: int = 12) -> TensorDict:
    """Every observation of ``episodes`` utility-planner episodes (128-step cap), stacked."""
    key = (max_nodes, num_slots, maps)
    if key not in _ENV_POOLS:
        env = ExplorationEnv(map_dir=maps, map_count=episodes, map_seed=10_000, map_order="sequential",
                             max_nodes=max_nodes, max_steps=128, seed=0)
        if env.config.layout.k != num_slots:
            raise ValueError(f"--source env records K = {env.config.layout.k} slots, not --num-slots {num_slots}")
        planner = make_planner("utility")
        rollouts = [env.rollout(128, policy=planner).select(*GRAPH_IN_KEYS) for _ in range(episodes)]
        _ENV_POOLS[key] = torch.cat([r.reshape(-1) for r in rollouts])
    return _ENV_POOLS[key]


def env_source(batch_size: int, seed: int, *, max_nodes: int, num_slots: int, node_count, maps=None) -> TensorDict:
    """Observations drawn from :func:`_env_pool` whose node count lies in ``node_count``
    (a ``(lo, hi)`` range, or a target count ± 20)."""
    pool = _env_pool(max_nodes, num_slots, maps)
    lo, hi = node_count if isinstance(node_count, tuple) else (node_count - 20, node_count + 20)
    counts = pool[keys.NODE_COUNT].reshape(-1)
    candidates = ((counts >= lo) & (counts <= hi)).nonzero().reshape(-1)
    if candidates.numel() == 0:
        raise ValueError(f"no recorded observation has {lo}-{hi} nodes (recorded: {int(counts.min())}-"
                         f"{int(counts.max())}); change --min-nodes / --max-real-nodes")
    gen = torch.Generator().manual_seed(seed)
    return pool[candidates[torch.randint(candidates.numel(), (batch_size,), generator=gen)]].clone()


SOURCES: dict[str, ObservationSource] = {"synthetic": synthetic_source, "env": env_source}


def sac_batch(source: ObservationSource, batch_size: int, seed: int, **kw) -> TensorDict:
    """Observation, next observation, action, reward, done: what DiscreteSACLoss reads."""
    td = source(batch_size, seed, **kw)
    td["next"] = source(batch_size, seed + 10_000, **kw)
    gen = torch.Generator().manual_seed(seed)
    td[keys.ACTION] = torch.multinomial(td[keys.ACTION_MASK].float(), 1, generator=gen).squeeze(-1)
    td["next", keys.REWARD] = torch.randn(batch_size, 1, generator=gen)
    td["next", keys.DONE] = torch.zeros(batch_size, 1, dtype=torch.bool)
    td["next", keys.TERMINATED] = torch.zeros(batch_size, 1, dtype=torch.bool)
    return td


def time_forward(actor, source, *, repeats: int, **kw) -> float:
    obs = [source(1, 1000 + i, **{**kw, "node_count": 200})[0] for i in range(min(repeats, 20))]
    times = []
    with torch.no_grad():
        for o in obs[:3]:
            actor(o.clone())
        for i in range(repeats):
            o = obs[i % len(obs)].clone()
            t0 = time.perf_counter()
            actor(o)
            times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def time_sac_update(
    actor, critic, source, batch_size: int, *, repeats: int, warmup: int, deactivate_vmap: bool = True,
    loss_kind: str = "shared", **kw
) -> tuple[float, float]:
    num_slots = kw["num_slots"]
    if loss_kind == "shared":
        loss = make_loss(actor, critic, num_actions=num_slots, deactivate_vmap=deactivate_vmap)
    else:
        loss = DiscreteSACLoss(
            actor,
            critic,
            action_space="categorical",
            num_actions=num_slots,
            target_entropy=0.05 * math.log(num_slots),
            delay_qvalue=True,
            deactivate_vmap=deactivate_vmap,
            loss_function="l2",  # as make_loss: the two variants differ only in the critic passes
        )
        loss.make_value_estimator(gamma=1.0)
    optimisers = tuple(make_optimisers(loss).values())
    batches = [sac_batch(source, batch_size, 7 * i, **kw) for i in range(2)]
    times = []
    for i in range(warmup + repeats):
        batch = batches[i % len(batches)].clone()
        t0 = time.perf_counter()
        out = loss(batch)
        total = out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]
        for opt in optimisers:
            opt.zero_grad(set_to_none=True)
        total.backward()
        for opt in optimisers:
            opt.step()
        dt = time.perf_counter() - t0
        if not torch.isfinite(total):
            raise RuntimeError(f"non-finite SAC loss at batch {batch_size}: {dict(out.items())}")
        if i >= warmup:
            times.append(dt)
    return 1e3 * statistics.median(times), 1e3 * min(times)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="grate", help="model preset: grate, grate_cpu, ariadne, ariadne_cpu")
    parser.add_argument("--source", default="synthetic", choices=sorted(SOURCES))
    parser.add_argument("--maps", default=None, help="with --source env: folder of PNG maps (default: generated)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--max-nodes", type=int, default=320)
    parser.add_argument("--num-slots", type=int, default=25)
    parser.add_argument("--min-nodes", type=int, default=100, help="smallest graph in SAC batches")
    parser.add_argument("--max-real-nodes", type=int, default=300, help="largest graph in SAC batches")
    parser.add_argument("--batch-sizes", type=int, nargs="*", default=[64, 128])
    parser.add_argument("--forward-repeats", type=int, default=200)
    parser.add_argument("--sac-repeats", type=int, default=5)
    parser.add_argument("--sac-warmup", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--loss",
        default="shared",
        choices=["shared", "torchrl"],
        help="shared: the trainer's loss (one critic pass on the batch); torchrl: DiscreteSACLoss as it comes",
    )
    parser.add_argument(
        "--dense-reference",
        action="store_true",
        help="also time the masked dense form of the neighbour attention (ARiADNE-style models)",
    )
    parser.add_argument(
        "--vmap",
        action="store_true",
        help="DiscreteSACLoss(deactivate_vmap=False): evaluate the twin critics under torch.vmap "
        "instead of in a loop (the trainer's choice)",
    )
    args = parser.parse_args(argv)

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    cfg = model_config(args.model, num_slots=args.num_slots)
    source = SOURCES[args.source]
    kw = dict(max_nodes=args.max_nodes, num_slots=args.num_slots, node_count=(args.min_nodes, args.max_real_nodes))
    if args.source == "env":
        kw["maps"] = args.maps
    actor, critic = make_actor(cfg), make_critic(cfg)
    result: dict = {
        "model": cfg.name,
        "source": args.source,
        "threads": args.threads,
        "param_count": sum(p.numel() for m in (actor, critic) for p in m.parameters()),
        "actor_param_count": sum(p.numel() for p in actor.parameters()),
        "critic_param_count": sum(p.numel() for p in critic.parameters()),
    }
    variants = [("", actor, critic)]
    if args.dense_reference:
        dense_actor, dense_critic = use_masked_dense_attention(make_actor(cfg)), use_masked_dense_attention(make_critic(cfg))
        if all(type(m) is type(d) for m, d in zip(actor.modules(), dense_actor.modules())):
            parser.error(f"--dense-reference: model {cfg.name!r} has no neighbour attention to replace")
        dense_actor.load_state_dict(actor.state_dict())
        dense_critic.load_state_dict(critic.state_dict())
        variants.append(("dense_", dense_actor, dense_critic))
    for prefix, a, c in variants:
        torch.manual_seed(args.seed)
        result[f"{prefix}forward_ms_b1"] = round(time_forward(a, source, repeats=args.forward_repeats, **kw), 3)
        for b in args.batch_sizes:
            med, best = time_sac_update(
                a,
                c,
                source,
                b,
                repeats=args.sac_repeats,
                warmup=args.sac_warmup,
                deactivate_vmap=not args.vmap,
                loss_kind=args.loss,
                **kw,
            )
            result[f"{prefix}sac_update_ms_b{b}"] = round(med, 1)
            result[f"{prefix}sac_update_ms_b{b}_min"] = round(best, 1)
    if args.dense_reference:
        for name in ["forward_ms_b1", *(f"sac_update_ms_b{b}" for b in args.batch_sizes)]:
            result[f"speedup_{name}"] = round(result[f"dense_{name}"] / result[name], 2)
    result["loss"] = args.loss
    result["vmap"] = args.vmap
    result["gnn_backend"] = "numba" if cfg.gnn_backend != "torch" and numba_available() else "torch"
    result["torch"] = torch.__version__
    result["machine"] = f"{platform.machine()}, {os.cpu_count()} cpus"
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
