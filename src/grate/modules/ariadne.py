r"""ARiADNE-style encoder: attention restricted to graph neighbours, and its config.

.. math::
    h &\leftarrow h + \mathrm{Attn}_{\mathcal{N}}(\mathrm{LN}(h)), \qquad
    h \leftarrow h + \mathrm{MLP}(\mathrm{LN}(h))

repeated ``L = 6`` times after a linear projection of the node features, with a final
LayerNorm; :math:`\mathrm{Attn}_{\mathcal{N}}` lets node ``i`` attend to itself and its graph
neighbours only. The decoder and the actor/critic heads are the GRATE ones, so the two models
differ only in the encoder.
"""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor, nn

from grate.modules.attention import NodeSelfAttention
from grate.modules.batching import GraphBatch
from grate.modules.encoders import register_encoder
from grate.modules.vmap import vmap_batch_first
from grate.modules.pointer import MLP, DecoderConfig

__all__ = ["AriadneConfig", "AriadneEncoder"]


@register_encoder("ariadne")
@dataclass
class AriadneConfig(DecoderConfig):
    """Config of the ARiADNE-style actor and critic. Mirrored by ``conf/model/ariadne.yaml``.

    Attributes:
        name: label of the preset.
        encoder: ``"ariadne"`` (selects this config class).
        embed_dim: ``D``.
        num_heads: attention heads.
        num_layers: encoder layers.
        mlp_ratio: hidden size of the MLPs relative to ``D``.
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

    def make_encoder(self) -> AriadneEncoder:
        """A fresh encoder with this config's sizes."""
        return AriadneEncoder(
            in_dim=self.node_dim,
            embed_dim=self.embed_dim,
            num_heads=self.num_heads,
            num_layers=self.num_layers,
            mlp_ratio=self.mlp_ratio,
        )


class AriadneEncoder(nn.Module):
    """Stack of pre-norm neighbour-masked attention layers.

    Args:
        in_dim: node features ``F``.
        embed_dim: ``D``.
        num_heads: attention heads.
        num_layers: layers ``L``.
        mlp_ratio: MLP hidden size relative to ``D``.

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
    ) -> None:
        super().__init__()
        self.embed_dim = embed_dim
        self.input = nn.Linear(in_dim, embed_dim)
        hidden = int(mlp_ratio * embed_dim)
        self.attn_norms = nn.ModuleList(nn.LayerNorm(embed_dim) for _ in range(num_layers))
        self.attns = nn.ModuleList(
            NodeSelfAttention(embed_dim, num_heads, masking="graph") for _ in range(num_layers)
        )
        self.mlp_norms = nn.ModuleList(nn.LayerNorm(embed_dim) for _ in range(num_layers))
        self.mlps = nn.ModuleList(MLP(embed_dim, hidden) for _ in range(num_layers))
        self.norm = nn.LayerNorm(embed_dim)

    def forward(self, x: Tensor, graph: GraphBatch) -> Tensor:
        h = vmap_batch_first(self.input(x))
        for attn_norm, attn, mlp_norm, mlp in zip(self.attn_norms, self.attns, self.mlp_norms, self.mlps):
            h = h + attn(attn_norm(h), graph)
            h = h + mlp(mlp_norm(h))
        return self.norm(h)
