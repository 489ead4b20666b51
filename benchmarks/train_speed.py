"""Training throughput: collected env steps per second (env + policy, all workers) and SAC
updates per second, for the training presets.

Prints one JSON line per preset, for example::

    python benchmarks/train_speed.py --preset cpu --workers 2 --seconds 20
    python benchmarks/train_speed.py --preset default cpu --seconds 30

Fields:
    collect_steps_per_s   frames per second from the preset's collector (its workers, the
                          actor sampling in the loop), after the first batch.
    collector_start_s     time to the first batch (process spawn, imports, numba cache).
    updates_per_s         DiscreteSACLoss gradient steps per second at the preset's batch size,
                          on transitions collected above (loss, backward, three Adam steps,
                          target update).
    sample_ms             replay-buffer sampling time per batch (included in the updates).
    bytes_per_transition  stored bytes of one transition (observation + next).
    buffer_gib            the preset's buffer at capacity.
    mean_nodes            mean real node count of the collected observations.

Presets are the ``experiment`` options of ``conf/`` ("default" = ``conf/train.yaml`` alone);
``--override`` adds any Hydra override (e.g. ``--override algorithm.batch_size=64``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import torch


_INITIAL_THREADS = torch.get_num_threads()


def compose(preset: str, overrides: list[str]):
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    from grate.cli import train as app
    from grate.cli.config import to_container

    chosen = [] if preset == "default" else [f"experiment={preset}"]
    with initialize_config_dir(str(app.CONF_DIR), version_base="1.3"):
        return to_container(hydra_compose("train", overrides=chosen + list(overrides)))


def measure(preset: str, args: argparse.Namespace) -> dict:
    from grate import keys
    from grate.modules import make_actor, make_critic
    from grate.training import (
        CollectionPolicy,
        EnvFactory,
        collector_from_config,
        make_loss,
        make_optimisers,
        make_replay_buffer,
        make_target_updater,
        stored_bytes_per_transition,
        train_config,
    )

    overrides = list(args.override)
    if args.workers is not None:
        overrides.append(f"collector.workers={args.workers}")
    cfg = train_config(compose(preset, overrides))
    threads = args.threads if args.threads is not None else (cfg.threads or _INITIAL_THREADS)
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    actor, critic = make_actor(cfg.model), make_critic(cfg.model)
    policy = CollectionPolicy(actor)
    col = cfg.collector
    buffer = make_replay_buffer(
        max(cfg.replay_buffer.size, 1), batch_size=cfg.algorithm.batch_size, compact=cfg.replay_buffer.compact
    )
    t0 = time.perf_counter()
    collector = collector_from_config(
        EnvFactory(cfg.env, threads=None if col.workers == 0 else col.worker_threads), policy, col, seed=0
    )
    frames, nodes, node_samples = 0, 0.0, 0
    try:
        iterator = iter(collector)
        buffer.extend(next(iterator).reshape(-1))
        start_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < args.seconds:
            data = next(iterator).reshape(-1)
            frames += data.numel()
            nodes += data.get(keys.NODE_COUNT).float().sum().item()
            node_samples += data.numel()
            buffer.extend(data)
        collect_s = time.perf_counter() - t0
    finally:
        collector.shutdown()
        torch.set_num_threads(threads)  # a multi-process collector's shutdown raises it

    loss = make_loss(actor, critic, num_actions=cfg.env.layout.k, gamma=cfg.algorithm.gamma,
                     alpha_init=cfg.algorithm.alpha_init, loss_function=cfg.algorithm.loss_function)
    updater = make_target_updater(loss, cfg.algorithm.target_update_interval)
    optimisers = make_optimisers(loss, lr_actor=cfg.algorithm.lr_actor, lr_critic=cfg.algorithm.lr_critic,
                                 lr_alpha=cfg.algorithm.lr_alpha)

    def update() -> float:
        s0 = time.perf_counter()
        batch = buffer.sample()
        sample_s = time.perf_counter() - s0
        out = loss(batch)
        total = out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]
        for opt in optimisers.values():
            opt.zero_grad(set_to_none=True)
        total.backward()
        for opt in optimisers.values():
            opt.step()
        updater.step()
        return sample_s

    for _ in range(3):  # warm-up: numba kernel compilation or cache loading, allocator
        update()
    updates, sample_total = 0, 0.0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < args.update_seconds or updates < 2:
        sample_total += update()
        updates += 1
    update_s = time.perf_counter() - t0
    per = stored_bytes_per_transition(buffer)
    return {
        "preset": preset,
        "model": cfg.model.name,
        "workers": col.workers,
        "backend": col.backend,
        "frames_per_batch": col.frames_per_batch,
        "batch_size": cfg.algorithm.batch_size,
        "max_nodes": cfg.env.layout.max_nodes,
        "map_size": [cfg.env.map_width, cfg.env.map_height],
        "collect_steps_per_s": round(frames / collect_s, 1),
        "collector_start_s": round(start_s, 1),
        "collected_frames": frames,
        "mean_nodes": round(nodes / max(node_samples, 1), 1),
        "updates_per_s": round(updates / update_s, 3),
        "update_ms": round(1e3 * update_s / updates, 1),
        "sample_ms": round(1e3 * sample_total / updates, 2),
        "bytes_per_transition": per,
        "buffer_gib": round(per * cfg.replay_buffer.size / 2**30, 3),
        "learner_threads": threads,
        "cpu_count": os.cpu_count(),
        "torch": torch.__version__,
        "machine": platform.processor() or platform.machine(),
    }


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", nargs="+", default=["default", "cpu"],
                        help="experiment presets (default = conf/train.yaml alone), e.g. default cpu paper smoke")
    parser.add_argument("--workers", type=int, default=None, help="override collector.workers")
    parser.add_argument("--seconds", type=float, default=20.0, help="collection time per preset")
    parser.add_argument("--update-seconds", type=float, default=None,
                        help="update time per preset (default: --seconds)")
    parser.add_argument("--threads", type=int, default=None, help="learner torch threads")
    parser.add_argument("--override", action="append", default=[], help="extra Hydra override (repeatable)")
    args = parser.parse_args(argv)
    if args.update_seconds is None:
        args.update_seconds = args.seconds
    results = []
    for preset in args.preset:
        result = measure(preset, args)
        print(json.dumps(result), flush=True)
        results.append(result)
    return results


if __name__ == "__main__":
    main()
