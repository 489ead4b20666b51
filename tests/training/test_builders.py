"""The plain-argument factories: loss, optimisers, replay buffer, collection policy, collectors."""

import math

import pytest
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import DiscreteSACLoss, HardUpdate

from grate import keys
from grate.modules import make_actor, make_critic
from grate.planners import make_planner
from grate.training import (
    CollectionPolicy,
    EnvFactory,
    make_collector,
    make_loss,
    make_optimisers,
    make_replay_buffer,
    make_target_updater,
    stored_bytes_per_transition,
)

from grate.training.config import BCConfig
from grate.training.imitation import (
    bc_loss,
    fitted_states,
    heldout_metrics,
    make_teacher,
    reflect_coordinates,
    score_regression_loss,
    teacher_states,
)
from grate.training.loss import WarmStartAnchor, min_q_spread

from .conftest import TINY_MODEL, tiny_env


@pytest.fixture(scope="module")
def rollout():
    """64 transitions from a single-process collector (random valid actions)."""
    torch.manual_seed(0)
    policy = CollectionPolicy(make_actor(TINY_MODEL), random_prob=1.0)
    collector = make_collector(EnvFactory(tiny_env(), threads=None), policy, workers=0, frames_per_batch=64, seed=0)
    try:
        data = next(iter(collector))
    finally:
        collector.shutdown()
    return data


def test_env_factory_adds_episode_statistics(rollout):
    assert rollout.batch_size == (64,)
    done = rollout["next", keys.DONE].squeeze(-1)
    assert done.any()
    steps = rollout["next", keys.EPISODE_STEPS].squeeze(-1)
    assert int(steps.max()) <= 16 and int(steps.min()) >= 1
    returns = rollout["next", keys.EPISODE_REWARD][done].squeeze(-1)
    assert torch.isfinite(returns).all()


def test_loss_has_the_paper_settings():
    actor, critic = make_actor(TINY_MODEL), make_critic(TINY_MODEL)
    loss = make_loss(actor, critic, num_actions=25)
    assert isinstance(loss, DiscreteSACLoss) and loss.num_qvalue_nets == 2 and loss.delay_qvalue
    assert float(loss.target_entropy) == pytest.approx(0.05 * math.log(25))
    assert loss.value_estimator.gamma == pytest.approx(1.0)
    assert isinstance(make_target_updater(loss, 64), HardUpdate)
    optimisers = make_optimisers(loss)
    assert set(optimisers) == {"actor", "critic", "alpha"}
    assert optimisers["actor"].param_groups[0]["lr"] == 5e-5 and optimisers["alpha"].param_groups[0]["lr"] == 1e-4
    actor_ids = {id(p) for p in actor.parameters()}
    assert {id(p) for p in optimisers["actor"].param_groups[0]["params"]} == actor_ids
    assert optimisers["alpha"].param_groups[0]["params"][0] is loss.log_alpha
    assert set(make_optimisers(make_loss(actor, critic, fixed_alpha=True))) == {"actor", "critic"}


@pytest.mark.parametrize("deactivate_vmap", [True, False])
def test_shared_pass_loss_equals_torchrl_loss_with_one_critic_pass_less(rollout, deactivate_vmap):
    torch.manual_seed(0)
    actor, critic = make_actor(TINY_MODEL), make_critic(TINY_MODEL)
    batch = rollout[:16].clone()
    batch["next", keys.REWARD] = torch.randn(16, 1)
    calls = []
    critic.register_forward_hook(lambda *_: calls.append(1))

    def run(shared: bool):
        calls.clear()
        torch.manual_seed(1)  # the loss draws fresh weights for the critic copies
        if shared:
            loss = make_loss(actor, critic, deactivate_vmap=deactivate_vmap)
        else:
            loss = DiscreteSACLoss(actor, critic, action_space="categorical", num_actions=25,
                                   target_entropy=0.05 * math.log(25), delay_qvalue=True, loss_function="l2",
                                   deactivate_vmap=deactivate_vmap)
            loss.make_value_estimator(gamma=1.0)
        # Distinct target critics, so that a mix-up of parameter sets would show.
        loss.target_qvalue_network_params.apply_(lambda t: t.data.mul_(0.5))
        out = loss(batch.clone())
        total = out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]
        grads = torch.autograd.grad(total, [*loss.actor_network_params.values(True, True),
                                            *loss.qvalue_network_params.values(True, True), loss.log_alpha])
        return out, grads, len(calls)

    (ours, our_grads, our_calls), (ref, ref_grads, ref_calls) = run(True), run(False)
    for name in ("loss_actor", "loss_qvalue", "loss_alpha", "entropy"):
        torch.testing.assert_close(ours[name], ref[name], rtol=1e-5, atol=1e-6)
    for a, b in zip(our_grads, ref_grads, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)
    if deactivate_vmap:  # a loop calls the critic once per copy and pass (under vmap: once per pass)
        assert (our_calls, ref_calls) == (4, 6)
    else:
        assert ref_calls - our_calls == 1


def test_compact_buffer_rebuilds_what_the_networks_read(rollout):
    compact = make_replay_buffer(100, batch_size=64)
    full = make_replay_buffer(100, batch_size=64, compact=False)
    compact.extend(rollout)
    full.extend(rollout)
    small, large = stored_bytes_per_transition(compact), stored_bytes_per_transition(full)
    assert 0 < small < 0.8 * large
    sample = compact[torch.arange(64)]
    for prefix in ((), ("next",)):
        for key in (keys.NODE_FEATURES, keys.NEIGHBOURS, keys.EDGE_MASK, keys.ACTION_MASK, keys.NODE_COUNT):
            assert torch.equal(sample[(*prefix, key)], rollout[(*prefix, key)]), (prefix, key)
    assert keys.ROBOT_POSITION not in sample.keys() and keys.LOGITS not in sample.keys()
    assert keys.ROBOT_POSITION in full[torch.arange(2)].keys()


def test_loss_runs_on_buffer_samples(rollout):
    torch.manual_seed(0)
    actor, critic = make_actor(TINY_MODEL), make_critic(TINY_MODEL)
    loss = make_loss(actor, critic)
    updater = make_target_updater(loss, 2)
    optimisers = make_optimisers(loss)
    buffer = make_replay_buffer(100, batch_size=16, generator=torch.Generator().manual_seed(0))
    buffer.extend(rollout)
    before = [p.clone() for p in actor.parameters()]
    for _ in range(2):
        out = loss(buffer.sample())
        for name in ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy"):
            assert torch.isfinite(out[name]), name
        total = out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]
        for opt in optimisers.values():
            opt.zero_grad()
        total.backward()
        for opt in optimisers.values():
            opt.step()
        updater.step()
    assert any(not torch.equal(a, b) for a, b in zip(before, actor.parameters()))
    # After two steps with interval 2 the targets equal the critics.
    for target, source in zip(loss.target_qvalue_network_params.values(True, True),
                              loss.qvalue_network_params.values(True, True)):
        assert torch.equal(target, source)


def test_min_q_spread_is_the_valid_slot_range_of_the_smaller_critic(rollout):
    torch.manual_seed(0)
    loss = make_loss(make_actor(TINY_MODEL), make_critic(TINY_MODEL))
    batch = rollout[:8].clone()
    values = []
    for params in loss.qvalue_network_params.unbind(0):
        with params.to_module(loss.qvalue_network):
            values.append(loss.qvalue_network(batch.clone()).get(keys.ACTION_VALUE))
    q, mask = torch.minimum(*values), batch[keys.ACTION_MASK]
    rows = [(q[i][mask[i]].max() - q[i][mask[i]].min()).item() for i in range(8) if mask[i].sum() > 1]
    assert min_q_spread(loss, batch) == pytest.approx(sum(rows) / len(rows), rel=1e-5)
    # A state with one valid slot has no spread to report.
    single = batch[:1].clone()
    single[keys.ACTION_MASK] = torch.zeros_like(single[keys.ACTION_MASK])
    single[keys.ACTION_MASK][:, 0] = True
    assert math.isnan(min_q_spread(loss, single))


def test_edge_mask_check_rejects_other_layouts(rollout):
    buffer = make_replay_buffer(100)
    broken = rollout.clone()
    broken[keys.EDGE_MASK][..., 0] = ~broken[keys.EDGE_MASK][..., 0]
    with pytest.raises(ValueError, match="replay_buffer.compact=false"):
        buffer.extend(broken)


def test_collection_policy_mixtures(rollout):
    obs = rollout[:16].exclude("next").clone()
    actor = make_actor(TINY_MODEL)
    planner = make_planner("utility")
    policy = CollectionPolicy(actor, planner, planner_prob=1.0)
    out = policy(obs.clone())
    assert torch.equal(out[keys.ACTION], out[keys.EXPERT_ACTION])
    policy.planner_prob.fill_(0.0)
    policy.random_prob.fill_(1.0)
    for _ in range(3):
        out = policy(obs.clone())
        assert out[keys.ACTION_MASK].gather(-1, out[keys.ACTION][:, None]).all()
    assert "planner_prob" in dict(policy.named_buffers())


@pytest.mark.slow
def test_multi_process_collector_sees_weight_updates():
    policy = CollectionPolicy(make_actor(TINY_MODEL))
    collector = make_collector(EnvFactory(tiny_env()), policy, workers=2, frames_per_batch=16, seed=1)
    try:
        iterator = iter(collector)
        first = next(iterator)
        assert first.batch_size == (2, 8)
        # Different seeds per worker: different maps.
        assert not torch.equal(first[0, 0][keys.MAP_INDEX], first[1, 0][keys.MAP_INDEX])
        with torch.no_grad():
            for p in policy.actor.parameters():
                p.zero_()
        collector.update_policy_weights_(policy)
        second = next(iterator)
        assert second["next", keys.REWARD].shape == (2, 8, 1)
        assert (second[keys.LOGITS][second[keys.ACTION_MASK]] == 0).all()
    finally:
        collector.shutdown()


def test_ray_backend_error_names_the_extra(monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_ray(name, *args, **kwargs):
        if name == "ray" or name.startswith("ray."):
            raise ImportError("No module named 'ray'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    with pytest.raises(ImportError, match=r"grate\[ray\]"):
        make_collector(EnvFactory(tiny_env()), CollectionPolicy(make_actor(TINY_MODEL)), backend="ray", workers=1)


def test_collection_policy_labels_the_teacher_greedily_with_its_soft_distribution(rollout):
    obs = rollout[:16].exclude("next").clone()
    soft = CollectionPolicy(make_actor(TINY_MODEL), make_planner("utility", temperature=0.05), planner_prob=1.0)
    greedy = make_planner("utility")
    # Inside a sampling collector the label is still the teacher's greedy slot.
    with set_exploration_type(ExplorationType.RANDOM):
        out = soft(obs.clone())
    assert torch.equal(out[keys.EXPERT_ACTION], greedy(obs.clone())[keys.ACTION])
    probs = out[keys.EXPERT_PROBS]
    assert torch.allclose(probs.sum(-1), torch.ones(16)) and (probs[~out[keys.ACTION_MASK]] == 0).all()
    # The greedy slot is one of the most probable (equally good first hops tie).
    assert torch.allclose(probs.gather(-1, out[keys.EXPERT_ACTION][:, None]).squeeze(-1), probs.max(-1).values)
    hard = CollectionPolicy(make_actor(TINY_MODEL), greedy, planner_prob=1.0)(obs.clone())
    assert torch.equal(hard[keys.EXPERT_PROBS], torch.nn.functional.one_hot(hard[keys.EXPERT_ACTION], 25).float())


def test_soft_bc_loss_is_the_cross_entropy_and_accuracy_counts_tied_best_slots(rollout):
    batch = rollout[:8].exclude("next").clone()
    actor = make_actor(TINY_MODEL)
    mask = batch[keys.ACTION_MASK]
    target = mask.float() / mask.float().sum(-1, keepdim=True)  # every valid slot ties
    batch[keys.EXPERT_PROBS] = target
    loss, accuracy = bc_loss(actor, batch)
    log_probs = torch.log_softmax(batch[keys.LOGITS].masked_fill(~mask, float("-inf")), -1)
    expected = -(target * log_probs.masked_fill(~mask, 0)).sum(-1).mean()
    assert torch.allclose(loss, expected) and accuracy == 1.0
    loss.backward()
    assert all(p.grad is not None for p in actor.parameters() if p.requires_grad)
    # One-hot labels without soft ones: the hard cross-entropy.
    hard = batch.exclude(keys.EXPERT_PROBS)
    hard[keys.EXPERT_ACTION] = torch.nn.functional.one_hot(mask.float().argmax(-1), 25).argmax(-1)
    loss, _ = bc_loss(actor, hard)
    assert torch.allclose(loss, -log_probs.gather(-1, hard[keys.EXPERT_ACTION][:, None]).mean(), atol=1e-5)


def test_score_regression_fits_differences_between_valid_slots_only(rollout):
    batch = rollout[:8].exclude("next").clone()
    actor = make_actor(TINY_MODEL)
    mask = batch[keys.ACTION_MASK]
    scores = torch.rand(mask.shape, generator=torch.Generator().manual_seed(0)) * mask
    batch[keys.EXPERT_SCORES] = scores
    loss, accuracy = score_regression_loss(actor, batch, scale=30.0, floor=0.8)
    logits, count = batch[keys.LOGITS], mask.sum(-1, keepdim=True)
    target = 30.0 * (scores.clamp_min(0.8) - 1.0)

    def centred(x):
        x = torch.where(mask, x, 0.0)
        return torch.where(mask, x - x.sum(-1, keepdim=True) / count, 0.0)

    error = torch.nn.functional.smooth_l1_loss(centred(logits), centred(target), reduction="none")
    assert torch.allclose(loss, error[mask].mean(), atol=1e-6)
    choice = torch.where(mask, logits, float("-inf")).argmax(-1)
    best = torch.where(mask, scores, -1.0).argmax(-1)
    assert accuracy == (choice == best).float().mean()
    loss.backward()
    assert all(p.grad is not None for p in actor.parameters() if p.requires_grad)
    # A common shift of the valid slots' scores (above the floor) and garbage on invalid slots
    # change nothing: only the ranking among valid slots is fitted.
    shifted = batch.clone()
    shifted[keys.EXPERT_SCORES] = torch.where(mask, scores.clamp_min(0.8) * 0.5 + 0.5, 7.0)
    assert torch.allclose(score_regression_loss(actor, shifted, 60.0, 0.9)[0], loss, atol=1e-5)
    with pytest.raises(KeyError, match="expert_scores"):
        score_regression_loss(actor, batch.exclude(keys.EXPERT_SCORES))


def test_score_regression_can_leave_unscored_slots_out(rollout):
    # Slots scored 0 (not completed) are left out: the logits and targets are centred over
    # the scored slots, and nothing the unscored slots' logits do changes the loss.
    batch = rollout[:8].exclude("next").clone()
    actor = make_actor(TINY_MODEL)
    mask = batch[keys.ACTION_MASK]
    generator = torch.Generator().manual_seed(1)
    scored = mask & (torch.rand(mask.shape, generator=generator) < 0.5)
    scores = (0.8 + 0.2 * torch.rand(mask.shape, generator=generator)) * scored
    batch[keys.EXPERT_SCORES] = scores
    loss, _ = score_regression_loss(actor, batch, scale=30.0, floor=0.8, ignore_unscored=True)
    logits, count = batch[keys.LOGITS], scored.sum(-1, keepdim=True).clamp_min(1)

    def centred(x):
        x = torch.where(scored, x, 0.0)
        return torch.where(scored, x - x.sum(-1, keepdim=True) / count, 0.0)

    target = 30.0 * (scores.clamp_min(0.8) - 1.0)
    error = torch.nn.functional.smooth_l1_loss(centred(logits), centred(target), reduction="none")
    assert torch.allclose(loss, error[scored].mean(), atol=1e-6)
    floored, _ = score_regression_loss(actor, batch, scale=30.0, floor=0.8)
    assert not torch.allclose(floored, loss)
    with pytest.raises(ValueError, match="score_unscored"):
        BCConfig(score_unscored="zero")


def test_objectives_fit_only_the_selected_states(rollout):
    # fit_min_explored: the labels of the other states count for nothing, in loss and accuracy.
    batch = rollout[:8].exclude("next").clone()
    actor = make_actor(TINY_MODEL)
    mask = batch[keys.ACTION_MASK]
    batch[keys.EXPERT_SCORES] = torch.rand(mask.shape, generator=torch.Generator().manual_seed(2)) * mask
    batch[keys.EXPERT_PROBS] = mask.float() / mask.float().sum(-1, keepdim=True)
    explored = torch.linspace(0.1, 0.99, 8)[:, None]
    batch[keys.EXPLORED] = explored
    config = BCConfig(target="scores", fit_min_explored=0.5)
    fitted = fitted_states(batch, config)
    assert torch.equal(fitted, explored.reshape(-1) >= 0.5) and 0 < fitted.sum() < 8
    assert fitted_states(batch, BCConfig()) is None
    for objective in (score_regression_loss, bc_loss):
        loss, accuracy = objective(actor, batch, state_mask=fitted)
        subset_loss, subset_accuracy = objective(actor, batch[fitted].clone())
        assert torch.allclose(loss, subset_loss, atol=1e-6) and torch.allclose(accuracy, subset_accuracy)
        none = torch.zeros(8, dtype=torch.bool)
        loss, accuracy = objective(actor, batch, state_mask=none)
        assert loss.item() == 0.0 and loss.requires_grad and accuracy.isnan()
    with pytest.raises(ValueError, match="fit_min_explored"):
        BCConfig(fit_min_explored=1.0)


def test_reference_kl_from_a_loss_s_logits_equals_a_fresh_pass(rollout):
    batch = rollout[:8].exclude("next").clone()
    actor = make_actor(TINY_MODEL)
    anchor = WarmStartAnchor(1.0)
    anchor.set_reference(actor)
    with torch.no_grad():
        for p in actor.parameters():
            p.add_(0.05 * torch.randn(p.shape, generator=torch.Generator().manual_seed(1)))
    actor.get_dist(batch)  # a loss would write the logits into the batch this way
    reused = anchor.kl(actor, batch, reuse_logits=True)
    assert reused > 0 and torch.allclose(reused, anchor.kl(actor, batch.exclude(keys.LOGITS)), atol=1e-7)
    reused.backward()
    assert all(p.grad is not None for p in actor.parameters() if p.requires_grad)


def test_reflections_keep_distances_and_labels_and_reach_all_eight_symmetries(rollout):
    batch = rollout.exclude("next").clone()
    features = batch[keys.NODE_FEATURES].clone()
    reflected = reflect_coordinates(batch.clone(), torch.Generator().manual_seed(3))[keys.NODE_FEATURES]
    assert torch.equal(reflected[..., 2:], features[..., 2:])
    assert torch.allclose(reflected[..., :2].square().sum(-1), features[..., :2].square().sum(-1))
    # Pairwise distances between nodes are unchanged, so the graph and the slot order are too.
    def pairwise(f):
        return torch.cdist(f[..., :2], f[..., :2], compute_mode="donot_use_mm_for_euclid_dist")

    assert torch.allclose(pairwise(reflected), pairwise(features), atol=1e-6)
    # Each state's map is one of the 8 linear symmetries of the square, all of which occur.
    seen = set()
    for b in range(features.shape[0]):
        x, y = features[b, :, 0], features[b, :, 1]
        for sym, (u, v) in {"id": (x, y), "fx": (-x, y), "fy": (x, -y), "r180": (-x, -y),
                           "swap": (y, x), "r90": (-y, x), "r270": (y, -x), "anti": (-y, -x)}.items():
            if torch.equal(reflected[b, :, 0], u) and torch.equal(reflected[b, :, 1], v):
                seen.add(sym)
                break
        else:
            raise AssertionError(f"state {b} was not mapped by a symmetry of the square")
    assert len(seen) == 8


def test_teacher_states_are_labelled_and_teacher_driven():
    from grate.envs import ExplorationEnv

    env = ExplorationEnv(config=tiny_env(map_count=2, map_order="sequential"))
    states = teacher_states(env, make_teacher("utility", temperature=0.05), 2)
    assert torch.equal(states[keys.ACTION], states[keys.EXPERT_ACTION])
    assert torch.allclose(states[keys.EXPERT_PROBS].sum(-1), torch.ones(states.numel()))
    with pytest.raises(ValueError, match="has no soft mode"):
        make_teacher("random", temperature=0.5)


def test_states_an_env_labels_itself_carry_scores_and_score_the_actor():
    # The oracle reads the map: the env labels its own states and its label drives.
    env = EnvFactory(tiny_env(map_count=1, map_order="sequential"), threads=None, episode_stats=False,
                     teacher=make_teacher("oracle"))()
    states = teacher_states(env, None, 1)
    assert torch.equal(states[keys.ACTION], states[keys.EXPERT_ACTION])
    scores, mask = states[keys.EXPERT_SCORES], states[keys.ACTION_MASK]
    assert torch.allclose(scores.gather(-1, states[keys.EXPERT_ACTION][:, None]).squeeze(-1),
                          scores.masked_fill(~mask, -1.0).max(-1).values)
    torch.manual_seed(0)
    actor = make_actor(TINY_MODEL)
    accuracy, score = heldout_metrics(actor, states, BCConfig(target="scores"), chunk=3)
    with torch.no_grad():
        batch = states.clone()
        expected_accuracy = score_regression_loss(actor, batch)[1].item()
        choice = batch[keys.LOGITS].masked_fill(~mask, float("-inf")).argmax(-1, keepdim=True)
    assert accuracy == pytest.approx(expected_accuracy)
    assert score == pytest.approx(scores.gather(-1, choice).mean().item())
    assert 0.0 <= score <= 1.0
    # States labelled by a planner that only ranks its own slot carry no scores.
    from grate.envs import ExplorationEnv

    utility_states = teacher_states(ExplorationEnv(config=tiny_env(map_count=1)), make_teacher("utility"), 1)
    assert math.isnan(heldout_metrics(actor, utility_states)[1])
