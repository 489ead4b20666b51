"""``grate-train-completion``: train the map-completion network of ``planner=lookahead``.

Usage::

    grate-train-completion --out completion.pt                      # 200 generated maps
    grate-train-completion --maps ../shared/maps/dungeon/train --count 800 --workers 2 \\
        --out src/grate/policies/map_completion.pt                  # the shipped network
    grate-eval planner=lookahead planner.completion=completion.pt

The utility planner explores the maps, a share of its states is stored with the map's
ground truth as the label, and the network is fitted to them
(:mod:`grate.training.map_completion`). The output (written atomically) records the
settings, the maps and the final loss in its metadata.

**Interruptions.** Every 500 steps the fit writes its state beside the output
(``OUT.training``, atomically). A run stopped by Ctrl-C or killed continues with the same
command and ``--resume``: the states are collected again (they repeat exactly under the
seed) and the fit goes on from the last saved step, as if never stopped. The state file is
removed once the output is written.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from grate.maps.grid_map import MapFormatError
from grate.maps.map_set import make_map_set
from grate.modules.map_completion import MapCompletionConfig, MapCompletionNet, save_map_completion
from grate.modules.policy_io import CheckpointError
from grate.training.map_completion import CompletionTrainingConfig, collect_completion_states, train_map_completion

__all__ = ["main"]


def main(argv: Sequence[str] | None = None) -> int:
    """Command line entry point (see the module docstring)."""
    defaults = CompletionTrainingConfig()
    parser = argparse.ArgumentParser(prog="grate-train-completion",
                                     description="Train the map-completion network of planner=lookahead.")
    parser.add_argument("--out", required=True, help="the map-completion file to write")
    parser.add_argument("--maps", help="folder of training maps (default: generated maps)")
    parser.add_argument("--count", type=int, default=None, help="number of maps (default: all, or 200 generated)")
    parser.add_argument("--seed", type=int, default=0, help="first generator seed, and the seed of states and crops")
    parser.add_argument("--keep", type=float, default=0.5, help="fraction of each episode's states kept")
    parser.add_argument("--block", type=int, default=MapCompletionConfig.block, help="pixels per block side")
    parser.add_argument("--width", type=int, default=MapCompletionConfig.width, help="channels of the network's stem")
    parser.add_argument("--steps", type=int, default=defaults.steps, help="optimiser steps")
    parser.add_argument("--batch-size", type=int, default=defaults.batch_size, help="crops per step")
    parser.add_argument("--workers", type=int, default=1, help="processes that collect the states")
    parser.add_argument("--resume", action="store_true", help="continue the fit from OUT.training")
    args = parser.parse_args(argv)
    for name in ("steps", "batch_size", "workers", "block", "width"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be at least 1, got {getattr(args, name)}")
    if args.count is not None and args.count < 1:
        parser.error(f"--count must be at least 1, got {args.count}")
    state = Path(args.out).with_name(Path(args.out).name + ".training")
    if state.exists() and not args.resume:
        parser.exit(2, f"{parser.prog}: {state} holds the state of an unfinished fit: add --resume to continue it, "
                       "or delete it to start afresh\n")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    started = time.perf_counter()
    try:
        count = args.count if args.count is not None else (None if args.maps else 200)
        maps = make_map_set(args.maps, count=count, seed=args.seed)
        states = collect_completion_states(list(maps), block=args.block, keep=args.keep, seed=args.seed,
                                           workers=args.workers)
    except (MapFormatError, ValueError, FileNotFoundError) as err:
        parser.exit(2, f"{parser.prog}: {err}\n")
    print(f"collected {len(states)} states on {len(maps)} maps in {time.perf_counter() - started:.0f} s", flush=True)
    config = CompletionTrainingConfig(steps=args.steps, batch_size=args.batch_size, seed=args.seed)
    losses = []
    try:
        net = train_map_completion(states, config,
                                   MapCompletionNet(MapCompletionConfig(block=args.block, width=args.width)),
                                   callback=lambda step, loss: losses.append((step, loss)), checkpoint=state)
    except KeyboardInterrupt:
        print(f"interrupted; the fit's last saved state is {state}: the same command with --resume continues it")
        return 130
    except (ValueError, CheckpointError) as err:
        parser.exit(2, f"{parser.prog}: {err}\n")
    metadata = {
        "training": config.to_dict(),
        "maps": args.maps or f"generated (seed {args.seed})",
        "map_count": len(maps),
        "states": len(states),
        "keep": args.keep,
        "loss": losses[-1][1] if losses else None,  # none logged if the saved state had finished
        "wall_s": round(time.perf_counter() - started, 1),
    }
    path = save_map_completion(net, args.out, metadata)
    state.unlink(missing_ok=True)
    print(f"wrote {path}: {args.steps} steps, {metadata['wall_s']:.0f} s in all")
    return 0


if __name__ == "__main__":
    sys.exit(main())
