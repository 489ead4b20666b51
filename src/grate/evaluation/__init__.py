"""Evaluation: the episode runner, metrics, comparison tables and the ``grate-eval`` app.

The Hydra app lives in :mod:`grate.evaluation.app` and is not imported here, so the
library can be used without composing configs.
"""

from grate.evaluation.metrics import (
    SUMMARY_KEYS,
    read_episodes_csv,
    read_summary,
    summarise,
    write_episodes_csv,
    write_summary,
)
from grate.evaluation.runner import EPISODE_COLUMNS, EpisodeResult, evaluate_planner, run_episode

_TABLES = ("bar_chart", "comparison_table", "find_summaries", "summary_label")


def __getattr__(name):
    # Lazy, so that ``python -m grate.evaluation.tables`` does not import the module twice.
    if name in _TABLES:
        from grate.evaluation import tables

        return getattr(tables, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "EPISODE_COLUMNS",
    "SUMMARY_KEYS",
    "EpisodeResult",
    "bar_chart",
    "comparison_table",
    "evaluate_planner",
    "find_summaries",
    "read_episodes_csv",
    "read_summary",
    "run_episode",
    "summarise",
    "summary_label",
    "write_episodes_csv",
    "write_summary",
]
