"""Speed of ExplorationEnv: reset and step wall time (a step = action → next observation).

Prints one JSON line. Example::

    python benchmarks/env_speed.py --maps ../shared/maps/dungeon/test --count 20 --steps 128
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from grate.envs import ExplorationEnv


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--maps", default=None, help="folder of PNG maps (default: generated maps)")
    parser.add_argument("--count", type=int, default=10, help="episodes (one per map)")
    parser.add_argument("--steps", type=int, default=128, help="max steps per episode")
    parser.add_argument(
        "--policy",
        choices=["random", "nearest", "utility"],
        default="random",
        help="random valid actions, or a classical planner (its own time is not counted)",
    )
    parser.add_argument("--done-rule", choices=["frontier", "coverage"], default="frontier")
    parser.add_argument("--context", action="store_true", help="observation layout 3 (the belief-context columns)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    from grate.envs import ExplorationEnvConfig, ObservationLayout
    from grate.sim import SimConfig

    layout = ObservationLayout(max_nodes=ExplorationEnvConfig().layout.max_nodes, context=args.context)
    env = ExplorationEnv(
        args.maps, seed=args.seed, max_steps=args.steps, sim=SimConfig(done_rule=args.done_rule), layout=layout
    )
    # Warm-up: numba kernels load from their cache (or compile) on first use.
    td = env.reset()
    env.step(env.rand_action(td))

    planner = None
    if args.policy != "random":
        from grate.planners import make_planner

        planner = make_planner(args.policy)
    resets, steps, nodes = [], [], []
    generator = torch.Generator().manual_seed(args.seed)
    for episode in range(args.count):
        t0 = time.perf_counter()
        td = env.reset()
        resets.append(time.perf_counter() - t0)
        for _ in range(args.steps):
            if planner is None:
                mask = td["action_mask"].to(torch.float32)
                td["action"] = torch.multinomial(mask, 1, generator=generator).squeeze(-1)
            else:
                td = planner(td)
            t0 = time.perf_counter()
            td = env.step(td)["next"]
            steps.append(time.perf_counter() - t0)
            if td["done"].item():
                break
        nodes.append(int(td["node_count"].item()))
    result = {
        "maps": args.maps or "generated",
        "episodes": args.count,
        "policy": args.policy,
        "context": args.context,
        "threads": args.threads,
        "steps_total": len(steps),
        "reset_ms_median": 1e3 * float(np.median(resets)),
        "reset_ms_p95": 1e3 * float(np.percentile(resets, 95)),
        "step_ms_median": 1e3 * float(np.median(steps)),
        "step_ms_p95": 1e3 * float(np.percentile(steps, 95)),
        "step_ms_mean": 1e3 * float(np.mean(steps)),
        "final_nodes_median": float(np.median(nodes)),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
