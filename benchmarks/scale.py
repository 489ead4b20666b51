"""How the env and the learned planner scale with the map: step time, decision time, memory.

For each ``--sizes`` entry (a generated dungeon map of that size, seed ``--seed``) and each
``--maps`` map_server YAML (started at its pose in ``--starts``), explores once with the
nearest-frontier planner through :class:`~grate.envs.ExplorationEnv`, padding and step cap
sized with :func:`~grate.envs.fit_to_maps`, and prints one JSON line per map::

    python benchmarks/scale.py --sizes 640x480 2000x2000 4000x4000 \\
        --maps ../shared/maps/ros/warehouse.yaml --plot scale.png

Fields:
    width, height       map size in px at the planner's 0.1 m per px.
    free_m2             free area of the ground truth (for map_server maps: connected to the start).
    explored_m2         free area seen at the end (``explored_fraction``: of ``free_m2``).
    steps, completed    decisions taken; whether the done rule fired (``max_steps``: the
                        step limit, the env's step cap or ``--max-steps`` if lower;
                        ``capped``: ``--max-steps`` stopped the run before the episode ended).
    nodes               graph nodes at the end (``max_nodes``: the observation's padding).
    step_ms_median/p95  wall time of ``env.step`` (action to next observation), planner excluded.
    reset_ms            wall time of ``env.reset`` (a fresh episode on the map).
    decision_ms_median  a decision of the shipped learned policy (``make_planner("grate")``) as
                        ``grate-eval`` runs it on large maps: the bounded observation
                        (``env.layout.bounded``, at most 320 rows: a window around the robot
                        plus a rarefied rest) built from the episode, and the policy's forward,
                        on every ``--decision-every``-th state of the run, torch.no_grad, one
                        torch thread (``decisions``: how many were timed,
                        ``decision_rows_max``: the most rows shown).
    decision_full_ms_median
                        the forward alone on the whole graph's observation
                        (``decision_nodes_max``: the largest graph among them).
    rss_mb              resident memory (VmRSS of /proc/self/status) at the end of the run;
                        ``rss_reset_mb`` right after the reset, ``rss_peak_mb`` the peak
                        (getrusage ru_maxrss). The process holds torch and the policy too, so
                        ``rss_mb - rss_reset_mb`` is what the exploration adds: the env's state
                        and the policy's working memory on the growing graph.

Each map runs in a fresh process, so that one map's memory does not show in the next one's
RSS. ``--plot PNG`` draws step time, decision time and RSS against the explored area.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import numpy as np

# Start poses of the map_server maps of ../shared/maps/ros.
DEFAULT_STARTS = Path(__file__).resolve().parent / "ros_starts.yaml"


def rss_mb() -> float:
    """Current resident set size in MiB (VmRSS)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def peak_rss_mb() -> float:
    """Peak resident set size in MiB (ru_maxrss is in KiB on Linux)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def parse_size(text: str) -> tuple[int, int]:
    width, _, height = text.lower().partition("x")
    try:
        return int(width), int(height)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a size is WIDTHxHEIGHT in px, got {text!r}") from None


def run_map(spec: dict, options: dict) -> dict:
    """Explore the map of ``spec`` once; returns the JSON row and the traces for the plot.

    ``spec`` is ``{"size": [w, h]}`` for a generated map or ``{"path": yaml, "start": [x, y]}``.
    """
    import dataclasses

    import torch
    from tensordict import TensorDict

    from grate.envs import ExplorationEnv, ExplorationEnvConfig, build_observation, fit_to_maps
    from grate.maps import ListMapSet, generate_dungeon, load_map
    from grate.planners import make_planner
    from grate.sim import SimConfig

    torch.set_num_threads(1)
    nearest = make_planner("nearest")
    learned = make_planner("grate")
    base = ExplorationEnvConfig(sim=SimConfig(done_rule=options["done_rule"]))

    # Warm-up on a small map: numba kernels load from their cache on first use.
    warm = ExplorationEnv(config=base, map_set=ListMapSet([generate_dungeon(0)]))
    td = warm.reset()
    for _ in range(3):
        td = warm.step(nearest(td))["next"]
    with torch.no_grad():
        learned(td.clone())
    del warm, td

    if "size" in spec:
        grid = generate_dungeon(options["seed"], *spec["size"])
    else:
        grid = load_map(spec["path"], start=tuple(spec["start"]))
    metre = grid.resolution or 0.1
    px_m2 = metre * metre
    config = fit_to_maps(base, [grid])
    bounded = dataclasses.replace(base.layout, bounded=True)
    env = ExplorationEnv(config=config, map_set=ListMapSet([grid]))
    limit = config.max_steps if options["max_steps"] is None else min(config.max_steps, options["max_steps"])

    t0 = time.perf_counter()
    td = env.reset()
    reset_s = time.perf_counter() - t0
    rss_reset = rss_mb()
    episode = env.episode
    free_m2 = float(grid.free.sum()) * px_m2

    def explored_m2() -> float:
        return episode.explored_fraction * free_m2

    steps, decisions, decision_nodes, full_decisions, decision_rows = [], [], [], [], []
    trace = {"explored_m2": [], "step_ms": [], "rss_mb": [], "decision_explored_m2": [], "decision_ms": []}
    done = False
    while not done and len(steps) < limit:
        if len(steps) % options["decision_every"] == 0:
            observation = td.clone()
            with torch.no_grad():
                t0 = time.perf_counter()
                learned(observation)
                full_decisions.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                shown = build_observation(episode, bounded)
                learned(TensorDict({k: torch.from_numpy(v) for k, v in shown.items()}, batch_size=()))
                decisions.append(time.perf_counter() - t0)
            decision_nodes.append(int(td["node_count"].item()))
            decision_rows.append(int(shown["node_count"][0]))
            trace["decision_explored_m2"].append(explored_m2())
            trace["decision_ms"].append(1e3 * decisions[-1])
        td = nearest(td)
        t0 = time.perf_counter()
        td = env.step(td)["next"]
        steps.append(time.perf_counter() - t0)
        done = bool(td["done"].item())
        trace["explored_m2"].append(explored_m2())
        trace["step_ms"].append(1e3 * steps[-1])
        trace["rss_mb"].append(rss_mb())

    step_ms = 1e3 * np.asarray(steps)
    row = {
        "map": grid.name,
        "width": grid.width,
        "height": grid.height,
        "free_m2": round(free_m2, 1),
        "explored_m2": round(explored_m2(), 1),
        "explored_fraction": round(episode.explored_fraction, 4),
        "steps": len(steps),
        "completed": bool(td["terminated"].item()),
        "capped": not done and len(steps) < config.max_steps,
        "max_steps": limit,
        "nodes": episode.graph.num_nodes,
        "max_nodes": config.layout.max_nodes,
        "step_ms_median": round(float(np.median(step_ms)), 3),
        "step_ms_p95": round(float(np.percentile(step_ms, 95)), 3),
        "reset_ms": round(1e3 * reset_s, 1),
        "decision_ms_median": round(1e3 * float(np.median(decisions)), 2),
        "decisions": len(decisions),
        "decision_rows_max": max(decision_rows),
        "decision_full_ms_median": round(1e3 * float(np.median(full_decisions)), 2),
        "decision_nodes_max": max(decision_nodes),
        "rss_reset_mb": round(rss_reset, 1),
        "rss_mb": round(rss_mb(), 1),
        "rss_peak_mb": round(peak_rss_mb(), 1),
        "done_rule": options["done_rule"],
    }
    return {"row": row, "trace": trace}


def plot(results: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    for result in results:
        row, trace = result["row"], result["trace"]
        label = f"{row['map']} {row['width']}x{row['height']}"
        # Single steps are noisy on a busy machine; a running median shows the trend.
        window = 25
        step = np.asarray(trace["step_ms"])
        smooth = np.array([np.median(step[max(0, i - window + 1) : i + 1]) for i in range(len(step))])
        axes[0].plot(trace["explored_m2"], smooth, label=label)
        axes[1].plot(trace["decision_explored_m2"], trace["decision_ms"], marker=".", label=label)
        axes[2].plot(trace["explored_m2"], trace["rss_mb"], label=label)
    for ax, title in zip(axes, ["env step (ms, running median of 25)", "learned decision (ms)", "RSS (MiB)"]):
        ax.set_xlabel("explored area (m²)")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", nargs="*", type=parse_size, default=[(640, 480), (2000, 2000)],
                        help="generated map sizes WIDTHxHEIGHT in px")
    parser.add_argument("--maps", nargs="*", type=Path, default=[], help="map_server YAML maps")
    parser.add_argument("--starts", type=Path, default=DEFAULT_STARTS,
                        help="start poses in metres of the --maps, by map name")
    parser.add_argument("--seed", type=int, default=0, help="generator seed of the sized maps")
    parser.add_argument("--max-steps", type=int, default=None,
                        help="stop each run after this many steps (the row says capped)")
    parser.add_argument("--decision-every", type=int, default=10,
                        help="time the learned planner on every n-th observation")
    parser.add_argument("--done-rule", choices=["frontier", "coverage", "explored"], default="frontier")
    parser.add_argument("--plot", type=Path, default=None, help="PNG of the traces")
    args = parser.parse_args(argv)

    specs: list[dict] = [{"size": list(size)} for size in args.sizes]
    if args.maps:
        from grate.maps import read_starts

        starts = read_starts(args.starts)
        for path in args.maps:
            if path.stem not in starts:
                parser.error(f"{args.starts} has no start for map {path.stem!r}")
            specs.append({"path": str(path), "start": list(starts[path.stem])})
    options = {
        "seed": args.seed,
        "max_steps": args.max_steps,
        "decision_every": args.decision_every,
        "done_rule": args.done_rule,
    }
    results = []
    for spec in specs:
        with ProcessPoolExecutor(max_workers=1, mp_context=get_context("spawn")) as pool:
            result = pool.submit(run_map, spec, options).result()
        print(json.dumps(result["row"]), flush=True)
        results.append(result)
    if args.plot is not None:
        plot(results, args.plot)
    return 0


if __name__ == "__main__":
    sys.exit(main())
