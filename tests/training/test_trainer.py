"""The trainer end to end: Hydra smoke run, interruption and resume, exactness, mismatches."""

import dataclasses
import json
import os
import shutil
import signal

import pytest
import torch
from hydra import compose, initialize_config_dir

from grate import keys
from grate.cli import train as app
from grate.envs import ExplorationEnv, ObservationLayout
from grate.modules.policy_io import CheckpointMismatchError, load_policy
from grate.training import (
    Trainer,
    latest_checkpoint,
    load_checkpoint,
)
from grate.training.checkpoint import INPUT_WEIGHT_SUFFIX, list_checkpoints
from grate.training.config import BCConfig
from grate.training.imitation import load_labelled_states

from .conftest import TINY_MODEL, tiny_config, tiny_env


class TrainingInterrupted(RuntimeError):
    """Raised by a callback to simulate a crash in the middle of a run."""


def _interrupt_at(frames):
    def callback(trainer, event):
        if event == "batch" and trainer.counters.frames >= frames:
            raise TrainingInterrupted(f"stopped at {trainer.counters.frames} frames")

    return callback


def _params(trainer):
    return {k: v.detach().clone() for k, v in trainer.loss.state_dict().items()}


@pytest.mark.slow
def test_smoke_run_through_hydra_compose(tmp_path):
    with initialize_config_dir(str(app.CONF_DIR), version_base="1.3"):
        cfg = compose("train", overrides=["experiment=smoke", "progress=false", f"out_dir={tmp_path}",
                                          "model.embed_dim=16", "model.num_layers=1", "eval.map_count=1"])
    summary = app.run(cfg)
    counters = summary["counters"]
    assert counters["frames"] == 256 and counters["updates"] > 0 and counters["episodes"] > 0
    assert sorted(p.name for p in (tmp_path / "checkpoints").glob("*.pt")) == ["ckpt_0000000128.pt",
                                                                              "ckpt_0000000256.pt"]
    assert (tmp_path / "checkpoints" / "buffer_0000000256").is_dir()
    assert (tmp_path / "policy.pt").is_file() and (tmp_path / "policy_best.pt").is_file()
    assert json.loads((tmp_path / "train_summary.json").read_text())["counters"]["frames"] == 256
    scalars = tmp_path / "logs" / "grate" / "scalars"
    for name in ("train/loss_actor", "train/loss_qvalue", "train/loss_alpha", "train/alpha", "train/entropy",
                 "train/episode_return", "train/steps_per_s", "train/updates_per_s", "eval/success_rate",
                 "eval/distance_mean"):
        assert (scalars / f"{name}.csv").is_file(), name
    planner = load_policy(tmp_path / "policy.pt")
    assert planner.model_config.embed_dim == 16
    from grate.training.plots import plot_learning_curves

    assert plot_learning_curves(tmp_path).is_file()


def test_interrupted_run_resumes_to_the_same_counters(tmp_path):
    config = tiny_config(tmp_path)
    seen = {}

    def remember(trainer, event):
        if event == "checkpoint":
            seen[trainer.counters.frames] = (dataclasses.asdict(trainer.counters), len(trainer.buffer),
                                             _params(trainer))

    with pytest.raises(TrainingInterrupted):
        Trainer(config, callbacks=[remember, _interrupt_at(96)]).run()
    assert latest_checkpoint(tmp_path / "checkpoints").name == "ckpt_0000000064.pt"

    resumed = Trainer(dataclasses.replace(config, resume=True))
    resumed.restore(latest_checkpoint(tmp_path / "checkpoints"))
    counters, buffer_size, params = seen[64]
    assert dataclasses.asdict(resumed.counters) == {**counters, "resumes": 1, "wall_time_s": counters["wall_time_s"]}
    assert len(resumed.buffer) == buffer_size
    restored = _params(resumed)
    assert all(torch.equal(restored[k], params[k]) for k in params)

    summary = Trainer(dataclasses.replace(config, resume=True)).run()
    assert summary["counters"]["frames"] == 128 and summary["counters"]["resumes"] == 1
    assert summary["counters"]["updates"] > counters["updates"]
    # The CSV log was rewound to the checkpoint: every step appears once.
    steps = [int(line.split(",")[0]) for line in
             (tmp_path / "logs" / "grate" / "scalars" / "train" / "buffer_size.csv").read_text().splitlines()]
    assert steps == sorted(set(steps)) and steps[-1] == 128


def test_resume_is_exact_for_the_learner(tmp_path):
    """From the same checkpoint, further updates give bit-identical parameters, optimiser states
    and buffer samples (networks, targets, Adam moments, RNGs and buffer are all restored)."""
    config = tiny_config(tmp_path, checkpoint={"every_frames": 0})
    first = Trainer(config)
    first.run()  # checkpoints at the end (128 frames)
    path = latest_checkpoint(tmp_path / "checkpoints")
    second = Trainer(config)
    second.restore(path)
    assert second.counters.frames == first.counters.frames and second.counters.updates == first.counters.updates
    assert torch.equal(second.buffer[torch.arange(len(second.buffer))]["action"],
                       first.buffer[torch.arange(len(first.buffer))]["action"])
    for trainer in (first, second):
        trainer.update(5)
    p1, p2 = _params(first), _params(second)
    assert p1.keys() == p2.keys() and all(torch.equal(p1[k], p2[k]) for k in p1)
    for name in first.optimisers:
        s1, s2 = first.optimisers[name].state_dict()["state"], second.optimisers[name].state_dict()["state"]
        assert all(torch.equal(s1[i]["exp_avg"], s2[i]["exp_avg"]) for i in s1)
    assert first.target_updater.counter == second.target_updater.counter


def test_checkpoint_of_another_model_is_rejected(tmp_path):
    config = tiny_config(tmp_path, total_frames=64, checkpoint={"every_frames": 0})
    Trainer(config).run()
    other = tiny_config(tmp_path, total_frames=64, model={**TINY_MODEL, "embed_dim": 32}, resume=True)
    with pytest.raises(CheckpointMismatchError, match=r"model\.embed_dim \(saved 16, configured 32\)"):
        Trainer(other).run()
    # Same config fields but different weights' shapes: the state-dict check names the entry.
    path = latest_checkpoint(tmp_path / "checkpoints")
    state = load_checkpoint(path)
    key = next(k for k in state["loss"] if k.startswith("actor_network_params") and k.endswith("weight"))
    state["loss"][key] = torch.zeros(3, 3)
    torch.save(state, path)
    with pytest.raises(CheckpointMismatchError, match="shape mismatches .*" + key.split(".")[-2]):
        Trainer(dataclasses.replace(config, resume=True)).restore(path)
    with pytest.raises(CheckpointMismatchError, match="model.embed_dim"):
        load_policy(tmp_path / "policy.pt", model={**TINY_MODEL, "embed_dim": 32})


def test_keep_last_and_buffer_beside_newest(tmp_path):
    config = tiny_config(tmp_path, total_frames=160, checkpoint={"every_frames": 32, "keep_last": 2})
    Trainer(config).run()
    names = [p.name for p in list_checkpoints(tmp_path / "checkpoints")]
    assert names == ["ckpt_0000000128.pt", "ckpt_0000000160.pt"]
    assert [p.name for p in (tmp_path / "checkpoints").glob("buffer_*")] == ["buffer_0000000160"]
    assert not list((tmp_path / "checkpoints").glob(".*tmp*"))


def test_eval_maps_must_be_held_out(tmp_path):
    with pytest.raises(ValueError, match="overlap the training maps"):
        Trainer(tiny_config(tmp_path, eval={"map_seed": 500, "map_count": 2}))
    env = dataclasses.replace(tiny_config().env, map_count=None)
    with pytest.raises(ValueError, match="env.map_count"):
        Trainer(tiny_config(tmp_path, env=env, eval={"map_count": 2}))


def test_warm_start_imitates_the_planner(tmp_path):
    config = tiny_config(
        tmp_path, total_frames=32, checkpoint={"every_frames": 0}, eval={"map_count": 1, "at_end": True},
        algorithm={"batch_size": 8, "init_frames": 32, "updates_per_episode": 1,
                   "bc": {"enabled": True, "frames": 128, "steps": 60, "rounds": 2, "batch_size": 32, "lr": 3e-3,
                          "temperature": 0.05, "heldout_maps": 1}},
    )
    trainer = Trainer(config)
    summary = trainer.run()
    assert summary["counters"]["bc_done"] and summary["counters"]["bc_frames"] == 128
    scalars = tmp_path / "logs" / "grate" / "scalars" / "bc"
    losses = [float(line.split(",")[1]) for line in (scalars / "loss.csv").read_text().splitlines()]
    assert len(losses) == 2 and losses[-1] < 3.2  # below the uniform policy's log(25)
    assert (scalars / "accuracy.csv").is_file() and (scalars / "beta.csv").is_file()
    heldout = [float(line.split(",")[1]) for line in (scalars / "heldout_accuracy.csv").read_text().splitlines()]
    assert len(heldout) == 2 and all(0.0 <= a <= 1.0 for a in heldout)
    # The stage's transitions went into the SAC buffer, so updates started at once.
    assert summary["counters"]["updates"] > 0 and len(trainer.buffer) == 160


def test_resume_without_checkpoint_starts_fresh(tmp_path, caplog):
    config = tiny_config(tmp_path, total_frames=32, resume=True, checkpoint={"every_frames": 0, "at_end": False})
    with caplog.at_level("WARNING"):
        summary = Trainer(config).run()
    assert summary["counters"]["frames"] == 32 and "holds no checkpoint" in caplog.text
    shutil.rmtree(tmp_path)


def test_one_seed_trains_the_same_weights(tmp_path):
    # Collectors reset their envs when they are built, before the seed reaches them; the
    # first episode must still come from the seeded map draw.
    def run(name):
        trainer = Trainer(tiny_config(tmp_path / name, total_frames=64, checkpoint={"every_frames": 0},
                                      algorithm={"bc": {"enabled": True, "frames": 32, "steps": 4, "rounds": 1,
                                                        "batch_size": 8}}))
        trainer.run()
        return _params(trainer), trainer.counters.updates

    (first, updates), (second, again) = run("a"), run("b")
    assert updates == again > 0
    assert first.keys() == second.keys() and all(torch.equal(first[k], second[k]) for k in first)


def test_warm_start_anchor_and_untrained_eval(tmp_path):
    """The untrained actor is scored before the warm start; the anchor KL(π_ref ‖ π) decays
    linearly, keeps the actor near the warm-start actor, and survives a checkpoint."""
    bc = {"enabled": True, "frames": 64, "steps": 20, "rounds": 1, "batch_size": 16, "lr": 3e-3}
    sections = dict(total_frames=64, checkpoint={"every_frames": 0},
                    eval={"map_count": 1, "at_start": True, "keep_policies": True})
    anchored = Trainer(tiny_config(tmp_path / "a", algorithm={
        "batch_size": 8, "init_frames": 32, "updates_per_episode": 1, "lr_actor": 3e-3,
        "bc": {**bc, "anchor_weight": 2.0, "anchor_updates": 10}}, **sections))
    anchored.run()
    assert [entry["stage"] for entry in anchored.eval_history[:2]] == ["untrained", "training"]
    scalars = tmp_path / "a" / "logs" / "grate" / "scalars"
    assert (scalars / "eval_untrained" / "distance_mean.csv").read_text().startswith("0,")
    assert anchored.anchor.reference is not None
    policies = sorted(p.name for p in (tmp_path / "a" / "policies").glob("*.pt"))
    assert policies == ["policy_0000000000.pt", "policy_bc_0000000064.pt", "policy_untrained.pt"]
    assert load_policy(tmp_path / "a" / "policies" / "policy_untrained.pt").model_config.embed_dim == 16
    # Linear decay over actor updates (after the critic warm-up, here none).
    anchored.counters.updates = 5
    assert anchored.anchor_weight() == pytest.approx(1.0)
    anchored.counters.updates = 12
    assert anchored.anchor_weight() == 0.0
    anchored.counters.updates = 0
    batch = anchored.buffer.sample()
    assert float(anchored.anchor.kl(anchored.actor, batch).detach()) >= 0.0

    # Restored from its checkpoint, the reference is the warm-start actor, not the final one.
    restored = Trainer(tiny_config(tmp_path / "a", algorithm={"bc": {**bc, "anchor_weight": 2.0}}, **sections))
    restored.restore(latest_checkpoint(tmp_path / "a" / "checkpoints"))
    ref = restored.anchor.reference.state_dict()
    assert all(torch.equal(ref[k], v) for k, v in anchored.anchor.reference.state_dict().items())

    # From the same checkpoint, a strong constant anchor keeps the actor nearer the reference.
    def drift(weight):
        trainer = Trainer(tiny_config(tmp_path / "a", algorithm={
            "batch_size": 8, "init_frames": 32, "updates_per_episode": 1, "lr_actor": 3e-2,
            "bc": {**bc, "anchor_weight": weight, "anchor_updates": 0}}, **sections))
        trainer.restore(latest_checkpoint(tmp_path / "a" / "checkpoints"))
        trainer.update(20)
        with torch.no_grad():
            return float(trainer.anchor.kl(trainer.actor, batch))

    assert drift(100.0) < 0.5 * drift(0.0)


def test_init_from_a_compact_state_continues_in_a_new_folder_without_its_buffer(tmp_path):
    first = tiny_config(tmp_path / "first", total_frames=64, checkpoint={"every_frames": 0, "save_buffer": False})
    trainer = Trainer(first)
    trainer.run()
    state = latest_checkpoint(tmp_path / "first" / "checkpoints")
    assert not list(state.parent.glob("buffer_*"))
    saved = _params(trainer)
    fresh = tiny_config(tmp_path / "second", total_frames=128, init_from=str(state))
    restored = Trainer(fresh)
    restored.restore(state)
    assert all(torch.equal(restored.loss.state_dict()[k], v) for k, v in saved.items())
    summary = Trainer(fresh).run()
    assert summary["counters"]["frames"] == 128 and summary["counters"]["resumes"] == 1
    assert summary["counters"]["updates"] > trainer.counters.updates
    assert latest_checkpoint(tmp_path / "second" / "checkpoints").name == "ckpt_0000000128.pt"


def test_a_layout_2_state_continues_on_the_belief_context_acting_as_before(tmp_path):
    first = tiny_config(tmp_path / "first", total_frames=64, checkpoint={"every_frames": 0, "save_buffer": False})
    trainer = Trainer(first)
    trainer.run()
    state = latest_checkpoint(tmp_path / "first" / "checkpoints")
    wide = tiny_config(tmp_path / "second", total_frames=96, init_from=str(state), model={**TINY_MODEL, "node_dim": 10})
    assert wide.env.layout.context is True and wide.env.layout.version == 3
    with pytest.raises(CheckpointMismatchError, match=r"trained on observation layout 2, but this run's env emits "
                                                      r"layout 3"):
        Trainer(wide).restore(state)  # a resume is exact: no widening
    restored = Trainer(wide)
    restored.restore(state, widen=True)
    observation = ExplorationEnv(config=wide.env).reset()
    assert observation[keys.NODE_FEATURES].shape[-1] == 10 and observation[keys.NODE_FEATURES][:, 6:].abs().sum() > 0
    narrow = observation.clone()
    narrow.set(keys.NODE_FEATURES, observation[keys.NODE_FEATURES][:, :6].clone())
    with torch.no_grad():
        before = trainer.actor(narrow)[keys.LOGITS]
        after = restored.actor(observation.clone())[keys.LOGITS]
    torch.testing.assert_close(after, before, rtol=0, atol=1e-5)
    # Critics and target critics too: the old weights, and zeros on the new columns only.
    old, new = _params(trainer), _params(restored)
    widened = [k for k in old if k.endswith(INPUT_WEIGHT_SUFFIX)]
    assert len(widened) == 3 and set(old) == set(new)
    for k, v in old.items():
        assert torch.equal(new[k][..., :6], v) if k in widened else torch.equal(new[k], v), k
    assert all(new[k][..., 6:].abs().sum() == 0 for k in widened)
    summary = Trainer(wide).run()
    assert summary["counters"]["frames"] == 96 and summary["counters"]["resumes"] == 1
    saved = torch.load(latest_checkpoint(tmp_path / "second" / "checkpoints"), weights_only=False)
    assert saved["observation_layout"] == 3 and saved["model"]["node_dim"] == 10
    assert load_policy(tmp_path / "second" / "policy.pt").observation_layout == 3
    with pytest.raises(ValueError, match="env.layout.context=false gives observation layout 2, but "
                                         "model.node_dim=10 reads layout 3"):
        tiny_config(model={**TINY_MODEL, "node_dim": 10},
                    env=dataclasses.replace(tiny_env(), layout=ObservationLayout(max_nodes=96, context=False)))


def test_warm_start_from_a_teacher_that_reads_the_simulator(tmp_path):
    # The oracle reads the ground truth, so the envs label their own states (TeacherLabels).
    config = tiny_config(
        tmp_path, total_frames=0, checkpoint={"every_frames": 0, "at_end": False},
        eval={"at_start": False, "keep_policies": True},
        algorithm={"bc": {"enabled": True, "planner": "oracle", "frames": 64, "steps": 20, "rounds": 2,
                          "beta": 0.5, "beta_end": 0.0, "batch_size": 16, "lr": 3e-3, "temperature": 0.05,
                          "heldout_maps": 1}},
    )
    summary = Trainer(config).run()
    assert summary["counters"]["bc_frames"] == 64
    scalars = tmp_path / "logs" / "grate" / "scalars" / "bc"
    betas = [float(line.split(",")[1]) for line in (scalars / "beta.csv").read_text().splitlines()]
    assert betas == [0.5, 0.0]
    assert len((scalars / "heldout_accuracy.csv").read_text().splitlines()) == 2
    scores = [float(line.split(",")[1]) for line in (scalars / "heldout_score.csv").read_text().splitlines()]
    assert len(scores) == 2 and all(0.0 <= x <= 1.0 for x in scores)
    # Each round's actor is kept for the learning curve, with its frames on record.
    rounds = sorted((tmp_path / "policies").glob("policy_bc_*.pt"))
    assert [load_policy(p).options()["trained_frames"] for p in rounds] == [32, 64]


def test_score_regression_from_the_rollout_teacher_stays_near_its_reference(tmp_path):
    # The rollout planner scores every slot; the actor regresses them, anchored to itself.
    bc = {"enabled": True, "planner": "rollout", "target": "scores", "frames": 64, "steps": 12, "rounds": 1,
          "batch_size": 16, "lr": 3e-3, "reference_weight": 1.0, "augment": True}
    config = tiny_config(tmp_path, total_frames=0, checkpoint={"every_frames": 0, "at_end": False},
                         eval={"at_start": False}, algorithm={"bc": bc})
    trainer = Trainer(config)
    before = {k: v.clone() for k, v in trainer.actor.state_dict().items()}
    summary = trainer.run()
    assert summary["counters"]["bc_frames"] == 64 and summary["counters"]["bc_steps"] == 12
    assert any(not torch.equal(before[k], v) for k, v in trainer.actor.state_dict().items())
    scalars = tmp_path / "logs" / "grate" / "scalars" / "bc"
    kl = float((scalars / "reference_kl.csv").read_text().splitlines()[-1].split(",")[1])
    assert 0.0 <= kl < 1.0


def saving_stage(out_dir, steps: int) -> tuple[dict, int]:
    """Run a tiny stage that labels with the rollout planner and saves its states; returns its
    ``algorithm.bc`` settings and the frames it labelled."""
    bc = {"enabled": True, "planner": "rollout", "target": "scores", "frames": 48, "steps": steps, "rounds": 1,
          "batch_size": 16, "save_dataset": True}
    frames = Trainer(tiny_config(out_dir, total_frames=0, checkpoint={"every_frames": 0, "at_end": False},
                                 eval={"at_start": False}, algorithm={"bc": bc})).run()["counters"]["bc_frames"]
    return bc, frames


def test_saved_labelled_states_are_fitted_again_without_labelling(tmp_path):
    # A stage that saves its rollout-scored states; a second stage fits on them alone.
    first = tmp_path / "first"
    bc, frames = saving_stage(first, steps=4)
    saved = first / "bc_datasets" / f"{frames:010d}"  # named by the warm-start frames so far
    # The states and their label file; nothing half-written left.
    assert sorted(p.name for p in (first / "bc_datasets").iterdir()) == [saved.name, f"{saved.name}.npz"]
    states = load_labelled_states(saved, (keys.EXPERT_ACTION, keys.EXPERT_SCORES))
    assert states.numel() == frames >= 48
    scores, mask = states.get(keys.EXPERT_SCORES), states.get(keys.ACTION_MASK)
    assert torch.all(scores[~mask] == 0) and torch.allclose(scores.masked_fill(~mask, 0).amax(-1), torch.ones(frames))

    second = tmp_path / "second"
    refit = {**bc, "frames": 0, "steps": 6, "save_dataset": False, "datasets": [str(saved)]}
    trainer = Trainer(tiny_config(second, total_frames=0, checkpoint={"every_frames": 0, "at_end": False},
                                  eval={"at_start": False}, algorithm={"bc": refit}))
    before = {k: v.clone() for k, v in trainer.actor.state_dict().items()}
    summary = trainer.run()
    assert summary["counters"]["bc_frames"] == 0 and summary["counters"]["bc_steps"] == 6
    assert any(not torch.equal(before[k], v) for k, v in trainer.actor.state_dict().items())


def test_an_interrupted_warm_start_fits_and_keeps_the_states_it_labelled(tmp_path):
    # Ctrl-C after the first collected batch: that batch is fitted (steps scaled to its share
    # of the round), saved, and the run ends with a checkpoint instead of losing the stage.
    bc = {"enabled": True, "frames": 128, "steps": 8, "rounds": 2, "batch_size": 16, "save_dataset": True}
    trainer = Trainer(tiny_config(tmp_path, total_frames=64, checkpoint={"every_frames": 0, "at_end": False},
                                  eval={"at_start": False}, algorithm={"bc": bc}))
    log = trainer.log

    def interrupt_once(name, value, step=None):
        if name == "bc/agreement" and not trainer._stop.requested:
            os.kill(os.getpid(), signal.SIGINT)
        log(name, value, step)

    trainer.log = interrupt_once
    summary = trainer.run()
    counters = summary["counters"]
    assert summary["interrupted"] and counters["bc_done"] and counters["frames"] == 0
    assert counters["bc_frames"] == 32 and counters["bc_steps"] == 2  # half of round 1: 2 of its 4 steps
    saved = tmp_path / "bc_datasets" / f"{32:010d}"
    assert load_labelled_states(saved, (keys.EXPERT_ACTION,)).numel() == 32
    assert summary["checkpoint"] is not None


def test_a_stage_that_outgrows_its_dataset_says_so(tmp_path, caplog):
    bc = {"enabled": True, "frames": 64, "steps": 2, "rounds": 1, "batch_size": 16, "dataset_size": 32}
    config = tiny_config(tmp_path, total_frames=0, checkpoint={"every_frames": 0, "at_end": False},
                         eval={"at_start": False}, algorithm={"bc": bc})
    with caplog.at_level("WARNING", logger="grate.training.imitation"):
        Trainer(config).run()
    assert "fits on its last 32 states only" in caplog.text


def test_a_stage_without_frames_needs_datasets_that_exist(tmp_path):
    with pytest.raises(ValueError, match="algorithm.bc.frames must be > 0"):
        BCConfig(enabled=True, frames=0)
    config = tiny_config(tmp_path, total_frames=0, eval={"at_start": False},
                         algorithm={"bc": {"enabled": True, "frames": 0, "datasets": [str(tmp_path / "none")]}})
    with pytest.raises(FileNotFoundError, match="none is neither a folder of labelled states .* nor a label file"):
        Trainer(config).run()


def test_score_regression_needs_a_teacher_that_scores_slots(tmp_path):
    config = tiny_config(tmp_path, total_frames=0, eval={"at_start": False},
                         algorithm={"bc": {"enabled": True, "planner": "utility", "target": "scores", "frames": 16, "steps": 1}})
    with pytest.raises(ValueError, match="target=scores needs a teacher"):
        Trainer(config).run()


def test_warm_start_rerun_from_init_from_adds_rounds(tmp_path):
    bc = {"enabled": True, "frames": 64, "steps": 10, "rounds": 1, "batch_size": 16, "lr": 3e-3}
    first = tiny_config(tmp_path / "first", total_frames=0, eval={"at_start": False},
                        algorithm={"bc": bc}, checkpoint={"every_frames": 0, "save_buffer": False})
    Trainer(first).run()
    state = latest_checkpoint(tmp_path / "first" / "checkpoints")
    # Without rerun the loaded state's warm start counts as done ...
    again = tiny_config(tmp_path / "second", total_frames=0, init_from=str(state), eval={"at_start": False},
                        algorithm={"bc": bc})
    assert Trainer(again).run()["counters"]["bc_frames"] == 64
    # ... with it, the stage runs once more from the loaded actor, and the frames add up.
    rerun = tiny_config(tmp_path / "third", total_frames=0, init_from=str(state), eval={"at_start": False},
                        algorithm={"bc": {**bc, "rerun": True, "beta": 0.0, "sample": False}})
    counters = Trainer(rerun).run()["counters"]
    assert counters["bc_frames"] == 128 and counters["bc_steps"] == 20 and counters["bc_done"]


def test_init_from_another_runs_state_anchors_sac_to_its_actor(tmp_path):
    bc = {"enabled": True, "frames": 32, "steps": 4, "rounds": 1, "batch_size": 16}
    first = tiny_config(tmp_path / "first", total_frames=0, algorithm={"bc": bc})
    Trainer(first).run()
    state = latest_checkpoint(tmp_path / "first" / "checkpoints")
    anchored = Trainer(tiny_config(tmp_path / "second", total_frames=96, init_from=str(state),
                                   algorithm={"bc": {**bc, "anchor_weight": 0.5}}))
    anchored.restore(state)
    reference = {k: v.clone() for k, v in anchored.actor.state_dict().items()}
    anchored = Trainer(tiny_config(tmp_path / "second", total_frames=96, init_from=str(state),
                                   algorithm={"bc": {**bc, "anchor_weight": 0.5}}))
    anchored.run()
    kept = anchored.anchor.reference.state_dict()
    assert all(torch.equal(kept[k], v) for k, v in reference.items())
    assert anchored.anchor_weight() == 0.5


def test_a_refit_from_a_label_file_can_fit_the_late_states_only(tmp_path):
    # The label file replays each state's explored fraction; a folder saved without it is
    # refused by name, since the selection could not be made.
    first = tmp_path / "first"
    bc, frames = saving_stage(first, steps=2)
    folder = first / "bc_datasets" / f"{frames:010d}"
    refit = {**bc, "frames": 0, "steps": 6, "save_dataset": False, "fit_min_explored": 0.5,
             "reference_weight": 1.0, "datasets": [f"{folder}.npz"]}
    second = tmp_path / "second"
    trainer = Trainer(tiny_config(second, total_frames=0, checkpoint={"every_frames": 0, "at_end": False},
                                  eval={"at_start": False}, algorithm={"bc": refit}))
    before = {k: v.clone() for k, v in trainer.actor.state_dict().items()}
    assert trainer.run()["counters"]["bc_steps"] == 6
    assert any(not torch.equal(before[k], v) for k, v in trainer.actor.state_dict().items())
    refused = {**refit, "datasets": [str(folder)]}
    with pytest.raises(KeyError, match=f"{folder.name}.*explored"):
        Trainer(tiny_config(tmp_path / "third", total_frames=0, checkpoint={"every_frames": 0, "at_end": False},
                            eval={"at_start": False}, algorithm={"bc": refused})).run()
