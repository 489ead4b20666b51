"""A real ``grate-train`` run killed with SIGKILL (once during a checkpoint write) resumes from
its last complete checkpoint; SIGINT stops it with a final checkpoint and exit code 0."""

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from grate.training import load_checkpoint
from grate.training.checkpoint import list_checkpoints

TOTAL_FRAMES = 448
ARGS = ["experiment=smoke", "progress=false", "model.embed_dim=16", "model.num_layers=1", "eval.map_count=1",
        "eval.at_end=false", "collector.frames_per_batch=32", "algorithm.init_frames=32", "algorithm.batch_size=8",
        "checkpoint.every_frames=32", "checkpoint.keep_last=2", f"total_frames={TOTAL_FRAMES}"]


def _start(out: Path, *extra: str) -> subprocess.Popen:
    log = (out.parent / f"{out.name}.log").open("a")
    return subprocess.Popen([sys.executable, "-m", "grate.cli.train", *ARGS, f"out_dir={out}", *extra],
                            cwd=out.parent, stdout=log, stderr=subprocess.STDOUT, text=True)


def _temporaries(folder: Path) -> list[str]:
    try:
        return [e.name for e in os.scandir(folder) if ".tmp" in e.name]
    except FileNotFoundError:
        return []


def _wait(proc: subprocess.Popen, condition, timeout: float = 900.0, poll: float = 0.001) -> bool:
    """Poll ``condition`` until it holds (True) or the process ends (False)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        if proc.poll() is not None:
            return False
        time.sleep(poll)
    proc.kill()
    raise AssertionError("the training run made no progress")


def _frames(path: Path) -> int:
    return load_checkpoint(path)["counters"]["frames"]


def _assert_complete(checkpoints: Path) -> int:
    """Every checkpoint file loads and the newest has its buffer; returns its frames."""
    found = list_checkpoints(checkpoints)
    for path in found:
        _frames(path)
    newest = load_checkpoint(found[-1])
    assert (checkpoints / newest["buffer"]).is_dir()
    return newest["counters"]["frames"]


@pytest.mark.slow
def test_sigkill_at_random_moments_and_during_a_checkpoint_write_then_resume(tmp_path):
    out = tmp_path / "run"
    checkpoints = out / "checkpoints"
    rng = random.Random(0)
    kept = []  # frames of the newest complete checkpoint after each kill

    # 1. Killed the moment a checkpoint write has begun (its temporaries exist).
    proc = _start(out)
    assert _wait(proc, lambda: bool(list_checkpoints(checkpoints)) and bool(_temporaries(checkpoints)))
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert _temporaries(checkpoints), "the kill should have come during the write"
    kept.append(_assert_complete(checkpoints))

    # 2.-3. Killed at random moments after resuming.
    for _ in range(2):
        proc = _start(out, "resume=true")
        before = kept[-1]
        # A random checkpoint well before the run's end, then a random moment of the batches
        # after it: counted in frames, so that a fast machine cannot finish the run first.
        target = before + 32 * rng.randint(1, 3)
        assert _wait(proc, lambda: list_checkpoints(checkpoints) and _frames_of_name(checkpoints) >= target,
                     poll=0.01)
        time.sleep(rng.uniform(0.0, 0.1))
        assert proc.poll() is None, "the run ended before it could be killed"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        kept.append(_assert_complete(checkpoints))
        assert kept[-1] >= kept[-2]

    # 4. Resumed to the end.
    proc = _start(out, "resume=true")
    assert proc.wait(timeout=600) == 0, (tmp_path / "run.log").read_text()[-3000:]
    final = load_checkpoint(list_checkpoints(checkpoints)[-1])
    assert final["counters"]["frames"] == TOTAL_FRAMES and final["counters"]["resumes"] == 3
    assert not _temporaries(checkpoints)
    log = (tmp_path / "run.log").read_text()
    for frames in kept:
        assert f"{frames} frames" in log and "resumed from" in log
    # Nothing logged before a kill was lost or doubled: every step appears once, up to the end.
    steps = [int(line.split(",")[0]) for line in
             (out / "logs" / "grate" / "scalars" / "train" / "buffer_size.csv").read_text().splitlines()]
    assert steps == sorted(set(steps)) and steps[-1] == TOTAL_FRAMES
    assert steps == list(range(32, TOTAL_FRAMES + 1, 32))


def _frames_of_name(checkpoints: Path) -> int:
    return int(list_checkpoints(checkpoints)[-1].stem.split("_")[1])


@pytest.mark.slow
def test_sigint_writes_a_final_checkpoint_and_exits_0(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "grate.cli.train", *ARGS, "total_frames=100000", f"out_dir={out}"],
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert _wait(proc, lambda: bool(list_checkpoints(out / "checkpoints")), poll=0.05)
    os.kill(proc.pid, signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr[-3000:]
    newest = list_checkpoints(out / "checkpoints")[-1]
    frames = load_checkpoint(newest)["counters"]["frames"]
    line = stdout.strip().splitlines()[-1]
    assert line == (f"grate-train: interrupted at {frames} frames; checkpoint {newest}; "
                    f"continue with resume=true out_dir={out}")
    assert (out / "policy.pt").is_file() and "Traceback" not in stderr
