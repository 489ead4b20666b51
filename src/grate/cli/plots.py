"""``grate-plots``: learning curves of a training run, as a PNG.

Usage::

    grate-plots RUN_DIR                           # writes RUN_DIR/learning_curves.png
    grate-plots RUN_DIR --out curves.png --smooth 20
    python -m grate.cli.plots RUN_DIR             # the same

See :func:`grate.training.plots.plot_learning_curves` for the panels. Needs matplotlib
(``pip install 'grate[plot]'``).
"""

from __future__ import annotations

import argparse
import logging
from collections.abc import Sequence
from pathlib import Path

from grate.training.plots import plot_learning_curves

__all__ = ["main"]


def main(argv: Sequence[str] | None = None) -> Path:
    """Command line: ``grate-plots RUN_DIR [--out PNG] [--smooth N]``."""
    parser = argparse.ArgumentParser(prog="grate-plots", description=__doc__.splitlines()[0].split(": ", 1)[1])
    parser.add_argument("run_dir", help="training run folder (grate-train out_dir)")
    parser.add_argument("--out", default=None, help="PNG path (default RUN_DIR/learning_curves.png)")
    parser.add_argument("--smooth", type=int, default=10, help="moving-average window of the training curves")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        return plot_learning_curves(args.run_dir, args.out, smooth=args.smooth)
    except (FileNotFoundError, ImportError) as err:
        raise SystemExit(f"error: {err}") from None


if __name__ == "__main__":
    main()
