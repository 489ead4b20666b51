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

Backends: ``"numba"`` (CPU, the fused kernel as the layer's ``message_and_aggregate``),
``"torch"`` (PyG's ``message`` / sum-aggregation path, any device), ``"pyg"``
(:class:`torch_geometric.nn.ResGatedGraphConv` itself, run on this layer's weights), and
``"auto"`` (numba for float CPU tensors when numba imports, torch otherwise). Every backend
reads the same parameters, so a saved policy runs on any of them.

Measured on one CPU thread, a batch of 64 graphs (13 k nodes, 200 k edges), one layer
forward + backward including its linear map: D = 32, PyG's ``ResGatedGraphConv`` 83 ms,
the unfused torch path 80 ms, the fused kernel 13 ms; D = 128: 501, 499 and 79 ms
(``benchmarks/resgated_speed.py``; the ratios held on a loaded machine, 3.5-10x).
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor, nn
from torch.autograd.function import once_differentiable
from torch.func import functional_call
from torch_geometric.nn import MessagePassing, ResGatedGraphConv

from grate.modules._lazy_kernels import LazyKernels
from grate.modules.batching import GraphBatch
from grate.modules.vmap import apply_function

__all__ = ["BACKENDS", "ResGatedConv", "numba_available"]

BACKENDS = ("auto", "numba", "torch", "pyg")


# Range of e^{-x} in which the factorised gate is safe: |x| <= 40, so a product of two stays
# within float32 (e^{80} = 5.5e34 < 3.4e38, e^{-80} = 1.8e-35 > 1.2e-38).
_EXP_LO = math.exp(-40.0)
_EXP_HI = math.exp(40.0)

_KERNELS = LazyKernels("grate.modules._gated_kernels", "using the torch message passing")


def numba_available() -> bool:
    """Whether the fused CPU kernels can be used."""
    return _KERNELS.load() is not None


class _FusedResGated(torch.autograd.Function):
    """Fused ResGated output (numba, CPU) from the output of the fused linear map.

    Input ``p`` is ``(G, T, 4 D)``: rows ``[k | q | v | skip]`` for ``G`` parameter sets
    (``G > 1`` when vmapped over stacked parameters). Outputs
    ``y_i = skip_i + sum_j sigmoid(k_i + q_j) * v_j``, ``(G, T, D)``, and the gate terms
    ``exp(-[k | q])`` (not differentiable; kept for the backward pass).
    """

    @staticmethod
    def forward(p: Tensor, graph: GraphBatch, conv: ResGatedConv) -> tuple[Tensor, Tensor]:  # type: ignore[override]
        p = p.detach().contiguous()
        groups, t, width = p.shape
        d = width // 4
        x = _gate_terms(p, d)
        if x is None:  # a pre-activation beyond +-40: exact per-edge sigmoid
            return conv.unfused(p, graph), p.new_empty(0)
        kern = _KERNELS.load()
        out = p.new_empty(groups, t, d)
        ptr, src = _csr_arrays(graph)
        kern.run_parallel(
            "forward", t, torch.get_num_threads(), _flat(x), _flat(p), ptr, src, _flat(out), groups, t, d
        )
        return out, x

    @staticmethod
    def setup_context(ctx: Any, inputs: tuple, output: tuple) -> None:
        p, graph, conv = inputs
        ctx.mark_non_differentiable(output[1])
        ctx.save_for_backward(p, output[1])
        ctx.graph = graph
        ctx.conv = conv

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, grad_out: Tensor, _grad_x: Tensor | None) -> tuple:  # type: ignore[override]
        p, x = ctx.saved_tensors
        p = p.detach().contiguous()
        graph: GraphBatch = ctx.graph
        groups, t, width = p.shape
        d = width // 4
        go = grad_out.contiguous()
        if x.numel() == 0:  # exact path: differentiate the unfused computation
            with torch.enable_grad():
                p_ = p.requires_grad_()
                (dp,) = torch.autograd.grad(ctx.conv.unfused(p_, graph), p_, go)
            return dp, None, None
        kern = _KERNELS.load()
        ptr, src = _csr_arrays(graph)
        tptr, tdst = _tcsr_arrays(graph)
        dp = p.new_empty(p.shape)
        threads = torch.get_num_threads()
        xf, pf, gof, dpf = _flat(x), _flat(p), _flat(go), _flat(dp)
        kern.run_parallel("backward_targets", t, threads, xf, pf, gof, ptr, src, dpf, groups, t, d)
        kern.run_parallel("backward_sources", t, threads, xf, pf, gof, tptr, tdst, dpf, groups, t, d)
        return dp, None, None

    @staticmethod
    def vmap(info: Any, in_dims: tuple, p: Tensor, graph: GraphBatch, conv: ResGatedConv) -> tuple:
        # Given the graph the layer is independent per parameter set, so a vmapped batch of
        # parameter sets (e.g. twin critics) is just more groups: merge the vmap dim into the
        # group dim (free when it is already the leading dim) and run once.
        size = info.batch_size
        dim = in_dims[0]
        p = p.unsqueeze(0).expand(size, *p.shape) if dim is None else p.movedim(dim, 0)
        g, t, width = p.shape[1:]
        out, x = _FusedResGated.apply(p.reshape(size * g, t, width), graph, conv)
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


def _use_numba(x: Tensor, backend: str) -> bool:
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if backend in ("torch", "pyg"):
        return False
    ok = x.device.type == "cpu" and x.dtype in (torch.float32, torch.float64)
    if backend == "numba":
        if not ok:
            raise ValueError(f"backend='numba' needs float32/float64 CPU tensors, got {x.dtype} on {x.device}")
        if not numba_available():
            raise RuntimeError(f"backend='numba' requested but the kernels failed to load: {_KERNELS.error}")
        return True
    return ok and numba_available()


class ResGatedConv(MessagePassing):
    r"""Residual gated graph convolution (Bresson & Laurent), PyG semantics.

    .. math::
        h_i' = W_1 h_i + \sum_{j \in \mathcal{N}(i)} \sigma(W_3 h_i + W_4 h_j) \odot W_2 h_j + b

    A :class:`torch_geometric.nn.MessagePassing` layer: :meth:`message` is the per-edge gated
    message and the aggregation a sum; :meth:`message_and_aggregate` is the fused numba
    kernel, which PyG calls for an edge index sorted by target (the module docstring says
    why it exists). The four maps are one fused ``Linear(D, 4 D)`` (one matmul instead of
    four); its output blocks are ``[W_3 (key), W_4 (query), W_2 (value), W_1 (skip)]`` and its
    bias holds the key, query and value biases and the output bias ``b``.

    Args:
        channels: feature size ``D`` (input and output).
        backend: ``"auto"``, ``"numba"``, ``"torch"`` or ``"pyg"`` (see the module docstring).

    **Shapes:** node features ``(T, D)`` and a :class:`GraphBatch` over ``T`` nodes with
    ``E`` edges (``graph.edge_index`` is ``(2, E)``) -> ``(T, D)``.
    """

    SUPPORTS_FUSED_EDGE_INDEX = True

    def __init__(self, channels: int, *, backend: str = "auto") -> None:
        super().__init__(aggr="add")
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
        self.channels = channels
        self.backend = backend
        self.lin = nn.Linear(channels, 4 * channels)
        # PyG's own layer for backend="pyg", run on views of ``lin``'s parameters; kept in a
        # tuple so that it adds no entries to this layer's state dict.
        self._pyg = (ResGatedGraphConv(channels, channels),) if backend == "pyg" else ()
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
        if self.backend == "pyg":
            return self._pyg_forward(x, graph)
        p = self.lin(x)  # (T, 4D) = [k | q | v | skip]
        return self._gated_sum(p, graph, fused=_use_numba(p, self.backend))

    def unfused(self, p: Tensor, graph: GraphBatch) -> Tensor:
        """The output from the fused map's output ``p`` by PyG's per-edge message path.

        **Shapes:** ``(..., T, 4 D)`` -> ``(..., T, D)``.
        """
        return self._gated_sum(p, graph, fused=False)

    def _gated_sum(self, p: Tensor, graph: GraphBatch, fused: bool) -> Tensor:
        k, q, v, skip = p.chunk(4, dim=-1)
        # An edge index sorted by target makes PyG call message_and_aggregate (the kernel).
        edge_index = graph.sorted_edge_index if fused else graph.edge_index
        out = self.propagate(edge_index, k=k, q=q, v=v, p=p, graph=graph)
        # The kernel accumulates the messages onto the skip term; PyG's message path does not.
        return out if fused else skip + out

    def message(self, k_i: Tensor, q_j: Tensor, v_j: Tensor) -> Tensor:
        """Gated message from source ``j`` to target ``i``. **Shapes:** ``(..., E, D)`` each."""
        return torch.sigmoid(k_i + q_j) * v_j

    def message_and_aggregate(self, edge_index: Tensor, p: Tensor, graph: GraphBatch) -> Tensor:
        """The fused kernel: skip term plus the summed gated messages, in one pass per node.

        **Shapes:** ``p`` ``(T, 4 D)`` -> ``(T, D)``.
        """
        return apply_function(_FusedResGated, p.unsqueeze(0), graph, self)[0][0]

    def _pyg_forward(self, x: Tensor, graph: GraphBatch) -> Tensor:
        weights, biases = self.lin.weight.chunk(4), self.lin.bias.chunk(4)
        params = {"bias": biases[3], "lin_skip.weight": weights[3]}
        for i, name in enumerate(("lin_key", "lin_query", "lin_value")):
            params[f"{name}.weight"], params[f"{name}.bias"] = weights[i], biases[i]
        return functional_call(self._pyg[0], params, (x, graph.edge_index))

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.channels}, {self.channels}, backend={self.backend!r})"
