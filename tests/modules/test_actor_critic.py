"""Actor and critic: shapes, masking, invariances, gradients, SAC, persistence."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import DiscreteSACLoss

from grate import keys
from grate.modules import (
    GrateConfig,
    make_actor,
    make_actor_critic,
    make_critic,
    model_config,
)
from grate.testing import pad_observation, permute_observation
from tests.modules.helpers import K, TARGET_ENTROPY, observation, sac_batch


def _logits_and_q(actor, critic, td: TensorDict) -> tuple[torch.Tensor, torch.Tensor]:
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        return actor(td.clone())[keys.LOGITS], critic(td.clone())[keys.ACTION_VALUE]


@pytest.mark.parametrize("batch_size", [(), (2,), (3, 2)])
def test_output_shapes(tiny_config, batch_size):
    actor, critic = make_actor_critic(tiny_config)
    td = observation(batch_size, seed=1)
    out = actor(td.clone())
    assert out[keys.ACTION].shape == batch_size
    assert out[keys.LOGITS].shape == (*batch_size, K)
    assert critic(td.clone())[keys.ACTION_VALUE].shape == (*batch_size, K)
    mask = td[keys.ACTION_MASK]
    assert mask.reshape(-1, K)[torch.arange(mask.reshape(-1, K).shape[0]), out[keys.ACTION].reshape(-1)].all()


def test_masked_slots_have_probability_zero(tiny_config):
    actor = make_actor(tiny_config)
    td = observation((6,), seed=2)
    with torch.no_grad():
        dist = actor.get_dist(td.clone())
        probs = dist.probs
        samples = dist.sample((200,))
    mask = td[keys.ACTION_MASK]
    assert torch.all(probs[~mask] == 0)
    assert torch.allclose(probs.sum(-1), torch.ones(6))
    assert torch.all(probs[mask] > 0)
    assert mask.gather(-1, samples.T).all()


def test_invariant_to_padding_and_batch_composition(tiny_config):
    actor, critic = make_actor_critic(tiny_config)
    td = observation((3,), seed=3, node_count=(20, 60))
    logits, q = _logits_and_q(actor, critic, td)
    for b in range(3):
        single = td[b]
        padded = pad_observation(single, 150)
        for obs in (single, padded):  # alone, and with more padding
            lb, qb = _logits_and_q(actor, critic, obs)
            torch.testing.assert_close(lb, logits[b], atol=1e-5, rtol=1e-5)
            torch.testing.assert_close(qb, q[b], atol=1e-5, rtol=1e-5)


def test_invariant_to_node_order(tiny_config):
    actor, critic = make_actor_critic(tiny_config)
    td = observation(seed=4)
    logits, q = _logits_and_q(actor, critic, td)
    gen = torch.Generator().manual_seed(0)
    for _ in range(2):
        perm = torch.randperm(int(td[keys.NODE_COUNT]), generator=gen)
        permuted = permute_observation(td, perm)
        assert torch.equal(permuted[keys.ACTION_MASK], td[keys.ACTION_MASK])
        lp, qp = _logits_and_q(actor, critic, permuted)
        torch.testing.assert_close(lp, logits, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(qp, q, atol=1e-5, rtol=1e-5)


def test_gradients_reach_every_parameter(tiny_config):
    actor, critic = make_actor_critic(tiny_config)
    td = observation((4,), seed=5)
    logits = actor(td.clone())[keys.LOGITS]
    q = critic(td.clone())[keys.ACTION_VALUE]
    mask = td[keys.ACTION_MASK]
    (logits[mask].square().sum() + q[mask].square().sum()).backward()
    for name, module in (("actor", actor), ("critic", critic)):
        for pname, p in module.named_parameters():
            assert p.grad is not None and p.grad.abs().sum() > 0, f"{name}.{pname} gets no gradient"


def test_actor_and_critic_do_not_share_weights(tiny_config):
    actor, critic = make_actor_critic(tiny_config)
    actor_ptrs = {p.data_ptr() for p in actor.parameters()}
    assert not actor_ptrs & {p.data_ptr() for p in critic.parameters()}


def test_discrete_sac_step_is_finite(tiny_config):
    torch.manual_seed(0)
    actor, critic = make_actor_critic(tiny_config)
    loss = DiscreteSACLoss(
        actor, critic, action_space="categorical", num_actions=K, target_entropy=TARGET_ENTROPY, delay_qvalue=True
    )
    opts = [
        torch.optim.Adam(list(loss.actor_network_params.values(True, True)), lr=1e-3),
        torch.optim.Adam(list(loss.qvalue_network_params.values(True, True)), lr=1e-3),
        torch.optim.Adam([loss.log_alpha], lr=1e-3),
    ]
    batch = sac_batch(6, seed=6)
    for _ in range(2):
        out = loss(batch.clone())
        for key in ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy"):
            assert torch.isfinite(out[key]), key
        total = out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]
        for opt in opts:
            opt.zero_grad()
        total.backward()
        grads = [p.grad for opt in opts for group in opt.param_groups for p in group["params"] if p.grad is not None]
        assert grads and all(torch.isfinite(g).all() for g in grads)
        for opt in opts:
            opt.step()


def test_state_dict_round_trip(tiny_config):
    actor, critic = make_actor_critic(tiny_config)
    torch.manual_seed(123)
    actor2, critic2 = make_actor_critic(tiny_config)
    actor2.load_state_dict(actor.state_dict())
    critic2.load_state_dict(critic.state_dict())
    td = observation((3,), seed=7)
    for a, b in zip(_logits_and_q(actor, critic, td), _logits_and_q(actor2, critic2, td)):
        assert torch.equal(a, b)


def test_deterministic_under_seed(tiny_config):
    td = observation((3,), seed=8)
    outs = []
    for _ in range(2):
        torch.manual_seed(7)
        actor, critic = make_actor_critic(tiny_config)
        logits, q = _logits_and_q(actor, critic, td)
        torch.manual_seed(9)
        action = actor(td.clone())[keys.ACTION]  # sampling is seeded too
        outs.append((logits, q, action))
    for a, b in zip(*outs):
        assert torch.equal(a, b)


def test_model_config_from_name_mapping_and_overrides():
    assert model_config("grate_cpu").embed_dim == 32
    cfg = model_config({"encoder": "ariadne", "embed_dim": 64, "num_layers": 2})
    assert cfg.name == "ariadne" and cfg.embed_dim == 64 and cfg.num_layers == 2
    assert model_config(GrateConfig(), alpha=0.5).alpha == 0.5
    with pytest.raises(ValueError, match="unknown model config key"):
        model_config({"encoder": "graph_transformer", "embed_dimm": 64})
    with pytest.raises(ValueError, match="unknown model preset"):
        model_config("nope")
    with pytest.raises(ValueError, match="multiple of num_heads"):
        GrateConfig(embed_dim=30, num_heads=4)


def test_branch_ablations_build_and_run():
    td = observation((2,), seed=9)
    for cfg in (
        GrateConfig(embed_dim=16, num_heads=2, num_layers=1, num_attention_blocks=0),
        GrateConfig(embed_dim=16, num_heads=2, num_layers=1, num_gnn_blocks=0),
        dataclasses.replace(GrateConfig(embed_dim=16, num_heads=2, num_layers=1), decoder_context=False),
    ):
        out = make_actor(cfg)(td.clone())
        assert torch.isfinite(out[keys.LOGITS]).all()
        assert make_critic(cfg)(td.clone())[keys.ACTION_VALUE].shape == (2, K)


def test_placeholder_observation_gives_finite_outputs(tiny_config):
    # Specs' zero placeholders (node_count 0, nothing selectable) must not produce NaN.
    actor, critic = make_actor_critic(tiny_config)
    td = observation((3,), seed=10)
    td[1] = torch.zeros_like(td[1])
    logits, q = _logits_and_q(actor, critic, td)
    assert torch.isfinite(logits).all() and torch.isfinite(q).all()
    ref_logits, ref_q = _logits_and_q(actor, critic, td[0])
    torch.testing.assert_close(logits[0], ref_logits, atol=1e-5, rtol=1e-5)
