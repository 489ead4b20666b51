"""Monte-Carlo pretraining of the critics: returns-to-go, the regression, the trainer stage."""

import math

import pytest
import torch
from tensordict import TensorDict

from grate import keys
from grate.modules import make_actor, make_critic, model_config
from grate.testing import synthetic_observation
from grate.training import Trainer, make_loss, make_optimisers, pretrain_critics, returns_to_go
from grate.training.critic_pretraining import RETURN_TO_GO

from .conftest import TINY_MODEL, tiny_config, tiny_env


def _transitions(ids, rewards, done, terminated):
    n = len(ids)
    return TensorDict(
        {
            "step": torch.arange(n),
            ("collector", "traj_ids"): torch.tensor(ids),
            ("next", keys.REWARD): torch.tensor(rewards, dtype=torch.float32).unsqueeze(-1),
            ("next", keys.DONE): torch.tensor(done).unsqueeze(-1),
            ("next", keys.TERMINATED): torch.tensor(terminated).unsqueeze(-1),
        },
        batch_size=[n],
    )


def test_returns_to_go_keep_only_terminated_episodes_in_time_order():
    # Trajectory 0 terminates, 1 is cut by the step cap, 2 still runs when collection stops;
    # their transitions come interleaved, as two workers' batches do.
    data = _transitions(
        ids=[0, 1, 0, 1, 2, 0, 2],
        rewards=[1.0, 5.0, 2.0, 5.0, 7.0, 4.0, 7.0],
        done=[False, False, False, True, False, True, False],
        terminated=[False, False, False, False, False, True, False],
    )
    out = returns_to_go(data)
    assert out["step"].tolist() == [0, 2, 5]
    assert out[RETURN_TO_GO].reshape(-1).tolist() == [7.0, 6.0, 4.0]
    discounted = returns_to_go(data, gamma=0.5)
    assert discounted[RETURN_TO_GO].reshape(-1).tolist() == pytest.approx([1 + 0.5 * (2 + 0.5 * 4), 2 + 0.5 * 4, 4.0])


def test_returns_to_go_split_episodes_that_share_a_trajectory_stretch():
    # A done transition ends an episode even if the next row carries the same id.
    data = _transitions(ids=[3, 3, 3], rewards=[1.0, 2.0, 3.0], done=[True, False, True],
                        terminated=[True, False, True])
    assert returns_to_go(data)[RETURN_TO_GO].reshape(-1).tolist() == [1.0, 5.0, 3.0]


@pytest.fixture
def one_thread():
    # Small networks: more threads only contend with the other test worker.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_pretraining_fits_the_returns_and_copies_the_targets(one_thread):
    torch.manual_seed(0)
    cfg = model_config(dict(TINY_MODEL), num_slots=25)
    loss = make_loss(make_actor(cfg), make_critic(cfg), num_actions=25)
    optimisers = make_optimisers(loss, lr_critic=3e-3)
    states = synthetic_observation((48,), max_nodes=48, num_slots=25, node_count=(15, 40), seed=0)
    gen = torch.Generator().manual_seed(0)
    action = torch.multinomial(states[keys.ACTION_MASK].float(), 1, generator=gen).squeeze(-1)
    states[keys.ACTION] = action
    # A return the critic can read off the observation: larger for later slots.
    states[RETURN_TO_GO] = (action.float() / 5.0 - 2.0).unsqueeze(-1)

    def error():
        with torch.no_grad():
            errs = []
            for params in loss.qvalue_network_params.unbind(0):
                with params.to_module(loss.qvalue_network):
                    q = loss.qvalue_network(states.select(*loss.qvalue_network.in_keys).clone())[keys.ACTION_VALUE]
                errs.append(((q.gather(-1, action[:, None]).squeeze(-1) - states[RETURN_TO_GO].squeeze(-1)) ** 2).mean())
            return float(sum(errs) / len(errs))

    before = error()
    result = pretrain_critics(loss, states, steps=100, batch_size=16, optimiser=optimisers["critic"],
                              generator=torch.Generator().manual_seed(1))
    after = error()
    assert after < 0.25 * before, (before, after)
    assert result.steps == 100 and math.isfinite(result.loss)
    assert result.explained_variance > 0.5
    for online, target in zip(loss.qvalue_network_params.values(True, True),
                              loss.target_qvalue_network_params.values(True, True)):
        assert torch.equal(online.detach(), target)


def test_trainer_runs_the_stage_once_and_a_resume_skips_it(tmp_path, caplog):
    algorithm = {"critic_pretrain": {"frames": 160, "steps": 4, "batch_size": 8}, "init_frames": 0}
    env = tiny_env(max_steps=40)
    trainer = Trainer(tiny_config(tmp_path / "run", algorithm=algorithm, env=env, total_frames=224))
    with caplog.at_level("INFO", logger="grate.training.trainer"):
        summary = trainer.run()
    assert "critic pretraining done" in caplog.text
    counters = summary["counters"]
    assert counters["critic_pretrain_done"] and counters["frames"] >= 224
    resumed = Trainer(tiny_config(tmp_path / "run", algorithm=algorithm, env=env, resume=True, total_frames=288))
    calls = []
    resumed.pretrain_critics = lambda: calls.append(1)
    summary = resumed.run()
    assert calls == [] and summary["counters"]["frames"] >= 288

