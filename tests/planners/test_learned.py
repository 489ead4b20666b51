"""The learned planners as registered planners."""

from __future__ import annotations

import torch

from grate import keys
from grate.envs import ExplorationEnv
from grate.modules import make_actor, model_config
from grate.planners import make_planner
from grate.modules.policy_io import export_policy


def test_untrained_and_exported_grate_planner_act_validly(tmp_path):
    env = ExplorationEnv(map_width=320, map_height=240, max_nodes=160, seed=0)
    cfg = model_config("grate_cpu")
    torch.manual_seed(0)
    path = export_policy(tmp_path / "policy.pt", make_actor(cfg), cfg)
    for planner in (make_planner("grate", model="grate_cpu"), make_planner("grate", checkpoint=str(path))):
        td = env.rollout(5, planner)
        assert td[keys.ACTION_MASK].gather(-1, td[keys.ACTION][..., None]).all()
        probs = td[keys.PROBS]
        assert (probs[~td[keys.ACTION_MASK]] == 0).all()
        assert torch.allclose(probs.sum(-1), torch.ones(len(td)))
