"""Label files: a stage's labels as replayable episodes, rebuilt to the very same states."""

import dataclasses
import json

import numpy as np
import pytest
import torch

from grate import keys
from grate.training import Trainer
from grate.training.imitation import load_labelled_states
from grate.training.label_store import TRAJECTORY, export_label_file, replay_label_file

from .conftest import tiny_config

LABELS = (keys.EXPERT_ACTION, keys.EXPERT_PROBS, keys.EXPERT_SCORES)
BC = {"enabled": True, "planner": "rollout", "target": "scores", "frames": 48, "steps": 2, "rounds": 1,
      "batch_size": 16, "save_dataset": True}


@pytest.fixture(scope="module")
def labelled_stage(tmp_path_factory):
    """A rollout-scored stage that saved its states: ``(config, folder, label file)``."""
    out = tmp_path_factory.mktemp("stage")
    config = tiny_config(out, total_frames=0, checkpoint={"every_frames": 0, "at_end": False},
                         eval={"at_start": False}, algorithm={"bc": BC})
    frames = Trainer(config).run()["counters"]["bc_frames"]
    folder = out / "bc_datasets" / f"{frames:010d}"
    return config, folder, folder.with_suffix(".npz")


def test_a_label_file_replays_to_the_saved_states(labelled_stage):
    config, folder, label_file = labelled_stage
    saved = load_labelled_states(folder, LABELS)
    replayed = replay_label_file(label_file, config.env)
    # Every state of the stage starts an episode or follows one from its start, so all replay.
    assert replayed.numel() == saved.numel() >= 48
    trajectory = saved.get(TRAJECTORY).numpy()
    order = np.concatenate([np.flatnonzero(trajectory == t) for t in dict.fromkeys(trajectory.tolist())])
    saved = saved[torch.from_numpy(order)]
    for key in (keys.NODE_FEATURES, keys.NEIGHBOURS, keys.CURRENT_NODE, keys.NODE_COUNT, keys.ACTION_MASK,
                keys.ACTION, keys.MAP_INDEX, keys.TRAVEL_DISTANCE, *LABELS, ("next", keys.REWARD),
                ("next", keys.DONE)):
        assert torch.equal(replayed.get(key), saved.get(key)), key
    # A few bytes a state instead of the observation's kilobytes, and what labelled them.
    assert label_file.stat().st_size < 300 * saved.numel()
    with np.load(label_file) as data:
        assert json.loads(str(data["meta"]))["teacher"] == {"planner": "rollout", "options": {}, "target": "scores"}


def test_a_stage_fits_on_a_label_file_alone(labelled_stage, tmp_path):
    config, _, label_file = labelled_stage
    refit = {**BC, "frames": 0, "steps": 3, "save_dataset": False, "datasets": [str(label_file)]}
    trainer = Trainer(tiny_config(tmp_path, total_frames=0, checkpoint={"every_frames": 0, "at_end": False},
                                  eval={"at_start": False}, algorithm={"bc": refit}))
    before = {k: v.clone() for k, v in trainer.actor.state_dict().items()}
    summary = trainer.run()
    assert summary["counters"]["bc_steps"] == 3
    assert any(not torch.equal(before[k], v) for k, v in trainer.actor.state_dict().items())


def _tampered(label_file, out, **changes):
    """A copy of ``label_file`` with some arrays replaced."""
    with np.load(label_file) as data:
        arrays = {name: data[name] for name in data.files}
    arrays.update(changes)
    np.savez(out, **arrays)
    return out


def test_replaying_on_other_maps_or_another_simulator_fails_naming_the_file(labelled_stage, tmp_path):
    config, _, label_file = labelled_stage
    with np.load(label_file) as data:
        names, meta, travel = data["episode_name"], json.loads(str(data["meta"])), data["travel"]
    renamed = _tampered(label_file, tmp_path / "renamed.npz", episode_name=np.array(["elsewhere"] * names.size))
    with pytest.raises(ValueError, match=r"renamed\.npz: episode 0 was played on map 'elsewhere'"):
        replay_label_file(renamed, config.env)
    meta["env"]["sim"]["graph"]["node_spacing"] += 4  # another simulator: other graphs, other moves
    resimulated = _tampered(label_file, tmp_path / "resim.npz", meta=np.array(json.dumps(meta)))
    with pytest.raises(ValueError, match=r"resim\.npz: episode \d+ .* other maps or simulator settings"):
        replay_label_file(resimulated, config.env)
    with pytest.raises(ValueError, match="made on generated maps; give no map folder"):
        replay_label_file(label_file, config.env, map_dir=tmp_path)
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="bad.npz: not a label file"):
        replay_label_file(bad, config.env)
    assert travel[0] == 0


def test_export_orders_episodes_by_travel_and_drops_those_that_lost_their_start(labelled_stage, tmp_path):
    # A full dataset writes over its oldest slots: storage order is then rotated, and the
    # episode whose first states were overwritten cannot be replayed.
    config, folder, _ = labelled_stage
    states = load_labelled_states(folder, LABELS)
    rotated = torch.cat([states[20:], states[:20]])
    whole = replay_label_file(export_label_file(rotated, config.env, tmp_path / "rotated.npz"), config.env)
    assert whole.numel() == states.numel()
    first = states.get(TRAJECTORY)[0]
    cut = states[1:]
    kept = replay_label_file(export_label_file(cut, config.env, tmp_path / "cut.npz"), config.env)
    assert kept.numel() == states.numel() - int((states.get(TRAJECTORY) == first).sum())


def test_an_export_that_does_not_replay_leaves_no_file(labelled_stage, tmp_path):
    config, folder, _ = labelled_stage
    states = load_labelled_states(folder, LABELS)
    graph = dataclasses.replace(config.env.sim.graph, node_spacing=config.env.sim.graph.node_spacing + 4)
    other = dataclasses.replace(config.env, sim=dataclasses.replace(config.env.sim, graph=graph))
    with pytest.raises(ValueError, match="other maps or simulator settings"):
        export_label_file(states, other, tmp_path / "x.npz")
    assert list(tmp_path.iterdir()) == []


def test_export_refuses_states_without_replay_keys(labelled_stage, tmp_path):
    config, folder, _ = labelled_stage
    states = load_labelled_states(folder, LABELS).exclude(TRAJECTORY)
    with pytest.raises(KeyError, match="save_dataset"):
        export_label_file(states, config.env, tmp_path / "x.npz")
