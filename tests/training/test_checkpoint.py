"""Checkpoint files and the policy export."""

import pytest
import torch

from grate import keys
from grate.modules import make_actor, model_config
from grate.testing import synthetic_observation
from grate.modules.policy_io import CheckpointError, GreedyPolicy, atomic_save, export_policy, load_policy
from grate.training.checkpoint import list_checkpoints, load_checkpoint, save_checkpoint

from .conftest import TINY_MODEL


def test_atomic_save_leaves_no_temporary_file(tmp_path):
    path = atomic_save({"a": 1}, tmp_path / "sub" / "x.pt")
    assert torch.load(path) == {"a": 1}
    assert [p.name for p in path.parent.iterdir()] == ["x.pt"]


def test_failed_save_keeps_the_previous_file(tmp_path, monkeypatch):
    path = atomic_save({"v": 1}, tmp_path / "x.pt")

    def broken(obj, f, *args, **kwargs):
        f.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", broken)
    with pytest.raises(OSError, match="disk full"):
        atomic_save({"v": 2}, path)
    monkeypatch.undo()
    assert torch.load(path) == {"v": 1} and [p.name for p in tmp_path.iterdir()] == ["x.pt"]


def test_save_checkpoint_orders_and_prunes(tmp_path):
    for frames in (5, 100, 20, 7):
        save_checkpoint(tmp_path, {"counters": {"frames": frames}}, frames=frames, keep_last=3)
    assert [p.name for p in list_checkpoints(tmp_path)] == ["ckpt_0000000007.pt", "ckpt_0000000020.pt",
                                                            "ckpt_0000000100.pt"]
    assert load_checkpoint(tmp_path / "ckpt_0000000100.pt")["counters"] == {"frames": 100}


def test_load_checkpoint_errors(tmp_path):
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(tmp_path / "missing.pt")
    torch.save({"format": "something-else"}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="not a grate training checkpoint"):
        load_checkpoint(tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="neither a grate policy export"):
        load_policy(tmp_path / "other.pt")


def _policy_bytes(tmp_path):
    return export_policy(tmp_path / "good.pt", make_actor(TINY_MODEL), model_config(TINY_MODEL)).read_bytes()


def _corrupted(data):
    bad = bytearray(data)
    bad[70:140] = b"\xff" * 70  # inside the pickled entries, past the archive's first header
    return bytes(bad)


BAD_FILES = {
    "text": (lambda good: b"this is a note, not a policy\n", r"is not a {what}: it was not written by torch\.save"),
    "empty": (lambda good: b"", r"is empty"),
    "truncated": (lambda good: good[: len(good) // 2], r"is truncated or corrupted"),
    "corrupted": (_corrupted, r"is truncated or corrupted"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_unreadable_files_fail_with_one_line_naming_them(tmp_path, case):
    make, pattern = BAD_FILES[case]
    path = tmp_path / f"{case}.pt"
    path.write_bytes(make(_policy_bytes(tmp_path)))
    for load, what in ((load_policy, "policy file"), (load_checkpoint, "checkpoint")):
        with pytest.raises(CheckpointError, match=pattern.format(what=what)) as info:
            load(path)
        message = str(info.value)
        assert str(path) in message and "\n" not in message


def test_a_file_of_another_layout_or_holding_something_else_is_refused(tmp_path):
    payload = torch.load(export_policy(tmp_path / "p.pt", make_actor(TINY_MODEL), model_config(TINY_MODEL)),
                         weights_only=False)
    torch.save({**payload, "observation_layout": 1}, tmp_path / "old.pt")
    with pytest.raises(CheckpointError, match="observation layout 1"):
        load_policy(tmp_path / "old.pt")
    torch.save([1, 2, 3], tmp_path / "list.pt")
    with pytest.raises(CheckpointError, match="holds a list"):
        load_policy(tmp_path / "list.pt")
    torch.save({**payload, "state_dict": None}, tmp_path / "broken.pt")
    with pytest.raises(CheckpointError, match="state_dict entry is missing"):
        load_policy(tmp_path / "broken.pt")


def test_a_stale_temporary_of_a_killed_save_is_ignored_and_removed(tmp_path):
    save_checkpoint(tmp_path, {"counters": {"frames": 1}}, frames=1)
    (tmp_path / ".ckpt_0000000002.pt.tmp-99999").write_bytes(b"half")
    (tmp_path / ".buffer_0000000002.tmp").mkdir()
    assert [p.name for p in list_checkpoints(tmp_path)] == ["ckpt_0000000001.pt"]
    save_checkpoint(tmp_path, {"counters": {"frames": 3}}, frames=3)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt_0000000001.pt", "ckpt_0000000003.pt"]


def test_policy_export_round_trip(tmp_path):
    torch.manual_seed(0)
    actor = make_actor(TINY_MODEL)
    path = export_policy(tmp_path / "policy.pt", actor, model_config(TINY_MODEL), metadata={"frames": 12})
    planner = load_policy(path)
    assert isinstance(planner, GreedyPolicy) and planner.model_config == model_config(TINY_MODEL)
    obs = synthetic_observation((4,), max_nodes=40, node_count=(10, 40), seed=1)
    out = planner(obs.clone())
    logits = out[keys.LOGITS].masked_fill(~obs[keys.ACTION_MASK], float("-inf"))
    assert torch.equal(out[keys.ACTION], logits.argmax(-1))
    bare = load_policy(path, greedy=False)
    for a, b in zip(actor.state_dict().values(), bare.state_dict().values()):
        assert torch.equal(a, b)
    assert torch.load(path, weights_only=False)["metadata"] == {"frames": 12}


def test_policy_files_report_their_training_frames(tmp_path):
    actor = make_actor(TINY_MODEL)
    cfg = model_config(TINY_MODEL)
    with_bc = export_policy(tmp_path / "a.pt", actor, cfg, metadata={"frames": 100, "bc_frames": 3000})
    assert load_policy(with_bc).options()["trained_frames"] == 3100
    # Files that do not say how long they trained report nothing rather than a guess.
    assert "trained_frames" not in load_policy(export_policy(tmp_path / "b.pt", actor, cfg, metadata={"frames": 5})).options()
