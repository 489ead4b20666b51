"""Speed of recording an evaluation episode as a GIF: full redraws against EpisodeRecorder.

One episode of the nearest-frontier planner on a generated map (1200 x 900 by default), run
three times through the evaluation runner: without frames; the old way, every state drawn
from scratch at full resolution in RGB (``render_frame``) and written by imageio, which
quantises the colours; and with :class:`~grate.envs.rendering.EpisodeRecorder` (palette
frames drawn incrementally, scaled down to ``--max-side``, plus the full-resolution PNG).
Prints one JSON line: wall times in seconds and ``speedup``, the old way's end-to-end time
over the recorder's (both measured in this run: on a loaded machine the ratio is the figure
to compare, not the times)::

    python benchmarks/render_speed.py [--steps 150] [--width 1200] [--height 900] [--max-side 800]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import torch

from grate.envs import ExplorationEnv, ExplorationEnvConfig, ObservationLayout
from grate.envs.rendering import EpisodeRecorder, render_frame, write_gif
from grate.evaluation import run_episode
from grate.maps import GeneratedMapSet
from grate.planners import make_planner
from grate.sim import SimConfig


class FullRedraw:
    """The old recording, with :class:`EpisodeRecorder`'s interface: every state drawn from
    scratch at full resolution, ``(H', W', 3)`` uint8 RGB frames, written by imageio."""

    def __init__(self, step_limit: int):
        self.step_limit = step_limit
        self.frames = []

    def capture(self, episode) -> None:
        self.frames.append(render_frame(episode, step_limit=self.step_limit))

    def finish(self, episode) -> None:
        if len(self.frames) < episode.steps + 1:
            self.capture(episode)

    def write(self, gif_path: Path, fps: float = 5.0) -> None:
        write_gif(self.frames, gif_path, fps)


def _timed(env, planner, recorder=None, gif_path: Path | None = None) -> tuple[float, int]:
    start = time.perf_counter()
    result = run_episode(env, planner, 0, recorder=recorder)
    if recorder is not None:
        recorder.write(gif_path)
    return time.perf_counter() - start, result.steps


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=150, help="episode step cap")
    parser.add_argument("--width", type=int, default=1200)
    parser.add_argument("--height", type=int, default=900)
    parser.add_argument("--max-side", type=int, default=800, help="the recorder's GIF map size")
    parser.add_argument("--seed", type=int, default=0, help="seed of the generated map")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)

    maps = GeneratedMapSet(seed=args.seed, width=args.width, height=args.height, count=1)
    spacing = SimConfig().graph.node_spacing
    lattice = len(range(spacing // 2, args.width, spacing)) * len(range(spacing // 2, args.height, spacing)) + 1
    config = ExplorationEnvConfig(
        max_steps=args.steps,
        sim=SimConfig(done_rule="coverage"),
        layout=replace(ObservationLayout(), max_nodes=lattice),
    )
    env = ExplorationEnv(config=config, map_set=maps)
    planner = make_planner("nearest")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        # Warm-up: numba kernels load from their cache (or compile) on first use.
        run_episode(env, planner, 0, max_steps=2, recorder=EpisodeRecorder(step_limit=2))
        plain, steps = _timed(env, planner)
        full, _ = _timed(env, planner, FullRedraw(args.steps), tmp / "full.gif")
        recorder = EpisodeRecorder(args.max_side, resolution=0.1, step_limit=args.steps)
        new, _ = _timed(env, planner, recorder, tmp / "new.gif")
        result = {
            "map": f"{args.width}x{args.height}",
            "steps": steps,
            "frames": len(recorder.frames),
            "gif_max_side": args.max_side,
            "episode_s": round(plain, 3),
            "full_redraw_imageio_s": round(full, 3),
            "recorder_s": round(new, 3),
            "speedup": round(full / new, 2),
            "gif_kib_full_redraw": (tmp / "full.gif").stat().st_size // 1024,
            "gif_kib_recorder": (tmp / "new.gif").stat().st_size // 1024,
        }
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
