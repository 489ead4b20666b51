"""Networks of the GRATE planner: graph-transformer and ARiADNE-style encoders, the pointer
decoder, and the TorchRL actor and critic built from model configs; and the map-completion
network of the lookahead planner (:mod:`grate.modules.map_completion`).

The graph networks read the padded graph observation of :mod:`grate.keys`, flatten any
leading batch dims, trim the padding to the largest real graph in the batch and run on the
real nodes and edges only (see :class:`GraphBatch`). The map-completion network reads the
belief grid.
"""

from grate.modules.actor_critic import (
    MODEL_PRESETS,
    GraphNet,
    ModelConfig,
    make_actor,
    make_actor_critic,
    make_critic,
    make_policy_net,
    make_q_net,
    model_config,
)
from grate.modules.ariadne import AriadneConfig, AriadneEncoder, NeighbourAttention
from grate.modules.attention import CurrentNodeAttention, NodeSelfAttention
from grate.modules.batching import AttentionGroup, GraphBatch, cached_graph_batch
from grate.modules.encoders import available_encoders, encoder_config_class, register_encoder
from grate.modules.graph_transformer import GrateConfig, GraphTransformerEncoder, GraphTransformerLayer
from grate.modules.policy_io import (
    CheckpointError,
    CheckpointMismatchError,
    GreedyPolicy,
    average_policies,
    export_policy,
    load_policy,
)
from grate.modules.map_completion import (
    MapCompletionConfig,
    MapCompletionNet,
    belief_blocks,
    load_map_completion,
    save_map_completion,
)
from grate.modules.pointer import MLP, CurrentQuery, DecoderConfig, PointerDecoder, SlotValueDecoder
from grate.modules.resgated import ResGatedConv, numba_available
from grate.modules.vmap import gather_rows, vmap_batch_first

__all__ = [
    "AriadneConfig",
    "AriadneEncoder",
    "AttentionGroup",
    "CheckpointError",
    "CheckpointMismatchError",
    "CurrentNodeAttention",
    "CurrentQuery",
    "DecoderConfig",
    "GraphBatch",
    "GraphNet",
    "GraphTransformerEncoder",
    "GraphTransformerLayer",
    "GrateConfig",
    "GreedyPolicy",
    "MLP",
    "MODEL_PRESETS",
    "MapCompletionConfig",
    "MapCompletionNet",
    "ModelConfig",
    "NeighbourAttention",
    "NodeSelfAttention",
    "PointerDecoder",
    "ResGatedConv",
    "SlotValueDecoder",
    "available_encoders",
    "average_policies",
    "belief_blocks",
    "cached_graph_batch",
    "encoder_config_class",
    "export_policy",
    "gather_rows",
    "load_map_completion",
    "load_policy",
    "make_actor",
    "make_actor_critic",
    "make_critic",
    "make_policy_net",
    "make_q_net",
    "model_config",
    "numba_available",
    "register_encoder",
    "save_map_completion",
    "vmap_batch_first",
]
