r"""Multi-head attention over the packed nodes of a :class:`GraphBatch`.

Node tensors stay packed ``(T, D)``; the projections run on the real nodes only, and only the
scaled dot-product itself runs on the padded per-group layout ``(G, H, n_g, D / H)`` (see
:class:`~grate.modules.batching.AttentionGroup`), through
:func:`torch.nn.functional.scaled_dot_product_attention` (a fused CPU kernel that never
materialises the score matrix).

* :class:`NodeSelfAttention` -- every node attends to every real node of its graph (the
  key padding mask hides the padding). Attention restricted to graph neighbours is sparse,
  :class:`~grate.modules.ariadne.NeighbourAttention`.
* :class:`CurrentNodeAttention` -- one query per graph (the current node) attends to all real
  nodes of its graph; the pointer decoder's context.
"""

from __future__ import annotations

import warnings

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from grate.modules.batching import GraphBatch
from grate.modules.vmap import gather_rows

__all__ = ["NodeSelfAttention", "CurrentNodeAttention"]

# Under torch.vmap (twin critics in DiscreteSACLoss) the fused CPU attention kernel has no
# batching rule and runs once per vmapped parameter set; that is correct and costs nothing
# extra here, so the per-call performance warning is noise.
warnings.filterwarnings(
    "ignore",
    message=r"There is a performance drop because we have not yet implemented the batching rule for aten::_scaled_dot_product",
)


def _check_heads(embed_dim: int, num_heads: int) -> None:
    if num_heads < 1 or embed_dim % num_heads:
        raise ValueError(
            f"embed_dim ({embed_dim}) must be a positive multiple of num_heads ({num_heads})"
        )


class QKVAttention(nn.Module):
    """The parameters every attention layer here shares: a joint ``qkv`` map ``D -> 3D`` and
    an ``out`` map ``D -> D`` (Xavier-uniform weights, zero biases), for ``H`` heads.

    Subclasses implement ``forward``; the shared names keep state dicts interchangeable
    between the layers (a policy saved with one key set loads into another).
    """

    def __init__(self, embed_dim: int, num_heads: int) -> None:
        super().__init__()
        _check_heads(embed_dim, num_heads)
        self.embed_dim = embed_dim
        self.num_heads = num_heads
        self.qkv = nn.Linear(embed_dim, 3 * embed_dim)
        self.out = nn.Linear(embed_dim, embed_dim)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        nn.init.xavier_uniform_(self.qkv.weight)
        nn.init.zeros_(self.qkv.bias)
        nn.init.xavier_uniform_(self.out.weight)
        nn.init.zeros_(self.out.bias)


class NodeSelfAttention(QKVAttention):
    r"""Multi-head self-attention among the real nodes of each graph.

    .. math::
        \mathrm{Attn}(h)_i = W_O \big\Vert_{h=1}^{H} \sum_{j \in S(i)}
        \mathrm{softmax}_j\Big(\frac{(W_Q^h h_i)^\top W_K^h h_j}{\sqrt{D / H}}\Big) W_V^h h_j

    with :math:`S(i)` all real nodes of ``i``'s graph. Padded nodes are never keys.

    Args:
        embed_dim: feature size ``D``.
        num_heads: heads ``H`` (``D`` must be divisible by ``H``).

    **Shapes:** ``(T, D)`` packed node features -> ``(T, D)``.
    """

    def forward(self, x: Tensor, graph: GraphBatch) -> Tensor:
        d, h = self.embed_dim, self.num_heads
        qkv = self.qkv(x)  # (T, 3D)
        rows = gather_rows(qkv, graph.gather_index)  # (R, 3D): every group's padded rows
        outs = []
        for gi, group in enumerate(graph.groups):
            g, n = group.graphs.numel(), group.num_nodes
            z = rows[graph.group_rows[gi] : graph.group_rows[gi + 1]].view(g, n, 3, h, d // h)
            q, k, v = z.permute(2, 0, 3, 1, 4).unbind(0)  # each (G, H, n, D/H), strided views
            o = F.scaled_dot_product_attention(q, k, v, attn_mask=group.key_mask)  # (G, H, n, D/H)
            outs.append(o.transpose(1, 2).reshape(g * n, d))
        o = torch.cat(outs) if len(outs) > 1 else outs[0]
        return self.out(gather_rows(o, graph.scatter_index))

    def extra_repr(self) -> str:
        return f"embed_dim={self.embed_dim}, num_heads={self.num_heads}"


class CurrentNodeAttention(nn.Module):
    r"""The current node of each graph attends to all real nodes of its graph.

    .. math::
        c = W_O \big\Vert_{h} \sum_j \mathrm{softmax}_j\Big(\frac{(W_Q^h q)^\top W_K^h h_j}
        {\sqrt{D / H}}\Big) W_V^h h_j

    Args:
        embed_dim: feature size ``D``.
        num_heads: heads ``H``.

    **Shapes:** query ``(B, D)``, packed node features ``(T, D)`` -> ``(B, D)``.
    """

    def __init__(self, embed_dim: int, num_heads: int) -> None:
        super().__init__()
        _check_heads(embed_dim, num_heads)
        self.embed_dim = embed_dim
        self.num_heads = num_heads
        self.q = nn.Linear(embed_dim, embed_dim)
        self.kv = nn.Linear(embed_dim, 2 * embed_dim)
        self.out = nn.Linear(embed_dim, embed_dim)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        for lin in (self.q, self.kv, self.out):
            nn.init.xavier_uniform_(lin.weight)
            nn.init.zeros_(lin.bias)

    def forward(self, query: Tensor, x: Tensor, graph: GraphBatch) -> Tensor:
        d, h = self.embed_dim, self.num_heads
        q_all = self.q(query)  # (B, D)
        rows = gather_rows(self.kv(x), graph.gather_index)  # (R, 2D)
        q_groups = gather_rows(q_all, graph.group_order)  # (B, D) in group order
        outs = []
        for gi, group in enumerate(graph.groups):
            g, n = group.graphs.numel(), group.num_nodes
            z = rows[graph.group_rows[gi] : graph.group_rows[gi + 1]].view(g, n, 2, h, d // h)
            k, v = z.permute(2, 0, 3, 1, 4).unbind(0)  # (G, H, n, D/H)
            q = q_groups[group.first : group.first + g].view(g, 1, h, d // h).transpose(1, 2)
            o = F.scaled_dot_product_attention(q, k, v, attn_mask=group.key_mask)  # (G, H, 1, D/H)
            outs.append(o.reshape(g, d))
        o = torch.cat(outs) if len(outs) > 1 else outs[0]  # graphs in group order
        return self.out(gather_rows(o, graph.group_inverse))

    def extra_repr(self) -> str:
        return f"embed_dim={self.embed_dim}, num_heads={self.num_heads}"
