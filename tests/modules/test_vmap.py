"""The vmap-friendly building blocks equal the plain ops, with and without vmap."""

from __future__ import annotations

import torch

from grate.modules import gather_rows, vmap_batch_first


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
