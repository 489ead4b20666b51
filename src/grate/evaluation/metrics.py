"""Aggregate episode results and write them: ``episodes.csv`` and ``summary.json``.

``episodes.csv`` can also be written as the episodes finish (:class:`EpisodeLog`), so an
interrupted evaluation keeps them, and read back (:func:`read_episode_results`) to finish
only the missing maps.

Summary statistics are over all episodes (failed ones included, as the benchmark
reports them); standard deviations are population standard deviations (``ddof=0``).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from grate.evaluation.runner import EPISODE_COLUMNS, EXPLORED_MILESTONES, EpisodeResult, milestone_column
from grate.maps import FolderMapSet, GeneratedMapSet, MapSet

__all__ = [
    "LEGACY_EPISODE_COLUMNS",
    "SUMMARY_KEYS",
    "EpisodeLog",
    "map_names",
    "milestone_key",
    "read_episode_results",
    "read_episodes_csv",
    "read_summary",
    "summarise",
    "write_episodes_csv",
    "write_summary",
]

SUMMARY_KEYS = (
    "planner",
    "n_maps",
    "success_rate",
    "distance_mean",
    "distance_std",
    "steps_mean",
    "time_mean_s",
    "time_std_s",
    "velocity_mean_mps",
    "heading_change_mean_deg",
)
"""Keys every ``summary.json`` has (besides planner options, wall time and more)."""


def _mean(values: np.ndarray) -> float:
    return float(values.mean()) if values.size else math.nan


def _std(values: np.ndarray) -> float:
    return float(values.std()) if values.size else math.nan


def summarise(
    results: Sequence[EpisodeResult],
    *,
    planner: str,
    planner_options: Mapping[str, Any] | None = None,
    wall_time_s: float | None = None,
    **extra: Any,
) -> dict[str, Any]:
    """The summary of one evaluation.

    Args:
        results: the episodes.
        planner: planner name.
        planner_options: the planner's settings (stored under ``planner_options``).
        wall_time_s: wall-clock time of the whole evaluation.
        **extra: further JSON-serialisable entries (maps, env settings, ...).

    Returns:
        A JSON-serialisable dict with :data:`SUMMARY_KEYS` and: ``n_success``,
        ``distance_median``, ``distance_success_mean`` (successful episodes only),
        ``steps_std``, ``explored_mean``, ``velocity_std_mps``, ``heading_change_std_deg``,
        ``fallback_share`` (the share of all decisions that loop guards handed to their
        fallbacks),
        per explored-fraction milestone ``p`` (:data:`~grate.evaluation.runner.EXPLORED_MILESTONES`)
        ``distance_to_<p>pct_mean`` over the episodes that reached it and
        ``distance_to_<p>pct_reached``, their number, ``planner_options``, ``wall_time_s``
        and ``extra``'s entries.
    """
    def column(name: str) -> np.ndarray:
        return np.asarray([getattr(r, name) for r in results], dtype=np.float64)

    success = column("success").astype(bool)
    distance = column("distance_px")
    steps = column("steps")
    summary: dict[str, Any] = {
        "planner": planner,
        "n_maps": len(results),
        "n_success": int(success.sum()),
        "success_rate": _mean(success.astype(np.float64)),
        "distance_mean": _mean(distance),
        "distance_std": _std(distance),
        "distance_median": float(np.median(distance)) if distance.size else math.nan,
        "distance_success_mean": _mean(distance[success]),
        "steps_mean": _mean(steps),
        "steps_std": _std(steps),
        "explored_mean": _mean(column("explored")),
        "time_mean_s": _mean(column("time_s")),
        "time_std_s": _std(column("time_s")),
        "velocity_mean_mps": _mean(column("velocity_mps")),
        "velocity_std_mps": _std(column("velocity_mps")),
        "heading_change_mean_deg": _mean(column("heading_change_deg")),
        "heading_change_std_deg": _std(column("heading_change_deg")),
        "fallback_share": float(column("fallback_steps").sum() / max(steps.sum(), 1.0)),
        **_milestone_summary(results),
        "planner_options": dict(planner_options or {}),
        "wall_time_s": None if wall_time_s is None else float(wall_time_s),
    }
    summary.update(extra)
    return summary


def milestone_key(fraction: float, statistic: str = "mean") -> str:
    """The ``summary.json`` key of an explored-fraction milestone: ``distance_to_90pct_mean``
    (the mean distance over the episodes that reached 0.9) or, with ``statistic="reached"``,
    ``distance_to_90pct_reached`` (their number)."""
    return f"{milestone_column(fraction).removesuffix('_px')}_{statistic}"


def _milestone_summary(results: Sequence[EpisodeResult]) -> dict[str, Any]:
    distances = np.asarray([r.milestones for r in results], dtype=np.float64)
    distances = distances.reshape(len(results), len(EXPLORED_MILESTONES))
    summary = {}
    for q, column in zip(EXPLORED_MILESTONES, distances.T):
        reached = column[np.isfinite(column)]
        summary[milestone_key(q)] = _mean(reached)
        summary[milestone_key(q, "reached")] = int(reached.size)
    return summary


_MILESTONE_COLUMNS = tuple(milestone_column(q) for q in EXPLORED_MILESTONES)

LEGACY_EPISODE_COLUMNS = (
    tuple(c for c in EPISODE_COLUMNS if c != "fallback_steps"),
    tuple(c for c in EPISODE_COLUMNS if c != "fallback_steps" and c not in _MILESTONE_COLUMNS),
)
"""The columns of the ``episodes.csv`` files written before the loop guard's decisions and
before the milestones were recorded: such files are still read (their ``fallback_steps``
0, their milestones NaN), so an older evaluation can be resumed."""


def _csv_row(result: EpisodeResult) -> dict[str, Any]:
    row = result.row()
    for name in ("distance_px", "time_s", "velocity_mps", "heading_change_deg", *_MILESTONE_COLUMNS):
        row[name] = f"{row[name]:.3f}"
    row["explored"] = f"{row['explored']:.5f}"
    row["success"] = int(row["success"])
    return row


def write_episodes_csv(results: Sequence[EpisodeResult], path: str | os.PathLike) -> Path:
    """Write ``results`` as CSV with the columns :data:`EPISODE_COLUMNS` (atomically: an
    interruption leaves the previous file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    with tmp.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(EPISODE_COLUMNS))
        writer.writeheader()
        for result in results:
            writer.writerow(_csv_row(result))
    os.replace(tmp, path)
    return path


class EpisodeLog:
    """``episodes.csv`` written one row per finished episode, each row flushed at once.

    Args:
        path: the CSV file.
        results: rows it starts with (the episodes of an earlier, interrupted run); the file
            is rewritten with them and a header.

    Examples:
        >>> log = EpisodeLog("out/episodes.csv")  # doctest: +SKIP
        >>> evaluate_planner(planner, maps, on_result=log.append)  # doctest: +SKIP
    """

    def __init__(self, path: str | os.PathLike, results: Sequence[EpisodeResult] = ()) -> None:
        self.path = write_episodes_csv(results, path)

    def append(self, result: EpisodeResult) -> None:
        """Add one row and flush it to disk.

        The row goes out in a single ``write`` call: a Ctrl-C arrives between Python
        instructions, so the file holds the whole row or none of it.
        """
        line = io.StringIO()
        csv.DictWriter(line, fieldnames=list(EPISODE_COLUMNS)).writerow(_csv_row(result))
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND)
        try:
            os.write(fd, line.getvalue().encode())
            os.fsync(fd)
        finally:
            os.close(fd)

    @property
    def count(self) -> int:
        """Episodes in the file (read back, so a row written just before an interruption counts)."""
        return len(read_episodes_csv(self.path))


def map_names(map_set: MapSet) -> list[str]:
    """The names the maps of a finite ``map_set`` get in ``episodes.csv``, in index order
    (without loading or generating them where the set's kind tells them)."""
    if isinstance(map_set, FolderMapSet):
        return [p.stem for p in map_set.files]
    if isinstance(map_set, GeneratedMapSet):
        return [f"dungeon_{map_set.seed + i}" for i in range(len(map_set))]
    return [m.name for m in map_set]


def read_episode_results(path: str | os.PathLike, map_set: MapSet) -> list[EpisodeResult]:
    """The episodes of ``path`` (an ``episodes.csv``) as results on ``map_set``.

    Raises:
        ValueError: the file is not an ``episodes.csv``, or names a map ``map_set`` lacks.
    """
    index = {name: i for i, name in enumerate(map_names(map_set))}
    try:
        rows = read_episodes_csv(path)
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{path} is not an episodes.csv of grate-eval ({' '.join(str(err).split())})") from err
    results = []
    for row in rows:
        if set(row) not in (set(EPISODE_COLUMNS), *map(set, LEGACY_EPISODE_COLUMNS)):
            raise ValueError(f"{path} is not an episodes.csv of grate-eval (columns {sorted(row)})")
        if row["map"] not in index:
            raise ValueError(f"{path} holds map {row['map']!r}, which is not among the maps to evaluate")
        milestones = tuple(row.pop(c, math.nan) for c in _MILESTONE_COLUMNS)
        results.append(EpisodeResult(map_index=index[row["map"]], milestones=milestones, **row))
    return results



def read_episodes_csv(path: str | os.PathLike) -> list[dict[str, Any]]:
    """Read an ``episodes.csv`` back into typed rows (a last row cut short by an interruption
    is left out)."""
    types = {"map": str, "success": lambda v: bool(int(v)), "steps": int, "fallback_steps": int}
    with Path(path).open(newline="") as f:
        rows = list(csv.DictReader(f))
    if rows and (None in rows[-1].values() or None in rows[-1]):
        rows.pop()
    return [{k: types.get(k, float)(v) for k, v in row.items()} for row in rows]


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def write_summary(summary: Mapping[str, Any], path: str | os.PathLike) -> Path:
    """Write ``summary`` as indented JSON (NaN becomes null)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    clean = {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in summary.items()}
    path.write_text(json.dumps(clean, indent=2, default=_json_default) + "\n")
    return path


def read_summary(path: str | os.PathLike) -> dict[str, Any]:
    """Read a ``summary.json`` (a file, or a folder holding one)."""
    path = Path(path)
    if path.is_dir():
        path = path / "summary.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no summary.json there; pass an evaluation output folder")
    return json.loads(path.read_text())
