"""Trained policies shipped with the package.

Each shipped policy is a policy export (:func:`grate.modules.policy_io.export_policy`) with
its model settings, the observation-layout version it was trained on and its training and
benchmark summary in the file's ``metadata``; the learned planners load it when no
``checkpoint`` is given (``grate-eval planner=grate``).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["SHIPPED_COMPLETION", "SHIPPED_POLICIES", "ship_policy", "shipped_completion", "shipped_policy"]

#: Learned planner name -> file name of its shipped policy in this package.
SHIPPED_POLICIES = {"grate": "grate_cpu.pt", "ariadne": "ariadne_cpu.pt"}


#: File name of the shipped map-completion network (:mod:`grate.modules.map_completion`).
SHIPPED_COMPLETION = "map_completion.pt"


def shipped_completion() -> Path:
    """The shipped map-completion network's file (``planner=lookahead`` without ``completion``).

    Raises:
        FileNotFoundError: the package was installed without it.
    """
    path = resources.files(__name__) / SHIPPED_COMPLETION
    if not path.is_file():
        raise FileNotFoundError(f"this grate installation has no shipped map-completion network "
                                f"({SHIPPED_COMPLETION}); pass planner.completion=FILE")
    return Path(str(path))


def shipped_policy(planner: str) -> Path | None:
    """The shipped policy file of learned planner ``planner``, or None if none is shipped."""
    name = SHIPPED_POLICIES.get(planner)
    if name is None:
        return None
    path = resources.files(__name__) / name
    return Path(str(path)) if path.is_file() else None


def ship_policy(
    policy: str | Path,
    benchmark_summary: str | Path,
    *,
    training: dict | None = None,
    planner: str = "grate",
) -> Path:
    """Copy the policy export ``policy`` into this package as the shipped policy of ``planner``.

    The file's metadata gains ``benchmark`` (the ``summary.json`` of a ``grate-eval`` run of
    this policy) and ``training`` (how it was trained: commands, frames, wall time), so the
    file says what it is wherever it travels.

    Raises:
        KeyError: ``planner`` has no shipped-policy name in :data:`SHIPPED_POLICIES`.
    """
    import json

    import torch

    from grate.modules.policy_io import atomic_save, load_policy

    load_policy(policy)  # refuses anything that is not a loadable policy of this layout
    payload = torch.load(policy, map_location="cpu", weights_only=False)
    payload["metadata"] = {
        **payload.get("metadata", {}),
        "benchmark": json.loads(Path(benchmark_summary).read_text()),
        "training": dict(training or {}),
    }
    return atomic_save(payload, Path(str(resources.files(__name__))) / SHIPPED_POLICIES[planner])
