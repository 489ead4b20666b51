"""Discrete SAC on the exploration env, built from the library's factories without Hydra.

The same pieces ``grate-train`` uses, wired by hand the way a TorchRL project would:

    python examples/train_sac.py                       # 1-2 minutes on a laptop
    python examples/train_sac.py --frames 20000 --workers 2 --map-size 640 480

What it does: 2 collection workers (spawned processes) run the actor in generated dungeon
maps; every finished episode buys ``--updates-per-episode`` gradient steps of
``DiscreteSACLoss`` once ``--init-frames`` steps are stored; the target critics are copied
every 64 updates; at the end the actor is evaluated greedily on held-out maps and saved.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import torch

from grate import keys
from grate.envs.exploration_env import resolve_config
from grate.evaluation import evaluate_planner, summarise
from grate.maps import GeneratedMapSet
from grate.modules import make_actor, make_critic, model_config
from grate.modules.policy_io import GreedyPolicy, export_policy
from grate.training import (
    CollectionPolicy,
    EnvFactory,
    make_collector,
    make_loss,
    make_optimisers,
    make_replay_buffer,
    make_target_updater,
    sync_policy_weights,
)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=1500, help="env steps to collect")
    parser.add_argument("--workers", type=int, default=2, help="collection processes (0: in this process)")
    parser.add_argument("--model", default="grate_cpu", help="model preset: grate_cpu, grate, ariadne")
    parser.add_argument("--map-size", type=int, nargs=2, default=(320, 240), metavar=("W", "H"))
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--init-frames", type=int, default=256)
    parser.add_argument("--updates-per-episode", type=int, default=2)
    parser.add_argument("--eval-maps", type=int, default=5, help="held-out maps of the final evaluation")
    parser.add_argument("--out", default="outputs/example_sac_policy.pt")
    args = parser.parse_args(argv)
    torch.manual_seed(0)

    # 1. The env: generated maps, training done rule, padding that fits the map size.
    width, height = args.map_size
    max_nodes = 96 if width * height <= 320 * 240 else 360
    env_config = resolve_config(None, dict(map_width=width, map_height=height, max_nodes=max_nodes,
                                           map_count=1_000_000, map_order="random", max_steps=64))
    env_factory = EnvFactory(env_config)  # picklable: the workers build their own envs

    # 2. Networks, loss (twin Q, auto temperature, gamma = 1), target copies, three optimisers.
    actor, critic = make_actor(args.model), make_critic(args.model)
    loss = make_loss(actor, critic, num_actions=env_config.layout.k)
    target_updater = make_target_updater(loss, interval=64)
    optimisers = make_optimisers(loss)

    # 3. Replay buffer and collector (the actor samples from its masked distribution).
    buffer = make_replay_buffer(10_000, batch_size=args.batch_size)
    policy = CollectionPolicy(actor)
    collector = make_collector(env_factory, policy, workers=args.workers, frames_per_batch=64, seed=0)
    sync_policy_weights(collector, policy)

    # 4. The loop.
    frames = updates = episodes = 0
    start = time.perf_counter()
    try:
        for data in collector:
            data = data.reshape(-1)
            buffer.extend(data)
            frames += data.numel()
            done = data["next", keys.DONE].reshape(-1)
            episodes += int(done.sum())
            if frames >= args.init_frames:
                for _ in range(int(done.sum()) * args.updates_per_episode):
                    out = loss(buffer.sample())
                    total = out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]
                    for opt in optimisers.values():
                        opt.zero_grad()
                    total.backward()
                    for opt in optimisers.values():
                        opt.step()
                    target_updater.step()
                    updates += 1
                sync_policy_weights(collector, policy)
            if done.any():
                ret = data["next", keys.EPISODE_REWARD].reshape(-1)[done].mean().item()
                print(f"frames {frames:6d}  episodes {episodes:4d}  updates {updates:5d}  return {ret:7.2f}  "
                      f"{frames / (time.perf_counter() - start):5.0f} frames/s")
            if frames >= args.frames:
                break
    finally:
        collector.shutdown()

    # 5. Greedy evaluation on held-out maps, and the policy export (load with load_policy).
    eval_config = dataclasses.replace(env_config, sim=dataclasses.replace(env_config.sim, done_rule="coverage"))
    maps = GeneratedMapSet(seed=1_000_000_000, width=width, height=height, count=args.eval_maps)
    results = evaluate_planner(GreedyPolicy(actor), maps, eval_config)
    summary = summarise(results, planner=args.model)
    print(f"eval: success {summary['success_rate']:.2f}, distance {summary['distance_mean']:.1f} px")
    print("saved", export_policy(args.out, actor, model_config(args.model)))


if __name__ == "__main__":
    main()
