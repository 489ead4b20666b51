import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from grate.envs import ExplorationEnv, ExplorationEnvConfig
from grate.envs.rendering import EpisodeRecorder
from grate.evaluation import (
    EPISODE_COLUMNS,
    EXPLORED_MILESTONES,
    SUMMARY_KEYS,
    EpisodeResult,
    evaluate_planner,
    milestone_distances,
    read_episodes_csv,
    read_summary,
    run_episode,
    summarise,
    write_episodes_csv,
    write_summary,
)
from grate.maps import FolderMapSet, GeneratedMapSet
from grate.planners import make_planner
from grate.sim.exploration import SimConfig

BENCHMARK_MAPS = Path(__file__).resolve().parents[2].parent / "shared" / "maps" / "dungeon" / "test"
COVERAGE = ExplorationEnvConfig(sim=SimConfig(done_rule="coverage"), max_steps=60)


def small_maps(count=3):
    return GeneratedMapSet(seed=10, width=320, height=240, count=count)


def test_run_episode_records_metrics():
    env = ExplorationEnv(config=COVERAGE, map_set=small_maps())
    recorder = EpisodeRecorder(step_limit=60)
    result = run_episode(env, make_planner("nearest"), 1, recorder=recorder)
    assert result.map == "dungeon_11" and result.map_index == 1
    assert result.success and 0 < result.steps <= 60
    assert len(recorder.frames) == result.steps + 1 and recorder.final is not None
    # The kinematic model measures the same path as the env.
    path = np.asarray(env.episode.path, dtype=np.float64)
    assert result.distance_px == pytest.approx(np.hypot(*np.diff(path, axis=0).T).sum(), rel=1e-4)
    assert result.time_s > 0 and 0 < result.velocity_mps <= 2.0 and 0 <= result.heading_change_deg <= 180
    assert result.explored > 0.9
    assert list(result.row()) == list(EPISODE_COLUMNS)
    # The milestones are distances the robot had travelled on its way, in order.
    reached = [d for q, d in zip(EXPLORED_MILESTONES, result.milestones) if q <= result.explored]
    assert reached and all(math.isfinite(d) for d in reached)
    assert reached == sorted(reached) and reached[-1] <= result.distance_px + 1e-3
    assert all(math.isnan(d) for q, d in zip(EXPLORED_MILESTONES, result.milestones) if q > result.explored)


def test_milestone_distances_take_the_first_state_at_or_past_each_fraction():
    explored = np.array([0.3, 0.5, 0.79, 0.85, 0.86, 0.93])
    distance = np.array([0.0, 40.0, 90.0, 120.0, 150.0, 170.0])
    assert milestone_distances(explored, distance)[:3] == (40.0, 120.0, 170.0)
    assert math.isnan(milestone_distances(explored, distance)[3])  # 95 % never reached
    # A first scan that already shows more than a milestone reaches it at 0 px.
    assert milestone_distances(np.array([0.6, 0.99]), np.array([0.0, 30.0])) == (0.0, 30.0, 30.0, 30.0)
    with pytest.raises(ValueError, match="one per explored fraction"):
        EpisodeResult("a", 0, True, 1, 1.0, 1.0, 1.0, 1.0, 1.0, milestones=(1.0,))


def test_results_that_never_reached_a_milestone_still_compare_equal():
    import pickle

    result = EpisodeResult("a", 0, False, 128, 300.0, 0.8, 60.0, 0.5, 50.0, milestones=(1.0, 2.0, math.nan, math.nan))
    copy = pickle.loads(pickle.dumps(result))  # as from a worker process: other NaN objects
    assert copy == result and hash(copy) == hash(result) and len({copy, result}) == 1
    assert copy != EpisodeResult("a", 0, False, 128, 300.0, 0.8, 60.0, 0.5, 50.0, milestones=(1.0, 2.0, 3.0, math.nan))


@pytest.mark.slow
def test_serial_and_parallel_agree_and_keep_map_order(tmp_path):
    planner = make_planner("utility")
    serial = evaluate_planner(planner, small_maps(), COVERAGE, workers=1)
    seen = []
    parallel = evaluate_planner(
        planner, small_maps(), COVERAGE, workers=2, gif_dir=tmp_path / "gifs", gif_count=1, progress=seen.append
    )
    assert [r.map for r in parallel] == ["dungeon_10", "dungeon_11", "dungeon_12"]
    assert parallel == serial
    assert sorted(r.map for r in seen) == sorted(r.map for r in serial)
    assert sorted(p.name for p in (tmp_path / "gifs").iterdir()) == ["000_dungeon_10.gif", "000_dungeon_10.png"]


def test_indices_select_maps():
    results = evaluate_planner(make_planner("nearest"), small_maps(), COVERAGE, indices=[2, 0])
    assert [r.map for r in results] == ["dungeon_12", "dungeon_10"]


@pytest.mark.parametrize("workers", [1, 2])
def test_kalman_fusion_plays_the_maps_asked_for(workers):
    # The Kalman transform wraps the env in a TransformedEnv, which must still hand the map
    # index of each reset to the base env: every map once, in any worker, in order.
    from grate.transforms.kalman import KalmanConfig

    planner = make_planner("nearest", temperature=0.05)
    results = evaluate_planner(planner, small_maps(4), COVERAGE, indices=[3, 1, 2], workers=workers,
                               kalman=KalmanConfig())
    assert [(r.map, r.map_index) for r in results] == [("dungeon_13", 3), ("dungeon_11", 1), ("dungeon_12", 2)]


def test_endless_map_set_is_rejected():
    with pytest.raises(ValueError, match="finite"):
        evaluate_planner(make_planner("nearest"), GeneratedMapSet(), COVERAGE)


def fake_results():
    return [
        EpisodeResult("a", 0, True, 10, 100.0, 0.99, 20.0, 0.5, 30.0, milestones=(20.0, 50.0, 70.0, 90.0)),
        EpisodeResult("b", 1, False, 128, 300.0, 0.80, 60.0, 0.5, 50.0,
                      milestones=(100.0, 200.0, math.nan, math.nan)),
    ]


def test_csv_and_json_schema(tmp_path):
    results = fake_results()
    path = write_episodes_csv(results, tmp_path / "episodes.csv")
    with path.open() as f:
        header = next(csv.reader(f))
    assert header == list(EPISODE_COLUMNS) == [
        "map", "success", "steps", "distance_px", "explored", "time_s", "velocity_mps", "heading_change_deg",
        "fallback_steps", "distance_to_50pct_px", "distance_to_80pct_px", "distance_to_90pct_px", "distance_to_95pct_px",
    ]
    rows = read_episodes_csv(path)
    assert math.isnan(rows[1].pop("distance_to_90pct_px")) and math.isnan(rows[1].pop("distance_to_95pct_px"))
    assert rows[1] == {"map": "b", "success": False, "steps": 128, "distance_px": 300.0, "explored": 0.8,
                       "time_s": 60.0, "velocity_mps": 0.5, "heading_change_deg": 50.0, "fallback_steps": 0,
                       "distance_to_50pct_px": 100.0, "distance_to_80pct_px": 200.0}
    summary = summarise(results, planner="nearest", planner_options={"temperature": 0.0}, wall_time_s=1.5)
    assert set(SUMMARY_KEYS) <= set(summary)
    assert summary["success_rate"] == 0.5 and summary["n_maps"] == 2
    assert summary["distance_mean"] == 200.0 and summary["distance_std"] == 100.0
    assert summary["time_mean_s"] == 40.0 and summary["time_std_s"] == 20.0
    assert summary["distance_success_mean"] == 100.0 and summary["steps_mean"] == 69.0
    assert summary["fallback_share"] == 0.0
    # Milestone means are over the episodes that reached them.
    assert summary["distance_to_50pct_mean"] == 60.0 and summary["distance_to_50pct_reached"] == 2
    assert summary["distance_to_95pct_mean"] == 90.0 and summary["distance_to_95pct_reached"] == 1
    write_summary(summary, tmp_path / "summary.json")
    loaded = read_summary(tmp_path)
    assert loaded == json.loads(json.dumps(summary))
    assert loaded["planner_options"] == {"temperature": 0.0} and loaded["wall_time_s"] == 1.5


@pytest.mark.skipif(not BENCHMARK_MAPS.is_dir(), reason="benchmark maps not available")
def test_one_benchmark_map():
    results = evaluate_planner(make_planner("nearest"), FolderMapSet(BENCHMARK_MAPS, count=1))
    assert results[0].map == "img_9800" and results[0].success


@pytest.mark.parametrize("kalman", [False, True], ids=["plain", "kalman"])
def test_episodes_count_the_decisions_the_loop_guard_hands_over(kalman):
    # A fallback that counts its own decisions (one a call: batch size 1); it drives wherever
    # no frontier is within 15 px, some decisions but not all. Kalman fusion wraps the guard
    # in a sequence.
    from grate.planners.classical import UtilityPlanner
    from grate.planners.guard import LoopGuard, LoopGuardConfig
    from grate.transforms.kalman import KalmanConfig

    class CountingUtility(UtilityPlanner):
        calls = 0

        def forward(self, tensordict):
            self.calls += 1
            return super().forward(tensordict)

    fallback = CountingUtility()
    config = LoopGuardConfig(enabled=True, far_frontier_px=15.0, fallback="utility")
    guarded = LoopGuard(make_planner("nearest", temperature=0.05), config, fallback=fallback)
    options = {"kalman": KalmanConfig()} if kalman else {}
    results = evaluate_planner(guarded, small_maps(2), COVERAGE, **options)
    handed_over = sum(r.fallback_steps for r in results)
    assert handed_over == fallback.calls > 0 and all(r.fallback_steps <= r.steps for r in results)
    assert handed_over < sum(r.steps for r in results)
    summary = summarise(results, planner="guarded nearest")
    assert summary["fallback_share"] == handed_over / sum(r.steps for r in results)
    plain = evaluate_planner(make_planner("nearest", temperature=0.05), small_maps(2), COVERAGE, **options)
    assert [r.fallback_steps for r in plain] == [0, 0]


def test_a_fallback_that_decides_on_the_episode_is_attached_to_it():
    # The rollout planner reads the env's episode, not the observation: as a guard's fallback
    # it must be attached too, or its first decision fails.
    from grate.planners.guard import LoopGuard, LoopGuardConfig

    guarded = LoopGuard(make_planner("nearest"), LoopGuardConfig(enabled=True, far_frontier_px=1.0, fallback="rollout"))
    config = ExplorationEnvConfig(sim=SimConfig(done_rule="coverage"), max_steps=6)
    result = evaluate_planner(guarded, small_maps(1), config)[0]
    assert result.fallback_steps > 0
