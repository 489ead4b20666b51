r"""Residual gated graph convolution over the real edges of a :class:`GraphBatch`.

.. math::
    h_i' = W_1 h_i + \sum_{j \in \mathcal{N}(i)} \sigma(W_3 h_i + W_4 h_j) \odot W_2 h_j + b

with the semantics of :class:`torch_geometric.nn.ResGatedGraphConv` (message from each
neighbour ``j`` to ``i``, sum aggregation, biases on the key/query/value maps and one output
bias).

Why a custom kernel: with unfused tensor ops every step of the per-edge message (two row
gathers, add, sigmoid, product, scatter) writes an ``(E, D)`` tensor to memory and reads it
back, forward and backward, and on a CPU that memory traffic is the whole cost of the
encoder. The CPU path here fuses the message and its aggregation into one pass per target
node (and two in the backward pass), parallel over nodes, with no per-edge tensor at all.

It also uses :math:`\sigma(k_i + q_j) = 1 / (1 + e^{-k_i} e^{-q_j})`: the exponentials are
computed once per *node* (``T x D``) instead of once per *edge* (``E x D``), and the per-edge
work is a multiply, an add and a division, which vectorise. Where a pre-activation is too
large for ``e^{-x}`` to be safe in float32 (``|x| > 40``), the kernel computes the sigmoid per
edge instead, so results are exact in every case.

Backends: ``"numba"`` (CPU, the fused kernel), ``"torch"`` (index_select / index_add, any
device), ``"auto"`` (numba for CPU tensors when numba imports, torch otherwise).
"""

from __future__ import annotations

import logging
from typing import Any

import torch
from torch import Tensor, nn
from torch.autograd.function import once_differentiable

from grate.modules.batching import GraphBatch

__all__ = ["ResGatedConv", "gated_aggregate", "numba_available"]

log = logging.getLogger(__name__)

# |pre-activation| above which e^{-x} could overflow in the factorised gate (e^{40} e^{40}
# = 5.5e34 < float32 max 3.4e38).
_FACTOR_LIMIT = 40.0

_kernels: Any = None
_numba_error: Exception | None = None


def _load_kernels() -> Any:
    """Compile (or load from numba's cache) the fused kernels on first use."""
    global _kernels, _numba_error
    if _kernels is not None or _numba_error is not None:
        return _kernels
    try:
        from grate.modules import _gated_kernels

        _kernels = _gated_kernels
    except Exception as err:  # pragma: no cover - depends on the install
        _numba_error = err
        log.warning("numba kernels unavailable (%s); using the torch message passing", err)
    return _kernels


def numba_available() -> bool:
    """Whether the fused CPU kernels can be used."""
    return _load_kernels() is not None


def _sync_threads(kernels: Any) -> None:
    # Follow torch's intra-op thread count so ``torch.set_num_threads`` governs both.
    kernels.set_threads(torch.get_num_threads())


class _FusedGatedAggregate(torch.autograd.Function):
    """``out_i = sum_j sigmoid(k_i + q_j) * v_j`` over CSR edges, fused (numba, CPU)."""

    @staticmethod
    def forward(k: Tensor, q: Tensor, v: Tensor, graph: GraphBatch) -> Tensor:  # type: ignore[override]
        kernels = _load_kernels()
        _sync_threads(kernels)
        k, q, v = k.contiguous(), q.contiguous(), v.contiguous()
        out = torch.empty_like(k)
        ptr, src = _csr_arrays(graph)
        if _factor_safe(k, q):
            kernels.forward_factored(
                _np(torch.exp(-k)), _np(torch.exp(-q)), _np(v), ptr, src, _np(out)
            )
        else:
            kernels.forward_exact(_np(k), _np(q), _np(v), ptr, src, _np(out))
        return out

    @staticmethod
    def setup_context(ctx: Any, inputs: tuple, output: Tensor) -> None:
        k, q, v, graph = inputs
        ctx.save_for_backward(k, q, v)
        ctx.graph = graph

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, grad_out: Tensor) -> tuple:  # type: ignore[override]
        k, q, v = (x.contiguous() for x in ctx.saved_tensors)
        graph: GraphBatch = ctx.graph
        kernels = _load_kernels()
        _sync_threads(kernels)
        grad_out = grad_out.contiguous()
        ptr, src = _csr_arrays(graph)
        tptr, tdst = _tcsr_arrays(graph)
        dk, dq, dv = torch.empty_like(k), torch.empty_like(q), torch.empty_like(v)
        args = (_np(v), _np(grad_out), ptr, src, tptr, tdst, _np(dk), _np(dq), _np(dv))
        if _factor_safe(k, q):
            kernels.backward_factored(_np(torch.exp(-k)), _np(torch.exp(-q)), *args)
        else:
            kernels.backward_exact(_np(k), _np(q), *args)
        return dk, dq, dv, None

    @staticmethod
    def vmap(info: Any, in_dims: tuple, k: Tensor, q: Tensor, v: Tensor, graph: GraphBatch) -> tuple:
        # The message is channel-wise, so a vmapped batch of parameter sets (e.g. twin
        # critics) is the same computation with more channels: fold the vmap dim into the
        # channel dim, run once, unfold.
        size = info.batch_size

        def fold(x: Tensor, dim: int | None) -> Tensor:
            x = x.unsqueeze(0).expand(size, *x.shape) if dim is None else x.movedim(dim, 0)
            return x.permute(1, 0, 2).reshape(x.shape[1], size * x.shape[2])

        kd, qd, vd = in_dims[:3]
        out = _FusedGatedAggregate.apply(fold(k, kd), fold(q, qd), fold(v, vd), graph)
        return out.view(out.shape[0], size, out.shape[1] // size).permute(1, 0, 2), 0


def _np(x: Tensor) -> Any:
    return x.detach().numpy()


def _factor_safe(k: Tensor, q: Tensor) -> bool:
    return bool(k.abs().max() <= _FACTOR_LIMIT) and bool(q.abs().max() <= _FACTOR_LIMIT)


def _csr_arrays(graph: GraphBatch) -> tuple:
    cache = graph._cache
    if "csr_np" not in cache:
        cache["csr_np"] = (
            graph.ptr.to(torch.int64).numpy(),
            graph.src.to(torch.int32).numpy(),
        )
    return cache["csr_np"]


def _tcsr_arrays(graph: GraphBatch) -> tuple:
    cache = graph._cache
    if "tcsr_np" not in cache:
        tptr, tdst = graph.transposed_csr()
        cache["tcsr_np"] = (tptr.to(torch.int64).numpy(), tdst.to(torch.int32).numpy())
    return cache["tcsr_np"]


def _torch_gated_aggregate(k: Tensor, q: Tensor, v: Tensor, graph: GraphBatch) -> Tensor:
    # Shapes: k, q, v (T, D); src, dst (E,) -> (T, D).
    src, dst = graph.src, graph.dst
    msg = torch.sigmoid(k.index_select(-2, dst) + q.index_select(-2, src)) * v.index_select(-2, src)
    return torch.zeros_like(k).index_add(-2, dst, msg)


def gated_aggregate(k: Tensor, q: Tensor, v: Tensor, graph: GraphBatch, backend: str = "auto") -> Tensor:
    r"""Gated sum of neighbour messages, :math:`\sum_{j \in N(i)} \sigma(k_i + q_j) \odot v_j`.

    Args:
        k: target-side gate term ``W_3 h``.
        q: source-side gate term ``W_4 h``.
        v: source-side value ``W_2 h``.
        graph: the batch's edges.
        backend: ``"auto"``, ``"numba"`` or ``"torch"`` (see the module docstring).

    **Shapes:** ``k, q, v`` ``(T, D)`` -> ``(T, D)``.
    """
    if backend not in ("auto", "numba", "torch"):
        raise ValueError(f"backend must be 'auto', 'numba' or 'torch', got {backend!r}")
    use_numba = backend == "numba" or (
        backend == "auto" and k.device.type == "cpu" and k.dtype in (torch.float32, torch.float64)
    )
    if use_numba and numba_available():
        return _FusedGatedAggregate.apply(k, q, v, graph)
    if backend == "numba":
        raise RuntimeError(f"backend='numba' requested but numba kernels failed to load: {_numba_error}")
    return _torch_gated_aggregate(k, q, v, graph)


class ResGatedConv(nn.Module):
    r"""Residual gated graph convolution (Bresson & Laurent), PyG semantics.

    .. math::
        h_i' = W_1 h_i + \sum_{j \in \mathcal{N}(i)} \sigma(W_3 h_i + W_4 h_j) \odot W_2 h_j + b

    The four maps are one fused ``Linear(D, 4 D)`` (one matmul instead of four); its output
    blocks are ``[W_3 (key), W_4 (query), W_2 (value), W_1 (skip)]`` and its bias holds the
    key, query and value biases and the output bias ``b``.

    Args:
        channels: feature size ``D`` (input and output).
        backend: message-passing backend, see :func:`gated_aggregate`.

    **Shapes:** node features ``(T, D)`` and a :class:`GraphBatch` over ``T`` nodes ->
    ``(T, D)``.
    """

    def __init__(self, channels: int, *, backend: str = "auto") -> None:
        super().__init__()
        self.channels = channels
        self.backend = backend
        self.lin = nn.Linear(channels, 4 * channels)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Each block initialised like its own ``Linear(D, D)``; the output bias starts at 0."""
        d = self.channels
        bound = 1.0 / d**0.5
        nn.init.uniform_(self.lin.weight, -bound, bound)
        nn.init.uniform_(self.lin.bias, -bound, bound)
        with torch.no_grad():
            self.lin.bias[3 * d :].zero_()

    def forward(self, x: Tensor, graph: GraphBatch) -> Tensor:
        k, q, v, skip = self.lin(x).chunk(4, dim=-1)
        return skip + gated_aggregate(k, q, v, graph, self.backend)

    @torch.no_grad()
    def load_pyg(self, conv: nn.Module) -> ResGatedConv:
        """Copy the weights of a ``torch_geometric.nn.ResGatedGraphConv(D, D)``."""
        d = self.channels
        w = torch.cat(
            [conv.lin_key.weight, conv.lin_query.weight, conv.lin_value.weight, conv.lin_skip.weight]
        )
        b = torch.cat(
            [
                conv.lin_key.bias,
                conv.lin_query.bias,
                conv.lin_value.bias,
                conv.bias if conv.bias is not None else torch.zeros(d),
            ]
        )
        self.lin.weight.copy_(w)
        self.lin.bias.copy_(b)
        return self

    def extra_repr(self) -> str:
        return f"{self.channels}, {self.channels}, backend={self.backend!r}"
