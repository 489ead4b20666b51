"""GraphBatch: packing, edges and attention groups agree with the padded observation."""

from __future__ import annotations

import torch

from grate import keys
from grate.modules import GraphBatch

from tests.modules.helpers import observation


def _graph(td, group_size=3):
    return GraphBatch.from_padded(
        td[keys.NEIGHBOURS],
        td[keys.EDGE_MASK],
        td[keys.CURRENT_NODE],
        td[keys.NODE_COUNT],
        td[keys.ACTION_MASK],
        group_size=group_size,
    )


def test_synthetic_observation_layout():
    td = observation((8,), seed=3)
    count = td[keys.NODE_COUNT].squeeze(-1)
    n = td[keys.NODE_FEATURES].shape[-2]
    assert torch.equal(td[keys.NODE_MASK], torch.arange(n) < count.unsqueeze(-1))
    emask, nbrs = td[keys.EDGE_MASK], td[keys.NEIGHBOURS].long()
    own = torch.arange(n).view(1, n, 1).expand_as(nbrs)
    assert torch.equal(nbrs[~emask], own[~emask])  # padded slots hold the own index
    assert not emask[~td[keys.NODE_MASK]].any()  # padded nodes have no edges
    for b in range(8):  # symmetric adjacency
        adj = torch.zeros(n, n, dtype=torch.bool)
        adj[own[b][emask[b]], nbrs[b][emask[b]]] = True
        assert torch.equal(adj, adj.T)
    cur = td[keys.CURRENT_NODE].squeeze(-1)
    assert torch.equal(td[keys.ACTION_MASK], emask[torch.arange(8), cur])
    assert td[keys.ACTION_MASK].any(-1).all()
    feats = td[keys.NODE_FEATURES]
    assert torch.equal(feats[torch.arange(8), cur, :2], torch.zeros(8, 2))  # robot-centred
    assert torch.equal(feats[..., 4].sum(-1), torch.ones(8))  # one current-node flag
    assert (feats[..., 2:4] >= 0).all() and (feats[..., 2:4] <= 1).all()


def test_packing_and_edges_match_padded_layout():
    td = observation((5,), seed=1)
    g = _graph(td)
    count = td[keys.NODE_COUNT].squeeze(-1)
    assert g.num_real == int(count.sum()) and g.num_nodes == int(count.max())
    feats = td[keys.NODE_FEATURES]
    packed = g.pack(feats)
    assert torch.equal(g.unpack(packed), feats[:, : g.num_nodes] * td[keys.NODE_MASK][:, : g.num_nodes, None])
    # Every real edge appears exactly once, in packed indices, sorted by target.
    assert g.num_edges == int(td[keys.EDGE_MASK].sum())
    assert torch.all(g.dst[1:] >= g.dst[:-1])
    assert torch.equal(g.ptr[1:] - g.ptr[:-1], g.edge_mask.sum(1))
    expected = set()
    for b in range(5):
        off = int(g.node_offset[b])
        e = td[keys.EDGE_MASK][b].nonzero()
        for i, s in e.tolist():
            expected.add((int(td[keys.NEIGHBOURS][b, i, s]) + off, i + off))
    assert set(zip(g.src.tolist(), g.dst.tolist())) == expected
    # Transposed CSR lists the same edges grouped by source.
    tptr, tdst = g.transposed_csr()
    pairs = {(j, int(tdst[e])) for j in range(g.num_real) for e in range(int(tptr[j]), int(tptr[j + 1]))}
    assert pairs == expected


def test_attention_groups_cover_every_node_once():
    td = observation((7,), seed=2)
    g = _graph(td, group_size=3)
    assert [gr.graphs.numel() for gr in g.groups] == [3, 3, 1]
    assert sorted(torch.cat([gr.graphs for gr in g.groups]).tolist()) == list(range(7))
    rows = g.gather_index[g.scatter_index]  # the padded row of every packed node points back to it
    assert torch.equal(rows, torch.arange(g.num_real))
    # groups pad only to their own largest graph
    for gr in g.groups:
        assert gr.num_nodes == int(g.node_count[gr.graphs].max())

