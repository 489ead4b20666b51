"""Learning curves of a training run, as a PNG.

Command line: ``grate-plots RUN_DIR`` (:mod:`grate.cli.plots`).

Reads the CSV logs of ``RUN_DIR/logs/<exp_name>/scalars/`` (written by the default
``logger=csv``) and draws four panels against collected frames: training episode return,
training episode distance, evaluation distance (mean ± std) and evaluation success rate.
When the run scored its actor before the warm start (``eval.at_start`` with
``algorithm.bc.enabled``), the evaluation panels show that score as a dashed line.

:func:`plot_evaluation_curve` draws the greedy distance of a policy's saved stages (each
scored by ``grate-eval`` on the same maps) against the frames their training collected,
warm start included, with other planners as reference lines.

Needs matplotlib (``pip install 'grate[plot]'``).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

__all__ = ["find_scalars", "plot_evaluation_curve", "plot_learning_curves", "read_scalar"]

logger = logging.getLogger(__name__)

REFERENCE_COLOURS = ("tab:green", "tab:red", "tab:purple", "tab:brown")

PANELS = (
    ("train/episode_return", "training episode return", None),
    ("train/episode_distance", "training episode distance (px)", None),
    ("eval/distance_mean", "evaluation distance (px)", "eval/distance_std"),
    ("eval/success_rate", "evaluation success rate", None),
)


def find_scalars(run_dir: str | os.PathLike) -> Path:
    """The ``scalars`` folder of the run's CSV logs.

    Raises:
        FileNotFoundError: the run has no CSV logs (e.g. it used ``logger=tensorboard``).
    """
    run_dir = Path(run_dir)
    found = sorted(p for p in (run_dir / "logs").glob("*/scalars") if p.is_dir()) if (run_dir / "logs").is_dir() else []
    if not found:
        raise FileNotFoundError(
            f"{run_dir}: no CSV logs found (expected {run_dir}/logs/<exp_name>/scalars/); "
            "was the run made with logger=csv?"
        )
    return found[0]


def read_scalar(scalars: str | os.PathLike, name: str) -> tuple[np.ndarray, np.ndarray]:
    """``(steps, values)`` of metric ``name`` (e.g. ``"train/episode_return"``); empty if absent.

    Rows with a repeated step keep the last value (a resumed run may log a step again).
    """
    path = Path(scalars) / f"{name}.csv"
    if not path.is_file():
        return np.zeros(0), np.zeros(0)
    rows: dict[float, float] = {}
    for line in path.read_text().splitlines():
        parts = line.split(",")
        if len(parts) != 2:
            continue
        try:
            rows[float(parts[0])] = float(parts[1])
        except ValueError:
            continue
    steps = np.array(sorted(rows))
    return steps, np.array([rows[s] for s in steps])


def _smooth(values: np.ndarray, window: int) -> np.ndarray:
    if window <= 1 or values.size < window:
        return values
    kernel = np.ones(window) / window
    padded = np.concatenate([np.full(window - 1, values[0]), values])
    return np.convolve(padded, kernel, mode="valid")


def _pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as err:
        raise ImportError("plotting needs matplotlib: pip install 'grate[plot]'") from err
    return plt


def plot_learning_curves(
    run_dir: str | os.PathLike,
    out: str | os.PathLike | None = None,
    *,
    smooth: int = 10,
    references: Mapping[str, float] | None = None,
) -> Path:
    """Draw the four learning-curve panels of ``run_dir`` into a PNG.

    Args:
        run_dir: the training run folder (``out_dir`` of ``grate-train``).
        out: PNG path (default ``run_dir/learning_curves.png``).
        smooth: moving-average window of the training curves (1: raw).
        references: label -> mean distance of other planners on the same evaluation maps,
            drawn as horizontal lines on the evaluation-distance panel.

    Returns:
        The PNG path.

    Raises:
        FileNotFoundError: no CSV logs in ``run_dir``.
        ImportError: matplotlib is not installed (names the extra).
    """
    plt = _pyplot()
    scalars = find_scalars(run_dir)
    out = Path(out) if out is not None else Path(run_dir) / "learning_curves.png"
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), constrained_layout=True)
    for ax, (name, title, spread) in zip(axes.flat, PANELS):
        steps, values = read_scalar(scalars, name)
        ax.set_title(title)
        ax.set_xlabel("frames")
        ax.grid(alpha=0.3)
        if steps.size == 0:
            ax.text(0.5, 0.5, "no data", ha="center", va="center", transform=ax.transAxes, color="grey")
            continue
        if name.startswith("train/"):
            ax.plot(steps, values, color="tab:blue", alpha=0.25, linewidth=0.8)
            ax.plot(steps, _smooth(values, smooth), color="tab:blue", linewidth=1.6)
        else:
            ax.plot(steps, values, marker="o", color="tab:orange", linewidth=1.6)
            if spread is not None:
                s_steps, s_values = read_scalar(scalars, spread)
                if s_steps.size == steps.size and np.array_equal(s_steps, steps):
                    ax.fill_between(steps, values - s_values, values + s_values, color="tab:orange", alpha=0.2)
            _, before = read_scalar(scalars, name.replace("eval/", "eval_untrained/", 1))
            if before.size:
                ax.axhline(before[-1], color="grey", linestyle="--", linewidth=1.2, label="before warm start")
            if name == "eval/distance_mean":
                for (label, value), colour in zip((references or {}).items(), REFERENCE_COLOURS):
                    ax.axhline(value, color=colour, linestyle=":", linewidth=1.4, label=f"{label} {value:.0f}")
            if ax.get_legend_handles_labels()[0]:
                ax.legend(loc="best", fontsize="small")
        if name == "eval/success_rate":
            ax.set_ylim(-0.05, 1.05)
    fig.suptitle(f"learning curves: {Path(run_dir).name}")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    logger.info("wrote %s", out)
    return out


def plot_evaluation_curve(
    summaries: Mapping[str, Mapping[str, object]],
    out: str | os.PathLike,
    *,
    references: Mapping[str, float] | None = None,
    title: str = "greedy distance against training frames",
) -> Path:
    """Distance (mean ± std) and success of policy stages against their training frames.

    Args:
        summaries: source name -> ``grate-eval`` ``summary.json`` content of a learned planner;
            its ``planner_options.trained_frames`` (written from the policy file's metadata)
            places it on the frame axis. All should come from the same maps.
        out: PNG path.
        references: label -> mean distance of other planners on those maps (dotted lines).
        title: figure title.

    Raises:
        ValueError: a summary does not say how many frames its policy trained on, or two
            summaries were scored on different maps.
    """
    plt = _pyplot()
    points = []
    maps = None
    for name, summary in summaries.items():
        frames = (summary.get("planner_options") or {}).get("trained_frames")
        if frames is None:
            raise ValueError(f"{name}: planner_options has no 'trained_frames' (not a learned planner, or a "
                             "policy file without training metadata)")
        if maps is not None and summary.get("maps") != maps:
            raise ValueError(f"{name}: scored on other maps ({summary.get('maps')}) than the first ({maps})")
        maps = summary.get("maps")
        points.append((int(frames), float(summary["distance_mean"]), float(summary["distance_std"]),
                       float(summary["success_rate"])))
    points.sort()
    frames, mean, std, success = (np.array(column) for column in zip(*points))
    fig, (ax_d, ax_s) = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    ax_d.plot(frames, mean, marker="o", color="tab:orange", linewidth=1.6, label="policy (greedy)")
    ax_d.fill_between(frames, mean - std, mean + std, color="tab:orange", alpha=0.15)
    for (label, value), colour in zip((references or {}).items(), REFERENCE_COLOURS):
        ax_d.axhline(value, color=colour, linestyle=":", linewidth=1.4, label=f"{label} {value:.0f}")
    ax_d.set_ylabel("distance (px)")
    ax_s.plot(frames, success, marker="o", color="tab:orange", linewidth=1.6)
    ax_s.set_ylim(-0.05, 1.05)
    ax_s.set_ylabel("success rate")
    count = (maps or {}).get("count") if isinstance(maps, Mapping) else None
    for ax in (ax_d, ax_s):
        ax.set_xlabel("frames collected (warm start included)")
        ax.grid(alpha=0.3)
    ax_d.legend(loc="best", fontsize="small")
    fig.suptitle(title + (f" ({count} maps)" if count else ""))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    logger.info("wrote %s", out)
    return out
