"""Episode frames: layout, legend and overlay, incremental drawing, GIF and PNG files."""

import imageio.v3 as iio
import numpy as np
import pytest

from grate.envs import ExplorationEnv, ExplorationEnvConfig
from grate.envs.rendering import PALETTE, EpisodeRecorder, FrameCanvas, render_frame
from grate.evaluation import evaluate_planner, run_episode
from grate.maps import GeneratedMapSet
from grate.planners import make_planner
from grate.sim.exploration import Exploration, SimConfig

MAPS = GeneratedMapSet(seed=10, width=320, height=240, count=1)
COVERAGE = SimConfig(done_rule="coverage")


def palette_index(name_rgb):
    return int(np.flatnonzero((PALETTE == np.array(name_rgb)).all(axis=1))[0])


DONE = palette_index((30, 140, 60))
FAILED = palette_index((200, 30, 30))
FRONTIER = palette_index((220, 40, 40))
WAYPOINT = palette_index((0, 200, 255))


def play(steps, seed=0):
    """An episode on the small map driven by random valid actions: yields the episode at
    each state (the same object, stepped after each yield) with the next waypoint (None at
    the last state)."""
    episode = Exploration(MAPS.get(0), COVERAGE)
    rng = np.random.default_rng(seed)
    for t in range(steps + 1):
        if t == steps or episode.complete:
            yield episode, None
            return
        slot = int(rng.choice(np.flatnonzero(episode.valid_slots())))
        target = episode.graph.neighbours[episode.current_node, slot]
        yield episode, tuple(int(v) for v in episode.graph.positions[target])
        episode.step(slot)


def test_frame_shape_dtype_and_scale():
    episode = Exploration(MAPS.get(0), COVERAGE)
    frame = render_frame(episode)
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.shape[0] >= 240 and frame.shape[1] > 320  # the map drawing and the panel beside it
    canvas = FrameCanvas((240, 320), max_side=200)
    assert canvas.map_shape == (150, 200)
    small = canvas.frame(episode)
    assert small.dtype == np.uint8 and small.ndim == 2 and small.max() < len(PALETTE)
    assert small.shape[1] == 200 + frame.shape[1] - 320  # the same panel
    with pytest.raises(ValueError, match="shape"):
        canvas.frame(Exploration(GeneratedMapSet(width=200, height=160).get(0)))


def test_panel_holds_legend_and_overlay():
    states = play(12)
    episode, waypoint = next(states)
    panel = FrameCanvas((240, 320)).frame(episode, next_waypoint=waypoint, step_limit=12)[:, 322:]
    # The panel shows every legend colour: belief codes, markers and the utility gradient.
    assert len(np.unique(panel)) >= 12 and WAYPOINT in panel
    for episode, _ in states:
        pass
    assert episode.steps == 12
    last = FrameCanvas((240, 320)).frame(episode, step_limit=12)
    assert not np.array_equal(last[:, 322:], panel)  # step, distance, explored changed
    assert FAILED in last[:, 322:] and FAILED not in panel  # stopped by the step limit
    with_metres = FrameCanvas((240, 320)).frame(episode, step_limit=12, resolution=0.1)
    assert not np.array_equal(with_metres, last)


def test_completed_episode_says_so_and_hides_leftover_frontiers():
    env = ExplorationEnv(config=ExplorationEnvConfig(sim=COVERAGE, max_steps=60), map_set=MAPS)
    recorder = EpisodeRecorder(None, step_limit=60)
    result = run_episode(env, make_planner("nearest"), 0, recorder=recorder)
    assert result.success and env.episode.frontier_mask.any()  # the coverage rule leaves a few
    last, before = recorder.frames[-1], recorder.frames[-2]
    assert DONE in last[:, 322:] and FAILED not in last
    assert FRONTIER not in last[:240, :320] and FRONTIER in before[:240, :320]
    assert DONE not in before


def test_incremental_drawing_matches_full_redraws():
    # 320 x 240 drawn at 200 x 150: blocks of one and two map pixels, so a box that misses
    # part of a block shows.
    every_step, every_third = EpisodeRecorder(200, step_limit=25), EpisodeRecorder(200, every=3, step_limit=25)
    full = []
    for episode, waypoint in play(25):
        for recorder in (every_step, every_third):
            recorder.capture(episode)
        canvas = FrameCanvas(episode.belief.shape, 200, incremental=False)
        full.append(canvas.frame(episode, next_waypoint=waypoint, step_limit=25))
    for recorder in (every_step, every_third):
        recorder.finish(episode)
    steps = episode.steps
    assert len(every_step.frames) == steps + 1
    for t, (incremental, redrawn) in enumerate(zip(every_step.frames, full)):
        assert np.array_equal(incremental, redrawn), f"state {t}"
    recorded = sorted({*range(0, steps + 1, 3), steps})
    assert len(every_third.frames) == len(recorded)
    for t, frame in zip(recorded, every_third.frames):
        assert np.array_equal(frame, full[t]), f"state {t}"
    # At full resolution too, and the PNG frame is the last state's full redraw.
    canvas = FrameCanvas(episode.belief.shape)
    assert np.array_equal(PALETTE[canvas.frame(episode, step_limit=25)], every_step.final)


def test_evaluation_writes_gif_and_final_png(tmp_path):
    config = ExplorationEnvConfig(sim=COVERAGE, max_steps=40)
    (result,) = evaluate_planner(make_planner("nearest"), MAPS, config, gif_dir=tmp_path, gif_count=1, gif_max_side=200)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["000_dungeon_10.gif", "000_dungeon_10.png"]
    gif = iio.imread(tmp_path / "000_dungeon_10.gif", index=None)
    assert gif.shape[0] == result.steps + 1 and gif.shape[2] > 200
    png = iio.imread(tmp_path / "000_dungeon_10.png")
    assert png.shape[0] >= 240 and png.shape[1] > 320  # full resolution, unlike the GIF
    # Exact palette colours throughout: nothing was quantised.
    assert np.isin(gif[..., :3].reshape(-1, 3) @ [65536, 256, 1], PALETTE.astype(np.int64) @ [65536, 256, 1]).all()
    outcome = PALETTE[DONE if result.success else FAILED]
    assert (png[:, 322:] == outcome).all(axis=2).any()
    assert (gif[-1][:, 202:, :3] == outcome).all(axis=2).any()


def test_recorder_rejects_bad_settings():
    with pytest.raises(ValueError, match="every"):
        EpisodeRecorder(every=0)
    with pytest.raises(ValueError, match="max_side"):
        EpisodeRecorder(max_side=0)
    with pytest.raises(RuntimeError, match="finish"):
        EpisodeRecorder().write("unused.gif")
