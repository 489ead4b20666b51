"""Episode runner: one episode per map, serially or in worker processes.

Each episode runs a planner (any TensorDict module writing ``action``) in the real
:class:`~grate.envs.ExplorationEnv` through TorchRL's ``env.rollout``: the map is chosen
by ``map_index`` in the reset tensordict, the planner acts until the episode terminates
(exploration complete under the env's done rule) or is truncated (``max_steps``). The
executed waypoints (``robot_position`` over the episode) go through the kinematic time
model :func:`~grate.sim.kinematics.trajectory_time`.

With ``workers > 1`` maps are spread over that many processes (``spawn`` start method;
every function that crosses the process boundary is a picklable top-level function), and
the results are returned in map order whatever the completion order. The job (planner, maps,
settings) goes to the workers as one plain pickle: torch's multiprocessing pickler would move
its tensors into shared memory, which fails for empty storages ("unable to resize file").
Workers ignore SIGINT, so a Ctrl-C reaches only this process, which stops handing out maps.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import multiprocessing
import os
import pickle
import signal
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import TransformedEnv

from grate import keys
from grate.envs.exploration_env import ExplorationEnv, ExplorationEnvConfig
from grate.envs.rendering import EpisodeRecorder
from grate.maps import MapSet
from grate.planners.episode import attach_planner
from grate.planners.guard import fallback_decisions
from grate.sim.kinematics import KinematicsConfig, trajectory_time
from grate.transforms import KalmanConfig, KalmanWaypointTransform, with_kalman_fusion

__all__ = [
    "EPISODE_COLUMNS",
    "EXPLORED_MILESTONES",
    "EpisodeResult",
    "evaluate_planner",
    "milestone_column",
    "milestone_distances",
    "run_episode",
]

logger = logging.getLogger(__name__)

EXPLORED_MILESTONES = (0.5, 0.8, 0.9, 0.95)
"""Explored fractions at which an episode records the distance travelled so far: where a
planner loses distance (early, or on the last rooms) is invisible in the total alone."""


def milestone_column(fraction: float) -> str:
    """The ``episodes.csv`` column of an explored-fraction milestone, e.g.
    ``distance_to_90pct_px`` for 0.9."""
    return f"distance_to_{round(100 * fraction)}pct_px"


EPISODE_COLUMNS = (
    "map",
    "success",
    "steps",
    "distance_px",
    "explored",
    "time_s",
    "velocity_mps",
    "heading_change_deg",
    "fallback_steps",
    *(milestone_column(q) for q in EXPLORED_MILESTONES),
)
"""Columns of ``episodes.csv``, in order."""


def milestone_distances(explored: np.ndarray, distance: np.ndarray) -> tuple[float, ...]:
    """Distance travelled when the explored fraction first reached each of
    :data:`EXPLORED_MILESTONES` (NaN for a milestone never reached).

    **Shapes:** ``explored`` and ``distance`` ``(T,)``, the states of one episode in order
    (the reset state first) → one float per milestone.
    """
    explored, distance = np.asarray(explored, np.float64), np.asarray(distance, np.float64)
    out = []
    for fraction in EXPLORED_MILESTONES:
        reached = np.flatnonzero(explored >= fraction)
        out.append(float(distance[reached[0]]) if reached.size else math.nan)
    return tuple(out)


@dataclass(frozen=True, eq=False)
class EpisodeResult:
    """What one evaluation episode measured.

    Args:
        map: map name (the PNG file stem, or ``dungeon_<seed>`` for generated maps).
        map_index: index of the map in its map set.
        success: the episode terminated (exploration complete) before the step cap.
        steps: decision steps taken.
        distance_px: travel distance in pixels (the env's ``travel_distance``).
        explored: fraction of the ground truth's free pixels seen at the end.
        time_s: travel time of the executed waypoints under the kinematic model.
        velocity_mps: mean velocity under the kinematic model (distance / time).
        heading_change_deg: mean unsigned heading change at the interior waypoints.
        milestones: distance in px when the explored fraction first reached each of
            :data:`EXPLORED_MILESTONES` (NaN where it never did); columns
            ``distance_to_<p>pct_px`` of ``episodes.csv``.
        fallback_steps: decisions of ``steps`` that the planner's loop guard handed to its
            fallback (:func:`~grate.planners.guard.fallback_decisions`; 0 without a guard).
    """

    map: str
    map_index: int
    success: bool
    steps: int
    distance_px: float
    explored: float
    time_s: float
    velocity_mps: float
    heading_change_deg: float
    milestones: tuple[float, ...] = (math.nan,) * len(EXPLORED_MILESTONES)
    fallback_steps: int = 0

    def __post_init__(self) -> None:
        if len(self.milestones) != len(EXPLORED_MILESTONES):
            raise ValueError(
                f"milestones holds {len(self.milestones)} distances, one per explored fraction "
                f"{EXPLORED_MILESTONES} expected"
            )

    def row(self) -> dict[str, Any]:
        """The ``episodes.csv`` row (keys :data:`EPISODE_COLUMNS`)."""
        values = dataclasses.asdict(self)
        values.update(zip(map(milestone_column, EXPLORED_MILESTONES), self.milestones))
        return {name: values[name] for name in EPISODE_COLUMNS}

    def _key(self) -> tuple:
        # A milestone never reached is NaN, and NaN != NaN: results that agree must compare
        # equal, also after a trip through a worker process (which makes a new NaN object).
        values = (self.map_index, *self.row().values())
        return tuple(None if isinstance(v, float) and math.isnan(v) else v for v in values)

    def __eq__(self, other: object) -> bool:
        return self._key() == other._key() if isinstance(other, EpisodeResult) else NotImplemented

    def __hash__(self) -> int:
        return hash(self._key())


def run_episode(
    env: ExplorationEnv,
    planner: Callable,
    map_index: int,
    *,
    max_steps: int | None = None,
    kinematics: KinematicsConfig | None = None,
    recorder: EpisodeRecorder | None = None,
) -> EpisodeResult:
    """Run one episode of ``planner`` on map ``map_index`` of ``env``.

    Args:
        env: the exploration env (batch shape ``()``).
        planner: a TensorDict module (or callable) writing ``action``; an
            :class:`~grate.planners.episode.EpisodePlanner` in it must be attached to ``env``
            (:func:`~grate.planners.episode.attach_planner`).
        map_index: index of the map in ``env.map_set``.
        max_steps: rollout cap (default: ``env.config.max_steps``, where the env truncates).
        kinematics: robot limits and map scale of the time model (default settings if None).
        recorder: if given, it captures every state (after the reset and after each step)
            and is finished with the last one; its ``step_limit`` should be ``max_steps``.

    Returns:
        The :class:`EpisodeResult`.
    """
    max_steps = env.config.max_steps if max_steps is None else int(max_steps)
    reset_td = TensorDict({keys.MAP_INDEX: torch.tensor([int(map_index)], dtype=torch.int64)}, batch_size=())
    td = env.reset(reset_td)
    name = env.episode.map.name if env.episode is not None else str(map_index)

    guarded_before = fallback_decisions(planner)
    callback = None
    if recorder is not None:
        recorder.capture(env.episode)

        def callback(env_, _td):
            recorder.capture(env_.episode)

    try:
        rollout = env.rollout(
            max_steps,
            policy=planner,
            callback=callback,
            auto_reset=False,
            tensordict=td,
            break_when_any_done=True,
        )
    except Exception as err:
        raise RuntimeError(f"evaluation episode on map {name!r} (index {map_index}) failed: {err}") from err
    steps = int(rollout.shape[0])
    if recorder is not None:
        recorder.finish(env.episode)  # the rollout skips its callback on the final step
    last = rollout[-1]["next"]
    explored = torch.cat([td[keys.EXPLORED].reshape(1), rollout["next", keys.EXPLORED].reshape(-1)])
    travelled = torch.cat([td[keys.TRAVEL_DISTANCE].reshape(1), rollout["next", keys.TRAVEL_DISTANCE].reshape(-1)])
    waypoints = torch.cat([rollout[keys.ROBOT_POSITION], last[keys.ROBOT_POSITION][None]]).numpy()
    timing = trajectory_time(waypoints, kinematics)
    return EpisodeResult(
        map=name,
        map_index=int(map_index),
        success=bool(last[keys.TERMINATED].item()),
        steps=steps,
        distance_px=float(last[keys.TRAVEL_DISTANCE].item()),
        explored=float(last[keys.EXPLORED].item()),
        time_s=float(timing.time_s),
        velocity_mps=float(timing.mean_velocity_mps),
        heading_change_deg=float(timing.mean_heading_change_deg),
        milestones=milestone_distances(explored.numpy(), travelled.numpy()),
        fallback_steps=fallback_decisions(planner) - guarded_before,
    )


# ------------------------------------------------------------------------------ workers
@dataclass(frozen=True)
class _Job:
    """Everything a worker needs (picklable)."""

    planner: Any
    map_set: MapSet
    env_config: ExplorationEnvConfig
    kinematics: KinematicsConfig | None
    gif_dir: str | None
    gif_positions: frozenset[int]
    gif_fps: float
    gif_max_side: int | None
    gif_every: int
    kalman: KalmanConfig | None = None


_STATE: dict[str, Any] = {}


def _init_worker(job: _Job | bytes, threads: int | None) -> None:
    """Build the env once per process (also used for serial runs); ``job`` pickled in a worker."""
    if isinstance(job, bytes):
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        job = pickle.loads(job)
    if threads is not None:
        torch.set_num_threads(threads)
    env = ExplorationEnv(config=job.env_config, map_set=job.map_set)
    planner = job.planner
    attach_planner(planner, env)  # an episode planner decides on this process's env's episode
    if job.kalman is not None:
        env = TransformedEnv(env, KalmanWaypointTransform(job.kalman))
        planner = with_kalman_fusion(planner)
    _STATE["job"] = job
    _STATE["env"] = env
    _STATE["planner"] = planner


def _run_position(position: int, map_index: int) -> tuple[int, EpisodeResult]:
    """Run the episode of map ``map_index`` (``position`` in the evaluation order)."""
    job: _Job = _STATE["job"]
    env: ExplorationEnv = _STATE["env"]
    recorder = None
    if job.gif_dir is not None and position in job.gif_positions:
        # Distances in metres at the scale the metrics use (the maps' own for map_server maps).
        resolution = (job.kinematics or KinematicsConfig()).resolution_m_per_px
        recorder = EpisodeRecorder(job.gif_max_side, job.gif_every, resolution, job.env_config.max_steps)
    result = run_episode(env, _STATE["planner"], map_index, kinematics=job.kinematics, recorder=recorder)
    if recorder is not None:
        gif, png = recorder.write(Path(job.gif_dir) / f"{position:03d}_{result.map}.gif", fps=job.gif_fps)
        logger.info("wrote %s (%d frames) and %s", gif, len(recorder.frames), png)
    return position, result


def evaluate_planner(
    planner: TensorDictModuleBase | Callable,
    map_set: MapSet,
    env_config: ExplorationEnvConfig | None = None,
    *,
    indices: Sequence[int] | None = None,
    workers: int = 1,
    kinematics: KinematicsConfig | None = None,
    gif_dir: str | os.PathLike | None = None,
    gif_count: int = 0,
    gif_fps: float = 5.0,
    gif_max_side: int | None = 800,
    gif_every: int = 1,
    progress: bool | Callable[[EpisodeResult], None] = False,
    kalman: KalmanConfig | None = None,
    on_result: Callable[[EpisodeResult], None] | None = None,
) -> list[EpisodeResult]:
    """Run one episode of ``planner`` on each map of ``map_set``.

    Args:
        planner: a TensorDict module writing ``action`` (pickled to the workers when
            ``workers > 1``, so it must be picklable: modules are).
        map_set: a finite map set.
        env_config: env settings (maps come from ``map_set``; its ``map_*`` fields are
            ignored). Default: :class:`ExplorationEnvConfig` with the benchmark done rule
            ``sim.done_rule="coverage"``.
        indices: map indices to run (default: every map, in order).
        workers: number of processes (at least 1); 1 runs in this process.
        kinematics: time model settings (default :class:`KinematicsConfig`).
        gif_dir: folder for GIFs of the first ``gif_count`` episodes (None: no GIFs), each
            with a PNG of its last state at full resolution beside it (same stem).
        gif_count: how many episodes (the first in ``indices`` order) to record.
        gif_fps: GIF frame rate.
        gif_max_side: GIF frames draw larger maps scaled down to this longer side in pixels
            (None: full resolution).
        gif_every: record every ``gif_every``-th step in the GIF (the first and last state
            always), for long episodes.
        progress: True shows a tqdm bar; a callable is called with each finished result
            (in completion order).
        kalman: if given, Kalman waypoint fusion with these filter settings: the env gets a
            :class:`~grate.transforms.KalmanWaypointTransform` and the planner (which must emit
            ``probs``) is followed by :class:`~grate.transforms.KalmanFusion`.
        on_result: called with each finished result as soon as it is in (completion order),
            e.g. to append it to a file, so that an interrupted evaluation keeps it.

    Returns:
        One :class:`EpisodeResult` per map, in ``indices`` order.

    Raises:
        ValueError: ``workers`` is not a positive whole number, or the map set is endless.
        KeyboardInterrupt: on Ctrl-C, once the workers are stopped; every result finished
            before it has been passed to ``on_result``.

    Examples:
        >>> from grate.maps import GeneratedMapSet
        >>> from grate.planners import make_planner
        >>> results = evaluate_planner(make_planner("nearest"), GeneratedMapSet(count=1))
        >>> len(results)
        1
    """
    if not map_set.is_finite:
        raise ValueError("evaluate_planner needs a finite map set; give the maps a count")
    if env_config is None:
        from grate.sim.exploration import SimConfig

        env_config = ExplorationEnvConfig(sim=SimConfig(done_rule="coverage"))
    if isinstance(workers, bool) or int(workers) != workers or workers < 1:
        raise ValueError(f"workers={workers!r}: the number of worker processes must be a whole number >= 1")
    indices = list(range(len(map_set))) if indices is None else [int(i) for i in indices]
    workers = max(1, min(int(workers), len(indices)))
    job = _Job(
        planner=planner,
        map_set=map_set,
        env_config=env_config,
        kinematics=kinematics,
        gif_dir=None if gif_dir is None or gif_count <= 0 else os.fspath(gif_dir),
        gif_positions=frozenset(range(max(0, int(gif_count)))),
        gif_fps=float(gif_fps),
        gif_max_side=None if gif_max_side is None else int(gif_max_side),
        gif_every=int(gif_every),
        kalman=kalman,
    )
    bar = None
    if progress is True:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(indices), desc="episodes", unit="map", dynamic_ncols=True)
    notify = progress if callable(progress) else None
    results: list[EpisodeResult | None] = [None] * len(indices)

    def finished(position: int, result: EpisodeResult) -> None:
        results[position] = result
        logger.debug("map %s: success=%s steps=%d distance=%.1f", result.map, result.success, result.steps,
                     result.distance_px)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(success=f"{np.mean([r.success for r in results if r is not None]):.0%}")
        if on_result is not None:
            on_result(result)
        if notify is not None:
            notify(result)

    logger.info("evaluating on %d maps with %d worker(s)", len(indices), workers)
    try:
        if workers == 1:
            previous = dict(_STATE)
            try:
                _init_worker(job, None)
                for position, index in enumerate(indices):
                    finished(*_run_position(position, index))
            finally:
                _STATE.clear()
                _STATE.update(previous)
        else:
            context = multiprocessing.get_context("spawn")
            threads = max(1, (os.cpu_count() or 1) // workers)
            with ProcessPoolExecutor(workers, mp_context=context, initializer=_init_worker,
                                     initargs=(pickle.dumps(job), threads)) as pool:
                futures = [pool.submit(_run_position, p, i) for p, i in enumerate(indices)]
                try:
                    for future in as_completed(futures):
                        finished(*future.result())
                except BaseException:
                    # The running episodes finish (seconds); the queued ones never start.
                    pool.shutdown(wait=True, cancel_futures=True)
                    raise
    finally:
        if bar is not None:
            bar.close()
    return results  # type: ignore[return-value]
