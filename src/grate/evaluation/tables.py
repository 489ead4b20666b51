"""Comparison tables (markdown) and bar charts (PNG) from evaluation summaries.

The first summary is the baseline of the distance and time ratio columns. Command line:
``grate-tables DIR1 DIR2 ...`` (:mod:`grate.cli.tables`).
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from grate.evaluation.metrics import milestone_key
from grate.evaluation.runner import EXPLORED_MILESTONES

__all__ = ["bar_chart", "comparison_table", "find_summaries", "milestone_chart", "milestone_table", "summary_label"]

logger = logging.getLogger(__name__)


def _missing(value: Any) -> bool:
    """A summary value that was not measured: null in ``summary.json``, NaN in memory."""
    return value is None or (isinstance(value, float) and math.isnan(value))


def _num(value: Any, digits: int) -> str:
    return "–" if _missing(value) else f"{value:.{digits}f}"


#: ``summary.json`` keys of the mean distance at each explored-fraction milestone.
_MILESTONE_MEANS = tuple(milestone_key(q) for q in EXPLORED_MILESTONES)


def _records_milestones(summary: Mapping[str, Any]) -> bool:
    """Whether ``summary`` was written by a grate-eval that records milestones."""
    return _MILESTONE_MEANS[0] in summary


#: Planner options left out of a row label at these values (greedy, Dijkstra's first hop).
_UNLABELLED = {"temperature": 0.0, "first_hop": "path"}


def summary_label(summary: Mapping[str, Any]) -> str:
    """``summary["label"]`` if set, else the planner name with its options, those at the
    values of ``_UNLABELLED`` left out, e.g. ``utility (decay=0.01)``."""
    if summary.get("label"):
        return str(summary["label"])
    options = {k: v for k, v in (summary.get("planner_options") or {}).items()
               if not (k in _UNLABELLED and v == _UNLABELLED[k])}
    extra = ", ".join(f"{k}={v}" for k, v in options.items())
    return f"{summary['planner']} ({extra})" if extra else str(summary["planner"])


def _ratio(value: Any, base: Any) -> str:
    if value is None or base is None or not base:
        return "–"
    return f"{value / base:.2f}"


def comparison_table(summaries: Sequence[Mapping[str, Any]], baseline: int = 0) -> str:
    """A markdown table with one row per summary.

    Columns: planner, maps, success rate, distance mean ± std (px), distance ratio to the
    baseline, steps, time mean ± std (s), time ratio, mean velocity (m/s), mean heading
    change (deg), wall time (s).

    Args:
        summaries: evaluation summaries (as written to ``summary.json``).
        baseline: index of the summary the ratio columns divide by.
    """
    if not summaries:
        raise ValueError("comparison_table needs at least one summary")
    base = summaries[baseline]
    header = (
        "| Planner | Maps | Success | Distance (px) | Dist. ratio | Steps | Time (s) | Time ratio "
        "| Velocity (m/s) | Heading change (°) | Wall (s) |"
    )
    lines = [header, "|" + "---|" * (header.count("|") - 1)]
    for s in summaries:
        lines.append(
            "| "
            + " | ".join(
                [
                    summary_label(s),
                    str(s.get("n_maps", "–")),
                    _num(100.0 * s["success_rate"], 1) + " %" if s.get("success_rate") is not None else "–",
                    f"{_num(s.get('distance_mean'), 0)} ± {_num(s.get('distance_std'), 0)}",
                    _ratio(s.get("distance_mean"), base.get("distance_mean")),
                    _num(s.get("steps_mean"), 1),
                    f"{_num(s.get('time_mean_s'), 1)} ± {_num(s.get('time_std_s'), 1)}",
                    _ratio(s.get("time_mean_s"), base.get("time_mean_s")),
                    _num(s.get("velocity_mean_mps"), 2),
                    _num(s.get("heading_change_mean_deg"), 1),
                    _num(s.get("wall_time_s"), 1),
                ]
            )
            + " |"
        )
    return "\n".join(lines) + "\n"


def milestone_table(summaries: Sequence[Mapping[str, Any]]) -> str | None:
    """A markdown table of the mean distance travelled by the time each explored fraction of
    :data:`~grate.evaluation.runner.EXPLORED_MILESTONES` was first reached (over the episodes
    that reached it), and at the end of the successful episodes; None when no summary
    records milestones (summaries written before they were).
    """
    if not any(map(_records_milestones, summaries)):
        return None
    header = "| Planner | Maps | " + " | ".join(f"{round(100 * q)} % explored (px)" for q in EXPLORED_MILESTONES)
    header += " | Done, successful (px) |"
    lines = [header, "|" + "---|" * (header.count("|") - 1)]
    for s in summaries:
        cells = [summary_label(s), str(s.get("n_maps", "–"))]
        cells += [_num(s.get(key), 0) for key in _MILESTONE_MEANS]
        cells.append(_num(s.get("distance_success_mean"), 0))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _pyplot(what: str):
    try:
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt
    except ImportError as err:  # pragma: no cover - depends on the environment
        raise ImportError(f"{what} need matplotlib; install the plot extra: pip install 'grate[plot]'") from err
    return plt


def _save(plt, fig, path: str | os.PathLike) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def bar_chart(summaries: Sequence[Mapping[str, Any]], path: str | os.PathLike) -> Path:
    """A PNG with three bar panels: distance (px), time (s), both with ± std error bars,
    and success rate (%).

    Raises:
        ImportError: matplotlib is missing (install the ``plot`` extra: ``pip install grate[plot]``).
    """
    plt = _pyplot("bar charts")
    labels = [summary_label(s) for s in summaries]
    panels = [
        ("Travel distance (px)", "distance_mean", "distance_std", 1.0),
        ("Travel time (s)", "time_mean_s", "time_std_s", 1.0),
        ("Success (%)", "success_rate", None, 100.0),
    ]
    fig, axes = plt.subplots(1, len(panels), figsize=(4.0 * len(panels), 3.6), squeeze=False)
    x = range(len(summaries))
    for ax, (title, key, err_key, scale) in zip(axes[0], panels):
        values = [(s.get(key) or 0.0) * scale for s in summaries]
        errors = [(s.get(err_key) or 0.0) * scale for s in summaries] if err_key else None
        ax.bar(x, values, yerr=errors, capsize=4, color=[f"C{i % 10}" for i in x])
        ax.set_title(title)
        ax.set_xticks(list(x), labels, rotation=20, ha="right")
        ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return _save(plt, fig, path)


def milestone_chart(summaries: Sequence[Mapping[str, Any]], path: str | os.PathLike) -> Path:
    """A PNG of the explored fraction against the mean distance at which each planner first
    reached it (the milestones of :func:`milestone_table`), ending at the mean distance and
    explored fraction of all its episodes at their end.

    Raises:
        ValueError: no summary records milestones.
        ImportError: matplotlib is missing.
    """
    drawn = [s for s in summaries if _records_milestones(s)]
    if not drawn:
        raise ValueError("none of the summaries records explored-fraction milestones (written by an older grate-eval)")
    plt = _pyplot("milestone charts")
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for i, s in enumerate(drawn):
        points = [(s.get(key), 100.0 * q) for key, q in zip(_MILESTONE_MEANS, EXPLORED_MILESTONES)]
        if not _missing(s.get("explored_mean")):
            points.append((s.get("distance_mean"), 100.0 * s["explored_mean"]))
        points = [(d, q) for d, q in points if not _missing(d)]
        if points:  # a planner that reached no milestone has no line
            ax.plot(*zip(*points), marker="o", color=f"C{i % 10}", label=summary_label(s))
    ax.set_xlabel("mean distance travelled (px)")
    ax.set_ylabel("explored (% of free pixels)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    return _save(plt, fig, path)


def find_summaries(paths: Iterable[str | os.PathLike]) -> list[Path]:
    """Resolve ``paths`` to ``summary.json`` files: a file as is, a folder's own
    ``summary.json``, or else every ``summary.json`` below the folder (sorted).

    Raises:
        FileNotFoundError: a path does not exist or holds no summary.
    """
    found: list[Path] = []
    for raw in paths:
        path = Path(raw)
        if path.is_file():
            found.append(path)
        elif (path / "summary.json").is_file():
            found.append(path / "summary.json")
        elif path.is_dir():
            below = sorted(path.rglob("summary.json"))
            if not below:
                raise FileNotFoundError(f"{path}: no summary.json in this folder or below it")
            found.extend(below)
        else:
            raise FileNotFoundError(f"{path}: not found; pass evaluation output folders or summary.json files")
    return found
