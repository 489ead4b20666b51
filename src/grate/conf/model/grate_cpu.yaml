# GRATE sized for CPU training (mirrors grate.modules.MODEL_PRESETS["grate_cpu"]): the same
# architecture (L = 3, m = 1, n = 2, alpha = 0.8) with D = 32 and one attention head, so
# that a discrete-SAC update at batch 64 fits in about a second on two CPU cores
# (num_heads: 2 costs ~10 % more per update).
# Graph-transformer encoder: L layers, each m global-attention blocks in parallel with
# n ResGatedGCN blocks, mixed as (1 - alpha) * attention + alpha * gnn; pointer decoder.
name: grate_cpu
encoder: graph_transformer
embed_dim: 32
num_heads: 1
num_layers: 3
num_attention_blocks: 1
num_gnn_blocks: 2
alpha: 0.8
mlp_ratio: 2.0
# Decoder and actor distribution.
num_slots: 25
node_dim: 6  # ObservationLayout.num_features: 6 reads layout 2, 10 layout 3 (env.layout.context)
tanh_clip: 10.0
decoder_context: true
neg_inf: -1.0e8  # finite: -inf makes the discrete SAC losses NaN
return_log_prob: false
# Execution (results do not depend on these).
attention_group_size: 16
gnn_backend: auto  # auto | numba | torch
