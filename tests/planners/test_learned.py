"""The learned planners as registered planners."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from grate import keys
from grate.envs import ExplorationEnv, ObservationLayout
from grate.envs.observation import SQUARE_SYMMETRIES, reflect_offsets
from grate.modules import make_actor, model_config
from grate.planners import make_planner
from grate.modules.policy_io import CheckpointError, CheckpointMismatchError, export_policy, model_layout_version
from grate.policies import shipped_policy


def test_untrained_and_exported_grate_planner_act_validly(tmp_path):
    env = ExplorationEnv(map_width=320, map_height=240, max_nodes=160, seed=0)
    cfg = model_config("grate_cpu")
    torch.manual_seed(0)
    path = export_policy(tmp_path / "policy.pt", make_actor(cfg), cfg)
    for planner in (make_planner("grate", checkpoint="untrained", model="grate_cpu"),
                    make_planner("grate", checkpoint=str(path))):
        td = env.rollout(5, planner)
        assert td[keys.ACTION_MASK].gather(-1, td[keys.ACTION][..., None]).all()
        probs = td[keys.PROBS]
        assert (probs[~td[keys.ACTION_MASK]] == 0).all()
        assert torch.allclose(probs.sum(-1), torch.ones(len(td)))


def test_temperature_softens_the_written_distribution_only():
    env = ExplorationEnv(map_width=320, map_height=240, max_nodes=160, seed=0)
    td = env.reset()
    sharp, soft = (make_planner("grate", temperature=t, loop_guard={"enabled": False}) for t in (1.0, 10.0))
    a, b = sharp(td.clone()), soft(td.clone())
    assert torch.equal(a[keys.ACTION], b[keys.ACTION])  # greedy either way
    mask = td[keys.ACTION_MASK]
    logits = a[keys.LOGITS].masked_fill(~mask, float("-inf"))
    torch.testing.assert_close(b[keys.PROBS], torch.softmax(logits / 10.0, -1))
    assert (b[keys.PROBS][~mask] == 0).all() and b[keys.PROBS].max() < a[keys.PROBS].max()
    assert soft.options()["temperature"] == 10.0 and "temperature" not in sharp.options()
    with pytest.raises(ValueError, match="planner.temperature"):
        make_planner("grate", temperature=0.0)


def test_utility_prior_fuses_the_policy_with_the_utility_scores():
    env = ExplorationEnv(map_width=320, map_height=240, max_nodes=160, seed=2)
    alone = make_planner("grate", loop_guard={"enabled": False})
    fused = make_planner("grate", utility_prior=2.0, loop_guard={"enabled": False})
    utility = make_planner("utility", temperature=1.0)
    states = env.rollout(12, utility).select(*fused.in_keys)
    mask = states[keys.ACTION_MASK]
    log_pi = torch.log_softmax(alone(states.clone())[keys.LOGITS].masked_fill(~mask, float("-inf")), -1)
    scores = utility(states.clone())[keys.LOGITS]
    expected = log_pi + 2.0 * torch.log(torch.where(mask, scores, torch.zeros_like(scores)).clamp_min(1e-30))
    out = fused(states.clone())
    torch.testing.assert_close(out[keys.LOGITS][mask], expected[mask])
    assert torch.equal(out[keys.ACTION], expected.masked_fill(~mask, float("-inf")).argmax(-1))
    assert (out[keys.PROBS][~mask] == 0).all()
    assert fused.options()["utility_prior"] == 2.0 and "utility_prior" not in alone.options()
    # A large weight leaves the policy only the choice among the utility planner's best slots.
    ruled = make_planner("grate", utility_prior=1e4, loop_guard={"enabled": False})(states.clone())
    assert (scores.gather(-1, ruled[keys.ACTION][:, None]) > 1 - 1e-4).all()
    with pytest.raises(ValueError, match="planner.utility_prior"):
        make_planner("grate", utility_prior=-1.0)


def test_nearest_first_hop_steps_to_the_nearest_neighbour_straight_on_the_way():
    env = ExplorationEnv(seed=1)  # 640 x 480: long enough straight runs
    alone = make_planner("grate", loop_guard={"enabled": False})
    hop = make_planner("grate", first_hop="nearest", loop_guard={"enabled": False})
    states = env.rollout(40, make_planner("utility")).select(*hop.in_keys)
    chosen, stepped = alone(states.clone())[keys.ACTION], hop(states.clone())
    refined = 0
    for b in range(len(states)):
        current = int(states[keys.CURRENT_NODE][b])
        slots = states[keys.NEIGHBOURS][b, current].long()
        here = states[keys.NODE_POSITIONS][b, current].double()
        offsets = [states[keys.NODE_POSITIONS][b, n].double() - here for n in slots]
        goal = offsets[int(chosen[b])]
        # Brute force: valid slots strictly between the robot and the chosen node, on its line.
        between = [s for s, o in enumerate(offsets) if states[keys.ACTION_MASK][b, s]
                   and abs(float(goal[0] * o[1] - goal[1] * o[0])) / float(goal.norm()) < 0.5
                   and 0.5 < float(o @ goal) / float(goal.norm()) < float(goal.norm()) - 0.5]
        expected = min(between, key=lambda s: float(offsets[s].norm())) if between else int(chosen[b])
        assert int(stepped[keys.ACTION][b]) == expected
        refined += int(expected != int(chosen[b]))
    assert refined > 0, "no state of the rollout had a shorter hop on the way; pick another seed"
    assert torch.equal(stepped[keys.PROBS], alone(states.clone())[keys.PROBS])  # only the action changes
    assert hop.options()["first_hop"] == "nearest" and "first_hop" not in alone.options()
    with pytest.raises(ValueError, match="planner.first_hop"):
        make_planner("grate", first_hop="path")


def test_the_reflection_average_is_invariant_under_every_reflection():
    env = ExplorationEnv(seed=2)
    states = env.rollout(12, make_planner("utility"))
    averaged = make_planner("grate", average_reflections=True, loop_guard={"enabled": False})
    alone = make_planner("grate", loop_guard={"enabled": False})
    reference = averaged(states.clone())
    mask = states[keys.ACTION_MASK]
    assert (reference[keys.PROBS][~mask] == 0).all()
    torch.testing.assert_close(reference[keys.PROBS].sum(-1), torch.ones(len(states)))
    for symmetry in SQUARE_SYMMETRIES:
        seen = states.clone()
        seen[keys.NODE_FEATURES] = reflect_offsets(seen[keys.NODE_FEATURES], symmetry.expand(len(states), 3))
        out = averaged(seen)
        torch.testing.assert_close(out[keys.LOGITS], reference[keys.LOGITS], atol=1e-4, rtol=1e-4)
        assert torch.equal(out[keys.ACTION], reference[keys.ACTION])
    # The views differ, or the average would be the policy alone.
    one_view = alone(states.clone())[keys.LOGITS].masked_fill(~mask, float("-inf")).log_softmax(-1)
    assert not torch.allclose(one_view[mask], reference[keys.LOGITS][mask], atol=1e-3)
    assert averaged.options()["average_reflections"] is True and "average_reflections" not in alone.options()


@pytest.mark.parametrize("name, model", [("grate", "grate_cpu"), ("ariadne", "ariadne_cpu")])
def test_without_a_checkpoint_the_shipped_policy_is_used(name, model):
    shipped = shipped_policy(name)
    assert shipped is not None, f"no {name} policy is shipped"
    planner = make_planner(name)
    assert planner.options()["checkpoint"] == str(shipped)
    assert planner.options()["model"] == model
    payload = torch.load(shipped, map_location="cpu", weights_only=False)
    assert payload["observation_layout"] == model_layout_version(payload["model"])
    assert {"benchmark", "training"} <= set(payload["metadata"])
    assert payload["metadata"]["benchmark"]["n_maps"] == 200


def test_a_policy_of_another_observation_layout_is_refused_by_name(tmp_path):
    cfg = model_config("grate_cpu")
    path = export_policy(tmp_path / "old.pt", make_actor(cfg), cfg)
    payload = torch.load(path, weights_only=False)
    payload["observation_layout"] = 1
    torch.save(payload, path)
    with pytest.raises(CheckpointMismatchError, match=r"old\.pt was trained on observation layout 1.*emits layouts 2 and 3"):
        make_planner("grate", checkpoint=str(path))


def test_a_belief_context_policy_names_its_layout_and_refuses_the_other_observation(tmp_path):
    cfg = dataclasses.replace(model_config("grate_cpu"), node_dim=10)
    path = export_policy(tmp_path / "context.pt", make_actor(cfg), cfg)
    assert torch.load(path, weights_only=False)["observation_layout"] == 3
    planner = make_planner("grate", checkpoint=str(path))
    assert planner.observation_layout == 3 and make_planner("grate").observation_layout == 2
    assert make_planner("utility").observation_layout is None
    context = ExplorationEnv(map_width=320, map_height=240, seed=0,
                             layout=ObservationLayout(max_nodes=160, context=True))
    td = context.rollout(3, planner)
    assert td[keys.ACTION_MASK].gather(-1, td[keys.ACTION][..., None]).all()
    plain = ExplorationEnv(map_width=320, map_height=240, max_nodes=160, seed=0)
    with pytest.raises(ValueError, match="6 feature columns per node, but the policy reads observation layout 3 "
                                         r"\(10 columns\): build the env with env.layout.context=true"):
        planner(plain.reset())
    payload = torch.load(path, weights_only=False)
    torch.save({**payload, "observation_layout": 2}, tmp_path / "mislabelled.pt")
    with pytest.raises(CheckpointError, match="records observation layout 2, but its model reads layout 3"):
        make_planner("grate", checkpoint=str(tmp_path / "mislabelled.pt"))
