"""Evaluation: the episode runner, metrics and comparison tables.

The ``grate-eval``, ``grate-explore`` and ``grate-tables`` apps live in :mod:`grate.cli`.
"""

from grate.evaluation.metrics import (
    SUMMARY_KEYS,
    EpisodeLog,
    map_names,
    milestone_key,
    read_episode_results,
    read_episodes_csv,
    read_summary,
    summarise,
    write_episodes_csv,
    write_summary,
)
from grate.evaluation.runner import (
    EPISODE_COLUMNS,
    EXPLORED_MILESTONES,
    EpisodeResult,
    evaluate_planner,
    milestone_column,
    milestone_distances,
    run_episode,
)
from grate.evaluation.tables import bar_chart, comparison_table, find_summaries, milestone_table, summary_label


__all__ = [
    "EPISODE_COLUMNS",
    "EXPLORED_MILESTONES",
    "SUMMARY_KEYS",
    "EpisodeLog",
    "map_names",
    "read_episode_results",
    "EpisodeResult",
    "bar_chart",
    "comparison_table",
    "evaluate_planner",
    "find_summaries",
    "milestone_column",
    "milestone_distances",
    "milestone_key",
    "milestone_table",
    "read_episodes_csv",
    "read_summary",
    "run_episode",
    "summarise",
    "summary_label",
    "write_episodes_csv",
    "write_summary",
]
