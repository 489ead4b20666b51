"""The top-level package: eager core names, lazy access to the heavier parts."""

import importlib

import pytest

import grate


def test_every_public_name_resolves():
    for name in grate.__all__:
        assert getattr(grate, name) is not None, name


def test_lazy_names_are_the_subpackages_objects():
    assert grate.make_planner is importlib.import_module("grate.planners").make_planner
    assert grate.Trainer is importlib.import_module("grate.training").Trainer
    assert grate.KalmanFusion is importlib.import_module("grate.transforms").KalmanFusion


def test_unknown_attribute_fails_clearly():
    with pytest.raises(AttributeError, match="not_a_name"):
        grate.not_a_name  # noqa: B018
