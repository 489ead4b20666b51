"""Decision time of a planner: wall time of each planner call on the env's observations.

Runs one episode per map through ``env.rollout`` (benchmark done rule, 128-step cap), times
every call of the planner module and prints one JSON line with the median and p95 in ms.
The first episode is a warm-up (numba compilation, caches) and is not counted. Example::

    python benchmarks/planner_speed.py --planner oracle --maps ../shared/maps/dungeon/test --count 20
    python benchmarks/planner_speed.py --planner utility --option first_hop=nearest --maps ../shared/maps/dungeon/test

``--option KEY=VALUE`` (repeatable) passes a planner option; the value is read as YAML
(``3`` an int, ``null`` None, ``nearest`` a string).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch
import yaml

from grate.envs import ExplorationEnv
from grate.planners import make_planner
from grate.planners.episode import attach_planner
from grate.sim import SimConfig


class _Timed(torch.nn.Module):
    """Calls the planner and records how long each call took."""

    def __init__(self, planner):
        super().__init__()
        self.planner = planner
        self.seconds: list[float] = []

    def forward(self, tensordict):
        start = time.perf_counter()
        out = self.planner(tensordict)
        self.seconds.append(time.perf_counter() - start)
        return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--planner", required=True, help="registered planner name")
    parser.add_argument("--maps", default=None, help="folder of PNG maps (default: generated maps)")
    parser.add_argument("--count", type=int, default=20, help="timed episodes (one per map, after one warm-up)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--option", action="append", default=[], metavar="KEY=VALUE", help="a planner option (repeatable)")
    args = parser.parse_args()
    options = {}
    for item in args.option:
        key, sep, value = item.partition("=")
        if not sep or not key:
            parser.error(f"--option {item!r}: expected KEY=VALUE")
        options[key] = yaml.safe_load(value)
    torch.set_num_threads(args.threads)

    env = ExplorationEnv(args.maps, map_count=args.count + 1, max_steps=128, sim=SimConfig(done_rule="coverage"))
    planner = make_planner(args.planner, **options)
    attach_planner(planner, env)
    timed = _Timed(planner)
    steps = []
    for episode in range(args.count + 1):
        if episode == 1:
            timed.seconds.clear()
        rollout = env.rollout(128, policy=timed, break_when_any_done=True)
        steps.append(rollout.shape[0])
    ms = 1e3 * np.asarray(timed.seconds)
    print(
        json.dumps(
            {
                "planner": args.planner,
                "options": options,
                "episodes": args.count,
                "decisions": int(ms.size),
                "decision_ms_median": round(float(np.median(ms)), 2),
                "decision_ms_p95": round(float(np.percentile(ms, 95)), 2),
                "decision_ms_max": round(float(ms.max()), 2),
            }
        )
    )


if __name__ == "__main__":
    main()
