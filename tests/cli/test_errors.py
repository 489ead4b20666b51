"""Every user-facing mistake ends in one line naming it, a non-zero exit and no traceback.

The table runs each app's console entry point in this process (as ``grate-eval ARGS`` would,
with ``sys.argv`` set); two cases go through a real subprocess, with and without
``HYDRA_FULL_ERROR=1``.
"""

import os
import subprocess
import sys

import pytest
import torch

from grate.cli import evaluate, explore, train
from grate.modules import make_actor, model_config
from grate.modules.policy_io import export_policy

TINY_MODEL = {"encoder": "graph_transformer", "name": "tiny", "embed_dim": 16, "num_heads": 2, "num_layers": 1}
SMALL_EVAL = ["maps.count=1", "maps.width=320", "maps.height=240", "progress=false"]


def _files(tmp_path):
    """The files the cases point at: a text file, an empty and a junk map folder, policy files."""
    (tmp_path / "notes.txt").write_text("these are my notes, not a policy\n")
    (tmp_path / "empty").mkdir()
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "map.png").write_text("not an image")
    export_policy(tmp_path / "grate_policy.pt", make_actor(TINY_MODEL), model_config(TINY_MODEL))
    run = tmp_path / "old_run"
    run.mkdir()
    (run / "policy.pt").write_bytes((tmp_path / "grate_policy.pt").read_bytes())
    checkpoints = tmp_path / "broken_run" / "checkpoints"
    checkpoints.mkdir(parents=True)
    (checkpoints / "ckpt_0000000064.pt").write_text("a text file where a checkpoint should be\n")


# (app, arguments, what the one line must say); {tmp} is the test's folder.
CASES = {
    "misspelt key": ("eval", ["workerz=2"], "workerz"),
    "misspelt nested key": ("eval", ["planner.temprature=1"], "planner.temprature"),
    "wrong type": ("eval", ["maps.count=abc"], "maps.count"),
    "negative count": ("eval", ["maps.count=-3"], "maps.count=-3"),
    "negative workers": ("eval", ["workers=-1"], "workers=-1"),
    "zero workers": ("eval", ["workers=0"], "workers=0"),
    "missing map folder": ("eval", ["maps.dir={tmp}/no_such_maps"], "no_such_maps"),
    "empty map folder": ("eval", ["maps.dir={tmp}/empty"], "holds no .png files"),
    "no readable map": ("eval", ["maps.dir={tmp}/junk"], "map.png"),
    "unknown planner": ("eval", ["planner=nearset"], "planner/nearset"),
    "text file as a checkpoint": ("eval", ["planner=grate", "planner.checkpoint={tmp}/notes.txt"],
                                  "is not a policy file"),
    "policy of another model": ("eval", ["planner=ariadne", "planner.checkpoint={tmp}/grate_policy.pt"],
                                "holds a graph_transformer model"),
    "explore, misspelt key": ("explore", ["workerz=2"], "workerz"),
    "explore, negative count": ("explore", ["maps.count=-1"], "maps.count=-1"),
    "explore, text file as a checkpoint": ("explore", ["planner=grate", "planner.checkpoint={tmp}/notes.txt"],
                                           "is not a policy file"),
    "train, unknown model": ("train", ["model=nope"], "model/nope"),
    "train, misspelt key": ("train", ["algorithm.batch_sise=64"], "algorithm.batch_sise"),
    "train, wrong type": ("train", ["algorithm.batch_size=abc"], "algorithm.batch_size"),
    "train, negative workers": ("train", ["collector.workers=-1"], "collector.workers"),
    "train, existing run": ("train", ["experiment=smoke", "out_dir={tmp}/old_run"], "already holds a training run"),
    "train, text file as a checkpoint": ("train", ["experiment=smoke", "resume=true", "out_dir={tmp}/broken_run"],
                                         "ckpt_0000000064.pt is not a checkpoint"),
    "train, text file as init_from": ("train", ["experiment=smoke", "out_dir={tmp}/fresh", "init_from={tmp}/notes.txt"],
                                      "notes.txt is not a checkpoint"),
}
# Found while composing the config (about a second each); the others get as far as the run.
CONFIG_MISTAKES = {"misspelt key", "misspelt nested key", "wrong type", "unknown planner", "explore, misspelt key",
                   "train, unknown model", "train, misspelt key", "train, wrong type"}
APPS = {"eval": (evaluate.main, "grate-eval"), "explore": (explore.main, "grate-explore"), "train": (train.main, "grate-train")}


@pytest.mark.parametrize(
    "case", [case if case in CONFIG_MISTAKES else pytest.param(case, marks=pytest.mark.slow) for case in CASES]
)
def test_each_mistake_ends_in_one_line(case, tmp_path, monkeypatch, capfd):
    app, args, expected = CASES[case]
    _files(tmp_path)
    main, prog = APPS[app]
    args = [a.format(tmp=tmp_path) for a in args]
    if not any(a.startswith("out_dir=") for a in args):
        args.append(f"out_dir={tmp_path / 'out'}")
    if app != "train":
        args = SMALL_EVAL + args
    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)
    monkeypatch.setattr(sys, "argv", [prog, *args])
    torch.set_num_threads(torch.get_num_threads())  # the apps may not change it for later tests
    with pytest.raises(SystemExit) as info:
        main()
    err = capfd.readouterr().err
    lines = [line for line in err.splitlines() if line.strip() and "[INFO]" not in line and "[WARNING]" not in line]
    assert info.value.code not in (0, None), err
    assert "Traceback" not in err, err
    assert len(lines) == 1, err
    assert lines[0].startswith(f"{prog}: ") and expected in lines[0], lines[0]


def _cli(args, tmp_path, **env):
    cmd = [sys.executable, "-m", "grate.cli.evaluate", *SMALL_EVAL, f"out_dir={tmp_path / 'out'}", *args]
    return subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=300,
                          env={**os.environ, **env})


@pytest.mark.slow
def test_the_real_command_line_and_the_full_error_switch(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    done = subprocess.run([sys.executable, "-m", "grate.cli.evaluate", *SMALL_EVAL, "maps.count=-3",
                           f"out_dir={tmp_path / 'out'}"], cwd=tmp_path, capture_output=True, text=True,
                          timeout=300, env=env)
    assert done.returncode == 1 and done.stderr.strip().splitlines()[-1].startswith("grate-eval: maps.count=-3")
    assert "Traceback" not in done.stderr
    full = _cli(["maps.count=-3"], tmp_path, HYDRA_FULL_ERROR="1")
    assert full.returncode != 0 and "Traceback" in full.stderr and "maps.count=-3" in full.stderr
