"""The held-out evaluation of a training run: which maps, and with which env settings.

The maps are generated maps with seeds ``[eval.map_seed, eval.map_seed + eval.map_count)``,
which must not overlap the training seeds (:func:`check_held_out`), or the first
``eval.map_count`` PNGs of ``eval.map_dir``.
"""

from __future__ import annotations

import dataclasses

from grate.envs.exploration_env import ExplorationEnvConfig
from grate.maps import FolderMapSet, GeneratedMapSet, MapSet
from grate.training.config import EvalConfig

__all__ = ["check_held_out", "evaluation_env_config", "evaluation_maps"]


def check_held_out(env: ExplorationEnvConfig, ev: EvalConfig) -> None:
    """Raise ``ValueError`` when generated evaluation maps could also be training maps."""
    if env.map_dir is not None or ev.map_dir is not None or ev.map_count <= 0:
        return
    if env.map_count is None:
        raise ValueError(
            "the training maps are endless generated maps (env.map_count=null), so no seed range is held "
            "out for evaluation; set env.map_count (e.g. 1000000) below eval.map_seed"
        )
    train_lo, train_hi = env.map_seed, env.map_seed + env.map_count
    eval_lo, eval_hi = ev.map_seed, ev.map_seed + ev.map_count
    if train_lo < eval_hi and eval_lo < train_hi:
        raise ValueError(
            f"evaluation maps (seeds [{eval_lo}, {eval_hi})) overlap the training maps (seeds "
            f"[{train_lo}, {train_hi})); change eval.map_seed or env.map_seed / env.map_count"
        )


def evaluation_maps(env: ExplorationEnvConfig, ev: EvalConfig) -> MapSet:
    """The held-out evaluation maps (generated ones have the training maps' size)."""
    if ev.map_dir is not None:
        return FolderMapSet(ev.map_dir, count=ev.map_count)
    return GeneratedMapSet(seed=ev.map_seed, width=env.map_width, height=env.map_height, count=ev.map_count)


def evaluation_env_config(env: ExplorationEnvConfig, ev: EvalConfig) -> ExplorationEnvConfig:
    """The training env config with the evaluation done rule and step cap."""
    return dataclasses.replace(
        env,
        sim=dataclasses.replace(env.sim, done_rule=ev.done_rule),
        max_steps=ev.max_steps if ev.max_steps is not None else env.max_steps,
    )
