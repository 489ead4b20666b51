"""Building blocks that stay efficient under :func:`torch.vmap` over stacked parameters.

Benchmark-only path: :class:`~torchrl.objectives.DiscreteSACLoss` with
``deactivate_vmap=False`` evaluates its twin critics (and their target copies) with
``torch.vmap`` over stacked parameter sets. The trainer always runs the critic copies in a
loop (faster on CPU, where attention has no vmap batching rule); the vmapped update is what
``benchmarks/policy_speed.py`` measures by default, and what the rules here (and
``_FusedResGated.vmap`` in :mod:`grate.modules.resgated`) keep correct and fast. Two of torch's generic batching
rules are costly on the critics' hot path: a row gather (``index_select``) expands its index
to the full output shape, and a layer with vmapped weights applied to an unvmapped input
leaves the vmapped dim inside the result, so every later op works on a strided layout. The
autograd functions here give those two cases direct rules; outside vmap they are the plain
ops. (Measured on the critic's vmapped forward + backward at batch 64: -8 %.)
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor
from torch._C._functorch import is_functorch_wrapped_tensor
from torch.autograd.function import once_differentiable

__all__ = ["apply_function", "gather_rows", "vmap_batch_first"]


def apply_function(function: type[torch.autograd.Function], *args: Any) -> Any:
    """``function.apply(*args)``, or ``function.forward(*args)`` when neither autograd nor a
    functorch transform (vmap) takes part in the call, as in a decision under ``no_grad``.

    ``apply`` binds its arguments through :func:`inspect.signature` on every call of a
    function with ``setup_context``; at ~0.3 ms a call that was a fifth of an ARiADNE-style
    decision (12 calls), for no work: without gradients or vmap, ``apply`` returns exactly
    what ``forward`` computes.
    """
    tensors = [a for a in args if isinstance(a, Tensor)]
    if any(is_functorch_wrapped_tensor(t) for t in tensors) or (
        torch.is_grad_enabled() and any(t.requires_grad for t in tensors)
    ):
        return function.apply(*args)
    return function.forward(*args)


class _GatherRows(torch.autograd.Function):
    """``x[index]`` for a 2-D ``x``, with a vmap rule that stays a single row gather."""

    @staticmethod
    def forward(x: Tensor, index: Tensor) -> Tensor:  # type: ignore[override]
        return x.index_select(0, index)

    @staticmethod
    def setup_context(ctx, inputs, output) -> None:
        x, index = inputs
        ctx.save_for_backward(index)
        ctx.rows = x.shape[0]

    @staticmethod
    @once_differentiable
    def backward(ctx, grad: Tensor):  # type: ignore[override]
        (index,) = ctx.saved_tensors
        out = grad.new_zeros(ctx.rows, *grad.shape[1:])
        return out.index_add_(0, index, grad), None

    @staticmethod
    def vmap(info, in_dims, x: Tensor, index: Tensor):
        # The built-in rule for index_select under vmap expands the index to the full output
        # shape and gathers; stacking the vmapped copies as rows of one matrix keeps it one
        # contiguous row gather (and one index_add backward).
        x_dim, index_dim = in_dims
        if index_dim is not None or x_dim is None:
            index = index if index_dim is None else index.movedim(index_dim, 0)
            x = x if x_dim is None else x.movedim(x_dim, 0)
            if x_dim is None:
                return _GatherRows.apply(x, index.reshape(-1)).view(*index.shape, *x.shape[1:]), 0
            return torch.stack([_GatherRows.apply(x[i], index[i]) for i in range(info.batch_size)]), 0
        x = x.movedim(x_dim, 0)
        size, rows = x.shape[0], x.shape[1]
        offsets = torch.arange(size, device=index.device).unsqueeze(1) * rows
        flat = _GatherRows.apply(x.reshape(size * rows, *x.shape[2:]), (index.unsqueeze(0) + offsets).reshape(-1))
        return flat.view(size, index.numel(), *x.shape[2:]), 0


def gather_rows(x: Tensor, index: Tensor) -> Tensor:
    """Rows ``x[index]`` of a ``(T, C)`` tensor for a 1-D ``index``.

    Same as ``x.index_select(0, index)``, but under :func:`torch.vmap` (twin critics) it
    gathers from the stacked copies at once instead of expanding the index per channel.

    **Shapes:** ``(T, C)``, ``(R,)`` -> ``(R, C)``.
    """
    return apply_function(_GatherRows, x, index)


class _BatchFirst(torch.autograd.Function):
    """Identity; under vmap it makes the vmapped dim the leading, contiguous one."""

    @staticmethod
    def forward(x: Tensor) -> Tensor:  # type: ignore[override]
        return x.view_as(x)

    @staticmethod
    def setup_context(ctx, inputs, output) -> None:
        pass

    @staticmethod
    def backward(ctx, grad: Tensor) -> Tensor:  # type: ignore[override]
        return grad

    @staticmethod
    def vmap(info, in_dims, x: Tensor):
        (dim,) = in_dims
        if dim is None:
            return x, None
        return x.movedim(dim, 0).contiguous(), 0


def vmap_batch_first(x: Tensor) -> Tensor:
    """Identity that, under :func:`torch.vmap`, stores the vmapped dim first and contiguous.

    A layer with vmapped weights applied to an unvmapped input (the first projection of a
    critic evaluated for stacked parameter sets) produces the vmapped dim *inside* the
    tensor, ``(T, V, D)``; every later op would then work on that strided layout and copy.
    One copy here gives every later op the ``(V, T, D)`` layout.
    """
    return apply_function(_BatchFirst, x)
