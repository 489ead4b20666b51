# Training env (grate.envs.ExplorationEnvConfig): generated 640 x 480 dungeon maps, training
# done rule. Unlisted settings keep the library defaults (e.g. env.sim.graph.k=25).
map_dir: null            # or a folder of PNG training maps
map_count: 1000000       # training seeds [map_seed, map_seed + map_count): disjoint from eval.map_seed
map_seed: 0
map_width: 640
map_height: 480
map_order: random        # each worker draws its maps from its own seeded generator
max_steps: 128           # the paper's episode cap
sim:
  done_rule: frontier    # training rule: no observable frontier left
layout:
  max_nodes: 360         # padding; the largest graphs: 338 nodes (3000 generated maps), 359 (benchmark train set)
  bounded: null          # true: larger graphs shown as a window plus a rarefied rest (grate-eval: on for learned planners)
  context: null          # true: four belief-context columns per node (layout 3); null: what the model reads
