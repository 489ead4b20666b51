"""Trained policies shipped with the package.

Each shipped policy is a policy export (:func:`grate.modules.policy_io.export_policy`) with
its model settings, the observation-layout version it was trained on and its training and
benchmark summary in the file's ``metadata``; the learned planners load it when no
``checkpoint`` is given (``grate-eval planner=grate``).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["SHIPPED_POLICIES", "shipped_policy"]

#: Learned planner name -> file name of its shipped policy in this package.
SHIPPED_POLICIES = {"grate": "grate_cpu.pt"}


def shipped_policy(planner: str) -> Path | None:
    """The shipped policy file of learned planner ``planner``, or None if none is shipped."""
    name = SHIPPED_POLICIES.get(planner)
    if name is None:
        return None
    path = resources.files(__name__) / name
    return Path(str(path)) if path.is_file() else None
