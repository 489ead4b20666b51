"""Evaluate the classical baselines (nearest frontier, utility) and compare them.

The library calls behind ``grate-eval``, without Hydra::

    python examples/evaluate_baselines.py --maps ../shared/maps/dungeon/test --workers 2 --out results/baselines
    python examples/evaluate_baselines.py --count 10          # 10 generated maps

Writes ``<out>/<planner>/{episodes.csv,summary.json}``, ``<out>/compare.md`` and
``<out>/compare.png``. The same through the Hydra app::

    grate-eval -m planner=nearest,utility maps.dir=../shared/maps/dungeon/test workers=2 out_dir=results/sweep
    grate-tables results/sweep --out compare.md --png compare.png
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

from grate.envs import ExplorationEnvConfig
from grate.evaluation import bar_chart, comparison_table, evaluate_planner, summarise, write_episodes_csv, write_summary
from grate.maps import make_map_set
from grate.planners import make_planner
from grate.sim.exploration import SimConfig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--maps", help="folder of PNG maps (default: generated dungeon maps)")
    parser.add_argument("--count", type=int, help="number of maps (default: the whole folder, or 20 generated)")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--decay", type=float, default=None, help="λ of the utility planner, per pixel")
    parser.add_argument("--out", default="results/baselines")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")

    maps = make_map_set(args.maps, args.count if args.maps or args.count else 20)
    env_config = ExplorationEnvConfig(sim=SimConfig(done_rule="coverage"), max_steps=128)  # the benchmark protocol
    out = Path(args.out)
    planners = {
        "nearest": make_planner("nearest"),
        "utility": make_planner("utility", **({} if args.decay is None else {"decay": args.decay})),
    }
    summaries = []
    for name, planner in planners.items():
        start = time.perf_counter()
        results = evaluate_planner(planner, maps, env_config, workers=args.workers, progress=True)
        summary = summarise(results, planner=name, planner_options=planner.options(),
                            wall_time_s=time.perf_counter() - start)
        write_episodes_csv(results, out / name / "episodes.csv")
        write_summary(summary, out / name / "summary.json")
        summaries.append(summary)

    table = comparison_table(summaries)
    (out / "compare.md").write_text(table)
    bar_chart(summaries, out / "compare.png")
    print(table)


if __name__ == "__main__":
    main()
