"""Per-call time of the planning API (``WaypointPlanner.plan``) in a closed loop on ROS maps.

For each map and planner the simulator plays the SLAM (:func:`grate.planning.run_closed_loop`)
from the map's documented start until the planner reports exploration complete (or the step
cap), and every ``plan`` call is timed: grid parsing, the incremental map and graph update,
the observation, the planner (and guards). Prints JSON: per map and planner the calls, median,
p95, mean and max milliseconds, the first call (which builds the map and graph) apart, and the
run's steps, distance and completion; with the machine's load average, which inflates every
figure on a shared machine.

``--grid planner`` publishes the belief at the planner's 0.1 m scale (the grate-explore
setting); ``--grid native`` simulates the SLAM at the map's own resolution (0.05 / 0.03 m), so
each call also resamples a full-resolution grid (1006 x 1674 cells on the warehouse).

    python benchmarks/plan_speed.py --maps ../shared/maps/ros --starts benchmarks/ros_starts.yaml \
        --planners nearest utility grate --grid native
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
import torch

from grate.maps import ground_truth, load_map, read_map_yaml, read_starts
from grate.planners import LoopGuardConfig
from grate.planning import SimulatedSlam, WaypointPlanner, WaypointPlannerConfig, run_closed_loop


def slam_for(path: Path, start: tuple[float, float], grid: str) -> SimulatedSlam:
    if grid == "planner":
        return SimulatedSlam(load_map(path, start=start))
    occupancy = read_map_yaml(path)
    return SimulatedSlam(ground_truth(occupancy, start, resolution=occupancy.resolution, path=path))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--maps", type=Path, required=True, help="folder of map_server YAML maps")
    parser.add_argument("--starts", type=Path, required=True, help="sidecar of starts (name: [x, y] metres)")
    parser.add_argument("--planners", nargs="+", default=["nearest", "utility", "grate"])
    parser.add_argument("--grid", choices=["planner", "native"], default="native")
    parser.add_argument("--max-steps", type=int, default=600)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--no-guards", action="store_true", help="switch off both guards")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    starts = read_starts(args.starts)
    guards = {} if not args.no_guards else {"back_and_forth_guard": False, "loop_guard": LoopGuardConfig(enabled=False)}
    results = []
    load_before = os.getloadavg()
    for planner_name in args.planners:
        # Warm-up: numba caches, the policy file, torch's first call.
        warm = WaypointPlanner(WaypointPlannerConfig(planner=planner_name, **guards))
        name = sorted(starts)[0]
        run_closed_loop(warm, slam_for(args.maps / f"{name}.yaml", starts[name], args.grid), max_steps=3)
        for name in sorted(starts):
            path = args.maps / f"{name}.yaml"
            if not path.is_file():
                continue
            planner = WaypointPlanner(WaypointPlannerConfig(planner=planner_name, **guards))
            slam = slam_for(path, starts[name], args.grid)
            started = time.perf_counter()
            run = run_closed_loop(planner, slam, max_steps=args.max_steps)
            wall = time.perf_counter() - started
            ms = 1000.0 * run.call_times_s
            rest = ms[1:] if ms.size > 1 else ms
            grid = slam.grid()
            results.append({
                "map": name,
                "planner": planner_name,
                "grid": args.grid,
                "grid_cells": [grid.width, grid.height],
                "grid_resolution_m": grid.resolution,
                "calls": int(ms.size),
                "first_call_ms": float(ms[0]),
                "median_ms": float(np.median(rest)),
                "p95_ms": float(np.percentile(rest, 95)),
                "mean_ms": float(rest.mean()),
                "max_ms": float(rest.max()),
                "completed": run.completed,
                "steps": run.steps,
                "distance_m": run.distance_m,
                "time_s": run.time_s,
                "explored_fraction": run.explored_fraction,
                "graph_nodes": int(planner.episode.graph.num_nodes),
                "wall_s": wall,
            })
    print(json.dumps({
        "benchmark": "plan_speed",
        "threads": args.threads,
        "guards": not args.no_guards,
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
        "cpu_count": os.cpu_count(),
        "results": results,
    }, indent=2))


if __name__ == "__main__":
    main()
