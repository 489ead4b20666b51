"""Open-route solvers on 5–40 points: grate's exact / 2-opt solver against OR-Tools.

Random instances (points uniform in a 300 px square, Euclidean distances, open route from
point 0). For each size, prints one JSON line with the median solve time and the mean route
length relative to the best of the two solvers. OR-Tools' routing solver runs with the
path-cheapest-arc first solution and guided local search under ``--ortools-ms`` per
instance (its open end: a dummy depot at distance 0). Needs ``pip install ortools``::

    python benchmarks/route_solvers.py --sizes 5 10 20 40 --instances 30
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from grate.planners.routing import route_length, solve_open_route


def ortools_open_route(dist: np.ndarray, time_limit_ms: int) -> np.ndarray:
    """OR-Tools' routing solver on the open route from point 0 (integer costs, 0.01 px)."""
    from ortools.constraint_solver import pywrapcp, routing_enums_pb2

    m = dist.shape[0]
    # Node m is the end depot: reaching it costs nothing, so the route may end anywhere.
    cost = np.zeros((m + 1, m + 1), dtype=np.int64)
    cost[:m, :m] = np.rint(100 * dist)
    manager = pywrapcp.RoutingIndexManager(m + 1, 1, [0], [m])
    routing = pywrapcp.RoutingModel(manager)
    table = cost.tolist()
    callback = routing.RegisterTransitCallback(lambda i, j: table[manager.IndexToNode(i)][manager.IndexToNode(j)])
    routing.SetArcCostEvaluatorOfAllVehicles(callback)
    params = pywrapcp.DefaultRoutingSearchParameters()
    params.first_solution_strategy = routing_enums_pb2.FirstSolutionStrategy.PATH_CHEAPEST_ARC
    params.local_search_metaheuristic = routing_enums_pb2.LocalSearchMetaheuristic.GUIDED_LOCAL_SEARCH
    params.time_limit.FromMilliseconds(time_limit_ms)
    solution = routing.SolveWithParameters(params)
    order, index = [], routing.Start(0)
    while not routing.IsEnd(index):
        order.append(manager.IndexToNode(index))
        index = solution.Value(routing.NextVar(index))
    return np.array(order, dtype=np.int64)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[5, 10, 20, 40])
    parser.add_argument("--instances", type=int, default=30)
    parser.add_argument("--ortools-ms", type=int, default=20, help="OR-Tools time limit per instance")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    for m in args.sizes:
        times = {"grate": [], "ortools": []}
        lengths = {"grate": [], "ortools": []}
        for _ in range(args.instances):
            points = rng.uniform(0, 300, (m, 2))
            dist = np.hypot(*(points[:, None] - points[None]).transpose(2, 0, 1))
            for name, solve in (("grate", solve_open_route), ("ortools", lambda d: ortools_open_route(d, args.ortools_ms))):
                start = time.perf_counter()
                order = solve(dist)
                times[name].append(time.perf_counter() - start)
                lengths[name].append(route_length(dist, order))
        best = np.minimum(lengths["grate"], lengths["ortools"])
        print(
            json.dumps(
                {
                    "points": m,
                    "instances": args.instances,
                    **{f"{n}_ms_median": round(1e3 * float(np.median(times[n])), 3) for n in times},
                    **{f"{n}_length_vs_best": round(float(np.mean(np.asarray(lengths[n]) / best)), 4) for n in lengths},
                }
            )
        )


if __name__ == "__main__":
    main()
