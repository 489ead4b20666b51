"""``grate-average``: the weighted mean of several policies' weights, as one policy export.

For actors fine-tuned from one parent (for instance two training stages started from the
same checkpoint), whose mean can beat each of them::

    grate-average OUT.pt A.pt B.pt [C.pt ...] [--weights 1 1 2]
    python -m grate.cli.average OUT.pt A.pt B.pt      # the same

Each input is a policy export or a training checkpoint of one model; the output loads
wherever a policy file does (``grate-eval planner=grate planner.checkpoint=OUT.pt``).
See :func:`grate.modules.average_policies`.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from grate.modules.policy_io import CheckpointError, average_policies

__all__ = ["main"]


def main(argv: Sequence[str] | None = None) -> int:
    """Command line entry point (see the module docstring)."""
    parser = argparse.ArgumentParser(
        prog="grate-average",
        description="Average the actor weights of policy files of one model into a policy export.",
    )
    parser.add_argument("out", help="the policy export to write")
    parser.add_argument("paths", nargs="+", help="policy exports or training checkpoints of one model")
    parser.add_argument("--weights", nargs="+", type=float, help="one weight per input (default: equal)")
    args = parser.parse_args(argv)
    try:
        path = average_policies(args.paths, args.out, weights=args.weights)
    except (CheckpointError, ValueError) as err:
        parser.exit(2, f"{parser.prog}: {err}\n")
    print(f"wrote {path}: the mean of {len(args.paths)} policies")
    return 0


if __name__ == "__main__":
    sys.exit(main())
