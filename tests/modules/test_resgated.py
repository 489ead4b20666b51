"""ResGatedConv matches torch_geometric's ResGatedGraphConv on the same weights."""

from __future__ import annotations

import pytest
import torch
from torch.func import functional_call, stack_module_state
from torch_geometric.nn import ResGatedGraphConv

from grate import keys
from grate.modules import GraphBatch, ResGatedConv, numba_available

from tests.modules.helpers import load_pyg_weights, observation

BACKENDS = ["torch", "pyg"] + (["numba"] if numba_available() else [])


@pytest.fixture(scope="module")
def graph():
    td = observation((4,), seed=5)
    g = GraphBatch.from_padded(
        td[keys.NEIGHBOURS], td[keys.EDGE_MASK], td[keys.CURRENT_NODE], td[keys.NODE_COUNT], td[keys.ACTION_MASK]
    )
    return g, g.pack(td[keys.NODE_FEATURES])


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("scale", [1.0, 60.0])  # 60: pre-activations beyond the factored range
def test_matches_pyg(graph, backend, scale):
    g, feats = graph
    torch.manual_seed(0)
    d = 24
    x = (torch.nn.Linear(feats.shape[-1], d)(feats).detach() * scale).requires_grad_()
    ref_conv = ResGatedGraphConv(d, d)
    with torch.no_grad():
        ref_conv.bias.uniform_(-0.5, 0.5)  # PyG starts it at zero; test it is mapped too
    conv = load_pyg_weights(ResGatedConv(d, backend=backend), ref_conv)
    ref = ref_conv(x, g.edge_index)
    out = conv(x, g)
    torch.testing.assert_close(out, ref, atol=1e-5, rtol=1e-5)
    grad_out = torch.randn_like(ref)
    ref_grads = torch.autograd.grad(ref, [x, *ref_conv.parameters()], grad_out)
    grads = torch.autograd.grad(out, [x, conv.lin.weight, conv.lin.bias], grad_out)
    torch.testing.assert_close(grads[0], ref_grads[0], atol=1e-5, rtol=1e-5)
    # weight gradient, block by block: [key, query, value, skip] and the biases
    named = dict(zip([n for n, _ in ref_conv.named_parameters()], ref_grads[1:]))
    w_ref = torch.cat([named["lin_key.weight"], named["lin_query.weight"], named["lin_value.weight"], named["lin_skip.weight"]])
    b_ref = torch.cat([named["lin_key.bias"], named["lin_query.bias"], named["lin_value.bias"], named["bias"]])
    # weight gradients sum over every node: compare relative to their magnitude
    tol = 1e-5 * float(w_ref.abs().max())
    torch.testing.assert_close(grads[1], w_ref, atol=tol, rtol=1e-5)
    torch.testing.assert_close(grads[2], b_ref, atol=tol, rtol=1e-5)


@pytest.mark.parametrize("backend", BACKENDS)
def test_output_is_skip_plus_the_message_sum(graph, backend):
    g, feats = graph
    torch.manual_seed(3)
    conv = ResGatedConv(8, backend=backend)
    x = torch.randn(g.num_real, 8)
    with torch.no_grad():
        k, q, v, ref = conv.lin(x).chunk(4, dim=-1)
        out = conv(x, g)
    ref = ref.clone()
    for s, t in zip(g.src.tolist(), g.dst.tolist()):
        ref[t] += torch.sigmoid(k[t] + q[s]) * v[s]
    assert torch.allclose(out, ref, atol=1e-5)


@pytest.mark.parametrize("backend", BACKENDS)
def test_vmap_over_parameter_sets(graph, backend):
    # DiscreteSACLoss evaluates its twin critics with torch.vmap over stacked parameters.
    g, feats = graph
    torch.manual_seed(1)
    convs = [ResGatedConv(8, backend=backend) for _ in range(3)]
    params, _ = stack_module_state(convs)
    x = torch.randn(g.num_real, 8, requires_grad=True)
    out = torch.vmap(lambda p, x: functional_call(convs[0], p, (x, g)), in_dims=(0, None))(params, x)
    ref = torch.stack([c(x, g) for c in convs])
    assert torch.allclose(out, ref, atol=1e-5)
    go = torch.randn_like(ref)
    gx, gw = torch.autograd.grad(out, [x, params["lin.weight"]], go)
    rx, *rw = torch.autograd.grad(ref, [x] + [c.lin.weight for c in convs], go)
    assert torch.allclose(gx, rx, atol=1e-4)
    assert torch.allclose(gw, torch.stack(rw), atol=1e-4)


@pytest.mark.parametrize("backend", BACKENDS)
def test_backends_agree_and_share_the_state_dict(graph, backend):
    g, feats = graph
    torch.manual_seed(2)
    a, b = ResGatedConv(16, backend="torch"), ResGatedConv(16, backend=backend)
    b.load_state_dict(a.state_dict())
    x = torch.randn(g.num_real, 16)
    assert torch.allclose(a(x, g), b(x, g), atol=1e-5)
