"""Averaging policies' weights: the mean is exact, mixed models are refused, the CLI writes a loadable file."""

import pytest
import torch

from grate.cli import average
from grate.modules import (CheckpointMismatchError, average_policies, export_policy, load_policy, make_actor,
                           model_config)
from grate.planners import make_planner

TINY = {"encoder": "graph_transformer", "name": "tiny", "embed_dim": 16, "num_heads": 2, "num_layers": 1}


def _export(path, seed, model=TINY):
    torch.manual_seed(seed)
    actor = make_actor(model)
    export_policy(path, actor, model_config(model))
    return actor.state_dict()


def test_the_weighted_mean_of_every_tensor(tmp_path):
    a = _export(tmp_path / "a.pt", 0)
    b = _export(tmp_path / "b.pt", 1)
    out = average_policies([tmp_path / "a.pt", tmp_path / "b.pt"], tmp_path / "mean.pt", weights=[3, 1])
    mean = load_policy(out, greedy=False).state_dict()
    assert set(mean) == set(a)
    for name in a:
        assert torch.allclose(mean[name], 0.75 * a[name] + 0.25 * b[name], atol=1e-6), name
    assert not torch.equal(a["module.0.module.encoder.input.weight"], b["module.0.module.encoder.input.weight"])
    metadata = torch.load(out, weights_only=False)["metadata"]
    assert metadata == {"averaged_from": ["a.pt", "b.pt"], "weights": [0.75, 0.25]}


def test_one_file_is_copied_and_the_mean_plans(tmp_path):
    a = _export(tmp_path / "a.pt", 0)
    out = average_policies([tmp_path / "a.pt"], tmp_path / "same.pt")
    copy = load_policy(out, greedy=False).state_dict()
    assert all(torch.equal(copy[k], a[k]) for k in a)
    assert make_planner("grate", checkpoint=str(out), model=TINY) is not None


def test_another_model_is_refused_naming_the_file(tmp_path):
    _export(tmp_path / "a.pt", 0)
    _export(tmp_path / "wide.pt", 0, {**TINY, "embed_dim": 32})
    with pytest.raises(CheckpointMismatchError, match=r"wide\.pt.*model\.embed_dim"):
        average_policies([tmp_path / "a.pt", tmp_path / "wide.pt"], tmp_path / "mean.pt")
    assert not (tmp_path / "mean.pt").exists()


@pytest.mark.parametrize("weights, message", [([1.0], "1 weights for 2"), ([1.0, -1.0], "non-negative"),
                                              ([0.0, 0.0], "not all zero"), ([float("nan"), 1.0], "finite")])
def test_bad_weights_are_refused(tmp_path, weights, message):
    _export(tmp_path / "a.pt", 0)
    _export(tmp_path / "b.pt", 1)
    with pytest.raises(ValueError, match=message):
        average_policies([tmp_path / "a.pt", tmp_path / "b.pt"], tmp_path / "mean.pt", weights=weights)


def test_the_command_line(tmp_path, capsys):
    _export(tmp_path / "a.pt", 0)
    _export(tmp_path / "b.pt", 1)
    assert average.main([str(tmp_path / "mean.pt"), str(tmp_path / "a.pt"), str(tmp_path / "b.pt")]) == 0
    assert "mean of 2 policies" in capsys.readouterr().out
    assert load_policy(tmp_path / "mean.pt") is not None
    (tmp_path / "notes.txt").write_text("not a policy\n")
    with pytest.raises(SystemExit) as info:
        average.main([str(tmp_path / "x.pt"), str(tmp_path / "a.pt"), str(tmp_path / "notes.txt")])
    assert info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("grate-average: ") and "notes.txt" in err[0], err
