r"""The GRATE graph-transformer encoder and its config.

Each of the ``L`` layers runs two branches on the same input and mixes them:

.. math::
    a &= h + \mathrm{Attn}_m(\mathrm{LN}(\cdot)) \circ \dots \circ \mathrm{Attn}_1, \qquad
    a \leftarrow a + \mathrm{MLP}_a(\mathrm{LN}(a)) \\
    g &= h + \mathrm{ResGated}_n(\mathrm{LN}(\cdot)) \circ \dots \circ \mathrm{ResGated}_1,
    \qquad g \leftarrow g + \mathrm{MLP}_g(\mathrm{LN}(g)) \\
    h' &= (1 - \alpha)\, a + \alpha\, g

(every block is residual, ``x <- x + f(LN(x))``), after a linear projection of the 4 node
features to ``D``; a final LayerNorm closes the encoder.

Normalisation: pre-norm LayerNorm. It normalises each node on its own, so a node's output does
not depend on which other graphs share the batch or on padding, and it has no running
statistics (BatchNorm's would change every time the policy runs during collection, and would
mix real and padded nodes). Pre-norm keeps the residual stream an identity path, which trains
stably without warm-up.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from grate.modules._inference import InferenceKernel, linear_weight, one_blas_thread, vector
from grate.modules.attention import NodeSelfAttention
from grate.modules.batching import GraphBatch
from grate.modules.encoders import register_encoder
from grate.modules.vmap import vmap_batch_first
from grate.modules.pointer import MLP, DecoderConfig
from grate.modules.resgated import ResGatedConv, _csr_arrays

__all__ = ["GrateConfig", "GraphTransformerLayer", "GraphTransformerEncoder"]


@register_encoder("graph_transformer")
@dataclass
class GrateConfig(DecoderConfig):
    """Config of the GRATE actor and critic (graph-transformer encoder + pointer decoder).

    Mirrored by ``conf/model/grate.yaml`` and ``conf/model/grate_cpu.yaml``.

    Attributes:
        name: label of the preset.
        encoder: ``"graph_transformer"`` (selects this config class).
        embed_dim: ``D``.
        num_heads: attention heads ``H``.
        num_layers: encoder layers ``L``.
        num_attention_blocks: global self-attention blocks per layer ``m`` (0 disables the
            branch; the layer is then the GNN branch alone).
        num_gnn_blocks: ResGated blocks per layer ``n`` (0 disables the branch).
        alpha: weight ``alpha`` of the GNN branch in ``(1 - alpha) attn + alpha gnn``.
        mlp_ratio: hidden size of the branch MLPs relative to ``D``.
    """

    name: str = "grate"
    encoder: str = "graph_transformer"
    embed_dim: int = 128
    num_heads: int = 8
    num_layers: int = 3
    num_attention_blocks: int = 1
    num_gnn_blocks: int = 2
    alpha: float = 0.8
    mlp_ratio: float = 2.0

    def __post_init__(self) -> None:
        if self.encoder != "graph_transformer":
            raise ValueError(f"GrateConfig.encoder must be 'graph_transformer', got {self.encoder!r}")
        if self.num_attention_blocks < 0 or self.num_gnn_blocks < 0:
            raise ValueError("num_attention_blocks and num_gnn_blocks must be >= 0")
        if self.num_attention_blocks == 0 and self.num_gnn_blocks == 0:
            raise ValueError("at least one of num_attention_blocks, num_gnn_blocks must be > 0")
        if not 0.0 <= self.alpha <= 1.0:
            raise ValueError(f"alpha must lie in [0, 1], got {self.alpha}")
        if self.embed_dim % self.num_heads:
            raise ValueError(
                f"embed_dim ({self.embed_dim}) must be a multiple of num_heads ({self.num_heads})"
            )

    def make_encoder(self) -> GraphTransformerEncoder:
        """A fresh encoder with this config's sizes."""
        return GraphTransformerEncoder(
            in_dim=self.node_dim,
            embed_dim=self.embed_dim,
            num_heads=self.num_heads,
            num_layers=self.num_layers,
            num_attention_blocks=self.num_attention_blocks,
            num_gnn_blocks=self.num_gnn_blocks,
            alpha=self.alpha,
            mlp_ratio=self.mlp_ratio,
            gnn_backend=self.gnn_backend,
        )


class GraphTransformerLayer(nn.Module):
    r"""One GRATE layer: parallel global-attention and ResGated branches, mixed by ``alpha``.

    See the module docstring for the equations.

    Args:
        embed_dim: ``D``.
        num_heads: attention heads.
        num_attention_blocks: ``m``.
        num_gnn_blocks: ``n``.
        alpha: GNN branch weight.
        mlp_ratio: branch MLP hidden size relative to ``D``.
        gnn_backend: see :class:`~grate.modules.resgated.ResGatedConv`.

    **Shapes:** ``(T, D)`` packed node features -> ``(T, D)``.
    """

    def __init__(
        self,
        embed_dim: int,
        num_heads: int,
        *,
        num_attention_blocks: int = 1,
        num_gnn_blocks: int = 2,
        alpha: float = 0.8,
        mlp_ratio: float = 2.0,
        gnn_backend: str = "auto",
    ) -> None:
        super().__init__()
        self.alpha = alpha
        hidden = int(mlp_ratio * embed_dim)
        self.attn_norms = nn.ModuleList(nn.LayerNorm(embed_dim) for _ in range(num_attention_blocks))
        self.attns = nn.ModuleList(
            NodeSelfAttention(embed_dim, num_heads) for _ in range(num_attention_blocks)
        )
        self.gnn_norms = nn.ModuleList(nn.LayerNorm(embed_dim) for _ in range(num_gnn_blocks))
        self.gnns = nn.ModuleList(ResGatedConv(embed_dim, backend=gnn_backend) for _ in range(num_gnn_blocks))
        if num_attention_blocks:
            self.attn_mlp_norm = nn.LayerNorm(embed_dim)
            self.attn_mlp = MLP(embed_dim, hidden)
        if num_gnn_blocks:
            self.gnn_mlp_norm = nn.LayerNorm(embed_dim)
            self.gnn_mlp = MLP(embed_dim, hidden)

    def forward(self, h: Tensor, graph: GraphBatch) -> Tensor:
        a = g = None
        if len(self.attns):
            a = h
            for norm, attn in zip(self.attn_norms, self.attns):
                a = a + attn(norm(a), graph)
            a = a + self.attn_mlp(self.attn_mlp_norm(a))
        if len(self.gnns):
            g = h
            for norm, conv in zip(self.gnn_norms, self.gnns):
                g = g + conv(norm(g), graph)
            g = g + self.gnn_mlp(self.gnn_mlp_norm(g))
        if a is None:
            return g
        if g is None:
            return a
        return torch.lerp(a, g, self.alpha)  # (1 - alpha) a + alpha g

    def extra_repr(self) -> str:
        return f"alpha={self.alpha}"


class GraphTransformerEncoder(nn.Module):
    """GRATE encoder: ``Linear(F, D)``, ``L`` :class:`GraphTransformerLayer` s, LayerNorm.

    Args:
        in_dim: node features ``F``.
        embed_dim: ``D``.
        num_heads: attention heads.
        num_layers: ``L``.
        num_attention_blocks: ``m`` per layer.
        num_gnn_blocks: ``n`` per layer.
        alpha: GNN branch weight.
        mlp_ratio: branch MLP hidden size relative to ``D``.
        gnn_backend: see :class:`~grate.modules.resgated.ResGatedConv`.

    **Shapes:** packed node features ``(T, F)`` and a :class:`GraphBatch` -> ``(T, D)``.
    """

    def __init__(
        self,
        in_dim: int = 6,
        embed_dim: int = 128,
        num_heads: int = 8,
        num_layers: int = 3,
        *,
        num_attention_blocks: int = 1,
        num_gnn_blocks: int = 2,
        alpha: float = 0.8,
        mlp_ratio: float = 2.0,
        gnn_backend: str = "auto",
    ) -> None:
        super().__init__()
        self.embed_dim = embed_dim
        self.input = nn.Linear(in_dim, embed_dim)
        self.layers = nn.ModuleList(
            GraphTransformerLayer(
                embed_dim,
                num_heads,
                num_attention_blocks=num_attention_blocks,
                num_gnn_blocks=num_gnn_blocks,
                alpha=alpha,
                mlp_ratio=mlp_ratio,
                gnn_backend=gnn_backend,
            )
            for _ in range(num_layers)
        )
        self.norm = nn.LayerNorm(embed_dim)
        self.gnn_backend = gnn_backend
        self._inference = InferenceKernel(_pack_graph_transformer)

    def forward(self, x: Tensor, graph: GraphBatch) -> Tensor:
        if graph.batch_size == 1:
            fused = self._inference.prepare(self, x, self.gnn_backend)
            if fused is not None:  # a decision: a few kernel calls per layer
                with one_blas_thread():
                    return self._decide(*fused, x, graph)
        h = vmap_batch_first(self.input(x))
        for layer in self.layers:
            h = layer(h, graph)
        return self.norm(h)

    def _decide(self, kernels, weights: tuple, x: Tensor, graph: GraphBatch) -> Tensor:
        """The same pass for one graph without gradients, block by block in kernels
        (:mod:`grate.modules._inference_kernels`) around torch's fused attention."""
        w_in, b_in, layers, (norm_gamma, norm_beta) = weights
        ptr, src = _csr_arrays(graph)
        eps = self.norm.eps
        h = x.detach().contiguous().numpy() @ w_in + b_in
        for layer, (attn_blocks, attn_mlp, gnn_blocks, gnn_mlp) in zip(self.layers, layers):
            a = h.copy()
            for (gamma, beta, w_qkv, b_qkv, w_out, b_out), attn in zip(attn_blocks, layer.attns):
                qkv = kernels.norm_linear(a, gamma, beta, w_qkv, b_qkv, eps)
                kernels.add_linear(a, _attend(qkv, attn.num_heads), w_out, b_out)
            kernels.mlp_residual(a, *attn_mlp, eps)
            g = h.copy()
            for gamma, beta, w, b in gnn_blocks:
                p = kernels.norm_linear(g, gamma, beta, w, b, eps)  # (T, 4D) = [k | q | v | skip]
                with np.errstate(over="ignore"):  # the kernel recomputes the gates if any overflow
                    gate = np.exp(-p[:, : p.shape[1] // 2])
                kernels.add_gated_sum(g, p, gate, ptr, src)
            kernels.mlp_residual(g, *gnn_mlp, eps)
            h = a + layer.alpha * (g - a)
        return torch.from_numpy(kernels.layer_norm(h, norm_gamma, norm_beta, eps))


def _attend(qkv: np.ndarray, num_heads: int) -> np.ndarray:
    """Global attention of one graph's nodes, ``qkv (T, 3 D)`` rows ``[q | k | v]`` → ``(T, D)``."""
    t, width = qkv.shape
    d = width // 3
    z = torch.from_numpy(qkv).view(1, t, 3, num_heads, d // num_heads).permute(2, 0, 3, 1, 4)
    o = F.scaled_dot_product_attention(z[0], z[1], z[2])  # (1, H, T, D/H)
    return o.transpose(1, 2).reshape(t, d).numpy()


def _pack_graph_transformer(encoder: GraphTransformerEncoder) -> tuple | None:
    """The parameters as :meth:`GraphTransformerEncoder._decide` passes them to the kernels:
    ``(w_in, b_in, layers, final norm)``, per layer its attention blocks (norm, ``qkv`` and
    ``out`` maps), the attention branch's norm and MLP, its ResGated blocks (norm and map)
    and the GNN branch's norm and MLP. None for what the kernels do not compute: a layer
    without one of the branches, or a block of another kind."""
    layers = []
    for layer in encoder.layers:
        kinds = [type(a) is NodeSelfAttention for a in layer.attns] + [type(c) is ResGatedConv for c in layer.gnns]
        if not len(layer.attns) or not len(layer.gnns) or not all(kinds):
            return None
        if type(layer.attn_mlp) is not MLP or type(layer.gnn_mlp) is not MLP:
            return None
        attn_blocks = [
            (vector(n.weight), vector(n.bias), linear_weight(a.qkv), vector(a.qkv.bias), linear_weight(a.out), vector(a.out.bias))
            for n, a in zip(layer.attn_norms, layer.attns)
        ]
        gnn_blocks = [
            (vector(n.weight), vector(n.bias), linear_weight(c.lin), vector(c.lin.bias))
            for n, c in zip(layer.gnn_norms, layer.gnns)
        ]
        layers.append((attn_blocks, _norm_and_mlp(layer.attn_mlp_norm, layer.attn_mlp), gnn_blocks,
                       _norm_and_mlp(layer.gnn_mlp_norm, layer.gnn_mlp)))
    return (
        linear_weight(encoder.input), vector(encoder.input.bias), layers,
        (vector(encoder.norm.weight), vector(encoder.norm.bias)),
    )


def _norm_and_mlp(norm: nn.LayerNorm, mlp: MLP) -> tuple:
    return (
        vector(norm.weight), vector(norm.bias),
        linear_weight(mlp.fc1), vector(mlp.fc1.bias), linear_weight(mlp.fc2), vector(mlp.fc2.bias),
    )
