"""The top-level package: lazy public names, and layers that import only what they need."""

import importlib
import subprocess
import sys

import pytest

import grate

HEAVY = ("torch", "torchrl", "tensordict", "gymnasium", "hydra", "omegaconf", "torch_geometric")

# Each layer, and the third-party packages it must not load.
LAYERS = {
    "grate": HEAVY,
    "grate.keys": HEAVY,
    "grate.config": HEAVY,
    "grate.maps": HEAVY,
    "grate.sim": HEAVY,
    "grate.sim.graph": HEAVY,
    "grate.sim.kinematics": HEAVY,
    "grate.envs": ("hydra", "omegaconf", "torch_geometric"),
    "grate.modules": ("hydra", "omegaconf", "gymnasium"),
    "grate.planners": ("hydra", "omegaconf", "torch_geometric"),
    "grate.transforms": ("hydra", "omegaconf", "torch_geometric"),
    "grate.evaluation": ("hydra", "omegaconf", "torch_geometric"),
    "grate.training": ("hydra", "omegaconf"),
}


# The layers above the simulation import torch, which takes seconds in a fresh interpreter.
_SLOW = ("grate.envs", "grate.modules", "grate.planners", "grate.transforms", "grate.evaluation", "grate.training")


@pytest.mark.parametrize(
    "module", [pytest.param(m, marks=pytest.mark.slow) if m in _SLOW else m for m in sorted(LAYERS)]
)
def test_layer_imports_no_heavier_package(module):
    # A fresh interpreter: this one has imported everything already.
    code = (
        f"import sys, {module}\n"
        f"print(' '.join(m for m in {LAYERS[module]!r} if m in sys.modules))\n"
    )
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert loaded == [], f"importing {module} loads {loaded}"


def test_every_public_name_resolves():
    for name in grate.__all__:
        assert getattr(grate, name) is not None, name


def test_lazy_names_are_the_subpackages_objects():
    assert grate.make_planner is importlib.import_module("grate.planners").make_planner
    assert grate.Trainer is importlib.import_module("grate.training").Trainer
    assert grate.KalmanFusion is importlib.import_module("grate.transforms").KalmanFusion
    assert grate.keys is importlib.import_module("grate.keys")


def test_unknown_attribute_fails_clearly():
    with pytest.raises(AttributeError, match="not_a_name"):
        grate.not_a_name  # noqa: B018
