"""conf/model/*.yaml mirror the model presets and round-trip through the config classes."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from grate.modules import MODEL_PRESETS, model_config

CONF = Path(__file__).resolve().parents[2] / "conf" / "model"


@pytest.mark.parametrize("name", sorted(MODEL_PRESETS))
def test_yaml_mirrors_preset(name):
    raw = OmegaConf.to_container(OmegaConf.load(CONF / f"{name}.yaml"))
    cfg = model_config(raw)
    assert cfg == MODEL_PRESETS[name]
    assert set(raw) == {f.name for f in dataclasses.fields(cfg)}, "YAML and dataclass fields differ"


def test_hydra_compose_round_trip():
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(CONF), version_base=None):
        for name in MODEL_PRESETS:
            cfg = compose(config_name=name, overrides=["embed_dim=64"])
            assert model_config(cfg).embed_dim == 64
