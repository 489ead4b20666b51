"""Hydra composition of conf/train.yaml: every group option, the presets, and typo errors."""

import dataclasses

import pytest
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException

from grate.cli import train as app
from grate.cli.config import to_container
from grate.envs import ExplorationEnvConfig, ObservationLayout
from grate.modules import model_config
from grate.training import SACConfig, TrainConfig, train_config
from grate.training.config import changed_settings, config_to_container

GROUP_OPTIONS = {
    "env": ["default", "small"],
    "model": ["grate", "grate_cpu", "ariadne", "ariadne_cpu"],
    "algorithm": ["sac"],
    "collector": ["local", "single", "ray"],
    "replay_buffer": ["tensor", "memmap"],
    "logger": ["csv", "tensorboard"],
    "experiment": ["smoke", "cpu", "paper"],
}


def compose_train(overrides=()):
    with initialize_config_dir(str(app.CONF_DIR), version_base="1.3"):
        return to_container(compose("train", overrides=list(overrides)))


def test_every_group_option_is_listed():
    for group, options in GROUP_OPTIONS.items():
        on_disk = sorted(p.stem for p in (app.CONF_DIR / group).glob("*.yaml"))
        assert set(options) <= set(on_disk), group


@pytest.mark.parametrize("group, option", [(g, o) for g, opts in GROUP_OPTIONS.items() for o in opts])
def test_group_option_composes(group, option):
    cfg = compose_train([f"{group}={option}"])
    config = train_config(cfg)
    assert isinstance(config, TrainConfig)
    if group in ("collector", "replay_buffer", "logger"):
        assert getattr(config, group).name == option


def test_defaults_are_the_paper_settings():
    config = train_config(compose_train())
    algo = config.algorithm
    assert (algo.gamma, algo.num_qvalue_nets, algo.batch_size, algo.init_frames) == (1.0, 2, 128, 2000)
    assert (algo.updates_per_episode, algo.target_update_interval) == (8, 64)
    assert (algo.lr_actor, algo.lr_critic, algo.lr_alpha) == (5e-5, 5e-5, 1e-4)
    assert algo.target_entropy_weight == 0.05 and not algo.fixed_alpha
    assert config.replay_buffer.size == 10000
    assert config.env.sim.done_rule == "frontier" and config.eval.done_rule == "coverage"
    assert config.model.name == "grate"
    # The YAML mirrors the dataclass defaults.
    assert algo == SACConfig()


def test_presets():
    paper = train_config(compose_train(["experiment=paper"]))
    assert paper.collector.workers == 16 and paper.model.name == "grate" and paper.run_name == "paper"
    cpu = train_config(compose_train(["experiment=cpu"]))
    assert cpu.model.name == "grate_cpu" and cpu.collector.workers == 2 and cpu.algorithm.bc.enabled
    assert cpu.algorithm.batch_size < 128 and cpu.replay_buffer.size < 10000
    assert cpu.eval.every_frames <= 20000 and cpu.checkpoint.every_frames <= 20000
    smoke = train_config(compose_train(["experiment=smoke"]))
    assert smoke.total_frames <= 1000 and smoke.env.map_width == 320 and smoke.collector.workers == 0


def test_overrides_reach_the_dataclasses():
    cfg = compose_train(["experiment=smoke", "algorithm.bc.enabled=true", "+algorithm.bc.planner_options.decay=0.02",
                         "env.sim.graph.min_utility=4", "collector=ray", "collector.address=auto"])
    config = train_config(cfg)
    assert config.algorithm.bc.enabled and config.algorithm.bc.planner_options == {"decay": 0.02}
    assert config.env.sim.graph.min_utility == 4
    assert config.collector.backend == "ray" and config.collector.address == "auto"


@pytest.mark.parametrize(
    "override, key",
    [("algorithm.batch_sise=3", "algorithm.batch_sise"), ("algorithm.batch_size=abc", "algorithm.batch_size"),
     ("env.sim.done_rul=coverage", "env.sim.done_rul"), ("collector.workerz=2", "collector.workerz"),
     ("eval.every_frame=3", "eval.every_frame"), ("total_framez=1", "total_framez")],
)
def test_typos_fail_with_the_key(override, key):
    with pytest.raises(ConfigCompositionException, match=key.replace(".", r"\.")):
        compose_train([override])


@pytest.mark.parametrize(
    "override, key",
    [("collector.backend=rayy", "collector.backend"), ("replay_buffer.storage=disk", "replay_buffer.storage"),
     ("algorithm.warmup_policy=uniform", "algorithm.warmup_policy"), ("model.embed_dimm=8", "embed_dimm")],
)
def test_bad_values_fail_with_the_key(override, key):
    with pytest.raises((ValueError, ConfigCompositionException), match=key):
        train_config(compose_train([override]))


def test_changed_settings_name_what_differs_and_not_what_an_older_config_lacked():
    saved = config_to_container(train_config(total_frames=10))
    assert changed_settings(saved, train_config(total_frames=20, seed=4)) == ["total_frames", "seed"]
    older = config_to_container(train_config())
    del older["env"]["layout"]["context"], older["env"]["layout"]["frontier_scale"]
    assert changed_settings(older, train_config()) == []
    wider = train_config(env=ExplorationEnvConfig(layout=ObservationLayout(context=True)),
                         model=dataclasses.replace(model_config("grate"), node_dim=10))
    assert changed_settings(older, wider) == ["env.layout.context", "model.node_dim"]
