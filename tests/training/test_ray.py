"""A tiny real Ray collection (CI installs grate[ray])."""

import pytest
import torch

from grate import keys
from grate.modules import make_actor
from grate.training import CollectionPolicy, EnvFactory, make_collector

from .conftest import TINY_MODEL, tiny_env

ray = pytest.importorskip("ray")


@pytest.mark.slow
def test_ray_collector_collects_and_syncs_weights():
    policy = CollectionPolicy(make_actor(TINY_MODEL))
    collector = make_collector(
        EnvFactory(tiny_env()), policy, workers=2, frames_per_batch=16, backend="ray", num_cpus=2, seed=0,
    )
    try:
        collector.update_policy_weights_(policy)
        iterator = iter(collector)
        first = next(iterator)
        assert first.numel() == 16 and first["next", keys.REWARD].shape[-1] == 1
        with torch.no_grad():
            for p in policy.actor.parameters():
                p.zero_()
        collector.update_policy_weights_(policy)
        second = next(iterator)
        assert second.numel() == 16 and (second[keys.LOGITS][second[keys.ACTION_MASK]] == 0).all()
    finally:
        collector.shutdown()
        ray.shutdown()


def _first_maps(seed):
    policy = CollectionPolicy(make_actor(TINY_MODEL))
    collector = make_collector(
        EnvFactory(tiny_env()), policy, workers=2, frames_per_batch=16, backend="ray", num_cpus=2, seed=seed,
    )
    try:
        collector.update_policy_weights_(policy)
        batch = next(iter(collector))  # 8 frames of worker 0, then 8 of worker 1
        return batch[keys.MAP_INDEX].reshape(-1)[[0, 8]].tolist()
    finally:
        collector.shutdown()
        ray.shutdown()


@pytest.mark.slow
def test_seeded_ray_collectors_start_on_the_same_maps():
    # Each worker's first frame: the map drawn at the reset after seeding (from 1 000 maps,
    # unseeded draws would differ). Later frames are not compared: the actions are sampled in
    # the Ray workers' own processes, so episodes end at different steps.
    assert _first_maps(5) == _first_maps(5)
