"""A tiny real Ray collection (CI installs grate[ray])."""

import copy

import pytest
import torch

from grate import keys
from grate.modules import make_actor
from grate.training import CollectionPolicy, EnvFactory, make_collector

from .conftest import TINY_MODEL, tiny_env

ray = pytest.importorskip("ray")


def _first_maps_after_seeding(seed: int, workers: int) -> list[int]:
    """The map each of ``workers`` envs resets to after the collectors' seeding (one seed
    after the other, as the Ray collector hands them out)."""
    maps = []
    for _ in range(workers):
        env = EnvFactory(tiny_env())()
        seed, first = env.set_seed(seed), env.reset()
        maps.append(int(first[keys.MAP_INDEX]))
    return maps


def _seeded_collector(policy, seed: int):
    collector = make_collector(
        EnvFactory(tiny_env()), policy, workers=2, frames_per_batch=16, backend="ray", num_cpus=2, seed=seed,
    )
    collector.update_policy_weights_(policy)
    return collector


@pytest.mark.slow
def test_ray_collector_collects_from_seeded_maps_and_actions_and_syncs_weights():
    policy = CollectionPolicy(make_actor(TINY_MODEL))
    weights = copy.deepcopy(policy.state_dict())
    try:
        collector = _seeded_collector(policy, seed=0)
        iterator = iter(collector)
        first = next(iterator)
        assert first.numel() == 16 and first["next", keys.REWARD].shape[-1] == 1
        # Each worker's first frame (8 frames of worker 0, then 8 of worker 1) is on the map
        # its env draws once seeded: the collector's envs are reset after seeding, as the
        # local ones are (from 1 000 maps, the unseeded draw at construction would differ).
        assert first[keys.MAP_INDEX].reshape(-1)[[0, 8]].tolist() == _first_maps_after_seeding(0, 2)
        with torch.no_grad():
            for p in policy.actor.parameters():
                p.zero_()
        collector.update_policy_weights_(policy)
        second = next(iterator)
        assert second.numel() == 16 and (second[keys.LOGITS][second[keys.ACTION_MASK]] == 0).all()
        collector.shutdown()
        # Built again with the same seed and weights, the collector samples the same actions:
        # its remote collectors seed their processes' generators, not only their envs.
        policy.load_state_dict(weights)
        collector = _seeded_collector(policy, seed=0)
        again = next(iter(collector))
        collector.shutdown()
        assert torch.equal(again[keys.MAP_INDEX], first[keys.MAP_INDEX])
        assert torch.equal(again[keys.ACTION], first[keys.ACTION])
    finally:
        ray.shutdown()
