import pytest
import torch
from tensordict import TensorDict

from grate import keys
from grate.planners import (
    NearestFrontierPlanner,
    Planner,
    UnknownPlannerError,
    UtilityPlanner,
    available_planners,
    get_planner_entry,
    make_planner,
    register_planner,
)
from grate.planners import base


def test_builtin_planners_registered():
    assert {"nearest", "random", "utility"} <= set(available_planners())
    assert isinstance(make_planner("nearest"), NearestFrontierPlanner)
    planner = make_planner("utility", decay=0.02, temperature=0.5)
    assert isinstance(planner, UtilityPlanner)
    assert planner.options() == {"temperature": 0.5, "first_hop": "path", "decay": 0.02}
    assert planner.out_keys == [keys.ACTION, keys.PROBS, keys.LOGITS]
    assert get_planner_entry("utility").config.__name__ == "UtilityPlannerConfig"


def test_unknown_name_lists_known_planners():
    with pytest.raises(UnknownPlannerError) as info:
        make_planner("nearset")
    message = str(info.value)
    assert "'nearset'" in message and "nearest" in message and "utility" in message


def test_unknown_option_is_named():
    with pytest.raises(TypeError, match="temprature"):
        make_planner("nearest", temprature=1.0)


def test_other_modules_can_register(monkeypatch):
    monkeypatch.setattr(base, "_REGISTRY", dict(base._REGISTRY))

    @register_planner("first_slot")
    class FirstSlot(Planner):
        in_keys = [keys.ACTION_MASK]
        out_keys = [keys.ACTION]

        def forward(self, td):
            return td.set(keys.ACTION, td[keys.ACTION_MASK].long().argmax(-1))

    assert "first_slot" in available_planners()
    td = TensorDict({keys.ACTION_MASK: torch.tensor([[False, True], [True, True]])}, batch_size=(2,))
    assert make_planner("first_slot")(td)[keys.ACTION].tolist() == [1, 0]
    with pytest.raises(ValueError, match="already registered"):
        register_planner("first_slot")(lambda: None)
    register_planner("first_slot", override=True)(lambda: FirstSlot())
    with pytest.raises(TypeError, match="dataclass"):
        register_planner("bad", config=dict)
