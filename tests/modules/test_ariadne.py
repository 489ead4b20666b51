"""ARiADNE-style encoder: the sparse neighbour attention equals the masked dense form."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from grate import keys
from grate.modules import GraphBatch, NeighbourAttention, load_policy, make_actor, model_config
from grate.modules.ariadne import ATTENTION_BACKENDS
from grate.testing import MaskedDenseNeighbourAttention, synthetic_observation, use_masked_dense_attention

from tests.modules.helpers import K, TINY_CONFIGS, observation

DATA = Path(__file__).resolve().parent / "data"
BACKENDS = [b for b in ATTENTION_BACKENDS if b != "auto"]


def _graph(td, group_size=3):
    return GraphBatch.from_padded(
        td[keys.NEIGHBOURS], td[keys.EDGE_MASK], td[keys.CURRENT_NODE], td[keys.NODE_COUNT],
        td[keys.ACTION_MASK], group_size=group_size,
    )


def _random_graphs(seed: int, batch: int = 5) -> tuple[torch.Tensor, GraphBatch]:
    """Random node counts (2-60, padded to 72), random edge drops: many nodes with fewer than
    K neighbours, some with none."""
    gen = torch.Generator().manual_seed(seed)
    td = observation((batch,), seed=seed, node_count=(2, 60))
    drop = torch.rand(td[keys.EDGE_MASK].shape, generator=gen) < 0.3
    td[keys.EDGE_MASK] = td[keys.EDGE_MASK] & ~drop
    return td, _graph(td)


def _pair(embed_dim, num_heads, backend, seed=0):
    torch.manual_seed(seed)
    sparse = NeighbourAttention(embed_dim, num_heads, backend=backend).double()
    dense = MaskedDenseNeighbourAttention(embed_dim, num_heads).double()
    dense.load_state_dict(sparse.state_dict())
    return sparse, dense


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("embed_dim, num_heads", [(8, 1), (16, 4)])
def test_sparse_equals_masked_dense(backend, seed, embed_dim, num_heads):
    td, graph = _random_graphs(seed)
    sparse, dense = _pair(embed_dim, num_heads, backend, seed)
    x = torch.randn(graph.num_real, embed_dim, dtype=torch.float64, requires_grad=True)
    out_s, out_d = sparse(x, graph), dense(x, graph)
    torch.testing.assert_close(out_s, out_d, atol=1e-5, rtol=0)
    # Gradients of the input and of every parameter agree as well.
    g = torch.randn_like(out_s)
    grads_s = torch.autograd.grad(out_s, [x, *sparse.parameters()], g)
    grads_d = torch.autograd.grad(out_d, [x, *dense.parameters()], g)
    for a, b in zip(grads_s, grads_d):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=0)


@pytest.mark.parametrize("backend", BACKENDS)
def test_float32_matches_dense(backend):
    _, graph = _random_graphs(3, batch=4)
    torch.manual_seed(3)
    sparse = NeighbourAttention(16, 2, backend=backend)
    dense = MaskedDenseNeighbourAttention(16, 2)
    dense.load_state_dict(sparse.state_dict())
    x = torch.randn(graph.num_real, 16)
    torch.testing.assert_close(sparse(x, graph), dense(x, graph), atol=1e-5, rtol=0)


def test_neighbour_keys_are_each_node_and_its_distinct_neighbours():
    td, graph = _random_graphs(4)
    # Repeated neighbours and a node listed as its own neighbour: still one key each.
    nbrs, emask = td[keys.NEIGHBOURS].clone(), td[keys.EDGE_MASK].clone()
    nbrs[0, 0, 1] = nbrs[0, 0, 0]
    emask[0, 0, :2] = True
    nbrs[1, 1, 3], emask[1, 1, 3] = 1, True
    td[keys.NEIGHBOURS], td[keys.EDGE_MASK] = nbrs, emask
    graph = _graph(td)
    index, valid = graph.neighbour_keys()
    assert index.shape[1] <= K + 1 and valid[:, 0].all()
    table = torch.where(graph.edge_mask, graph.neighbours, torch.arange(graph.num_real).unsqueeze(1))
    for i in range(graph.num_real):
        expected = sorted({i, *table[i].tolist()})
        assert index[i][valid[i]].tolist() == expected
        assert (index[i][~valid[i]] == i).all()
    # The numba kernels' key lists are the same lists, in the same order, as CSR.
    from grate.modules.ariadne import _key_csr_arrays

    kptr, ksrc = _key_csr_arrays(graph)
    assert kptr.tolist() == [0, *valid.sum(1).cumsum(0).tolist()]
    assert ksrc.tolist() == index[valid].tolist()


@pytest.mark.parametrize("backend", BACKENDS)
def test_duplicate_slots_match_dense(backend):
    td, _ = _random_graphs(5)
    td[keys.NEIGHBOURS][0, 0, 1] = td[keys.NEIGHBOURS][0, 0, 0]
    td[keys.EDGE_MASK][0, 0, :2] = True
    td[keys.NEIGHBOURS][2, 1, 3], td[keys.EDGE_MASK][2, 1, 3] = 1, True
    graph = _graph(td)
    sparse, dense = _pair(8, 2, backend)
    x = torch.randn(graph.num_real, 8, dtype=torch.float64)
    torch.testing.assert_close(sparse(x, graph), dense(x, graph), atol=1e-5, rtol=0)


@pytest.mark.parametrize("backend", BACKENDS)
def test_twin_critics_under_vmap_match_a_loop(backend):
    """DiscreteSACLoss evaluates stacked critic copies with torch.vmap."""
    _, graph = _random_graphs(6, batch=3)
    torch.manual_seed(6)
    layers = [NeighbourAttention(8, 2, backend=backend).double() for _ in range(2)]
    params = {k: torch.stack([m.state_dict()[k] for m in layers]).requires_grad_() for k in layers[0].state_dict()}
    x = torch.randn(graph.num_real, 8, dtype=torch.float64)

    def run(p):
        return torch.func.functional_call(layers[0], p, (x, graph))

    out = torch.vmap(run)(params)
    for i, layer in enumerate(layers):
        torch.testing.assert_close(out[i], layer(x, graph), atol=1e-10, rtol=0)
    (grad,) = torch.autograd.grad(out.square().sum(), [params["qkv.weight"]])
    for i, layer in enumerate(layers):
        (ref,) = torch.autograd.grad(layer(x, graph).square().sum(), [layer.qkv.weight])
        torch.testing.assert_close(grad[i], ref, atol=1e-8, rtol=0)


def test_actor_with_sparse_attention_equals_masked_dense_actor():
    cfg = TINY_CONFIGS["ariadne"]
    torch.manual_seed(7)
    actor = make_actor(cfg)
    dense = use_masked_dense_attention(make_actor(cfg))
    dense.load_state_dict(actor.state_dict())
    assert any(isinstance(m, MaskedDenseNeighbourAttention) for m in dense.modules())
    td = observation((6,), seed=7)
    torch.testing.assert_close(actor(td.clone())[keys.LOGITS], dense(td.clone())[keys.LOGITS], atol=1e-5, rtol=0)


def test_policy_file_of_the_dense_encoder_still_loads():
    """``ariadne_dense_tiny.pt``: a tiny ARiADNE actor exported while the encoder masked a
    dense attention, with the logits it gave on seeded synthetic observations."""
    path = DATA / "ariadne_dense_tiny.pt"
    meta = torch.load(path, weights_only=False)["metadata"]
    actor = load_policy(path, greedy=False)
    td = synthetic_observation(
        (meta["observation_batch"],), num_slots=K, max_nodes=meta["max_nodes"],
        node_count=tuple(meta["node_count"]), seed=meta["observation_seed"],
    )
    with torch.no_grad():
        logits = actor(td)[keys.LOGITS]
    torch.testing.assert_close(logits, meta["logits"], atol=1e-4, rtol=0)


def test_backend_is_validated():
    with pytest.raises(ValueError, match="gnn_backend"):
        model_config("ariadne_cpu", gnn_backend="pyg")
    with pytest.raises(ValueError, match="backend"):
        NeighbourAttention(8, 2, backend="dense")
    assert model_config("ariadne_cpu").make_encoder().attns[0].backend == "auto"
