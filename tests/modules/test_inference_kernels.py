"""Decisions' one-call kernels: the result of the modules' own ops, and packed parameters that
never go stale."""

from __future__ import annotations

import copy
import dataclasses
import pickle

import pytest
import torch

from grate import keys
from grate.modules import GraphBatch, make_actor, numba_available
from grate.modules.actor_critic import GraphNet
from grate.modules.ariadne import AriadneEncoder
from grate.modules.graph_transformer import GraphTransformerEncoder
from grate.modules.pointer import MLP
from grate.testing import use_masked_dense_attention

from tests.modules.helpers import TINY_CONFIGS, observation

pytestmark = pytest.mark.skipif(not numba_available(), reason="the kernels need numba")


def _net(config, seed=0) -> GraphNet:
    torch.manual_seed(seed)
    net = next(m for m in make_actor(config).modules() if isinstance(m, GraphNet))
    with torch.no_grad():  # away from the initialisation, so norms and biases matter
        for p in net.parameters():
            p.normal_(0.0, 0.3)
    return net


def _inputs(td):
    return [td[k] for k in keys.GRAPH_IN_KEYS]


def _encoder_inputs(seed=0, dtype=torch.float32):
    td = observation((1,), seed=seed)
    graph = GraphBatch.from_padded(
        td[keys.NEIGHBOURS], td[keys.EDGE_MASK], td[keys.CURRENT_NODE], td[keys.NODE_COUNT], td[keys.ACTION_MASK]
    )
    return graph.pack(td[keys.NODE_FEATURES]).to(dtype), graph


def _assert_kernel_matches_ops(module, *args, atol=1e-5):
    """The pass without gradients (the kernel) equals the autograd pass (the module's ops)."""
    with torch.no_grad():
        fast = module(*args)
        assert module._inference.prepare(module, args[0]) is not None, "the kernel did not run"
    ops = module(*args)
    assert ops.requires_grad
    torch.testing.assert_close(fast, ops.detach(), atol=atol, rtol=0)


@pytest.mark.parametrize("name", ["ariadne", "grate"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_decision_equals_the_autograd_pass(name, seed):
    net = _net(TINY_CONFIGS[name], seed)
    td = observation((1,), seed=seed)
    with torch.no_grad():
        fast = net(*_inputs(td))
    assert net.decoder._inference._packed is not None and net.encoder._inference._packed is not None
    ops = net(*_inputs(td)).detach()
    valid = td[keys.ACTION_MASK]
    torch.testing.assert_close(fast[valid], ops[valid], atol=1e-5, rtol=0)
    assert torch.equal(fast[~valid], ops[~valid])  # masked slots: exactly neg_inf


@pytest.mark.parametrize("num_heads, dtype", [(1, torch.float32), (4, torch.float64)])
def test_the_encoder_kernel_with_heads_and_dtypes(num_heads, dtype):
    torch.manual_seed(1)
    encoder = AriadneEncoder(6, 16, num_heads, 3, mlp_ratio=2.0).to(dtype)
    _assert_kernel_matches_ops(encoder, *_encoder_inputs(1, dtype), atol=1e-5 if dtype == torch.float32 else 1e-10)


def test_the_graph_transformer_kernel_with_large_gate_pre_activations():
    """Pre-activations beyond 40 (where the factored gate could overflow): gates per edge."""
    torch.manual_seed(5)
    encoder = GraphTransformerEncoder(6, 16, 2, 2)
    x, graph = _encoder_inputs(5)
    _assert_kernel_matches_ops(encoder, x, graph)
    with torch.no_grad():
        for layer in encoder.layers:
            for conv in layer.gnns:
                conv.lin.weight.mul_(200.0)
    _assert_kernel_matches_ops(encoder, x, graph, atol=1e-4)


def test_packed_parameters_follow_every_change():
    torch.manual_seed(2)
    encoder = AriadneEncoder(6, 16, 2, 2, mlp_ratio=2.0)
    x, graph = _encoder_inputs(2)
    _assert_kernel_matches_ops(encoder, x, graph)
    # An optimiser step (in place).
    optimiser = torch.optim.Adam(encoder.parameters(), lr=0.1)
    encoder(x, graph).square().sum().backward()
    optimiser.step()
    _assert_kernel_matches_ops(encoder, x, graph)
    # Another module's weights, a parameter replaced, a layer replaced.
    encoder.load_state_dict(AriadneEncoder(6, 16, 2, 2, mlp_ratio=2.0).state_dict())
    _assert_kernel_matches_ops(encoder, x, graph)
    encoder.attns[0].qkv.weight = torch.nn.Parameter(torch.randn_like(encoder.attns[0].qkv.weight))
    _assert_kernel_matches_ops(encoder, x, graph)
    encoder.mlps[1] = MLP(16, 32)
    _assert_kernel_matches_ops(encoder, x, graph)
    # A dtype conversion (parameters' data swapped in place of the old).
    encoder.double()
    _assert_kernel_matches_ops(encoder, x.double(), graph, atol=1e-10)


def test_layers_of_another_kind_and_the_torch_backend_run_their_own_ops():
    actor = make_actor(TINY_CONFIGS["ariadne"])
    dense = use_masked_dense_attention(copy.deepcopy(actor))
    td = observation((1,), seed=3)
    with torch.no_grad():
        encoder = next(m for m in dense.modules() if isinstance(m, AriadneEncoder))
        x, _ = _encoder_inputs(3)
        assert encoder._inference.prepare(encoder, x) is None  # the masked dense reference
        torch.testing.assert_close(dense(td.clone())[keys.LOGITS], actor(td.clone())[keys.LOGITS], atol=1e-5, rtol=0)
    torch_backend = AriadneEncoder(6, 16, 2, 2, backend="torch")
    with torch.no_grad():
        assert torch_backend._inference.prepare(torch_backend, x, torch_backend.backend) is None
    assert torch_backend._inference.prepare(torch_backend, x.requires_grad_()) is None  # gradients wanted


def test_copies_and_pickles_of_a_used_network_decide_alike():
    net = _net(TINY_CONFIGS["ariadne"], 4)
    td = observation((1,), seed=4)
    with torch.no_grad():
        logits = net(*_inputs(td))
        state = pickle.dumps(net)
        assert b"_packed" in state and pickle.loads(state).encoder._inference._packed is None
        for other in (copy.deepcopy(net), pickle.loads(state)):
            torch.testing.assert_close(other(*_inputs(td)), logits, atol=0, rtol=0)


@pytest.mark.parametrize("seed", range(4))
def test_one_graph_is_indexed_as_in_a_batch(seed):
    """``from_padded`` on one CPU graph (numpy) gives every field of the batch path (torch)."""
    td = observation((1,), seed=seed)
    args = [td[keys.NEIGHBOURS], td[keys.EDGE_MASK], td[keys.CURRENT_NODE], td[keys.NODE_COUNT], td[keys.ACTION_MASK]]
    if seed == 3:  # a placeholder: nothing real, indices out of range
        args = [args[0].clone().fill_(-1), args[1], args[2] + 999, args[3] * 0, args[4]]
    one, batch = GraphBatch.from_padded(*args), GraphBatch._from_batch(*args, group_size=16)
    for field in dataclasses.fields(GraphBatch):
        a, b = getattr(one, field.name), getattr(batch, field.name)
        if field.name == "groups":
            assert len(a) == len(b) == 1
            a, b = dataclasses.astuple(a[0]), dataclasses.astuple(b[0])
        elif field.name == "_cache":
            continue
        else:
            a, b = (a,), (b,)
        for u, v in zip(a, b):
            if isinstance(u, torch.Tensor):
                assert u.dtype == v.dtype and torch.equal(u, v), field.name
            else:
                assert u == v, field.name


@pytest.mark.parametrize("name", ["ariadne", "grate"])
def test_the_kernels_run_blas_on_one_thread_and_restore_its_threads(name, monkeypatch):
    from threadpoolctl import threadpool_info, threadpool_limits

    from grate.modules import _inference_kernels

    def blas_threads() -> list[int]:
        return [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]

    seen = []
    for kernel in ("ariadne_inference", "norm_linear", "pointer_inference"):
        original = getattr(_inference_kernels, kernel)

        def spy(*args, _original=original):
            seen.append(blas_threads())
            return _original(*args)

        monkeypatch.setattr(_inference_kernels, kernel, spy)
    net = _net(TINY_CONFIGS[name])
    td = observation((1,), seed=0)
    with threadpool_limits(limits=2, user_api="blas"), torch.no_grad():
        before = blas_threads()
        assert before and set(before) == {2}
        net(*_inputs(td))
        after = blas_threads()
    assert seen and all(counts and set(counts) == {1} for counts in seen)
    assert after == before
