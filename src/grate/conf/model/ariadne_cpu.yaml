# ARiADNE-style actor/critic sized like grate_cpu (mirrors
# grate.modules.MODEL_PRESETS["ariadne_cpu"]): ARiADNE's L = 6 layers of attention restricted
# to each node and its graph neighbours (MLP ratio 4) at grate_cpu's width D = 32 and one
# attention head; the same pointer decoder and slot Q-value head as GRATE.
#   grate-train experiment=cpu model=ariadne_cpu out_dir=runs/cpu_ariadne
name: ariadne_cpu
encoder: ariadne
embed_dim: 32
num_heads: 1
num_layers: 6
mlp_ratio: 4.0
# Decoder and actor distribution.
num_slots: 25
node_dim: 6  # ObservationLayout.num_features: 6 reads layout 2, 10 layout 3 (env.layout.context)
tanh_clip: 10.0
decoder_context: true
neg_inf: -1.0e8  # finite: -inf makes the discrete SAC losses NaN
return_log_prob: false
# Execution (results do not depend on these).
attention_group_size: 16
gnn_backend: auto  # neighbour attention: auto | numba | torch
