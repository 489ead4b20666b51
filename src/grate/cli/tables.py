"""``grate-tables``: comparison tables (markdown) and bar charts (PNG) from evaluation summaries.

Merges the ``summary.json`` of several evaluation folders (a folder without one is searched
recursively, so a whole ``-m`` sweep folder works)::

    grate-tables DIR1 DIR2 ... --out compare.md --png compare.png --milestones-png explored.png
    python -m grate.cli.tables DIR1 DIR2 ...      # the same

The first summary is the baseline of the distance and time ratio columns
(``--baseline NAME`` picks another by planner label). A second table gives the distance
each planner had travelled when it had explored 50, 80, 90 and 95 % of the map.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from grate.evaluation.metrics import read_summary
from grate.evaluation.tables import (
    bar_chart,
    comparison_table,
    find_summaries,
    milestone_chart,
    milestone_table,
    summary_label,
)

__all__ = ["main"]


def main(argv: Sequence[str] | None = None) -> int:
    """Command line entry point (see the module docstring)."""
    parser = argparse.ArgumentParser(
        prog="grate-tables",
        description="Merge evaluation summaries into a markdown comparison table and a bar chart.",
    )
    parser.add_argument("paths", nargs="+", help="evaluation output folders or summary.json files")
    parser.add_argument("--out", help="write the markdown table here (default: print it)")
    parser.add_argument("--png", help="write a bar chart PNG here")
    parser.add_argument("--milestones-png", help="write a PNG of explored fraction against distance here")
    parser.add_argument("--baseline", help="planner label of the ratio baseline (default: the first)")
    args = parser.parse_args(argv)
    try:
        files = find_summaries(args.paths)
    except FileNotFoundError as err:
        parser.error(str(err))
    summaries = [read_summary(f) for f in files]
    baseline = 0
    if args.baseline is not None:
        labels = [summary_label(s) for s in summaries]
        matches = [i for i, label in enumerate(labels) if args.baseline in (label, label.split(" (")[0])]
        if not matches:
            parser.error(f"--baseline {args.baseline!r} matches none of {labels}")
        baseline = matches[0]
    table = comparison_table(summaries, baseline=baseline)
    milestones = milestone_table(summaries)
    if milestones is not None:
        table += "\n" + milestones
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(table)
    else:
        sys.stdout.write(table)
    if args.png:
        bar_chart(summaries, args.png)
    if args.milestones_png:
        try:
            milestone_chart(summaries, args.milestones_png)
        except ValueError as err:
            parser.error(str(err))
    return 0


if __name__ == "__main__":
    sys.exit(main())
