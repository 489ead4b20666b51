"""The apps on ROS map_server maps: ``map=`` / ``start=``, folders of YAML maps with a sidecar
of starts, the explored-fraction done rule, and ``summary.json`` in metres and seconds."""

from __future__ import annotations

import json

import imageio.v3 as iio
import numpy as np
import pytest
from hydra import compose, initialize_config_dir

from grate.cli import evaluate as app
from grate.maps import MapFormatError, generate_dungeon
from grate.sim import Exploration, SimConfig


def hall(tmp_path, name: str = "hall") -> tuple:
    """A 12 x 9 m map_server map at 0.05 m: a walled hall with a pillar, unknown outside."""
    img = np.full((200, 260), 205, dtype=np.uint8)
    img[10:190, 10:250] = 0
    img[14:186, 14:246] = 254
    img[80:120, 100:140] = 0
    iio.imwrite(tmp_path / f"{name}.pgm", img)
    (tmp_path / f"{name}.yaml").write_text(
        f"image: {name}.pgm\nmode: trinary\nresolution: 0.05\norigin: [-2.0, -1.0, 0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    return tmp_path / f"{name}.yaml", (0.0, 1.0)  # the start: 2 m from the west wall, 2 m from the south wall


def run(config: str, overrides, out_dir):
    with initialize_config_dir(str(app.CONF_DIR), version_base="1.3"):
        cfg = compose(config, overrides=list(overrides))
    return app.run(cfg, out_dir=out_dir)


def test_explore_a_map_server_map(tmp_path):
    path, (x, y) = hall(tmp_path)
    summary = run("explore", [f"map={path}", f"start=[{x},{y}]", "planner=nearest", "env.sim.done_rule=frontier"],
                  tmp_path / "out")
    saved = json.loads((tmp_path / "out" / "summary.json").read_text())
    for key in ("distance_m", "time_s", "explored_fraction", "steps", "completed"):
        assert key in saved
    assert saved["completed"] is True and saved["resolution_m_per_px"] == 0.1
    assert saved["distance_m"] == pytest.approx(0.1 * saved["distance_mean"])
    assert saved["episodes"][0]["start_m"] == pytest.approx([0.05, 1.05])
    assert saved["map"] == str(path) and saved["start"] == [x, y]
    assert summary["explored_fraction"] > 0.9
    assert len(list((tmp_path / "out" / "gifs").glob("*.gif"))) == 1


def test_a_folder_of_map_server_maps_with_a_sidecar(tmp_path):
    maps = tmp_path / "maps"
    maps.mkdir()
    hall(maps, "a")
    hall(maps, "b")
    side = tmp_path / "starts.yaml"
    side.write_text("a: [0.0, 1.0]\nb: [8.0, 6.0]\n")
    summary = run("evaluate", [f"maps.dir={maps}", f"maps.starts={side}", "planner=utility", "progress=false",
                               "env.sim.done_rule=explored", "env.sim.explored_threshold=0.9"],
                  tmp_path / "out")
    assert [e["map"] for e in summary["episodes"]] == ["a", "b"]
    assert summary["completed"] and all(e["explored_fraction"] >= 0.9 for e in summary["episodes"])


@pytest.mark.parametrize(
    "overrides, words",
    [
        (["start=[0.0,1.0]"], "needs map=PATH"),
        (["map=MAP"], "no start marker"),
        (["map=MAP", "start=[4.0,4.0]"], "in a wall"),
        (["map=MAP", "start=[-5.0,1.0]"], "outside the map"),
        (["map=MAP", "start=[1.0]"], r"\[x, y\]"),
        (["map=MAP", "start=[0.0,1.0]", "maps.dir=DIR"], "both choose"),
    ],
)
def test_input_errors_name_the_problem(tmp_path, overrides, words):
    path, _ = hall(tmp_path)
    overrides = [o.replace("MAP", str(path)).replace("DIR", str(tmp_path)) for o in overrides]
    with pytest.raises(MapFormatError, match=words):
        run("explore", overrides, tmp_path / "out")


def test_explored_fraction_done_rule():
    from grate import keys
    from grate.envs import ExplorationEnv
    from grate.maps import GeneratedMapSet
    from grate.planners import make_planner

    sim = SimConfig(done_rule="explored", explored_threshold=0.5)
    env = ExplorationEnv(map_set=GeneratedMapSet(seed=2, width=320, height=240, count=1), sim=sim)
    rollout = env.rollout(128, policy=make_planner("nearest"), break_when_any_done=True)
    explored = rollout["next", keys.EXPLORED].reshape(-1)
    assert rollout["next", keys.TERMINATED][-1].item()
    assert explored[-1] >= 0.5 and (explored[:-1] < 0.5).all()
    assert Exploration(generate_dungeon(2, 320, 240), SimConfig(done_rule="coverage")).config.explored_threshold == 0.95
    with pytest.raises(ValueError, match="explored_threshold"):
        SimConfig(done_rule="explored", explored_threshold=0.0)
