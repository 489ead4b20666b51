"""``grate-plots``: learning curves of a training run, as a PNG.

Usage::

    grate-plots RUN_DIR                           # writes RUN_DIR/learning_curves.png
    grate-plots RUN_DIR --out curves.png --smooth 20
    grate-plots RUN_DIR --reference utility=results/utility/summary.json --reference nearest=1285
    python -m grate.cli.plots RUN_DIR             # the same
    grate-plots --curve EVAL_DIR [EVAL_DIR ...] --out docs/learning_curve.png --reference ...

``--curve`` draws :func:`grate.training.plots.plot_evaluation_curve` from ``grate-eval``
folders (their ``summary.json``), one per saved stage of a policy, instead of a run's logs.

See :func:`grate.training.plots.plot_learning_curves` for the panels. Needs matplotlib
(``pip install 'grate[plot]'``).
"""

from __future__ import annotations

import argparse
import json
import logging
from collections.abc import Sequence
from pathlib import Path

from grate.training.plots import plot_evaluation_curve, plot_learning_curves

__all__ = ["main", "run"]


def main(argv: Sequence[str] | None = None) -> None:
    """Command line: ``grate-plots RUN_DIR [--out PNG] [--smooth N]`` (console entry point: it
    returns None, since a returned value would become the process's exit status)."""
    run(argv)


def run(argv: Sequence[str] | None = None) -> Path:
    """:func:`main`'s work; returns the PNG written."""
    parser = argparse.ArgumentParser(prog="grate-plots", description=__doc__.splitlines()[0].split(": ", 1)[1])
    parser.add_argument("run_dir", nargs="?", help="training run folder (grate-train out_dir)")
    parser.add_argument("--curve", nargs="+", default=None, metavar="EVAL_DIR",
                        help="grate-eval folders of saved policy stages: draw distance against training frames")
    parser.add_argument("--out", default=None, help="PNG path (default RUN_DIR/learning_curves.png)")
    parser.add_argument("--smooth", type=int, default=10, help="moving-average window of the training curves")
    parser.add_argument(
        "--reference", action="append", default=[], metavar="LABEL=VALUE",
        help="a horizontal line on the distance panel: a mean distance in px, or the summary.json of a "
        "grate-eval run on the same maps (repeatable)",
    )
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        references = dict(_reference(item) for item in args.reference)
        if args.curve:
            if args.out is None:
                raise ValueError("--curve needs --out PNG")
            summaries = {folder: _summary(folder) for folder in args.curve}
            return plot_evaluation_curve(summaries, args.out, references=references)
        if args.run_dir is None:
            raise ValueError("give RUN_DIR, or --curve EVAL_DIR ...")
        return plot_learning_curves(args.run_dir, args.out, smooth=args.smooth, references=references)
    except (FileNotFoundError, ImportError, ValueError) as err:
        raise SystemExit(f"error: {err}") from None


def _summary(folder: str) -> dict:
    path = Path(folder) / "summary.json"
    if not path.is_file():
        raise FileNotFoundError(f"--curve {folder}: no summary.json (a grate-eval out_dir expected)")
    return json.loads(path.read_text())


def _reference(item: str) -> tuple[str, float]:
    """``LABEL=VALUE`` or ``LABEL=PATH/summary.json`` -> ``(LABEL, mean distance)``."""
    label, sep, value = item.partition("=")
    if not sep or not label:
        raise ValueError(f"--reference {item!r}: expected LABEL=VALUE or LABEL=PATH/summary.json")
    try:
        return label, float(value)
    except ValueError:
        pass
    path = Path(value)
    if not path.is_file():
        raise FileNotFoundError(f"--reference {item!r}: {path} is neither a number nor a file")
    summary = json.loads(path.read_text())
    if "distance_mean" not in summary:
        raise ValueError(f"--reference {item!r}: {path} has no 'distance_mean' (not a grate-eval summary.json)")
    return label, float(summary["distance_mean"])


if __name__ == "__main__":
    main()
