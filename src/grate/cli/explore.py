"""``grate-explore``: one exploration episode on a generated map or a map file, with a GIF.

The ``grate-eval`` app with other defaults (``conf/explore.yaml``): the utility planner, one
freshly generated dungeon map, a GIF. Prints the travel distance, steps and explored
fraction (and, for a map_server map, the distance in metres)::

    grate-explore                                  # -> outputs/explore/gifs/000_dungeon_0.gif
    grate-explore planner=nearest maps.seed=7 out_dir=outputs/seed7
    grate-explore map=../shared/maps/ros/depot.yaml start=[3.0,7.5] planner=nearest out_dir=outputs/depot

Mistakes end in one line, as in ``grate-eval`` (:mod:`grate.cli.errors`).
"""

from __future__ import annotations

import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig

from grate.cli.errors import check_overrides
from grate.cli.config import CONF_DIR, require_config
from grate.cli.evaluate import run_reporting
from grate.evaluation.metrics import read_episodes_csv


def _explore(cfg: DictConfig) -> None:
    summary = run_reporting("grate-explore", cfg)
    out_dir = Path(summary["out_dir"]) if "out_dir" in summary else Path(cfg.out_dir)
    episode = read_episodes_csv(out_dir / "episodes.csv")[0]
    gifs = sorted((out_dir / "gifs").glob("*.gif"))
    metres = f" ({summary['episodes'][0]['distance_m']:.1f} m)" if summary["episodes"] else ""
    print(
        f"map {episode['map']}: {'explored' if episode['success'] else 'NOT completed'} in "
        f"{episode['steps']} steps, distance {float(episode['distance_px']):.0f} px{metres}, "
        f"explored {100 * float(episode['explored']):.1f} %, "
        f"kinematic time {float(episode['time_s']):.1f} s"
    )
    if gifs:
        print(f"GIF: {gifs[0]}")


def main() -> None:
    """Console-script entry point."""
    require_config("grate-explore", "explore")
    check_overrides("grate-explore", "explore", CONF_DIR, sys.argv[1:])
    hydra.main(config_path=str(CONF_DIR), config_name="explore", version_base=None)(_explore)()


if __name__ == "__main__":
    main()
