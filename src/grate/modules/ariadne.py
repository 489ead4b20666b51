r"""ARiADNE-style encoder: attention restricted to graph neighbours, and its config.

.. math::
    h &\leftarrow h + \mathrm{Attn}_{\mathcal{N}}(\mathrm{LN}(h)), \qquad
    h \leftarrow h + \mathrm{MLP}(\mathrm{LN}(h))

repeated ``L = 6`` times after a linear projection of the node features, with a final
LayerNorm; :math:`\mathrm{Attn}_{\mathcal{N}}` (:class:`NeighbourAttention`) lets node ``i``
attend to itself and its graph neighbours only. The decoder and the actor/critic heads are the
GRATE ones, so the two models differ only in the encoder.

The attention is computed sparsely, over each node's at most ``K + 1`` keys, not as an
``(n, n)`` score matrix per graph masked by the adjacency: the same result (to float
rounding) at ``O(N K)`` instead of ``O(N^2)`` cost. On the CPU a fused numba kernel runs it
without forming the gathered keys and values (``(N, K, D)`` tensors whose memory traffic
would cost more than the arithmetic); elsewhere the keys and values are gathered and fed to
:func:`torch.nn.functional.scaled_dot_product_attention`.

A decision (no gradients, a few hundred nodes) runs the whole encoder in one numba call
(:func:`grate.modules._inference_kernels.ariadne_inference`) on the same parameters: at
``D = 32`` the layers' products are so small that torch's per-op dispatch was most of a
decision's time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.autograd.function import once_differentiable

from grate.modules._inference import InferenceKernel, linear_weight, one_blas_thread, vector
from grate.modules._lazy_kernels import LazyKernels
from grate.modules.attention import QKVAttention
from grate.modules.batching import GraphBatch
from grate.modules.encoders import register_encoder
from grate.modules.pointer import MLP, DecoderConfig
from grate.modules.vmap import apply_function, gather_rows, vmap_batch_first

__all__ = ["AriadneConfig", "AriadneEncoder", "NeighbourAttention", "ATTENTION_BACKENDS"]

#: Backends of :class:`NeighbourAttention`: ``"numba"`` (fused CPU kernel), ``"torch"``
#: (gathered keys and values, any device) and ``"auto"`` (numba for float CPU tensors when
#: numba imports, torch otherwise). All read the same parameters.
ATTENTION_BACKENDS = ("auto", "numba", "torch")

_KERNELS = LazyKernels("grate.modules._attention_kernels", "neighbour attention runs on gathered tensors")


@register_encoder("ariadne")
@dataclass
class AriadneConfig(DecoderConfig):
    """Config of the ARiADNE-style actor and critic. Mirrored by ``conf/model/ariadne.yaml``
    and ``conf/model/ariadne_cpu.yaml``.

    Attributes:
        name: label of the preset.
        encoder: ``"ariadne"`` (selects this config class).
        embed_dim: ``D``.
        num_heads: attention heads.
        num_layers: encoder layers.
        mlp_ratio: hidden size of the MLPs relative to ``D``.
        gnn_backend: backend of the neighbour attention, one of :data:`ATTENTION_BACKENDS`
            (the decoder has no message passing).
    """

    name: str = "ariadne"
    encoder: str = "ariadne"
    embed_dim: int = 128
    num_heads: int = 8
    num_layers: int = 6
    mlp_ratio: float = 4.0

    def __post_init__(self) -> None:
        if self.encoder != "ariadne":
            raise ValueError(f"AriadneConfig.encoder must be 'ariadne', got {self.encoder!r}")
        if self.embed_dim % self.num_heads:
            raise ValueError(
                f"embed_dim ({self.embed_dim}) must be a multiple of num_heads ({self.num_heads})"
            )
        if self.gnn_backend not in ATTENTION_BACKENDS:
            raise ValueError(
                f"model.gnn_backend of the ariadne encoder must be one of {ATTENTION_BACKENDS}, got {self.gnn_backend!r}"
            )

    def make_encoder(self) -> AriadneEncoder:
        """A fresh encoder with this config's sizes."""
        return AriadneEncoder(
            in_dim=self.node_dim,
            embed_dim=self.embed_dim,
            num_heads=self.num_heads,
            num_layers=self.num_layers,
            mlp_ratio=self.mlp_ratio,
            backend=self.gnn_backend,
        )


def _use_numba(x: Tensor, backend: str) -> bool:
    if backend == "torch":
        return False
    ok = x.device.type == "cpu" and x.dtype in (torch.float32, torch.float64)
    if backend == "numba":
        if not ok:
            raise ValueError(f"backend='numba' needs float32/float64 CPU tensors, got {x.dtype} on {x.device}")
        if _KERNELS.load() is None:
            raise RuntimeError(f"backend='numba' requested but the kernels failed to load: {_KERNELS.error}")
        return True
    return ok and _KERNELS.load() is not None


def _flat(x: Tensor) -> Any:
    return x.detach().view(-1).numpy()


def _key_csr_arrays(graph: GraphBatch) -> tuple:
    """:meth:`GraphBatch.neighbour_keys` as CSR over the attending node, ``(kptr, ksrc)``
    (:func:`grate.modules._attention_kernels.key_lists`); numpy, computed once per batch."""
    cache = graph._cache
    if "neighbour_keys_np" not in cache:
        cache["neighbour_keys_np"] = _KERNELS.load().key_lists(graph.neighbours.numpy(), graph.edge_mask.numpy())
    return cache["neighbour_keys_np"]


def _key_csr_transposed(graph: GraphBatch) -> tuple:
    """The same key edges grouped by key node, ``(tptr, tedge, ttgt)``: only the backward
    pass reads them, so a decision never builds them; numpy, computed once per batch."""
    cache = graph._cache
    if "neighbour_keys_t_np" not in cache:
        kptr, ksrc = _key_csr_arrays(graph)
        t = kptr.shape[0] - 1
        ksrc_t = torch.from_numpy(ksrc).long()
        order = torch.argsort(ksrc_t, stable=True)
        target = torch.repeat_interleave(torch.arange(t), torch.from_numpy(kptr).diff())
        tptr = torch.zeros(t + 1, dtype=torch.int64)
        tptr[1:] = torch.cumsum(torch.bincount(ksrc_t, minlength=t), 0)
        cache["neighbour_keys_t_np"] = (
            tptr.numpy(),
            order.to(torch.int32).numpy(),
            target[order].to(torch.int32).numpy(),
        )
    return cache["neighbour_keys_t_np"]


class _FusedNeighbourAttention(torch.autograd.Function):
    """Neighbour attention (numba, CPU) from the joint projection's output.

    Input ``p`` is ``(G, T, 3 D)``, rows ``[q | k | v]``, for ``G`` parameter sets (``G > 1``
    when vmapped over stacked parameters). Outputs the attended values ``(G, T, D)`` (before
    the output projection) and the attention weights ``(G, E, H)`` over the ``E`` key edges
    (not differentiable; kept for the backward pass).
    """

    @staticmethod
    def forward(p: Tensor, graph: GraphBatch, num_heads: int) -> tuple[Tensor, Tensor]:  # type: ignore[override]
        p = p.detach().contiguous()
        groups, t, width = p.shape
        d = width // 3
        kptr, ksrc = _key_csr_arrays(graph)
        edges = ksrc.shape[0]
        out = p.new_empty(groups, t, d)
        w = p.new_empty(groups, edges, num_heads)
        scale = 1.0 / math.sqrt(d // num_heads)
        _KERNELS.load().run_parallel(
            "forward", t, torch.get_num_threads(), _flat(p), kptr, ksrc, _flat(out), _flat(w),
            groups, t, edges, d, num_heads, scale,
        )
        return out, w

    @staticmethod
    def setup_context(ctx: Any, inputs: tuple, output: tuple) -> None:
        p, graph, num_heads = inputs
        ctx.mark_non_differentiable(output[1])
        ctx.save_for_backward(p, output[1])
        ctx.graph = graph
        ctx.num_heads = num_heads

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, grad_out: Tensor, _grad_w: Tensor | None) -> tuple:  # type: ignore[override]
        p, w = ctx.saved_tensors
        p = p.detach().contiguous()
        groups, t, width = p.shape
        d, h = width // 3, ctx.num_heads
        kptr, ksrc = _key_csr_arrays(ctx.graph)
        tptr, tedge, ttgt = _key_csr_transposed(ctx.graph)
        edges = ksrc.shape[0]
        go = grad_out.contiguous()
        dp = p.new_empty(p.shape)
        ds = w.new_empty(w.shape)
        scale = 1.0 / math.sqrt(d // h)
        threads = torch.get_num_threads()
        kern = _KERNELS.load()
        pf, gof, wf, dpf, dsf = _flat(p), _flat(go), _flat(w), _flat(dp), _flat(ds)
        kern.run_parallel("backward_targets", t, threads, pf, gof, wf, kptr, ksrc, dpf, dsf, groups, t, edges, d, h, scale)
        kern.run_parallel("backward_sources", t, threads, pf, gof, wf, dsf, tptr, tedge, ttgt, dpf, groups, t, edges, d, h)
        return dp, None, None

    @staticmethod
    def vmap(info: Any, in_dims: tuple, p: Tensor, graph: GraphBatch, num_heads: int) -> tuple:
        # Given the graph the layer is independent per parameter set, so a vmapped batch of
        # parameter sets (the twin critics) is more groups of one kernel call.
        size = info.batch_size
        dim = in_dims[0]
        p = p.unsqueeze(0).expand(size, *p.shape) if dim is None else p.movedim(dim, 0)
        g, t, width = p.shape[1:]
        out, w = _FusedNeighbourAttention.apply(p.reshape(size * g, t, width), graph, num_heads)
        return (out.view(size, g, t, -1), w.view(size, g, *w.shape[1:])), (0, 0)


class NeighbourAttention(QKVAttention):
    r"""Multi-head attention of each node over itself and its graph neighbours, computed sparsely.

    .. math::
        \mathrm{Attn}_{\mathcal{N}}(h)_i = W_O \big\Vert_{h=1}^{H} \sum_{j \in S(i)}
        \mathrm{softmax}_{j \in S(i)}\Big(\frac{(W_Q^h h_i)^\top W_K^h h_j}{\sqrt{D / H}}\Big)
        W_V^h h_j, \qquad S(i) = \{i\} \cup \mathcal{N}(i)

    Each node's key set (:meth:`GraphBatch.neighbour_keys`, at most ``K + 1`` nodes) is
    listed once per batch, and only those ``N x (K + 1)`` scores are computed; this equals an
    ``(n, n)`` attention masked by the adjacency matrix (plus the diagonal). The parameters
    are those of :class:`~grate.modules.attention.NodeSelfAttention` (a joint ``qkv`` map and
    an ``out`` map), so weights saved with the masked dense form load unchanged.

    Args:
        embed_dim: feature size ``D``.
        num_heads: heads ``H`` (``D`` must be divisible by ``H``).
        backend: one of :data:`ATTENTION_BACKENDS`.

    **Shapes:** ``(T, D)`` packed node features and a :class:`GraphBatch` -> ``(T, D)``.
    """

    def __init__(self, embed_dim: int, num_heads: int, *, backend: str = "auto") -> None:
        if backend not in ATTENTION_BACKENDS:
            raise ValueError(f"backend must be one of {ATTENTION_BACKENDS}, got {backend!r}")
        super().__init__(embed_dim, num_heads)
        self.backend = backend

    def forward(self, x: Tensor, graph: GraphBatch) -> Tensor:
        qkv = self.qkv(x)  # (T, 3D)
        if _use_numba(qkv, self.backend):
            o = apply_function(_FusedNeighbourAttention, qkv.unsqueeze(0), graph, self.num_heads)[0][0]
        else:
            o = self.gathered(qkv, graph)
        return self.out(o)

    def gathered(self, qkv: Tensor, graph: GraphBatch) -> Tensor:
        """The attended values from gathered keys and values (the ``"torch"`` backend).

        **Shapes:** ``qkv (T, 3 D)`` -> ``(T, D)``; internally keys and values
        ``(T, H, S, D / H)`` with ``S <= K + 1``.
        """
        d, h = self.embed_dim, self.num_heads
        index, valid = graph.neighbour_keys()  # (T, S)
        t, s = index.shape
        q = qkv[:, :d].reshape(t, h, 1, d // h)
        kv = gather_rows(qkv[:, d:], index.reshape(-1)).view(t, s, 2, h, d // h)
        k, v = kv.permute(2, 0, 3, 1, 4).unbind(0)  # each (T, H, S, D/H)
        o = F.scaled_dot_product_attention(q, k, v, attn_mask=valid.view(t, 1, 1, s))  # (T, H, 1, D/H)
        return o.reshape(t, d)

    def extra_repr(self) -> str:
        return f"embed_dim={self.embed_dim}, num_heads={self.num_heads}, backend={self.backend!r}"


class AriadneEncoder(nn.Module):
    """Stack of pre-norm neighbour-attention layers (see the module docstring).

    Args:
        in_dim: node features ``F``.
        embed_dim: ``D``.
        num_heads: attention heads.
        num_layers: layers ``L``.
        mlp_ratio: MLP hidden size relative to ``D``.
        backend: backend of the :class:`NeighbourAttention` blocks.

    **Shapes:** packed node features ``(T, F)`` and a :class:`GraphBatch` -> ``(T, D)``.
    """

    def __init__(
        self,
        in_dim: int = 6,
        embed_dim: int = 128,
        num_heads: int = 8,
        num_layers: int = 6,
        *,
        mlp_ratio: float = 4.0,
        backend: str = "auto",
    ) -> None:
        super().__init__()
        self.embed_dim = embed_dim
        self.input = nn.Linear(in_dim, embed_dim)
        hidden = int(mlp_ratio * embed_dim)
        self.attn_norms = nn.ModuleList(nn.LayerNorm(embed_dim) for _ in range(num_layers))
        self.attns = nn.ModuleList(
            NeighbourAttention(embed_dim, num_heads, backend=backend) for _ in range(num_layers)
        )
        self.mlp_norms = nn.ModuleList(nn.LayerNorm(embed_dim) for _ in range(num_layers))
        self.mlps = nn.ModuleList(MLP(embed_dim, hidden) for _ in range(num_layers))
        self.norm = nn.LayerNorm(embed_dim)
        self.backend = backend
        self._inference = InferenceKernel(_pack_encoder)

    def forward(self, x: Tensor, graph: GraphBatch) -> Tensor:
        fused = self._inference.prepare(self, x, self.backend)
        if fused is not None:  # a decision: the whole pass in one call
            kernels, weights = fused
            kptr, ksrc = _key_csr_arrays(graph)
            with one_blas_thread():
                out = kernels.ariadne_inference(
                    x.detach().contiguous().numpy(), *weights, kptr, ksrc, self.attns[0].num_heads, self.norm.eps
                )
            return torch.from_numpy(out)
        h = vmap_batch_first(self.input(x))
        for attn_norm, attn, mlp_norm, mlp in zip(self.attn_norms, self.attns, self.mlp_norms, self.mlps):
            h = h + attn(attn_norm(h), graph)
            h = h + mlp(mlp_norm(h))
        return self.norm(h)


def _pack_encoder(encoder: AriadneEncoder) -> tuple | None:
    """The parameters in :func:`~grate.modules._inference_kernels.ariadne_inference`'s order
    (None if a layer is not the kind the kernel computes, e.g. the masked dense reference)."""
    if any(type(a) is not NeighbourAttention for a in encoder.attns) or any(type(m) is not MLP for m in encoder.mlps):
        return None

    def layers(arrays):
        return np.stack(list(arrays))

    return (
        linear_weight(encoder.input), vector(encoder.input.bias),
        layers(vector(n.weight) for n in encoder.attn_norms), layers(vector(n.bias) for n in encoder.attn_norms),
        layers(linear_weight(a.qkv) for a in encoder.attns), layers(vector(a.qkv.bias) for a in encoder.attns),
        layers(linear_weight(a.out) for a in encoder.attns), layers(vector(a.out.bias) for a in encoder.attns),
        layers(vector(n.weight) for n in encoder.mlp_norms), layers(vector(n.bias) for n in encoder.mlp_norms),
        layers(linear_weight(m.fc1) for m in encoder.mlps), layers(vector(m.fc1.bias) for m in encoder.mlps),
        layers(linear_weight(m.fc2) for m in encoder.mlps), layers(vector(m.fc2.bias) for m in encoder.mlps),
        vector(encoder.norm.weight), vector(encoder.norm.bias),
    )
