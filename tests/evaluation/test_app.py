import dataclasses
import json
import subprocess
import sys

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException, MissingConfigException

from grate.cli.config import to_container
from grate.config import to_dataclass
from grate.envs import ExplorationEnvConfig
from grate.cli import evaluate as app
from grate.evaluation import read_episodes_csv
from grate.sim.kinematics import KinematicsConfig
from grate.evaluation.metrics import SUMMARY_KEYS
from grate.evaluation.runner import EPISODE_COLUMNS
from grate.modules import make_actor, model_config
from grate.modules.policy_io import export_policy
from grate.planners import UnknownPlannerError

SMALL = ["maps.count=3", "maps.width=320", "maps.height=240", "maps.seed=5", "env.max_steps=40", "progress=false"]


def compose_eval(overrides=()):
    with initialize_config_dir(str(app.CONF_DIR), version_base="1.3"):
        return compose("evaluate", overrides=list(overrides))


def test_three_map_run_through_compose(tmp_path):
    cfg = compose_eval(SMALL + ["planner=utility", "planner.decay=0.02", "gif=true", "gif_count=1"])
    assert cfg.env.sim.done_rule == "coverage" and cfg.env.max_steps == 40
    summary = app.run(cfg, out_dir=tmp_path)
    rows = read_episodes_csv(tmp_path / "episodes.csv")
    assert [r["map"] for r in rows] == ["dungeon_5", "dungeon_6", "dungeon_7"]
    assert list(rows[0]) == list(EPISODE_COLUMNS)
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert set(SUMMARY_KEYS) <= set(saved) and saved == json.loads(json.dumps(summary))
    assert saved["planner"] == "utility" and saved["n_maps"] == 3
    assert saved["planner_options"] == {"temperature": 0.0, "first_hop": "path", "decay": 0.02}
    assert saved["wall_time_s"] > 0 and saved["env"]["sim"]["done_rule"] == "coverage"
    assert (tmp_path / "table.md").read_text().startswith("| Planner |")
    assert len(list((tmp_path / "gifs").glob("*.gif"))) == 1


@pytest.mark.parametrize("name", ["nearest", "utility"])
def test_planner_group_round_trip(name):
    cfg = compose_eval([f"planner={name}", "planner.temperature=0.5"])
    planner_name, planner = app.build_planner(cfg.planner)
    assert planner_name == name and planner.options()["temperature"] == 0.5


def test_env_section_reaches_the_env_config():
    cfg = compose_eval(["env.sim.graph.min_utility=4", "env.layout.max_nodes=400", "kinematics.max_speed_mps=1.5"])
    env_config = to_dataclass(ExplorationEnvConfig, to_container(cfg.env))
    assert env_config.sim.graph.min_utility == 4 and env_config.layout.max_nodes == 400
    assert env_config.sim.done_rule == "coverage" and env_config.map_dir is None
    assert to_dataclass(KinematicsConfig, to_container(cfg.kinematics)).max_speed_mps == 1.5


@pytest.mark.parametrize(
    "override, key",
    [("planner.temprature=1", "planner.temprature"), ("planner.decay=abc", "planner.decay"),
     ("env.sim.graph.min_utilty=3", "env.sim.graph.min_utilty"), ("workerz=2", "workerz")],
)
def test_typos_fail_loudly(override, key):
    with pytest.raises(ConfigCompositionException, match=key.replace(".", r"\.")):
        compose_eval([override])


def test_unknown_planner_name():
    with pytest.raises(MissingConfigException, match="planner/nearset"):
        compose_eval(["planner=nearset"])
    cfg = compose_eval(SMALL)
    cfg.planner.name = "nearset"
    with pytest.raises(UnknownPlannerError, match="known planners: .*nearest"):
        app.run(cfg, out_dir="unused")


def test_missing_map_folder(tmp_path):
    missing = tmp_path / "no_such_maps"
    cfg = compose_eval([f"maps.dir={missing}"])
    with pytest.raises(FileNotFoundError, match="no_such_maps"):
        app.run(cfg, out_dir=tmp_path / "out")


def test_kalman_needs_a_distribution(tmp_path):
    with pytest.raises(ValueError, match="temperature"):
        app.run(compose_eval(["kalman=true"]), out_dir=tmp_path)


def test_kalman_evaluation_runs_and_is_recorded(tmp_path):
    summary = app.run(compose_eval(SMALL + ["kalman=true", "planner=utility", "planner.temperature=0.5"]), out_dir=tmp_path)
    assert summary["kalman"] is not None and summary["n_maps"] == 3
    assert "Kalman" in summary["label"]


@pytest.mark.slow
def test_cli_from_another_directory(tmp_path):
    out = tmp_path / "cli"
    cmd = [sys.executable, "-m", "grate.cli.evaluate", *SMALL, "maps.count=1", f"out_dir={out}", "planner=nearest"]
    done = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "| nearest | 1 |" in done.stdout
    assert (out / "summary.json").is_file() and (out / ".hydra" / "config.yaml").is_file()


def test_the_app_feeds_a_belief_context_policy_the_layout_it_was_trained_on(tmp_path):
    model = dataclasses.replace(model_config("grate_cpu"), node_dim=10)
    torch.manual_seed(0)
    path = export_policy(tmp_path / "context.pt", make_actor(model), model)
    run = ["maps.count=1", "maps.width=320", "maps.height=240", "env.max_steps=12", "progress=false", "planner=grate",
           f"planner.checkpoint={path}"]
    summary = app.run(compose_eval(run), out_dir=tmp_path / "context")
    assert summary["env"]["layout"]["context"] is True and summary["n_maps"] == 1
    assert app.run(compose_eval(run[:-1]), out_dir=tmp_path / "plain")["env"]["layout"]["context"] is False
    with pytest.raises(ValueError, match=r"env.layout.context=false gives observation layout 2, but planner=grate "
                                         r"reads layout 3"):
        app.run(compose_eval(run + ["env.layout.context=false"]), out_dir=tmp_path / "refused")
