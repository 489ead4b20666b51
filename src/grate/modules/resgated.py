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
large for ``e^{-x}`` to be safe in float32 (``|x| > 40``), the layer falls back to the plain
per-edge computation for that call, so results are exact in every case.

Under :func:`torch.vmap` over stacked parameters (the twin critics of discrete SAC) the
parameter sets are folded into one kernel call (see ``_FusedResGated.vmap``).

Backends: ``"numba"`` (CPU, the fused kernel), ``"torch"`` (index_select / index_add, any
device), ``"auto"`` (numba for float CPU tensors when numba imports, torch otherwise).

Measured on one CPU thread, a batch of 64 graphs (13 k nodes, 200 k edges), one layer
forward + backward including its linear map: D = 32, PyG's ``ResGatedGraphConv`` 83 ms,
the unfused torch path 80 ms, the fused kernel 13 ms; D = 128: 501, 499 and 79 ms.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import torch
from torch import Tensor, nn
from torch.autograd.function import once_differentiable

from grate.modules.batching import GraphBatch

__all__ = ["ResGatedConv", "gated_aggregate", "numba_available"]

log = logging.getLogger(__name__)

# Range of e^{-x} in which the factorised gate is safe: |x| <= 40, so a product of two stays
# within float32 (e^{80} = 5.5e34 < 3.4e38, e^{-80} = 1.8e-35 > 1.2e-38).
_EXP_LO = math.exp(-40.0)
_EXP_HI = math.exp(40.0)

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


class _FusedResGated(torch.autograd.Function):
    """Fused ResGated output (numba, CPU) from the output of the fused linear map.

    Input ``p`` is ``(G, T, 4 D)``: rows ``[k | q | v | skip]`` for ``G`` parameter sets
    (``G > 1`` when vmapped over stacked parameters). Outputs
    ``y_i = skip_i + sum_j sigmoid(k_i + q_j) * v_j``, ``(G, T, D)``, and the gate terms
    ``exp(-[k | q])`` (not differentiable; kept for the backward pass).
    """

    @staticmethod
    def forward(p: Tensor, graph: GraphBatch) -> tuple[Tensor, Tensor]:  # type: ignore[override]
        p = p.detach().contiguous()
        groups, t, width = p.shape
        d = width // 4
        x = _gate_terms(p, d)
        if x is None:  # a pre-activation beyond +-40: exact per-edge sigmoid
            return _reference(p, graph, d), p.new_empty(0)
        kern = _load_kernels()
        out = p.new_empty(groups, t, d)
        ptr, src = _csr_arrays(graph)
        kern.run_parallel(
            "forward", t, torch.get_num_threads(), _flat(x), _flat(p), ptr, src, _flat(out), groups, t, d
        )
        return out, x

    @staticmethod
    def setup_context(ctx: Any, inputs: tuple, output: tuple) -> None:
        p, graph = inputs
        ctx.mark_non_differentiable(output[1])
        ctx.save_for_backward(p, output[1])
        ctx.graph = graph

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, grad_out: Tensor, _grad_x: Tensor | None) -> tuple:  # type: ignore[override]
        p, x = ctx.saved_tensors
        p = p.detach().contiguous()
        graph: GraphBatch = ctx.graph
        groups, t, width = p.shape
        d = width // 4
        go = grad_out.contiguous()
        if x.numel() == 0:  # exact path: differentiate the reference computation
            with torch.enable_grad():
                p_ = p.requires_grad_()
                (dp,) = torch.autograd.grad(_reference(p_, graph, d), p_, go)
            return dp, None
        kern = _load_kernels()
        ptr, src = _csr_arrays(graph)
        tptr, tdst = _tcsr_arrays(graph)
        dp = p.new_empty(p.shape)
        threads = torch.get_num_threads()
        xf, pf, gof, dpf = _flat(x), _flat(p), _flat(go), _flat(dp)
        kern.run_parallel("backward_targets", t, threads, xf, pf, gof, ptr, src, dpf, groups, t, d)
        kern.run_parallel("backward_sources", t, threads, xf, pf, gof, tptr, tdst, dpf, groups, t, d)
        return dp, None

    @staticmethod
    def vmap(info: Any, in_dims: tuple, p: Tensor, graph: GraphBatch) -> tuple:
        # Given the graph the layer is independent per parameter set, so a vmapped batch of
        # parameter sets (e.g. twin critics) is just more groups: merge the vmap dim into the
        # group dim (free when it is already the leading dim) and run once.
        size = info.batch_size
        dim = in_dims[0]
        p = p.unsqueeze(0).expand(size, *p.shape) if dim is None else p.movedim(dim, 0)
        g, t, width = p.shape[1:]
        out, x = _FusedResGated.apply(p.reshape(size * g, t, width), graph)
        out = out.view(size, g, t, -1)
        x = x.view(size, g, t, -1) if x.numel() else x.expand(size, 0)
        return (out, x), (0, 0)


def _flat(x: Tensor) -> Any:
    return x.detach().view(-1).numpy()


def _gate_terms(p: Tensor, d: int) -> Tensor | None:
    """``exp(-[k | q])`` as ``(G, T, 2 D)``, or ``None`` when a pre-activation lies beyond
    +-40 and the factored gate could overflow."""
    x = p[..., : 2 * d].neg().exp_()
    lo, hi = torch.aminmax(x)
    if float(lo) >= _EXP_LO and float(hi) <= _EXP_HI:
        return x
    return None


def _reference(p: Tensor, graph: GraphBatch, d: int) -> Tensor:
    # Exact per-edge sigmoid with plain tensor ops: (G, T, 4D) -> (G, T, D).
    k, q, v, skip = p.split(d, dim=-1)
    return skip + _torch_gated_aggregate(k, q, v, graph)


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
    if _use_numba(k, backend):
        return _FusedResGated.apply(torch.cat([k, q, v, torch.zeros_like(v)], -1).unsqueeze(0), graph)[0][0]
    return _torch_gated_aggregate(k, q, v, graph)


def _use_numba(x: Tensor, backend: str) -> bool:
    if backend not in ("auto", "numba", "torch"):
        raise ValueError(f"backend must be 'auto', 'numba' or 'torch', got {backend!r}")
    if backend == "torch":
        return False
    ok = x.device.type == "cpu" and x.dtype in (torch.float32, torch.float64)
    if backend == "numba":
        if not ok:
            raise ValueError(f"backend='numba' needs float32/float64 CPU tensors, got {x.dtype} on {x.device}")
        if not numba_available():
            raise RuntimeError(f"backend='numba' requested but the kernels failed to load: {_numba_error}")
        return True
    return ok and numba_available()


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
        p = self.lin(x)  # (T, 4D) = [k | q | v | skip]
        if _use_numba(p, self.backend):
            return _FusedResGated.apply(p.unsqueeze(0), graph)[0][0]
        k, q, v, skip = p.chunk(4, dim=-1)
        return skip + _torch_gated_aggregate(k, q, v, graph)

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
