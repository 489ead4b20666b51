"""The vmap-friendly building blocks equal the plain ops, with and without vmap."""

from __future__ import annotations

import torch

from grate.modules import gather_rows, vmap_batch_first
from grate.modules.vmap import apply_function


def test_gather_rows_matches_index_select_under_vmap():
    x = torch.randn(3, 10, 4, requires_grad=True)
    idx = torch.tensor([0, 9, 3, 3, 7])
    out = torch.vmap(lambda t: gather_rows(t, idx))(x)
    ref = torch.stack([x[i].index_select(0, idx) for i in range(3)])
    assert torch.equal(out, ref)
    go = torch.randn_like(ref)
    (g,) = torch.autograd.grad(out, x, go)
    (r,) = torch.autograd.grad(ref, x, go)
    torch.testing.assert_close(g, r)
    y = torch.randn(10, 4)  # unvmapped rows, vmapped index
    idx2 = torch.randint(0, 10, (3, 5))
    assert torch.equal(torch.vmap(lambda i: gather_rows(y, i))(idx2), y[idx2])


def test_vmap_batch_first_is_identity():
    x = torch.randn(5, 3, requires_grad=True)
    assert torch.equal(vmap_batch_first(x), x)
    w = torch.randn(2, 4, 3)
    out = torch.vmap(lambda w: vmap_batch_first(x @ w.T), in_dims=0)(w)
    torch.testing.assert_close(out, torch.stack([x @ w[i].T for i in range(2)]))
    out.sum().backward()
    torch.testing.assert_close(x.grad, w.sum(0).sum(0).expand(5, 3))


class _Double(torch.autograd.Function):
    calls: list[str] = []

    @staticmethod
    def forward(x):
        _Double.calls.append("forward")
        return 2 * x

    @staticmethod
    def setup_context(ctx, inputs, output):
        _Double.calls.append("setup_context")

    @staticmethod
    def backward(ctx, grad):
        return 2 * grad

    @staticmethod
    def vmap(info, in_dims, x):
        _Double.calls.append("vmap")
        return 2 * x, in_dims[0]


def test_apply_function_skips_autograd_only_where_nothing_needs_it():
    x = torch.randn(4, 3)
    for requires_grad, grad_enabled, vmapped, via_apply in [
        (False, True, False, False),   # no tensor needs a gradient
        (True, False, False, False),   # under no_grad
        (True, True, False, True),     # training: autograd records the call
        (False, False, True, True),    # vmap needs the function's rule even without gradients
    ]:
        _Double.calls.clear()
        t = x.clone().requires_grad_(requires_grad)
        with torch.set_grad_enabled(grad_enabled):
            out = torch.vmap(lambda r: apply_function(_Double, r))(t) if vmapped else apply_function(_Double, t)
        torch.testing.assert_close(out, 2 * x)
        assert ("setup_context" in _Double.calls or "vmap" in _Double.calls) == via_apply
        assert out.requires_grad == (requires_grad and grad_enabled)
