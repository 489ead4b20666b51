"""Labelled states as a few bytes each: the episodes that reached them, replayed on load.

A rollout-scored state costs up to a few seconds of both cores to label and its observation
about 26 kB to store, so a stage's labels cannot go into the repository as observations.
The simulator is deterministic, though: a state is fixed by its map and the actions that
led to it from the map's start. A *label file* (``.npz``) therefore holds, per episode, the
map (its index in the stage's map set and its name) and the actions taken, one per state;
per state its travelled distance and its labels (``expert_action``, ``expert_probs``,
``expert_scores``); and the env settings and the teacher the states were made with.
:func:`replay_label_file` rebuilds the states by playing the episodes again on the same
maps, checking every state's travelled distance against the recorded one, so a file
replayed on other maps or another simulator fails loudly instead of pairing labels with
the wrong states.

6 016 rollout-scored states of 640 × 480 maps take 380 kB; their stored observations, 155 MB.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase

from grate import keys
from grate.config import to_dataclass
from grate.envs.exploration_env import ExplorationEnv, ExplorationEnvConfig
from grate.maps import make_map_set

__all__ = [
    "LABEL_FILE_FORMAT",
    "REPLAY_KEYS",
    "TRAJECTORY",
    "export_label_file",
    "replay_label_file",
    "without_trajectories",
]

TRAJECTORY = ("collector", "traj_ids")
"""The collectors' per-state episode id (unique across a collector's workers)."""

REPLAY_KEYS = (keys.MAP_INDEX, keys.TRAVEL_DISTANCE, TRAJECTORY)
"""What a stage keeps beside its labels so that its episodes can be replayed."""

LABEL_FILE_FORMAT = 1
"""Version of the label file's layout (stored in the file, checked on load)."""

_LABELS = (keys.EXPERT_ACTION, keys.EXPERT_PROBS, keys.EXPERT_SCORES)


def without_trajectories(states: TensorDictBase) -> TensorDictBase:
    """``states`` with :data:`REPLAY_KEYS` present but marked as not replayable (episode
    id -1), as the states a stage joins from earlier datasets are: their episodes are not
    the stage's own. **Shapes:** ``(T,)`` → ``(T,)``."""
    states = states.clone(False)
    n = states.numel()
    if keys.MAP_INDEX not in states.keys():
        states.set(keys.MAP_INDEX, torch.full((n, 1), -1, dtype=torch.int64))
    if keys.TRAVEL_DISTANCE not in states.keys():
        states.set(keys.TRAVEL_DISTANCE, torch.full((n, 1), float("nan")))
    states.set(TRAJECTORY, torch.full((n,), -1, dtype=torch.int64))
    return states


def _replay_env_config(stored: dict[str, Any], env_config: ExplorationEnvConfig,
                       map_dir: str | None) -> ExplorationEnvConfig:
    """The env that replays a file: the file's maps and simulator, the caller's layout
    (the observation is rebuilt, the labels do not depend on it) and map folder."""
    recorded = to_dataclass(ExplorationEnvConfig, stored)
    return dataclasses.replace(recorded, map_dir=map_dir, map_order="sequential", layout=env_config.layout)


def _episodes(states: TensorDictBase) -> list[np.ndarray]:
    """Indices of the replayable episodes' states, each in time order from its first step.

    A full dataset writes over its oldest slots, so storage order is not time order; the
    travelled distance, which every move increases, is."""
    trajectory = states.get(TRAJECTORY).reshape(-1).numpy()
    travel = states.get(keys.TRAVEL_DISTANCE).reshape(-1).numpy()
    episodes = []
    for episode in dict.fromkeys(trajectory[trajectory >= 0].tolist()):
        index = np.flatnonzero(trajectory == episode)
        index = index[np.argsort(travel[index], kind="stable")]
        # An episode whose first states were written over cannot be replayed: the actions
        # that led to the rest are lost.
        if travel[index[0]] == 0 and np.all(np.diff(travel[index]) > 0):
            episodes.append(index)
    return episodes


def export_label_file(states: TensorDictBase, env_config: ExplorationEnvConfig, path: str | os.PathLike,
                      teacher: dict[str, Any] | None = None) -> Path:
    """Write the replayable episodes of a stage's labelled ``states`` ``(T,)`` (as
    :attr:`~grate.training.imitation.BCResult.states` holds them, with :data:`REPLAY_KEYS`) to
    the label file ``path``, atomically, and check that it replays to the same observations.

    ``env_config`` is the env that made them; its map folder is not stored (it is a path of
    this machine): :func:`replay_label_file` is given it. ``teacher`` (JSON-able, e.g. the
    labelling planner and its options) is stored as the file's ``meta["teacher"]``.

    Raises:
        KeyError: ``states`` lack :data:`REPLAY_KEYS` or every label.
    """
    missing = [k for k in REPLAY_KEYS if k not in states.keys(True)]
    if missing:
        raise KeyError(f"labelled states lack {missing}: only a stage run with algorithm.bc.save_dataset=true "
                       "keeps what replays them")
    labels = [k for k in _LABELS if k in states.keys()]
    if not labels:
        raise KeyError(f"labelled states hold none of the labels {list(_LABELS)}")
    episodes = _episodes(states)
    index = np.concatenate(episodes) if episodes else np.zeros(0, dtype=np.int64)
    map_set = make_map_set(env_config.map_dir, env_config.map_count, env_config.map_seed,
                           env_config.map_width, env_config.map_height)
    maps = [int(states.get(keys.MAP_INDEX)[e[0]].item()) for e in episodes]
    stored_config = dataclasses.asdict(dataclasses.replace(env_config, map_dir=None))
    meta = {
        "format": LABEL_FILE_FORMAT,
        "env": stored_config,
        "map_source": "folder" if env_config.map_dir is not None else "generated",
        "labels": labels,
        "teacher": teacher or {},
    }
    arrays = {
        "meta": np.array(json.dumps(meta)),
        "episode_map": np.array(maps, dtype=np.int64),
        "episode_name": np.array([map_set.get(m).name for m in maps]),
        "episode_offsets": np.cumsum([0] + [e.size for e in episodes]).astype(np.int64),
        "actions": states.get(keys.ACTION).reshape(-1).numpy()[index].astype(np.int8),
        "travel": states.get(keys.TRAVEL_DISTANCE).reshape(-1).numpy()[index].astype(np.float32),
    }
    for key in labels:
        arrays[key] = states.get(key).numpy()[index]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    scratch = path.with_name(path.name + ".partial.npz")
    np.savez_compressed(scratch, **arrays)
    try:  # a file that does not replay to the states it was made from never takes the name
        replayed = replay_label_file(scratch, env_config, map_dir=env_config.map_dir)
        for key in keys.GRAPH_IN_KEYS:
            if key != keys.EDGE_MASK and not torch.equal(replayed.get(key), states.get(key)[torch.from_numpy(index)]):
                raise RuntimeError(f"{path}: the replayed {key!r} differs from the labelled states' "
                                   "(the simulator is not deterministic here?); nothing written")
    except BaseException:
        scratch.unlink()
        raise
    os.replace(scratch, path)
    return path


def replay_label_file(path: str | os.PathLike, env_config: ExplorationEnvConfig,
                      map_dir: str | os.PathLike | None = None) -> TensorDictBase:
    """The labelled states of the label file ``path``, rebuilt by replaying its episodes on
    the maps of ``map_dir`` with the file's simulator settings and ``env_config``'s layout.

    Returns:
        Batch ``(T,)``: the env's observation entries, ``action``, the labels the file holds
        and :data:`REPLAY_KEYS` (episode ids are the file's episode numbers).

    Raises:
        ValueError: not a label file, another format, a map that is not the recorded one,
            or a replay that does not reach the recorded states.
    """
    path = Path(path)
    try:
        data = np.load(path, allow_pickle=False)
        meta = json.loads(str(data["meta"]))
    except (OSError, ValueError, KeyError) as error:
        raise ValueError(f"{path}: not a label file ({error})") from None
    if meta.get("format") != LABEL_FILE_FORMAT:
        raise ValueError(f"{path}: label file format {meta.get('format')!r}, this version reads {LABEL_FILE_FORMAT}")
    map_dir = None if map_dir is None else os.fspath(map_dir)
    if (meta["map_source"] == "folder") != (map_dir is not None):
        raise ValueError(f"{path}: its states were made on {meta['map_source']} maps; give "
                         + ("the folder they came from (env.map_dir)" if map_dir is None else "no map folder"))
    env = ExplorationEnv(config=_replay_env_config(meta["env"], env_config, map_dir))
    offsets, actions, travel = data["episode_offsets"], data["actions"].astype(np.int64), data["travel"]
    names = data["episode_name"]
    observed = list(env.observation_spec.keys())
    parts = []
    for e, map_index in enumerate(data["episode_map"].tolist()):
        first, last = int(offsets[e]), int(offsets[e + 1])
        td = env.reset(TensorDict({keys.MAP_INDEX: torch.tensor([map_index])}, batch_size=()))
        name = env.map_set.get(map_index).name
        if name != str(names[e]):
            source = "the generated maps have" if map_dir is None else f"the maps of {map_dir} have"
            raise ValueError(f"{path}: episode {e} was played on map {str(names[e])!r} (index {map_index}), "
                             f"{source} {name!r} there")
        for step in range(first, last):
            reached = float(td.get(keys.TRAVEL_DISTANCE))
            legal = bool(td.get(keys.ACTION_MASK)[actions[step]])
            if not legal or not np.isclose(reached, travel[step], rtol=0, atol=1e-3):
                what = (f"has no neighbour in slot {actions[step]}, the recorded action" if not legal else
                        f"replays to {reached:.3f} px travelled, the file says {travel[step]:.3f}")
                raise ValueError(f"{path}: episode {e} (map {name!r}) step {step - first} {what}: "
                                 "other maps or simulator settings")
            td.set(keys.ACTION, torch.tensor(actions[step]))
            td = env.step(td)
            following = td.get("next")
            state = td.select(*observed, keys.ACTION)
            parts.append(state.update({("next", k): following.get(k) for k in keys.NEXT_TRANSITION_KEYS}))
            td = following
    states = torch.stack(parts) if parts else TensorDict({}, batch_size=(0,))
    for key in meta["labels"]:
        states.set(key, torch.from_numpy(data[key]))
    episode = np.repeat(np.arange(offsets.size - 1), np.diff(offsets))
    states.set(TRAJECTORY, torch.from_numpy(episode))
    return states
