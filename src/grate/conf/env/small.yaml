# Small generated maps (320 x 240) for smoke tests and quick experiments.
map_dir: null
map_count: 1000000
map_seed: 0
map_width: 320
map_height: 240
map_order: random
max_steps: 64
sim:
  done_rule: frontier
layout:
  max_nodes: 96          # the largest graph on 300 generated 320 x 240 maps: 79 nodes
