"""Shared helpers for the network tests: tiny model configs and small synthetic graphs."""

from __future__ import annotations

import math

import torch
from tensordict import TensorDict

from grate import keys
from grate.modules import AriadneConfig, GrateConfig
from grate.testing import synthetic_observation

K = 25
MAX_NODES = 72
NODE_COUNT = (20, 60)
TARGET_ENTROPY = 0.05 * math.log(K)

TINY_CONFIGS = {
    "grate": GrateConfig(name="grate_tiny", embed_dim=16, num_heads=2, num_layers=2),
    "ariadne": AriadneConfig(name="ariadne_tiny", embed_dim=16, num_heads=2, num_layers=2, mlp_ratio=2.0),
}


@torch.no_grad()
def load_pyg_weights(conv, pyg_conv):
    """Copy the weights of a ``torch_geometric.nn.ResGatedGraphConv(D, D)`` into a
    :class:`~grate.modules.ResGatedConv` (blocks ``[key, query, value, skip]``)."""
    d = conv.channels
    weight = torch.cat(
        [pyg_conv.lin_key.weight, pyg_conv.lin_query.weight, pyg_conv.lin_value.weight, pyg_conv.lin_skip.weight]
    )
    bias = torch.cat(
        [pyg_conv.lin_key.bias, pyg_conv.lin_query.bias, pyg_conv.lin_value.bias,
         pyg_conv.bias if pyg_conv.bias is not None else torch.zeros(d)]
    )
    conv.lin.weight.copy_(weight)
    conv.lin.bias.copy_(bias)
    return conv


def observation(batch_size=(), seed: int = 0, **kw) -> TensorDict:
    """Small padded synthetic observations (20-60 real nodes padded to 72)."""
    kw.setdefault("max_nodes", MAX_NODES)
    kw.setdefault("node_count", NODE_COUNT)
    return synthetic_observation(batch_size, num_slots=K, seed=seed, **kw)


def sac_batch(batch_size: int, seed: int = 0) -> TensorDict:
    """What DiscreteSACLoss reads: observation, next observation, action, reward, done."""
    td = observation((batch_size,), seed=seed)
    td["next"] = observation((batch_size,), seed=seed + 1)
    gen = torch.Generator().manual_seed(seed)
    td[keys.ACTION] = torch.multinomial(td[keys.ACTION_MASK].float(), 1, generator=gen).squeeze(-1)
    td["next", keys.REWARD] = torch.randn(batch_size, 1, generator=gen)
    td["next", keys.DONE] = torch.zeros(batch_size, 1, dtype=torch.bool)
    td["next", keys.TERMINATED] = torch.zeros(batch_size, 1, dtype=torch.bool)
    return td
