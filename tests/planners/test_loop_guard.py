import pytest
import torch
from tensordict import TensorDict

from grate import keys
from grate.envs import ExplorationEnv
from grate.maps import GeneratedMapSet
from grate.planners import LoopGuard, LoopGuardConfig, Planner, make_planner


class PingPong(Planner):
    """Always slot 0, the nearest neighbour: on the lattice it shuttles between two nodes for
    ever. It writes a flat ``probs`` so the guard's rewrite can be checked."""

    in_keys = [keys.ACTION_MASK]
    out_keys = [keys.ACTION, keys.PROBS]

    def forward(self, td):
        mask = td.get(keys.ACTION_MASK)
        td.set(keys.ACTION, torch.zeros(td.batch_size, dtype=torch.int64))
        td.set(keys.PROBS, mask.float() / mask.float().sum(-1, keepdim=True))
        return td


def env(max_steps=120):
    return ExplorationEnv(map_set=GeneratedMapSet(seed=3, width=320, height=240, count=2), max_steps=max_steps)


def test_unguarded_ping_pong_never_finishes():
    rollout = env().rollout(120, policy=PingPong(), break_when_any_done=True)
    assert not rollout["next", keys.TERMINATED].any()
    assert rollout["next", keys.TRUNCATED][-1].item()


def test_guard_breaks_the_loop_and_the_episode_completes():
    guard = LoopGuard(PingPong(), LoopGuardConfig(enabled=True, window=8, max_visits=2, hold=4))
    rollout = env().rollout(120, policy=guard, break_when_any_done=True)
    assert rollout["next", keys.TERMINATED][-1].item()
    assert 0 < guard.overrides < rollout.numel()
    # Overridden decisions carry a one-hot distribution on the executed slot.
    probs, action = rollout[keys.PROBS], rollout[keys.ACTION]
    one_hot = (probs.max(-1).values == 1.0)
    assert one_hot.sum() == guard.overrides
    assert (probs[one_hot].argmax(-1) == action[one_hot]).all()


def test_guard_leaves_a_planner_that_does_not_loop_alone():
    nearest = make_planner("nearest")
    guard = LoopGuard(make_planner("nearest"), LoopGuardConfig(enabled=True))
    plain = env().rollout(120, policy=nearest, break_when_any_done=True)
    guarded = env().rollout(120, policy=guard, break_when_any_done=True)
    # Whatever the guard overrode, the fallback is the same planner: identical trajectories.
    assert torch.equal(plain[keys.ACTION], guarded[keys.ACTION])


def test_guard_forgets_history_on_a_new_episode():
    e = env()
    guard = LoopGuard(PingPong(), LoopGuardConfig(enabled=True, window=8, max_visits=2, hold=1))
    e.rollout(6, policy=guard, break_when_any_done=True)
    assert len(guard._history[0]) == 6
    td = e.reset()
    assert float(td[keys.TRAVEL_DISTANCE]) == 0.0
    guard(td)
    assert len(guard._history[0]) == 1


def test_bad_settings_and_planner_option():
    with pytest.raises(ValueError, match="window"):
        LoopGuardConfig(window=0)
    planner = make_planner("grate", checkpoint="untrained", loop_guard={"enabled": True, "hold": 2})
    assert isinstance(planner, LoopGuard) and planner.config.hold == 2
    assert planner.options()["loop_guard"]["fallback"] == "nearest"
    # On by default for the learned planners; switchable off.
    assert isinstance(make_planner("grate", checkpoint="untrained"), LoopGuard)
    assert not isinstance(make_planner("grate", checkpoint="untrained", loop_guard={"enabled": False}), LoopGuard)


def test_far_frontier_rule_hands_distant_frontiers_to_the_fallback():
    never = LoopGuard(PingPong(), LoopGuardConfig(enabled=True, far_frontier_px=1e9))
    env().rollout(40, policy=never, break_when_any_done=True)
    assert never.far_overrides == 0
    # Ping-pong never reaches a frontier two edges away; the fallback does, and the map completes.
    guard = LoopGuard(PingPong(), LoopGuardConfig(enabled=True, far_frontier_px=30.0))
    rollout = env().rollout(120, policy=guard, break_when_any_done=True)
    assert rollout["next", keys.TERMINATED][-1].item()
    assert guard.far_overrides > 0 and guard.far_overrides <= guard.overrides
    with pytest.raises(ValueError, match="far_frontier_px"):
        LoopGuardConfig(far_frontier_px=0.0)
