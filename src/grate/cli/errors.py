"""How the apps report mistakes: one line naming the problem, a non-zero exit, no traceback.

Two kinds of mistake reach a user:

* **config mistakes** (a misspelt key, a wrong type, an unknown planner or model): Hydra finds
  them while composing the config and would print several lines of its internals.
  :func:`check_overrides` composes the config once before Hydra runs the app and turns the
  error into one line.
* **input mistakes** found while running (a negative count, a missing or empty map folder, a
  text file as a checkpoint, an output folder that already holds a run): the library raises
  one of :data:`USER_ERRORS` with a message in the user's terms; :func:`report_errors` prints
  it as one line.

``HYDRA_FULL_ERROR=1`` keeps the full traceback of both, as it does in Hydra itself. Exit
codes: 1 for a mistake, 130 for an interruption (Ctrl-C) that could not finish cleanly.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn, TypeVar

from grate.maps import MapFormatError
from grate.modules.policy_io import CheckpointError
from grate.planners.base import UnknownPlannerError

__all__ = ["USER_ERRORS", "check_overrides", "fail", "full_error", "one_line", "report_errors"]

USER_ERRORS: tuple[type[BaseException], ...] = (
    CheckpointError,
    MapFormatError,
    UnknownPlannerError,
    FileNotFoundError,
    FileExistsError,
    NotADirectoryError,
    ValueError,
)
"""Exceptions whose message describes a mistake in the input (everything else is a bug and
keeps its traceback)."""

EXIT_ERROR = 1
EXIT_INTERRUPTED = 130

T = TypeVar("T")


def full_error() -> bool:
    """``HYDRA_FULL_ERROR=1``: show tracebacks instead of one-line messages."""
    return os.environ.get("HYDRA_FULL_ERROR", "") not in ("", "0")


def one_line(err: BaseException | str) -> str:
    """The message of ``err`` on one line (a ``KeyError``'s quotes removed)."""
    if isinstance(err, KeyError) and err.args:
        text = str(err.args[0])
    else:
        text = str(err) or type(err).__name__
    return "; ".join(line.strip() for line in text.splitlines() if line.strip())


def fail(prog: str, message: str, code: int = EXIT_ERROR) -> NoReturn:
    """Print ``prog: message`` to stderr and exit with ``code``."""
    sys.stderr.write(f"{prog}: {message}\n")
    sys.stderr.flush()
    raise SystemExit(code)


def report_errors(prog: str, func: Callable[..., T], *args: Any, **kwargs: Any) -> T:
    """``func(*args, **kwargs)``, with :data:`USER_ERRORS` reported by :func:`fail`."""
    try:
        return func(*args, **kwargs)
    except USER_ERRORS as err:
        if full_error():
            raise
        fail(prog, one_line(err))


# Hydra flags after which the arguments are not plain overrides of the app's config (sweeps,
# help, shell completion, another config): Hydra handles those itself.
def _plain_overrides(argv: Sequence[str]) -> bool:
    return not any(arg.startswith("-") for arg in argv)


def _describe(err: BaseException) -> str:
    """A Hydra/OmegaConf composition error as one line: what failed and why."""
    from hydra.errors import MissingConfigException

    text = str(err)
    if isinstance(err, MissingConfigException):
        # "Could not find 'planner/nearset'\n\nAvailable options in 'planner':\n\tariadne\n..."
        head = text.split("\n\n", 1)[0].strip()
        options = [line.strip() for line in text.splitlines()
                   if line.startswith("\t") and not line.strip().endswith("_schema") and "=" not in line]
        return f"{one_line(head)}; available: {', '.join(options)}" if options else one_line(head)
    parts = [text.splitlines()[0].strip() if text.strip() else type(err).__name__]
    cause = err.__cause__
    if cause is not None and str(cause).strip():
        parts.append(str(cause).strip().splitlines()[0].strip())
    return ": ".join(part.rstrip(".") for part in parts)


def check_overrides(prog: str, config_name: str, conf_dir: Path, argv: Sequence[str]) -> None:
    """Compose ``config_name`` with the command-line overrides ``argv``; exit with one line if
    Hydra refuses them (unknown key, wrong type, unknown group option).

    Arguments with Hydra flags (``-m``, ``--cfg``, ``--config-dir``, ...) are left to Hydra.
    """
    if not _plain_overrides(argv) or full_error():
        return
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    if GlobalHydra.instance().is_initialized():  # inside another Hydra context (tests): leave it
        return
    try:
        with initialize_config_dir(str(conf_dir), version_base="1.3"):
            compose(config_name, overrides=list(argv), return_hydra_config=True)
    except (HydraException, OmegaConfBaseException) as err:
        fail(prog, _describe(err))
