r"""Decoders that turn encoded nodes into per-slot outputs: pointer logits and slot Q-values.

Both start from the same query. With ``use_context`` the current node's enhanced feature
:math:`h_c` attends to every node of its graph (one pre-norm cross-attention block with an
MLP) and the query is :math:`u = W_u [h_c \Vert c]`; without it, :math:`u = h_c`.

* :class:`PointerDecoder` (actor) -- single-head pointer scores over the current node's
  neighbour slots, :math:`\ell_s = C \tanh\big((W_q u)^\top (W_k h_{n(s)}) / \sqrt{D}\big)`,
  with invalid slots set to ``neg_inf``.
* :class:`SlotValueDecoder` (critic) -- one Q-value per slot,
  :math:`Q_s = \mathrm{MLP}([u \Vert h_{n(s)}])`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from grate.modules._inference import InferenceKernel, linear_weight, one_blas_thread, vector
from grate.modules.attention import CurrentNodeAttention
from grate.modules.batching import GraphBatch
from grate.modules.vmap import gather_rows

__all__ = ["DecoderConfig", "CurrentQuery", "PointerDecoder", "SlotValueDecoder", "MLP"]


@dataclass
class DecoderConfig:
    """Fields shared by every model config: slots, decoder and actor distribution.

    Attributes:
        num_slots: neighbour slots ``K`` (the action space size).
        node_dim: input features per node (``ObservationLayout.num_features``: 6, robot-relative
            dx, dy, utility, visited, current, path distance, for observation layout 2; 10
            with the belief context of layout 3). It fixes the layout the model reads.
        tanh_clip: ``C`` in ``C * tanh(score)``.
        decoder_context: let the current node attend to the whole graph before pointing.
        neg_inf: logit of masked slots; finite because ``-inf`` makes the discrete SAC losses
            NaN (``0 * -inf``).
        return_log_prob: whether the actor writes the sample's log-probability.
        attention_group_size: graphs per padded attention group (see
            :class:`~grate.modules.batching.GraphBatch`).
        gnn_backend: message-passing backend, ``"auto"``, ``"numba"``, ``"torch"`` or ``"pyg"``.
    """

    num_slots: int = 25
    node_dim: int = 6
    tanh_clip: float = 10.0
    decoder_context: bool = True
    neg_inf: float = -1e8
    return_log_prob: bool = False
    attention_group_size: int = 16
    gnn_backend: str = "auto"


class MLP(nn.Module):
    """Two-layer perceptron ``Linear(D_in, H) -> ReLU -> Linear(H, D_out)``.

    **Shapes:** ``(..., D_in)`` -> ``(..., D_out)``.
    """

    def __init__(self, in_dim: int, hidden_dim: int, out_dim: int | None = None) -> None:
        super().__init__()
        self.fc1 = nn.Linear(in_dim, hidden_dim)
        self.fc2 = nn.Linear(hidden_dim, in_dim if out_dim is None else out_dim)

    def reset_parameters(self) -> None:
        self.fc1.reset_parameters()
        self.fc2.reset_parameters()

    def forward(self, x: Tensor) -> Tensor:
        return self.fc2(torch.relu(self.fc1(x)))


class CurrentQuery(nn.Module):
    r"""Query of the decoders: the current node's feature, optionally with graph context.

    .. math::
        c = h_c + \mathrm{Attn}(\mathrm{LN}(h_c), \mathrm{LN}(h)), \quad
        c \leftarrow c + \mathrm{MLP}(\mathrm{LN}(c)), \quad u = W_u [h_c \Vert c]

    Args:
        embed_dim: ``D``.
        num_heads: heads of the context attention.
        use_context: without it the query is :math:`h_c` itself.
        mlp_ratio: hidden size of the context MLP relative to ``D``.

    **Shapes:** packed node features ``(T, D)`` -> ``(B, D)``.
    """

    def __init__(self, embed_dim: int, num_heads: int, *, use_context: bool = True, mlp_ratio: float = 2.0) -> None:
        super().__init__()
        self.use_context = use_context
        if use_context:
            self.norm_q = nn.LayerNorm(embed_dim)
            self.norm_kv = nn.LayerNorm(embed_dim)
            self.attn = CurrentNodeAttention(embed_dim, num_heads)
            self.norm_mlp = nn.LayerNorm(embed_dim)
            self.mlp = MLP(embed_dim, int(mlp_ratio * embed_dim))
            self.combine = nn.Linear(2 * embed_dim, embed_dim)

    def forward(self, h: Tensor, graph: GraphBatch) -> Tensor:
        h_c = gather_rows(h, graph.current)  # (B, D)
        if not self.use_context:
            return h_c
        c = h_c + self.attn(self.norm_q(h_c), self.norm_kv(h), graph)
        c = c + self.mlp(self.norm_mlp(c))
        return self.combine(torch.cat([h_c, c], dim=-1))


def _slot_features(h: Tensor, graph: GraphBatch) -> Tensor:
    # (T, D) -> (B, K, D): features of the current node's neighbour in each slot.
    b, k = graph.slot_nodes.shape
    return gather_rows(h, graph.slot_nodes.reshape(-1)).reshape(b, k, h.shape[-1])


class PointerDecoder(nn.Module):
    r"""Single-head pointer over the current node's neighbour slots.

    .. math::
        \ell_s = C \tanh\Big(\frac{(W_q u)^\top W_k h_{n(s)}}{\sqrt{D}}\Big), \qquad
        \ell_s = \text{neg\_inf} \text{ for invalid slots}

    Args:
        embed_dim: ``D``.
        num_heads: heads of the context attention (the pointer itself is single-head).
        tanh_clip: ``C``.
        use_context: see :class:`CurrentQuery`.
        neg_inf: value written for masked slots.
        backend: with ``"auto"`` or ``"numba"`` a decision (one graph, no gradients, with
            context) runs in one numba call
            (:func:`grate.modules._inference_kernels.pointer_inference`, same result);
            ``"torch"`` and ``"pyg"`` keep torch's ops.

    **Shapes:** packed node features ``(T, D)`` -> logits ``(B, K)``.
    """

    def __init__(
        self,
        embed_dim: int,
        num_heads: int,
        *,
        tanh_clip: float = 10.0,
        use_context: bool = True,
        neg_inf: float = -1e8,
        mlp_ratio: float = 2.0,
        backend: str = "auto",
    ) -> None:
        super().__init__()
        self.embed_dim = embed_dim
        self.tanh_clip = tanh_clip
        self.neg_inf = neg_inf
        self.backend = backend
        self.query = CurrentQuery(embed_dim, num_heads, use_context=use_context, mlp_ratio=mlp_ratio)
        self.w_q = nn.Linear(embed_dim, embed_dim, bias=False)
        self.w_k = nn.Linear(embed_dim, embed_dim, bias=False)
        self._inference = InferenceKernel(_pack_pointer)

    def forward(self, h: Tensor, graph: GraphBatch) -> Tensor:
        if graph.batch_size == 1 and self.query.use_context:
            fused = self._inference.prepare(self, h, self.backend)
            if fused is not None:  # a decision: the whole pass in one call
                kernels, weights = fused
                with one_blas_thread():
                    logits = kernels.pointer_inference(
                        h.detach().contiguous().numpy(), int(graph.current[0]), graph.slot_nodes[0].numpy(),
                        graph.action_mask[0].numpy(), *weights,
                        self.query.attn.num_heads, self.query.norm_q.eps, float(self.tanh_clip), float(self.neg_inf),
                    )
                return torch.from_numpy(logits).view(1, -1)
        u = self.w_q(self.query(h, graph))  # (B, D)
        keys = self.w_k(_slot_features(h, graph))  # (B, K, D)
        score = torch.einsum("bd,bkd->bk", u, keys) * self.embed_dim**-0.5
        logits = self.tanh_clip * torch.tanh(score)
        return logits.masked_fill(~graph.action_mask, self.neg_inf)

    def extra_repr(self) -> str:
        return f"embed_dim={self.embed_dim}, tanh_clip={self.tanh_clip}, neg_inf={self.neg_inf}, backend={self.backend!r}"


def _pack_pointer(decoder: PointerDecoder) -> tuple | None:
    """The parameters in :func:`~grate.modules._inference_kernels.pointer_inference`'s order
    (None if a layer is not the kind the kernel computes)."""
    query = decoder.query
    attn = query.attn
    if type(attn) is not CurrentNodeAttention or type(query.mlp) is not MLP:
        return None
    return (
        vector(query.norm_q.weight), vector(query.norm_q.bias),
        vector(query.norm_kv.weight), vector(query.norm_kv.bias),
        linear_weight(attn.q), vector(attn.q.bias), linear_weight(attn.kv), vector(attn.kv.bias),
        linear_weight(attn.out), vector(attn.out.bias),
        vector(query.norm_mlp.weight), vector(query.norm_mlp.bias),
        linear_weight(query.mlp.fc1), vector(query.mlp.fc1.bias),
        linear_weight(query.mlp.fc2), vector(query.mlp.fc2.bias),
        linear_weight(query.combine), vector(query.combine.bias),
        linear_weight(decoder.w_q), linear_weight(decoder.w_k),
    )


class SlotValueDecoder(nn.Module):
    r"""One Q-value per neighbour slot: :math:`Q_s = \mathrm{MLP}([u \Vert h_{n(s)}])`.

    Invalid slots get a finite value too (the discrete SAC loss weighs every slot by the
    policy's probability, which is exactly 0 there).

    Args:
        embed_dim: ``D``.
        num_heads: heads of the context attention.
        use_context: see :class:`CurrentQuery`.

    **Shapes:** packed node features ``(T, D)`` -> Q-values ``(B, K)``.
    """

    def __init__(self, embed_dim: int, num_heads: int, *, use_context: bool = True, mlp_ratio: float = 2.0) -> None:
        super().__init__()
        self.query = CurrentQuery(embed_dim, num_heads, use_context=use_context, mlp_ratio=mlp_ratio)
        self.head = MLP(2 * embed_dim, embed_dim, 1)

    def forward(self, h: Tensor, graph: GraphBatch) -> Tensor:
        u = self.query(h, graph)  # (B, D)
        nbr = _slot_features(h, graph)  # (B, K, D)
        z = torch.cat([u.unsqueeze(1).expand_as(nbr), nbr], dim=-1)
        return self.head(z).squeeze(-1)
