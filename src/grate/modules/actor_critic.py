"""Actor and critic networks over graph observations, their TorchRL wrappers and factories.

* :class:`GraphNet` -- an encoder + a per-slot decoder: the actor's network (with a
  :class:`~grate.modules.pointer.PointerDecoder`, ``LOGITS (..., K)``) and the critic's (its
  own encoder + a :class:`~grate.modules.pointer.SlotValueDecoder`, ``ACTION_VALUE (..., K)``,
  one Q per slot; twin critics come from the loss's ``num_qvalue_nets``).
* :func:`make_actor` -- a :class:`~torchrl.modules.ProbabilisticActor` over the ``K`` slots with
  :class:`~torchrl.modules.MaskedCategorical` (finite ``neg_inf``).
* :func:`make_critic` -- a :class:`~tensordict.nn.TensorDictModule` around the critic's :class:`GraphNet`.

Model configs are plain dataclasses registered by encoder name
(:mod:`grate.modules.encoders`: :class:`~grate.modules.graph_transformer.GrateConfig`,
:class:`~grate.modules.ariadne.AriadneConfig`); :func:`model_config` also accepts a preset
name or a mapping (e.g. ``conf/model/*.yaml``).

Examples:
    >>> from grate.modules import make_actor, make_critic
    >>> from grate.testing import synthetic_observation
    >>> actor, critic = make_actor("grate_cpu"), make_critic("grate_cpu")
    >>> td = synthetic_observation((4,), seed=0)
    >>> actor(td)["action"].shape, critic(td)["action_value"].shape
    (torch.Size([4]), torch.Size([4, 25]))
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, Union

from tensordict.nn import TensorDictModule
from torch import Tensor, nn
from torchrl.data import Categorical
from torchrl.modules import MaskedCategorical, ProbabilisticActor

from grate import keys
from grate.modules.ariadne import AriadneConfig
from grate.modules.batching import cached_graph_batch
from grate.modules.encoders import encoder_config_class
from grate.modules.graph_transformer import GrateConfig
from grate.modules.pointer import PointerDecoder, SlotValueDecoder

__all__ = [
    "ModelConfig",
    "MODEL_PRESETS",
    "GraphNet",
    "model_config",
    "make_policy_net",
    "make_q_net",
    "make_actor",
    "make_critic",
    "make_actor_critic",
]

ModelConfig = Union[GrateConfig, AriadneConfig]

#: Named presets; ``conf/model/<name>.yaml`` mirrors each one.
MODEL_PRESETS: dict[str, ModelConfig] = {
    # The paper's sizes.
    "grate": GrateConfig(),
    # Same architecture (L = 3, m = 1, n = 2, alpha = 0.8), sized for CPU training. The SAC
    # update's cost is per-node and per-edge work that scales with D, plus attention, whose
    # softmax scales with the number of heads (2 heads: ~10 % slower update than 1).
    "grate_cpu": GrateConfig(name="grate_cpu", embed_dim=32, num_heads=1),
    "ariadne": AriadneConfig(),
    # ARiADNE's architecture (L = 6, MLP ratio 4) at grate_cpu's width and heads (D = 32,
    # H = 1), for the comparison of the two encoders at equal training budget.
    "ariadne_cpu": AriadneConfig(name="ariadne_cpu", embed_dim=32, num_heads=1),
}


def model_config(cfg: ModelConfig | Mapping[str, Any] | str | None = None, **overrides: Any) -> ModelConfig:
    """Normalise a model config.

    Args:
        cfg: a config dataclass, a preset name (``"grate"``, ``"grate_cpu"``, ``"ariadne"``,
            ``"ariadne_cpu"``),
            a mapping with the config's fields (its ``encoder`` field picks the class; a Hydra
            ``DictConfig`` works), or ``None`` for the ``"grate"`` preset.
        **overrides: fields to replace.

    Returns:
        The config class registered for the ``encoder`` (:mod:`grate.modules.encoders`).
    """
    if cfg is None:
        cfg = "grate"
    if isinstance(cfg, str):
        if cfg not in MODEL_PRESETS:
            raise ValueError(f"unknown model preset {cfg!r}; choose one of {sorted(MODEL_PRESETS)}")
        cfg = MODEL_PRESETS[cfg]
    if dataclasses.is_dataclass(cfg) and not isinstance(cfg, type):
        return dataclasses.replace(cfg, **overrides) if overrides else cfg
    if not isinstance(cfg, Mapping) and hasattr(cfg, "items"):
        cfg = dict(cfg.items())
    if not isinstance(cfg, Mapping):
        raise TypeError(f"model config must be a dataclass, a mapping or a preset name, got {type(cfg)}")
    fields = {**dict(cfg), **overrides}
    encoder = fields.get("encoder", "graph_transformer")
    cls = encoder_config_class(encoder)
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(fields) - known)
    if unknown:
        raise ValueError(
            f"unknown model config key(s) {unknown} for encoder {encoder!r}; valid keys: {sorted(known)}"
        )
    return cls(**fields)


class GraphNet(nn.Module):
    """An encoder and a per-slot decoder over padded graph observations.

    Flattens the batch dims, trims the padding, packs the real nodes, encodes them and decodes
    one value per neighbour slot: logits with a
    :class:`~grate.modules.pointer.PointerDecoder` (the actor), Q-values with a
    :class:`~grate.modules.pointer.SlotValueDecoder` (the critic).

    Args:
        encoder: maps packed node features ``(T, F)`` and a :class:`GraphBatch` to ``(T, D)``.
        decoder: maps ``(T, D)`` and the :class:`GraphBatch` to ``(B, K)``.
        group_size: graphs per padded attention group.
    """

    def __init__(self, encoder: nn.Module, decoder: nn.Module, *, group_size: int = 16) -> None:
        super().__init__()
        self.encoder = encoder
        self.decoder = decoder
        self.group_size = group_size

    def forward(
        self,
        node_features: Tensor,
        neighbours: Tensor,
        edge_mask: Tensor,
        current_node: Tensor,
        node_count: Tensor,
        action_mask: Tensor,
    ) -> Tensor:
        """**Shapes:** ``(*B, N, F)``, ``(*B, N, K)``, ``(*B, N, K)``, ``(*B, 1)``, ``(*B, 1)``,
        ``(*B, K)`` -> ``(*B, K)``."""
        batch_shape = current_node.shape[:-1]
        n, k = neighbours.shape[-2:]
        feats = node_features.reshape(-1, n, node_features.shape[-1])
        graph = cached_graph_batch(
            neighbours, edge_mask, current_node, node_count, action_mask, group_size=self.group_size
        )
        h = self.encoder(graph.pack(feats), graph)
        return self.decoder(h, graph).reshape(*batch_shape, k)


def make_policy_net(cfg: ModelConfig | Mapping[str, Any] | str | None = None) -> GraphNet:
    """The bare actor network (no TorchRL wrapper)."""
    cfg = model_config(cfg)
    ratio = getattr(cfg, "mlp_ratio", 2.0)
    decoder = PointerDecoder(
        cfg.embed_dim,
        cfg.num_heads,
        tanh_clip=cfg.tanh_clip,
        use_context=cfg.decoder_context,
        neg_inf=cfg.neg_inf,
        mlp_ratio=ratio,
        backend=cfg.gnn_backend,
    )
    return GraphNet(cfg.make_encoder(), decoder, group_size=cfg.attention_group_size)


def make_q_net(cfg: ModelConfig | Mapping[str, Any] | str | None = None) -> GraphNet:
    """The bare critic network (no TorchRL wrapper)."""
    cfg = model_config(cfg)
    ratio = getattr(cfg, "mlp_ratio", 2.0)
    decoder = SlotValueDecoder(cfg.embed_dim, cfg.num_heads, use_context=cfg.decoder_context, mlp_ratio=ratio)
    return GraphNet(cfg.make_encoder(), decoder, group_size=cfg.attention_group_size)


def make_actor(cfg: ModelConfig | Mapping[str, Any] | str | None = None) -> ProbabilisticActor:
    """A :class:`~torchrl.modules.ProbabilisticActor` choosing one of the ``K`` slots.

    Reads :data:`grate.keys.GRAPH_IN_KEYS`, writes ``LOGITS`` and ``ACTION`` (a slot index; plus
    ``action_log_prob`` when ``cfg.return_log_prob``). The distribution is
    :class:`~torchrl.modules.MaskedCategorical` over ``{"logits": LOGITS, "mask": ACTION_MASK}``
    with ``neg_inf = cfg.neg_inf`` (finite, so discrete SAC stays NaN-free); masked slots get
    probability exactly 0.
    """
    cfg = model_config(cfg)
    module = TensorDictModule(make_policy_net(cfg), in_keys=list(keys.GRAPH_IN_KEYS), out_keys=[keys.LOGITS])
    return ProbabilisticActor(
        module,
        in_keys={"logits": keys.LOGITS, "mask": keys.ACTION_MASK},
        out_keys=[keys.ACTION],
        spec=Categorical(cfg.num_slots),
        distribution_class=MaskedCategorical,
        distribution_kwargs={"neg_inf": cfg.neg_inf},
        return_log_prob=cfg.return_log_prob,
    )


def make_critic(cfg: ModelConfig | Mapping[str, Any] | str | None = None) -> TensorDictModule:
    """A :class:`~tensordict.nn.TensorDictModule` writing ``ACTION_VALUE (..., K)``.

    Its encoder is its own (not shared with the actor).
    """
    return TensorDictModule(make_q_net(cfg), in_keys=list(keys.GRAPH_IN_KEYS), out_keys=[keys.ACTION_VALUE])


def make_actor_critic(
    cfg: ModelConfig | Mapping[str, Any] | str | None = None,
) -> tuple[ProbabilisticActor, TensorDictModule]:
    """``(make_actor(cfg), make_critic(cfg))``, two independent networks."""
    cfg = model_config(cfg)
    return make_actor(cfg), make_critic(cfg)
