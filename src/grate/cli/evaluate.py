"""``grate-eval``: the Hydra evaluation app (one episode per map; CSV, JSON and markdown out).

Usage::

    grate-eval planner=utility planner.decay=0.02 maps.dir=PATH workers=2 out_dir=results/utility
    grate-eval maps.count=20 maps.seed=1000 gif=true          # 20 generated maps, with GIFs
    grate-eval -m planner=nearest,utility maps.dir=PATH out_dir=results/sweep
    grate-tables results/sweep --out compare.md --png compare.png
    grate-eval map=../shared/maps/ros/depot.yaml start=[3.0,7.5] env.sim.done_rule=frontier
    grate-eval maps.dir=../shared/maps/ros maps.starts=benchmarks/ros_starts.yaml

**Maps from robots.** ``map=PATH`` evaluates on one map file: a ROS ``map_server`` YAML (its
``start=[x,y]`` in metres in the map frame, required) or a PNG (``start=[x,y]`` in pixels,
optional for the benchmark format). ``maps.dir`` may be a folder of map_server YAMLs, whose
starts come from a sidecar file (``starts.yaml`` there, or ``maps.starts=FILE``). Such maps
are resampled to the planner's 0.1 m per pixel; the kinematic model uses the map's own scale, and ``summary.json`` gives the results in metres and seconds
(``distance_m``, ``time_s``, ``explored_fraction``, ``steps``, ``completed`` and one entry per
map under ``episodes``).

**Map size.** For any finite map set (folders, ``map=``, generated maps), a step cap and
node padding left at their defaults are raised to the largest map's graph-node bound when
its graph could outgrow the padding (:func:`grate.envs.fit_to_maps`); no size setting is
needed for large maps.

**Configuration.** The typed schemas are the source of truth: :class:`EvaluateConfig` and
the planners' option dataclasses, mirrored by :func:`~grate.cli.config.make_schema` and
registered in Hydra's ConfigStore (``evaluate_schema``, and ``planner/<name>_schema`` for
every registered planner with a config dataclass). The YAML files of
``conf/`` (``evaluate.yaml``, ``planner/*.yaml``) inherit them, so a misspelt or
mistyped override (``planner.temprature=1``) fails with the key's name. The ``env``,
``kinematics`` and ``kalman_filter`` sections are derived field by field from
:class:`~grate.envs.ExplorationEnvConfig` (without its ``map_*`` fields, which the ``maps``
section replaces), :class:`~grate.sim.kinematics.KinematicsConfig` and
:class:`~grate.transforms.KalmanConfig`, so their defaults never drift from the library's;
the only changed default is the benchmark done rule, ``env.sim.done_rule=coverage``.

**Where the config comes from.** ``grate/conf`` inside the package (package data, also
reachable as ``conf/`` at the repository root), so the app runs from a regular install and
from any working directory; ``--config-dir`` adds a folder of your own.

**Outputs.** ``out_dir`` (default: Hydra's run folder ``outputs/evaluate/<date>/<time>``;
with ``-m``, ``<out_dir or multirun/evaluate/<date>/<time>>/<job>_<planner>``) receives
``episodes.csv``, ``summary.json``, ``table.md``, ``evaluation.json`` (the settings, to
check a resumption against), Hydra's ``.hydra/`` record of the config and, with
``gif=true``, ``gifs/``.

**Interruptions.** Every episode goes into ``episodes.csv`` as soon as it finishes, so a
Ctrl-C keeps them (the app says how many); ``resume=true`` with the same ``out_dir`` and
settings then runs only the maps missing from it.

**Mistakes** (a misspelt key, a negative count, a missing map folder, a file that is not a
policy, ...) end in one line on stderr and exit code 1 (:mod:`grate.cli.errors`).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import sys
import time
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, List, Optional

import hydra
from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, ListConfig, OmegaConf

import grate.planners  # noqa: F401  (registers the built-in planners)
from grate.cli.config import CONF_DIR, MISSING, make_schema, require_config, to_container
from grate.cli.errors import EXIT_INTERRUPTED, check_overrides, fail, report_errors
from grate.config import to_dataclass
from grate.envs.exploration_env import ExplorationEnvConfig, fit_to_maps, graph_node_bound
from grate.envs.observation import follow_policy_layout
from grate.evaluation.metrics import EpisodeLog, read_episode_results, summarise, write_episodes_csv, write_summary
from grate.evaluation.runner import evaluate_planner
from grate.evaluation.tables import comparison_table, milestone_table, summary_label
from grate.maps import GridMap, ListMapSet, MapFormatError, MapSet, load_map, make_map_set
from grate.planners.base import available_planners, get_planner_entry, make_planner
from grate.planners.guard import LARGE_MAP_FAR_FRONTIER_PX
from grate.sim.kinematics import KinematicsConfig
from grate.transforms import KalmanConfig

__all__ = [
    "CONF_DIR",
    "EvaluateConfig",
    "EvaluateSchema",
    "EvaluationInterrupted",
    "MapsConfig",
    "build_planner",
    "main",
    "register_configs",
    "run",
]

logger = logging.getLogger(__name__)

# ------------------------------------------------------------------------ schemas
_MAP_FIELDS = ("map_dir", "map_count", "map_seed", "map_width", "map_height", "map_order")


@dataclass
class MapsConfig:
    """Which maps to evaluate on.

    Args:
        dir: folder of PNG maps (e.g. the 200 benchmark maps) or of ROS map_server maps
            (``*.yaml`` + image); None: generated dungeon maps.
        count: use only the first ``count`` maps of the folder; the number of generated
            maps (None: the whole folder, or :attr:`generated_default` generated maps).
        seed: seed of the first generated map (map ``i`` has seed ``seed + i``).
        width, height: generated map size in px.
        starts: sidecar file of starts for a folder of map_server maps (map name → ``[x, y]``
            metres); None: ``starts.yaml`` in the folder.
    """

    dir: Optional[str] = None
    count: Optional[int] = None
    seed: int = 0
    width: int = 640
    height: int = 480
    starts: Optional[str] = None

    generated_default: typing.ClassVar[int] = 200


@dataclass
class EvaluateConfig:
    """The ``grate-eval`` configuration (mirrored by ``conf/evaluate.yaml``).

    Args:
        planner: the planner group (``planner=<name>``; its options as ``planner.*``).
        maps: which maps.
        env: env settings (:class:`~grate.envs.ExplorationEnvConfig`; its ``map_*`` fields
            are left out of the schema, the ``maps`` section replaces them); defaults to the
            benchmark done rule ``sim.done_rule=coverage``.
        kinematics: the kinematic time model (:class:`~grate.sim.kinematics.KinematicsConfig`).
        out_dir: output folder (None: Hydra's run folder).
        resume: finish an interrupted evaluation in ``out_dir``: run only the maps missing
            from its ``episodes.csv`` (the settings must be the same).
        workers: worker processes (maps are spread over them; at least 1).
        gif: write GIFs of the first ``gif_count`` episodes to ``out_dir/gifs``, each with a
            full-resolution PNG of its last state.
        gif_count: episodes recorded when ``gif=true``.
        gif_fps: GIF frame rate.
        gif_max_side: GIF frames draw larger maps scaled down to this longer side in pixels
            (None: full resolution).
        gif_every: record every ``gif_every``-th step in the GIF (the first and last always).
        kalman: fuse the planner's policy with a Kalman-filter waypoint prediction (the
            planner must emit a distribution: learned planners, or classical planners with
            ``planner.temperature`` > 0).
        kalman_filter: the filter's settings (:class:`~grate.transforms.KalmanConfig`).
        progress: show a progress bar.
        label: row label in comparison tables (None: planner name and options, plus the
            job's ``env.*`` / ``kinematics.*`` overrides in a ``-m`` sweep).
        map: one map file instead of ``maps``: a map_server YAML or a PNG.
        start: the robot start on ``map``: ``[x, y]`` in metres in the map frame for a
            map_server YAML (required there), in pixels for a PNG.
    """

    planner: Any = None
    map: Optional[str] = None
    start: Optional[List[float]] = None
    maps: MapsConfig = field(default_factory=MapsConfig)
    env: ExplorationEnvConfig = field(default_factory=ExplorationEnvConfig)
    kinematics: KinematicsConfig = field(default_factory=KinematicsConfig)
    out_dir: Optional[str] = None
    resume: bool = False
    workers: int = 1
    gif: bool = False
    gif_count: int = 3
    gif_fps: float = 5.0
    gif_max_side: Optional[int] = 800
    gif_every: int = 1
    kalman: bool = False
    kalman_filter: KalmanConfig = field(default_factory=KalmanConfig)
    progress: bool = True
    label: Optional[str] = None


EvaluateSchema = make_schema(
    EvaluateConfig,
    "EvaluateSchema",
    exclude=tuple(f"env.{name}" for name in _MAP_FIELDS),
    defaults={"planner": MISSING, "env": {"sim": {"done_rule": "coverage"}}},
)
"""Structured config of ``conf/evaluate.yaml`` (a typed mirror of :class:`EvaluateConfig`)."""


def register_configs() -> None:
    """Register the schemas in Hydra's ConfigStore: ``evaluate_schema`` and
    ``planner/<name>_schema``, which the YAML files inherit."""
    cs = ConfigStore.instance()
    cs.store(name="evaluate_schema", node=EvaluateSchema)
    for name in available_planners():
        entry = get_planner_entry(name)
        if entry.config is not None:
            cs.store(group="planner", name=f"{name}_schema", node=make_schema(entry.config, f"PlannerSchema_{name}"))


register_configs()


# -------------------------------------------------------------------------------- run
def _output_dir(cfg: DictConfig, out_dir: str | os.PathLike | None) -> Path:
    if out_dir is not None:
        return Path(out_dir)
    if HydraConfig.initialized():
        return Path(HydraConfig.get().runtime.output_dir)
    if cfg.get("out_dir"):
        return Path(hydra.utils.to_absolute_path(cfg.out_dir))
    raise ValueError("no output folder: set out_dir=PATH")


def _make_map_set(cfg: DictConfig):
    maps = cfg.maps
    if maps.count is not None and int(maps.count) < 1:
        raise ValueError(f"maps.count={maps.count}: the number of maps must be at least 1 (null: all of maps.dir)")
    start = cfg.get("start")
    if cfg.get("map") is not None:
        if maps.dir is not None:
            raise MapFormatError(f"map={cfg.map} and maps.dir={maps.dir} both choose the maps; give one of them")
        path = Path(hydra.utils.to_absolute_path(str(cfg.map)))
        if start is not None and len(start) != 2:
            raise MapFormatError(f"start={list(start)}: give the start as [x, y]")
        return ListMapSet([load_map(path, start=None if start is None else tuple(start))])
    if start is not None:
        raise MapFormatError(f"start={list(start)} needs map=PATH (the map it is a pose in); a folder's starts come "
                         "from its starts file (maps.starts=FILE)")
    if maps.dir is not None:
        folder = Path(hydra.utils.to_absolute_path(str(maps.dir)))
        if not folder.is_dir():
            raise FileNotFoundError(f"maps.dir={maps.dir}: map folder {folder} not found (or not a folder)")
        starts = None if maps.get("starts") is None else Path(hydra.utils.to_absolute_path(str(maps.starts)))
        return make_map_set(folder, maps.count, starts=starts)
    for key in ("seed", "width", "height"):
        minimum = 0 if key == "seed" else 1
        if int(maps[key]) < minimum:
            raise ValueError(f"maps.{key}={maps[key]}: must be at least {minimum}")
    count = MapsConfig.generated_default if maps.count is None else int(maps.count)
    return make_map_set(None, count, int(maps.seed), int(maps.width), int(maps.height))


def _check_learned_checkpoint(name: str, options: Mapping[str, Any]) -> None:
    """Refuse ``planner=<name> planner.checkpoint=FILE`` where FILE holds another kind of model
    (a GRATE policy as ``planner=ariadne``), which would otherwise run under the wrong label."""
    from grate.modules import MODEL_PRESETS
    from grate.modules.policy_io import policy_model
    from grate.planners.learned import UNTRAINED, LearnedPlannerConfig

    checkpoint = options.get("checkpoint")
    if get_planner_entry(name).config is not LearnedPlannerConfig or checkpoint in (None, UNTRAINED):
        return
    expected = MODEL_PRESETS[name].encoder if name in MODEL_PRESETS else None
    saved = policy_model(checkpoint)
    if expected is not None and saved.encoder != expected:
        others = sorted(n for n, preset in MODEL_PRESETS.items() if preset.encoder == saved.encoder)
        hint = f"; use planner={others[0]}" if others and others[0] in available_planners() else ""
        raise ValueError(f"planner.checkpoint={checkpoint} holds a {saved.encoder} model (preset {saved.name!r}), "
                         f"not the {expected} model of planner={name}{hint}")


def _is_learned(name: str) -> bool:
    from grate.planners.learned import LearnedPlannerConfig

    return name in available_planners() and get_planner_entry(name).config is LearnedPlannerConfig


def build_planner(planner_cfg: DictConfig | Mapping[str, Any], layout=None):
    """The planner of a ``planner`` config node (``name`` plus options).

    Raises:
        UnknownPlannerError: ``name`` is not registered.
        CheckpointError: a learned planner's ``checkpoint`` is not a readable policy file.
        ValueError: it holds another kind of model than the planner's.
    """
    options = to_container(planner_cfg)
    name = options.pop("name", None)
    if name is None:
        raise ValueError("the planner config has no name; choose one with planner=<name>")
    entry = get_planner_entry(name)
    _check_learned_checkpoint(name, options)
    if layout is not None and entry.accepts("layout"):
        options["layout"] = layout
    return name, make_planner(name, **options)


class EvaluationInterrupted(KeyboardInterrupt):
    """Ctrl-C during an evaluation; ``episodes.csv`` keeps the finished episodes.

    Attributes:
        path: the ``episodes.csv``.
        done: episodes in it.
        total: maps of the evaluation.
    """

    def __init__(self, path: Path, done: int, total: int) -> None:
        super().__init__(f"interrupted: {done} of {total} episodes kept in {path}; "
                         "finish the missing maps with the same command and resume=true")
        self.path, self.done, self.total = path, done, total


def _settings(cfg: DictConfig) -> dict[str, Any]:
    """What an evaluation's episodes depend on (``evaluation.json``, compared on resume)."""
    def plain(value: Any) -> Any:
        return OmegaConf.to_container(value, resolve=True) if isinstance(value, (DictConfig, ListConfig)) else value

    return {key: plain(cfg.get(key)) for key in ("planner", "maps", "map", "start", "env", "kinematics", "kalman",
                                                "kalman_filter")}


def _flat(tree: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(tree, Mapping):
        return {k: v for key, value in tree.items() for k, v in _flat(value, f"{prefix}{key}.").items()}
    return {prefix.rstrip("."): tree}


def _finished_episodes(target: Path, settings: dict[str, Any], map_set) -> list:
    """The episodes an earlier run in ``target`` finished with the same settings (resume=true)."""
    episodes, saved_path = target / "episodes.csv", target / "evaluation.json"
    if not episodes.is_file() or not saved_path.is_file():
        logger.warning("resume=true but %s holds no earlier evaluation; running every map", target)
        return []
    saved, current = _flat(json.loads(saved_path.read_text())), _flat(settings)
    changed = [f"{k} ({saved.get(k)!r} -> {current.get(k)!r})" for k in sorted(set(saved) | set(current))
               if saved.get(k) != current.get(k)]
    if changed:
        raise ValueError(f"resume=true: {target} was evaluated with other settings: {', '.join(changed)}; "
                         "use the same settings or another out_dir")
    return read_episode_results(episodes, map_set)


_LABELLED_PREFIXES = ("env.", "kinematics.", "kalman")


def _sweep_label(name: str, options: Mapping[str, Any]) -> str | None:
    """In a ``-m`` sweep: the planner label plus this job's ``env.*`` / ``kinematics.*`` /
    ``kalman`` overrides, so sweeps over env settings get distinct table rows (None otherwise)."""
    if not HydraConfig.initialized():
        return None
    hc = HydraConfig.get()
    if hc.mode is None or hc.mode.name != "MULTIRUN":
        return None
    extra = [o for o in hc.overrides.task if o.lstrip("+~").startswith(_LABELLED_PREFIXES)]
    if not extra:
        return None
    return f"{summary_label({'planner': name, 'planner_options': options})} [{', '.join(extra)}]"


def _label(name: str, options: Mapping[str, Any], kalman: bool) -> str | None:
    label = _sweep_label(name, options)
    if kalman and label is None:
        label = f"{summary_label({'planner': name, 'planner_options': options})} + Kalman"
    return label


def run(cfg: DictConfig, out_dir: str | os.PathLike | None = None) -> dict[str, Any]:
    """Evaluate the configured planner; write ``episodes.csv``, ``summary.json``, ``table.md``.

    Args:
        cfg: an :class:`EvaluateConfig` node (from ``hydra.compose`` or ``@hydra.main``).
        out_dir: output folder; default ``cfg.out_dir`` or Hydra's run folder.

    Returns:
        The summary (as written to ``summary.json``).

    Raises:
        UnknownPlannerError: ``planner.name`` is not registered.
        FileNotFoundError: ``maps.dir`` does not exist.
        ValueError: ``kalman=true`` with a greedy classical planner (``temperature=0``), a
            negative count or ``workers`` < 1, or ``resume=true`` with other settings.
        EvaluationInterrupted: Ctrl-C; the finished episodes are in ``episodes.csv``.
    """
    if cfg.kalman and float(cfg.planner.get("temperature", 1.0)) <= 0:
        raise ValueError(
            f"kalman=true needs a planner distribution: set planner.temperature > 0 for planner={cfg.planner.name}"
        )
    if int(cfg.workers) < 1:
        raise ValueError(f"workers={cfg.workers}: the number of worker processes must be at least 1")
    env_config = to_dataclass(ExplorationEnvConfig, to_container(cfg.env))
    kinematics = to_dataclass(KinematicsConfig, to_container(cfg.kinematics))
    map_set = _make_map_set(cfg)
    learned = _is_learned(cfg.planner.name)
    if env_config.layout.bounded is None and learned:
        # A policy acts among the robot's neighbours: a rarefied view of a large graph keeps
        # its decisions bounded; the classical planners see the whole graph.
        env_config = dataclasses.replace(env_config, layout=dataclasses.replace(env_config.layout, bounded=True))
    env_config, kinematics, rarefied = _fit_to_maps(map_set, env_config, kinematics)
    planner_cfg = cfg.planner
    if learned and rarefied and planner_cfg.get("loop_guard", {}).get("far_frontier_px", None) is None:
        planner_cfg = OmegaConf.merge(planner_cfg, {"loop_guard": {"far_frontier_px": LARGE_MAP_FAR_FRONTIER_PX}})
        logger.info("maps larger than the policy's view: planner.loop_guard.far_frontier_px=%g (the fallback "
                    "drives while every frontier is farther)", LARGE_MAP_FAR_FRONTIER_PX)
    name, planner = build_planner(planner_cfg, layout=env_config.layout)
    # A network is fed the layout it was trained on (the belief context or not).
    layout = follow_policy_layout(env_config.layout, getattr(planner, "observation_layout", None),
                                  source=f"planner={name}")
    env_config = dataclasses.replace(env_config, layout=layout)
    target = _output_dir(cfg, out_dir)
    target.mkdir(parents=True, exist_ok=True)
    settings = _settings(cfg)
    earlier = _finished_episodes(target, settings, map_set) if cfg.get("resume") else []
    (target / "evaluation.json").write_text(json.dumps(settings, indent=2) + "\n")
    done = {r.map_index for r in earlier}
    missing = [i for i in range(len(map_set)) if i not in done]
    if earlier:
        logger.info("resuming: %d of %d maps done, %d to run", len(done), len(map_set), len(missing))
    log = EpisodeLog(target / "episodes.csv", earlier)
    logger.info("planner %s on %d map(s) -> %s", name, len(map_set), target)
    logger.debug("planner module: %s; maps: %r", planner, map_set)
    start = time.perf_counter()
    try:
        fresh = evaluate_planner(
            planner,
            map_set,
            env_config,
            indices=missing,
            workers=int(cfg.workers),
            kinematics=kinematics,
            gif_dir=target / "gifs" if cfg.gif else None,
            gif_count=int(cfg.gif_count) if cfg.gif and not earlier else 0,
            gif_fps=float(cfg.gif_fps),
            gif_max_side=cfg.gif_max_side,
            gif_every=int(cfg.gif_every),
            progress=bool(cfg.progress),
            kalman=to_dataclass(KalmanConfig, to_container(cfg.kalman_filter)) if cfg.kalman else None,
            on_result=log.append,
        ) if missing else []
    except KeyboardInterrupt:
        raise EvaluationInterrupted(log.path, log.count, len(map_set)) from None
    results = sorted([*earlier, *fresh], key=lambda r: r.map_index)
    wall = time.perf_counter() - start
    if hasattr(planner, "options"):
        options = planner.options()
    else:
        options = {k: v for k, v in to_container(cfg.planner).items() if k != "name"}
    summary = summarise(
        results,
        planner=name,
        planner_options=options,
        wall_time_s=wall,
        label=cfg.label if cfg.label is not None else _label(name, options, bool(cfg.kalman)),
        workers=int(cfg.workers),
        maps=to_container(cfg.maps),
        map=cfg.get("map"),
        start=None if cfg.get("start") is None else list(cfg.start),
        env=_env_record(cfg, env_config),
        kinematics=dataclasses.asdict(kinematics),
        kalman=to_container(cfg.kalman_filter) if cfg.kalman else None,
        **_metric_summary(results, map_set, kinematics.resolution_m_per_px),
    )
    write_episodes_csv(results, target / "episodes.csv")
    write_summary(summary, target / "summary.json")
    (target / "table.md").write_text(comparison_table([summary]) + "\n" + milestone_table([summary]))
    logger.info(
        "eval/success_rate=%.3f eval/distance_mean=%.1f eval/distance_std=%.1f eval/time_mean_s=%.1f "
        "eval/fallback_share=%.3f wall=%.1fs",
        summary["success_rate"], summary["distance_mean"], summary["distance_std"], summary["time_mean_s"],
        summary["fallback_share"], wall,
    )
    return summary


def run_reporting(prog: str, cfg: DictConfig) -> dict[str, Any]:
    """:func:`run` as the apps call it: mistakes and Ctrl-C end in one line on stderr."""
    try:
        return report_errors(prog, run, cfg)
    except EvaluationInterrupted as stop:
        fail(prog, str(stop), EXIT_INTERRUPTED)


def _env_record(cfg: DictConfig, env_config: ExplorationEnvConfig) -> dict[str, Any]:
    """The ``env`` section as it ran (with the step cap and padding fitted to metric maps)."""
    record = to_container(cfg.env)
    record["max_steps"] = env_config.max_steps
    record.setdefault("layout", {})["max_nodes"] = env_config.layout.max_nodes
    record["layout"]["bounded"] = env_config.layout.bounded
    record["layout"]["context"] = env_config.layout.context
    return record


def _fit_to_maps(map_set: MapSet, env_config: ExplorationEnvConfig, kinematics: KinematicsConfig):
    """Node padding and step cap large enough for the maps' graphs (the rule of
    :func:`~grate.envs.fit_to_maps`), the maps' own scale in the time model when they have
    a metric frame (map_server maps), and whether a bounded observation will rarefy a graph."""
    maps = [map_set.get(i) for i in range(len(map_set))] if map_set.is_finite else []
    fitted = fit_to_maps(env_config, maps)
    rarefied = bool(fitted.layout.bounded) and any(graph_node_bound(m, fitted) > fitted.layout.max_nodes for m in maps)
    if fitted.max_steps != env_config.max_steps:
        logger.info("env.max_steps raised from %d to %d for the maps' graphs", env_config.max_steps, fitted.max_steps)
    if fitted.layout.max_nodes != env_config.layout.max_nodes:
        logger.info("env.layout.max_nodes raised from %d to %d for the maps' graphs", env_config.layout.max_nodes,
                    fitted.layout.max_nodes)
    scales = {m.resolution for m in maps if m.is_metric}
    if len(scales) > 1:
        raise ValueError(f"the maps come at different scales {sorted(scales)}; evaluate them separately")
    if scales:
        (scale,) = scales
        if kinematics.resolution_m_per_px != scale:
            logger.info("kinematics.resolution_m_per_px set to the maps' %g m", scale)
            kinematics = dataclasses.replace(kinematics, resolution_m_per_px=float(scale))
    return fitted, kinematics, rarefied


def _metric_summary(results, map_set: MapSet, resolution: float) -> dict[str, Any]:
    """``summary.json`` entries in metres and seconds: means over the episodes and one entry per map."""
    episodes = []
    for r in results:
        grid_map = map_set.get(r.map_index)
        entry = {
            "map": r.map,
            "completed": bool(r.success),
            "steps": int(r.steps),
            "distance_m": r.distance_px * resolution,
            "time_s": r.time_s,
            "explored_fraction": r.explored,
        }
        if grid_map.is_metric:
            entry["start_m"] = list(grid_map.to_metres(*grid_map.start))
        episodes.append(entry)

    def mean(key: str) -> float:
        return float(sum(e[key] for e in episodes) / len(episodes)) if episodes else float("nan")

    return {
        "resolution_m_per_px": float(resolution),
        "distance_m": mean("distance_m"),
        "time_s": mean("time_s"),
        "explored_fraction": mean("explored_fraction"),
        "steps": mean("steps"),
        "completed": bool(episodes) and all(e["completed"] for e in episodes),
        "episodes": episodes,
    }


@hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="evaluate")
def _hydra_main(cfg: DictConfig) -> None:
    summary = run_reporting("grate-eval", cfg)
    sys.stdout.write(comparison_table([summary]))


def main() -> None:
    """Console entry point of ``grate-eval`` (Hydra parses ``sys.argv``)."""
    require_config("grate-eval", "evaluate")
    check_overrides("grate-eval", "evaluate", CONF_DIR, sys.argv[1:])
    _hydra_main()


if __name__ == "__main__":
    main()
