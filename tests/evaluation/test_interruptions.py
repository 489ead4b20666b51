"""Interrupted evaluations keep their episodes and resume; worker processes; bad ``workers``."""

import math
import os
import signal
import subprocess
import sys
import time

import pytest

from grate.cli import evaluate as app
from grate.envs import ExplorationEnvConfig
from grate.evaluation import evaluate_planner, read_episodes_csv
from grate.maps import GeneratedMapSet
from grate.planners import make_planner
from grate.sim import SimConfig

from .test_app import compose_eval

FOUR_MAPS = ["maps.count=4", "maps.width=320", "maps.height=240", "maps.seed=5", "env.max_steps=12", "progress=false",
             "planner=nearest"]


def test_interrupted_evaluation_keeps_its_episodes_and_resume_runs_only_the_rest(tmp_path, monkeypatch):
    real = app.evaluate_planner

    def interrupted_after_two(*args, on_result, **kwargs):
        def record(result):
            on_result(result)
            if result.map_index == 1:
                raise KeyboardInterrupt

        return real(*args, on_result=record, **kwargs)

    monkeypatch.setattr(app, "evaluate_planner", interrupted_after_two)
    with pytest.raises(app.EvaluationInterrupted, match=r"2 of 4 episodes kept in .*episodes\.csv.*resume=true"):
        app.run(compose_eval(FOUR_MAPS), out_dir=tmp_path)
    kept = read_episodes_csv(tmp_path / "episodes.csv")
    assert [row["map"] for row in kept] == ["dungeon_5", "dungeon_6"]

    ran = []

    def spy(*args, indices, **kwargs):
        ran.extend(indices)
        return real(*args, indices=indices, **kwargs)

    monkeypatch.setattr(app, "evaluate_planner", spy)
    summary = app.run(compose_eval(FOUR_MAPS + ["resume=true"]), out_dir=tmp_path)
    assert ran == [2, 3] and summary["n_maps"] == 4
    rows = read_episodes_csv(tmp_path / "episodes.csv")
    assert [row["map"] for row in rows] == ["dungeon_5", "dungeon_6", "dungeon_7", "dungeon_8"]
    assert rows[:2] == kept

    # Nothing left to run: the summary is rebuilt from the file.
    ran.clear()
    again = app.run(compose_eval(FOUR_MAPS + ["resume=true"]), out_dir=tmp_path)
    assert ran == [] and again["distance_mean"] == pytest.approx(summary["distance_mean"], abs=1e-3)
    with pytest.raises(ValueError, match=r"other settings: env\.max_steps \(12 -> 13\)"):
        app.run(compose_eval(FOUR_MAPS + ["resume=true", "env.max_steps=13"]), out_dir=tmp_path)


@pytest.mark.parametrize("dropped", [("fallback_steps",), ("fallback_steps", "distance_to_")], ids=["guard", "milestones"])
def test_an_evaluation_from_before_the_milestones_or_the_guard_s_count_resumes(tmp_path, dropped):
    # Files of both older formats: without fallback_steps, and without the milestones too.
    app.run(compose_eval(FOUR_MAPS), out_dir=tmp_path)
    path = tmp_path / "episodes.csv"
    lines = [line.split(",") for line in path.read_text().splitlines()]
    kept = [i for i, cell in enumerate(lines[0]) if not cell.startswith(dropped)]
    path.write_text("\n".join(",".join(row[i] for i in kept) for row in lines[:2]) + "\n")  # one old-format row
    summary = app.run(compose_eval(FOUR_MAPS + ["resume=true"]), out_dir=tmp_path)
    rows = read_episodes_csv(path)
    assert summary["n_maps"] == 4
    assert [row["map"] for row in rows] == ["dungeon_5", "dungeon_6", "dungeon_7", "dungeon_8"]
    assert rows[0]["fallback_steps"] == 0 and rows[0]["distance_px"] == float(lines[1][lines[0].index("distance_px")])
    milestones_lost = "distance_to_" in dropped
    assert math.isnan(rows[0]["distance_to_50pct_px"]) == milestones_lost and not math.isnan(rows[1]["distance_to_50pct_px"])
    assert summary["distance_to_50pct_reached"] == (3 if milestones_lost else 4)


def test_a_row_cut_short_by_a_kill_is_left_out(tmp_path):
    app.run(compose_eval(FOUR_MAPS[:1] + ["maps.count=2"] + FOUR_MAPS[1:]), out_dir=tmp_path)
    path = tmp_path / "episodes.csv"
    path.write_text(path.read_text() + "dungeon_9,1,3")
    assert [row["map"] for row in read_episodes_csv(path)] == ["dungeon_5", "dungeon_6"]


@pytest.mark.parametrize("workers", [0, -1, 1.5, True])
def test_invalid_workers_are_refused(workers):
    with pytest.raises(ValueError, match="workers="):
        evaluate_planner(make_planner("nearest"), GeneratedMapSet(count=1, width=320, height=240), workers=workers)


@pytest.mark.slow
def test_random_planner_in_two_worker_processes():
    """It used to fail every time: the planner's generator went to the workers through torch's
    shared-memory pickler ("unable to resize file")."""
    maps = GeneratedMapSet(seed=3, count=3, width=320, height=240)
    config = ExplorationEnvConfig(max_steps=6, sim=SimConfig(done_rule="coverage"))
    parallel = evaluate_planner(make_planner("random", seed=1), maps, config, workers=2)
    assert [r.map for r in parallel] == ["dungeon_3", "dungeon_4", "dungeon_5"]
    assert all(r.steps <= 6 for r in parallel)


@pytest.mark.slow
def test_sigint_keeps_the_finished_episodes(tmp_path):
    out = tmp_path / "out"
    args = ["maps.count=40", "maps.width=320", "maps.height=240", "progress=false", "planner=nearest", f"out_dir={out}"]
    # A test run started in the background of a non-interactive shell inherits SIGINT ignored,
    # and a Python started with SIGINT ignored installs no KeyboardInterrupt handler: give the
    # app the default disposition a terminal would.
    proc = subprocess.Popen([sys.executable, "-m", "grate.cli.evaluate", *args], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    csv = out / "episodes.csv"
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None:
        if csv.is_file() and len(csv.read_text().splitlines()) >= 3:  # header + 2 episodes
            break
        time.sleep(0.2)
    assert proc.poll() is None, proc.communicate()
    os.kill(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    kept = read_episodes_csv(csv)
    assert proc.returncode == 130 and "Traceback" not in err, err
    assert f"{len(kept)} of 40 episodes kept in" in err.strip().splitlines()[-1]
    assert 2 <= len(kept) < 40
